//! The sampled-mode booking of a level's tank from the measured exchange (docs/tanks.md §9).

use nalgebra::{SMatrix, SVector};

use super::level::Ledger;
use super::{Accounting, TaskLevel};
use crate::error::Quantity;
use crate::tank::{Settlement, Tank};
use crate::task::Spring;
use crate::{Error, Real};

/// What the measured booking of one level found for the last period (all J).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub(super) struct Booking<T> {
    pub(super) delivered: T,
    pub(super) leak: T,
    pub(super) unpaid: T,
    /// What is owed after this period (the state's debt, booked).
    pub(super) debt: T,
    /// Potential the spring gave up for what the tank could not pay.
    pub(super) spring: T,
    /// `W_{b,i} = (Q_iᵀ τ_b)ᵀ Δq`, the barrier's work on the level.
    pub(super) barrier: T,
    /// `W_ext,i = τ_extᵀ Q_i Δq`, the external torque's work on the level.
    pub(super) external: T,
    /// The port debit without this cycle's potential, `W_i − V_i^prev`
    /// (`+ V_i` is the debit): formed apart, as `V_i` may dwarf it.
    pub(super) port_rest: T,
}

/// How hard a level in debt may damp itself: per period it removes what it
/// owes, at most this many times what its own damping dissipates,
/// `ρ h p0_i` (`p0_i = κ_iᵀ D_i κ_i`; [`debt_damping`]).
const DEBT_DAMPING_RATIO: f64 = 16.0;

/// The damping by which a level pays its debt `d` \[J\] back over the next
/// period (docs/tanks.md §9, "A debt, and the damping that pays it"):
///
/// ```text
/// τ_d,i = −(γ_i/h) M q̇_i,   (1 − γ_i)² = 1 − min(d, ρ h p0_i) / T_i   (ρ = 16)
/// ```
///
/// It trims the level's own velocity `q̇_i = Q_i q̇` (momentum
/// `M q̇_i = J̄_iᵀ Λ_i κ_i`) so that `T_i` falls by what it owes, at most
/// `ρ` times what its own damping dissipates over the period (`p0_i` the
/// flow part of [`crate::tank`], W), and couples no other level. Its work
/// is part of the level's port: the next booking credits it against the
/// debt. `γ_i` is at most `room`, the share of the period the level's own
/// damping leaves (`1 − h s_i ρ_i`, law.rs `hold_damping`), so that the two
/// together damp no mode past rest. Returns `τ_d,i` and `γ_i`.
pub(super) fn debt_damping<T: Real, const N: usize, const M: usize>(
    level: &crate::hierarchy::Level<T, N, M>,
    mass: &SMatrix<T, N, N>,
    debt: T,
    p0: T,
    h: T,
    room: T,
) -> (SVector<T, N>, T) {
    let ratio = nalgebra::convert::<f64, T>(DEBT_DAMPING_RATIO);
    let gamma = super::hold::trim(debt.min(ratio * h * p0), level.kinetic_energy()).min(room);
    if gamma > T::zero() {
        (mass * level.qd_level() * (-gamma / h), gamma)
    } else {
        (SVector::zeros(), T::zero())
    }
}

/// The continuous-time damping of a level in debt `d` \[J\] (`evaluate`;
/// docs/tanks.md §9, "A debt"): [`debt_damping`]'s rule as a rate, with
/// the control period `h` \[s\] as its time scale,
///
/// ```text
/// τ_d,i = −c_i M q̇_i,   c_i = P_d / (2 T_i)   [1/s],   P_d = min(ρ p0_i, d / h)   [W]   (ρ = 16)
/// q̇ᵀ τ_d,i = −2 c_i T_i = −P_d
/// ```
///
/// It takes `P_d` out of the level's own kinetic energy and moves no other
/// level. `P_d` is what `step` removes per period, `min(d, ρ h p0_i)`,
/// over `h`, so the torque goes continuously to 0 with the debt, and
/// `c_i ≤ ρ λ_max(Λ_i⁻¹ D_i)` stays bounded as the level comes to rest.
/// Returns the torque and `P_d`, which pays the debt back; zeros for a
/// level at rest or no debt.
pub(super) fn debt_damping_rate<T: Real, const N: usize, const M: usize>(
    level: &crate::hierarchy::Level<T, N, M>,
    mass: &SMatrix<T, N, N>,
    debt: T,
    p0: T,
    h: T,
) -> (SVector<T, N>, T) {
    let kinetic = level.kinetic_energy();
    let ratio = nalgebra::convert::<f64, T>(DEBT_DAMPING_RATIO);
    let power = (ratio * p0).min(debt / h);
    if !(kinetic > T::zero() && power > T::zero()) {
        return (SVector::zeros(), T::zero());
    }
    let rate = power / (kinetic + kinetic);
    (mass * level.qd_level() * (-rate), power)
}

