//! The controller and its cycle: `evaluate` (continuous time) and `step` (one control period).

use core::marker::PhantomData;

use nalgebra::SVector;

use super::{
    check_finite, fallback_torque, Accounting, ControlLevels, Diagnostics, GlobalDiagnostics,
    LawContext, LevelDiagnostics, Output, Policy, TorqueLimits, MAX_LEVELS,
};
use crate::barrier::JointLimitBarrier;
use crate::error::{Field, Quantity, Site};
use crate::hierarchy::Hierarchy;
use crate::model::{Dynamics, Pass, RobotModel};
use crate::observer::MomentumObserver;
use crate::tank::{Flow, Tank};
use crate::{Error, Real};

/// The hierarchical impedance controller: one of the paper's three policies on
/// a tuple of levels `L`, for a robot model `Mdl` with `N` joints.
#[derive(Clone, Debug)]
pub struct Controller<T: Real, Mdl: ?Sized, L, const N: usize> {
    pub(super) levels: L,
    pub(super) policy: Policy<T>,
    pub(super) global: Option<Tank<T>>,
    pub(super) global_flow: Option<Flow<T>>,
    pub(super) period: T,
    pub(super) accounting: Accounting,
    /// `q` of the last committed step (`None`: the next step books nothing).
    pub(super) prev_q: Option<SVector<T, N>>,
    /// `q̇` of the last committed step (read only with `prev_q`).
    pub(super) prev_qd: SVector<T, N>,
    /// The levels' modes at the last committed step (read only with `prev_q`).
    pub(super) prev_modes: [bool; MAX_LEVELS],
    /// The global tank after booking the last period (step path only).
    pub(super) global_settled: Option<Tank<T>>,
    pub(super) global_unpaid: T,
    /// What the global tank owes after the last committed booking \[J\]
    /// (`step` only; docs/tanks.md §9, "A debt"): what neither it nor the
    /// springs could pay, paid back from what it holds before it pays out.
    pub(super) global_debt: T,
    /// The global tank's debt after this evaluation's booking (made
    /// `global_debt` by the commit of the step).
    pub(super) global_debt_next: T,
    pub(super) limits: Option<TorqueLimits<T, N>>,
    /// The free-motion damping `τ_f` of the last evaluation (zero unless a
    /// level is faded out, docs/singularities.md §2).
    pub(super) free_damping: SVector<T, N>,
    /// The hold compensation `τ_h` of the last evaluation (zero outside
    /// `step` with a measured booking; `hold.rs`).
    pub(super) hold_damping: SVector<T, N>,
    /// The torque the last successful step returned (for the slew limit).
    pub(super) prev_applied: Option<SVector<T, N>>,
    /// The joint-limit barrier (crate::barrier), if any, and its torque `τ_b`
    /// of the last evaluation.
    pub(super) barrier: Option<JointLimitBarrier<T, N>>,
    pub(super) barrier_torque: SVector<T, N>,
    /// Whether a barrier torque `τ_b` was held over the period the next
    /// step books (a barrier was set at the last commit; its levels' shares
    /// `Q_iᵀ τ_b` are kept by the levels, and `Σ_i Q_i = I` gives the whole:
    /// `W_b = Σ_i W_{b,i}`, docs/tanks.md §9).
    pub(super) barrier_held: bool,
    /// The external joint torque of the period the current step books
    /// ([`Controller::step_with_external`], or the observer's estimate in
    /// [`Controller::step`]; `None` otherwise).
    pub(super) external: Option<SVector<T, N>>,
    /// The momentum observer [`Controller::step`] books the estimate of, if
    /// any (crate::observer).
    pub(super) observer: Option<MomentumObserver<T, N>>,
    /// The torque the last committed step returned: held over the period
    /// the next step books (read by the observer).
    pub(super) held: SVector<T, N>,
    /// This evaluation's hold error `e_b` \[J\] that no tank pays (≥ 0;
    /// added to `barrier_unpaid` by the commit of the step).
    pub(super) barrier_pending: T,
    /// The hold errors nothing paid since the last reset \[J\].
    pub(super) barrier_unpaid: T,
    /// The barrier's reserve `E_b` after the last committed booking \[J\]
    /// (docs/joint_limits.md §6).
    pub(super) barrier_reserve: T,
    /// `E_b` after this evaluation's booking (made `barrier_reserve` by the
    /// commit of the step).
    pub(super) barrier_reserve_next: T,
    pub(super) hierarchy: Hierarchy<T, N>,
    pub(super) dynamics: Dynamics<T, N>,
    pub(super) output: Output<T, N>,
    /// The per-level results (rates, flows) belong to a successful
    /// evaluation at the current state: false after a failed evaluation, a
    /// state change or a reset, until the next successful one.
    pub(super) evaluated: bool,
    pub(super) _model: PhantomData<fn(&Mdl)>,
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
        levels.try_each(|i, l| {
            let index = u8::try_from(i + 1).unwrap_or(u8::MAX);
            l.configure(index, i + 1 == L::COUNT, &policy)
        })?;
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
            prev_qd: SVector::zeros(),
            prev_modes: [true; MAX_LEVELS],
            global_settled: None,
            global_unpaid: T::zero(),
            global_debt: T::zero(),
            global_debt_next: T::zero(),
            limits: None,
            free_damping: SVector::zeros(),
            hold_damping: SVector::zeros(),
            prev_applied: None,
            barrier: None,
            barrier_torque: SVector::zeros(),
            barrier_held: false,
            external: None,
            observer: None,
            held: SVector::zeros(),
            barrier_pending: T::zero(),
            barrier_unpaid: T::zero(),
            barrier_reserve: T::zero(),
            barrier_reserve_next: T::zero(),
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
    /// The barrier's reserve starts empty.
    pub fn set_joint_limits(&mut self, barrier: Option<JointLimitBarrier<T, N>>) {
        self.barrier = barrier;
        self.barrier_reserve = T::zero();
        self.barrier_reserve_next = T::zero();
        self.evaluated = false;
    }

