//! The per-level law: spring, damping, tank flow and task force (docs/tasks.md, docs/tanks.md §3–§5).

use nalgebra::{SMatrix, SVector};

use super::hold::Held;
use super::{Booking, LevelDiagnostics, Policy, TaskLevel};
use crate::error::{Field, Quantity, Site};
use crate::hierarchy::LevelOps;
use crate::model::Pass;
use crate::tank::Flow;
use crate::task::{check_spd, Damping, Spring, Structure, Task};
use crate::{Error, Real};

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

/// Shared inputs of the per-level law in one evaluation.
pub struct LawContext<'a, T: Real, const N: usize> {
    pub(super) chol: &'a crate::linalg::Cholesky<T, N>,
    pub(super) mass: &'a SMatrix<T, N, N>,
    /// Joints the active levels above the last leave free,
    /// `n − Σ_{i<r, active} m_i` (a faded level's directions fall to the
    /// last level).
    pub(super) free: usize,
    /// `Δq = q_k − q_{k−1}` of the period the measured booking books, if it
    /// agrees with the measured velocities (`None`: no booking this cycle,
    /// or a position jump, which `x̂` does not follow).
    pub(super) dq: Option<&'a SVector<T, N>>,
    /// Whether the levels' modes (active or faded out) are those of the
    /// step that held the torque: then every `J̄_i` of this decomposition
    /// continues the one kept at the commit.
    pub(super) same_modes: bool,
    /// [`Controller::step`] under zero-order hold (tank policies with a
    /// measured booking): its period `h` \[s\], which bounds every level's
    /// held damping (docs/tanks.md §9, "Damping the period can hold").
    pub(super) held: Option<T>,
    /// Whether this is [`Controller::step`] with a measured booking: then a
    /// level without a tank holds its spring at the share `σ_i` the booking
    /// left (docs/tanks.md §9, "Level 1"); else at 1, the paper's law.
    pub(super) measured: bool,
}

/// The per-level law through which [`Controller`] evaluates a level.
pub trait LevelLaw<T: Real, Mdl: ?Sized, const N: usize> {
    /// Task dimension `m_i`.
    fn dim(&self) -> usize;

    /// Validates the level's parameters for its place and the policy, and
    /// configures it (called once by [`Controller::new`]).
    fn configure(&mut self, index: u8, last: bool, policy: &Policy<T>) -> Result<(), Error>;

