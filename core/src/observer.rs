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
    /// `(p_{k−1}, β_{k−1})` of the last sample (`None` after a reset).
    last: Option<(SVector<T, N>, SVector<T, N>)>,
    /// `r_k`, the estimate \[N·m, N\].
    estimate: SVector<T, N>,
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
    /// `sign(r_j) max(|r_j| − θ, 0)` per joint (module documentation), for
    /// [`Controller::step_with_external`](crate::controller::Controller::step_with_external).
    pub fn external_torque(&self) -> SVector<T, N> {
        self.estimate.map(|r| {
            let a = r.abs();
            if a > self.threshold {
                r * ((a - self.threshold) / a)
            } else {
                T::zero()
            }
        })
    }

    /// Forgets the last sample and sets `r = 0` (after a gap in the samples,
    /// or when the torque held before the next sample is not known).
    pub fn reset(&mut self) {
        self.last = None;
        self.estimate = SVector::zeros();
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
        self.observe(&dynamics, qd, held)
    }

    /// [`MomentumObserver::update`] with `M`, `C`, `g` already evaluated at
    /// `(q_k, q̇_k)`: the equations of the module documentation.
    ///
    /// # Errors
    ///
    /// [`Error::NonFinite`] for a non-finite `q̇` ([`Quantity::Velocity`]) or
    /// `held` ([`Quantity::AppliedTorque`]), and with
    /// [`Quantity::ExternalTorque`] for an estimate that is not finite (a
    /// non-finite `dynamics`, or an overflow). On error the observer is
    /// unchanged.
    pub fn observe(
        &mut self,
        dynamics: &Dynamics<T, N>,
        qd: &SVector<T, N>,
        held: &SVector<T, N>,
    ) -> Result<&SVector<T, N>, Error> {
        check_finite(qd, Quantity::Velocity)?;
        check_finite(held, Quantity::AppliedTorque)?;
        let momentum = dynamics.mass * qd;
        let beta = dynamics.coriolis.tr_mul(qd) - dynamics.gravity;
        let estimate = match self.last.as_ref() {
            None => SVector::zeros(),
            Some((p, b)) => {
                let half = nalgebra::convert::<f64, T>(0.5);
                let mean = (momentum - p) / self.period - held - (b + beta) * half;
                self.estimate * self.decay + mean * (T::one() - self.decay)
            }
        };
        // `p_k`, `β_k` are finite when `r_k` is (they enter it).
        check_finite(&estimate, Quantity::ExternalTorque)?;
        if self.last.is_none() {
            check_finite(&momentum, Quantity::ExternalTorque)?;
            check_finite(&beta, Quantity::ExternalTorque)?;
        }
        self.last = Some((momentum, beta));
        self.estimate = estimate;
        Ok(&self.estimate)
    }
}

#[cfg(test)]
mod tests;