    /// The momentum observer, if any: its
    /// [`MomentumObserver::external_torque`] is the external torque the last
    /// step booked (unless [`Controller::step_with_external`] was told one).
    pub fn observer(&self) -> Option<&MomentumObserver<T, N>> {
        self.observer.as_ref()
    }

    /// Sets (or, with `None`, removes) a momentum observer of the external
    /// torque (docs/observer.md), for a firmware without torque sensing:
    /// every [`Controller::step`] then runs it on the step's own `M`, `C`,
    /// `g` (no second model evaluation), with the torque the last step
    /// returned as the torque held, and books its estimate beyond the dead
    /// band ([`MomentumObserver::external_torque`]) as
    /// [`Controller::step_with_external`] books a measured one.
    /// [`Controller::step_with_external`] books the torque it is told, and
    /// the observer goes on tracking. The observer starts afresh (reset)
    /// here and at every step that books nothing (after a reset, a failed
    /// step or a state change: the torque held before it is unknown).
    ///
    /// It assumes the torque each step returned was applied: where the
    /// firmware held another one (a drive's own clamp), the difference is
    /// booked as external work. The fallback torque after a failed step is
    /// not (the next step books nothing and restarts the observer).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidParameter`] at [`Site::Observer`] with
    /// [`Field::Period`] if the observer's period is not the controller's.
    pub fn set_observer(&mut self, observer: Option<MomentumObserver<T, N>>) -> Result<(), Error> {
        if let Some(o) = observer.as_ref() {
            if o.period() != self.period {
                return Err(Error::InvalidParameter {
                    site: Site::Observer,
                    field: Field::Period,
                });
            }
        }
        self.observer = observer;
        if let Some(o) = self.observer.as_mut() {
            o.reset();
        }
        Ok(())
    }