/// What a credit (a negative debit `debit` \[J\]: energy the levels
/// dissipated) repays of a debt `owed` \[J\] before it reaches a tank,
/// which would take at most `E^max − E` of it (docs/tanks.md §9, "A
/// debt"): `min(owed, −debit)`, 0 for a debit or no debt.
pub(super) fn credit_repaid<T: Real>(debit: T, owed: T) -> T {
    if debit < T::zero() && owed > T::zero() {
        owed.min(-debit)
    } else {
        T::zero()
    }
}

/// A level's side of the measured booking and of the commit of a step.
pub trait LevelBooking<T: Real, const N: usize> {
    /// Sampled mode, after `LevelLaw::prepare`: books the last period
    /// (docs/tanks.md §9) with `dq = q_k − q_{k−1}` (`None`: nothing to book,
    /// e.g. the first step or [`Accounting::Euler`]). A local tank is debited
    /// into a copy that [`Self::commit`] keeps; returns, for a level
    /// that uses a tank, its port debit `W_i + ΔV_i` and kinetic leak
    /// `ΔT_i − W_i − W_{b,i}` \[J\] (for the global tank), else zeros.
    /// Level 1 has no tank: under a tank policy what its storage would gain,
    /// `W_1 + ΔV_1 + L_1` (Storage; Port: `W_1 + ΔV_1`), its spring pays by
    /// softening (`σ_1`, `TaskLevel::spring_softens`); the rest, once
    /// `σ_1 = 0`, is its unpaid debit.
    /// With `barrier` (a barrier torque `τ_b` was held over the period) the
    /// barrier's share `W_{b,i} = (Q_iᵀ τ_b)ᵀ Δq` is an external port of the
    /// level: it is taken out of the kinetic leak; so is, with `external`
    /// (the period's external torque `τ_ext`), `W_ext,i = τ_extᵀ Q_i Δq` with
    /// this cycle's decomposition.
    fn settle(
        &mut self,
        dq: Option<&SVector<T, N>>,
        accounting: Accounting,
        barrier: bool,
        external: Option<&SVector<T, N>>,
    ) -> Result<(T, T), Error>;

    /// Under the global tank, after its booking: if the torque limits
    /// scaled this level's torque over the last period (`s_i < 1`: a scaled
    /// spring with its full potential as storage generates
    /// `(1 − s_i) G_iᵀ ẋ_i`), what the tank could not pay, `debt`, its
    /// spring gives up as far as its potential goes (`x̂_i` towards `x_i^d`,
    /// as for an empty local tank); returns the potential given up \[J\]
    /// (0 on a level without tank or not scaled).
    fn spring_pays_global(&mut self, debt: T) -> T;

    /// Under the global tank, the level's port debit `W_i + V_i − V_i^prev`
    /// of the last [`Self::settle`] with this cycle's `V_i` after any
    /// payment of [`Self::spring_pays_global`] (0 on a level without tank).
    fn global_port(&self) -> T;

    /// This cycle's tank flow parts `(p0_i, p1_i)` (after any payment).
    fn flow_parts(&self) -> (T, T);

    /// The barrier's work on the level booked by the last [`Self::settle`],
    /// `W_{b,i}` \[J\] (0 if none).
    fn barrier_work(&self) -> T;

    /// Commits `x̂ ← x̂ + h x̂̇` and the local tank: the Euler step, or
    /// (`measured`) the tank booked by [`Self::settle`]; remembers
    /// the applied `s τ^p_i` (`scale` `s` of the torque limits), `x̂_i`, `T_i`
    /// and, with a `barrier` torque `τ_b`, the level's share of it
    /// `Q_iᵀ τ_b` (`Q_i = Z_iᵀ J̄_i`, `Q_r = P_r`) for the next booking.
    fn commit(&mut self, h: T, measured: bool, scale: T, barrier: Option<&SVector<T, N>>);

    /// Sets `x̂_i = x_i` (task evaluated last) and refills the local tank.
    fn reset_state(&mut self);

