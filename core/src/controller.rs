//! The control law `τ = g + τ_μ + Σ τ_i^p` with its three policies (docs/tasks.md, docs/tanks.md).
//!
//! # The law
//!
//! Per level `i` the hierarchy ([`crate::hierarchy`]) gives `J̄_i`, `Λ_i`,
//! `κ_i`, `w_i`; the task's spring gives the potential `V_i` and its gradient
//! `G_i`; the damping design gives `D_i`. Then:
//!
//! - **Classical** (eqs. 5–6), and level 1 under every policy:
//!   `F_i = −G_i(x_i − x_i^d) − D_i ẋ_i`.
//! - **With a tank** (levels `i ≥ 2` under [`Policy::LocalTanks`] or
//!   [`Policy::GlobalTank`], docs/tanks.md §3, §5):
//!
//! ```text
//! ŵ_i  = w_i + K_P,i (x_i − x̂_i)                  drift-compensated higher-level velocity
//! p0_i = κ_iᵀ D_i κ_i,  p1_i = ŵ_iᵀ (D_i κ_i − G_i(x̂_i − x_i^d))
//! β, α, Ė  from the tank (crate::tank), with p(β) = p0 + β p1
//! x̂̇_i = β ŵ_i + κ_i                               (14)
//! F_i  = −G_i(x̂_i − x_i^d) − D_i x̂̇_i               (16)
//! ```
//!
//!   A local tank decides with its own `p0_i`, `p1_i`; the global tank with
//!   `Σ p0_i`, `Σ p1_i` and one `β` for all levels `i ≥ 2`.
//! - Every level: `τ_i^p = J̄_iᵀ F_i`; `τ = g + τ_μ + Σ_i τ_i^p`.
//!
//! # Two ways to run it (docs/tanks.md §7)
//!
//! [`Controller::evaluate`] is the continuous-time law: a pure function of
//! `(q, q̇)` and the controller state `(x̂, E)` that returns `τ` and leaves the
//! rates `x̂̇`, `Ė` in [`Controller::rates`]; a simulator integrates the state
//! together with the plant ([`Controller::state`], [`Controller::set_state`]).
//! [`Controller::step`] is the same law run once per control period `h` with
//! the discrete-time tank ([`crate::tank::Tank::plan`]: the clutch is scaled
//! so that no cycle's predicted payout overdraws a tank, the valve clamps at
//! `E^max`), followed by `x̂ ← x̂ + h x̂̇`. Its tanks are booked from the
//! measured exchange of the last period ([`Accounting`], docs/tanks.md §9:
//! `W_{i,k} = (τ^p_{i,k})ᵀ (q_{k+1} − q_k)`, the spring change and the kinetic
//! leak), or with [`Accounting::Euler`] by `E ← E + h Ė` as in the paper.
//! Both share every line of the law; they differ only in the tank call.
//!
//! # Energies reported ([`Diagnostics`])
//!
//! Per level: `T_i` (kinetic, from the hierarchy), `V_i` (at `x̂_i` where the
//! level has a tank, else at `x_i`), the local tank energy `E_i`, the storage
//! `S_i = T_i + V_i + E_i`, the port power `q̇ᵀ τ_i^p`, the potential rate
//! `V̇_i = G_iᵀ x̂̇_i` (or `G_iᵀ ẋ_i`) and `Ė_i`, so that the passivity
//! inequality (24) `V̇_i + Ė_i ≤ −q̇ᵀ τ_i^p` can be read off each cycle.
//! Totals add the global tank. Gravity is compensated and excluded.
//!
//! # When a cycle fails
//!
//! Any error (non-finite measurement, a model or task error, a singular
//! level, a failed damping design) leaves the controller state `(x̂, E)` and
//! the last good [`Output`] untouched, and no torque is produced. Firmware
//! should then command the safe fallback [`fallback_torque`] (gravity
//! compensation plus joint damping) for that cycle and keep calling
//! [`Controller::step`]: the controller resumes as soon as the data are valid.

use core::marker::PhantomData;
use core::ops::Range;

use nalgebra::{SMatrix, SVector};

use crate::barrier::JointLimitBarrier;
use crate::error::{Field, Quantity, Site};
use crate::hierarchy::{AsLevel, Hierarchy, Level, LevelOps, LevelSet};
use crate::model::{Dynamics, RobotModel};
use crate::tank::{Flow, Settlement, Tank, TankParams};
use crate::task::{check_spd, Damping, Spring, Structure, Task};
use crate::{Error, Real};

/// Maximal number of levels of a controller (the diagnostics are stored inline).
pub const MAX_LEVELS: usize = 8;

/// Most switching functions one level reports ([`ControlLevel::switching`]):
/// three of a local tank and one of its spring.
pub const MAX_LEVEL_SWITCHES: usize = 4;

/// Bound on the number of switching functions of a controller
/// ([`Controller::switching`]): [`MAX_LEVEL_SWITCHES`] per level and three of
/// the global tank.
pub const MAX_SWITCHES: usize = MAX_LEVEL_SWITCHES * MAX_LEVELS + 3;

/// Which of the paper's three controllers to run.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Policy<T> {
    /// The classical, non-passive law (5)–(6).
    Classical,
    /// One tank per level `i ≥ 2` (Sect. III); each such level needs
    /// [`TaskLevel::with_tank`].
    LocalTanks,
    /// One tank for all levels `i ≥ 2` (Sect. IV) with these parameters; each
    /// such level needs a drift gain ([`TaskLevel::with_drift_gain`]).
    GlobalTank(TankParams<T>),
}

/// How [`Controller::step`] books the tanks over a control period
/// (docs/tanks.md §9). [`Controller::evaluate`] never uses it.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Accounting {
    /// The paper's tank integrated by explicit Euler, `E ← E + h Ė` with the
    /// flow held over the period: paper-faithful, but the held torque
    /// generates energy of order `h` that no tank sees.
    Euler,
    /// Measured port energy: at sample `k+1` each tank is debited by what its
    /// levels delivered over period `k`, `W_{i,k} = (τ^p_{i,k})ᵀ (q_{k+1} − q_k)`
    /// \[J\], and by what their springs stored,
    /// `V_i(x̂_{k+1}) − V_i(x̂_k)`: `V_i + E_i + Σ W_i` never rises (valve
    /// aside), exactly.
    Port,
    /// [`Accounting::Port`] plus the kinetic observer (default): a tank is
    /// also debited by `max(0, T_{i,k+1} − T_{i,k} − W_{i,k})`, the kinetic
    /// energy that reached its level(s) beyond what they delivered (coupling
    /// of the held torques between levels, work of the held `τ_μ`), so the
    /// level storage `S_i = T_i + V_i + E_i` measured at the samples never
    /// rises while the tank can pay.
    #[default]
    Storage,
}

/// Per-joint actuator limits that [`Controller::step`] respects
/// (docs/tanks.md §9): `|τ_j| ≤ τ_j^max` and, with a slew limit,
/// `|τ_{j,k} − τ_{j,k−1}| ≤ h ρ_j` against the torque the previous step
/// returned.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TorqueLimits<T: Real, const N: usize> {
    max: SVector<T, N>,
    slew: Option<SVector<T, N>>,
    gravity_excluded: bool,
}

impl<T: Real, const N: usize> TorqueLimits<T, N> {
    /// Limits `τ^max` (N·m or N per joint, finite, ≥ 0, else
    /// [`Field::TorqueLimit`]) and optional slew limits `ρ` (N·m/s or N/s,
    /// finite, ≥ 0, else [`Field::SlewLimit`]).
    pub fn new(max: SVector<T, N>, slew: Option<SVector<T, N>>) -> Result<Self, Error> {
        let ok = |v: &SVector<T, N>| v.iter().all(|x| x.is_finite() && *x >= T::zero());
        let bad = |field| Error::InvalidParameter {
            site: Site::Controller,
            field,
        };
        if !ok(&max) {
            return Err(bad(Field::TorqueLimit));
        }
        if let Some(r) = slew.as_ref() {
            if !ok(r) {
                return Err(bad(Field::SlewLimit));
            }
        }
        Ok(Self {
            max,
            slew,
            gravity_excluded: false,
        })
    }

    /// Applies the limits to `τ − g` instead of `τ`: for drives whose
    /// gravity load is carried elsewhere (mechanical compensation, a
    /// drive-level feed-forward, or a simulator that compensates gravity
    /// inside the plant). Then `s = 0` is always admissible and no joint is
    /// ever clamped: the whole limited torque is booked.
    pub fn with_gravity_excluded(mut self, excluded: bool) -> Self {
        self.gravity_excluded = excluded;
        self
    }

    /// Whether the limits apply to `τ − g` ([`Self::with_gravity_excluded`]).
    pub fn gravity_excluded(&self) -> bool {
        self.gravity_excluded
    }

    /// `τ^max` per joint.
    pub fn max(&self) -> &SVector<T, N> {
        &self.max
    }

    /// The slew limits `ρ` per joint, if any.
    pub fn slew(&self) -> Option<&SVector<T, N>> {
        self.slew.as_ref()
    }

    /// The box `[lo_j, hi_j] = [−τ_j^max, τ_j^max] ∩ [p_j − h ρ_j, p_j + h ρ_j]`
    /// of joint `j` (`p` the previous limited torque, if any).
    fn bounds(&self, j: usize, prev: Option<&SVector<T, N>>, h: T) -> (T, T) {
        let zero = T::zero();
        let m = self.max.get(j).copied().unwrap_or(zero);
        let (mut lo, mut hi) = (-m, m);
        if let (Some(r), Some(p)) = (self.slew.as_ref(), prev) {
            let d = r.get(j).copied().unwrap_or(zero) * h;
            let pj = p.get(j).copied().unwrap_or(zero);
            lo = lo.max(pj - d);
            hi = hi.min(pj + d);
        }
        // An empty box (the limits changed below the previous torque):
        // the point closest to the limits.
        if lo > hi {
            (hi, hi)
        } else {
            (lo, hi)
        }
    }

    /// The largest `s ∈ [0, 1]` with `base + s · dir` inside the box on every
    /// joint where `base` is inside it.
    fn fit(
        &self,
        base: &SVector<T, N>,
        dir: &SVector<T, N>,
        prev: Option<&SVector<T, N>>,
        h: T,
    ) -> T {
        let zero = T::zero();
        let mut s = T::one();
        for j in 0..N {
            let (lo, hi) = self.bounds(j, prev, h);
            let a = base.get(j).copied().unwrap_or(zero);
            let b = dir.get(j).copied().unwrap_or(zero);
            if !(a >= lo && a <= hi) {
                continue;
            }
            let t = a + b;
            if t > hi && b > zero {
                s = s.min((hi - a) / b);
            } else if t < lo && b < zero {
                s = s.min((lo - a) / b);
            }
        }
        if s >= zero {
            s
        } else {
            zero
        }
    }

