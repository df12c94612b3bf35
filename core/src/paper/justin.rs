//! Sect. V-B: the Justin-like upper body, 3 levels.

use nalgebra::{SMatrix, SVector};

use super::{band, c, policy, Kind, TankSpec};
use crate::controller::{Controller, TaskLevel};
use crate::model::{FrameKinematics, KinematicTree, LEFT_HAND, RIGHT_HAND};
use crate::task::{Damping, FramePose, JointTask, LinearSpring, PoseSpring, Stack, StackSpring};
use crate::{Error, Real};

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
        (l1, l2.with_optional_fade(band(p.fade)), l3),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}
