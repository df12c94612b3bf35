//! One level of a controller: what it holds and how it is built.

use nalgebra::{SMatrix, SVector};

use super::{Booking, LevelDiagnostics};
use crate::error::{Field, Quantity, Site};
use crate::hierarchy::{AsLevel, Level, LevelOps};
use crate::tank::{Flow, Tank, TankParams};
use crate::task::{Damping, LinearSpring, Spring};
use crate::{Error, Real};

/// One level of a controller. It holds its parameters (task, spring,
/// damping, reference, drift gain, fade band: what the user sets), its state
/// (`x̂_i`, the local tank, what the sampled booking remembers: what a failed
/// cycle never changes), and the workspace every evaluation recomputes (the
/// hierarchy level and the law's results), in three separate parts.
#[derive(Clone, Debug)]
pub struct TaskLevel<T: Real, const N: usize, const M: usize, Tk, Sp> {
    pub(super) params: Params<T, M, Tk, Sp>,
    pub(super) state: State<T, N, M>,
    pub(super) work: Workspace<T, N, M>,
    /// The level's number `i` (from 1), set by [`Controller::new`](super::Controller::new).
    pub(super) index: u8,
    /// Whether the level runs with a tank (`i ≥ 2`, or level 1 with a fade
    /// band, under a tank policy).
    pub(super) uses_tank: bool,
    /// Whether the controller runs a tank policy (local or global tanks):
    /// then `step` books every level's sampled exchange, level 1's included.
    pub(super) under_tanks: bool,
}

/// What the user sets; the law reads it and never writes it.
#[derive(Clone, Debug)]
pub(super) struct Params<T: Real, const M: usize, Tk, Sp> {
    pub(super) task: Tk,
    pub(super) spring: Sp,
    pub(super) damping: Damping<T, M>,
    /// `x_i^d`.
    pub(super) reference: SVector<T, M>,
    /// `K_P,i`.
    pub(super) drift: Option<SMatrix<T, M, M>>,
    /// Fade band `(c_off, c_on)` of the relative conditioning, if the level
    /// may be faded out (docs/singularities.md).
    pub(super) fade: Option<(T, T)>,
}

/// What a level carries from one cycle to the next. Written only by a reset,
/// [`Controller::set_state`](super::Controller::set_state) (and the user's
/// setters [`TaskLevel::set_xhat`], [`TaskLevel::tank_mut`]), the commit of a
/// step, and a mode switch (which the controller undoes if the cycle fails).
#[derive(Clone, Debug)]
pub(super) struct State<T: Real, const N: usize, const M: usize> {
    /// The deviated coordinate `x̂_i`.
    pub(super) xhat: SVector<T, M>,
    /// The local tank `E_i` with its parameters.
    pub(super) tank: Option<Tank<T>>,
    /// Kinetic energy received in mode switches that neither the tank nor
    /// the spring could pay \[J\].
    pub(super) unpaid_transfer: T,
    /// Potential the spring gave up to pay what the tank could not, summed
    /// since the reset \[J\] ([`crate::task::give_up`]).
    pub(super) spring_payment: T,
    /// What the level's tank and spring could not pay in the measured
    /// booking and still owe \[J\] (≥ 0): the level's next credits pay it
    /// before they fill the tank (docs/tanks.md §9, "An empty tank").
    pub(super) debt: T,
    /// `σ_i ∈ [0, 1]`, the share of its potential a level without a tank
    /// (level 1) holds and pulls with: `σ_i V_i`, `σ_i G_i`
    /// (docs/tanks.md §9, "Level 1"); 1 on tank levels.
    pub(super) spring_scale: T,
    /// The torque limits' scale `s_i` of the last committed step.
    pub(super) prev_scale: T,
    /// A level without a tank: `V_i` at `prev_xhat` before the share
    /// `σ_i`, with the spring and reference of the last committed step.
    pub(super) prev_full_potential: T,
    /// `τ^p_i`, `x̂_i`, `T_i` of the last committed step (docs/tanks.md §9).
    pub(super) prev_torque: SVector<T, N>,
    pub(super) prev_xhat: SVector<T, M>,
    /// `V_i` at `prev_xhat` with the spring and reference of the last
    /// committed step; `None` after [`TaskLevel::set_spring`] or
    /// [`TaskLevel::set_reference`], when the booking evaluates it anew.
    pub(super) prev_potential: Option<T>,
    pub(super) prev_kinetic: T,
    /// `h κ_i` of the last committed step: the part of `x̂_i`'s Euler
    /// step that the next measured booking replaces by the measured
    /// `J̄_i Δq` (`None`: the level did not integrate `κ_i` then).
    pub(super) prev_motion: Option<SVector<T, M>>,
    /// `J̄_i` of the last committed step: the measured level motion of the
    /// period is `J̄_{i,k} Δq_k`, in the coordinates the held force `F_{i,k}`
    /// worked in (`W_{i,k} = F_{i,k}ᵀ J̄_{i,k} Δq_k`).
    pub(super) prev_jbar: SMatrix<T, M, N>,
    /// `Q_iᵀ τ_b` of the last committed step with a barrier (`Q_i = Z_iᵀ J̄_i`,
    /// `Q_r = P_r`): the level's share of the held barrier torque.
    pub(super) prev_barrier: SVector<T, N>,
}