    /// Evaluates `x_i`, `J_i`, `J̇_i` at the state of `at` into the
    /// hierarchy workspace.
    fn evaluate_task(&mut self, model: &Mdl, at: &Pass<'_, T, N>) -> Result<(), Error>;

    /// The hierarchy view of the level.
    fn hierarchy_level(&mut self) -> &mut dyn LevelOps<T, N>;

    /// Spring, damping and the tank flow coefficients `(p0, p1)` (zero
    /// without tank) after the decomposition.
    fn prepare(&mut self, ctx: &LawContext<'_, T, N>) -> Result<(T, T), Error>;

    /// Completes the law with the clutch decision; returns `τ_i^p`. With
    /// `held` (`step` under zero-order hold, `hold.rs`) the spring force is
    /// the one half-way along the motion it causes over the period. `mass`
    /// is `M(q)` and `control_period` the controller's `h` \[s\] (also in
    /// continuous time), for the damping of a level in debt (booking.rs).
    fn finish(
        &mut self,
        clutch_global: Option<Flow<T>>,
        period: Option<T>,
        qd: &SVector<T, N>,
        mass: &SMatrix<T, N, N>,
        control_period: T,
        held: Option<Held<'_, T, N>>,
    ) -> Result<SVector<T, N>, Error>;

    /// `τ_i^p` of the last evaluation.
    fn applied_torque(&self) -> &SVector<T, N>;

    /// Diagnostics of the last evaluation.
    fn level_diagnostics(&self) -> &LevelDiagnostics<T>;

    /// Kinetic energy `T_i` of the last evaluation \[J\].
    fn kinetic(&self) -> T;

    /// Whether the level has a tank under the policy (its own or the
    /// global one): levels `i ≥ 2`, and level 1 with a fade band.
    fn uses_tank(&self) -> bool;
}

impl<T, Mdl, const N: usize, const M: usize, Tk, Sp> LevelLaw<T, Mdl, N>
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
        if !crate::linalg::finite(&self.params.reference) {
            return Err(invalid(Field::Reference));
        }
        self.under_tanks = !matches!(policy, Policy::Classical);
        // Level 1 has no tank in the paper's design (nothing above it to
        // track), unless it may fade: then, as every fadeable level, it needs
        // an anchor `x̂_1` that stays put while it is out and a tank that
        // pays the kinetic energy it receives when it comes back
        // (docs/singularities.md §2, "Level 1").
        let tank_level = index >= 2 || (self.params.fade.is_some() && !last);
        self.uses_tank = tank_level && self.under_tanks;
        if self.state.tank.is_some() && (!tank_level || !matches!(policy, Policy::LocalTanks)) {
            // The other policies would not use it: a tank the user believes
            // in but that does nothing is refused.
            return Err(invalid(Field::LocalTank));
        }
        if self.uses_tank {
            if !Tk::EUCLIDEAN {
                return Err(Error::TankOnManifold { level: index });
            }
            match &self.params.drift {
                Some(kp) if check_spd(kp) => {}
                _ => return Err(invalid(Field::DriftGain)),
            }
            if matches!(policy, Policy::LocalTanks) && self.state.tank.is_none() {
                return Err(invalid(Field::LocalTank));
            }
        }
        if let Some((off, on)) = self.params.fade {
            let band_ok =
                off.is_finite() && on.is_finite() && T::zero() < off && off < on && on <= T::one();
            if !band_ok || last {
                return Err(invalid(Field::Fade));
            }
        }
        self.work.level.set_active(true);
        self.state.unpaid_transfer = T::zero();
        self.work.level.structure = self.params.task.structure();
        if let Structure::Selection(idx) = &self.work.level.structure {
            if idx.iter().any(|&k| k >= N) {
                return Err(invalid(Field::Task));
            }
        }
        Ok(())
    }

    fn evaluate_task(&mut self, model: &Mdl, at: &Pass<'_, T, N>) -> Result<(), Error> {
        self.params
            .task
            .evaluate(model, at, &mut self.work.level.task)?;
        if !crate::linalg::finite(&self.work.level.task.x) {
            return Err(Error::NonFinite(Quantity::TaskCoordinates));
        }
        Ok(())
    }

    fn hierarchy_level(&mut self) -> &mut dyn LevelOps<T, N> {
        &mut self.work.level
    }