    /// `tau` clamped into the box joint by joint.
    fn clamp(&self, tau: &SVector<T, N>, prev: Option<&SVector<T, N>>, h: T) -> SVector<T, N> {
        SVector::from_fn(|j, _| {
            let (lo, hi) = self.bounds(j, prev, h);
            tau.get(j).copied().unwrap_or_else(T::zero).max(lo).min(hi)
        })
    }
}

/// What the measured booking of one level found for the last period (all J).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
struct Booking<T> {
    delivered: T,
    leak: T,
    unpaid: T,
}

/// How a level's clutch is decided in one evaluation.
#[derive(Copy, Clone, Debug, PartialEq)]
enum Clutch<T> {
    /// No tank: classical force.
    None,
    /// The level's own tank decides (continuous if `period` is `None`).
    Local { period: Option<T> },
    /// The global tank decided this flow for all levels.
    Global(Flow<T>),
}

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
    /// [`Controller::step`] booked the period, docs/tanks.md §9).
    pub delivered: T,
    /// Kinetic energy the level received over the last period beyond what it
    /// delivered, `T_{i,k} − T_{i,k−1} − W_{i,k−1}` \[J\] (same condition).
    pub kinetic_leak: T,
    /// The part of this cycle's debit the local tank could not pay because it
    /// was empty \[J\] (≥ 0; energy the level generated).
    pub unpaid: T,
    /// The fraction `s_i ∈ [0, 1]` of `τ_i^p` that [`Controller::step`]'s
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
    /// Kinetic energy \[J\] handed to this level by mode switches that its
    /// tank could not pay, summed since [`Controller::reset`]
    /// (docs/singularities.md §3; 0 for a level that never received any).
    pub unpaid_transfer: T,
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
}

/// Everything a cycle reports.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Diagnostics<T> {
    /// Per level, highest priority first; entries past [`Diagnostics::count`] are unused.
    pub levels: [LevelDiagnostics<T>; MAX_LEVELS],
    /// Number of levels `r`.
    pub count: usize,
    /// The global tank, under [`Policy::GlobalTank`].
    pub global: Option<GlobalDiagnostics<T>>,
    /// `Σ T_i = ½ q̇ᵀ M q̇` \[J\].
    pub kinetic: T,
    /// `Σ V_i` \[J\].
    pub potential: T,
    /// All tank energies, local and global \[J\].
    pub tanks: T,
    /// Total storage `S = Σ S_i (+ E_g)` \[J\] (gravity excluded).
    pub storage: T,
    /// Power of the decoupling torque `q̇ᵀ τ_μ` \[W\] (zero up to rounding).
    pub coriolis_power: T,
    /// The joint-limit barrier, if set ([`Controller::set_joint_limits`]);
    /// its potential is part of [`Diagnostics::storage`].
    pub barrier: Option<crate::barrier::BarrierDiagnostics<T>>,
}

impl<T> Diagnostics<T> {
    /// The levels in use.
    pub fn levels(&self) -> &[LevelDiagnostics<T>] {
        self.levels.get(..self.count).unwrap_or(&[])
    }
}

/// The result of one cycle.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Output<T: Real, const N: usize> {
    /// Commanded joint torque `τ = g + τ_μ + Σ τ_i^p` (N·m / N); from
    /// [`Controller::step`] with [`TorqueLimits`] the limited torque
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
                barrier: None,
            },
        }
    }
}

