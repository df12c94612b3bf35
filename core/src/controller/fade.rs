//! Fading levels out and back in near algorithmic singularities (docs/singularities.md).

use nalgebra::{SMatrix, SVector};

use crate::linalg::Cholesky;

use super::{Accounting, ControlLevels, Controller, Output, TaskLevel, MAX_LEVELS};
use crate::error::{Field, Site};
use crate::model::RobotModel;
use crate::tank::Flow;
use crate::task::Spring;
use crate::{Error, Real};

/// A level's side of the mode switches.
pub trait LevelFade<T: Real, const N: usize> {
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

    /// Level joint velocity `q̇_i` of the last decomposition (`P_r q̇` on
    /// the last level).
    fn level_velocity(&self) -> SVector<T, N>;

    /// `P_iᵀ v` with the level's projector (used with the last level's `P_r`).
    fn project_tr(&self, v: &SVector<T, N>) -> SVector<T, N>;

    /// The level's projector `P_i` (used with the last level's `P_r`).
    fn projector(&self) -> &SMatrix<T, N, N>;

    /// On a faded level: `tr(D_i J_i P_r M⁻¹ P_rᵀ J_iᵀ)` \[1/s\] with the
    /// last level's projector `p_r` and `M = L Lᵀ` (`chol`), a bound on the
    /// fastest rate `λ_max(M⁻¹ P_rᵀ J_iᵀ D_i J_i P_r)` at which its
    /// free-motion damping changes the velocity; 0 on an active level.
    fn faded_rate(&self, p_r: &SMatrix<T, N, N>, chol: &Cholesky<T, N>) -> T;

    /// The fraction of the level's velocity its held debt damping takes
    /// this period (0 without one).
    fn debt_trim(&self) -> T;

    /// On a faded level: `s J_iᵀ D_i J_i u` for the last level's joint
    /// velocity `u = P_r q̇` (docs/singularities.md §2) and the scale `s` of
    /// the held damping, recording its power `−s (J_i u)ᵀ D_i (J_i u)` as
    /// the level's port power; `None` on an active level.
    fn faded_damping(&mut self, u: &SVector<T, N>, scale: T) -> Option<SVector<T, N>>;

    /// A mode switch handed `received` \[J\] of kinetic energy to this level:
    /// its local tank pays what it holds above `E^min`, with `spring` its
    /// spring what the tank cannot (`x̂_i` moves towards `x_i^d`), and what
    /// is left is counted as unpaid and, with `owe` (continuous time), added
    /// to the level's debt, which its damping pays back (docs/singularities.md §3);
    /// with `owe`, kinetic energy handed away (`received < 0`) pays the
    /// debt back.
    fn pay_transfer(&mut self, received: T, spring: bool, owe: bool);
}