    /// Keeps what a mode switch may pay from (the local tank, `x̂_i`, the
    /// unpaid and spring sums) for [`Self::restore_ledger`].
    fn keep_ledger(&mut self);

    /// Puts back what [`Self::keep_ledger`] kept.
    fn restore_ledger(&mut self);
}

impl<T: Real, const N: usize, const M: usize, Tk, Sp> TaskLevel<T, N, M, Tk, Sp> {
    /// `τᵀ Q_i Δq` with this cycle's decomposition: `(Z_i τ)ᵀ (J̄_i Δq)`
    /// above the last level, `τᵀ P_r Δq` on it (an inactive level has
    /// `Z_i = 0`: no share), without an `N × N` temporary.
    fn external_share(&self, tau: &SVector<T, N>, dq: &SVector<T, N>) -> T {
        let level = &self.work.level;
        if level.is_last() {
            tau.dot(&(level.p() * dq))
        } else {
            level.zt_raw().tr_mul(tau).dot(&(level.jbar() * dq))
        }
    }

    /// Keeps the level's share of the held barrier torque,
    /// `Q_iᵀ τ_b = J̄_iᵀ (Z_i τ_b)` above the last level, `P_rᵀ τ_b` on it (an
    /// inactive level has `Z_i = 0`: no share), written in place: an
    /// `m_i`-vector temporary, no `N × N` one. Out of line: a step without
    /// barrier does not carry its frame.
    #[inline(never)]
    fn remember_barrier_share(&mut self, tau: &SVector<T, N>) {
        let level = &self.work.level;
        let (one, zero) = (T::one(), T::zero());
        if level.is_last() {
            self.state.prev_barrier.gemv_tr(one, level.p(), tau, zero);
        } else {
            let z = level.zt_raw().tr_mul(tau);
            self.state.prev_barrier.gemv_tr(one, level.jbar(), &z, zero);
        }
    }
}