impl<T: Real> LevelDiagnostics<T> {
    fn zeroed() -> Self {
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
            unpaid: T::zero(),
            torque_scale: T::one(),
            conditioning: None,
            active: true,
            unpaid_transfer: T::zero(),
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
/// [`Controller::fallback_torque`], which uses the gravity of the last good
/// cycle ([`Controller::dynamics`] may be partly written after a model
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

/// Shared inputs of the per-level law in one evaluation.
pub struct LawContext<'a, T: Real, const N: usize> {
    chol: &'a crate::linalg::Cholesky<T, N>,
    mass: &'a SMatrix<T, N, N>,
    /// Joints the levels above the last leave free, `n − Σ_{i<r} m_i`.
    free: usize,
}

/// One level of a controller: task, spring, damping, reference, the optional
/// tank machinery, and the hierarchy workspace of the level.
#[derive(Clone, Debug)]
pub struct TaskLevel<T: Real, const N: usize, const M: usize, Tk, Sp> {
    task: Tk,
    spring: Sp,
    damping: Damping<T, M>,
    reference: SVector<T, M>,
    drift: Option<SMatrix<T, M, M>>,
    tank: Option<Tank<T>>,
    xhat: SVector<T, M>,
    index: u8,
    uses_tank: bool,
    level: Level<T, N, M>,
    // Per-cycle results.
    /// `D_i` of this cycle.
    damping_matrix: SMatrix<T, M, M>,
    /// `G_i = (∂V_i/∂x)ᵀ` at `x̂_i` (tank levels) or `x_i`.
    spring_gradient: SVector<T, M>,
    potential: T,
    /// `ŵ_i = w_i + K_P,i (x_i − x̂_i)`, the drift-compensated higher-level velocity.
    drift_compensated: SVector<T, M>,
    /// Flow parts `p0_i = κᵀ D κ`, `p1_i = ŵᵀ (D κ − G)` of [`crate::tank`].
    p0: T,
    p1: T,
    xhat_dot: SVector<T, M>,
    force: SVector<T, M>,
    torque: SVector<T, N>,
    flow: Option<Flow<T>>,
    diag: LevelDiagnostics<T>,
    /// Fade band `(c_off, c_on)` of the relative conditioning, if the level
    /// may be faded out (docs/singularities.md).
    fade: Option<(T, T)>,
    /// Kinetic energy received in mode switches that the tank could not pay \[J\].
    unpaid_transfer: T,
    // Sampled-mode booking (docs/tanks.md §9).
    /// The local tank after booking the last period (step path only).
    settled: Option<Tank<T>>,
    booking: Booking<T>,
    /// `τ^p_i`, `x̂_i`, `T_i` of the last committed step.
    prev_torque: SVector<T, N>,
    prev_xhat: SVector<T, M>,
    prev_kinetic: T,
}

impl<T: Real, const N: usize, const M: usize, Tk, Sp> TaskLevel<T, N, M, Tk, Sp>
where
    Sp: Spring<T, M>,
{
    /// A level from its task, spring, damping and initial reference `x_i^d`.
    /// Parameters are validated by [`Controller::new`], which knows the level.
    pub fn new(task: Tk, spring: Sp, damping: Damping<T, M>, reference: SVector<T, M>) -> Self {
        Self {
            task,
            spring,
            damping,
            reference,
            drift: None,
            tank: None,
            xhat: SVector::zeros(),
            index: 0,
            uses_tank: false,
            level: Level::default(),
            damping_matrix: SMatrix::zeros(),
            spring_gradient: SVector::zeros(),
            potential: T::zero(),
            drift_compensated: SVector::zeros(),
            p0: T::zero(),
            p1: T::zero(),
            xhat_dot: SVector::zeros(),
            force: SVector::zeros(),
            torque: SVector::zeros(),
            flow: None,
            diag: LevelDiagnostics::zeroed(),
            fade: None,
            unpaid_transfer: T::zero(),
            settled: None,
            booking: Booking::default(),
            prev_torque: SVector::zeros(),
            prev_xhat: SVector::zeros(),
            prev_kinetic: T::zero(),
        }
    }

    /// Lets the level fade out near an algorithmic singularity
    /// (docs/singularities.md): it becomes inactive when its relative
    /// conditioning `c_i` ([`Level::relative_conditioning`]) falls to
    /// `c_off`, and active again when `c_i` (of `J_i P_i`) has risen to
    /// `c_on`. Requires `0 < c_off < c_on ≤ 1`, a level below the first and
    /// above the last ([`Controller::new`] checks, [`Field::Fade`]).
    pub fn with_fade(mut self, c_off: T, c_on: T) -> Self {
        self.fade = Some((c_off, c_on));
        self
    }

    /// The fade band `(c_off, c_on)`, if any.
    pub fn fade(&self) -> Option<(T, T)> {
        self.fade
    }

    /// Sets the drift-compensation gain `K_P,i` (SPD; s⁻¹ in the units of
    /// `x`), needed by every level `i ≥ 2` of a tank policy.
    pub fn with_drift_gain(mut self, kp: SMatrix<T, M, M>) -> Self {
        self.drift = Some(kp);
        self
    }

    /// Gives the level a local tank (and, under [`Policy::LocalTanks`], the
    /// drift gain it needs must be set too).
    pub fn with_tank(mut self, params: TankParams<T>) -> Self {
        self.tank = Some(Tank::new(params));
        self
    }

    /// The task.
    pub fn task(&self) -> &Tk {
        &self.task
    }

    /// The spring.
    pub fn spring(&self) -> &Sp {
        &self.spring
    }

    /// Replaces the spring (a gain change; takes effect next cycle).
    pub fn set_spring(&mut self, spring: Sp) {
        self.spring = spring;
    }

    /// The damping design.
    pub fn damping(&self) -> &Damping<T, M> {
        &self.damping
    }

    /// Replaces the damping design (takes effect next cycle).
    pub fn set_damping(&mut self, damping: Damping<T, M>) {
        self.damping = damping;
    }

    /// The reference `x_i^d`.
    pub fn reference(&self) -> &SVector<T, M> {
        &self.reference
    }

    /// Changes the reference (a step command; any cycle). Non-finite values
    /// are rejected and the old reference is kept.
    pub fn set_reference(&mut self, reference: SVector<T, M>) -> Result<(), Error> {
        if !crate::linalg::finite(&reference) {
            return Err(Error::InvalidParameter {
                site: Site::Level(self.index),
                field: Field::Reference,
            });
        }
        self.reference = reference;
        Ok(())
    }

    /// The deviated coordinate `x̂_i` (meaningful on tank levels).
    pub fn xhat(&self) -> &SVector<T, M> {
        &self.xhat
    }

    /// Sets `x̂_i` (finite).
    pub fn set_xhat(&mut self, xhat: SVector<T, M>) -> Result<(), Error> {
        if !crate::linalg::finite(&xhat) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        self.xhat = xhat;
        Ok(())
    }

    /// The local tank, if any.
    pub fn tank(&self) -> Option<&Tank<T>> {
        self.tank.as_ref()
    }

    /// The local tank, mutable (to inspect or reset it).
    pub fn tank_mut(&mut self) -> Option<&mut Tank<T>> {
        self.tank.as_mut()
    }

    /// The hierarchy quantities of this level from the last evaluation.
    pub fn hierarchy(&self) -> &Level<T, N, M> {
        &self.level
    }

    /// The task force `F_i` of the last evaluation.
    pub fn force(&self) -> &SVector<T, M> {
        &self.force
    }

    /// The projected torque `τ_i^p = J̄_iᵀ F_i` of the last evaluation.
    pub fn projected_torque(&self) -> &SVector<T, N> {
        &self.torque
    }

    /// The damping matrix `D_i` of the last evaluation.
    pub fn damping_matrix(&self) -> &SMatrix<T, M, M> {
        &self.damping_matrix
    }

    /// `x̂̇_i` of the last evaluation (`ẋ_i` on levels without tank).
    pub fn xhat_dot(&self) -> &SVector<T, M> {
        &self.xhat_dot
    }

    /// The diagnostics of the last evaluation.
    pub fn diagnostics(&self) -> &LevelDiagnostics<T> {
        &self.diag
    }

    /// The unprojected task inertia `(J_r M⁻¹ J_rᵀ)⁻¹` the modal design uses
    /// on a last level that is not a task on all joints (see
    /// [`Self::modal_from_remaining`] for that case; levels above the last
    /// use `Λ_i`).
    #[inline(never)]
    fn task_inertia(&self, ctx: &LawContext<'_, T, N>) -> Result<SMatrix<T, M, M>, Error> {
        let fail = Error::DampingDesign { level: self.index };
        let y: SMatrix<T, N, M> = ctx.chol.solve_tr(&self.level.task.j);
        let mut a: SMatrix<T, M, M> = self.level.task.j * y;
        crate::linalg::symmetrize(&mut a);
        crate::linalg::Cholesky::new(&a)
            .map(|c| c.inverse())
            .ok_or(fail)
    }

    /// For a last level that is a task on all joints (`x_r = q`, the
    /// Justin-like level 3), the modal design on the inertia of what the
    /// levels above leave free: `P_rᵀ M P_r = M P_r` (docs/tasks.md §6;
    /// `M Z_iᵀ = J̄_iᵀ Λ_i` makes the two equal), of rank `n − Σ_{i<r} m_i`,
    /// as a factor `F Fᵀ` ([`crate::linalg::psd_factor`]) for
    /// [`Damping::matrix_from_factor`]. Damping then acts only where the level
    /// can move, and the design costs `O(rank · n²)` instead of an `n × n`
    /// eigen-decomposition. Returns `false` (nothing done) for every other
    /// level.
    ///
    /// This and [`Self::modal_from_inertia`] are kept out of line: one of
    /// them runs per cycle, and inlined into the caller their `M × M`
    /// temporaries would add up on the control stack.
    #[inline(never)]
    fn modal_from_remaining(
        &mut self,
        ctx: &LawContext<'_, T, N>,
        stiffness: &SMatrix<T, M, M>,
    ) -> Result<bool, Error> {
        let all_joints = match &self.level.structure {
            Structure::Selection(idx) => M == N && idx.iter().enumerate().all(|(k, &j)| k == j),
            Structure::Dense => false,
        };
        if !(self.level.is_last() && all_joints) {
            return Ok(false);
        }
        let fail = Error::DampingDesign { level: self.index };
        let mp = ctx.mass * self.level.p();
        let mut mp =
            SMatrix::<T, M, M>::from_fn(|r, c| mp.get((r, c)).copied().unwrap_or_else(T::zero));
        crate::linalg::symmetrize(&mut mp);
        let (f, rank) = crate::linalg::psd_factor(&mp, ctx.free).ok_or(fail)?;
        self.damping
            .matrix_from_factor(&f, rank, stiffness, &mut self.damping_matrix)
            .map_err(|_| fail)?;
        Ok(true)
    }

    /// The modal design on `Λ_i` (or [`Self::task_inertia`] on the last level).
    #[inline(never)]
    fn modal_from_inertia(
        &mut self,
        ctx: &LawContext<'_, T, N>,
        stiffness: &SMatrix<T, M, M>,
    ) -> Result<(), Error> {
        let design = match self.level.lambda() {
            Some(lambda) => self
                .damping
                .matrix(lambda, stiffness, &mut self.damping_matrix),
            None => {
                let lambda = self.task_inertia(ctx)?;
                self.damping
                    .matrix(&lambda, stiffness, &mut self.damping_matrix)
            }
        };
        design.map_err(|_| Error::DampingDesign { level: self.index })
    }
}

/// The object-safe per-level interface through which [`Controller`] walks a
/// tuple of [`TaskLevel`]s of different dimensions.
pub trait ControlLevel<T: Real, Mdl: ?Sized, const N: usize> {
    /// Task dimension `m_i`.
    fn dim(&self) -> usize;
    /// Validates the level's parameters for its place and the policy, and
    /// configures it (called once by [`Controller::new`]).
    fn configure(&mut self, index: u8, last: bool, policy: &Policy<T>) -> Result<(), Error>;
    /// Evaluates `x_i`, `J_i`, `J̇_i` into the hierarchy workspace.
    fn evaluate_task(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<(), Error>;
    /// The hierarchy view of the level.
    fn hierarchy_level(&mut self) -> &mut dyn LevelOps<T, N>;
    /// Spring, damping and the tank flow coefficients `(p0, p1)` (zero
    /// without tank) after the decomposition.
    fn prepare(&mut self, ctx: &LawContext<'_, T, N>) -> Result<(T, T), Error>;
    /// Completes the law with the clutch decision; returns `τ_i^p`.
    fn finish(
        &mut self,
        clutch_global: Option<Flow<T>>,
        period: Option<T>,
        qd: &SVector<T, N>,
    ) -> Result<SVector<T, N>, Error>;
    /// Sampled mode, after [`ControlLevel::prepare`]: books the last period
    /// (docs/tanks.md §9) with `dq = q_k − q_{k−1}` (`None`: nothing to book,
    /// e.g. the first step or [`Accounting::Euler`]). A local tank is debited
    /// into a copy that [`ControlLevel::commit`] keeps; returns, for a level
    /// that uses a tank, its port debit `W_i + ΔV_i` and kinetic leak
    /// `ΔT_i − W_i` \[J\] (for the global tank), else zeros.
    fn settle(
        &mut self,
        dq: Option<&SVector<T, N>>,
        accounting: Accounting,
    ) -> Result<(T, T), Error>;
    /// `τ_i^p` of the last evaluation.
    fn applied_torque(&self) -> &SVector<T, N>;
    /// Sets `x̂_i = x_i` (task evaluated last) and refills the local tank.
    fn reset_state(&mut self);
    /// Commits `x̂ ← x̂ + h x̂̇` and the local tank: the Euler step, or
    /// (`measured`) the tank booked by [`ControlLevel::settle`]; remembers
    /// the applied `s τ^p_i` (`scale` `s` of the torque limits), `x̂_i`, `T_i`
    /// for the next booking.
    fn commit(&mut self, h: T, measured: bool, scale: T);
    /// Number of state entries (`m_i` for `x̂_i` if the level uses a tank, plus one for a local tank).
    fn state_len(&self) -> usize;
    /// Writes the state `(x̂_i, E_i)` into `out` (length [`ControlLevel::state_len`]).
    fn read_state(&self, out: &mut [T]);
    /// Reads the state from `s`; the tank energy is clamped into `[0, E^max]`.
    fn write_state(&mut self, s: &[T]) -> Result<(), Error>;
    /// Writes the rates `(x̂̇_i, Ė_i)` of the last evaluation into `out`.
    fn read_rates(&self, out: &mut [T]);
    /// Clamps the tank energy in a state chunk into `[0, E^max]`.
    fn project_state(&self, s: &mut [T]);
    /// Diagnostics of the last evaluation.
    fn level_diagnostics(&self) -> &LevelDiagnostics<T>;
    /// Writes the level's switching functions of the last evaluation into
    /// `out` (order and units: [`Controller::switching`]); returns how many,
    /// at most [`MAX_LEVEL_SWITCHES`]. The default reports none.
    fn switching(&self, out: &mut [T]) -> usize {
        let _ = out;
        0
    }
    /// Puts the state chunk of the level (layout of
    /// [`ControlLevel::read_state`]) onto the threshold of its switching
    /// function `k` (level-local index); `false` if `k` has no threshold to
    /// snap onto. The default snaps nothing.
    fn snap_switch(&self, k: usize, s: &mut [T]) -> bool {
        let _ = (k, s);
        false
    }
    /// The fade switching function (`c_i − c_off` while active, `c_i − c_on`
    /// while inactive), `None` for a level without a fade band.
    fn fade_function(&self) -> Option<T>;
    /// Whether the level's conditioning has left its fade band on the side
    /// that flips its mode.
    fn wants_switch(&self) -> bool;
    /// Flips the level between active and inactive.
    fn toggle(&mut self);
    /// Whether the level is active (its mode, not the last evaluation's).
    fn is_active(&self) -> bool;
    /// Whether the level has a fade band.
    fn can_fade(&self) -> bool;
    /// Whether `level` is this level, it may fade, and it is active.
    fn is_fadeable_singular(&self, level: u8) -> bool;
    /// Kinetic energy `T_i` of the last evaluation \[J\].
    fn kinetic(&self) -> T;
    /// Level joint velocity `q̇_i` of the last decomposition (`P_r q̇` on
    /// the last level).
    fn level_velocity(&self) -> SVector<T, N>;
    /// `P_iᵀ v` with the level's projector (used with the last level's `P_r`).
    fn project_tr(&self, v: &SVector<T, N>) -> SVector<T, N>;
    /// On a faded level: `J_iᵀ D_i J_i u` for the last level's joint
    /// velocity `u = P_r q̇` (docs/singularities.md §2), recording its power
    /// `−(J_i u)ᵀ D_i (J_i u)` as the level's port power; `None` on an
    /// active level.
    fn faded_damping(&mut self, u: &SVector<T, N>) -> Option<SVector<T, N>>;
    /// The local tank's energy (if any) and the unpaid sum, for undo.
    fn ledger(&self) -> (Option<T>, T);
    /// Puts back what [`ControlLevel::ledger`] returned.
    fn set_ledger(&mut self, ledger: (Option<T>, T));
    /// A mode switch handed `received` \[J\] of kinetic energy to this level:
    /// its local tank pays what it holds above `E^min`, the rest is counted
    /// as unpaid.
    fn pay_transfer(&mut self, received: T);
}

impl<T, Mdl, const N: usize, const M: usize, Tk, Sp> ControlLevel<T, Mdl, N>
    for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
    Mdl: ?Sized,
    Tk: Task<T, Mdl, N, M>,
    Sp: Spring<T, M>,
{
    fn dim(&self) -> usize {
        M
    }

    fn configure(&mut self, index: u8, last: bool, policy: &Policy<T>) -> Result<(), Error> {
        let invalid = |field| Error::InvalidParameter {
            site: Site::Level(index),
            field,
        };
        self.index = index;
        if !last && !Tk::PROVIDES_JDOT {
            return Err(Error::MissingJacobianDerivative { level: index });
        }
        if !crate::linalg::finite(&self.reference) {
            return Err(invalid(Field::Reference));
        }
        self.uses_tank = index >= 2 && !matches!(policy, Policy::Classical);
        if self.tank.is_some() && (index == 1 || !matches!(policy, Policy::LocalTanks)) {
            // Level 1 has no tank in the paper's design (nothing above it to
            // track), and the other policies would not use it: a tank the
            // user believes in but that does nothing is refused.
            return Err(invalid(Field::LocalTank));
        }
        if self.uses_tank {
            if !Tk::EUCLIDEAN {
                return Err(Error::TankOnManifold { level: index });
            }
            match &self.drift {
                Some(kp) if check_spd(kp) => {}
                _ => return Err(invalid(Field::DriftGain)),
            }
            if matches!(policy, Policy::LocalTanks) && self.tank.is_none() {
                return Err(invalid(Field::LocalTank));
            }
        }
        if let Some((off, on)) = self.fade {
            let band_ok =
                off.is_finite() && on.is_finite() && T::zero() < off && off < on && on <= T::one();
            if !band_ok || index < 2 || last {
                return Err(invalid(Field::Fade));
            }
        }
        self.level.set_active(true);
        self.unpaid_transfer = T::zero();
        self.level.structure = self.task.structure();
        if let Structure::Selection(idx) = &self.level.structure {
            if idx.iter().any(|&k| k >= N) {
                return Err(invalid(Field::Task));
            }
        }
        Ok(())
    }

    fn evaluate_task(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<(), Error> {
        self.task.evaluate(model, q, qd, &mut self.level.task)?;
        if !crate::linalg::finite(&self.level.task.x) {
            return Err(Error::NonFinite(Quantity::TaskCoordinates));
        }
        Ok(())
    }

    fn hierarchy_level(&mut self) -> &mut dyn LevelOps<T, N> {
        &mut self.level
    }

    fn prepare(&mut self, ctx: &LawContext<'_, T, N>) -> Result<(T, T), Error> {
        if !self.level.is_active() {
            // Faded out: the spring keeps its energy (at x̂, frozen, on tank
            // levels), the level neither follows nor fills its tank:
            // p0 = p1 = 0. Its damping matrix is kept (the modal design needs
            // `Λ_i`, which does not exist here) for the free-motion damping
            // (`faded_damping`); a constant design is evaluated as usual.
            let at = if self.uses_tank {
                self.xhat
            } else {
                self.level.task.x
            };
            let (v, g) = self.spring.potential(&at, &self.reference);
            self.potential = v;
            self.spring_gradient = g;
            self.drift_compensated.fill(T::zero());
            if !matches!(self.damping, Damping::Modal { .. }) {
                self.damping
                    .matrix(
                        &SMatrix::zeros(),
                        &self.spring.stiffness(),
                        &mut self.damping_matrix,
                    )
                    .map_err(|_| Error::DampingDesign { level: self.index })?;
            }
            self.p0 = T::zero();
            self.p1 = T::zero();
            return Ok((T::zero(), T::zero()));
        }
        let stiffness = self.spring.stiffness();
        if matches!(self.damping, Damping::Modal { .. }) {
            if !self.modal_from_remaining(ctx, &stiffness)? {
                self.modal_from_inertia(ctx, &stiffness)?;
            }
        } else {
            self.damping
                .matrix(&SMatrix::zeros(), &stiffness, &mut self.damping_matrix)
                .map_err(|_| Error::DampingDesign { level: self.index })?;
        }
        let x = self.level.task.x;
        if self.uses_tank {
            let (v, g) = self.spring.potential(&self.xhat, &self.reference);
            self.potential = v;
            self.spring_gradient = g;
            let kp = self.drift.unwrap_or_else(SMatrix::zeros);
            self.drift_compensated = self.level.w() + kp * (x - self.xhat);
            let kappa = *self.level.kappa();
            let dk = self.damping_matrix * kappa;
            self.p0 = kappa.dot(&dk);
            self.p1 = self.drift_compensated.dot(&(dk - self.spring_gradient));
            Ok((self.p0, self.p1))
        } else {
            let (v, g) = self.spring.potential(&x, &self.reference);
            self.potential = v;
            self.spring_gradient = g;
            self.p0 = T::zero();
            self.p1 = T::zero();
            Ok((T::zero(), T::zero()))
        }
    }

    fn finish(
        &mut self,
        global: Option<Flow<T>>,
        period: Option<T>,
        qd: &SVector<T, N>,
    ) -> Result<SVector<T, N>, Error> {
        let clutch = match (self.uses_tank, global, &self.tank) {
            (false, _, _) => Clutch::None,
            (true, Some(flow), _) => Clutch::Global(flow),
            (true, None, _) => Clutch::Local { period },
        };
        let x = self.level.task.x;
        let (beta, flow) = match clutch {
            Clutch::None => {
                self.xhat_dot = *self.level.xdot();
                (T::one(), None)
            }
            Clutch::Global(flow) => (flow.beta, Some(flow)),
            Clutch::Local { period } => {
                let booked = self.settled.as_ref().filter(|_| period.is_some());
                let tank = booked
                    .or(self.tank.as_ref())
                    .ok_or(Error::InvalidParameter {
                        site: Site::Level(self.index),
                        field: Field::LocalTank,
                    })?;
                let flow = match period {
                    Some(h) => tank.plan(self.p0, self.p1, h)?,
                    None => tank.evaluate(tank.energy(), self.p0, self.p1),
                };
                (flow.beta, Some(flow))
            }
        };
        let active = self.level.is_active();
        let (beta, flow) = if active {
            (beta, flow)
        } else {
            // Faded out: x̂ frozen, the tank neither fills nor pays.
            let idle = Flow {
                beta: T::zero(),
                alpha: T::zero(),
                power: T::zero(),
                rate: T::zero(),
            };
            (T::zero(), flow.map(|_| idle))
        };
        if self.uses_tank {
            self.xhat_dot = self.drift_compensated * beta + self.level.kappa();
        }
        if active {
            self.force = -self.spring_gradient - self.damping_matrix * self.xhat_dot;
            self.torque = self.level.projected_torque(&self.force);
        } else {
            self.xhat_dot.fill(T::zero());
            self.force.fill(T::zero());
            self.torque.fill(T::zero());
        }
        if !crate::linalg::finite(&self.torque) {
            return Err(Error::NonFinite(Quantity::Torque));
        }
        self.flow = flow;
        let local = matches!(clutch, Clutch::Local { .. });
        let tank_energy = if local {
            let booked = self.settled.as_ref().filter(|_| period.is_some());
            booked.or(self.tank.as_ref()).map(|t| t.energy())
        } else {
            None
        };
        let booking = if period.is_some() {
            self.booking
        } else {
            Booking::default()
        };
        let kinetic = self.level.kinetic_energy();
        self.diag = LevelDiagnostics {
            kinetic,
            potential: self.potential,
            tank: tank_energy,
            storage: kinetic + self.potential + tank_energy.unwrap_or_else(T::zero),
            beta,
            alpha: flow.map_or_else(T::zero, |f| f.alpha),
            task_error: self.spring.error(&x, &self.reference),
            deviation: if self.uses_tank {
                (self.xhat - x).norm()
            } else {
                T::zero()
            },
            port_power: qd.dot(&self.torque),
            potential_rate: self.spring_gradient.dot(&self.xhat_dot),
            tank_rate: if local {
                flow.map_or_else(T::zero, |f| f.rate)
            } else {
                T::zero()
            },
            // This level's own flow p_i(β) = p0_i + β p1_i (under the global
            // tank, `flow.power` is the sum over the levels).
            tank_power: match clutch {
                Clutch::None => T::zero(),
                Clutch::Global(_) => self.p0 + beta * self.p1,
                Clutch::Local { .. } => flow.map_or_else(T::zero, |f| f.power),
            },
            delivered: booking.delivered,
            kinetic_leak: booking.leak,
            unpaid: booking.unpaid,
            torque_scale: T::one(),
            conditioning: self.level.relative_conditioning(),
            active,
            unpaid_transfer: self.unpaid_transfer,
        };
        Ok(self.torque)
    }

    fn settle(
        &mut self,
        dq: Option<&SVector<T, N>>,
        accounting: Accounting,
    ) -> Result<(T, T), Error> {
        let zero = T::zero();
        self.settled = None;
        self.booking = Booking::default();
        let Some(dq) = dq else {
            return Ok((zero, zero));
        };
        // W_{i,k−1} = (τ^p_{i,k−1})ᵀ (q_k − q_{k−1}): exact work of the held
        // torque over the period, whatever happened inside it.
        let delivered = self.prev_torque.dot(dq);
        let leak = self.level.kinetic_energy() - self.prev_kinetic - delivered;
        self.booking.delivered = delivered;
        self.booking.leak = leak;
        if !self.uses_tank {
            return Ok((zero, zero));
        }
        // ΔV_i with this cycle's spring and reference on both ends: a
        // reference or gain change between the samples is the user's
        // command, not energy the level generated.
        let (v_prev, _) = self.spring.potential(&self.prev_xhat, &self.reference);
        let port = delivered + self.potential - v_prev;
        if !(port.is_finite() && leak.is_finite()) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        if let Some(tank) = self.tank.as_ref() {
            let debit = match accounting {
                Accounting::Storage => port + leak.max(zero),
                _ => port,
            };
            let mut t = *tank;
            let Settlement { unpaid, .. } = t.settle(debit)?;
            self.booking.unpaid = unpaid;
            self.settled = Some(t);
        }
        Ok((port, leak))
    }

    fn applied_torque(&self) -> &SVector<T, N> {
        &self.torque
    }

    fn reset_state(&mut self) {
        self.level.set_active(true);
        self.unpaid_transfer = T::zero();
        self.xhat = self.level.task.x;
        if let Some(t) = self.tank.as_mut() {
            t.reset();
        }
    }

    fn commit(&mut self, h: T, measured: bool, scale: T) {
        self.prev_torque = self.torque * scale;
        self.prev_xhat = self.xhat;
        self.prev_kinetic = self.level.kinetic_energy();
        if self.uses_tank {
            self.xhat += self.xhat_dot * h;
        }
        if measured {
            if let (Some(tank), Some(booked)) = (self.tank.as_mut(), self.settled.take()) {
                *tank = booked;
            }
        } else if let (Some(tank), Some(flow)) = (self.tank.as_mut(), self.flow.as_ref()) {
            if self.uses_tank {
                tank.commit(flow, h);
            }
        }
    }

    fn state_len(&self) -> usize {
        if self.uses_tank {
            M + usize::from(self.tank.is_some())
        } else {
            0
        }
    }

    fn read_state(&self, out: &mut [T]) {
        if !self.uses_tank {
            return;
        }
        for (o, v) in out.iter_mut().zip(self.xhat.as_slice().iter()) {
            *o = *v;
        }
        if let (Some(t), Some(o)) = (self.tank.as_ref(), out.get_mut(M)) {
            *o = t.energy();
        }
    }

    fn write_state(&mut self, s: &[T]) -> Result<(), Error> {
        if !self.uses_tank {
            return Ok(());
        }
        if !crate::linalg::all_finite(s) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let mut xhat = self.xhat;
        for (x, v) in xhat.iter_mut().zip(s.iter()) {
            *x = *v;
        }
        if let (Some(t), Some(e)) = (self.tank.as_mut(), s.get(M)) {
            let clamped = e.max(T::zero()).min(t.params().e_max());
            t.set_energy(clamped)?;
        }
        self.xhat = xhat;
        Ok(())
    }

    fn read_rates(&self, out: &mut [T]) {
        if !self.uses_tank {
            return;
        }
        for (o, v) in out.iter_mut().zip(self.xhat_dot.as_slice().iter()) {
            *o = *v;
        }
        if let Some(o) = out.get_mut(M).filter(|_| self.tank.is_some()) {
            *o = self.diag.tank_rate;
        }
    }

    fn project_state(&self, s: &mut [T]) {
        if let (Some(t), Some(e), true) = (self.tank.as_ref(), s.get_mut(M), self.uses_tank) {
            *e = e.max(T::zero()).min(t.params().e_max());
        }
    }

    fn level_diagnostics(&self) -> &LevelDiagnostics<T> {
        &self.diag
    }

    fn switching(&self, out: &mut [T]) -> usize {
        let mut n = 0;
        let tank = self.tank.as_ref().filter(|_| self.uses_tank);
        if let Some(t) = tank {
            n = t.switching(out);
        }
        let arg = if self.uses_tank {
            &self.xhat
        } else {
            &self.level.task.x
        };
        if let (Some(v), Some(o)) = (self.spring.switching(arg, &self.reference), out.get_mut(n)) {
            *o = v;
            n += 1;
        }
        if let (Some(c), Some(o)) = (self.fade_function(), out.get_mut(n)) {
            *o = c;
            n += 1;
        }
        n
    }

    fn fade_function(&self) -> Option<T> {
        let (off, on) = self.fade?;
        let c = self.level.relative_conditioning()?;
        if self.level.is_active() {
            return Some(c - off);
        }
        Some(c - on)
    }

    fn wants_switch(&self) -> bool {
        self.fade_function().is_some_and(|g| {
            if self.level.is_active() {
                g <= T::zero()
            } else {
                g >= T::zero()
            }
        })
    }

    fn toggle(&mut self) {
        let active = self.level.is_active();
        self.level.set_active(!active);
    }

    fn is_active(&self) -> bool {
        self.level.is_active()
    }

    fn can_fade(&self) -> bool {
        self.fade.is_some()
    }

    fn is_fadeable_singular(&self, level: u8) -> bool {
        self.can_fade() && self.index == level && self.level.is_active()
    }

    fn kinetic(&self) -> T {
        self.level.kinetic_energy()
    }

    fn level_velocity(&self) -> SVector<T, N> {
        *self.level.qd_level()
    }

    fn project_tr(&self, v: &SVector<T, N>) -> SVector<T, N> {
        self.level.p().tr_mul(v)
    }

    fn faded_damping(&mut self, u: &SVector<T, N>) -> Option<SVector<T, N>> {
        if self.level.is_active() {
            return None;
        }
        let ju = self.level.task.j * u;
        let dju = self.damping_matrix * ju;
        self.diag.port_power = -ju.dot(&dju);
        Some(self.level.task.j.tr_mul(&dju))
    }

    fn ledger(&self) -> (Option<T>, T) {
        (self.tank.as_ref().map(Tank::energy), self.unpaid_transfer)
    }

    fn set_ledger(&mut self, ledger: (Option<T>, T)) {
        if let (Some(t), Some(e)) = (self.tank.as_mut(), ledger.0) {
            // The energy came from this tank: it is in [0, E^max].
            let _ = t.set_energy(e);
        }
        self.unpaid_transfer = ledger.1;
    }

    fn pay_transfer(&mut self, received: T) {
        // Nothing received, or kinetic energies beyond the range of `T`
        // (an absurd `q̇`): no bookkeeping to do.
        if !(received > T::zero() && received.is_finite()) {
            return;
        }
        let tank = self.tank.as_mut().filter(|_| self.uses_tank);
        let paid = match tank {
            Some(t) => {
                // Down to E^min at most: the tank's promise that a tank at or
                // above its threshold stays there ([`crate::tank`]) holds
                // through a switch too.
                let (e, e_min) = (t.energy(), t.params().e_min());
                let spare = (e - e_min).max(T::zero());
                let paid = received.min(spare);
                // The floor removes the rounding of `e − (e − e_min)`.
                let floor = if e >= e_min { e_min } else { T::zero() };
                let _ = t.set_energy((e - paid).max(floor));
                paid
            }
            // Only a local tank makes a per-level claim (docs/singularities.md §3).
            None => return,
        };
        let unpaid = self.unpaid_transfer + (received - paid);
        if unpaid.is_finite() {
            self.unpaid_transfer = unpaid;
        }
    }

    fn snap_switch(&self, k: usize, s: &mut [T]) -> bool {
        let tank = self.tank.as_ref().filter(|_| self.uses_tank);
        match (tank, s.get_mut(M)) {
            (Some(t), Some(e)) if k < t.switch_count() => match t.threshold(k) {
                Some(thr) => {
                    *e = thr;
                    true
                }
                None => false,
            },
            _ => false,
        }
    }
}

impl<T, const N: usize, const M: usize, Tk, Sp> AsLevel<T, N> for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
{
    const DIM: usize = M;
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N> {
        &mut self.level
    }
}

/// A tuple `(L1, L2, …)` of up to [`MAX_LEVELS`] controller levels, highest
/// priority first.
pub trait ControlLevels<T: Real, Mdl: ?Sized, const N: usize>: LevelSet<T, N> {
    /// Level `i` (0-based).
    fn control(&mut self, i: usize) -> Option<&mut dyn ControlLevel<T, Mdl, N>>;
    /// Level `i` (0-based), shared.
    fn control_ref(&self, i: usize) -> Option<&dyn ControlLevel<T, Mdl, N>>;
}

macro_rules! control_levels_tuple {
    ($($name:ident $idx:tt),+) => {
        impl<T: Real, Mdl: ?Sized, const N: usize, $($name),+> ControlLevels<T, Mdl, N> for ($($name,)+)
        where
            $($name: ControlLevel<T, Mdl, N> + AsLevel<T, N>),+
        {
            fn control(&mut self, i: usize) -> Option<&mut dyn ControlLevel<T, Mdl, N>> {
                match i {
                    $($idx => Some(&mut self.$idx),)+
                    _ => None,
                }
            }
            fn control_ref(&self, i: usize) -> Option<&dyn ControlLevel<T, Mdl, N>> {
                match i {
                    $($idx => Some(&self.$idx),)+
                    _ => None,
                }
            }
        }
    };
}

control_levels_tuple!(A 0);
control_levels_tuple!(A 0, B 1);
control_levels_tuple!(A 0, B 1, C 2);
control_levels_tuple!(A 0, B 1, C 2, D 3);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6, H 7);

/// What a failed cycle puts back ([`Controller::step`],
/// [`Controller::update_modes`]).
#[derive(Copy, Clone, Debug)]
struct Undo<T: Real, const N: usize> {
    modes: [bool; MAX_LEVELS],
    ledgers: [(Option<T>, T); MAX_LEVELS],
    output: Output<T, N>,
    global_flow: Option<Flow<T>>,
}

/// The hierarchical impedance controller: one of the paper's three policies on
/// a tuple of levels `L`, for a robot model `Mdl` with `N` joints.
#[derive(Clone, Debug)]
pub struct Controller<T: Real, Mdl: ?Sized, L, const N: usize> {
    levels: L,
    policy: Policy<T>,
    global: Option<Tank<T>>,
    global_flow: Option<Flow<T>>,
    period: T,
    accounting: Accounting,
    /// `q` of the last committed step (`None`: the next step books nothing).
    prev_q: Option<SVector<T, N>>,
    /// The global tank after booking the last period (step path only).
    global_settled: Option<Tank<T>>,
    global_unpaid: T,
    limits: Option<TorqueLimits<T, N>>,
    /// The free-motion damping `τ_f` of the last evaluation (zero unless a
    /// level is faded out, docs/singularities.md §2).
    free_damping: SVector<T, N>,
    /// The torque the last successful step returned (for the slew limit).
    prev_applied: Option<SVector<T, N>>,
    /// Joint-limit barrier hook (crate::barrier): the barrier and its torque
    /// `τ_b` of the last evaluation.
    barrier: Option<JointLimitBarrier<T, N>>,
    barrier_torque: SVector<T, N>,
    hierarchy: Hierarchy<T, N>,
    dynamics: Dynamics<T, N>,
    output: Output<T, N>,
    /// The per-level results (rates, flows) belong to a successful
    /// evaluation at the current state: false after a failed evaluation, a
    /// state change or a reset, until the next successful one.
    evaluated: bool,
    _model: PhantomData<fn(&Mdl)>,
}

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// Builds and validates a controller with control period `h` \[s\]
    /// (used by [`Controller::step`]).
    ///
    /// `Σ m_i ≥ n` is checked at compile time. Errors name the level and the
    /// field: a level above the last without `J̇`, a tank level on a manifold
    /// task, a missing or non-SPD drift gain, a missing local tank, a tank on
    /// level 1, a non-finite reference, `h ≤ 0`.
    ///
    /// Call [`Controller::reset`] before the first cycle to start `x̂_i` at `x_i(q)`.
    pub fn new(mut levels: L, policy: Policy<T>, period: T) -> Result<Self, Error> {
        const {
            assert!(
                L::DIM >= N,
                "Σ m_i < n: some joints would be neither controlled nor damped"
            );
            assert!(L::COUNT >= 1 && L::COUNT <= MAX_LEVELS);
        }
        if !(period.is_finite() && period > T::zero()) {
            return Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Period,
            });
        }
        let count = L::COUNT;
        for i in 0..count {
            let index = u8::try_from(i + 1).unwrap_or(u8::MAX);
            if let Some(l) = levels.control(i) {
                l.configure(index, i + 1 == count, &policy)?;
            }
        }
        let global = match policy {
            Policy::GlobalTank(p) => Some(Tank::new(p)),
            _ => None,
        };
        Ok(Self {
            levels,
            policy,
            global,
            global_flow: None,
            period,
            accounting: Accounting::default(),
            prev_q: None,
            global_settled: None,
            global_unpaid: T::zero(),
            limits: None,
            free_damping: SVector::zeros(),
            prev_applied: None,
            barrier: None,
            barrier_torque: SVector::zeros(),
            hierarchy: Hierarchy::new(),
            dynamics: Dynamics::default(),
            output: Output::default(),
            evaluated: false,
            _model: PhantomData,
        })
    }

