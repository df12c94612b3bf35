//! What a cycle returns: the torque and the energies (docs/tanks.md).

use nalgebra::SVector;

use super::MAX_LEVELS;
use crate::Real;

/// What one level reports per cycle (units: J, W, m or rad as the task).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LevelDiagnostics<T> {
    /// Level kinetic energy `T_i` \[J\].
    pub kinetic: T,
    /// Spring potential `V_i` \[J\] (at `x̂_i` where the level has a tank).
    pub potential: T,
    /// Local tank energy `E_i` \[J\], if the level has a local tank.
    pub tank: Option<T>,
    /// Storage `S_i = T_i + V_i + E_i` \[J\].
    pub storage: T,
    /// Clutch `β_i` (1 without tank).
    pub beta: T,
    /// Valve `α_i` (0 without tank).
    pub alpha: T,
    /// Task error `‖x_i − x_i^d‖` as the spring measures it.
    pub task_error: T,
    /// Deviation `‖x̂_i − x_i‖` (0 without tank).
    pub deviation: T,
    /// Port power `q̇ᵀ τ_i^p` \[W\].
    pub port_power: T,
    /// Potential rate `V̇_i = G_iᵀ x̂̇_i` (or `G_iᵀ ẋ_i`) \[W\].
    pub potential_rate: T,
    /// Tank rate `Ė_i` \[W\] of a local tank (0 otherwise).
    pub tank_rate: T,
    /// Flow towards the tank `p_i(β) = p0_i + β p1_i` \[W\] (0 without tank).
    pub tank_power: T,
    /// Energy the level delivered to the robot over the last period,
    /// `W_{i,k−1} = (τ^p_{i,k−1})ᵀ (q_k − q_{k−1})` \[J\] (0 unless
    /// [`Controller::step`](super::Controller::step) booked the period, docs/tanks.md §9).
    pub delivered: T,
    /// Kinetic energy the level received over the last period beyond what it
    /// delivered and beyond the joint-limit barrier's and the external
    /// torque's work on it,
    /// `T_{i,k} − T_{i,k−1} − W_{i,k−1} − W_{b,i,k−1} − W_ext,i` \[J\] (same condition).
    pub kinetic_leak: T,
    /// The joint-limit barrier's work on the level over the last period,
    /// `W_{b,i,k−1} = τ_{b,k−1}ᵀ Q_{i,k−1} (q_k − q_{k−1})` with
    /// `Q_i = Z_iᵀ J̄_i` (`Q_r = P_r`; `Σ_i W_{b,i} = W_b`,
    /// [`crate::barrier::BarrierDiagnostics::work`]) \[J\] (0 without a barrier;
    /// docs/tanks.md §9).
    pub barrier_work: T,
    /// The external torque's work on the level over the last period,
    /// `W_ext,i = τ_extᵀ Q_{i,k} (q_k − q_{k−1})` \[J\]
    /// ([`Controller::step_with_external`](super::Controller::step_with_external);
    /// 0 otherwise; `Σ_i W_ext,i = τ_extᵀ Δq`; docs/tanks.md §9).
    pub external_work: T,
    /// The part of this cycle's debit the local tank could not pay because it
    /// was empty, and the spring could not either (its `V_i` given up to 0,
    /// [`Self::spring_payment`]) \[J\] (≥ 0; energy the level generated, owed
    /// until its damping pays it back: [`Self::debt`]); under
    /// the global tank, 0 (the global tank books the total). On level 1, which
    /// has no tank, under a tank policy: what its storage `T_1 + σ_1 V_1`
    /// gained over the last period beyond what its spring could give up,
    /// i.e. only once `σ_1 = 0` ([`Self::spring_scale`]; docs/tanks.md §9,
    /// "Level 1").
    pub unpaid: T,
    /// What the level owes \[J\] (≥ 0; a level with a local tank): in
    /// sampled mode after this cycle's booking, the unpaid debits not yet
    /// paid back; its next credits pay it before they fill the tank, and
    /// while it is positive the level damps itself harder to pay it
    /// (`τ_d,i`, docs/tanks.md §9, "A debt, and the damping that pays
    /// it"). In continuous time, the kinetic energy mode switches handed it
    /// unpaid ([`Self::unpaid_transfer`]), carried in the state as `E_i −
    /// D_i` and paid back by the level's own damping (`Ė_i = p0_i`, `β_i =
    /// 0`) and by kinetic energy later switches take away
    /// (docs/singularities.md §3). Either way `S_i − debt` never rises.
    /// Positive only while the tank is empty. Level 1 (no tank) under a
    /// tank policy in sampled mode: what its softened spring (`σ_1 = 0`)
    /// could not pay, paid back by its losses and (under either policy) by
    /// the same extra damping (docs/tanks.md §9, "Level 1").
    pub debt: T,
    /// The fraction `s_i ∈ [0, 1]` of `τ_i^p` that [`Controller::step`](super::Controller::step)'s
    /// torque limits let through (1 without limits).
    pub torque_scale: T,
    /// Relative conditioning `c_i` of the level (levels above the last):
    /// `λ_min(J̄_i M⁻¹ J̄_iᵀ)` over the task's mean mobility
    /// `tr(J_i M⁻¹ J_iᵀ)/m_i` ([`crate::hierarchy::Level::relative_conditioning`]);
    /// below [`crate::hierarchy::NEAR_SINGULAR`] the level is near an
    /// algorithmic singularity.
    pub conditioning: Option<T>,
    /// Whether the level is active; an inactive (faded-out) level owns no
    /// motion and commands nothing (docs/singularities.md).
    pub active: bool,
    /// Kinetic energy \[J\] handed to this level by mode switches that
    /// neither its tank nor its spring could pay, summed since
    /// [`Controller::reset`](super::Controller::reset) (docs/singularities.md
    /// §3; 0 for a level that never received any).
    pub unpaid_transfer: T,
    /// Potential \[J\] the level's spring gave up to pay what its local tank
    /// could not (a mode switch's transfer; in [`Controller::step`](super::Controller::step)
    /// also an empty tank's debit): `x̂_i` was moved towards `x_i^d` by that
    /// much `V_i`, summed since the reset (docs/tanks.md §9, "An empty tank";
    /// also what the global tank could not pay; on level 1, which has no
    /// tank, what softening its spring gave up, [`Self::spring_scale`]).
    pub spring_payment: T,
    /// `σ_i ∈ [0, 1]`: the share of its spring a level without a tank
    /// (level 1, under a tank policy in [`Controller::step`](super::Controller::step)
    /// with a measured booking) holds and pulls with, `σ_i V_i`, `σ_i G_i`.
    /// What its storage gains over a period softens it, what it loses gives
    /// that back (docs/tanks.md §9, "Level 1"). 1 on every other level.
    pub spring_scale: T,
}