impl<T, const N: usize, const M: usize, Tk, Sp> LevelBooking<T, N> for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
    Sp: Spring<T, M>,
{
    fn settle(
        &mut self,
        dq: Option<&SVector<T, N>>,
        accounting: Accounting,
        barrier: bool,
        external: Option<&SVector<T, N>>,
    ) -> Result<(T, T), Error> {
        let zero = T::zero();
        self.work.settled = None;
        self.work.booking = Booking {
            debt: self.state.debt,
            ..Booking::default()
        };
        let Some(dq) = dq else {
            return Ok((zero, zero));
        };
        // W_{i,k−1} = (τ^p_{i,k−1})ᵀ (q_k − q_{k−1}): exact work of the held
        // torque over the period, whatever happened inside it.
        let delivered = self.state.prev_torque.dot(dq);
        let mut leak = self.work.level.kinetic_energy() - self.state.prev_kinetic - delivered;
        if barrier {
            // W_{b,i} = τ_bᵀ Q_i Δq: the barrier's power into the level is an
            // external port, not a leak (docs/tanks.md §9).
            let share = self.state.prev_barrier.dot(dq);
            leak -= share;
            self.work.booking.barrier = share;
        }
        if let Some(tau) = external {
            // W_ext,i = τ_extᵀ Q_i Δq, an external port as the barrier's;
            // Σ_i Q_i = I gives the whole τ_extᵀ Δq.
            let share = self.external_share(tau, dq);
            leak -= share;
            self.work.booking.external = share;
        }
        self.work.booking.delivered = delivered;
        self.work.booking.leak = leak;
        if !self.under_tanks {
            return Ok((zero, zero));
        }
        // ΔV_i with this cycle's spring and reference on both ends: a
        // reference or gain change between the samples is the user's
        // command, not energy the level generated. (Without a tank the
        // spring sits at `x_i`: `prev_xhat` holds `x_{i,k−1}` then.)
        let v_prev = match self.state.prev_potential {
            // Spring and reference unchanged since the commit: the same
            // evaluation, done then.
            Some(v) => v,
            None => {
                let v = self
                    .params
                    .spring
                    .potential(&self.state.prev_xhat, &self.params.reference)
                    .0;
                if self.uses_tank {
                    v
                } else {
                    // Level 1 with a new reference or spring keeps the
                    // joules its spring gave up, `(1 − σ_1) V_1`, not the
                    // share (docs/tanks.md §9, "Level 1"): this cycle's
                    // spring, which `prepare` held at the old share, too.
                    let one = T::one();
                    let owed = (one - self.state.spring_scale) * self.state.prev_full_potential;
                    let sigma = if v > zero && owed > zero {
                        (one - owed / v).max(zero)
                    } else {
                        one
                    };
                    self.rescale_spring(sigma);
                    v * sigma
                }
            }
        };
        let port = delivered + self.work.potential - v_prev;
        self.work.booking.port_rest = delivered - v_prev;
        if !(port.is_finite() && leak.is_finite()) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        if !self.uses_tank {
            // Level 1: S_1 = T_1 + σ_1 V_1 changed by port + leak (Storage;
            // Port: σ_1 V_1 + W_1 by port), and no tank pays it: its spring
            // softens by as much (docs/tanks.md §9, "Level 1").
            let (mut debit, mut rest) = match accounting {
                Accounting::Storage => (port + leak, delivered - v_prev + leak),
                _ => (port, delivered - v_prev),
            };
            // A loss pays what the level owes first, as a tank level's
            // credit does; the rest of it gives the spring back its share.
            let mut owed = self.state.debt;
            let repaid = credit_repaid(debit, owed);
            debit += repaid;
            rest += repaid;
            owed -= repaid;
            let (given, unpaid) = self.spring_softens(debit, rest);
            self.work.booking.spring = given;
            self.work.booking.unpaid = unpaid;
            // What its spring could not pay (`σ_1 = 0`), level 1 owes: its
            // losses pay it back, under local tanks also its extra damping
            // (`finish`; docs/tanks.md §9, "Level 1").
            let sum = owed + unpaid;
            self.work.booking.debt = if sum.is_finite() { sum } else { owed };
            return Ok((zero, zero));
        }
        if let Some(tank) = self.state.tank.as_ref() {
            let mut debit = match accounting {
                Accounting::Storage => port + leak.max(zero),
                _ => port,
            };
            // Kinetic energy that left the level without a port (a
            // negative leak) pays its debt back, as it came (docs/tanks.md
            // §9, "A debt").
            let mut carried = match accounting {
                Accounting::Storage if leak < zero => (self.state.debt + leak).max(zero),
                _ => self.state.debt,
            };
            // What the level dissipated (a credit) pays what it owes before
            // it refills the tank.
            let repaid_by_credit = credit_repaid(debit, carried);
            debit += repaid_by_credit;
            carried -= repaid_by_credit;
            let mut t = *tank;
            let energy = t.energy();
            let Settlement { unpaid, .. } = t.settle(debit)?;
            // What the empty tank cannot pay, the spring gives up: x̂_i moves
            // towards x_i^d (docs/tanks.md §9, "An empty tank").
            let given = self.spring_pays(unpaid);
            self.work.booking.spring = given;
            let unpaid = if given > zero {
                // What is left, d − E − (V_i − V_i'), formed without V_i
                // before the payment, which may dwarf the rest.
                let rest = match accounting {
                    Accounting::Storage => delivered - v_prev + leak.max(zero),
                    _ => delivered - v_prev,
                } + repaid_by_credit;
                (rest - energy + self.work.potential).max(zero)
            } else {
                unpaid
            };
            self.work.booking.unpaid = unpaid;
            // The level owes what is left, and what its tank holds now pays
            // the debt first. Formed apart from the period's unpaid rest,
            // which a large debt would swallow.
            let sum = carried + unpaid;
            let owed = if sum.is_finite() { sum } else { carried };
            let repaid = owed.min(t.energy());
            if repaid > zero {
                t.set_energy(t.energy() - repaid)?;
            }
            // What the tank cannot pay of it, the spring gives up, as for
            // the period's own debit.
            let mut left = owed - repaid;
            let more = if left > zero {
                self.spring_pays(left)
            } else {
                zero
            };
            left = (left - more).max(zero);
            self.work.booking.spring += more;
            self.work.booking.debt = left;
            self.work.settled = Some(t);
            return Ok((port - given - more, leak));
        }
        Ok((port, leak))
    }

    fn spring_pays_global(&mut self, debt: T) -> T {
        if self.state.prev_scale >= T::one() {
            return T::zero();
        }
        let given = self.spring_pays(debt);
        self.work.booking.spring += given;
        given
    }

    fn global_port(&self) -> T {
        if self.uses_tank {
            self.work.booking.port_rest + self.work.potential
        } else {
            T::zero()
        }
    }

    fn flow_parts(&self) -> (T, T) {
        (self.work.p0, self.work.p1)
    }

    fn barrier_work(&self) -> T {
        self.work.booking.barrier
    }

    fn commit(&mut self, h: T, measured: bool, scale: T, barrier: Option<&SVector<T, N>>) {
        self.state.prev_torque = self.work.torque * scale;
        self.state.prev_scale = scale;
        if let Some(tau) = barrier {
            self.remember_barrier_share(tau);
        }
        // Where the spring sat: at x̂_i on a tank level, at x_i without a tank.
        self.state.prev_xhat = if self.uses_tank {
            self.work.xhat
        } else {
            self.work.level.task.x
        };
        self.state.prev_potential = Some(self.work.potential);
        self.state.prev_full_potential = self.work.full_spring.0;
        if measured {
            self.state.spring_scale = self.work.spring_scale;
        }
        self.state.prev_kinetic = self.work.level.kinetic_energy();
        self.state.prev_motion = None;
        if self.uses_tank {
            self.state.xhat = self.work.xhat + self.work.xhat_dot * h;
            if measured && self.work.level.is_active() {
                self.state.prev_motion = Some(self.work.level.kappa() * h);
                self.state.prev_jbar = *self.work.level.jbar();
            }
        }
        if measured {
            if let (Some(tank), Some(booked)) = (self.state.tank.as_mut(), self.work.settled.take())
            {
                *tank = booked;
            }
            let sum = self.state.spring_payment + self.work.booking.spring;
            if sum.is_finite() {
                self.state.spring_payment = sum;
            }
            self.state.debt = self.work.booking.debt;
        } else if let (Some(tank), Some(flow)) = (self.state.tank.as_mut(), self.work.flow.as_ref())
        {
            if self.uses_tank {
                tank.commit(flow, h);
            }
        }
    }

    fn reset_state(&mut self) {
        self.work.level.set_active(true);
        self.state.unpaid_transfer = T::zero();
        self.state.spring_payment = T::zero();
        self.state.debt = T::zero();
        self.state.spring_scale = T::one();
        self.state.xhat = self.work.level.task.x;
        self.state.prev_motion = None;
        if let Some(t) = self.state.tank.as_mut() {
            t.reset();
        }
    }

    fn keep_ledger(&mut self) {
        self.work.undo = Ledger {
            tank: self.state.tank.as_ref().map(Tank::energy),
            xhat: self.state.xhat,
            unpaid_transfer: self.state.unpaid_transfer,
            spring_payment: self.state.spring_payment,
            debt: self.state.debt,
        };
    }

    fn restore_ledger(&mut self) {
        let kept = self.work.undo;
        if let (Some(t), Some(e)) = (self.state.tank.as_mut(), kept.tank) {
            // The energy came from this tank: it is in [0, E^max].
            let _ = t.set_energy(e);
        }
        self.state.xhat = kept.xhat;
        self.state.unpaid_transfer = kept.unpaid_transfer;
        self.state.spring_payment = kept.spring_payment;
        self.state.debt = kept.debt;
    }
}

