//! The paper's two set-ups as ready-made controllers (docs/experiments.md): the planar
//! 5-level simulation of Table I and the Justin-like 3-level experiment of
//! Sect. V-B, and a preset of the same kind for any 7-joint arm
//! ([`panda_controller`], the Franka Panda of `phic-urdf`). Every number
//! lives in the `Default` of the parameter structs;
//! the simulator overrides them from its scenario files, firmware uses them
//! as they are.

use nalgebra::{SMatrix, SVector};

use crate::controller::{Controller, Policy, TaskLevel};
use crate::error::Site;
use crate::model::{planar, FrameId, FrameKinematics, KinematicTree, LEFT_HAND, RIGHT_HAND, TCP};
use crate::tank::TankParams;
use crate::task::{
    Damping, FramePose, FramePosition, JointTask, LinearSpring, Manipulability, PoseSpring, Stack,
    StackSpring, UnilateralSpring,
};
use crate::{Error, Real};

/// Which of the three controllers to build.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kind {
    /// Classical law (5)–(6).
    Classical,
    /// Local tanks on levels 2..r.
    LocalTanks,
    /// One global tank.
    GlobalTank,
}

impl Kind {
    /// The three controllers, in the order the simulator reports them.
    pub const ALL: [Kind; 3] = [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank];
    /// Their names, in the same order (what [`Kind::name`] returns and
    /// [`str::parse`] accepts).
    pub const NAMES: [&'static str; 3] = ["classical", "local", "global"];

    /// The short name: `classical`, `local` or `global`.
    pub const fn name(self) -> &'static str {
        match self {
            Kind::Classical => "classical",
            Kind::LocalTanks => "local",
            Kind::GlobalTank => "global",
        }
    }
}

impl core::fmt::Display for Kind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A controller name that is none of [`Kind::NAMES`].
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnknownKind;

impl core::fmt::Display for UnknownKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("unknown controller (classical, local, global)")
    }
}

impl core::error::Error for UnknownKind {}

impl core::str::FromStr for Kind {
    type Err = UnknownKind;

    /// Parses [`Kind::name`]'s output.
    fn from_str(s: &str) -> Result<Self, UnknownKind> {
        Kind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or(UnknownKind)
    }
}

/// Tank parameters as plain numbers \[J\].
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TankSpec {
    /// `E^init`.
    pub init: f64,
    /// `E^min`.
    pub min: f64,
    /// `E^max`.
    pub max: f64,
}

impl TankSpec {
    /// The validated parameters with clutch ramp `ramp` \[J\] (errors:
    /// [`TankParams::new`], not yet placed on a level).
    pub fn params<T: Real>(&self, ramp: f64) -> Result<TankParams<T>, Error> {
        TankParams::new(c(self.init), c(self.min), c(self.max), c(ramp))
    }
}

fn c<T: Real>(v: f64) -> T {
    nalgebra::convert(v)
}

fn policy<T: Real>(kind: Kind, global: &TankSpec, ramp: f64) -> Result<Policy<T>, Error> {
    Ok(match kind {
        Kind::Classical => Policy::Classical,
        Kind::LocalTanks => Policy::LocalTanks,
        Kind::GlobalTank => {
            Policy::GlobalTank(global.params(ramp).map_err(|e| e.at(Site::GlobalTank))?)
        }
    })
}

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

/// `level` with the local tank `tank`, if any.
/// `level` with the fade band `band` (if any).
fn faded<T: Real, const N: usize, const M: usize, Tk, Sp: crate::task::Spring<T, M>>(
    level: TaskLevel<T, N, M, Tk, Sp>,
    band: Option<[f64; 2]>,
) -> TaskLevel<T, N, M, Tk, Sp> {
    match band {
        Some([off, on]) => level.with_fade(c(off), c(on)),
        None => level,
    }
}

