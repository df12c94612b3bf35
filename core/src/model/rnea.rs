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

use nalgebra::{SVector, Vector3};

use super::spatial::Sv;
use super::tree::{KinematicTree, Link};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Inverse dynamics `τ = RNEA(q, q̇, q̈) = M q̈ + C q̇ + g` (N·m / N) into
    /// `out`.
    ///
    /// Errors: `Error::NonFinite` for non-finite `q` or `q̇`; a non-finite `q̈`
    /// is reported as `Error::NonFinite(Quantity::Velocity)`; an overflowing
    /// result as `Error::NonFinite(Quantity::Torque)`. On error `out` is
    /// unchanged.
    pub fn inverse_dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        qdd: &SVector<T, N>,
        out: &mut SVector<T, N>,
    ) -> Result<(), Error> {
        if !qdd.iter().all(|x| x.is_finite()) {
            return Err(Error::NonFinite(crate::error::Quantity::Velocity));
        }
        let mut links = [Link::zero(); N];
        self.links(q, Some(qd), &mut links)?;
        let a_world = Sv {
            a: Vector3::zeros(),
            l: -self.gravity,
        };
        let mut acc = [Sv::zero(); N];
        let mut f = [Sv::zero(); N];
        for (i, ((l, b), (&qddi, &qdi))) in links
            .iter()
            .zip(self.bodies.iter())
            .zip(qdd.as_slice().iter().zip(qd.as_slice().iter()))
            .enumerate()
        {
            let a_p = b
                .parent
                .and_then(|p| acc.get(p).copied())
                .unwrap_or(a_world);
            let ai = a_p.add_scaled(&l.s, qddi).add_scaled(&l.sdot, qdi);
            let inertia = Self::body_inertia(b, l);
            let mut fi = inertia.apply(&ai);
            fi += &l.v.cross_force(&inertia.apply(&l.v));
            if let (Some(a), Some(fs)) = (acc.get_mut(i), f.get_mut(i)) {
                *a = ai;
                *fs = fi;
            }
        }
        self.accumulate(&mut f);
        let mut tau = SVector::<T, N>::zeros();
        for (t, (l, fc)) in tau
            .as_mut_slice()
            .iter_mut()
            .zip(links.iter().zip(f.iter()))
        {
            *t = l.s.dot(fc);
        }
        super::dynamics::finite(tau.as_slice().iter(), crate::error::Quantity::Torque)?;
        *out = tau;
        Ok(())
    }
}
