//! The held decoupling torque and its compensation (docs/tanks.md §9).
//!
//! `τ_μ` is workless at the sample (`q̇_kᵀ τ_μ,k = 0`), but held over the
//! period it accelerates the robot by `h M⁻¹ τ_μ`, perpendicular (in the
//! metric `M`) to `q̇_k`: like any explicit step of a gyroscopic force it
//! lengthens the velocity, by the kinetic energy
//!
//! ```text
//! w_k = ½ h² τ_μ,kᵀ M⁻¹ τ_μ,k ≥ 0        [J]     (Diagnostics::decoupling_hold)
//! ```
//!
//! per period. It grows like `|q̇|⁴ / c²` towards an algorithmic singularity
//! (`τ_μ` carries `J̄̇` and `Λ̇`), and there, at a rate that resolves the
//! rest of the motion, it feeds on itself: more kinetic energy, a larger
//! `τ_μ`, a larger `w`. The compensation removes it where it arises, with a
//! damping along the momentum `M q̇`,
//!
//! ```text
//! τ_h = −(γ/h) M q̇,     (1 − γ)² = 1 − w/T,   γ = (w/T) / (1 + √(1 − w/T)) ∈ [0, 1]
//! ```
//!
//! (`T = ½ q̇ᵀ M q̇`; `γ = 1` for `w ≥ T`): the velocity `(1 − γ) q̇ + h M⁻¹ τ_μ`
//! at the end of the period then has the kinetic energy `T` it had, to the
//! order `h²` of the prediction (`M` held, `τ_μ` alone). Because
//! `M q̇ = Σ_i J̄_iᵀ Λ_i κ_i` (the levels' momenta), `τ_h` damps every level
//! in its own task coordinates by the same fraction `γ` and couples none:
//! the hierarchy is unchanged, only the speed of every level is trimmed by
//! `γ ≈ ½ (h ω_μ)²`, `ω_μ² = τ_μᵀ M⁻¹ τ_μ / 2T`. Its work is negative and is
//! not any level's port: it lands in the levels' kinetic leaks, where the
//! leak of `τ_μ` it cancels lands too. Applied by [`Controller::step`] with a
//! measured booking ([`Accounting::Port`], [`Accounting::Storage`]) under
//! the tank policies; [`Accounting::Euler`] (the paper's sampled law), the
//! classical law and [`Controller::evaluate`] do not apply it.

use nalgebra::SVector;

use super::{Accounting, ControlLevels, Controller, Policy};
use crate::error::{Error, Quantity};
use crate::model::RobotModel;
use crate::Real;

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// Whether [`Controller::step`] compensates the hold of `τ_μ` (a tank
    /// policy with a measured booking).
    pub(super) fn compensates_hold(&self) -> bool {
        !matches!(self.policy, Policy::Classical) && self.accounting != Accounting::Euler
    }

    /// The hold compensation `τ_h = −(γ/h) M q̇` of this evaluation and the
    /// predicted hold work `w = ½ h² τ_μᵀ M⁻¹ τ_μ` \[J\] it removes, from the
    /// decomposition's `τ_μ` and Cholesky factor of `M` (module doc).
    pub(super) fn hold_compensation(
        &self,
        qd: &SVector<T, N>,
        h: T,
    ) -> Result<(SVector<T, N>, T), Error> {
        let tau_mu = self.hierarchy.tau_mu();
        let mut a = *tau_mu;
        self.hierarchy.mass_cholesky().solve_mut(&mut a);
        let two = T::one() + T::one();
        let w = h * h * tau_mu.dot(&a) / two;
        let momentum = self.dynamics.mass * qd;
        let kinetic = qd.dot(&momentum) / two;
        if !(w.is_finite() && kinetic.is_finite()) {
            return Err(Error::NonFinite(Quantity::Torque));
        }
        if !(w > T::zero() && kinetic > T::zero()) {
            return Ok((SVector::zeros(), w.max(T::zero())));
        }
        let x = w / kinetic;
        let gamma = if x >= T::one() {
            T::one()
        } else {
            x / (T::one() + (T::one() - x).sqrt())
        };
        Ok((momentum * (-gamma / h), w))
    }
}