    fn prepare(&mut self, ctx: &LawContext<'_, T, N>) -> Result<(T, T), Error> {
        self.work.xhat = self.state.xhat;
        self.work.spring_scale = if ctx.measured {
            self.state.spring_scale
        } else {
            T::one()
        };
        if let (Some(dq), Some(motion), true) = (
            ctx.dq,
            self.state.prev_motion.as_ref(),
            self.work.level.is_active(),
        ) {
            // The level's motion over the period as measured, `J̄_i Δq`,
            // in place of its Euler estimate `h κ_{i,k−1}` (docs/tanks.md §9).
            // The last level takes the period's mean projector: through
            // `J̄_{r,k}` alone its motion would contain a first-order share of
            // the higher levels' (`P_r` turns while they move).
            if self.work.level.is_last() && ctx.same_modes {
                let half = (T::one() + T::one()).recip();
                let mean = (self.state.prev_jbar + self.work.level.jbar()) * half;
                self.work.xhat += mean * dq - motion;
            } else {
                self.work.xhat += self.state.prev_jbar * dq - motion;
            }
        }
        if !self.work.level.is_active() {
            // Faded out: the spring keeps its energy (at x̂, frozen, on tank
            // levels), the level neither follows nor fills its tank:
            // p0 = p1 = 0. Its damping matrix is kept (the modal design needs
            // `Λ_i`, which does not exist here) for the free-motion damping
            // (`faded_damping`); a constant design is evaluated as usual.
            self.evaluate_spring();
            self.work.drift_compensated.fill(T::zero());
            if !matches!(self.params.damping, Damping::Modal { .. }) {
                self.params
                    .damping
                    .matrix(
                        &SMatrix::zeros(),
                        &self.params.spring.stiffness(),
                        &mut self.work.damping_matrix,
                    )
                    .map_err(|_| Error::DampingDesign { level: self.index })?;
            }
            self.work.p0 = T::zero();
            self.work.p1 = T::zero();
            return Ok((T::zero(), T::zero()));
        }
        let stiffness = self.params.spring.stiffness();
        if matches!(self.params.damping, Damping::Modal { .. }) {
            if !self.modal_from_remaining(ctx, &stiffness)? {
                self.modal_from_inertia(ctx, &stiffness)?;
            }
        } else {
            self.params
                .damping
                .matrix(&SMatrix::zeros(), &stiffness, &mut self.work.damping_matrix)
                .map_err(|_| Error::DampingDesign { level: self.index })?;
        }
        self.work.damping_fraction = T::zero();
        if !matches!(self.params.damping, Damping::Modal { .. }) {
            if let (Some(h), Some(a)) = (ctx.held, self.work.level.mobility()) {
                self.hold_damping(h, a);
            }
        }
        self.evaluate_spring();
        if self.uses_tank {
            self.tank_flow_parts();
            Ok((self.work.p0, self.work.p1))
        } else {
            self.work.p0 = T::zero();
            self.work.p1 = T::zero();
            Ok((T::zero(), T::zero()))
        }
    }

