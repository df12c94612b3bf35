//! Closed-loop integration of plant and controller (continuous and sampled mode).
//!
//! # Continuous mode (the paper's system)
//!
//! The state `y = (q, q̇, s)` — configuration, velocity and the controller
//! state `s = (x̂, E)` ([`Controller::state`]) — is integrated by the
//! error-controlled Dormand–Prince 5(4) method of [`crate::integrator`],
//! the law evaluated in every stage: `ctl.set_state(s)`, `τ = ctl.evaluate(q, q̇)`,
//! `q̈` from the plant without gravity with `τ − g(q)` (exact compensation) and
//! the external torque, `ṡ` from [`Controller::rates`]. After every accepted
//! step [`Controller::project_state`] clamps the tank energies into
//! `[0, E^max]`.
//!
//! - **Error norm.** The root mean square over all entries of `y` of the
//!   local error estimate, each scaled by `atol + rtol · |y_i|`
//!   ([`SimOptions::rtol`], [`SimOptions::atol`]; one `atol` for rad, m, rad/s,
//!   m/s and J alike: the defaults `1e-8`, `1e-10` keep the paper's figures to
//!   their stated tolerances).
//! - **Events.** The law's switches ([`Controller::switching`]: tank
//!   thresholds `E^min`, `E^max`, the end of a clutch ramp, the one-sided
//!   spring, a fade band) are located on the dense output, the step is
//!   shortened to end at the crossing, and a tank energy is put exactly onto
//!   its threshold ([`Controller::snap_to_switch`]) before the integration
//!   goes on.
//! - **Sliding.** On `E = E^min` with the paper's switch (`δ = 0`) the core
//!   returns the Filippov solution (equivalent clutch `β_eq = −p0/p1`,
//!   `Ė = 0` exactly, [`phic::tank`]), so a tank that reaches its threshold
//!   stays on it bitwise instead of chattering; a full tank stays on `E^max`
//!   the same way through the valve.
//! - **Outputs.** The integrator steps adaptively; one [`Sample`] (and one
//!   observer call) is produced at every control instant `t_k = k h` from the
//!   dense output, with the law evaluated at the interpolated state. Reference
//!   changes (the `events` hook) and the edges of external pulses restart the
//!   integration there.
//! - **Bounded work, honest errors.** At most [`SimOptions::max_steps`]
//!   attempts per control period and steps no smaller than
//!   [`SimOptions::min_step`]; otherwise the run stops with an error that says
//!   whether it diverged (state not finite) or stalled, at which time, which
//!   active level was near a singularity (its conditioning
//!   `λ_min(J̄_i M⁻¹ J̄_iᵀ)` fallen three orders of magnitude below its
//!   initial value, or two below `NEAR_SINGULAR`; a faded-out level
//!   commands nothing and is no cause), and which tanks slid on their
//!   threshold `E^min` (a sliding clutch can swing within microseconds), from
//!   the last good sample, or from the integrator's last accepted state when
//!   a step stalls (up to a period later, nearer to the singularity).
//!
//! # Sampled mode (as on a robot)
//!
//! The firmware law ([`Controller::step`]) once per period `h`, the torque held
//! over the period, the plant in fixed RK4 sub-steps (it is smooth there).

use anyhow::{anyhow, Result};
use nalgebra::SVector;
use phic::controller::{ControlLevels, Controller, Diagnostics, MAX_LEVELS, MAX_SWITCHES};
use phic::hierarchy::NEAR_SINGULAR;
use phic::model::{Dynamics, KinematicTree, RobotModel, TreeDesc};

use crate::integrator::{Dopri5, Failure, FailureKind, Options, Stats, System};
use crate::scenario::{ExternalTorque, Gravity, Mode, Pulse};

/// The model type of the simulator.
pub type Tree<const N: usize, const F: usize> = KinematicTree<f64, N, F>;

/// One level's recorded quantities at one instant (docs/experiments.md §3).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct LevelSample {
    /// `T_i` \[J\].
    pub kinetic: f64,
    /// `V_i` \[J\].
    pub potential: f64,
    /// Local tank energy `E_i` \[J\] (none without local tank).
    pub tank: Option<f64>,
    /// `S_i` \[J\].
    pub storage: f64,
    /// Clutch `β_i`.
    pub beta: f64,
    /// Valve `α_i`.
    pub alpha: f64,
    /// `‖x_i − x_i^d‖`.
    pub task_error: f64,
    /// `‖x̂_i − x_i‖`.
    pub deviation: f64,
    /// `q̇ᵀ τ_i^p` \[W\].
    pub port_power: f64,
    /// Sampled mode: debit the local tank could not pay this cycle \[J\]
    /// (`phic::controller::LevelDiagnostics::unpaid`).
    pub unpaid: f64,
    /// Sampled mode: what the level owes after this cycle's booking \[J\],
    /// paid back by its damping (`phic::controller::LevelDiagnostics::debt`).
    pub debt: f64,
    /// Condition indicator of `J̄_i M⁻¹ J̄_iᵀ` (levels above the last).
    pub conditioning: Option<f64>,
    /// The level is active (not faded out, docs/singularities.md).
    pub active: bool,
    /// Kinetic energy received in mode switches that neither the level's
    /// tank nor its spring could pay, since the start \[J\].
    pub unpaid_transfer: f64,
    /// Potential the level's spring gave up to pay what its local tank could
    /// not, since the start \[J\]
    /// (`phic::controller::LevelDiagnostics::spring_payment`).
    pub spring_payment: f64,
    /// Sampled mode, a level without a tank (level 1) under a tank policy:
    /// the share `σ_i` of its spring it holds, 1 otherwise
    /// (`phic::controller::LevelDiagnostics::spring_scale`).
    pub spring_scale: f64,
    /// Sampled mode: the joint-limit barrier's work on the level over the
    /// last period \[J\] (`phic::controller::LevelDiagnostics::barrier_work`).
    pub barrier_work: f64,
    /// Sampled mode: the energy the level delivered to the robot over the
    /// last period, `(τ^p_{i,k−1})ᵀ (q_k − q_{k−1})` \[J\]
    /// (`phic::controller::LevelDiagnostics::delivered`; 0 in continuous mode).
    pub delivered: f64,
    /// Sampled mode: the kinetic energy the level received over the last
    /// period beyond what it delivered and the barrier's work on it \[J\]
    /// (`phic::controller::LevelDiagnostics::kinetic_leak`; 0 in continuous mode).
    pub kinetic_leak: f64,
    /// Sampled mode: [`LevelSample::unpaid`] summed since the start \[J\]:
    /// the energy the level generated that its tank could not pay.
    pub unpaid_total: f64,
    /// Sampled mode: the external torque's work on the level summed since
    /// the start, `Σ_k W_ext,i,k` \[J\] (the scenario's pulses, told to
    /// `Controller::step_with_external`; docs/tanks.md §9, "External work").
    pub external_work: f64,
}

