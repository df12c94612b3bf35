//! The generalized-momentum observer: an estimate of the external joint
//! torque `τ_ext` from the measured motion, for a firmware without joint
//! torque sensing (docs/observer.md).
//!
//! With `M q̈ + C q̇ + g = τ + τ_ext` and `Ṁ = C + Cᵀ`, the generalized
//! momentum `p = M q̇` obeys
//!
//! ```text
//! ṗ = τ + τ_ext + Cᵀ q̇ − g                                   [N·m]
//! ```
//!
//! so over one control period `[t_{k−1}, t_k]`, with `τ_{k−1}` held (zero-order
//! hold), the external torque's mean is what the held torque and the model do
//! not explain of the momentum's change. The observer forms it at every sample
//! and passes it through a first-order low-pass of gain `K_O` \[1/s\], the exact
//! sampling of the continuous observer's `ṙ = K_O (τ_ext − r)`:
//!
//! ```text
//! p_k = M(q_k) q̇_k,   β_k = C(q_k, q̇_k)ᵀ q̇_k − g(q_k)
//! τ̄_k = (p_k − p_{k−1}) / h − τ_{k−1} − (β_{k−1} + β_k) / 2    (the period's mean, trapezoidal in β)
//! r_k = a r_{k−1} + (1 − a) τ̄_k,   a = e^{−K_O h}               [N·m, N]
//! ```
//!
//! `K_O = ∞` gives `a = 0`: `r_k = τ̄_k`, the period's own mean, which is what
//! [`Controller::step_with_external`](crate::controller::Controller::step_with_external)
//! books; a finite `K_O` filters measurement noise at the price of a lag of
//! `1/K_O`, whose error the booking then takes for the external force's
//! (docs/observer.md). Whatever the model does not explain (friction, a
//! payload, a gravity-model error) is external to it.
//!
//! The booking trusts what it is told, so the estimate's own error (the
//! trapezoidal rule's, the lag, noise) would be booked as external work
//! even in free motion. [`MomentumObserver::external_torque`] therefore
//! passes on only what lies beyond a dead band `θ` \[N·m, N\], shrunk
//! continuously towards 0 (soft threshold):
//!
//! ```text
//! τ̂_ext,j = sign(r_j) max(|r_j| − θ, 0)
//! ```
//!
//! Where the estimate's error stays below `θ` the booking is `step`'s, and
//! in contact it is short of the sensed one by at most `θ` per joint
//! (booked as if not known).
//!
//! The estimate is then confirmed by the energy balance of the same model.
//! Over the period the held torque did the work `τ_{k−1}ᵀ Δq` exactly, so
//! with `E = ½ q̇ᵀ M q̇ + U` (kinetic energy and the potential of gravity,
//! [`RobotModel::potential_energy`]) the external forces did
//!
//! ```text
//! W_bal = E_k − E_{k−1} − τ_{k−1}ᵀ (q_k − q_{k−1})                  [J]
//! ```
//!
//! whatever happened inside the period. The booking credits `τ̂_extᵀ Δq` of
//! external work in all; where that is more than `W_bal`, the excess
//! `e = τ̂_extᵀ Δq − W_bal > 0` is taken back along the momentum of the
//! motion, the smallest change of `τ̂_ext` in the metric `M⁻¹` that does it:
//!
//! ```text
//! τ̃_ext = τ̂_ext − e M Δq / (Δqᵀ M Δq),    τ̃_extᵀ Δq = W_bal          [N·m, N]
//! ```
//!
//! Each level's share `τ̃_extᵀ Q_i Δq` falls by `e ΔqᵀM Q_i Δq / ΔqᵀM Δq`,
//! which is `≥ 0` (twice the level's share of the motion's kinetic metric).
//! So what the booking is told never adds up to more external work than the
//! robot's energy shows: the total storage then rises by at most the true
//! external work, up to the model, whatever the estimate's error.

use nalgebra::SVector;

use crate::error::{Field, Quantity, Site};
use crate::linalg::check_finite;
use crate::model::{Dynamics, RobotModel};
use crate::{Error, Real};

/// A sampled generalized-momentum observer of the external joint torque
/// (module documentation for the equations).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MomentumObserver<T: Real, const N: usize> {
    /// `K_O` \[1/s\].
    gain: T,
    /// The dead band `θ` \[N·m, N\].
    threshold: T,
    /// The sample period `h` \[s\].
    period: T,
    /// `a = e^{−K_O h}`.
    decay: T,
    /// The last sample (`None` after a reset).
    last: Option<Sample<T, N>>,
    /// `r_k`, the estimate \[N·m, N\].
    estimate: SVector<T, N>,
    /// `τ̃_ext`, what to book: `r_k` beyond the dead band, confirmed by the
    /// energy balance \[N·m, N\].
    external: SVector<T, N>,
    /// `W_bal` of the last period \[J\] (0 at the first sample).
    balance: T,
    /// `max(0, τ̂_extᵀ Δq − W_bal)`, the external work the balance did not
    /// confirm \[J\].
    unconfirmed: T,
}