    fn finish(
        &mut self,
        global: Option<Flow<T>>,
        period: Option<T>,
        qd: &SVector<T, N>,
        mass: &SMatrix<T, N, N>,
        control_period: T,
        held: Option<Held<'_, T, N>>,
    ) -> Result<SVector<T, N>, Error> {
        self.work.debt_trim = T::zero();
        let clutch = match (self.uses_tank, global, &self.state.tank) {
            (false, _, _) => Clutch::None,
            (true, Some(flow), _) => Clutch::Global(flow),
            (true, None, _) => Clutch::Local { period },
        };
        let x = self.work.level.task.x;
        let (beta, flow) = match clutch {
            Clutch::None => {
                self.work.xhat_dot = *self.work.level.xdot();
                (T::one(), None)
            }
            Clutch::Global(flow) => (flow.beta, Some(flow)),
            Clutch::Local { period } => {
                let booked = self.work.settled.as_ref().filter(|_| period.is_some());
                let tank = booked
                    .or(self.state.tank.as_ref())
                    .ok_or(Error::InvalidParameter {
                        site: Site::Level(self.index),
                        field: Field::LocalTank,
                    })?;
                let flow = match period {
                    // From the entry `E_i − D_i` after the booking, so a
                    // level that owes pays it back before it tracks again
                    // (the Euler tank books no debt).
                    Some(h) => {
                        let owed = match booked {
                            Some(_) => self.work.booking.debt,
                            None => T::zero(),
                        };
                        tank.plan(owed, self.work.p0, self.work.p1, h)?
                    }
                    // At the integrated coordinate `E_i − D_i`: a level in
                    // debt has `β = 0` whatever `E^min` (docs/singularities.md §3).
                    None => {
                        tank.evaluate(tank.energy() - self.state.debt, self.work.p0, self.work.p1)
                    }
                };
                (flow.beta, Some(flow))
            }
        };
        let active = self.work.level.is_active();
        let (beta, mut flow) = if active {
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
            self.work.xhat_dot = self.work.drift_compensated * beta + self.work.level.kappa();
        }
        if active {
            let damping = self.work.damping_matrix * self.work.xhat_dot;
            self.work.force = -self.work.spring_gradient - damping;
            if let (Some(held), true) = (held, self.uses_tank) {
                // (16) with the spring at x̂ + ½ δ̂, half-way along the
                // motion the held force itself causes (hold.rs; tank levels).
                let delta = super::hold::force_motion(
                    &self.work.level,
                    held.chol,
                    &self.work.force,
                    held.h,
                );
                let half = (T::one() + T::one()).recip();
                let (_, g) = self
                    .params
                    .spring
                    .potential(&(self.work.xhat + delta * half), &self.params.reference);
                self.work.force = -g - damping;
            }
            self.work.torque = self.work.level.projected_torque(&self.work.force);
            // A level in debt pays it back (booking.rs): a local tank level,
            // a level under the global tank its share of that tank's debt,
            // and level 1 (no tank) under either policy, each at the rate of
            // its own damping `p0_i` (level 1: `ẋ_1ᵀ D_1 ẋ_1`; docs/tanks.md
            // §9, "A debt" and "Level 1").
            let debt = match (clutch, held) {
                (Clutch::Global(_), Some(held)) => held.owed,
                _ => self.work.booking.debt,
            };
            if let (Some(held), true) = (held, debt > T::zero()) {
                let p0 = match clutch {
                    Clutch::Local { .. } | Clutch::Global(_) => Some(self.work.p0),
                    Clutch::None if self.under_tanks => {
                        let xd = self.work.level.xdot();
                        Some(xd.dot(&(self.work.damping_matrix * xd)))
                    }
                    _ => None,
                };
                if let Some(p0) = p0 {
                    let level = &self.work.level;
                    let room = (T::one() - self.work.damping_fraction).max(T::zero());
                    let (tau, gamma) =
                        super::booking::debt_damping(level, mass, debt, p0, held.h, room);
                    self.work.torque += tau;
                    self.work.debt_trim = gamma;
                }
            }
            // Continuous time: a local level in debt damps itself by the
            // same rule as a rate, which pays the debt at the entry
            // `E_i − D_i` (below 0, so `α = 0` and `Ė = p`).
            if let (None, Clutch::Local { .. }, true) =
                (period, clutch, self.state.debt > T::zero())
            {
                let (tau, credit) = super::booking::debt_damping_rate(
                    &self.work.level,
                    mass,
                    self.state.debt,
                    self.work.p0,
                    control_period,
                );
                self.work.torque += tau;
                flow = flow.map(|f| Flow {
                    power: f.power + credit,
                    rate: f.rate + credit,
                    ..f
                });
            }
        } else {
            self.work.xhat_dot.fill(T::zero());
            self.work.force.fill(T::zero());
            self.work.torque.fill(T::zero());
        }
        if !crate::linalg::finite(&self.work.torque) {
            return Err(Error::NonFinite(Quantity::Torque));
        }
        self.work.flow = flow;
        let local = matches!(clutch, Clutch::Local { .. });
        let tank_energy = if local {
            let booked = self.work.settled.as_ref().filter(|_| period.is_some());
            booked.or(self.state.tank.as_ref()).map(|t| t.energy())
        } else {
            None
        };
        let booking = if period.is_some() {
            self.work.booking
        } else {
            Booking::default()
        };
        let kinetic = self.work.level.kinetic_energy();
        self.work.diag = LevelDiagnostics {
            kinetic,
            potential: self.work.potential,
            tank: tank_energy,
            storage: kinetic + self.work.potential + tank_energy.unwrap_or_else(T::zero),
            beta,
            alpha: flow.map_or_else(T::zero, |f| f.alpha),
            task_error: self.params.spring.error(&x, &self.params.reference),
            deviation: if self.uses_tank {
                (self.work.xhat - x).norm()
            } else {
                T::zero()
            },
            port_power: qd.dot(&self.work.torque),
            potential_rate: self.work.spring_gradient.dot(&self.work.xhat_dot),
            tank_rate: if local {
                flow.map_or_else(T::zero, |f| f.rate)
            } else {
                T::zero()
            },
            // This level's own flow p_i(β) = p0_i + β p1_i (under the global
            // tank, `flow.power` is the sum over the levels).
            tank_power: match clutch {
                Clutch::None => T::zero(),
                Clutch::Global(_) => self.work.p0 + beta * self.work.p1,
                Clutch::Local { .. } => flow.map_or_else(T::zero, |f| f.power),
            },
            delivered: booking.delivered,
            kinetic_leak: booking.leak,
            barrier_work: booking.barrier,
            external_work: booking.external,
            unpaid: booking.unpaid,
            debt: if period.is_some() {
                booking.debt
            } else {
                self.state.debt
            },
            torque_scale: T::one(),
            conditioning: self.work.level.relative_conditioning(),
            active,
            unpaid_transfer: self.state.unpaid_transfer,
            spring_payment: self.state.spring_payment + booking.spring,
            spring_scale: self.work.spring_scale,
        };
        Ok(self.work.torque)
    }