impl Default for LevelSample {
    /// All zero, the level active.
    fn default() -> Self {
        Self {
            kinetic: 0.0,
            potential: 0.0,
            tank: None,
            storage: 0.0,
            beta: 0.0,
            alpha: 0.0,
            task_error: 0.0,
            deviation: 0.0,
            port_power: 0.0,
            conditioning: None,
            active: true,
            unpaid: 0.0,
            debt: 0.0,
            unpaid_transfer: 0.0,
            spring_payment: 0.0,
            spring_scale: 1.0,
            barrier_work: 0.0,
            delivered: 0.0,
            kinetic_leak: 0.0,
            unpaid_total: 0.0,
            external_work: 0.0,
        }
    }
}

/// Everything recorded at one instant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Time \[s\].
    pub t: f64,
    /// Reference segment (incremented at every reference step).
    pub segment: usize,
    /// Per level.
    pub levels: Vec<LevelSample>,
    /// `Σ T_i` \[J\].
    pub kinetic: f64,
    /// `Σ V_i` \[J\].
    pub potential: f64,
    /// All tank energies \[J\].
    pub tanks: f64,
    /// Total storage `S` \[J\].
    pub storage: f64,
    /// Global tank energy \[J\].
    pub global_tank: Option<f64>,
    /// Sampled mode: debit the global tank could not pay this cycle \[J\].
    pub global_unpaid: f64,
    /// Sampled mode: [`Sample::global_unpaid`] summed since the start \[J\].
    pub global_unpaid_total: f64,
    /// Sampled mode: what the global tank owes, `D_g` \[J\]
    /// (`phic::controller::GlobalDiagnostics::debt`; 0 without).
    pub global_debt: f64,
    /// Sampled mode: kinetic energy the held decoupling torque would add over
    /// the coming period, which `step` removes \[J\]
    /// (`phic::controller::Diagnostics::decoupling_hold`; 0 in continuous mode).
    pub decoupling_hold: f64,
    /// The fraction of `τ_μ` that `step` held: below 1 where the period
    /// could not follow the turn of the full `τ_μ`
    /// (`phic::controller::Diagnostics::decoupling_scale`; 1 in continuous mode).
    pub decoupling_scale: f64,
    /// Joint-limit barrier: `(V_b [J], q̇ᵀ τ_b [W])`, if one is set
    /// (`V_b` is part of `storage`).
    pub barrier: Option<(f64, f64)>,
    /// Joint-limit barrier, sampled mode: its hold errors no tank paid since
    /// the start \[J\] (`phic::barrier::BarrierDiagnostics::unpaid`; 0
    /// without a barrier).
    pub barrier_unpaid: f64,
    /// Joint-limit barrier, sampled mode: its reserve `E_b` \[J\]
    /// (`phic::barrier::BarrierDiagnostics::reserve`, part of `storage`; 0
    /// without a barrier).
    pub barrier_reserve: f64,
    /// Sampled mode with torque limits: the joints where the limits clamped
    /// the base `g + τ_μ + …` alone this cycle, which no storage books
    /// (`phic::controller::Diagnostics::clamped_joints`).
    pub clamped_joints: usize,
    /// Sampled mode with a momentum observer: the external work the
    /// robot's energy balance showed since the start, `Σ_k W_bal,k` \[J\]
    /// (`phic::observer::MomentumObserver::balance`; 0 without an observer).
    pub external_balance: f64,
    /// Sampled mode with a momentum observer: the external work the
    /// observer's estimate claimed beyond the balance since the start,
    /// `Σ_k e_k` \[J\], which the booking was not told
    /// (`phic::observer::MomentumObserver::unconfirmed`; 0 without).
    pub external_unconfirmed: f64,
    /// Configuration.
    pub q: Vec<f64>,
    /// Velocity.
    pub qd: Vec<f64>,
    /// Commanded torque `τ` of the controller (plant-with-gravity convention).
    pub tau: Vec<f64>,
}

impl Sample {
    /// The total storage net of what the tanks owe, `S − Σ_i D_i − D_g`
    /// \[J\] (docs/tanks.md §9, "A debt"; `S` where nothing is owed).
    pub fn net_storage(&self) -> f64 {
        self.storage - self.owed()
    }

    /// Sampled mode: the external torque's work on the robot since the
    /// start as the booking was told it, `Σ_i` [`LevelSample::external_work`]
    /// \[J\] (0 in continuous mode).
    pub fn external_work(&self) -> f64 {
        self.levels.iter().map(|l| l.external_work).sum()
    }

    /// What the tanks owe, `Σ_i D_i + D_g` \[J\]: energy generated and not
    /// yet paid back (docs/tanks.md §9, "A debt").
    pub fn owed(&self) -> f64 {
        self.levels.iter().map(|l| l.debt).sum::<f64>() + self.global_debt
    }