    /// The global tank, under [`Policy::GlobalTank`].
    pub fn global_tank(&self) -> Option<&Tank<T>> {
        self.global.as_ref()
    }

    /// The global tank, mutable.
    pub fn global_tank_mut(&mut self) -> Option<&mut Tank<T>> {
        self.global.as_mut()
    }

    /// Every tank of the controller with where it sits: the local tanks in
    /// level order ([`Site::Level`]), then the global tank
    /// ([`Site::GlobalTank`]). Copies, for monitoring (e.g.
    /// [`Tank::check_step`] on each after a step).
    pub fn tanks(&self) -> heapless::Vec<(Site, Tank<T>), { MAX_LEVELS + 1 }> {
        let mut out = heapless::Vec::new();
        self.levels.each_ref(|i, l| {
            if let Some(t) = l.local_tank() {
                let site = Site::Level(u8::try_from(i + 1).unwrap_or(u8::MAX));
                // At most MAX_LEVELS local tanks: the push cannot fail.
                let _ = out.push((site, *t));
            }
        });
        if let Some(g) = self.global {
            let _ = out.push((Site::GlobalTank, g));
        }
        out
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
        self.barrier_unpaid = T::zero();
        self.barrier_reserve = T::zero();
        self.barrier_reserve_next = T::zero();
        let zero = SVector::zeros();
        self.levels
            .try_each(|_, l| l.evaluate_task(model, &Pass::new(q, &zero)))?;
        self.levels.each(|_, l| l.reset_state());
        if let Some(g) = self.global.as_mut() {
            g.reset();
        }
        self.global_debt = T::zero();
        self.global_debt_next = T::zero();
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
    ///
    /// The booking learns what the held torques did from the kinetic energy
    /// the levels gained beyond their own work, which external forces change
    /// too: with a measured external torque use
    /// [`Controller::step_with_external`]; without torque sensing, set a
    /// momentum observer ([`Controller::set_observer`]) and `step` books its
    /// estimate.
    pub fn step(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<&Output<T, N>, Error> {
        self.external = None;
        let cycle = self.cycle(model, q, qd);
        self.external = None;
        cycle?;
        Ok(&self.output)
    }

    /// [`Controller::step`] told the external joint torque `τ_ext` \[N·m, N\]
    /// that acted over the period that just ended (its mean over
    /// `[t_{k−1}, t_k]`, e.g. from joint torque sensors or a momentum
    /// observer; positive where it drives the joint). The booking takes its
    /// work out of each level's kinetic leak, as the joint-limit barrier's
    /// (docs/tanks.md §9, "External work"):
    ///
    /// ```text
    /// W_ext,i = τ_extᵀ Q_{i,k} (q_k − q_{k−1})      [J]   (LevelDiagnostics::external_work)
    /// L_i = T_{i,k} − T_{i,k−1} − W_{i,k−1} − W_{b,i} − W_ext,i,    Σ_i W_ext,i = τ_extᵀ Δq
    /// ```
    ///
    /// so energy an external force put into or took out of a level is
    /// neither charged to its tank nor netted with a hold error: a level's
    /// `S_i − D_i` then rises by at most `Σ W_ext,i`, the total by at most
    /// `Σ τ_extᵀ Δq`. With `τ_ext = 0` this is [`Controller::step`].
    ///
    /// # Errors
    ///
    /// As [`Controller::step`], and [`Error::NonFinite`] with
    /// [`Quantity::ExternalTorque`] for a non-finite `τ_ext`.
    pub fn step_with_external(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        tau_ext: &SVector<T, N>,
    ) -> Result<&Output<T, N>, Error> {
        check_finite(tau_ext, Quantity::ExternalTorque)?;
        self.external = Some(*tau_ext);
        let cycle = self.cycle(model, q, qd);
        self.external = None;
        cycle?;
        Ok(&self.output)
    }

    /// One period of [`Controller::step`] (with the external torque in
    /// `self.external`, if any).
    fn cycle(&mut self, model: &Mdl, q: &SVector<T, N>, qd: &SVector<T, N>) -> Result<(), Error> {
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
        let held = self.barrier.as_ref().map(|_| &self.barrier_torque);
        self.levels.each(|i, l| {
            l.commit(
                h,
                measured,
                scales.get(i).copied().unwrap_or_else(T::one),
                held,
            );
        });
        self.barrier_held = held.is_some();
        self.barrier_unpaid += self.barrier_pending;
        self.barrier_reserve = self.barrier_reserve_next;
        if measured {
            if let (Some(g), Some(booked)) = (self.global.as_mut(), self.global_settled.take()) {
                *g = booked;
            }
            self.global_debt = self.global_debt_next;
        } else if let (Some(g), Some(flow)) = (self.global.as_mut(), self.global_flow.as_ref()) {
            g.commit(flow, h);
        }
        self.prev_q = Some(*q);
        self.prev_qd = *qd;
        self.prev_modes = self.active_levels();
        self.held = self.output.torque;
        Ok(())
    }

    pub(super) fn law(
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
        // public API on its own). The tasks read the model's forward pass.
        let levels = &mut self.levels;
        model.dynamics_with(q, qd, &mut self.dynamics, &mut |at| {
            levels.try_each(|_, l| l.evaluate_task(model, at))
        })?;
        if period.is_some() {
            self.observe(q, qd)?;
        }
        self.law_from_inputs(q, qd, period)
    }

    /// One sample of the momentum observer, if any, on this step's `M`, `C`,
    /// `g`, `U` (docs/observer.md): its estimate of the period that just
    /// ended, beyond the dead band and confirmed by the energy balance,
    /// becomes the external torque the booking is told, unless
    /// [`Controller::step_with_external`] gave one. Restarts the observer
    /// when this step books nothing (the torque held before is unknown).
    /// Out of line: its `N`-vector temporaries stay off the stack of a step
    /// without an observer.
    #[inline(never)]
    fn observe(&mut self, q: &SVector<T, N>, qd: &SVector<T, N>) -> Result<(), Error> {
        let Some(o) = self.observer.as_mut() else {
            return Ok(());
        };
        if self.prev_q.is_none() {
            o.reset();
        }
        o.observe(&self.dynamics, q, qd, &self.held)?;
        if self.external.is_none() {
            self.external = Some(*o.external_torque());
        }
        Ok(())
    }

    /// [`Self::law`] from the decomposition on, with `M`, `C`, `g` and the
    /// tasks already evaluated at `(q, q̇)` (they do not depend on the modes:
    /// a mode switch re-evaluates only this part).
    pub(super) fn law_from_inputs(
        &mut self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        period: Option<T>,
    ) -> Result<(), Error> {
        self.evaluated = false;
        self.hierarchy
            .decompose(&mut self.levels, &self.dynamics, qd)?;

        // What the active levels above the last take; a faded level's
        // directions fall to the last level (docs/singularities.md §2).
        let last = L::COUNT.saturating_sub(1);
        let mut taken = 0;
        self.levels.each_ref(|i, l| {
            if i < last && l.is_active() {
                taken += l.dim();
            }
        });
        let (dq, prev) = match (period, self.accounting, self.prev_q.as_ref()) {
            (None, _, _) | (_, Accounting::Euler, _) | (_, _, None) => (None, None),
            (Some(_), _, Some(prev)) => (Some(q - prev), Some(prev)),
        };
        // The measured motion moves x̂ only where Δq agrees with the
        // measured velocities (a position jump is booked, not followed).
        let motion = match (dq.as_ref(), period) {
            (Some(d), Some(h)) if super::booking::consistent_motion(d, &self.prev_qd, qd, h) => {
                Some(d)
            }
            _ => None,
        };
        let ctx = LawContext {
            chol: self.hierarchy.mass_cholesky(),
            mass: &self.dynamics.mass,
            free: N.saturating_sub(taken),
            dq: motion,
            same_modes: self.prev_modes == self.active_levels(),
            held: period.filter(|_| self.compensates_hold()),
            measured: period.is_some() && self.accounting != Accounting::Euler,
        };
        let (mut p0, mut p1) = (T::zero(), T::zero());
        self.levels.try_each(|_, l| {
            let (a, b) = l.prepare(&ctx)?;
            p0 += a;
            p1 += b;
            Ok::<(), Error>(())
        })?;
        // Sampled mode: book the period that just ended (docs/tanks.md §9).
        self.global_settled = None;
        self.global_unpaid = T::zero();
        self.global_debt_next = self.global_debt;
        self.barrier_pending = T::zero();
        self.barrier_reserve_next = self.barrier_reserve;
        let mut barrier_booking = None;
        if period.is_some() {
            let held = self.barrier_held && dq.is_some();
            let (mut port, mut leak, mut work) = (T::zero(), T::zero(), T::zero());
            let accounting = self.accounting;
            let external = self.external;
            self.levels.try_each(|_, l| {
                let (a, b) = l.settle(dq.as_ref(), accounting, held, external.as_ref())?;
                port += a;
                leak += b;
                work += l.barrier_work();
                Ok::<(), Error>(())
            })?;
            // The barrier as a port: W_b = τ_bᵀ Δq went to the levels
            // (taken out of their leaks above); its hold error
            // e_b = W_b + ΔV_b is what the held barrier torque generated.
            let mut hold = T::zero();
            if let (true, Some(prev)) = (held, prev) {
                let e = self.barrier_hold(work, q, prev)?;
                hold = e;
                barrier_booking = Some((work, hold));
            }
            let global_pays = self.global.is_some() && self.accounting == Accounting::Storage;
            if !global_pays {
                // Local tanks (or no tank, or the port booking): the
                // barrier's own reserve pays (docs/joint_limits.md §6).
                let capacity = self
                    .barrier
                    .as_ref()
                    .map_or_else(T::zero, JointLimitBarrier::reserve_capacity);
                let (reserve, unpaid) =
                    crate::barrier::book_hold_error(self.barrier_reserve, hold, capacity);
                self.barrier_reserve_next = reserve;
                self.barrier_pending = unpaid;
            }
            // Kinetic energy that left the levels under the global tank
            // without a port (a negative net leak) pays its debt back, as a
            // local tank's (docs/tanks.md §9, "A debt").
            let mut returned = T::zero();
            if let (Some(g), Some(_)) = (self.global.as_ref(), dq.as_ref()) {
                let kinetic = match self.accounting {
                    Accounting::Storage => {
                        // The global tank pays e_b, netted with the leak.
                        let net = match barrier_booking {
                            Some((_, e)) => leak + e,
                            None => leak,
                        };
                        returned = (-net).max(T::zero());
                        net.max(T::zero())
                    }
                    _ => T::zero(),
                };
                // What the levels dissipated (a credit) pays the debt before
                // it refills the tank, which could take at most `E^max` of it
                // (as a local tank's, booking.rs).
                let mut debit = port + kinetic;
                let mut carried = (self.global_debt - returned).max(T::zero());
                let repaid_by_credit = super::booking::credit_repaid(debit, carried);
                debit += repaid_by_credit;
                carried -= repaid_by_credit;
                let mut booked = *g;
                self.global_unpaid = booked.settle(debit)?.unpaid;
                self.global_settled = Some(booked);
                if self.global_unpaid > T::zero() {
                    // What the empty tank cannot pay, the springs of its
                    // levels the torque limits scaled give up, the lowest
                    // level first (docs/tanks.md §9, "Torque and slew
                    // limits"); the clutch then plans with their new flow
                    // parts.
                    let owed = self.global_unpaid;
                    let mut left = owed;
                    for i in (0..L::COUNT).rev() {
                        if left <= T::zero() {
                            break;
                        }
                        if let Some(l) = self.levels.control(i).filter(|l| l.uses_tank()) {
                            left = (left - l.spring_pays_global(left)).max(T::zero());
                        }
                    }
                    if left < owed {
                        // What is left, formed again from the potentials
                        // after the payment: `owed − given` would carry the
                        // rounding of the potentials before it, which may
                        // dwarf the rest (as a local tank's rest, booking.rs).
                        let mut paid_port = T::zero();
                        self.levels.each(|_, l| paid_port += l.global_port());
                        let rest = paid_port + kinetic + repaid_by_credit - g.energy();
                        if rest.is_finite() {
                            left = rest.max(T::zero());
                        }
                    }
                    self.global_unpaid = left;
                    if left < owed {
                        (p0, p1) = (T::zero(), T::zero());
                        self.levels.each(|_, l| {
                            let (a, b) = l.flow_parts();
                            p0 += a;
                            p1 += b;
                        });
                    }
                }
                // What is left the tank owes, and what it holds now pays the
                // debt first (docs/tanks.md §9, "A debt"), as a local tank.
                let sum = carried + self.global_unpaid;
                let owed = if sum.is_finite() { sum } else { carried };
                if let Some(booked) = self.global_settled.as_mut() {
                    let repaid = owed.min(booked.energy());
                    if repaid > T::zero() {
                        booked.set_energy(booked.energy() - repaid)?;
                    }
                    self.global_debt_next = owed - repaid;
                }
            }
        }
        let global_tank = match period {
            Some(_) => self.global_settled.or(self.global),
            None => self.global,
        };
        // What the global tank owes after the booking (the Euler tank books
        // no debt): it plans from the entry `E_g − D_g`, as a local tank.
        let global_owed = match self.global_settled {
            Some(_) => self.global_debt_next,
            None => T::zero(),
        };
        let global_flow = match global_tank.as_ref() {
            Some(g) => Some(match period {
                Some(h) => g.plan(global_owed, p0, p1, h)?,
                None => g.evaluate(g.energy(), p0, p1),
            }),
            None => None,
        };
        // Under zero-order hold the springs act at their own
        // force's midpoint, and the held τ_μ, which lengthens q̇ by
        // ½ h² τ_μᵀ M⁻¹ τ_μ, is compensated and limited to the turn the
        // period can follow (hold.rs).
        let held = period.filter(|_| self.compensates_hold());
        let hold = match held {
            Some(h) => self.hold_compensation(qd, h)?,
            None => super::hold::HoldCompensation::none(),
        };
        let tau_mu = self.hierarchy.tau_mu() * hold.scale;
        let mut torque = self.dynamics.gravity + tau_mu;
        let chol = self.hierarchy.mass_cholesky();
        let mass = &self.dynamics.mass;
        // What the global tank owes, shared by its levels by their kinetic
        // energy: each pays its share back with its damping, as a local
        // tank level its own debt (docs/tanks.md §9, "The global tank's debt").
        let owed = held.map_or_else(T::zero, |_| global_owed);
        let mut kinetic = T::zero();
        if owed > T::zero() {
            self.levels.each(|_, l| {
                if l.uses_tank() {
                    kinetic += l.kinetic();
                }
            });
        }
        self.levels.try_each(|_, l| {
            let share = if l.uses_tank() && owed > T::zero() && kinetic > T::zero() {
                owed * (l.kinetic() / kinetic)
            } else {
                T::zero()
            };
            let held = held.map(|h| super::hold::Held {
                h,
                chol,
                owed: share,
            });
            torque += l.finish(global_flow, period, qd, mass, self.period, held)?;
            Ok::<(), Error>(())
        })?;
        self.free_damping = Self::free_motion_damping(&mut self.levels, held.map(|h| (h, chol)));
        torque += self.free_damping;
        self.hold_damping = hold.damping;
        torque += hold.damping;
        // Joint-limit barrier (crate::barrier): outside the hierarchy.
        // Held, its spring force is the secant over the period's motion
        // (crate::barrier, docs/joint_limits.md §6).
        let barrier =
            crate::barrier::terms(self.barrier.as_ref(), q, qd, held.unwrap_or_else(T::zero))?;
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
            coriolis_power: qd.dot(&tau_mu),
            decoupling_hold: hold.work,
            decoupling_scale: hold.scale,
            barrier: barrier.map(|b| {
                let mut diag = b.diagnostics();
                if let Some((work, hold)) = barrier_booking {
                    diag.work = work;
                    diag.hold_error = hold;
                }
                diag.unpaid = self.barrier_unpaid + self.barrier_pending;
                diag.reserve = self.barrier_reserve_next;
                diag
            }),
            clamped_joints: 0,
        };
        if let Some(b) = barrier.as_ref() {
            d.storage += b.potential + self.barrier_reserve_next;
            d.tanks += self.barrier_reserve_next;
        }
        self.levels.each_ref(|i, l| {
            let slot = *l.level_diagnostics();
            d.kinetic += slot.kinetic;
            d.potential += slot.potential;
            d.tanks += slot.tank.unwrap_or_else(T::zero);
            d.storage += slot.storage;
            if let Some(s) = d.levels.get_mut(i) {
                *s = slot;
            }
        });
        if let (Some(g), Some(flow)) = (global_tank.as_ref(), global_flow) {
            d.global = Some(GlobalDiagnostics {
                energy: g.energy(),
                beta: flow.beta,
                alpha: flow.alpha,
                power: flow.power,
                rate: flow.rate,
                unpaid: self.global_unpaid,
                debt: match period {
                    Some(_) => self.global_debt_next,
                    None => self.global_debt,
                },
            });
            d.tanks += g.energy();
            d.storage += g.energy();
        }
        // The terms of S are all ≥ 0: an infinite S is an energy (or their sum)
        // that overflowed, which no booking can use.
        if !d.storage.is_finite() {
            return Err(Error::NonFinite(Quantity::Energy));
        }
        self.global_flow = global_flow;
        self.output = Output {
            torque,
            gravity: self.dynamics.gravity,
            tau_mu,
            diagnostics: d,
        };
        self.evaluated = true;
        Ok(())
    }

    /// The hold error `e_b = W_b + V_b(q_k) − V_b(q_{k−1})` \[J\] of the held
    /// barrier torque, whose work over the last period was `work` (`W_b`),
    /// with the barrier set now on both ends (none: `V_b = 0`). Out of line:
    /// a step without barrier does not carry its frame.
    #[inline(never)]
    fn barrier_hold(&self, work: T, q: &SVector<T, N>, prev: &SVector<T, N>) -> Result<T, Error> {
        let (v_now, v_prev) = self.barrier.as_ref().map_or((T::zero(), T::zero()), |b| {
            (b.potential(q), b.potential(prev))
        });
        let hold = work + v_now - v_prev;
        if hold.is_finite() {
            Ok(hold)
        } else {
            Err(Error::NonFinite(Quantity::ControllerState))
        }
    }

    /// The safe torque for a cycle in which [`Controller::step`] or
    /// [`Controller::evaluate`] failed: [`fallback_torque`] with the gravity
    /// `g(q)` of the last successful cycle (zero before the first one) and
    /// joint damping `d` \[N·m·s/rad\]. Finite for any `q̇` and `d`.
    pub fn fallback_torque(&self, qd: &SVector<T, N>, damping: T) -> SVector<T, N> {
        fallback_torque(&self.output.gravity, qd, damping)
    }
}
