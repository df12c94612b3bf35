//! Tasks: what each level of the hierarchy controls (docs/tasks.md).
//!
//! A task maps the joint configuration to task coordinates `x_i = f_i(q) ∈ R^{m_i}`
//! and supplies the Jacobian `J_i = ∂f_i/∂q` and its time derivative `J̇_i(q, q̇)`.
//! The hierarchy ([`crate::hierarchy`]) only sees `J_i` and `J̇_i`; the springs
//! and dampers of this module turn `x_i` into the task force `F_i`.

use nalgebra::{SMatrix, SVector};

use crate::model::Pass;
use crate::{Error, Real};

mod cartesian;
mod damping;
mod joint;
mod manipulability;
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod scenarios;
mod spring;
pub(crate) use spring::{check_spd, give_up};
#[cfg(test)]
pub(crate) mod test_model;

pub use cartesian::{FrameOrientation, FramePose, FramePosition, Stack};
pub use damping::Damping;
pub use joint::JointTask;
pub use manipulability::Manipulability;
pub use spring::{LinearSpring, PoseSpring, Spring, StackSpring, UnilateralSpring};

/// What a task evaluates to at one state: `x_i`, `J_i`, `J̇_i`.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TaskEval<T: Real, const N: usize, const M: usize> {
    /// Task coordinates `x_i` (units of the task: m, rad, or none).
    pub x: SVector<T, M>,
    /// Task Jacobian `J_i = ∂x_i/∂q` (`m_i × n`).
    pub j: SMatrix<T, M, N>,
    /// Its time derivative `J̇_i(q, q̇)`.
    pub jdot: SMatrix<T, M, N>,
}

impl<T: Real, const N: usize, const M: usize> Default for TaskEval<T, N, M> {
    fn default() -> Self {
        Self {
            x: SVector::zeros(),
            j: SMatrix::zeros(),
            jdot: SMatrix::zeros(),
        }
    }
}

/// Known structure of a task Jacobian, which the hierarchy uses to skip work.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Structure<const M: usize> {
    /// No structure assumed.
    Dense,
    /// Row `k` of `J` is the unit row `e_{idx[k]}ᵀ` and `J̇ = 0`
    /// (a joint-space task selecting joints `idx`).
    Selection([usize; M]),
}

/// A task of dimension `M` on a robot with `N` joints described by `Mdl`.
pub trait Task<T: Real, Mdl: ?Sized, const N: usize, const M: usize> {
    /// Whether [`Task::evaluate`] fills `J̇` (levels above the last need it).
    const PROVIDES_JDOT: bool = true;
    /// Whether `x` lies in a Euclidean space (a local tank integrates
    /// `x̂ ∈ R^M`; tasks on SO(3) are `false`).
    const EUCLIDEAN: bool = true;

    /// Structure of `J` that never changes (joint selections).
    fn structure(&self) -> Structure<M> {
        Structure::Dense
    }

    /// Evaluates `x`, `J` and (if [`Task::PROVIDES_JDOT`]) `J̇` at the state
    /// `(q, q̇)` of `at`, reading the model's forward pass off `at` where it
    /// carries one ([`crate::model::RobotModel::dynamics_with`]; a test or a
    /// one-off evaluation passes [`Pass::new`]).
    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, M>,
    ) -> Result<(), Error>;
}