    fn from_diag(
        t: f64,
        segment: usize,
        d: &Diagnostics<f64>,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
    ) -> Self {
        let levels = d
            .levels()
            .iter()
            .map(|l| LevelSample {
                kinetic: l.kinetic,
                potential: l.potential,
                tank: l.tank,
                storage: l.storage,
                beta: l.beta,
                alpha: l.alpha,
                task_error: l.task_error,
                deviation: l.deviation,
                port_power: l.port_power,
                unpaid: l.unpaid,
                debt: l.debt,
                conditioning: l.conditioning,
                active: l.active,
                unpaid_transfer: l.unpaid_transfer,
                spring_payment: l.spring_payment,
                spring_scale: l.spring_scale,
                barrier_work: l.barrier_work,
                delivered: l.delivered,
                kinetic_leak: l.kinetic_leak,
                unpaid_total: 0.0,
                external_work: l.external_work,
            })
            .collect();
        Self {
            t,
            segment,
            levels,
            kinetic: d.kinetic,
            potential: d.potential,
            tanks: d.tanks,
            storage: d.storage,
            global_tank: d.global.map(|g| g.energy),
            global_unpaid: d.global.map_or(0.0, |g| g.unpaid),
            global_unpaid_total: 0.0,
            global_debt: d.global.map_or(0.0, |g| g.debt),
            decoupling_hold: d.decoupling_hold,
            decoupling_scale: d.decoupling_scale,
            barrier: d.barrier.map(|b| (b.potential, b.power)),
            barrier_unpaid: d.barrier.map_or(0.0, |b| b.unpaid),
            barrier_reserve: d.barrier.map_or(0.0, |b| b.reserve),
            clamped_joints: d.clamped_joints,
            external_balance: 0.0,
            external_unconfirmed: 0.0,
            q: q.to_vec(),
            qd: qd.to_vec(),
            tau: tau.to_vec(),
        }
    }
}

/// The sampled loop's running sums since the start: per level its unpaid
/// debits and the external work on it, the global tank's unpaid debits,
/// and an observer's energy balance and unconfirmed work.
#[derive(Default)]
struct RunningTotals {
    levels: Vec<f64>,
    external: Vec<f64>,
    global: f64,
    balance: f64,
    unconfirmed: f64,
}

impl RunningTotals {
    /// Adds this cycle's unpaid debits, external work and (with an
    /// observer) its `(W_bal, e)`, and writes the totals into `x`.
    fn add(&mut self, x: &mut Sample, observed: Option<(f64, f64)>) {
        self.levels.resize(x.levels.len(), 0.0);
        self.external.resize(x.levels.len(), 0.0);
        for ((total, ext), l) in self
            .levels
            .iter_mut()
            .zip(self.external.iter_mut())
            .zip(x.levels.iter_mut())
        {
            *total += l.unpaid;
            l.unpaid_total = *total;
            *ext += l.external_work;
            l.external_work = *ext;
        }
        self.global += x.global_unpaid;
        x.global_unpaid_total = self.global;
        if let Some((balance, unconfirmed)) = observed {
            self.balance += balance;
            self.unconfirmed += unconfirmed;
        }
        x.external_balance = self.balance;
        x.external_unconfirmed = self.unconfirmed;
    }
}

/// Integration options.
#[derive(Clone, Debug, PartialEq)]
pub struct SimOptions {
    /// Integration mode.
    pub mode: Mode,
    /// Control period `h` \[s\]: the output grid (continuous mode), the
    /// period of the law (sampled mode).
    pub period: f64,
    /// Plant sub-steps per period (sampled mode).
    pub substeps: usize,
    /// Simulated time \[s\].
    pub duration: f64,
    /// Gravity compensation.
    pub gravity: Gravity,
    /// External joint-torque pulses.
    pub pulses: Vec<Pulse>,
    /// Sampled mode: what `step` is told of the external torque of each
    /// period: the pulses' mean (sensed), a momentum observer's estimate, or
    /// nothing.
    pub external_torque: ExternalTorque,
    /// Continuous mode: relative tolerance of the integrator's error norm.
    pub rtol: f64,
    /// Continuous mode: absolute tolerance of the error norm (state units).
    pub atol: f64,
    /// Continuous mode: most integrator attempts per control period.
    pub max_steps: usize,
    /// Continuous mode: smallest integrator step \[s\].
    pub min_step: f64,
}

impl SimOptions {
    /// Default relative tolerance.
    pub const RTOL: f64 = 1e-11;
    /// Default absolute tolerance.
    pub const ATOL: f64 = 1e-13;
    /// Default cap of integrator attempts per control period.
    pub const MAX_STEPS: usize = 2000;
    /// Default smallest integrator step \[s\].
    pub const MIN_STEP: f64 = 1e-12;
}

/// What an observer sees at each control instant `t_k`: the state, the torque
/// the plant actually receives (in the plant-with-gravity convention: `τ_applied`
/// such that `M q̈ + C q̇ + g = τ_applied + τ_ext`), and the resulting `q̈`.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation<const N: usize> {
    /// Time \[s\].
    pub t: f64,
    /// Configuration.
    pub q: SVector<f64, N>,
    /// Velocity.
    pub qd: SVector<f64, N>,
    /// Applied torque (plant with gravity).
    pub tau: SVector<f64, N>,
    /// External torque.
    pub tau_ext: SVector<f64, N>,
    /// Actual acceleration.
    pub qdd: SVector<f64, N>,
}

/// The external joint torque at time `t`.
pub fn external<const N: usize>(pulses: &[Pulse], t: f64) -> SVector<f64, N> {
    let mut v = SVector::zeros();
    for p in pulses {
        if t >= p.start && t < p.start + p.length && p.joint < N {
            v[p.joint] += p.torque;
        }
    }
    v
}

