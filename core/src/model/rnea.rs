//! Inverse dynamics by the recursive Newton–Euler algorithm (RNEA).
//!
//! In world coordinates (see [`super::tree`]), with gravity entered as a
//! fictitious acceleration of the world, `a_world = (0, −g_vec)`:
//!
//! ```text
//! forward:   a_i = a_parent + S_i q̈_i + Ṡ_i q̇_i
//!            f_i = I_i a_i + v_i ×* (I_i v_i)
//! backward:  f^C_i = f_i + Σ_{children c} f^C_c,     τ_i = S_iᵀ f^C_i
//! ```
//!
//! so that `τ = M(q) q̈ + C(q, q̇) q̇ + g(q)` (N·m / N).

use nalgebra::{SVector, Vector6};

use super::tree::{cross_force, KinematicTree};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Inverse dynamics `τ = RNEA(q, q̇, q̈) = M q̈ + C q̇ + g` (N·m / N).
    ///
    /// Errors: `Error::NonFinite` for non-finite `q` or `q̇`; a non-finite `q̈`
    /// is reported as `Error::NonFinite(Quantity::Velocity)`; an overflowing
    /// result as `Error::NonFinite(Quantity::Torque)`.
    pub fn inverse_dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        qdd: &SVector<T, N>,
    ) -> Result<SVector<T, N>, Error> {
        if !qdd.iter().all(|x| x.is_finite()) {
            return Err(Error::NonFinite(crate::error::Quantity::Velocity));
        }
        let k = self.kin(q, Some(qd))?;
        let g = self.gravity;
        let a_world = Vector6::new(T::zero(), T::zero(), T::zero(), -g.x, -g.y, -g.z);
        let mut a = [Vector6::zeros(); N];
        let mut f = [Vector6::zeros(); N];
        for i in 0..N {
            let a_p = self.parent[i]
                .and_then(|p| a.get(p).copied())
                .unwrap_or(a_world);
            let ai = a_p + k.s[i] * qdd[i] + k.sdot[i] * qd[i];
            a[i] = ai;
            let inertia = self.spatial_inertia(&k, i);
            f[i] = inertia * ai + cross_force(&k.v[i], &(inertia * k.v[i]));
        }
        self.accumulate(&mut f);
        let tau = SVector::<T, N>::from_fn(|i, _| k.s[i].dot(&f[i]));
        super::dynamics::finite(tau.iter(), crate::error::Quantity::Torque)?;
        Ok(tau)
    }
}