impl<T, const N: usize, const M: usize, Tk, Sp> LevelFade<T, N> for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
    Sp: Spring<T, M>,
{
    fn fade_function(&self) -> Option<T> {
        let (off, on) = self.params.fade?;
        let c = self.work.level.relative_conditioning()?;
        if self.work.level.is_active() {
            return Some(c - off);
        }
        Some(c - on)
    }

    fn wants_switch(&self) -> bool {
        self.fade_function().is_some_and(|g| {
            if self.work.level.is_active() {
                g <= T::zero()
            } else {
                g >= T::zero()
            }
        })
    }

    fn toggle(&mut self) {
        let active = self.work.level.is_active();
        self.work.level.set_active(!active);
    }

    fn is_active(&self) -> bool {
        self.work.level.is_active()
    }

    fn can_fade(&self) -> bool {
        self.params.fade.is_some()
    }

    fn is_fadeable_singular(&self, level: u8) -> bool {
        self.can_fade() && self.index == level && self.work.level.is_active()
    }

    fn level_velocity(&self) -> SVector<T, N> {
        *self.work.level.qd_level()
    }

    fn project_tr(&self, v: &SVector<T, N>) -> SVector<T, N> {
        self.work.level.p().tr_mul(v)
    }

    fn projector(&self) -> &SMatrix<T, N, N> {
        self.work.level.p()
    }

    fn faded_rate(&self, p_r: &SMatrix<T, N, N>, chol: &Cholesky<T, N>) -> T {
        if self.work.level.is_active() {
            return T::zero();
        }
        // W = L⁻¹ P_rᵀ J_iᵀ, so that J_i P_r M⁻¹ P_rᵀ J_iᵀ = Wᵀ W.
        let mut w: SMatrix<T, N, M> = p_r.tr_mul(&self.work.level.task.j.transpose());
        chol.solve_lower_mut(&mut w);
        let g: SMatrix<T, M, M> = w.tr_mul(&w);
        self.work.damping_matrix.component_mul(&g).sum()
    }

    fn debt_trim(&self) -> T {
        self.work.debt_trim
    }

    fn faded_damping(&mut self, u: &SVector<T, N>, scale: T) -> Option<SVector<T, N>> {
        if self.work.level.is_active() {
            return None;
        }
        let ju = self.work.level.task.j * u;
        let dju = self.work.damping_matrix * ju * scale;
        self.work.diag.port_power = -ju.dot(&dju);
        Some(self.work.level.task.j.tr_mul(&dju))
    }

    fn pay_transfer(&mut self, received: T, spring: bool, owe: bool) {
        // Kinetic energy handed away by a level that owes pays its debt
        // back: it leaves without a port as it came.
        if owe && received < T::zero() && received.is_finite() {
            self.state.debt = (self.state.debt + received).max(T::zero());
        }
        // Nothing received, or kinetic energies beyond the range of `T`
        // (an absurd `q̇`): no bookkeeping to do.
        if !(received > T::zero() && received.is_finite()) {
            return;
        }
        let tank = self.state.tank.as_mut().filter(|_| self.uses_tank);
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
        // What the tank cannot pay, the spring gives up (docs/singularities.md
        // §3). It moves this cycle's x̂_i; the next evaluation starts from the
        // state, which takes the same step.
        let rest = received - paid;
        let before = self.work.xhat;
        let given = if spring {
            self.spring_pays(rest)
        } else {
            T::zero()
        };
        let xhat = self.state.xhat + (self.work.xhat - before);
        let spring = self.state.spring_payment + given;
        let given = if crate::linalg::finite(&xhat) && spring.is_finite() {
            self.state.xhat = xhat;
            self.state.spring_payment = spring;
            given
        } else {
            T::zero()
        };
        let mut left = (rest - given).max(T::zero());
        let unpaid = self.state.unpaid_transfer + left;
        if unpaid.is_finite() {
            self.state.unpaid_transfer = unpaid;
        }
        if !owe {
            return;
        }
        // Owed: what the tank holds below E^min pays first (as a debt of
        // the booking does, booking.rs), the rest is the level's debt, so
        // `D_i > 0` only while `E_i = 0`.
        if let Some(t) = self.state.tank.as_mut() {
            let e = t.energy();
            let reserve = left.min(e);
            if reserve > T::zero() && t.set_energy(e - reserve).is_ok() {
                left -= reserve;
            }
        }
        let debt = self.state.debt + left;
        if debt.is_finite() {
            self.state.debt = debt;
        }
    }
}