/// Whether the displacement `Δq = q_{k+1} − q_k` over the period `h` agrees
/// with the measured velocities at its ends, joint by joint:
///
/// ```text
/// |Δq_j − ½ h (q̇_{k,j} + q̇_{k+1,j})| ≤ h |q̇_{k+1,j} − q̇_{k,j}| + 8 ε (|Δq_j| + h |q̇_{k,j}| + h |q̇_{k+1,j}|)
/// ```
///
/// The trapezoid is exact for a constant acceleration and `O(h³)` for a
/// smooth motion; velocities from a backward difference of `q` sit at half
/// the bound. A jump of the position that the velocities do not show (a
/// glitch, or arbitrary samples) fails it: the booking still books the
/// period, but `x̂` keeps its Euler step instead of following the jump
/// (docs/tanks.md §9).
pub(super) fn consistent_motion<T: Real, const N: usize>(
    dq: &SVector<T, N>,
    qd0: &SVector<T, N>,
    qd1: &SVector<T, N>,
    h: T,
) -> bool {
    let half = nalgebra::convert::<f64, T>(0.5);
    let slack = nalgebra::convert::<f64, T>(8.0) * T::default_epsilon();
    dq.iter()
        .zip(qd0.iter())
        .zip(qd1.iter())
        .all(|((d, a), b)| {
            let r = (*d - half * h * (*a + *b)).abs();
            r <= h * (*b - *a).abs() + slack * (d.abs() + h * a.abs() + h * b.abs())
        })
}