/// What every evaluation recomputes from `(q, q̇)`, the parameters and the state.
#[derive(Clone, Debug)]
pub(super) struct Workspace<T: Real, const N: usize, const M: usize> {
    /// The hierarchy's quantities of the level (its mode included).
    pub(super) level: Level<T, N, M>,
    /// `x̂_i` of this cycle: the state's, with the measured level motion of
    /// the last period in place of its Euler estimate (docs/tanks.md §9).
    pub(super) xhat: SVector<T, M>,
    /// `D_i` of this cycle.
    pub(super) damping_matrix: SMatrix<T, M, M>,
    /// `G_i = (∂V_i/∂x)ᵀ` at `x̂_i` (tank levels) or `x_i`.
    pub(super) spring_gradient: SVector<T, M>,
    /// `V_i` \[J\] (`σ_i V_i` on a level without a tank).
    pub(super) potential: T,
    /// `σ_i` of this cycle, after the booking (docs/tanks.md §9, "Level 1").
    pub(super) spring_scale: T,
    /// `V_i` and `G_i` of the spring at `x_i` before the scale `σ_i` (a level
    /// without a tank; the booking rescales them).
    pub(super) full_spring: (T, SVector<T, M>),
    /// `ŵ_i = w_i + K_P,i (x_i − x̂_i)`, the drift-compensated higher-level velocity.
    pub(super) drift_compensated: SVector<T, M>,
    /// Flow parts `p0_i = κᵀ D κ`, `p1_i = ŵᵀ (D κ − G)` of [`crate::tank`].
    pub(super) p0: T,
    pub(super) p1: T,
    pub(super) xhat_dot: SVector<T, M>,
    pub(super) force: SVector<T, M>,
    pub(super) torque: SVector<T, N>,
    /// The fraction `γ_i ∈ [0, 1]` of the level's velocity `q̇_i` that its
    /// held debt damping takes this period (`step`; 0 without a debt).
    pub(super) debt_trim: T,
    /// The share `h s_i ρ_i ∈ [0, 1]` of the period the level's held
    /// damping takes (`step` above the last level; 0 otherwise).
    pub(super) damping_fraction: T,
    pub(super) flow: Option<Flow<T>>,
    pub(super) diag: LevelDiagnostics<T>,
    /// The local tank after booking the last period (step path only).
    pub(super) settled: Option<Tank<T>>,
    pub(super) booking: Booking<T>,
    /// What a mode switch may change in the state (the tank, `x̂_i`, the
    /// sums), kept for a cycle that fails after it ([`super::fade`]).
    pub(super) undo: Ledger<T, M>,
}

/// The part of a level's [`State`] a mode switch pays from.
#[derive(Copy, Clone, Debug)]
pub(super) struct Ledger<T: Real, const M: usize> {
    pub(super) tank: Option<T>,
    pub(super) xhat: SVector<T, M>,
    pub(super) unpaid_transfer: T,
    pub(super) spring_payment: T,
    pub(super) debt: T,
}