fn with<T: Real, const M: usize, Tk, Sp: crate::task::Spring<T, M>>(
    level: TaskLevel<T, 6, M, Tk, Sp>,
    tank: Option<TankParams<T>>,
) -> TaskLevel<T, 6, M, Tk, Sp> {
    match tank {
        Some(t) => level.with_tank(t),
        None => level,
    }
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
        let level = TaskLevel::new(
            task?,
            LinearSpring::isotropic(c(k))?,
            Damping::isotropic(c(d))?,
            SVector::<T, 1>::new(c(goal)),
        )
        .with_drift_gain(SMatrix::<T, 1, 1>::new(c(kp)));
        Ok(with(level, tank.map(|t| t.params(ramp)).transpose()?))
    };
    build().map_err(|e| e.at_level(index))
}

/// Builds the Table I controller with period `h` \[s\].
///
/// Errors name the level of the offending value (`p.stiffness[2]` is level 3,
/// `p.tanks[0]` level 2) or [`Site::GlobalTank`].
pub fn planar_controller<T: Real>(
    p: &PlanarParams,
    kind: Kind,
    period: T,
) -> Result<PlanarController<T>, Error> {
    let r = p.clutch_ramp;
    // p.tanks[i] belongs to level i + 2 (local tanks only).
    let tank = |i: usize| p.tanks.get(i).filter(|_| kind == Kind::LocalTanks);
    let l1 = (|| -> Result<_, Error> {
        Ok(TaskLevel::new(
            FramePosition::<2>::new(TCP, [0, 1])?,
            LinearSpring::isotropic(c(p.stiffness[0]))?,
            Damping::isotropic(c(p.damping[0]))?,
            SVector::from([c(p.tcp_goal[0]), c(p.tcp_goal[1])]),
        ))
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
        Ok(with(level, tank(3).map(|t| t.params(r)).transpose()?))
    })()
    .map_err(|e| e.at_level(5))?;
    let f = p.fade;
    Controller::new(
        (l1, faded(l2, f), faded(l3, f), faded(l4, f), l5),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}

/// Sect. V-B (Justin-like upper body, 3 levels).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct JustinParams {
    /// Level 1 translational stiffness of each hand \[N/m\].
    pub hand_translation_stiffness: f64,
    /// Level 1 rotational stiffness of each hand \[N·m/rad\].
    pub hand_rotation_stiffness: f64,
    /// Torso stiffness (vertical axis, two horizontal axes) \[N·m/rad\], levels 2 and 3.
    pub torso_stiffness: [f64; 3],
    /// Stiffness of each arm joint on level 3 \[N·m/rad\].
    pub arm_stiffness: f64,
    /// Modal damping ratio `ζ` on all levels.
    pub damping_ratio: f64,
    /// Drift gains `K_P,2`, `K_P,3` \[1/s\] (times the identity).
    pub drift_gain: [f64; 2],
    /// Local tanks of levels 2 and 3, (29)–(30).
    pub tanks: [TankSpec; 2],
    /// The global tank (31).
    pub global_tank: TankSpec,
    /// Smooth clutch width `δ` \[J\].
    pub clutch_ramp: f64,
    /// Fade band `[c_off, c_on]` of level 2 (relative conditioning,
    /// docs/singularities.md); `None`: a singular level 2 stops the
    /// controller with [`Error::SingularLevel`].
    pub fade: Option<[f64; 2]>,
}

impl Default for JustinParams {
    /// Sect. V-B of the paper.
    fn default() -> Self {
        Self {
            hand_translation_stiffness: 400.0,
            hand_rotation_stiffness: 20.0,
            torso_stiffness: [150.0, 400.0, 400.0],
            arm_stiffness: 50.0,
            damping_ratio: 0.7,
            drift_gain: [5.0, 5.0],
            tanks: [
                TankSpec {
                    init: 0.0,
                    min: 2.0,
                    max: 5.0,
                },
                TankSpec {
                    init: 0.0,
                    min: 1.0,
                    max: 10.0,
                },
            ],
            global_tank: TankSpec {
                init: 0.0,
                min: 3.0,
                max: 15.0,
            },
            clutch_ramp: 0.0,
            fade: None,
        }
    }
}

/// Level 1 task of the Justin-like set-up: both hands' poses (`m_1 = 12`).
pub type HandsTask = Stack<FramePose, FramePose, 6, 6>;
/// Level 1 spring: an SO(3) pose spring per hand.
pub type HandsSpring<T> = StackSpring<PoseSpring<T>, PoseSpring<T>, 6, 6>;

