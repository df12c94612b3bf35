//! Gravity torque `g(q) = ∂V/∂q = −Σ_b J_{com,b}ᵀ m_b g_vec`.
//!
//! The gravity force on body `b` is, as a spatial force at the world origin,
//! `W_b = (c_b × m_b g_vec, m_b g_vec)` (`c_b` the world centre of mass), and
//! joint `i` moves `c_b` with velocity `v_O + ω × c_b` per unit rate, so
//!
//! ```text
//! g_i = −S_iᵀ W^C_i,      W^C_i = Σ_{b in subtree(i)} W_b.
//! ```
//!
//! Units: N·m (revolute), N (prismatic).

use nalgebra::{SVector, Vector6};

use super::tree::{Kin, KinematicTree};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Gravity torque from the kinematic pass.
    pub(crate) fn gravity_from(&self, k: &Kin<T, N>, out: &mut SVector<T, N>) {
        let mut w: [Vector6<T>; N] = core::array::from_fn(|i| {
            let f = self.gravity * self.mass[i];
            let n = self.com_world(k, i).cross(&f);
            Vector6::new(n.x, n.y, n.z, f.x, f.y, f.z)
        });
        self.accumulate(&mut w);
        for i in 0..N {
            out[i] = -k.s[i].dot(&w[i]);
        }
    }

    /// Gravity torque `g(q)` (N·m / N).
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn gravity_torque(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error> {
        let k = self.kin(q, None)?;
        self.gravity_from(&k, out);
        Ok(())
    }
}