/// What a failed cycle puts back ([`Controller::step`],
/// [`Controller::update_modes`]).
#[derive(Copy, Clone, Debug)]
pub(super) struct Undo<T: Real, const N: usize> {
    pub(super) modes: [bool; MAX_LEVELS],
    pub(super) output: Output<T, N>,
    pub(super) global_flow: Option<Flow<T>>,
}

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// What a failed cycle restores: the modes, the last good output and,
    /// kept by each level, what a switch may pay from (its local tank, `x̂_i`,
    /// its unpaid and spring sums).
    fn undo_point(&mut self) -> Undo<T, N> {
        self.levels.each(|_, l| l.keep_ledger());
        Undo {
            modes: self.active_levels(),
            output: self.output,
            global_flow: self.global_flow,
        }
    }

    fn restore(&mut self, undo: &Undo<T, N>) {
        self.levels.each(|i, l| {
            l.restore_ledger();
            if let Some(&m) = undo.modes.get(i) {
                if l.is_active() != m {
                    l.toggle();
                }
            }
        });
        self.output = undo.output;
        self.global_flow = undo.global_flow;
        self.evaluated = false;
    }

    /// Whether any level has a fade band.
    pub(super) fn can_fade(&self) -> bool {
        self.levels.any(|l| l.can_fade())
    }

    /// [`Self::step_law`] with its undo point (a switch may pay from the
    /// tanks before a later evaluation fails). Out of line, so that a
    /// controller without fade bands never has the undo copy on its stack.
    #[inline(never)]
    pub(super) fn fading_law(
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
            // energy it hands on is taken from the last good cycle. Only the
            // decomposition reports a singular level, so the model and the
            // tasks of the failed evaluation stand (same q, q̇).
            Err(Error::SingularLevel { level }) if self.fade_out_singular(level) => {
                let mut before = [T::zero(); MAX_LEVELS];
                for (b, d) in before.iter_mut().zip(self.output.diagnostics.levels()) {
                    *b = d.kinetic;
                }
                self.law_from_inputs(q, qd, Some(h))?;
                if self.pays_transfers(Some(h)) {
                    self.pay_against(&before, Some(h));
                    self.law_from_inputs(q, qd, Some(h))?;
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
    /// Call it at the start too (after [`Controller::reset`], at rest, until
    /// it returns 0, since a switch changes the conditioning of the levels
    /// below): a level
    /// that starts at or below its `c_off` has a switching function that
    /// starts beyond its threshold, which no sign change, and so no event,
    /// will show.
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
        self.levels.each_ref(|i, l| {
            if let Some(o) = out.get_mut(i) {
                *o = l.is_active();
            }
        });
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
        // Checked for every level first: an error changes nothing.
        let mut refused = None;
        self.levels.each_ref(|i, l| {
            if active.get(i) == Some(&false) && !l.can_fade() && refused.is_none() {
                refused = Some(i);
            }
        });
        if let Some(i) = refused {
            return Err(Error::InvalidParameter {
                site: Site::Level(u8::try_from(i + 1).unwrap_or(u8::MAX)),
                field: Field::Fade,
            });
        }
        self.levels.each(|i, l| {
            if let Some(&a) = active.get(i) {
                if l.is_active() != a {
                    l.toggle();
                }
            }
        });
        Ok(())
    }

    /// While levels are faded out, the motion they would own falls to the
    /// last level, and part of it to no task at all: each faded level `k`
    /// damps it in its own task directions,
    /// `τ_f = −s P_rᵀ Σ_k J_kᵀ D_k J_k P_r q̇` (docs/singularities.md §2).
    /// In the range of `P_rᵀ` it changes only the last level's kinetic
    /// energy, and only downwards: `q̇ᵀ τ_f = −s Σ_k ‖J_k P_r q̇‖²_{D_k} ≤ 0`.
    ///
    /// `s = 1` in continuous time. Held over a period `h` (`held`, with
    /// `M = L Lᵀ`), the damping alone maps `q̇` to `(I − h s M⁻¹ B) q̇`,
    /// `B = P_rᵀ Σ_k J_kᵀ D_k J_k P_r`, which takes kinetic energy only while
    /// `h s λ_max(M⁻¹ B) ≤ 2`; `D_k` was designed for the level's own
    /// inertia, which grows without bound towards its singularity, and acts
    /// here on what the last level owns (the light wrist of a six-joint
    /// arm: `h λ_max ≈ 10²` at 1 kHz, and the run diverged). So
    ///
    /// ```text
    /// s = min(1, (1 − γ_r) / (h ρ)),   ρ = Σ_k tr(D_k J_k P_r M⁻¹ P_rᵀ J_kᵀ) ≥ λ_max(M⁻¹ B)   [1/s]
    /// ```
    ///
    /// which damps no mode past rest within one period, together with the
    /// last level's own held debt damping, which takes the fraction `γ_r`
    /// of the same velocity `P_r q̇` (booking.rs). Each bounded alone, the
    /// two reversed a six-joint arm's wrist motion every period (each
    /// `h P / 2T ≈ 1`) and the run diverged.
    pub(super) fn free_motion_damping(
        levels: &mut L,
        held: Option<(T, &Cholesky<T, N>)>,
    ) -> SVector<T, N> {
        let Some(last) = L::COUNT.checked_sub(1) else {
            return SVector::zeros();
        };
        if !levels.any(|l| !l.is_active()) {
            return SVector::zeros();
        }
        let Some(last_level) = levels.control_ref(last) else {
            return SVector::zeros();
        };
        let u = last_level.level_velocity();
        let mut scale = T::one();
        if let Some((h, chol)) = held {
            let p_r = last_level.projector();
            let mut rate = T::zero();
            levels.each_ref(|i, l| {
                if i < last {
                    rate += l.faded_rate(p_r, chol);
                }
            });
            let budget = (T::one() - last_level.debt_trim()).max(T::zero());
            let x = h * rate;
            if x > budget {
                scale = budget / x;
            } else if !x.is_finite() {
                scale = T::zero();
            }
        }
        let mut sum = SVector::<T, N>::zeros();
        let mut any = false;
        levels.each(|i, l| {
            if i >= last {
                return;
            }
            if let Some(v) = l.faded_damping(&u, scale) {
                sum += v;
                any = true;
            }
        });
        match (any, levels.control_ref(last)) {
            (true, Some(l)) => -l.project_tr(&sum),
            _ => SVector::zeros(),
        }
    }

    fn any_wants_switch(&self) -> bool {
        self.levels.any(|l| l.wants_switch())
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
        self.levels.each(|i, l| {
            if let Some(b) = before.get_mut(i) {
                *b = l.kinetic();
            }
            if l.wants_switch() {
                l.toggle();
                count += 1;
            }
        });
        // Same (q, q̇): the model and the tasks of the evaluation at the old
        // modes stand (the caller evaluated the law there).
        self.law_from_inputs(q, qd, period)?;
        if self.pays_transfers(period) {
            self.pay_against(&before, period);
            self.law_from_inputs(q, qd, period)?;
        }
        Ok(count)
    }

    /// Fades out `level` after it failed as singular, if it may fade.
    fn fade_out_singular(&mut self, level: u8) -> bool {
        let mut found = false;
        self.levels.each(|_, l| {
            if !found && l.is_fadeable_singular(level) {
                l.toggle();
                found = true;
            }
        });
        found
    }

    /// Whether a mode switch pays its kinetic transfers itself: always in
    /// continuous time; in [`Controller::step`] unless the storage booking
    /// ([`Accounting::Storage`]) already debits every level's kinetic rise
    /// beyond its delivered energy, which includes a switch's transfer.
    fn pays_transfers(&self, period: Option<T>) -> bool {
        period.is_none() || self.accounting != Accounting::Storage
    }

    /// Lets every level pay the kinetic energy it received since `before`.
    /// Its spring pays too where no booking sees its potential fall:
    /// continuous time and [`Accounting::Euler`]. (The port booking,
    /// [`Accounting::Port`], books `ΔV_i` of the period, so a fall of `V_i`
    /// would come back to the tank as a credit; it makes no claim on `T_i`.)
    /// In continuous time what neither pays the level owes: the integrated
    /// tank coordinate carries the debt (`E_i − D_i`, [`super::state`]);
    /// `step` under [`Accounting::Port`] or [`Accounting::Euler`] makes no
    /// claim on `T_i` and only counts it.
    fn pay_against(&mut self, before: &[T; MAX_LEVELS], period: Option<T>) {
        let spring = period.is_none() || self.accounting == Accounting::Euler;
        let owe = period.is_none();
        self.levels.each(|i, l| {
            if let Some(b) = before.get(i) {
                l.pay_transfer(l.kinetic() - *b, spring, owe);
            }
        });
    }
}