/// The Justin-like levels (Sect. V-B).
pub type JustinLevels<T> = (
    TaskLevel<T, 17, 12, HandsTask, HandsSpring<T>>,
    TaskLevel<T, 17, 3, JointTask<T, 17, 3>, LinearSpring<T, 3>>,
    TaskLevel<T, 17, 17, JointTask<T, 17, 17>, LinearSpring<T, 17>>,
);

/// The Justin-like model.
pub type JustinModel<T> = KinematicTree<T, 17, 2>;

/// The Sect. V-B controller.
pub type JustinController<T> = Controller<T, JustinModel<T>, JustinLevels<T>, 17>;

/// The initial configuration of the Justin-like scenario.
pub fn justin_q0<T: Real>() -> SVector<T, 17> {
    SVector::from_iterator(crate::model::JUSTIN_Q0.iter().map(|v| c(*v)))
}

/// Level 1 coordinates `[p_left; φ_left; p_right; φ_right]` (positions in m,
/// rotation vectors in rad) of the hands at `q`: the reference that holds them.
pub fn hand_poses<T: Real>(
    model: &JustinModel<T>,
    q: &SVector<T, 17>,
) -> Result<SVector<T, 12>, Error> {
    let mut x = SVector::<T, 12>::zeros();
    for (k, frame) in [LEFT_HAND, RIGHT_HAND].into_iter().enumerate() {
        let pose = model.frame_pose(frame, q)?;
        let phi = pose.rotation.scaled_axis();
        let p = pose.translation.vector;
        x.fixed_rows_mut::<3>(6 * k).copy_from(&p);
        x.fixed_rows_mut::<3>(6 * k + 3).copy_from(&phi);
    }
    Ok(x)
}

