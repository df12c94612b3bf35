//! Table I: the planar arm, 5 levels.

use nalgebra::{SMatrix, SVector};

use super::{band, c, policy, FirstLevelFade, Kind, TankSpec};
use crate::controller::{Controller, TaskLevel};
use crate::model::{planar, KinematicTree, TCP};
use crate::task::{
    Damping, FramePosition, JointTask, LinearSpring, Manipulability, UnilateralSpring,
};
use crate::{Error, Real};

/// Table I (planar arm, 5 levels).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct PlanarParams {
    /// Level 1 goal: TCP `x, y` \[m\].
    pub tcp_goal: [f64; 2],
    /// Level 2 goal: `Σ_{i=2..6} q_i` \[rad\].
    pub orientation_goal: f64,
    /// Level 3 goal: `q_2` \[rad\].
    pub q2_goal: f64,
    /// Level 4 goal: `q_1` \[m\].
    pub q1_goal: f64,
    /// Level 5: manipulability kept above this value (unilateral spring).
    pub manipulability_min: f64,
    /// Stiffness `K_i` of levels 1–5 (N/m, N·m/rad, N·m/rad, N/m, and per
    /// unit of manipulability² for level 5).
    pub stiffness: [f64; 5],
    /// Damping `D_i` of levels 1–5 (N·s/m, N·m·s/rad, N·m·s/rad, N·s/m, per
    /// unit of manipulability rate for level 5).
    pub damping: [f64; 5],
    /// Drift gains `K_P,i` of levels 2–5 \[1/s\].
    pub drift_gain: [f64; 4],
    /// Local tanks of levels 2–5.
    pub tanks: [TankSpec; 4],
    /// The global tank.
    pub global_tank: TankSpec,
    /// Smooth clutch width `δ` \[J\] (0: the paper's switch).
    pub clutch_ramp: f64,
    /// Fade band `[c_off, c_on]` of levels 2–4 (relative conditioning,
    /// docs/singularities.md); `None`: a level that reaches an algorithmic
    /// singularity stops the controller with [`Error::SingularLevel`].
    pub fade: Option<[f64; 2]>,
    /// Fade band of level 1 (the TCP, at the arm's kinematic singularities)
    /// with the drift gain and tank it then needs; `None`: as in the paper.
    pub fade_first: Option<FirstLevelFade>,
}

impl Default for PlanarParams {
    /// Table I of the paper.
    fn default() -> Self {
        Self {
            tcp_goal: [1.60, 1.80],
            orientation_goal: 1.20,
            q2_goal: -0.55,
            q1_goal: 0.50,
            manipulability_min: 0.2,
            stiffness: [20.0, 10.0, 40.0, 50.0, 100.0],
            damping: [8.0, 0.7, 0.8, 3.0, 2.0],
            drift_gain: [10.0; 4],
            tanks: [
                TankSpec {
                    init: 0.378,
                    min: 0.038,
                    max: 0.378,
                },
                TankSpec {
                    init: 0.456,
                    min: 0.046,
                    max: 0.456,
                },
                TankSpec {
                    init: 0.063,
                    min: 0.006,
                    max: 0.063,
                },
                TankSpec {
                    init: 0.013,
                    min: 0.001,
                    max: 0.013,
                },
            ],
            global_tank: TankSpec {
                init: 0.910,
                min: 0.091,
                max: 0.910,
            },
            clutch_ramp: 0.0,
            fade: None,
            fade_first: None,
        }
    }
}

/// The planar arm's levels (Table I).
pub type PlanarLevels<T> = (
    TaskLevel<T, 6, 2, FramePosition<2>, LinearSpring<T, 2>>,
    TaskLevel<T, 6, 1, JointTask<T, 6, 1>, LinearSpring<T, 1>>,
    TaskLevel<T, 6, 1, JointTask<T, 6, 1>, LinearSpring<T, 1>>,
    TaskLevel<T, 6, 1, JointTask<T, 6, 1>, LinearSpring<T, 1>>,
    TaskLevel<T, 6, 1, Manipulability<2>, UnilateralSpring<T>>,
);

/// The planar arm model.
pub type PlanarModel<T> = KinematicTree<T, 6, 1>;

/// The Table I controller.
pub type PlanarController<T> = Controller<T, PlanarModel<T>, PlanarLevels<T>, 6>;