/// What the global tank reports per cycle.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GlobalDiagnostics<T> {
    /// Tank energy `E_g` \[J\].
    pub energy: T,
    /// Clutch `β` shared by the levels `i ≥ 2`.
    pub beta: T,
    /// Valve `α`.
    pub alpha: T,
    /// Total flow `Σ p_i(β)` \[W\].
    pub power: T,
    /// Tank rate `Ė_g` \[W\].
    pub rate: T,
    /// The part of this cycle's debit the global tank could not pay \[J\] (≥ 0).
    pub unpaid: T,
    /// What the global tank owes \[J\] (≥ 0; `step` only, docs/tanks.md §9
    /// "A debt"): its unpaid debits not yet paid back. `D_g > 0` only while
    /// `E_g = 0`; the total storage net of it, `S − D_g`, does not rise
    /// through a booking. While it is positive each level `i ≥ 2` damps
    /// its share `D_g T_i / Σ_{j≥2} T_j` away, as a local tank level its
    /// own debt (docs/tanks.md §9, "The global tank's debt").
    pub debt: T,
}

/// Everything a cycle reports.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Diagnostics<T> {
    /// Per level, highest priority first; entries past `count` are unused
    /// ([`Diagnostics::levels`] is the slice in use).
    pub(super) levels: [LevelDiagnostics<T>; MAX_LEVELS],
    /// Number of levels `r`.
    pub(super) count: usize,
    /// The global tank, under [`Policy::GlobalTank`](super::Policy::GlobalTank).
    pub global: Option<GlobalDiagnostics<T>>,
    /// `Σ T_i = ½ q̇ᵀ M q̇` \[J\].
    pub kinetic: T,
    /// `Σ V_i` \[J\].
    pub potential: T,
    /// All tank energies, local and global, and the joint-limit barrier's
    /// reserve `E_b` \[J\].
    pub tanks: T,
    /// Total storage `S = Σ S_i (+ E_g) (+ V_b + E_b)` \[J\] (gravity
    /// excluded; `V_b`, `E_b` with a joint-limit barrier).
    pub storage: T,
    /// Power of the decoupling torque `q̇ᵀ τ_μ` \[W\] (zero up to rounding).
    pub coriolis_power: T,
    /// Kinetic energy the held `τ_μ` would add over the coming period,
    /// `½ h² τ_μᵀ M⁻¹ τ_μ` \[J\], which [`Controller::step`](super::Controller::step)
    /// removes with a damping along `M q̇` under the tank policies and a
    /// measured booking (docs/tanks.md §9; 0 where it is not applied).
    pub decoupling_hold: T,
    /// The fraction `s ∈ [0, 1]` of `τ_μ` that
    /// [`Controller::step`](super::Controller::step) holds: below 1 where
    /// the period cannot follow the turn the full `τ_μ` would give `q̇`
    /// (`h ω_μ > ½`, docs/tanks.md §9); 1 elsewhere and in continuous time.
    pub decoupling_scale: T,
    /// The joint-limit barrier, if set ([`Controller::set_joint_limits`](super::Controller::set_joint_limits));
    /// its potential is part of [`Diagnostics::storage`].
    pub barrier: Option<crate::barrier::BarrierDiagnostics<T>>,
    /// [`Controller::step`](super::Controller::step) with
    /// [`TorqueLimits`](super::TorqueLimits): the joints where the base
    /// `g + τ_μ + τ_f + τ_h + τ_b` alone (without `g` for limits on `τ − g`)
    /// was outside the limits and was clamped this cycle. There no
    /// controller is passive: a clamped gravity compensation or decoupling
    /// torque does work that no storage books (docs/tanks.md §9). 0 without
    /// limits.
    pub clamped_joints: usize,
}