    /// The levels (typed: `controller.levels().1.reference()`).
    pub fn levels(&self) -> &L {
        &self.levels
    }

    /// The levels, mutable: change references or gains at any cycle.
    pub fn levels_mut(&mut self) -> &mut L {
        &mut self.levels
    }

    /// The policy.
    pub fn policy(&self) -> &Policy<T> {
        &self.policy
    }

    /// The control period `h` \[s\].
    pub fn period(&self) -> T {
        self.period
    }

    /// How [`Controller::step`] books the tanks (default
    /// [`Accounting::Storage`]).
    pub fn accounting(&self) -> Accounting {
        self.accounting
    }

    /// Chooses how [`Controller::step`] books the tanks
    /// ([`Accounting::Euler`] for paper-faithful sampled runs). Takes effect
    /// at the next step, which books nothing (it has no measured period of
    /// the new kind behind it). [`Controller::evaluate`] is not affected.
    pub fn set_accounting(&mut self, accounting: Accounting) {
        self.accounting = accounting;
        self.prev_q = None;
    }

    /// The actuator limits [`Controller::step`] respects, if any.
    pub fn torque_limits(&self) -> Option<&TorqueLimits<T, N>> {
        self.limits.as_ref()
    }

    /// Sets (or, with `None`, removes) the actuator limits of
    /// [`Controller::step`]. [`Controller::evaluate`] is the unlimited law.
    pub fn set_torque_limits(&mut self, limits: Option<TorqueLimits<T, N>>) {
        self.limits = limits;
    }

