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
//! tasks run, and no per-cycle kinematic state is kept between cycles. It
//! knows which tree filled it: handed to another model, it is not read
//! (that model computes its own frames from `(q, q̇)`).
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
    /// The kinematic tree's links at `(q, q̇)`, every body's, and the
    /// address of the tree that computed them.
    links: Option<(&'a [Link<T>; N], usize)>,
}

impl<'a, T: Real, const N: usize> Pass<'a, T, N> {
    /// The state `(q, q̇)` (rad or m, rad/s or m/s) with nothing computed
    /// at it yet.
    pub fn new(q: &'a SVector<T, N>, qd: &'a SVector<T, N>) -> Self {
        Self { q, qd, links: None }
    }

    /// The forward pass at `(q, q̇)` of the tree at address `origin`
    /// (`links` as `KinematicTree::links` computes them from this `q` and
    /// `q̇`).
    pub(crate) fn with_links(
        q: &'a SVector<T, N>,
        qd: &'a SVector<T, N>,
        links: &'a [Link<T>; N],
        origin: usize,
    ) -> Self {
        Self {
            q,
            qd,
            links: Some((links, origin)),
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

    /// The links at `(q, q̇)`, if the tree at address `origin` computed
    /// them (a pass handed to another model is not read: it walks).
    pub(crate) fn links_of(&self, origin: usize) -> Option<&'a [Link<T>; N]> {
        self.links
            .and_then(|(links, by)| (by == origin).then_some(links))
    }
}
