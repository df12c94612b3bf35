//! Mass matrix by the composite-rigid-body algorithm (CRBA).
//!
//! With world-coordinate spatial quantities (see [`super::tree`]) the kinetic
//! energy is `T = ½ Σ_b v_bᵀ I_b v_b`, `v_b = Σ_{j ⪯ b} S_j q̇_j`, hence
//!
//! ```text
//! M_ij = S_jᵀ I^C_i S_i   for j ⪯ i (j = i or an ancestor of i),   M_ji = M_ij,
//! M_ij = 0                otherwise,
//! I^C_i = Σ_{k in subtree(i)} I_k        (composite spatial inertia)
//! ```
//!
//! Because all spatial vectors share world coordinates, no transforms are
//! needed between bodies. The inertias are kept in their compact form
//! `I = [[J, [h]×], [[h]×ᵀ, m 1]]` (mass, first moment, rotational inertia
//! about the world origin: 10 numbers, closed under the subtree sums), so
//! `F_i = I^C_i S_i = (J ω + h × v_O, m v_O + ω × h)` costs 24 multiply-adds,
//! and each ancestor pair one 6-dot product `S_j · F_i`. The sums run over
//! the ancestors of each body (parent links), never over all `N²` pairs.
//! Units: kg·m² (revolute–revolute), kg·m (mixed), kg (prismatic–prismatic).

use nalgebra::{SMatrix, SVector};

use super::tree::{KinematicTree, Link};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Mass matrix `M(q)` (CRBA), symmetric positive definite for a proper tree.
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn crba_mass_matrix(
        &self,
        q: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.links(q, None, &mut links)?;
        self.joint_space(&links, Some(out), None, None);
        Ok(())
    }
}