    fn applied_torque(&self) -> &SVector<T, N> {
        &self.work.torque
    }

    fn level_diagnostics(&self) -> &LevelDiagnostics<T> {
        &self.work.diag
    }

    fn kinetic(&self) -> T {
        self.work.level.kinetic_energy()
    }

    fn uses_tank(&self) -> bool {
        self.uses_tank
    }
}

/// What the spring of a tank level gives up (docs/tanks.md §9, "An empty tank").
impl<T: Real, const N: usize, const M: usize, Tk, Sp> TaskLevel<T, N, M, Tk, Sp>
where
    Sp: Spring<T, M>,
{
    /// On an active tank level, from `x̂_i`, `G_i` and `D_i` of this cycle:
    /// `ŵ_i = w_i + K_P,i (x_i − x̂_i)`, `p0_i = κ_iᵀ D_i κ_i` and
    /// `p1_i = ŵ_iᵀ (D_i κ_i − G_i)` ((14), (18); [`crate::tank`]).
    fn tank_flow_parts(&mut self) {
        let x = self.work.level.task.x;
        let kp = self.params.drift.unwrap_or_else(SMatrix::zeros);
        self.work.drift_compensated = self.work.level.w() + kp * (x - self.work.xhat);
        let kappa = *self.work.level.kappa();
        let dk = self.work.damping_matrix * kappa;
        self.work.p0 = kappa.dot(&dk);
        self.work.p1 = self
            .work
            .drift_compensated
            .dot(&(dk - self.work.spring_gradient));
    }

    /// The spring pays `debt` \[J\] (≥ 0) that the level's tank cannot:
    /// this cycle's `x̂_i` moves towards `x_i^d` until `V_i` has fallen by
    /// `debt`, or to `x_i^d` ([`crate::task::give_up`]), and `V_i`, `G_i`
    /// and the flow parts follow. Returns the potential given up \[J\]
    /// (0 without a debt, on a level without tank, or on a result out of
    /// range, which leaves everything as it was).
    pub(super) fn spring_pays(&mut self, debt: T) -> T {
        let zero = T::zero();
        if !(self.uses_tank && debt > zero && debt.is_finite()) {
            return zero;
        }
        let (xhat, v, g, given) = crate::task::give_up(
            &self.params.spring,
            &self.work.xhat,
            &self.params.reference,
            debt,
        );
        let finite = crate::linalg::finite(&xhat) && crate::linalg::finite(&g) && v.is_finite();
        if !(finite && given >= zero && given.is_finite()) {
            return zero;
        }
        self.work.xhat = xhat;
        self.work.potential = v;
        self.work.spring_gradient = g;
        if self.work.level.is_active() {
            self.tank_flow_parts();
        }
        given
    }

    /// This cycle's spring `V_i`, `G_i`: at `x̂_i` on a tank level, else at
    /// `x_i` ([`Self::spring_at_x`]).
    fn evaluate_spring(&mut self) {
        if self.uses_tank {
            let (v, g) = self
                .params
                .spring
                .potential(&self.work.xhat, &self.params.reference);
            self.work.potential = v;
            self.work.spring_gradient = g;
        } else {
            self.spring_at_x();
        }
    }

    /// A level without a tank: its spring at `x_i`, held at this cycle's
    /// share `σ_i` (`σ_i V_i`, `σ_i G_i`; docs/tanks.md §9, "Level 1").
    fn spring_at_x(&mut self) {
        let (v, g) = self
            .params
            .spring
            .potential(&self.work.level.task.x, &self.params.reference);
        self.work.full_spring = (v, g);
        self.rescale_spring(self.work.spring_scale);
    }

    /// Bounds the level's damping to what the period `h` can hold
    /// (docs/tanks.md §9, "Damping the period can hold"): held over the
    /// period, the damping alone maps the level's velocity `κ_i` to
    /// `(I − h Λ_i⁻¹ D_i) κ_i`, which overshoots rest once
    /// `h λ_max(Λ_i⁻¹ D_i) > 1` and grows past 2. So
    ///
    /// ```text
    /// D_i ← s_i D_i,   s_i = min(1, 1 / (h ρ_i)),   ρ_i = λ_max(Λ_i⁻¹ D_i) = λ_max(L⁻¹ D_i L⁻ᵀ)   [1/s]
    /// ```
    ///
    /// (`L Lᵀ = Λ_i`), which damps no mode past rest. The bound
    /// `tr(D_i) tr(Λ_i⁻¹) ≥ ρ_i` (`mobility`, from the decomposition)
    /// decides first; only where `h tr(D_i) tr(Λ_i⁻¹) > 1` is `ρ_i` formed
    /// (as `−λ_min(−L⁻¹ D_i L⁻ᵀ)`, a certified bound). The share of the
    /// period the damping takes (`h s_i ρ_i`, or its bound) is kept: the
    /// debt damping does not exceed what it leaves. Only for a constant
    /// damping: chosen for the level's inertia with the levels above it
    /// active, it can exceed the period once one of them fades out, when
    /// the level owns directions where it is lighter. A modal design
    /// follows the inertia (`2ζ ω_j` per mode, redesigned every cycle); its
    /// limit is the spring's own `ω_j h`, the user's gains.
    #[cold]
    #[inline(never)]
    fn hold_damping(&mut self, h: T, mobility: T) {
        let bound = h * self.work.damping_matrix.trace() * mobility;
        if !(bound.is_finite() && bound >= T::zero()) {
            return;
        }
        if bound <= T::one() {
            self.work.damping_fraction = bound;
            return;
        }
        let Some(chol) = self
            .work
            .level
            .lambda()
            .and_then(crate::linalg::Cholesky::new)
        else {
            return;
        };
        // X = L⁻¹ D L⁻ᵀ (D symmetric), negated for λ_min.
        let mut x = self.work.damping_matrix;
        chol.solve_lower_mut(&mut x);
        x.transpose_mut();
        chol.solve_lower_mut(&mut x);
        x.neg_mut();
        crate::linalg::symmetrize(&mut x);
        let Some(rate) = crate::linalg::min_eigenvalue(&x).map(|v| -v * h) else {
            return;
        };
        if rate > T::one() {
            self.work.damping_matrix /= rate;
            self.work.damping_fraction = T::one();
        } else {
            self.work.damping_fraction = rate.max(T::zero());
        }
    }

    /// Holds this cycle's spring at the share `sigma` of `full_spring`.
    pub(super) fn rescale_spring(&mut self, sigma: T) {
        let (v, g) = &self.work.full_spring;
        self.work.spring_scale = sigma;
        self.work.potential = *v * sigma;
        self.work.spring_gradient = g * sigma;
    }

    /// A level without a tank (level 1) under the measured booking: its
    /// storage `S_1 = T_1 + σ_1 V_1` changed by `debit` over the last period
    /// (docs/tanks.md §9, "Level 1"). A gain softens the spring by as much,
    /// a loss gives back what an earlier gain took, at most to `σ_1 = 1`:
    ///
    /// ```text
    /// σ_1' = max(0, σ_1 − d / V_1)   (d > 0),     σ_1' = min(1, σ_1 − d / V_1)   (d < 0)
    /// ```
    ///
    /// so `S_1` does not rise. `rest = d − σ_1 V_1` is given formed without
    /// `σ_1 V_1` (which may dwarf `d`): the held potential `σ_1' V_1` is
    /// `−rest`, and what is left unpaid once `σ_1' = 0` is `rest`. Returns
    /// the potential given up \[J\] (the payment) and the unpaid rest.
    pub(super) fn spring_softens(&mut self, debit: T, rest: T) -> (T, T) {
        let (zero, one) = (T::zero(), T::one());
        let (v, _) = self.work.full_spring;
        let sigma = self.work.spring_scale;
        let held = self.work.potential;
        if !(debit.is_finite() && rest.is_finite() && v.is_finite() && v >= zero) {
            return (zero, debit.max(zero));
        }
        if debit > zero {
            if v <= zero || sigma <= zero {
                return (zero, debit);
            }
            if rest >= zero {
                self.rescale_spring(zero);
                return (held, rest);
            }
            self.rescale_spring((-rest / v).min(sigma));
            ((held - self.work.potential).max(zero), zero)
        } else {
            if sigma < one {
                let next = if v > zero { -rest / v } else { one };
                self.rescale_spring(next.max(sigma).min(one));
            }
            (zero, zero)
        }
    }
}