impl<T: Real, const N: usize, const M: usize, Tk, Sp> TaskLevel<T, N, M, Tk, Sp>
where
    Sp: Spring<T, M>,
{
    /// A level from its task, spring, damping and initial reference `x_i^d`.
    /// Parameters are validated by [`Controller::new`](super::Controller::new), which knows the level.
    pub fn new(task: Tk, spring: Sp, damping: Damping<T, M>, reference: SVector<T, M>) -> Self {
        Self {
            params: Params {
                task,
                spring,
                damping,
                reference,
                drift: None,
                fade: None,
            },
            state: State {
                xhat: SVector::zeros(),
                tank: None,
                unpaid_transfer: T::zero(),
                spring_payment: T::zero(),
                debt: T::zero(),
                spring_scale: T::one(),
                prev_scale: T::one(),
                prev_full_potential: T::zero(),
                prev_torque: SVector::zeros(),
                prev_xhat: SVector::zeros(),
                prev_potential: None,
                prev_kinetic: T::zero(),
                prev_motion: None,
                prev_jbar: SMatrix::zeros(),
                prev_barrier: SVector::zeros(),
            },
            work: Workspace {
                level: Level::default(),
                xhat: SVector::zeros(),
                damping_matrix: SMatrix::zeros(),
                spring_gradient: SVector::zeros(),
                potential: T::zero(),
                spring_scale: T::one(),
                full_spring: (T::zero(), SVector::zeros()),
                drift_compensated: SVector::zeros(),
                p0: T::zero(),
                p1: T::zero(),
                xhat_dot: SVector::zeros(),
                force: SVector::zeros(),
                torque: SVector::zeros(),
                debt_trim: T::zero(),
                damping_fraction: T::zero(),
                flow: None,
                diag: LevelDiagnostics::zeroed(),
                settled: None,
                booking: Booking::default(),
                undo: Ledger {
                    tank: None,
                    xhat: SVector::zeros(),
                    unpaid_transfer: T::zero(),
                    debt: T::zero(),
                    spring_payment: T::zero(),
                },
            },
            index: 0,
            uses_tank: false,
            under_tanks: false,
        }
    }

    /// Lets the level fade out near an algorithmic singularity
    /// (docs/singularities.md): it becomes inactive when its relative
    /// conditioning `c_i` ([`Level::relative_conditioning`]) falls to
    /// `c_off`, and active again when `c_i` (of `J_i P_i`) has risen to
    /// `c_on`. Requires `0 < c_off < c_on ≤ 1` and a level above the last
    /// ([`Controller::new`](super::Controller::new) checks, [`Field::Fade`]).
    /// On level 1 it makes the level a tank level under the tank policies:
    /// it then needs a drift gain, and under local tanks a tank
    /// (docs/singularities.md §2, "Level 1").
    pub fn with_fade(mut self, c_off: T, c_on: T) -> Self {
        self.params.fade = Some((c_off, c_on));
        self
    }

    /// The fade band `(c_off, c_on)`, if any.
    pub fn fade(&self) -> Option<(T, T)> {
        self.params.fade
    }

    /// Sets the drift-compensation gain `K_P,i` (SPD; s⁻¹ in the units of
    /// `x`), needed by every level `i ≥ 2` of a tank policy and by a level
    /// 1 with a fade band.
    pub fn with_drift_gain(mut self, kp: SMatrix<T, M, M>) -> Self {
        self.params.drift = Some(kp);
        self
    }

    /// Gives the level a local tank (and, under [`Policy::LocalTanks`](super::Policy::LocalTanks), the
    /// drift gain it needs must be set too).
    pub fn with_tank(mut self, params: TankParams<T>) -> Self {
        self.state.tank = Some(Tank::new(params));
        self
    }

    /// [`Self::with_tank`] when `params` is `Some` (a controller built for
    /// several policies: only [`Policy::LocalTanks`](super::Policy::LocalTanks)
    /// takes local tanks); `None` leaves the level as it is.
    pub fn with_optional_tank(self, params: Option<TankParams<T>>) -> Self {
        match params {
            Some(p) => self.with_tank(p),
            None => self,
        }
    }

    /// [`Self::with_fade`] when `band = Some((c_off, c_on))`; `None` leaves
    /// the level as it is.
    pub fn with_optional_fade(self, band: Option<(T, T)>) -> Self {
        match band {
            Some((off, on)) => self.with_fade(off, on),
            None => self,
        }
    }

    /// The task.
    pub fn task(&self) -> &Tk {
        &self.params.task
    }

    /// The spring.
    pub fn spring(&self) -> &Sp {
        &self.params.spring
    }

    /// Replaces the spring (a gain change; takes effect next cycle).
    pub fn set_spring(&mut self, spring: Sp) {
        self.params.spring = spring;
        self.state.prev_potential = None;
    }

    /// The damping design.
    pub fn damping(&self) -> &Damping<T, M> {
        &self.params.damping
    }

    /// Replaces the damping design (takes effect next cycle).
    pub fn set_damping(&mut self, damping: Damping<T, M>) {
        self.params.damping = damping;
    }

    /// The reference `x_i^d`.
    pub fn reference(&self) -> &SVector<T, M> {
        &self.params.reference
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
        self.params.reference = reference;
        self.state.prev_potential = None;
        Ok(())
    }

    /// The deviated coordinate `x̂_i` (meaningful on tank levels).
    pub fn xhat(&self) -> &SVector<T, M> {
        &self.state.xhat
    }

    /// Sets `x̂_i` (finite).
    pub fn set_xhat(&mut self, xhat: SVector<T, M>) -> Result<(), Error> {
        if !crate::linalg::finite(&xhat) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        self.state.xhat = xhat;
        self.state.prev_motion = None;
        Ok(())
    }

    /// The local tank, if any.
    pub fn tank(&self) -> Option<&Tank<T>> {
        self.state.tank.as_ref()
    }

    /// The local tank, mutable (to inspect or reset it).
    pub fn tank_mut(&mut self) -> Option<&mut Tank<T>> {
        self.state.tank.as_mut()
    }

    /// The hierarchy quantities of this level from the last evaluation.
    pub fn hierarchy(&self) -> &Level<T, N, M> {
        &self.work.level
    }

    /// The task force `F_i` of the last evaluation.
    pub fn force(&self) -> &SVector<T, M> {
        &self.work.force
    }

    /// The projected torque `τ_i^p = J̄_iᵀ F_i` of the last evaluation.
    pub fn projected_torque(&self) -> &SVector<T, N> {
        &self.work.torque
    }

    /// The damping matrix `D_i` of the last evaluation.
    pub fn damping_matrix(&self) -> &SMatrix<T, M, M> {
        &self.work.damping_matrix
    }

    /// `x̂̇_i` of the last evaluation (`ẋ_i` on levels without tank).
    pub fn xhat_dot(&self) -> &SVector<T, M> {
        &self.work.xhat_dot
    }

    /// The diagnostics of the last evaluation.
    pub fn diagnostics(&self) -> &LevelDiagnostics<T> {
        &self.work.diag
    }
}

