//! Robot models: the interface the controller needs from the rigid-body dynamics.
//!
//! The controller only needs the terms of the joint-space dynamics (1) of the paper,
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext
//! ```
//!
//! with a Christoffel-consistent Coriolis matrix (`Ṁ = C + Cᵀ`, required by the
//! decoupling term `τ_μ`, see [`crate::hierarchy`]), and, for Cartesian tasks,
//! the pose and the world-aligned Jacobian of named frames. [`RobotModel`] and
//! [`FrameKinematics`] are those two interfaces; the kinematic tree of this
//! module implements both.
//!
//! ## The kinematic tree
//!
//! - [`tree`]: [`TreeDesc`] (plain `f64` data, `const`, URDF-like) and the
//!   validated [`KinematicTree<T, N, F>`] (`N` joints, `F` named frames), with
//!   the forward recursion of the kinematic pass;
//! - [`kinematics`]: forward kinematics, frame Jacobians and `J̇`;
//! - [`crba`]: mass matrix (composite-rigid-body algorithm);
//! - [`coriolis`]: Christoffel-consistent Coriolis matrix (`Ṁ = C + Cᵀ`);
//! - [`gravity`]: gravity torque;
//! - [`rnea`]: inverse dynamics (recursive Newton–Euler);
//! - [`dynamics`]: [`RobotModel`] (sharing one kinematic pass between `M`,
//!   `C`, `g`), forward dynamics, and all terms plus frame Jacobians at once;
//! - [`Pass`]: the cycle's `(q, q̇)` and the tree's forward pass at it,
//!   through which the tasks read their frames
//!   ([`RobotModel::dynamics_with`]);
//! - [`planar`], [`justin`](mod@justin): the two models of docs/model.md;
//! - [`urdf`]: URDF export of a description.
//!
//! No heap: all work arrays are const-sized on the stack. Spatial inertias
//! are kept in a compact form (mass, first moment, rotational inertia: 10
//! numbers) and no 6×6 matrix is formed; [`RobotModel::dynamics`] holds 52
//! numbers per body (about 3.5 KB for `N = 17` in `f32`), a frame Jacobian
//! walks the frame's chain with no per-body storage.

use nalgebra::{Isometry3, SMatrix, SVector};

pub mod coriolis;
pub mod crba;
pub mod dynamics;
pub mod gravity;
mod integrate;
pub mod justin;
pub mod kinematics;
mod pass;
pub mod planar;
pub mod rnea;
mod spatial;
#[cfg(test)]
mod tests;
pub mod tree;
pub mod urdf;

pub use integrate::rk4_step;
pub use justin::{justin, JUSTIN, JUSTIN_Q0, LEFT_HAND, RIGHT_HAND};
pub use pass::Pass;
pub use planar::{planar_arm, PLANAR_ARM, TCP};
pub use tree::{BodyDesc, FrameDesc, JointKind, KinematicTree, Placement, TreeDesc};

use crate::{Error, Real};

/// The joint-space dynamics terms at one state `(q, q̇)`.
///
/// Units: `mass` in kg·m² (revolute) / kg (prismatic) and mixed; `coriolis` in
/// the units of `mass` per second; `gravity` in N·m / N; `potential` in J.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Dynamics<T: Real, const N: usize> {
    /// Mass matrix `M(q)`, symmetric positive definite.
    pub mass: SMatrix<T, N, N>,
    /// Coriolis/centrifugal matrix `C(q, q̇)` with `Ṁ = C + Cᵀ`.
    pub coriolis: SMatrix<T, N, N>,
    /// Gravity torque `g(q)`.
    pub gravity: SVector<T, N>,
    /// Potential energy of gravity `U(q)` \[J\], with `g = ∂U/∂q`
    /// ([`RobotModel::potential_energy`]).
    pub potential: T,
}

impl<T: Real, const N: usize> Default for Dynamics<T, N> {
    fn default() -> Self {
        Self {
            mass: SMatrix::identity(),
            coriolis: SMatrix::zeros(),
            gravity: SVector::zeros(),
            potential: T::zero(),
        }
    }
}

impl<T: Real, const N: usize> Dynamics<T, N> {
    /// Checks that every entry is finite.
    pub fn check_finite(&self) -> Result<(), Error> {
        use crate::error::Quantity;
        if !crate::linalg::all_finite_slice(self.mass.as_slice()) {
            return Err(Error::NonFinite(Quantity::MassMatrix));
        }
        if !crate::linalg::all_finite_slice(self.coriolis.as_slice()) {
            return Err(Error::NonFinite(Quantity::Coriolis));
        }
        if !(crate::linalg::all_finite_slice(self.gravity.as_slice()) && self.potential.is_finite())
        {
            return Err(Error::NonFinite(Quantity::Gravity));
        }
        Ok(())
    }
}

/// Joint-space dynamics of a robot with `N` joints.
///
/// Implementations must return a Coriolis matrix with `Ṁ = C + Cᵀ` (not just
/// any factorisation of the vector `C q̇`), and must return an error rather than
/// non-finite values for non-finite `q`, `q̇`.
pub trait RobotModel<T: Real, const N: usize> {
    /// Mass matrix `M(q)`.
    fn mass_matrix(&self, q: &SVector<T, N>, out: &mut SMatrix<T, N, N>) -> Result<(), Error>;