impl<T> Diagnostics<T> {
    /// The levels in use.
    pub fn levels(&self) -> &[LevelDiagnostics<T>] {
        self.levels.get(..self.count).unwrap_or(&[])
    }

    /// Level `i` (0-based, highest priority first), `None` past the last.
    pub fn level(&self, i: usize) -> Option<&LevelDiagnostics<T>> {
        self.levels().get(i)
    }
}

/// The result of one cycle.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Output<T: Real, const N: usize> {
    /// Commanded joint torque `τ = g + τ_μ + Σ τ_i^p` (N·m / N); from
    /// [`Controller::step`](super::Controller::step) with [`TorqueLimits`](super::TorqueLimits) the limited torque
    /// `g + τ_μ + Σ s_i τ_i^p` ([`LevelDiagnostics::torque_scale`]; clamped
    /// per joint where `g + τ_μ` alone exceeds a limit).
    pub torque: SVector<T, N>,
    /// The gravity compensation part `g(q)`.
    pub gravity: SVector<T, N>,
    /// The decoupling part `τ_μ`.
    pub tau_mu: SVector<T, N>,
    /// Energies, clutches, errors and conditioning.
    pub diagnostics: Diagnostics<T>,
}

impl<T: Real, const N: usize> Default for Output<T, N> {
    fn default() -> Self {
        Self {
            torque: SVector::zeros(),
            gravity: SVector::zeros(),
            tau_mu: SVector::zeros(),
            diagnostics: Diagnostics {
                levels: [LevelDiagnostics::zeroed(); MAX_LEVELS],
                count: 0,
                global: None,
                kinetic: T::zero(),
                potential: T::zero(),
                tanks: T::zero(),
                storage: T::zero(),
                coriolis_power: T::zero(),
                decoupling_hold: T::zero(),
                decoupling_scale: T::one(),
                barrier: None,
                clamped_joints: 0,
            },
        }
    }
}

impl<T: Real> LevelDiagnostics<T> {
    pub(super) fn zeroed() -> Self {
        Self {
            kinetic: T::zero(),
            potential: T::zero(),
            tank: None,
            storage: T::zero(),
            beta: T::one(),
            alpha: T::zero(),
            task_error: T::zero(),
            deviation: T::zero(),
            port_power: T::zero(),
            potential_rate: T::zero(),
            tank_rate: T::zero(),
            tank_power: T::zero(),
            delivered: T::zero(),
            kinetic_leak: T::zero(),
            barrier_work: T::zero(),
            external_work: T::zero(),
            unpaid: T::zero(),
            debt: T::zero(),
            torque_scale: T::one(),
            conditioning: None,
            active: true,
            unpaid_transfer: T::zero(),
            spring_payment: T::zero(),
            spring_scale: T::one(),
        }
    }
}

/// The safe fallback torque for a cycle in which the controller returned an
/// error: gravity compensation plus joint damping, `τ_j = g_j − d q̇_j`
/// (`d` in N·m·s/rad; dissipative, so it never generates energy).
///
/// It is what reaches the motors when everything else failed, so it is
/// finite for any input: a non-finite `g_j` or `q̇_j` contributes nothing to
/// joint `j`, and a non-finite or negative `d` is taken as 0. Prefer
/// [`Controller::fallback_torque`](super::Controller::fallback_torque), which uses the gravity of the last good
/// cycle ([`Controller::dynamics`](super::Controller::dynamics) may be partly written after a model
/// error).
pub fn fallback_torque<T: Real, const N: usize>(
    gravity: &SVector<T, N>,
    qd: &SVector<T, N>,
    damping: T,
) -> SVector<T, N> {
    let finite_or_zero = |x: T| if x.is_finite() { x } else { T::zero() };
    let d = if damping.is_finite() && damping > T::zero() {
        damping
    } else {
        T::zero()
    };
    SVector::from_fn(|j, _| {
        let g = gravity.get(j).copied().map_or_else(T::zero, finite_or_zero);
        let v = qd.get(j).copied().map_or_else(T::zero, finite_or_zero);
        // g and d·v are finite; only their sum could overflow.
        finite_or_zero(g - d * v)
    })
}