/// A one-dimensional level with a linear spring.
pub type ScalarLevel<T, const N: usize, Tk> = TaskLevel<T, N, 1, Tk, LinearSpring<T, 1>>;

impl<T: Real, const N: usize, Tk> ScalarLevel<T, N, Tk> {
    /// A scalar level: linear spring `V = ½ k (x − x^d)²` (`k` ≥ 0, in
    /// N·m/rad or N/m as the task), constant damping `d` (≥ 0, N·m·s/rad or
    /// N·s/m), reference `x^d = goal` and drift gain `K_P = kp` (> 0, s⁻¹).
    ///
    /// # Errors
    ///
    /// A negative or non-finite `k` or `d` ([`LinearSpring::isotropic`],
    /// [`Damping::isotropic`]); `kp` and the reference are checked by
    /// [`Controller::new`](super::Controller::new).
    pub fn scalar(task: Tk, k: T, d: T, goal: T, kp: T) -> Result<Self, Error> {
        Ok(TaskLevel::new(
            task,
            LinearSpring::isotropic(k)?,
            Damping::isotropic(d)?,
            SVector::<T, 1>::new(goal),
        )
        .with_drift_gain(SMatrix::<T, 1, 1>::new(kp)))
    }
}

impl<T, const N: usize, const M: usize, Tk, Sp> AsLevel<T, N> for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
{
    const DIM: usize = M;
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N> {
        &mut self.work.level
    }
}
