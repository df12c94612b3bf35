//! What the zero-order hold changes in `step` (docs/tanks.md §9): the held
//! spring acts where its own force moves the level by mid-period, and the
//! held decoupling torque's lengthening of `q̇` is removed, and the torque
//! itself limited where the period cannot follow its turn.
//!
//! **The spring at the force's midpoint.** A spring force held over the
//! period is not the spring's integral: from `x̂` it delivers
//! `W = −G(x̂)ᵀ δ` while the potential changes by `G(x̂)ᵀ δ + ½ δᵀ K δ`, so the
//! storage rises by the hold error `½ δᵀ K δ` (`δ` the period's change of
//! `x̂`). While the level moves, its damping pays that (`h κᵀ D κ` against
//! `½ h² κᵀ K κ`, and `D ≻ ½ h K` for any sensible rate). From rest it does
//! not: `κ = 0`, the damping gives nothing, and the force alone moves the
//! level by `δ ≈ ½ h² J̄ M⁻¹ J̄ᵀ F`, whose hold error `⅛ h⁴ Fᵀ A K A F`
//! (`A = J̄ M⁻¹ J̄ᵀ`) is generated energy where the tank is empty (the
//! Justin-like level 2 after a reference step: 3.8e-6 J at 1 kHz, 9.6e-4 J at
//! 250 Hz). So the spring is evaluated half-way along that motion:
//!
//! ```text
//! δ̂_i = ½ h² J̄_i M⁻¹ J̄_iᵀ F_i⁰,     F_i⁰ = −G_i(x̂_i) − D_i x̂̇_i   (16)
//! F_i = −G_i(x̂_i + ½ δ̂_i) − D_i x̂̇_i
//! ```
//!
//! on every level with a tank (not on level 1, which has none and only
//! reports what it gains: there it would halve the figure at the cost of a
//! second evaluation of its spring, 17 k instructions per step on the
//! Justin-like hands). For a
//! linear spring,
//! `W + ΔV = ½ (δ − δ̂)ᵀ K δ`: from rest only the prediction error remains,
//! of order `h⁵`. The force changes by `O(h²)`: `¼ h² K A F⁰`. `V_i` and the
//! tank's flow stay those of the sample. (Predicting the velocity part
//! `h x̂̇` too, the classic half-period lead, removes no more of this
//! figure and made a near-singular campaign case worse: seed 10 of
//! `tests/singularities`, sampled, torque peak 2.8 → 14× its start.)
//!
//! **The held decoupling torque.** `τ_μ` is workless at the sample
//! (`q̇_kᵀ τ_μ,k = 0`), but held over the period it accelerates the robot
//! by `h M⁻¹ τ_μ`, perpendicular (in the metric `M`) to `q̇_k`: like any
//! explicit step of a gyroscopic force it lengthens the velocity, by the
//! kinetic energy
//!
//! ```text
//! w_k = ½ h² τ_μ,kᵀ M⁻¹ τ_μ,k ≥ 0        [J]     (Diagnostics::decoupling_hold)
//! ```
//!
//! per period. Towards an algorithmic singularity `τ_μ` carries `J̄̇` and
//! `Λ̇`, which grow like `|q̇|/c`, and there `w` feeds on itself: more
//! kinetic energy, a larger `τ_μ`, a larger `w`. It is removed where it
//! arises, with a damping along the momentum `M q̇`,
//!
//! ```text
//! τ_h = −(γ/h) M q̇,     (1 − γ)² = 1 − w/T,   γ = (w/T) / (1 + √(1 − w/T)) ∈ [0, 1]
//! ```
//!
//! (`T = ½ q̇ᵀ M q̇`; `γ = 1` for `w ≥ T`): the velocity
//! `(1 − γ) q̇ + h M⁻¹ τ_μ` predicted for the end of the period has the
//! kinetic energy `T` that `q̇` had (`M` held, `τ_μ` alone). Because
//! `M q̇ = Σ_i J̄_iᵀ Λ_i κ_i` (the levels' momenta), `τ_h` damps every level
//! in its own task coordinates by the same fraction `γ ≈ ½ (h ω_μ)²`,
//! `ω_μ² = τ_μᵀ M⁻¹ τ_μ / 2T`, and couples none: the hierarchy is unchanged.
//! Its work is negative and belongs to no level's port: it lands in the
//! levels' kinetic leaks, where the leak of `τ_μ` it cancels lands too.
//!
//! **Where the period cannot follow.** The compensation predicts the end
//! of the period from the held `τ_μ`; it is exact only while the period
//! resolves the turn, `h ω_μ ≪ 1` (`w/T = (h ω_μ)²`). Where an arm sweeps
//! through a singular configuration within a few periods (planar campaign
//! seed 19 at 1 kHz: `c₄` 0.73 → 0.015 in 4 ms at `T` ≈ 10 J), `w` exceeded
//! `T` itself, which no damping along `M q̇` can remove (`γ = 1` stops the
//! robot and `h M⁻¹ τ_μ` alone still carries `w > T`). The held `τ_μ` is
//! then limited to the turn the period can follow,
//!
//! ```text
//! s = min(1, ½ / (h ω_μ)) = min(1, √(T / 4w)),   τ_μ ← s τ_μ,   w ← s² w ≤ ¼ T
//! ```
//!
//! (`Diagnostics::decoupling_scale`; `h ω_μ ≤ ½`, `γ ≤ 0.134`). `s τ_μ` is
//! still workless at the sample; what the levels then exchange, which the
//! full `τ_μ` would have kept apart, is in their kinetic leaks, which the
//! measured booking charges to the tanks like any other.
//!
//! **Where.** Both apply in [`Controller::step`] under the tank policies
//! with a measured booking ([`Accounting::Port`], [`Accounting::Storage`]).
//! [`Accounting::Euler`] (the paper's sampled law), the classical law and
//! [`Controller::evaluate`] (continuous time, nothing is held) use neither.