    /// The joint-limit barrier, if any.
    pub fn joint_limits(&self) -> Option<&JointLimitBarrier<T, N>> {
        self.barrier.as_ref()
    }

    /// Sets (or, with `None`, removes) the joint-limit barrier
    /// (docs/joint_limits.md) of [`Controller::evaluate`] and
    /// [`Controller::step`]: `τ_b` is added to the torque outside the
    /// hierarchy, its potential `V_b` to the total storage, and torque
    /// limits keep it in their base with `τ_μ`.
    pub fn set_joint_limits(&mut self, barrier: Option<JointLimitBarrier<T, N>>) {
        self.barrier = barrier;
        self.evaluated = false;
    }

    /// The global tank, under [`Policy::GlobalTank`].
    pub fn global_tank(&self) -> Option<&Tank<T>> {
        self.global.as_ref()
    }

    /// The global tank, mutable.
    pub fn global_tank_mut(&mut self) -> Option<&mut Tank<T>> {
        self.global.as_mut()
    }

    /// `M`, `C`, `g` of the last evaluation.
    pub fn dynamics(&self) -> &Dynamics<T, N> {
        &self.dynamics
    }

    /// The hierarchy workspace of the last evaluation (`τ_μ`, Cholesky of `M`).
    pub fn hierarchy(&self) -> &Hierarchy<T, N> {
        &self.hierarchy
    }