/// The damping design `D_i` of the modal kind (docs/tasks.md §6).
impl<T: Real, const N: usize, const M: usize, Tk, Sp> TaskLevel<T, N, M, Tk, Sp>
where
    Sp: Spring<T, M>,
{
    /// The unprojected task inertia `(J_r M⁻¹ J_rᵀ)⁻¹` the modal design uses
    /// on a last level that is not a task on all joints (see
    /// [`Self::modal_from_remaining`] for that case; levels above the last
    /// use `Λ_i`).
    #[inline(never)]
    fn task_inertia(&self, ctx: &LawContext<'_, T, N>) -> Result<SMatrix<T, M, M>, Error> {
        let fail = Error::DampingDesign { level: self.index };
        let y: SMatrix<T, N, M> = ctx.chol.solve_tr(&self.work.level.task.j);
        let mut a: SMatrix<T, M, M> = self.work.level.task.j * y;
        crate::linalg::symmetrize(&mut a);
        crate::linalg::Cholesky::new(&a)
            .map(|c| c.inverse())
            .ok_or(fail)
    }

    /// For a last level that is a task on all joints (`x_r = q`, the
    /// Justin-like level 3), the modal design on the inertia of what the
    /// levels above leave free: `P_rᵀ M P_r = M P_r` (docs/tasks.md §6;
    /// `M Z_iᵀ = J̄_iᵀ Λ_i` makes the two equal), of rank `n − Σ_{i<r} m_i`,
    /// as a factor `F Fᵀ` (pivoted Cholesky, [`crate::linalg::psd_factor`])
    /// for [`Damping::matrix_from_factor`]. Damping then acts only where the
    /// level can move. The factor reads only the diagonal and the `rank`
    /// pivot columns of `M P_r`, so neither the product nor the design costs
    /// more than `O(rank · n²)` (no `n × n` product, no `n × n`
    /// eigen-decomposition). Returns `false` (nothing done) for every other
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
        let all_joints = match &self.work.level.structure {
            Structure::Selection(idx) => M == N && idx.iter().enumerate().all(|(k, &j)| k == j),
            Structure::Dense => false,
        };
        if !(self.work.level.is_last() && all_joints) {
            return Ok(false);
        }
        let fail = Error::DampingDesign { level: self.index };
        // The factor reads the symmetric part of `M P_r`, and of it only the
        // diagonal and the pivot columns.
        let (mass, p) = (ctx.mass, self.work.level.p());
        let diag = SVector::<T, M>::from_fn(|i, _| {
            let row = mass_row(mass, i);
            p.data.0.get(i).map_or_else(T::zero, |p_i| dot(&row, p_i))
        });
        let column = |k: usize| {
            let sym = remaining_inertia_column(mass, p, k);
            Some(core::array::from_fn(|i| {
                sym.get(i).copied().unwrap_or_else(T::zero)
            }))
        };
        // With no direction left (`free = 0`) the factor is zero: nothing
        // to damp.
        let (f, rank) =
            crate::linalg::psd_factor_of_columns(&diag, column, ctx.free).ok_or(fail)?;
        self.params
            .damping
            .matrix_from_factor(&f, rank, stiffness, &mut self.work.damping_matrix)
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
        let design = match self.work.level.lambda() {
            Some(lambda) => {
                self.params
                    .damping
                    .matrix(lambda, stiffness, &mut self.work.damping_matrix)
            }
            None => {
                let lambda = self.task_inertia(ctx)?;
                self.params
                    .damping
                    .matrix(&lambda, stiffness, &mut self.work.damping_matrix)
            }
        };
        design.map_err(|_| Error::DampingDesign { level: self.index })
    }
}