/// The initial configuration of the planar scenario (docs/model.md §4).
pub fn planar_q0<T: Real>() -> SVector<T, 6> {
    SVector::from_iterator(planar::Q0.iter().map(|v| c(*v)))
}

/// A scalar level with a linear spring `k`, damping `d`, goal and drift gain
/// `kp`, and its local tank `tank` (under [`Kind::LocalTanks`]); errors are
/// placed on level `index`.
#[allow(clippy::too_many_arguments)]
fn scalar_level<T: Real, Tk>(
    index: u8,
    task: Result<Tk, Error>,
    k: f64,
    d: f64,
    goal: f64,
    kp: f64,
    tank: Option<&TankSpec>,
    ramp: f64,
) -> Result<TaskLevel<T, 6, 1, Tk, LinearSpring<T, 1>>, Error> {
    let build = || -> Result<_, Error> {
        let level = TaskLevel::scalar(task?, c(k), c(d), c(goal), c(kp))?;
        Ok(level.with_optional_tank(tank.map(|t| t.params(ramp)).transpose()?))
    };
    build().map_err(|e| e.at_level(index))
}

/// Builds the Table I controller with period `h` \[s\].
///
/// Errors name the level of the offending value (`p.stiffness[2]` is level 3,
/// `p.tanks[0]` level 2) or [`Site::GlobalTank`](crate::error::Site::GlobalTank).
pub fn planar_controller<T: Real>(
    p: &PlanarParams,
    kind: Kind,
    period: T,
) -> Result<PlanarController<T>, Error> {
    let r = p.clutch_ramp;
    // p.tanks[i] belongs to level i + 2 (local tanks only).
    let tank = |i: usize| p.tanks.get(i).filter(|_| kind == Kind::LocalTanks);
    let l1 = (|| -> Result<_, Error> {
        let level = TaskLevel::new(
            FramePosition::<2>::new(TCP, [0, 1])?,
            LinearSpring::isotropic(c(p.stiffness[0]))?,
            Damping::isotropic(c(p.damping[0]))?,
            SVector::from([c(p.tcp_goal[0]), c(p.tcp_goal[1])]),
        );
        Ok(match &p.fade_first {
            None => level,
            Some(f) => {
                let tank = Some(&f.tank).filter(|_| kind == Kind::LocalTanks);
                level
                    .with_fade(c(f.band[0]), c(f.band[1]))
                    .with_drift_gain(SMatrix::<T, 2, 2>::identity() * c::<T>(f.drift_gain))
                    .with_optional_tank(tank.map(|t| t.params(r)).transpose()?)
            }
        })
    })()
    .map_err(|e| e.at_level(1))?;
    let sum = JointTask::linear(SMatrix::<T, 1, 6>::from_fn(|_, j| {
        if j == 0 {
            T::zero()
        } else {
            T::one()
        }
    }));
    let l2 = scalar_level(
        2,
        sum,
        p.stiffness[1],
        p.damping[1],
        p.orientation_goal,
        p.drift_gain[0],
        tank(0),
        r,
    )?;
    let l3 = scalar_level(
        3,
        JointTask::select([1]),
        p.stiffness[2],
        p.damping[2],
        p.q2_goal,
        p.drift_gain[1],
        tank(1),
        r,
    )?;
    let l4 = scalar_level(
        4,
        JointTask::select([0]),
        p.stiffness[3],
        p.damping[3],
        p.q1_goal,
        p.drift_gain[2],
        tank(2),
        r,
    )?;
    let l5 = (|| -> Result<_, Error> {
        let level = TaskLevel::new(
            Manipulability::<2>::new(TCP, [0, 1])?,
            UnilateralSpring::new(c(p.stiffness[4]))?,
            Damping::isotropic(c(p.damping[4]))?,
            SVector::<T, 1>::new(c(p.manipulability_min)),
        )
        .with_drift_gain(SMatrix::<T, 1, 1>::new(c(p.drift_gain[3])));
        Ok(level.with_optional_tank(tank(3).map(|t| t.params(r)).transpose()?))
    })()
    .map_err(|e| e.at_level(5))?;
    let f = p.fade;
    Controller::new(
        (
            l1,
            l2.with_optional_fade(band(f)),
            l3.with_optional_fade(band(f)),
            l4.with_optional_fade(band(f)),
            l5,
        ),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}
