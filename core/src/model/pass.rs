//! [`Pass`]: the joint state of one cycle and what the model's forward pass
//! computed at it, handed from the model to the tasks.
//!
//! A control cycle needs `M`, `C`, `g` and every task's `x_i`, `J_i`, `J̇_i`
//! at the same `(q, q̇)`. For the kinematic tree all of them start from the
//! same forward recursion (the pose, `S_j`, velocity and `Ṡ_j` of every body,
//! [`crate::model::tree`]). [`RobotModel::dynamics_with`] runs it once and
//! hands it to its continuation as a `Pass`; a Cartesian task reads its
//! frame's Jacobian off the pass ([`FrameKinematics::frame_pose_jacobian`])
//! instead of walking the chain again. A `Pass` made with [`Pass::new`] holds
//! only `(q, q̇)`: the model then computes what the task asks for, with the
//! same result bit for bit.
//!
//! The pass borrows: it lives on the stack of the model's pass while the
//! tasks run, and no per-cycle kinematic state is kept between cycles.
//!
//! [`RobotModel::dynamics_with`]: super::RobotModel::dynamics_with
//! [`FrameKinematics::frame_pose_jacobian`]: super::FrameKinematics::frame_pose_jacobian

use nalgebra::SVector;

use super::tree::Link;
use crate::Real;

/// The joint state `(q, q̇)` of one cycle, with the forward pass at it if
/// the model ran one ([`crate::model::RobotModel::dynamics_with`]).
#[derive(Copy, Clone, Debug)]
pub struct Pass<'a, T: Real, const N: usize> {
    q: &'a SVector<T, N>,
    qd: &'a SVector<T, N>,
    /// The kinematic tree's links at `(q, q̇)`, every body's.
    links: Option<&'a [Link<T>; N]>,
}

impl<'a, T: Real, const N: usize> Pass<'a, T, N> {
    /// The state `(q, q̇)` (rad or m, rad/s or m/s) with nothing computed
    /// at it yet.
    pub fn new(q: &'a SVector<T, N>, qd: &'a SVector<T, N>) -> Self {
        Self { q, qd, links: None }
    }

    /// The tree's forward pass at `(q, q̇)` (`links` as
    /// `KinematicTree::links` computes them from this `q` and `q̇`).
    pub(crate) fn with_links(
        q: &'a SVector<T, N>,
        qd: &'a SVector<T, N>,
        links: &'a [Link<T>; N],
    ) -> Self {
        Self {
            q,
            qd,
            links: Some(links),
        }
    }

    /// Joint positions `q`.
    pub fn q(&self) -> &'a SVector<T, N> {
        self.q
    }

    /// Joint velocities `q̇`.
    pub fn qd(&self) -> &'a SVector<T, N> {
        self.qd
    }

    /// The tree's links at `(q, q̇)`, if a pass computed them.
    pub(crate) fn links(&self) -> Option<&'a [Link<T>; N]> {
        self.links
    }
}