/// Row `i` of the mass matrix.
fn mass_row<T: Real, const N: usize>(mass: &SMatrix<T, N, N>, i: usize) -> [T; N] {
    let cols = &mass.data.0;
    core::array::from_fn(|l| {
        cols.get(l)
            .and_then(|c| c.get(i))
            .copied()
            .unwrap_or_else(T::zero)
    })
}

/// `Σ_l a_l b_l`, summed in the order of a matrix product's entry.
fn dot<T: Real, const N: usize>(a: &[T; N], b: &[T; N]) -> T {
    let mut terms = a.iter().zip(b.iter());
    let first = terms.next().map_or_else(T::zero, |(x, y)| *x * *y);
    terms.fold(first, |acc, (x, y)| acc + *x * *y)
}

/// Column `k` of the symmetric part of the remaining inertia,
/// `((M P)_ik + (M P)_ki) / 2`, each product entry summed in the order of
/// the matrix product `M P` (so the factor equals the one of the whole
/// symmetrised product, bit for bit).
fn remaining_inertia_column<T: Real, const N: usize>(
    mass: &SMatrix<T, N, N>,
    p: &SMatrix<T, N, N>,
    k: usize,
) -> [T; N] {
    let zero = [T::zero(); N];
    let p_k = p.data.0.get(k).unwrap_or(&zero);
    // (M P)_ik for all i at once: Σ_l M_l P_lk over the columns M_l of M.
    let mut col = [T::zero(); N];
    let mut terms = mass.data.0.iter().zip(p_k.iter());
    if let Some((m_0, p_0k)) = terms.next() {
        for (c, m) in col.iter_mut().zip(m_0) {
            *c = *m * *p_0k;
        }
    }
    for (m_l, p_lk) in terms {
        for (c, m) in col.iter_mut().zip(m_l) {
            *c += *m * *p_lk;
        }
    }
    // (M P)_ki = (row k of M) · P_i.
    let row = mass_row(mass, k);
    let half = nalgebra::convert::<f64, T>(0.5);
    for (i, (c, p_i)) in col.iter_mut().zip(p.data.0.iter()).enumerate() {
        if i != k {
            *c = (*c + dot(&row, p_i)) * half;
        }
    }
    col
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Each column of the remaining inertia is the column of the
        /// symmetrised product `M P`, bit for bit (any `M`, symmetric or
        /// not), and the diagonal the product's diagonal.
        #[test]
        fn remaining_inertia_column_is_the_symmetrised_product(
            m in proptest::collection::vec(-3.0f64..3.0, 7 * 7),
            p in proptest::collection::vec(-1.5f64..1.5, 7 * 7),
        ) {
            let m = SMatrix::<f64, 7, 7>::from_column_slice(&m);
            let p = SMatrix::<f64, 7, 7>::from_column_slice(&p);
            let mut full = m * p;
            for i in 0..7 {
                prop_assert_eq!(dot(&mass_row(&m, i), &p.data.0[i]).to_bits(), full[(i, i)].to_bits());
            }
            crate::linalg::symmetrize(&mut full);
            for k in 0..7 {
                let col = remaining_inertia_column(&m, &p, k);
                for i in 0..7 {
                    prop_assert_eq!(col[i].to_bits(), full[(i, k)].to_bits());
                }
            }
        }
    }
}
