//! Mass matrix by the composite-rigid-body algorithm (CRBA).
//!
//! With world-coordinate spatial quantities (see [`super::tree`]) the kinetic
//! energy is `T = ½ Σ_b v_bᵀ I_b v_b`, `v_b = Σ_{j ⪯ b} S_j q̇_j`, hence
//!
//! ```text
//! M_ij = S_iᵀ I^C_i S_j   for j ⪯ i (j = i or an ancestor of i),   M_ji = M_ij,
//! M_ij = 0                otherwise,
//! I^C_i = Σ_{k in subtree(i)} I_k        (composite spatial inertia)
//! ```
//!
//! Because all spatial vectors share world coordinates, no transforms are
//! needed between bodies: the cost is one 6×6·6 product per body plus one
//! 6-dot product per ancestor pair. Units: kg·m² (revolute–revolute), kg·m
//! (mixed), kg (prismatic–prismatic).

use nalgebra::{Matrix6, SMatrix, SVector};

use super::tree::{Kin, KinematicTree};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// World spatial inertias `I_k` of all bodies (kg, kg·m, kg·m²).
    pub(crate) fn spatial_inertias(&self, k: &Kin<T, N>) -> [Matrix6<T>; N] {
        core::array::from_fn(|i| self.spatial_inertia(k, i))
    }

    /// Composite inertias `I^C_i = Σ_{k in subtree(i)} I_k` from the body inertias.
    pub(crate) fn composite(&self, inertias: &[Matrix6<T>; N]) -> [Matrix6<T>; N] {
        let mut ic = *inertias;
        self.accumulate(&mut ic);
        ic
    }

    /// CRBA from the kinematic pass and the composite inertias.
    pub(crate) fn crba(&self, k: &Kin<T, N>, ic: &[Matrix6<T>; N], out: &mut SMatrix<T, N, N>) {
        out.fill(T::zero());
        for i in 0..N {
            let f = ic[i] * k.s[i];
            for j in 0..=i {
                if self.support[i][j] {
                    let mij = k.s[j].dot(&f);
                    out[(i, j)] = mij;
                    out[(j, i)] = mij;
                }
            }
        }
    }

    /// Mass matrix `M(q)` (CRBA), symmetric positive definite for a proper tree.
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn crba_mass_matrix(
        &self,
        q: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        let k = self.kin(q, None)?;
        let ic = self.composite(&self.spatial_inertias(&k));
        self.crba(&k, &ic, out);
        Ok(())
    }
}
