//! A preset for any 7-joint arm: the Franka Panda.

use nalgebra::{SMatrix, SVector};

use super::{band, c, policy, Kind, TankSpec};
use crate::controller::{Controller, TaskLevel};
use crate::model::{FrameId, FrameKinematics, KinematicTree};
use crate::task::{Damping, FramePosition, JointTask, LinearSpring};
use crate::{Error, Real};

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
/// `elbow ≥ 7` is level 2) or [`Site::GlobalTank`](crate::error::Site::GlobalTank).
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
        (l1, l2.with_optional_fade(band(p.fade)), l3),
        policy(kind, &p.global_tank, r)?,
        period,
    )
}