/// Builds the Sect. V-B controller with period `h` \[s\]; all references hold
/// configuration `q_ref` (hands at their poses there, torso and all joints at
/// `q_ref`): change them with `set_reference` for the step commands.
///
/// Modal damping `ζ` on every level; on level 3 (all 17 joints, 2 of them
/// left free by levels 1–2) the design uses the inertia of what is left,
/// `P_3ᵀ M P_3` (rank 2, docs/tasks.md §6), so it damps where the level can move.
pub fn justin_controller<T: Real>(
    p: &JustinParams,
    kind: Kind,
    model: &JustinModel<T>,
    q_ref: &SVector<T, 17>,
    period: T,
) -> Result<JustinController<T>, Error> {
    let r = p.clutch_ramp;
    let zeta = c::<T>(p.damping_ratio);
    let hand = || {
        PoseSpring::isotropic(
            c(p.hand_translation_stiffness),
            c(p.hand_rotation_stiffness),
        )
    };
    let l1 = (|| -> Result<_, Error> {
        Ok(TaskLevel::new(
            Stack::new(FramePose::new(LEFT_HAND), FramePose::new(RIGHT_HAND)),
            StackSpring::new(hand()?, hand()?),
            Damping::modal(zeta)?,
            hand_poses(model, q_ref)?,
        ))
    })()
    .map_err(|e| e.at_level(1))?;
    let torso = SVector::<T, 3>::from_iterator(p.torso_stiffness.iter().map(|v| c(*v)));
    let local = |i: usize| p.tanks.get(i).filter(|_| kind == Kind::LocalTanks);
    let l2 = (|| -> Result<_, Error> {
        let level = TaskLevel::new(
            JointTask::select([0, 1, 2])?,
            LinearSpring::diagonal(torso)?,
            Damping::modal(zeta)?,
            SVector::from_fn(|i, _| q_ref[i]),
        )
        .with_drift_gain(SMatrix::identity() * c::<T>(p.drift_gain[0]));
        Ok(match local(0) {
            Some(t) => level.with_tank(t.params(r)?),
            None => level,
        })
    })()
    .map_err(|e| e.at_level(2))?;
    let all = SVector::<T, 17>::from_fn(|i, _| {
        torso.get(i).copied().unwrap_or_else(|| c(p.arm_stiffness))
    });
    let l3 = (|| -> Result<_, Error> {
        let level = TaskLevel::new(
            JointTask::identity(),
            LinearSpring::diagonal(all)?,
            Damping::modal(zeta)?,
            *q_ref,
        )
        .with_drift_gain(SMatrix::identity() * c::<T>(p.drift_gain[1]));
        Ok(match local(1) {
            Some(t) => level.with_tank(t.params(r)?),
            None => level,
        })
    })()
    .map_err(|e| e.at_level(3))?;
    Controller::new(
        (l1, faded(l2, p.fade), l3),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}

/// A 7-joint arm with a hand frame and an elbow joint, 3 levels (the Franka
/// Panda of `phic-urdf`, or any arm described by a `KinematicTree<T, 7, F>`).
///
/// **The hierarchy** is level 1 hand *position* (3), level 2 the elbow
/// joint (1), level 3 the posture of all 7 joints (over-full: 3 directions
/// left for it). The full hand pose (6) plus one elbow joint would take all
/// 7 joints: the posture level would have nothing to act on, and the tanks
/// of the paper nothing to guard (Sect. V-B leaves redundancy to level 3, 2
/// of 17 joints). With the hand position on top, the hand orientation is
/// held by the posture level (its 3 free directions are mostly the wrist),
/// at the lowest priority: it yields to hand and elbow commands.
///
/// Defaults are of the order of Sect. V-B, scaled down for a 17 kg arm.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct PandaParams {
    /// Level 1 translational stiffness of the hand \[N/m\] (default 400).
    pub hand_stiffness: f64,
    /// Level 2 stiffness of the elbow joint \[N·m/rad\] (default 30).
    pub elbow_stiffness: f64,
    /// Level 3 stiffness of each joint's posture spring \[N·m/rad\] (default 20).
    pub posture_stiffness: f64,
    /// Modal damping ratio `ζ` on all levels (default 0.7).
    pub damping_ratio: f64,
    /// Drift gains `K_P,2`, `K_P,3` \[1/s\] (times the identity; default 5).
    pub drift_gain: [f64; 2],
    /// Local tanks of levels 2 and 3 \[J\].
    pub tanks: [TankSpec; 2],
    /// The global tank \[J\].
    pub global_tank: TankSpec,
    /// Smooth clutch width `δ` \[J\] (default 0: the paper's switch).
    pub clutch_ramp: f64,
    /// Fade band `[c_off, c_on]` of level 2 (relative conditioning,
    /// docs/singularities.md); `None`: a singular level 2 stops the
    /// controller with [`Error::SingularLevel`].
    pub fade: Option<[f64; 2]>,
}

impl Default for PandaParams {
    /// Sect. V-B's order of magnitude for the Panda: the hand spring of the
    /// paper (400 N/m), joint springs of 20–30 N·m/rad, `ζ = 0.7`, drift
    /// gains 5/s; tanks of a few J, starting empty like (29)–(31) (a 0.1 m
    /// hand step at 400 N/m stores 2 J).
    fn default() -> Self {
        Self {
            hand_stiffness: 400.0,
            elbow_stiffness: 30.0,
            posture_stiffness: 20.0,
            damping_ratio: 0.7,
            drift_gain: [5.0, 5.0],
            tanks: [
                TankSpec {
                    init: 0.0,
                    min: 0.5,
                    max: 2.0,
                },
                TankSpec {
                    init: 0.0,
                    min: 0.5,
                    max: 5.0,
                },
            ],
            global_tank: TankSpec {
                init: 0.0,
                min: 1.0,
                max: 7.0,
            },
            clutch_ramp: 0.0,
            fade: None,
        }
    }
}

/// The 7-joint arm's levels: hand position, elbow joint, posture.
pub type PandaLevels<T> = (
    TaskLevel<T, 7, 3, FramePosition<3>, LinearSpring<T, 3>>,
    TaskLevel<T, 7, 1, JointTask<T, 7, 1>, LinearSpring<T, 1>>,
    TaskLevel<T, 7, 7, JointTask<T, 7, 7>, LinearSpring<T, 7>>,
);

