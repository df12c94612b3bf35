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
use super::{Dynamics, RobotModel};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> RobotModel<T, N> for KinematicTree<T, N, F> {
    fn mass_matrix(&self, q: &SVector<T, N>, out: &mut SMatrix<T, N, N>) -> Result<(), Error> {
        self.crba_mass_matrix(q, out)
    }

    fn coriolis_matrix(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        self.coriolis_matrix_of(q, qd, out)
    }

    fn gravity(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error> {
        self.gravity_torque(q, out)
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
        Ok(())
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
}