/// The mean external joint torque over `[t0, t1]` (`t0 < t1`), what a
/// firmware's estimator reports for a period: each pulse weighted by the
/// part of the interval it covers.
pub fn external_mean<const N: usize>(pulses: &[Pulse], t0: f64, t1: f64) -> SVector<f64, N> {
    let mut v = SVector::zeros();
    for p in pulses {
        let overlap = (t1.min(p.start + p.length) - t0.max(p.start)).max(0.0);
        if p.joint < N && overlap > 0.0 {
            v[p.joint] += p.torque * overlap / (t1 - t0);
        }
    }
    v
}

/// A copy of a description with gravity switched off.
pub fn without_gravity<const N: usize, const F: usize>(desc: &TreeDesc<N, F>) -> TreeDesc<N, F> {
    let mut d = *desc;
    d.gravity = [0.0; 3];
    d
}

/// Plant model: with and without gravity.
pub struct Plant<const N: usize, const F: usize> {
    /// With gravity (the controller's model).
    pub model: Tree<N, F>,
    /// Without gravity (for exact compensation inside the plant).
    pub free: Tree<N, F>,
}

impl<const N: usize, const F: usize> Plant<N, F> {
    /// Builds both models from a description.
    pub fn new(desc: &TreeDesc<N, F>) -> Result<Self> {
        Ok(Self {
            model: KinematicTree::new(desc).map_err(|e| anyhow!("model: {e}"))?,
            free: KinematicTree::new(&without_gravity(desc)).map_err(|e| anyhow!("model: {e}"))?,
        })
    }
}

/// The plant's acceleration `q̈ = M⁻¹ (τ + τ_ext − C q̇ − g)` as a value.
pub fn acceleration<const N: usize, const F: usize>(
    model: &Tree<N, F>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    tau: &SVector<f64, N>,
    tau_ext: &SVector<f64, N>,
) -> Result<SVector<f64, N>, phic::Error> {
    let mut qdd = SVector::zeros();
    model.forward_dynamics(q, qd, tau, tau_ext, &mut qdd)?;
    Ok(qdd)
}

/// One RK4 step of the plant ([`phic::model::rk4_step`]).
fn rk4_plant<const N: usize>(
    q: &mut SVector<f64, N>,
    qd: &mut SVector<f64, N>,
    h: f64,
    acc: impl FnMut(f64, &SVector<f64, N>, &SVector<f64, N>) -> Result<SVector<f64, N>>,
) -> Result<()> {
    phic::model::rk4_step(q, qd, h, acc)
}

/// Free motion (τ = 0, no gravity) with RK4 at step `h` for `steps` steps from
/// `(q0, qd0)`: returns the largest relative deviation of the kinetic energy
/// `½ q̇ᵀ M q̇` from its initial value (the integrator's energy error).
pub fn free_motion_energy_error<const N: usize, const F: usize>(
    free: &Tree<N, F>,
    q0: SVector<f64, N>,
    qd0: SVector<f64, N>,
    h: f64,
    steps: usize,
) -> Result<f64> {
    let energy = |q: &SVector<f64, N>, qd: &SVector<f64, N>| -> Result<f64> {
        let mut d = Dynamics::default();
        free.dynamics(q, qd, &mut d).map_err(|e| anyhow!("{e}"))?;
        Ok(0.5 * qd.dot(&(d.mass * qd)))
    };
    let (mut q, mut qd) = (q0, qd0);
    let e0 = energy(&q, &qd)?;
    let zero = SVector::zeros();
    let mut worst: f64 = 0.0;
    for _ in 0..steps {
        rk4_plant(&mut q, &mut qd, h, |_, q, qd| {
            acceleration(free, q, qd, &zero, &zero).map_err(|e| anyhow!("{e}"))
        })?;
        worst = worst.max((energy(&q, &qd)? - e0).abs() / e0);
    }
    Ok(worst)
}

/// The controller type on a simulator model.
pub type Ctl<L, const N: usize, const F: usize> = Controller<f64, Tree<N, F>, L, N>;

/// An observer of the control instants.
pub type Observer<'a, L, const N: usize, const F: usize> =
    dyn FnMut(&Observation<N>, &Ctl<L, N, F>) + 'a;

/// Hooks called during a run.
// The `sink` field's type is spelled out as agreed between branches.
#[allow(clippy::type_complexity)]
pub struct Hooks<'a, L, const N: usize, const F: usize> {
    /// Called at every control instant before the law: change references
    /// here; return `true` when a reference changed (starts a new segment).
    pub events: &'a mut dyn FnMut(f64, &mut Ctl<L, N, F>) -> Result<bool>,
    /// Called at every control instant after the law.
    pub observer: Option<&'a mut Observer<'a, L, N, F>>,
    /// Called with the number of completed steps.
    pub progress: Option<&'a dyn Fn(u64)>,
    /// When `Some`, every sample goes here (in time order) and
    /// [`simulate`] returns an empty `Vec`; an error stops the run.
    #[allow(clippy::type_complexity)]
    pub sink: Option<&'a mut dyn FnMut(&Sample) -> Result<()>>,
}

/// Where the samples go.
struct Samples<'a> {
    #[allow(clippy::type_complexity)]
    sink: Option<&'a mut dyn FnMut(&Sample) -> Result<()>>,
    out: Vec<Sample>,
}

impl Samples<'_> {
    fn push(&mut self, s: Sample) -> Result<()> {
        match self.sink.as_mut() {
            Some(sink) => sink(&s),
            None => {
                self.out.push(s);
                Ok(())
            }
        }
    }
}

/// The levels' conditioning at the start and at the last good sample, to
/// name the level near a singularity when a run fails, and the tanks that
/// slid on their threshold then.
#[derive(Default)]
struct Health {
    initial: Vec<Option<f64>>,
    last: Vec<Option<f64>>,
    /// Per level at the last sample: active (a faded-out level commands
    /// nothing, so its conditioning is no cause of a failure).
    active: Vec<bool>,
    /// At the last sample, the tanks sliding on `E^min` (the paper's
    /// switching clutch: `Ė = 0` with `0 < β < 1`): 1-based level, `None`
    /// for the global tank, and the clutch.
    sliding: Vec<(Option<usize>, f64)>,
    t_last: f64,
    /// The time of `last` and `active`: `t_last`, or later (a stalled
    /// step's last accepted state, [`Health::record_conditioning`]).
    t_conditioning: f64,
}