    /// The output of the last successful cycle.
    pub fn output(&self) -> &Output<T, N> {
        &self.output
    }

    /// Restarts the internal state at configuration `q`: `x̂_i = x_i(q)`,
    /// every tank back to `E^init`.
    pub fn reset(&mut self, model: &Mdl, q: &SVector<T, N>) -> Result<(), Error> {
        check_finite(q, Quantity::Position)?;
        self.evaluated = false;
        self.prev_q = None;
        self.prev_applied = None;
        let zero = SVector::zeros();
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                l.evaluate_task(model, q, &zero)?;
            }
        }
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                l.reset_state();
            }
        }
        if let Some(g) = self.global.as_mut() {
            g.reset();
        }
        Ok(())
    }

    /// The continuous-time law at `(q, q̇)` and the current state `(x̂, E)`:
    /// returns `τ`; the rates are then in [`Controller::rates`]. The state is
    /// not changed.
    pub fn evaluate(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<&Output<T, N>, Error> {
        self.law(model, q, qd, None)?;
        Ok(&self.output)
    }

    /// One control period as firmware runs it (docs/tanks.md §7–9), for the
    /// torque that will be held until the next call:
    ///
    /// 1. book the period that just ended ([`Controller::accounting`], default
    ///    [`Accounting::Storage`]): each tank is debited by the measured
    ///    `W_{i,k−1} = (τ^p_{i,k−1})ᵀ (q_k − q_{k−1})`, the spring change
    ///    `V_i(x̂_k) − V_i(x̂_{k−1})` and the kinetic leak
    ///    `max(0, T_{i,k} − T_{i,k−1} − W_{i,k−1})`;
    /// 2. the law with the discrete-time tanks over `h` from the booked
    ///    energies ([`crate::tank::Tank::plan`]);
    /// 3. `x̂ ← x̂ + h x̂̇`; with [`Accounting::Euler`] also `E ← E + h Ė`.
    ///
    /// On error nothing of `(x̂, E)` or the output changes; command
    /// [`Controller::fallback_torque`] for that cycle. The next successful
    /// step then books nothing (the torque held before it is unknown).
    pub fn step(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<&Output<T, N>, Error> {
        let h = self.period;
        let law = if self.can_fade() {
            self.fading_law(model, q, qd, h)
        } else {
            self.law(model, q, qd, Some(h))
        };
        if let Err(e) = law {
            self.prev_q = None;
            return Err(e);
        }
        let measured = self.accounting != Accounting::Euler;
        let mut scales = [T::one(); MAX_LEVELS];
        if let Some(lim) = self.limits {
            self.limit(&lim, &mut scales, h);
        }
        for (i, scale) in scales.iter().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control(i) {
                l.commit(h, measured, *scale);
            }
        }
        if measured {
            if let (Some(g), Some(booked)) = (self.global.as_mut(), self.global_settled.take()) {
                *g = booked;
            }
        } else if let (Some(g), Some(flow)) = (self.global.as_mut(), self.global_flow.as_ref()) {
            g.commit(flow, h);
        }
        self.prev_q = Some(*q);
        Ok(&self.output)
    }

    /// What a failed cycle restores: the modes, every local tank's energy
    /// and unpaid sum (a switch may have paid), and the last good output.
    fn undo_point(&self) -> Undo<T, N> {
        let mut ledgers = [(None, T::zero()); MAX_LEVELS];
        for (i, x) in ledgers.iter_mut().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control_ref(i) {
                *x = l.ledger();
            }
        }
        Undo {
            modes: self.active_levels(),
            ledgers,
            output: self.output,
            global_flow: self.global_flow,
        }
    }

    fn restore(&mut self, undo: &Undo<T, N>) {
        for (i, (x, m)) in undo
            .ledgers
            .iter()
            .zip(undo.modes)
            .enumerate()
            .take(L::COUNT)
        {
            if let Some(l) = self.levels.control(i) {
                l.set_ledger(*x);
                if l.is_active() != m {
                    l.toggle();
                }
            }
        }
        self.output = undo.output;
        self.global_flow = undo.global_flow;
        self.evaluated = false;
    }

    /// Whether any level has a fade band.
    fn can_fade(&self) -> bool {
        (0..L::COUNT).any(|i| self.levels.control_ref(i).is_some_and(|l| l.can_fade()))
    }

    /// [`Self::step_law`] with its undo point (a switch may pay from the
    /// tanks before a later evaluation fails). Out of line, so that a
    /// controller without fade bands never has the undo copy on its stack.
    #[inline(never)]
    fn fading_law(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        h: T,
    ) -> Result<(), Error> {
        let undo = self.undo_point();
        let result = self.step_law(model, q, qd, h);
        if result.is_err() {
            self.restore(&undo);
        }
        result
    }

    /// The law of one sample, with the mode switches it calls for.
    fn step_law(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        h: T,
    ) -> Result<(), Error> {
        match self.law(model, q, qd, Some(h)) {
            Ok(()) => {
                if self.any_wants_switch() {
                    self.switch_modes(q, qd, Some(h))?;
                }
            }
            // A fadeable level that became singular between two samples
            // (it jumped past its band): fade it out now; the kinetic
            // energy it hands on is taken from the last good cycle.
            Err(Error::SingularLevel { level }) if self.fade_out_singular(level) => {
                let mut before = [T::zero(); MAX_LEVELS];
                for (b, d) in before.iter_mut().zip(self.output.diagnostics.levels()) {
                    *b = d.kinetic;
                }
                self.law(model, q, qd, Some(h))?;
                if self.pays_transfers(Some(h)) {
                    self.pay_against(&before);
                    self.law(model, q, qd, Some(h))?;
                }
            }
            Err(e) => return Err(e),
        }
        Ok(())
    }

    /// At a state where the conditioning of a fadeable level has left its
    /// band (continuous time: at an event of its switching function, see
    /// [`Controller::switching`]): flips the mode of every such level, hands
    /// the kinetic energy the flip moves between the levels below to their
    /// local tanks (docs/singularities.md §3), and writes the tank energies
    /// back into `state` (layout of [`Controller::state`], which is read
    /// first). Returns how many levels switched (0: nothing changed). The
    /// law is left evaluated at the new modes (rates, output).
    ///
    /// [`Controller::step`] does the same by itself at every sample.
    pub fn update_modes(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        state: &mut [T],
    ) -> Result<usize, Error> {
        self.set_state(state)?;
        self.law(model, q, qd, None)?;
        if !self.any_wants_switch() {
            return Ok(0);
        }
        let undo = self.undo_point();
        let count = match self.switch_modes(q, qd, None) {
            Ok(count) => count,
            Err(e) => {
                self.restore(&undo);
                return Err(e);
            }
        };
        self.state(state)?;
        Ok(count)
    }

    /// Which levels are active (not faded out), highest priority first;
    /// entries past the number of levels are `true`.
    pub fn active_levels(&self) -> [bool; MAX_LEVELS] {
        let mut out = [true; MAX_LEVELS];
        for (i, o) in out.iter_mut().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control_ref(i) {
                *o = l.is_active();
            }
        }
        out
    }

    /// Sets the modes of the levels (as [`Controller::active_levels`]
    /// returns them), e.g. to evaluate the law at a time before a mode
    /// switch. Nothing else changes: no kinetic energy is handed on.
    ///
    /// # Errors
    ///
    /// A level without a fade band set inactive: [`Error::InvalidParameter`]
    /// with [`Field::Fade`] at that level (nothing changed).
    pub fn set_active_levels(&mut self, active: &[bool; MAX_LEVELS]) -> Result<(), Error> {
        for i in 0..L::COUNT {
            if let (Some(l), Some(false)) = (self.levels.control_ref(i), active.get(i)) {
                if !l.can_fade() {
                    return Err(Error::InvalidParameter {
                        site: Site::Level(u8::try_from(i + 1).unwrap_or(u8::MAX)),
                        field: Field::Fade,
                    });
                }
            }
        }
        for (i, a) in active.iter().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control(i) {
                if l.is_active() != *a {
                    l.toggle();
                }
            }
        }
        Ok(())
    }

    /// While levels are faded out, the motion they would own falls to the
    /// last level, and part of it to no task at all: each faded level `k`
    /// damps it in its own task directions,
    /// `τ_f = −P_rᵀ Σ_k J_kᵀ D_k J_k P_r q̇` (docs/singularities.md §2).
    /// In the range of `P_rᵀ` it changes only the last level's kinetic
    /// energy, and only downwards: `q̇ᵀ τ_f = −Σ_k ‖J_k P_r q̇‖²_{D_k} ≤ 0`.
    fn free_motion_damping(&mut self) -> SVector<T, N> {
        let Some(last) = L::COUNT.checked_sub(1) else {
            return SVector::zeros();
        };
        let u = match self.levels.control_ref(last) {
            Some(l) => l.level_velocity(),
            None => return SVector::zeros(),
        };
        let mut sum = SVector::<T, N>::zeros();
        let mut any = false;
        for i in 0..last {
            if let Some(v) = self.levels.control(i).and_then(|l| l.faded_damping(&u)) {
                sum += v;
                any = true;
            }
        }
        match (any, self.levels.control_ref(last)) {
            (true, Some(l)) => -l.project_tr(&sum),
            _ => SVector::zeros(),
        }
    }

    fn any_wants_switch(&self) -> bool {
        (0..L::COUNT).any(|i| self.levels.control_ref(i).is_some_and(|l| l.wants_switch()))
    }

    /// Flips the levels that want it (the law evaluated at the old modes),
    /// re-evaluates, lets the tanks pay the kinetic energy each level
    /// received, and evaluates once more with the paid tanks. At most three
    /// evaluations of the law, the last two from the decomposition on (the
    /// model and the tasks of the first stand); on error the caller restores
    /// its [`Undo`] point.
    fn switch_modes(
        &mut self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        period: Option<T>,
    ) -> Result<usize, Error> {
        let mut before = [T::zero(); MAX_LEVELS];
        let mut count = 0;
        for i in 0..L::COUNT {
            if let (Some(l), Some(b)) = (self.levels.control(i), before.get_mut(i)) {
                *b = l.kinetic();
                if l.wants_switch() {
                    l.toggle();
                    count += 1;
                }
            }
        }
        // Same (q, q̇): the model and the tasks of the evaluation at the old
        // modes stand (the caller evaluated the law there).
        self.law_from_inputs(q, qd, period)?;
        if self.pays_transfers(period) {
            self.pay_against(&before);
            self.law_from_inputs(q, qd, period)?;
        }
        Ok(count)
    }

    /// Fades out `level` after it failed as singular, if it may fade.
    fn fade_out_singular(&mut self, level: u8) -> bool {
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                if l.is_fadeable_singular(level) {
                    l.toggle();
                    return true;
                }
            }
        }
        false
    }

    /// Whether a mode switch pays its kinetic transfers itself: always in
    /// continuous time; in [`Controller::step`] unless the storage booking
    /// ([`Accounting::Storage`]) already debits every level's kinetic rise
    /// beyond its delivered energy, which includes a switch's transfer.
    fn pays_transfers(&self, period: Option<T>) -> bool {
        period.is_none() || self.accounting != Accounting::Storage
    }

    fn pay_against(&mut self, before: &[T; MAX_LEVELS]) {
        for (i, b) in before.iter().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control(i) {
                let received = l.kinetic() - *b;
                l.pay_transfer(received);
            }
        }
    }

    /// Limits the torque of the last law evaluation (docs/tanks.md §9): with
    /// `base = g + τ_μ + τ_f` (without `g` with limits on `τ − g`; `τ_f` the
    /// free-motion damping of faded levels), the levels in priority
    /// order get the largest scale `s_i ∈ [0, 1]` that keeps
    /// `base + Σ_{j≤i} s_j τ_j^p` inside the limits, and once a level is
    /// scaled (`s_i < 1`) every lower level gets `s = 0`; a joint where
    /// `base` alone is outside is clamped. Writes the torque and the
    /// per-level `torque_scale` into the output. Out of line: its `N`-vector
    /// temporaries stay off the stack of a step without limits.
    #[inline(never)]
    fn limit(&mut self, lim: &TorqueLimits<T, N>, scales: &mut [T; MAX_LEVELS], h: T) {
        let g = self.output.gravity;
        // τ_f (faded levels, dissipative) belongs to the base with τ_μ.
        let mut acc = self.output.tau_mu + self.free_damping + self.barrier_torque;
        if !lim.gravity_excluded {
            acc += g;
        }
        let prev = self.prev_applied;
        let mut open = true;
        for (i, slot) in scales.iter_mut().enumerate().take(L::COUNT) {
            let Some(l) = self.levels.control_ref(i) else {
                continue;
            };
            let tau = l.applied_torque();
            let s = if open {
                lim.fit(&acc, tau, prev.as_ref(), h)
            } else {
                T::zero()
            };
            open = s >= T::one();
            acc += tau * s;
            *slot = s;
            if let Some(d) = self.output.diagnostics.levels.get_mut(i) {
                d.torque_scale = s;
            }
        }
        let boxed = lim.clamp(&acc, prev.as_ref(), h);
        self.output.torque = if lim.gravity_excluded {
            g + boxed
        } else {
            boxed
        };
        // The slew limit acts on the limited quantity (τ, or τ − g).
        self.prev_applied = Some(boxed);
    }

    fn law(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        period: Option<T>,
    ) -> Result<(), Error> {
        self.evaluated = false;
        check_finite(q, Quantity::Position)?;
        check_finite(qd, Quantity::Velocity)?;
        // The model checks its outputs; the hierarchy checks them again (it is
        // public API on its own).
        model.dynamics(q, qd, &mut self.dynamics)?;
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                l.evaluate_task(model, q, qd)?;
            }
        }
        self.law_from_inputs(q, qd, period)
    }

    /// [`Self::law`] from the decomposition on, with `M`, `C`, `g` and the
    /// tasks already evaluated at `(q, q̇)` (they do not depend on the
    /// modes: a mode switch re-evaluates only this part).
    fn law_from_inputs(
        &mut self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        period: Option<T>,
    ) -> Result<(), Error> {
        self.evaluated = false;
        self.hierarchy
            .decompose(&mut self.levels, &self.dynamics, qd)?;

        let last_dim = match L::COUNT.checked_sub(1) {
            Some(i) => self.levels.control_ref(i).map_or(0, |l| l.dim()),
            None => 0,
        };
        let ctx = LawContext {
            chol: self.hierarchy.mass_cholesky(),
            mass: &self.dynamics.mass,
            free: N.saturating_sub(L::DIM.saturating_sub(last_dim)),
        };
        let (mut p0, mut p1) = (T::zero(), T::zero());
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                let (a, b) = l.prepare(&ctx)?;
                p0 += a;
                p1 += b;
            }
        }
        // Sampled mode: book the period that just ended (docs/tanks.md §9).
        self.global_settled = None;
        self.global_unpaid = T::zero();
        if period.is_some() {
            let dq = match (self.accounting, self.prev_q.as_ref()) {
                (Accounting::Euler, _) | (_, None) => None,
                (_, Some(prev)) => Some(q - prev),
            };
            let (mut port, mut leak) = (T::zero(), T::zero());
            for i in 0..L::COUNT {
                if let Some(l) = self.levels.control(i) {
                    let (a, b) = l.settle(dq.as_ref(), self.accounting)?;
                    port += a;
                    leak += b;
                }
            }
            if let (Some(g), Some(_)) = (self.global.as_ref(), dq.as_ref()) {
                let debit = match self.accounting {
                    Accounting::Storage => port + leak.max(T::zero()),
                    _ => port,
                };
                let mut booked = *g;
                self.global_unpaid = booked.settle(debit)?.unpaid;
                self.global_settled = Some(booked);
            }
        }
        let global_tank = match period {
            Some(_) => self.global_settled.or(self.global),
            None => self.global,
        };
        let global_flow = match global_tank.as_ref() {
            Some(g) => Some(match period {
                Some(h) => g.plan(p0, p1, h)?,
                None => g.evaluate(g.energy(), p0, p1),
            }),
            None => None,
        };
        let mut torque = self.dynamics.gravity + self.hierarchy.tau_mu();
        for i in 0..L::COUNT {
            if let Some(l) = self.levels.control(i) {
                torque += l.finish(global_flow, period, qd)?;
            }
        }
        self.free_damping = self.free_motion_damping();
        torque += self.free_damping;
        // Joint-limit barrier (crate::barrier): outside the hierarchy.
        let barrier = crate::barrier::terms(self.barrier.as_ref(), q, qd)?;
        self.barrier_torque = barrier.map_or_else(SVector::zeros, |b| b.torque);
        torque += self.barrier_torque;
        check_finite(&torque, Quantity::Torque)?;

        // Diagnostics.
        let mut d = Diagnostics {
            levels: [LevelDiagnostics::zeroed(); MAX_LEVELS],
            count: L::COUNT,
            global: None,
            kinetic: T::zero(),
            potential: T::zero(),
            tanks: T::zero(),
            storage: T::zero(),
            coriolis_power: qd.dot(self.hierarchy.tau_mu()),
            barrier: barrier.map(|b| b.diagnostics()),
        };
        d.storage += barrier.map_or_else(T::zero, |b| b.potential);
        for (i, slot) in d.levels.iter_mut().enumerate().take(L::COUNT) {
            if let Some(l) = self.levels.control_ref(i) {
                *slot = *l.level_diagnostics();
                d.kinetic += slot.kinetic;
                d.potential += slot.potential;
                d.tanks += slot.tank.unwrap_or_else(T::zero);
                d.storage += slot.storage;
            }
        }
        if let (Some(g), Some(flow)) = (global_tank.as_ref(), global_flow) {
            d.global = Some(GlobalDiagnostics {
                energy: g.energy(),
                beta: flow.beta,
                alpha: flow.alpha,
                power: flow.power,
                rate: flow.rate,
                unpaid: self.global_unpaid,
            });
            d.tanks += g.energy();
            d.storage += g.energy();
        }
        self.global_flow = global_flow;
        self.output = Output {
            torque,
            gravity: self.dynamics.gravity,
            tau_mu: *self.hierarchy.tau_mu(),
            diagnostics: d,
        };
        self.evaluated = true;
        Ok(())
    }

    /// The safe torque for a cycle in which [`Controller::step`] or
    /// [`Controller::evaluate`] failed: [`fallback_torque`] with the gravity
    /// `g(q)` of the last successful cycle (zero before the first one) and
    /// joint damping `d` \[N·m·s/rad\]. Finite for any `q̇` and `d`.
    pub fn fallback_torque(&self, qd: &SVector<T, N>, damping: T) -> SVector<T, N> {
        fallback_torque(&self.output.gravity, qd, damping)
    }

    /// Number of entries of the controller state: `x̂_i` of every tank level,
    /// then the local tank energies (in level order) or `E_g` last.
    pub fn state_len(&self) -> usize {
        self.layout().1 + usize::from(self.global.is_some())
    }

    /// Where each level's entries lie in the flat state, and where `E_g` goes.
    fn layout(&self) -> ([Range<usize>; MAX_LEVELS], usize) {
        let mut chunks: [Range<usize>; MAX_LEVELS] = Default::default();
        let mut at = 0;
        for (i, chunk) in chunks.iter_mut().enumerate().take(L::COUNT) {
            let n = self.levels.control_ref(i).map_or(0, |l| l.state_len());
            *chunk = at..at + n;
            at += n;
        }
        (chunks, at)
    }

    /// Writes the controller state into `out` (length [`Controller::state_len`]).
    ///
    /// Layout: per tank level `i` (in order) `x̂_i` followed by `E_i` for a
    /// local tank; then `E_g` for the global tank.
    pub fn state(&self, out: &mut [T]) -> Result<(), Error> {
        self.check_len(out.len())?;
        let (chunks, at) = self.layout();
        for (i, r) in chunks.into_iter().enumerate().take(L::COUNT) {
            if let (Some(l), Some(chunk)) = (self.levels.control_ref(i), out.get_mut(r)) {
                l.read_state(chunk);
            }
        }
        if let (Some(g), Some(o)) = (self.global.as_ref(), out.get_mut(at)) {
            *o = g.energy();
        }
        Ok(())
    }

    /// Sets the controller state from `s` (layout of [`Controller::state`]).
    /// Non-finite values are rejected and nothing changes.
    ///
    /// Tank energies outside `[0, E^max]` are clamped for the evaluation, which
    /// gives the same rates as the unclamped value (at or above `E^max` the
    /// valve is open for inflow, at or below `0 ≤ E^min` the clutch is
    /// disengaged). An integrator stage may step past the limits by its
    /// truncation error; after each *accepted* step the integrator must apply
    /// [`Controller::project_state`] to its own state, or the energy it
    /// overshot past `E^max` would later be paid out although the tank never
    /// held it.
    pub fn set_state(&mut self, s: &[T]) -> Result<(), Error> {
        self.check_len(s.len())?;
        if !crate::linalg::all_finite(s) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let (chunks, at) = self.layout();
        self.evaluated = false;
        self.prev_q = None;
        for (i, r) in chunks.into_iter().enumerate().take(L::COUNT) {
            if let (Some(l), Some(chunk)) = (self.levels.control(i), s.get(r)) {
                l.write_state(chunk)?;
            }
        }
        if let (Some(g), Some(e)) = (self.global.as_mut(), s.get(at)) {
            let clamped = e.max(T::zero()).min(g.params().e_max());
            g.set_energy(clamped)?;
        }
        Ok(())
    }

    /// Projects an integrated state onto the admissible set: every tank energy
    /// clamped into `[0, E^max]` — in continuous time the valve (21) makes
    /// `E ≤ E^max` exact and the clutch (15) keeps `E ≥ 0`, so the clamp only
    /// removes the integrator's overshoot at those switches (and dissipates it,
    /// as the valve would). Call it after every accepted integration step.
    pub fn project_state(&self, s: &mut [T]) -> Result<(), Error> {
        self.check_len(s.len())?;
        let (chunks, at) = self.layout();
        for (i, r) in chunks.into_iter().enumerate().take(L::COUNT) {
            if let (Some(l), Some(chunk)) = (self.levels.control_ref(i), s.get_mut(r)) {
                l.project_state(chunk);
            }
        }
        if let (Some(g), Some(e)) = (self.global.as_ref(), s.get_mut(at)) {
            *e = e.max(T::zero()).min(g.params().e_max());
        }
        Ok(())
    }

    /// Writes the rates `(x̂̇, Ė)` of the last evaluation into `out` (layout of
    /// [`Controller::state`]).
    ///
    /// # Errors
    ///
    /// [`Error::NotEvaluated`] unless the last [`Controller::evaluate`] (or
    /// [`Controller::step`], whose rates are those applied over its period)
    /// succeeded and the state was neither set ([`Controller::set_state`])
    /// nor reset ([`Controller::reset`]) since: the rates of a failed
    /// evaluation would be a mix of old and new values. `out` is then left
    /// as it was.
    pub fn rates(&self, out: &mut [T]) -> Result<(), Error> {
        self.check_len(out.len())?;
        if !self.evaluated {
            return Err(Error::NotEvaluated);
        }
        let (chunks, at) = self.layout();
        for (i, r) in chunks.into_iter().enumerate().take(L::COUNT) {
            if let (Some(l), Some(chunk)) = (self.levels.control_ref(i), out.get_mut(r)) {
                l.read_rates(chunk);
            }
        }
        if let (Some(flow), Some(o)) = (self.global_flow.as_ref(), out.get_mut(at)) {
            *o = flow.rate;
        }
        Ok(())
    }

    /// The switching functions of the last evaluation: values whose sign
    /// changes exactly where the continuous-time law switches branch, for an
    /// integrator to locate as events. Written into `out` (at most
    /// [`MAX_SWITCHES`], fewer if `out` is shorter); returns how many.
    ///
    /// Order: per level (highest priority first) that uses a local tank
    /// `E_i − E_i^min`, `E_i − E_i^max` and, for a clutch ramp `δ > 0`,
    /// `E_i − (E_i^min + δ)` \[J\] (clutch (15), valve (21), end of the ramp);
    /// then, for a level whose spring has a switch ([`Spring::switching`]),
    /// its value in the units of `x_i` (e.g. `x̂_5 − x_5^d` of the one-sided
    /// spring of Table I level 5, evaluated at `x̂_i` on tank levels, else at
    /// `x_i`); last the global tank's `E_g − E^min`, `E_g − E^max` (and
    /// `E_g − (E^min + δ)`). The number and order are the same at every
    /// evaluation of one controller.
    pub fn switching(&self, out: &mut [T]) -> usize {
        let mut n = 0;
        for i in 0..L::COUNT {
            if let (Some(l), Some(o)) = (self.levels.control_ref(i), out.get_mut(n..)) {
                n += l.switching(o);
            }
        }
        if let (Some(g), Some(o)) = (self.global.as_ref(), out.get_mut(n..)) {
            n += g.switching(o);
        }
        n
    }

    /// After an event of switching function `k` (order of
    /// [`Controller::switching`]), puts the tank energy it measures in the
    /// state `s` (layout of [`Controller::state`]) exactly onto its threshold
    /// (`E^min` or `E^max`), so that the continuous law continues from the
    /// switch itself: sliding on `E^min` or a full tank then gives `Ė = 0`
    /// exactly ([`crate::tank`]). Returns `Ok(false)` and changes nothing for
    /// a function without a threshold (a spring switch, the end of a clutch
    /// ramp) or `k` out of range.
    ///
    /// # Errors
    ///
    /// `s` of the wrong length: [`Error::InvalidParameter`] with
    /// [`Field::Dimensions`].
    pub fn snap_to_switch(&self, k: usize, s: &mut [T]) -> Result<bool, Error> {
        self.check_len(s.len())?;
        let (chunks, at) = self.layout();
        let mut scratch = [T::zero(); MAX_LEVEL_SWITCHES];
        let mut first = 0;
        for (i, r) in chunks.into_iter().enumerate().take(L::COUNT) {
            let Some(l) = self.levels.control_ref(i) else {
                continue;
            };
            let n = l.switching(&mut scratch);
            if k < first + n {
                return Ok(match s.get_mut(r) {
                    Some(chunk) => l.snap_switch(k - first, chunk),
                    None => false,
                });
            }
            first += n;
        }
        if let (Some(g), Some(e)) = (self.global.as_ref(), s.get_mut(at)) {
            if let Some(thr) = k.checked_sub(first).and_then(|j| g.threshold(j)) {
                *e = thr;
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn check_len(&self, len: usize) -> Result<(), Error> {
        if len == self.state_len() {
            Ok(())
        } else {
            Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Dimensions,
            })
        }
    }
}

fn check_finite<T: Real, const N: usize>(v: &SVector<T, N>, what: Quantity) -> Result<(), Error> {
    if crate::linalg::finite(v) {
        Ok(())
    } else {
        Err(Error::NonFinite(what))
    }
}

#[cfg(test)]
#[path = "controller_tests.rs"]
mod tests;