/// What the observer keeps of a sample for the next one.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
struct Sample<T: Real, const N: usize> {
    /// `p = M q̇`.
    momentum: SVector<T, N>,
    /// `β = Cᵀ q̇ − g`.
    beta: SVector<T, N>,
    /// `q`.
    position: SVector<T, N>,
    /// `E = ½ q̇ᵀ M q̇ + U` \[J\].
    energy: T,
}

impl<T: Real, const N: usize> MomentumObserver<T, N> {
    /// An observer of gain `K_O` \[1/s\] (`> 0`; `∞` for the unfiltered
    /// period mean) and dead band `θ` \[N·m, N\] (finite, `≥ 0`; above the
    /// estimate's error in free motion), sampled every `h` \[s\] (finite,
    /// `> 0`), with `r = 0` and no sample yet.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidParameter`] at [`Site::Observer`] naming
    /// [`Field::ObserverGain`] (NaN or `≤ 0`), [`Field::ObserverThreshold`]
    /// or [`Field::Period`].
    pub fn new(gain: T, threshold: T, period: T) -> Result<Self, Error> {
        let invalid = |field| Error::InvalidParameter {
            site: Site::Observer,
            field,
        };
        if !(period.is_finite() && period > T::zero()) {
            return Err(invalid(Field::Period));
        }
        // NaN compares as nothing; +∞ is the unfiltered mean.
        if gain.partial_cmp(&T::zero()) != Some(core::cmp::Ordering::Greater) {
            return Err(invalid(Field::ObserverGain));
        }
        if !(threshold.is_finite() && threshold >= T::zero()) {
            return Err(invalid(Field::ObserverThreshold));
        }
        let decay = (-(gain * period)).exp();
        Ok(Self {
            gain,
            threshold,
            period,
            decay,
            last: None,
            estimate: SVector::zeros(),
            external: SVector::zeros(),
            balance: T::zero(),
            unconfirmed: T::zero(),
        })
    }

    /// `K_O` \[1/s\].
    pub fn gain(&self) -> T {
        self.gain
    }

    /// The dead band `θ` \[N·m, N\].
    pub fn threshold(&self) -> T {
        self.threshold
    }

    /// The sample period `h` \[s\].
    pub fn period(&self) -> T {
        self.period
    }

    /// The estimate `r` of the last [`MomentumObserver::update`] \[N·m, N\]
    /// (0 after a reset), for collision detection and plots.
    pub fn estimate(&self) -> &SVector<T, N> {
        &self.estimate
    }

    /// The external torque to book \[N·m, N\]: `r` beyond the dead band,
    /// `τ̂_ext,j = sign(r_j) max(|r_j| − θ, 0)` per joint, confirmed by the
    /// energy balance (`τ̃_ext`, module documentation), for
    /// [`Controller::step_with_external`](crate::controller::Controller::step_with_external).
    pub fn external_torque(&self) -> &SVector<T, N> {
        &self.external
    }

    /// The energy balance of the last period, `W_bal = E_k − E_{k−1} −
    /// τ_{k−1}ᵀ Δq` \[J\]: the work of every force the model does not
    /// have, external or not (0 at the first sample after a reset).
    pub fn balance(&self) -> T {
        self.balance
    }

    /// The external work the estimate beyond the dead band claimed over the
    /// last period and the energy balance did not confirm,
    /// `max(0, τ̂_extᵀ Δq − W_bal)` \[J\] (taken back from
    /// [`Self::external_torque`]).
    pub fn unconfirmed(&self) -> T {
        self.unconfirmed
    }

    /// Forgets the last sample and sets `r = 0` (after a gap in the samples,
    /// or when the torque held before the next sample is not known).
    pub fn reset(&mut self) {
        self.last = None;
        self.estimate = SVector::zeros();
        self.external = SVector::zeros();
        self.balance = T::zero();
        self.unconfirmed = T::zero();
    }

    /// One sample at `(q_k, q̇_k)`, with `held` the joint torque `τ_{k−1}`
    /// applied over the period that just ended (what the firmware
    /// commanded, gravity included; unused at the first sample after a
    /// reset). Returns `r_k`: the estimate of the external torque over that
    /// period ([`MomentumObserver::external_torque`] is what to book of
    /// it). The first sample after a reset only records `p_k`, `β_k` and
    /// returns `r = 0`.
    ///
    /// Evaluates `M`, `C`, `g` with `model`: one more model evaluation per
    /// period than the controller's own.
    /// [`Controller::set_observer`](crate::controller::Controller::set_observer)
    /// runs the observer on the controller's own evaluation instead.
    ///
    /// # Errors
    ///
    /// [`Error::NonFinite`] for a non-finite `q` ([`Quantity::Position`]),
    /// the model's errors, and those of [`MomentumObserver::observe`]. On
    /// error the observer is unchanged.
    pub fn update<Mdl: RobotModel<T, N> + ?Sized>(
        &mut self,
        model: &Mdl,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        held: &SVector<T, N>,
    ) -> Result<&SVector<T, N>, Error> {
        check_finite(q, Quantity::Position)?;
        check_finite(qd, Quantity::Velocity)?;
        let mut dynamics = Dynamics::default();
        model.dynamics(q, qd, &mut dynamics)?;
        self.observe(&dynamics, q, qd, held)
    }