impl Health {
    fn record(&mut self, t: f64, d: &Diagnostics<f64>) {
        self.record_conditioning(t, d);
        self.sliding = Self::sliding_tanks(d);
        self.t_last = t;
    }

    /// Only the levels' conditioning and modes at `t`: a stalled step's
    /// last accepted state, which tells how near a singularity the run got
    /// but not which tanks slid over the period (a sliding clutch swings, so
    /// one state may show none).
    fn record_conditioning(&mut self, t: f64, d: &Diagnostics<f64>) {
        let c: Vec<Option<f64>> = d.levels().iter().map(|l| l.conditioning).collect();
        if self.initial.is_empty() {
            self.initial = c.clone();
        }
        self.last = c;
        self.active = d.levels().iter().map(|l| l.active).collect();
        self.t_conditioning = t;
    }

    /// The tanks sliding on `E^min` in `d`.
    fn sliding_tanks(d: &Diagnostics<f64>) -> Vec<(Option<usize>, f64)> {
        // A clutch ramp (δ > 0) has no sliding mode: there `Ė = p0 + β p1`
        // is not zero for a β inside (0, 1).
        let slides = |beta: f64, rate: f64| beta > 0.0 && beta < 1.0 && rate == 0.0;
        d.levels()
            .iter()
            .enumerate()
            .filter(|(_, l)| l.tank.is_some() && slides(l.beta, l.tank_rate))
            .map(|(i, l)| (Some(i + 1), l.beta))
            .chain(
                d.global
                    .filter(|g| slides(g.beta, g.rate))
                    .map(|g| (None, g.beta)),
            )
            .collect()
    }

    /// The active level (1-based) nearest to a singularity, if one is:
    /// (level, last, initial). A level is when its conditioning has fallen
    /// below `max(10⁻³ c_i(0), 10⁻² NEAR_SINGULAR)`: three orders of
    /// magnitude below its start, or two below [`NEAR_SINGULAR`], whichever
    /// it reaches first, so that a level that started inside the
    /// near-singular band (a task of mixed units, or a start near the
    /// singularity) is named too. The one furthest below its bound is named.
    fn singular(&self) -> Option<(usize, f64, f64)> {
        let mut worst: Option<(usize, f64, f64, f64)> = None;
        for (i, (now, init)) in self.last.iter().zip(&self.initial).enumerate() {
            if !self.active.get(i).copied().unwrap_or(true) {
                continue;
            }
            if let (Some(now), Some(init)) = (now, init) {
                if *init > 0.0 {
                    let bound = (1e-3 * init).max(1e-2 * NEAR_SINGULAR);
                    let ratio = now / bound;
                    if worst.is_none_or(|w| ratio < w.3) {
                        worst = Some((i + 1, *now, *init, ratio));
                    }
                }
            }
        }
        worst
            .filter(|w| w.3 < 1.0)
            .map(|(i, now, init, _)| (i, now, init))
    }

    fn note(&self) -> Option<String> {
        self.singular().map(|(i, now, init)| {
            format!(
                "level {i} is near a singularity (conditioning {now:.1e} at t = {:.4} s, {init:.1e} at the start)",
                self.t_conditioning
            )
        })
    }