use nalgebra::SVector;

use super::{Accounting, ControlLevels, Controller, Policy};
use crate::error::{Error, Quantity};
use crate::hierarchy::Level;
use crate::linalg::Cholesky;
use crate::model::RobotModel;
use crate::Real;

/// What a level's law needs under zero-order hold (`step` with
/// [`Controller::compensates_hold`]): the period, the Cholesky factor of
/// `M`, and the level's share of what the global tank owes.
#[derive(Copy, Clone)]
pub struct Held<'a, T: Real, const N: usize> {
    pub(super) h: T,
    pub(super) chol: &'a Cholesky<T, N>,
    /// Under the global tank, a level `i ≥ 2`'s share of its debt,
    /// `D_g T_i / Σ_{j≥2} T_j` \[J\], which the level's damping pays back
    /// as a local tank level's own debt (docs/tanks.md §9, "The global
    /// tank's debt"); 0 otherwise.
    pub(super) owed: T,
}

/// The fraction `γ ∈ [0, 1]` by which trimming a velocity of kinetic
/// energy `kinetic` to `(1 − γ)` times itself removes `removed` of it,
/// `(1 − γ)² = 1 − removed/kinetic` (`γ = 1` for `removed ≥ kinetic`; 0
/// for nothing to remove or no motion).
pub(super) fn trim<T: Real>(removed: T, kinetic: T) -> T {
    if !(removed > T::zero() && kinetic > T::zero()) {
        return T::zero();
    }
    let x = removed / kinetic;
    if x >= T::one() {
        T::one()
    } else {
        x / (T::one() + (T::one() - x).sqrt())
    }
}

/// How far the held force `F_i⁰` of (16) alone moves level `i` over the
/// period, `δ̂_i = ½ h² J̄_i M⁻¹ J̄_iᵀ F_i⁰` (module doc). Above the last
/// level `J̄_i M⁻¹ J̄_iᵀ = Λ_i⁻¹`, so `δ̂_i = ½ h² Λ_i⁻¹ F_i⁰` by an
/// `m_i × m_i` solve with the level's inertia; on the last level (which
/// has no `Λ`) from `J̄_i` and the factor of `M`.
pub(super) fn force_motion<T: Real, const N: usize, const M: usize>(
    level: &Level<T, N, M>,
    chol: &Cholesky<T, N>,
    force: &SVector<T, M>,
    h: T,
) -> SVector<T, M> {
    let two = T::one() + T::one();
    let scale = h * h / two;
    if let Some(lambda) = level.lambda() {
        // A one-dimensional level: a division by its inertia.
        let one_dim = lambda
            .get((0, 0))
            .copied()
            .filter(|l| M == 1 && *l > T::zero());
        if let Some(l) = one_dim {
            return force * (scale / l);
        }
        if let Some(c) = Cholesky::new(lambda) {
            return c.solve(force) * scale;
        }
    }
    let mut a = level.projected_torque(force);
    chol.solve_mut(&mut a);
    level.jbar() * a * scale
}

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// Whether [`Controller::step`] compensates the hold (a tank policy
    /// with a measured booking): springs at their force's midpoint, `τ_h`.
    pub(super) fn compensates_hold(&self) -> bool {
        !matches!(self.policy, Policy::Classical) && self.accounting != Accounting::Euler
    }

    /// The hold compensation of this evaluation (module doc), from the
    /// decomposition's `τ_μ` and Cholesky factor of `M`.
    pub(super) fn hold_compensation(
        &self,
        qd: &SVector<T, N>,
        h: T,
    ) -> Result<HoldCompensation<T, N>, Error> {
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
        let (work, scale) = follow(w.max(T::zero()), kinetic);
        Ok(HoldCompensation {
            damping: momentum * (-trim(work, kinetic) / h),
            work,
            scale,
        })
    }
}

/// What [`Controller::hold_compensation`] gives one evaluation.
pub(super) struct HoldCompensation<T: Real, const N: usize> {
    /// `τ_h = −(γ/h) M q̇` \[N·m\].
    pub(super) damping: SVector<T, N>,
    /// The held `s τ_μ`'s work `s² w` \[J\] that `τ_h` removes.
    pub(super) work: T,
    /// The fraction `s ∈ [0, 1]` of `τ_μ` that is held.
    pub(super) scale: T,
}

impl<T: Real, const N: usize> HoldCompensation<T, N> {
    /// Nothing held (continuous time, `Accounting::Euler`, the classical
    /// law): no `τ_h`, all of `τ_μ`.
    pub(super) fn none() -> Self {
        Self {
            damping: SVector::zeros(),
            work: T::zero(),
            scale: T::one(),
        }
    }
}

/// The largest share of the kinetic energy `T` the held decoupling may add
/// per period, `w/T = (h ω_μ)² ≤ ¼`: it turns `q̇` (in the metric `M`) by
/// at most ½ rad (module doc).
const MOST_TURN_SQUARED: f64 = 0.25;

/// The held decoupling's work `s² w` and scale `s = min(1, √(T / 4w))`
/// from its unlimited work `w ≥ 0` and the kinetic energy `kinetic` (module
/// doc; `s = 0` for `w > 0` at rest).
pub(super) fn follow<T: Real>(w: T, kinetic: T) -> (T, T) {
    let most = kinetic * nalgebra::convert::<f64, T>(MOST_TURN_SQUARED);
    if w <= most {
        (w, T::one())
    } else {
        (most, (most / w).sqrt())
    }
}