/// The 7-joint arm controller on a `KinematicTree<T, 7, F>`.
pub type PandaController<T, const F: usize> =
    Controller<T, KinematicTree<T, 7, F>, PandaLevels<T>, 7>;

/// Level 1 coordinates of [`panda_controller`]: the position of `hand` at
/// `q` \[m\] (world frame), the reference that holds it.
pub fn hand_position<T: Real, const F: usize>(
    model: &KinematicTree<T, 7, F>,
    hand: FrameId,
    q: &SVector<T, 7>,
) -> Result<SVector<T, 3>, Error> {
    Ok(model.frame_pose(hand, q)?.translation.vector)
}

/// Builds the 7-joint arm controller of [`PandaParams`] with period `h`
/// \[s\]: level 1 the position of frame `hand`, level 2 joint `elbow`
/// (index `0..7`; the Panda's elbow is `panda_joint4`, index 3), level 3 all
/// joints. All references hold `q_ref`; change them with `set_reference`.
///
/// Modal damping `ζ` on every level; on level 3 the design uses the inertia
/// left by levels 1–2, `P_3ᵀ M P_3` (rank 3). Errors name their level (an
/// `elbow ≥ 7` is level 2) or [`Site::GlobalTank`].
///
/// Example: `urdf/examples/panda_controller.rs` (the Panda from its URDF).
#[allow(clippy::too_many_arguments)]
pub fn panda_controller<T: Real, const F: usize>(
    p: &PandaParams,
    kind: Kind,
    model: &KinematicTree<T, 7, F>,
    hand: FrameId,
    elbow: usize,
    q_ref: &SVector<T, 7>,
    period: T,
) -> Result<PandaController<T, F>, Error> {
    let r = p.clutch_ramp;
    let zeta = c::<T>(p.damping_ratio);
    let l1 = (|| -> Result<_, Error> {
        Ok(TaskLevel::new(
            FramePosition::<3>::new(hand, [0, 1, 2])?,
            LinearSpring::isotropic(c(p.hand_stiffness))?,
            Damping::modal(zeta)?,
            hand_position(model, hand, q_ref)?,
        ))
    })()
    .map_err(|e| e.at_level(1))?;
    let local = |i: usize| p.tanks.get(i).filter(|_| kind == Kind::LocalTanks);
    let l2 = (|| -> Result<_, Error> {
        let task = JointTask::select([elbow])?;
        let goal = q_ref.get(elbow).copied().unwrap_or_else(T::zero);
        let level = TaskLevel::new(
            task,
            LinearSpring::isotropic(c(p.elbow_stiffness))?,
            Damping::modal(zeta)?,
            SVector::<T, 1>::new(goal),
        )
        .with_drift_gain(SMatrix::identity() * c::<T>(p.drift_gain[0]));
        Ok(match local(0) {
            Some(t) => level.with_tank(t.params(r)?),
            None => level,
        })
    })()
    .map_err(|e| e.at_level(2))?;
    let l3 = (|| -> Result<_, Error> {
        let level = TaskLevel::new(
            JointTask::identity(),
            LinearSpring::isotropic(c(p.posture_stiffness))?,
            Damping::modal(zeta)?,
            *q_ref,
        )
        .with_drift_gain(SMatrix::identity() * c::<T>(p.drift_gain[1]));
        Ok(match local(1) {
            Some(t) => level.with_tank(t.params(r)?),
            None => level,
        })
    })()
    .map_err(|e| e.at_level(3))?;
    Controller::new(
        (l1, faded(l2, p.fade), l3),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}

#[cfg(test)]
mod tests {
    use super::{Kind, UnknownKind};

    #[test]
    fn kind_names_round_trip_and_unknown_names_are_refused() {
        for (k, name) in Kind::ALL.iter().zip(Kind::NAMES) {
            assert_eq!(k.name(), name);
            assert_eq!(name.parse::<Kind>(), Ok(*k));
            let mut buf = heapless::String::<16>::new();
            core::fmt::write(&mut buf, format_args!("{k}")).ok();
            assert_eq!(buf.as_str(), name);
        }
        for bad in ["", "Local", "local ", "tanks"] {
            assert_eq!(bad.parse::<Kind>(), Err(UnknownKind));
        }
    }
}