    /// What a stop near or at a singular level ends with: the cause, which
    /// for level 1 (no level above it) is its own task Jacobian.
    fn cause(level: usize) -> &'static str {
        if level <= 1 {
            ". Level 1 has no level above it: its own task Jacobian lost rank there \
             (a kinematic singularity, such as an arm stretched towards a goal out of \
             reach); a reachable goal or another start avoids it, or a fade band on level \
             1 (planar.fade_first, robot.fade_first on a position_* template) lets it pass \
             (docs/singularities.md §2)"
        } else {
            ". The task hierarchy has no decomposition there (the level lost directions \
             it needs to the levels above); other goals or starts avoid it, or a fade \
             band lets the level pass (docs/singularities.md)"
        }
    }

    /// [`Health::cause`] of the level the note names, if any.
    fn note_cause(&self) -> &'static str {
        self.singular().map_or("", |(i, _, _)| Self::cause(i))
    }

    /// Why an integration may crawl with a tank sliding on `E^min`
    /// (docs/tanks.md §7): with the paper's switching clutch the sliding
    /// clutch `β = −p0/p1` can swing between 0 and 1 within microseconds.
    /// `more` is a further remedy for the way the integration failed.
    fn clutch_note(&self, more: &str) -> Option<String> {
        if self.sliding.is_empty() {
            return None;
        }
        let name = |&(level, beta): &(Option<usize>, f64)| match level {
            Some(i) => format!("level {i}'s tank (β = {beta:.1e})"),
            None => format!("the global tank (β = {beta:.1e})"),
        };
        let names = self.sliding.iter().map(name).collect::<Vec<_>>().join(", ");
        let its = if self.sliding.len() == 1 {
            "its threshold"
        } else {
            "their thresholds"
        };
        Some(format!(
            "at t = {:.4} s {names} slid on {its} E_min: with the paper's \
             switching clutch the sliding clutch β = −p0/p1 can swing between 0 and 1 \
             within microseconds; a clutch ramp (clutch_ramp > 0 J, docs/tanks.md §4) \
             makes it smooth{more}",
            self.t_last
        ))
    }

    /// The error of a failed controller or plant evaluation at `t` (both modes).
    fn explain(&self, t: f64, e: &phic::Error) -> anyhow::Error {
        let note = self.note().map(|n| format!("; {n}")).unwrap_or_default();
        match e {
            phic::Error::SingularLevel { level } => anyhow!(
                "level {level} singular at t = {t:.4} s (J̄ M⁻¹ J̄ᵀ not positive definite){note}{}",
                Self::cause(usize::from(*level))
            ),
            phic::Error::NonFinite(_) | phic::Error::MassMatrixNotPositiveDefinite => anyhow!(
                "simulation diverged at t = {t:.4} s (state not finite: {e}){note}; try a higher rate, lower gains or tighter tolerances{}",
                self.note_cause()
            ),
            other => anyhow!(
                "controller failed at t = {t:.4} s: {other}{note}{}",
                self.note_cause()
            ),
        }
    }

    /// The error of a failed continuous-mode integration.
    fn failure(&self, f: &Failure, opts: &SimOptions) -> anyhow::Error {
        let t = f.t;
        let phic_err = f
            .error
            .as_ref()
            .and_then(|e| e.downcast_ref::<phic::Error>().copied());
        if let Some(e @ phic::Error::SingularLevel { .. }) = phic_err {
            return self.explain(t, &e);
        }
        let cause = match (&f.error, phic_err) {
            (_, Some(e)) => format!(" (last evaluation: {e})"),
            (Some(e), None) => format!(" (last evaluation: {e})"),
            (None, None) => String::new(),
        };
        let diverged = f.not_finite
            || matches!(
                phic_err,
                Some(phic::Error::NonFinite(_) | phic::Error::MassMatrixNotPositiveDefinite)
            );
        let what = match f.kind {
            FailureKind::MinStep => format!(
                "the step size fell below min_step = {:.1e} s",
                opts.min_step
            ),
            FailureKind::StepCap => format!(
                "more than max_steps = {} integrator steps in one control period",
                opts.max_steps
            ),
            FailureKind::Evaluation => "the law cannot be evaluated there".to_string(),
        };
        // A crawl along a sliding clutch is named as such.
        let clutch = match f.kind {
            FailureKind::MinStep => self.clutch_note(""),
            FailureKind::StepCap => {
                self.clutch_note(", or allow more integrator steps (max_steps)")
            }
            FailureKind::Evaluation => None,
        };
        match (diverged, self.note(), clutch) {
            (true, Some(n), _) => anyhow!(
                "simulation diverged at t = {t:.4} s (state not finite): {n}; {what}{cause}{}",
                self.note_cause()
            ),
            (true, None, _) => anyhow!(
                "simulation diverged at t = {t:.4} s (state not finite): {what}{cause}; try lower gains or tighter tolerances"
            ),
            (false, Some(n), c) => {
                let c = c.map(|c| format!("; {c}")).unwrap_or_default();
                anyhow!(
                    "simulation stalled at t = {t:.4} s: {n}; {what}{cause}{c}{}",
                    self.note_cause()
                )
            }
            (false, None, Some(c)) => {
                anyhow!("simulation stalled at t = {t:.4} s: {what}{cause}; {c}")
            }
            (false, None, None) => anyhow!(
                "simulation stalled at t = {t:.4} s: {what}{cause}; the closed loop is too stiff here for rtol = {:.0e}, atol = {:.0e}: try lower gains",
                opts.rtol,
                opts.atol
            ),
        }
    }
}

/// The closed loop as an ODE system for the integrator: `y = (q, q̇, s)`.
struct Loop<'a, L, const N: usize, const F: usize> {
    plant: &'a Plant<N, F>,
    ctl: &'a mut Ctl<L, N, F>,
    /// External torque of the current piece of the pulses (constant on it).
    ext: SVector<f64, N>,
    g: [f64; MAX_SWITCHES],
}

impl<L, const N: usize, const F: usize> Loop<'_, L, N, F>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    fn split(y: &[f64]) -> (SVector<f64, N>, SVector<f64, N>) {
        (
            SVector::from_column_slice(&y[..N]),
            SVector::from_column_slice(&y[N..2 * N]),
        )
    }

    /// Records in `health` the conditioning at `(t, y)`, the integrator's
    /// last accepted state when a step stalls: up to a period past the last
    /// control instant, and nearer to the singularity it may have stalled
    /// at. Nothing if the law cannot be evaluated there.
    fn record_at(&mut self, health: &mut Health, t: f64, y: &[f64]) {
        let ext = self.ext;
        if t > health.t_last && self.eval(y, &ext).is_ok() {
            health.record_conditioning(t, &self.ctl.output().diagnostics);
        }
    }

    /// The law at `y`: returns `(τ, q̈)` (τ in the plant-with-gravity convention).
    fn eval(
        &mut self,
        y: &[f64],
        ext: &SVector<f64, N>,
    ) -> Result<(SVector<f64, N>, SVector<f64, N>), phic::Error> {
        let (q, qd) = Self::split(y);
        self.ctl.set_state(&y[2 * N..])?;
        let o = self.ctl.evaluate(&self.plant.model, &q, &qd)?;
        let tau = o.torque;
        // Continuous time: g(q) of this very stage, so "sampled" and
        // "exact" compensation coincide.
        let tau_plant = tau - o.gravity;
        let qdd = acceleration(&self.plant.free, &q, &qd, &tau_plant, ext)?;
        Ok((tau, qdd))
    }
}

