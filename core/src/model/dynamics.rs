//! [`RobotModel`] for the kinematic tree, and forward dynamics.
//!
//! [`RobotModel::dynamics`] shares one kinematic pass and one set of composite
//! inertias between `M` ([`super::crba`]), `C` ([`super::coriolis`]) and `g`
//! ([`super::gravity`]). Forward dynamics solves
//!
//! ```text
//! q̈ = M(q)⁻¹ ( τ + τ_ext − C(q, q̇) q̇ − g(q) )
//! ```
//!
//! by a Cholesky factorisation of `M`.

use nalgebra::{SMatrix, SVector};

use super::tree::KinematicTree;
use super::{Dynamics, FrameId, RobotModel};
use crate::error::Quantity;
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> RobotModel<T, N> for KinematicTree<T, N, F> {
    fn mass_matrix(&self, q: &SVector<T, N>, out: &mut SMatrix<T, N, N>) -> Result<(), Error> {
        self.crba_mass_matrix(q, out)?;
        finite(out.as_slice().iter(), Quantity::MassMatrix)
    }

    fn coriolis_matrix(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        self.coriolis_matrix_of(q, qd, out)?;
        finite(out.as_slice().iter(), Quantity::Coriolis)
    }

    fn gravity(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error> {
        self.gravity_torque(q, out)?;
        finite(out.as_slice().iter(), Quantity::Gravity)
    }

    fn dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
    ) -> Result<(), Error> {
        let k = self.kin(q, Some(qd))?;
        let inertias = self.spatial_inertias(&k);
        let ic = self.composite(&inertias);
        self.crba(&k, &ic, &mut out.mass);
        self.coriolis(&k, &inertias, &ic, &mut out.coriolis);
        self.gravity_from(&k, &mut out.gravity);
        out.check_finite()
    }
}

/// `Ok` if every value is finite, else `Error::NonFinite(quantity)` (finite but
/// huge inputs can overflow; no NaN or infinity ever leaves the model).
pub(crate) fn finite<'a, T: Real>(
    mut values: impl Iterator<Item = &'a T>,
    quantity: Quantity,
) -> Result<(), Error> {
    if values.all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite(quantity))
    }
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Forward dynamics `q̈ = M⁻¹ (τ + τ_ext − C q̇ − g)` (rad/s², m/s²).
    ///
    /// Errors: `Error::NonFinite` for non-finite `q`, `q̇`;
    /// `Error::NonFinite(Quantity::Torque)` for non-finite `τ`, `τ_ext`;
    /// `Error::MassMatrixNotPositiveDefinite` when the Cholesky factorisation fails.
    pub fn forward_dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        tau: &SVector<T, N>,
        tau_ext: &SVector<T, N>,
    ) -> Result<SVector<T, N>, Error> {
        if !tau.iter().chain(tau_ext.iter()).all(|x| x.is_finite()) {
            return Err(Error::NonFinite(crate::error::Quantity::Torque));
        }
        let mut d = Dynamics::default();
        self.dynamics(q, qd, &mut d)?;
        let rhs = tau + tau_ext - d.coriolis * qd - d.gravity;
        let chol = d
            .mass
            .cholesky()
            .ok_or(Error::MassMatrixNotPositiveDefinite)?;
        let qdd = chol.solve(&rhs);
        if qdd.iter().all(|x| x.is_finite()) {
            Ok(qdd)
        } else {
            Err(Error::MassMatrixNotPositiveDefinite)
        }
    }

    /// One cycle's model terms at once: `M`, `C`, `g` and, for each of the `K`
    /// frames `frames[k]`, the world-aligned Jacobian `jac[k]` and its time
    /// derivative `jac_dot[k]` (see [`crate::model::FrameKinematics`]), sharing a
    /// single kinematic pass.
    ///
    /// Errors: as [`RobotModel::dynamics`] and
    /// [`crate::model::FrameKinematics::frame_jacobian`].
    pub fn dynamics_and_jacobians<const K: usize>(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
        frames: &[FrameId; K],
        jac: &mut [SMatrix<T, 6, N>; K],
        jac_dot: &mut [SMatrix<T, 6, N>; K],
    ) -> Result<(), Error> {
        let k = self.kin(q, Some(qd))?;
        let inertias = self.spatial_inertias(&k);
        let ic = self.composite(&inertias);
        self.crba(&k, &ic, &mut out.mass);
        self.coriolis(&k, &inertias, &ic, &mut out.coriolis);
        self.gravity_from(&k, &mut out.gravity);
        out.check_finite()?;
        for ((f, j), jd) in frames.iter().zip(jac.iter_mut()).zip(jac_dot.iter_mut()) {
            self.frame_jacobian_from(&k, *f, j, jd)?;
            finite(j.iter().chain(jd.iter()), Quantity::Jacobian)?;
        }
        Ok(())
    }
}