    /// [`MomentumObserver::update`] with `M`, `C`, `g`, `U` already
    /// evaluated at `(q_k, q̇_k)`: the equations of the module documentation.
    ///
    /// # Errors
    ///
    /// [`Error::NonFinite`] for a non-finite `q` ([`Quantity::Position`]),
    /// `q̇` ([`Quantity::Velocity`]) or `held` ([`Quantity::AppliedTorque`]),
    /// and with [`Quantity::ExternalTorque`] for an estimate or a balance
    /// that is not finite (a non-finite `dynamics`, or an overflow). On
    /// error the observer is unchanged.
    pub fn observe(
        &mut self,
        dynamics: &Dynamics<T, N>,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        held: &SVector<T, N>,
    ) -> Result<&SVector<T, N>, Error> {
        check_finite(q, Quantity::Position)?;
        check_finite(qd, Quantity::Velocity)?;
        check_finite(held, Quantity::AppliedTorque)?;
        let half = nalgebra::convert::<f64, T>(0.5);
        let momentum = dynamics.mass * qd;
        let beta = dynamics.coriolis.tr_mul(qd) - dynamics.gravity;
        let energy = qd.dot(&momentum) * half + dynamics.potential;
        let (estimate, external, balance, unconfirmed) = match self.last.as_ref() {
            None => (SVector::zeros(), SVector::zeros(), T::zero(), T::zero()),
            Some(last) => {
                let mean =
                    (momentum - last.momentum) / self.period - held - (last.beta + beta) * half;
                let estimate = self.estimate * self.decay + mean * (T::one() - self.decay);
                let dq = q - last.position;
                let balance = energy - last.energy - held.dot(&dq);
                let (external, unconfirmed) =
                    confirmed(self.beyond_band(&estimate), &dq, &dynamics.mass, balance);
                (estimate, external, balance, unconfirmed)
            }
        };
        // `p_k`, `β_k`, `E_k` are finite when `r_k` and `W_bal` are (they
        // enter them).
        check_finite(&estimate, Quantity::ExternalTorque)?;
        check_finite(&external, Quantity::ExternalTorque)?;
        if !(balance.is_finite() && unconfirmed.is_finite()) {
            return Err(Error::NonFinite(Quantity::ExternalTorque));
        }
        if self.last.is_none() {
            check_finite(&momentum, Quantity::ExternalTorque)?;
            check_finite(&beta, Quantity::ExternalTorque)?;
            if !energy.is_finite() {
                return Err(Error::NonFinite(Quantity::ExternalTorque));
            }
        }
        self.last = Some(Sample {
            momentum,
            beta,
            position: *q,
            energy,
        });
        self.estimate = estimate;
        self.external = external;
        self.balance = balance;
        self.unconfirmed = unconfirmed;
        Ok(&self.estimate)
    }

    /// `τ̂_ext`: `r` shrunk towards 0 by the dead band `θ` per joint.
    fn beyond_band(&self, estimate: &SVector<T, N>) -> SVector<T, N> {
        estimate.map(|r| {
            let a = r.abs();
            if a > self.threshold {
                r * ((a - self.threshold) / a)
            } else {
                T::zero()
            }
        })
    }
}

/// `(τ̃_ext, e)`: the external torque `tau` confirmed by the energy balance
/// `balance` (`W_bal`) of the motion `dq` under the mass matrix `mass`:
/// `e = max(0, τᵀ Δq − W_bal)` taken back along `M Δq`,
/// `τ̃ = τ − e M Δq / (Δqᵀ M Δq)` (module documentation). Without motion
/// (`Δqᵀ M Δq` not positive) `τ` does no work and stays; `e` is then 0.
fn confirmed<T: Real, const N: usize>(
    tau: SVector<T, N>,
    dq: &SVector<T, N>,
    mass: &nalgebra::SMatrix<T, N, N>,
    balance: T,
) -> (SVector<T, N>, T) {
    let excess = tau.dot(dq) - balance;
    if excess > T::zero() {
        let push = mass * dq;
        let metric = dq.dot(&push);
        if metric > T::zero() {
            return (tau - push * (excess / metric), excess);
        }
    }
    (tau, T::zero())
}

#[cfg(test)]
mod tests;