impl<L, const N: usize, const F: usize> System for Loop<'_, L, N, F>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
        let ext = self.ext;
        let (_, qdd) = self.eval(y, &ext)?;
        dy[..N].copy_from_slice(&y[N..2 * N]);
        dy[N..2 * N].copy_from_slice(qdd.as_slice());
        self.ctl.rates(&mut dy[2 * N..])?;
        Ok(())
    }

    fn switching(&mut self, out: &mut Vec<f64>) {
        let n = self.ctl.switching(&mut self.g);
        out.clear();
        out.extend_from_slice(&self.g[..n]);
    }

    fn snap(&mut self, k: usize, y: &mut [f64]) -> Result<bool> {
        Ok(self.ctl.snap_to_switch(k, &mut y[2 * N..])?)
    }

    /// A located event: a level whose conditioning left its fade band
    /// switches mode (the tanks pay the kinetic energy moved); any other
    /// event snaps as [`System::snap`].
    fn event(&mut self, k: usize, y: &mut [f64]) -> Result<bool> {
        let (q, qd) = Self::split(y);
        let switched = self
            .ctl
            .update_modes(&self.plant.model, &q, &qd, &mut y[2 * N..])?;
        if switched > 0 {
            return Ok(true);
        }
        self.snap(k, y)
    }

    fn project(&mut self, y: &mut [f64]) -> Result<()> {
        Ok(self.ctl.project_state(&mut y[2 * N..])?)
    }
}

/// Runs the closed loop from rest at `q0`; one [`Sample`] per control instant
/// (returned, or given to [`Hooks::sink`]).
pub fn simulate<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    hooks: Hooks<'_, L, N, F>,
) -> Result<Vec<Sample>>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    simulate_with_stats(plant, ctl, q0, opts, hooks).map(|(s, _)| s)
}

/// [`simulate`], also returning the integrator's counters (continuous mode;
/// zero in sampled mode).
pub fn simulate_with_stats<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    hooks: Hooks<'_, L, N, F>,
) -> Result<(Vec<Sample>, Stats)>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    ctl.reset(&plant.model, &q0)
        .map_err(|e| anyhow!("reset: {e}"))?;
    match opts.mode {
        Mode::Continuous => continuous(plant, ctl, q0, opts, hooks),
        Mode::Sampled => sampled(plant, ctl, q0, opts, hooks).map(|s| (s, Stats::default())),
    }
}

fn continuous<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    hooks: Hooks<'_, L, N, F>,
) -> Result<(Vec<Sample>, Stats)>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    let Hooks {
        events,
        mut observer,
        progress,
        sink,
    } = hooks;
    let mut samples = Samples {
        sink,
        out: Vec::new(),
    };
    let h = opts.period;
    let steps = (opts.duration / h).round() as usize;
    let t_end = steps as f64 * h;
    let ns = ctl.state_len();
    let mut y0 = vec![0.0; 2 * N + ns];
    y0[..N].copy_from_slice(q0.as_slice());
    ctl.state(&mut y0[2 * N..])
        .map_err(|e| anyhow!("controller state: {e}"))?;
    // Edges of the external pulses: the right-hand side jumps there.
    let mut breaks: Vec<f64> = opts
        .pulses
        .iter()
        .flat_map(|p| [p.start, p.start + p.length])
        .filter(|&t| t > 0.0 && t < t_end)
        .collect();
    breaks.sort_by(f64::total_cmp);
    breaks.dedup();
    let mut health = Health::default();
    let mut segment = 0;
    if events(0.0, ctl)? {
        segment += 1;
    }
    // A fadeable level that starts at or below its band: its switching
    // function starts beyond its threshold, and events are sign changes, so
    // no event would show it (the firmware's first `step` fades it at once).
    // At rest a switch moves no kinetic energy; a switch may change the
    // conditioning of the levels below, hence the rounds (one per level at
    // most). An error (a level singular at the start) is left to the first
    // evaluation below, which reports it with its time.
    for _ in 0..MAX_LEVELS {
        match ctl.update_modes(&plant.model, &q0, &SVector::zeros(), &mut y0[2 * N..]) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
    }
    let mut sys = Loop {
        plant,
        ctl,
        ext: external::<N>(&opts.pulses, 0.0),
        g: [0.0; MAX_SWITCHES],
    };
    let iopts = Options {
        rtol: opts.rtol,
        atol: opts.atol,
        min_step: opts.min_step,
        max_step: f64::INFINITY,
        first_step: None,
    };
    let mut integ = Dopri5::new(&mut sys, 0.0, &y0, iopts).map_err(|f| health.failure(&f, opts))?;

    // One sample at t from the state y.
    let mut emit = |sys: &mut Loop<'_, L, N, F>,
                    health: &mut Health,
                    t: f64,
                    segment: usize,
                    y: &[f64]|
     -> Result<()> {
        let ext = external::<N>(&opts.pulses, t);
        let (tau, qdd) = sys.eval(y, &ext).map_err(|e| health.explain(t, &e))?;
        let d = sys.ctl.output().diagnostics;
        health.record(t, &d);
        let (q, qd) = Loop::<L, N, F>::split(y);
        samples.push(Sample::from_diag(
            t,
            segment,
            &d,
            q.as_slice(),
            qd.as_slice(),
            tau.as_slice(),
        ))?;
        if let Some(obs) = observer.as_mut() {
            obs(
                &Observation {
                    t,
                    q,
                    qd,
                    tau,
                    tau_ext: ext,
                    qdd,
                },
                sys.ctl,
            );
        }
        Ok(())
    };
    emit(&mut sys, &mut health, 0.0, segment, &y0)?;
    if let Some(p) = progress {
        p(1);
    }
    let mut yk = vec![0.0; y0.len()];
    let mut k = 1;
    let mut next_break = 0;
    let mut used = 0;
    while k <= steps {
        let t_stop = breaks.get(next_break).copied().unwrap_or(t_end);
        let budget = opts.max_steps.saturating_sub(used).max(1);
        let modes = sys.ctl.active_levels();
        let info = match integ.step(&mut sys, t_stop, budget) {
            Ok(info) => info,
            Err(f) => {
                sys.record_at(&mut health, integ.t(), integ.y());
                return Err(health.failure(&f, opts));
            }
        };
        // A level that faded in or out at the step's end (an event at t1)
        // had its old mode before t1: the control instants inside the step
        // are evaluated with it.
        let switched = sys.ctl.active_levels();
        used += info.attempts;
        if used > opts.max_steps {
            let f = Failure {
                kind: FailureKind::StepCap,
                t: info.t1,
                h: integ.next_step(),
                not_finite: false,
                error: None,
            };
            sys.record_at(&mut health, integ.t(), integ.y());
            return Err(health.failure(&f, opts));
        }
        // The control instants in (t0, t1].
        while k <= steps {
            let tk = k as f64 * h;
            if tk > info.t1 {
                break;
            }
            integ.dense(tk, &mut yk);
            let changed = events(tk, sys.ctl)?;
            if changed {
                segment += 1;
            }
            let before_switch = switched != modes && tk < info.t1;
            if before_switch {
                sys.ctl.set_active_levels(&modes)?;
            }
            emit(&mut sys, &mut health, tk, segment, &yk)?;
            if before_switch {
                sys.ctl.set_active_levels(&switched)?;
            }
            if let Some(p) = progress {
                p(k as u64 + 1);
            }
            k += 1;
            used = 0;
            if changed {
                // New references from t_k on: restart there.
                integ
                    .restart(&mut sys, tk, &yk)
                    .map_err(|f| health.failure(&f, opts))?;
                break;
            }
        }
        if next_break < breaks.len() && integ.t() >= t_stop {
            // The external torque of the next piece.
            next_break += 1;
            sys.ext = external::<N>(&opts.pulses, t_stop);
            let y = integ.y().to_vec();
            integ
                .restart(&mut sys, t_stop, &y)
                .map_err(|f| health.failure(&f, opts))?;
        }
    }
    Ok((samples.out, integ.stats()))
}