    /// Christoffel-consistent Coriolis matrix `C(q, q̇)` (`Ṁ = C + Cᵀ`).
    fn coriolis_matrix(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error>;

    /// Gravity torque `g(q)`.
    fn gravity(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error>;

    /// Potential energy of gravity `U(q)` \[J\], whose gradient is the
    /// gravity torque: `∂U/∂q = g(q)` (up to a constant of the model's
    /// choosing). With the kinetic energy it gives the robot's energy
    /// balance, by which a momentum observer's estimate of the external
    /// work is confirmed ([`crate::observer`], docs/observer.md §1).
    fn potential_energy(&self, q: &SVector<T, N>) -> Result<T, Error>;

    /// All four terms at once; implementations may share work between them.
    fn dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
    ) -> Result<(), Error> {
        self.mass_matrix(q, &mut out.mass)?;
        self.coriolis_matrix(q, qd, &mut out.coriolis)?;
        self.gravity(q, &mut out.gravity)?;
        out.potential = self.potential_energy(q)?;
        Ok(())
    }

    /// [`RobotModel::dynamics`], then `then` with the [`Pass`] at `(q, q̇)`,
    /// through which the cycle's tasks read the model's forward pass instead
    /// of computing their frames again. The default hands over a pass with
    /// nothing computed ([`Pass::new`]); the kinematic tree hands over its
    /// links. Returns `then`'s result; `then` is not called if the model
    /// fails.
    fn dynamics_with(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
        then: &mut dyn FnMut(&Pass<'_, T, N>) -> Result<(), Error>,
    ) -> Result<(), Error> {
        self.dynamics(q, qd, out)?;
        then(&Pass::new(q, qd))
    }
}

/// Index of a frame (TCP, hand) attached to a body of a model.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameId(pub u8);

/// Kinematics of named frames, as Cartesian tasks need them.
pub trait FrameKinematics<T: Real, const N: usize> {
    /// Pose of `frame` in the world frame at `q`.
    fn frame_pose(&self, frame: FrameId, q: &SVector<T, N>) -> Result<Isometry3<T>, Error>;

    /// World-aligned frame Jacobian `J(q)` (rows 0–2: linear velocity of the
    /// frame origin in m/s per joint rate; rows 3–5: angular velocity in rad/s)
    /// and its time derivative `J̇(q, q̇)` along `q̇`.
    ///
    /// `J̇` is linear in `q̇`, so with `q̇ = e_k` it yields `∂J/∂q_k`.
    fn frame_jacobian(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<(), Error>;

    /// Pose, Jacobian and `J̇` of `frame` at the state of `at` (what a
    /// Cartesian task needs each cycle); the default calls
    /// [`FrameKinematics::frame_pose`] and [`FrameKinematics::frame_jacobian`],
    /// models may share one pass (the kinematic tree reads the frame off the
    /// pass of [`RobotModel::dynamics_with`] when `at` carries it).
    fn frame_pose_jacobian(
        &self,
        frame: FrameId,
        at: &Pass<'_, T, N>,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<Isometry3<T>, Error> {
        let pose = self.frame_pose(frame, at.q())?;
        self.frame_jacobian(frame, at.q(), at.qd(), j, jdot)?;
        Ok(pose)
    }

    /// The frame Jacobian `J(q)` and all its partial derivatives
    /// `partials[k] = ∂J/∂q_k` (used by gradient tasks such as the
    /// manipulability measure).
    ///
    /// The default makes `N + 1` calls of [`FrameKinematics::frame_jacobian`]
    /// (`∂J/∂q_k = J̇(q, e_k)`); models with more structure override it.
    fn frame_jacobian_partials(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        j: &mut SMatrix<T, 6, N>,
        partials: &mut [SMatrix<T, 6, N>; N],
    ) -> Result<(), Error> {
        let mut e = SVector::<T, N>::zeros();
        let mut unused = SMatrix::<T, 6, N>::zeros();
        self.frame_jacobian(frame, q, &e, j, &mut unused)?;
        for (k, dj) in partials.iter_mut().enumerate() {
            if let Some(ek) = e.get_mut(k) {
                *ek = T::one();
            }
            self.frame_jacobian(frame, q, &e, &mut unused, dj)?;
            e.fill(T::zero());
        }
        Ok(())
    }

    /// The frame Jacobian `J(q)` and the chain rule through it: with the
    /// weights `W = weights(J)` (e.g. `W = ∂φ/∂J` of a scalar function `φ(J)`
    /// such as the manipulability), the gradient of `⟨W, J(q)⟩` at fixed `W`,
    ///
    /// ```text
    /// out_k = Σ_{r,c} W_rc (∂J/∂q_k)_rc.
    /// ```
    ///
    /// `weights` sees `J` once; when it returns `None` (e.g. `φ` is not
    /// differentiable there) `out` is not written and the result is
    /// `Ok(false)`, otherwise `Ok(true)`.
    ///
    /// At the configuration `at.q()` (`q̇` is not used).
    ///
    /// The default contracts [`FrameKinematics::frame_jacobian_partials`]
    /// (`N` matrices of partials on the stack); models with more structure
    /// override it.
    fn frame_jacobian_gradient(
        &self,
        frame: FrameId,
        at: &Pass<'_, T, N>,
        weights: &mut dyn FnMut(&SMatrix<T, 6, N>) -> Option<SMatrix<T, 6, N>>,
        out: &mut SVector<T, N>,
    ) -> Result<bool, Error> {
        let mut j = SMatrix::<T, 6, N>::zeros();
        let mut partials = [SMatrix::<T, 6, N>::zeros(); N];
        self.frame_jacobian_partials(frame, at.q(), &mut j, &mut partials)?;
        let Some(w) = weights(&j) else {
            return Ok(false);
        };
        for (o, dj) in out.as_mut_slice().iter_mut().zip(partials.iter()) {
            *o = w.dot(dj);
        }
        Ok(true)
    }
}