fn sampled<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    hooks: Hooks<'_, L, N, F>,
) -> Result<Vec<Sample>>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    let Hooks {
        events,
        mut observer,
        progress,
        sink,
    } = hooks;
    let mut samples = Samples {
        sink,
        out: Vec::new(),
    };
    let h = opts.period;
    let steps = (opts.duration / h).round() as usize;
    let model = &plant.model;
    let mut q = q0;
    let mut qd = SVector::<f64, N>::zeros();
    let mut segment = 0;
    let mut health = Health::default();
    let mut totals = RunningTotals::default();
    let exact = opts.gravity == Gravity::Exact;
    if let ExternalTorque::Observed { gain, threshold } = opts.external_torque {
        // The observer watches a robot with gravity whose firmware holds
        // g(q_k) (docs/observer.md): the exact compensation inside the plant
        // would be an external torque to it, of order h.
        if exact {
            return Err(anyhow!(
                "observer_gain = {gain}: the observer watches a plant with gravity whose held \
                 torque contains g(q_k), as on a robot; set gravity = \"sampled\" (the exact \
                 compensation inside the plant would show to it as an external torque)"
            ));
        }
        let observer = phic::observer::MomentumObserver::<f64, N>::new(gain, threshold, h)
            .map_err(|e| anyhow!("observer: {e}"))?;
        ctl.set_observer(Some(observer))
            .map_err(|e| anyhow!("observer_gain: {e}"))?;
    }
    for k in 0..=steps {
        let t = k as f64 * h;
        if events(t, ctl)? {
            segment += 1;
        }
        // The booking is told the external torque of the period that just
        // ended, as a firmware's torque sensing would (docs/tanks.md §9,
        // "External work"); with an observer, `step` books its estimate
        // (docs/observer.md).
        let sensed = opts.external_torque == ExternalTorque::Sensed;
        let stepped = if sensed && !opts.pulses.is_empty() && k > 0 {
            let ext = external_mean::<N>(&opts.pulses, t - h, t);
            ctl.step_with_external(model, &q, &qd, &ext)
        } else {
            ctl.step(model, &q, &qd)
        };
        let o = *stepped.map_err(|e| health.explain(t, &e))?;
        health.record(t, &o.diagnostics);
        let mut sample = Sample::from_diag(
            t,
            segment,
            &o.diagnostics,
            q.as_slice(),
            qd.as_slice(),
            o.torque.as_slice(),
        );
        let observed = ctl.observer().map(|o| (o.balance(), o.unconfirmed()));
        totals.add(&mut sample, observed);
        samples.push(sample)?;
        // Torque held over the period, in the plant's convention.
        let held = match opts.gravity {
            Gravity::Exact => o.torque - o.gravity,
            Gravity::Sampled => o.torque,
        };
        let ext0 = external::<N>(&opts.pulses, t);
        if let Some(obs) = observer.as_mut() {
            let qdd = if exact {
                acceleration(&plant.free, &q, &qd, &held, &ext0)
            } else {
                acceleration(model, &q, &qd, &held, &ext0)
            }
            .map_err(|e| health.explain(t, &e))?;
            let tau = if exact { held + o.gravity } else { held };
            obs(
                &Observation {
                    t,
                    q,
                    qd,
                    tau,
                    tau_ext: ext0,
                    qdd,
                },
                ctl,
            );
        }
        if k == steps {
            if let Some(p) = progress {
                p(k as u64 + 1);
            }
            break;
        }
        let hs = h / opts.substeps as f64;
        for j in 0..opts.substeps {
            let t0 = t + j as f64 * hs;
            let health = &health;
            // The pulses are constant on a sub-step (their edges lie on the
            // control grid): taken at its midpoint, not at each RK4 stage,
            // so that a stage on an edge does not see the next piece (the
            // plant would then apply a sixth of a sub-step less or more of
            // the pulse than its work `τ_p Δq` says).
            let ext = external::<N>(&opts.pulses, t0 + 0.5 * hs);
            rk4_plant(&mut q, &mut qd, hs, |dt, q, qd| {
                if exact {
                    acceleration(&plant.free, q, qd, &held, &ext)
                } else {
                    acceleration(model, q, qd, &held, &ext)
                }
                .map_err(|e| health.explain(t0 + dt, &e))
            })?;
        }
        if let Some(p) = progress {
            p(k as u64 + 1);
        }
    }
    Ok(samples.out)
}
