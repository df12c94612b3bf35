//! A passive joint-limit barrier (docs/joint_limits.md).
//!
//! Per limited joint `j` and per finite bound, a potential lives in a zone of
//! width `δ_j` inside the bound. With `s` the distance to the bound
//! (`s = q_j − q_min` or `s = q_max − q_j`) and `u = s/δ ∈ (0, 1]`:
//!
//! ```text
//! V(u)  = k δ² ψ(u),   ψ(u) = ½ (1 − u)² / u       (u_c ≤ u ≤ 1; 0 for u ≥ 1)
//! ψ'(u) = −½ (1/u² − 1),   ψ''(u) = 1/u³
//! ```
//!
//! `V` and its gradient vanish at the edge of the zone (`u = 1`), where the
//! stiffness `∂²V/∂q² = k ψ''(1) = k` \[N·m/rad\] starts; it grows like
//! `k/u³` and `V → ∞` like `k δ³/(2 s)` towards the bound. Below the core
//! `u < u_c` ([`CORE`]) `ψ` is continued by its second-order Taylor polynomial
//! at `u_c` (`C²`), so that the torque stays finite for any `q`, including a
//! `q` beyond the bound that a sampled loop may measure. `V` decreases
//! monotonically in `u` everywhere, so a motion whose total storage stays
//! below `V` at the bound, [`JointLimit::potential_at_limit`]
//! `= ½ k δ² (3/u_c − 2)`, never reaches the bound.
//!
//! Damping acts in the zone only, weighted smoothly:
//! `d_j(q) = d w(u)`, `w(u) = (1 − clamp(u, 0, 1))²` \[N·m·s/rad\].
//!
//! The barrier torque is `τ_b = −∂V/∂q − D(q) q̇` with `D = diag d_j(q)`, so
//! `q̇ᵀ τ_b = −V̇ − q̇ᵀ D q̇ ≤ −V̇`: the barrier is passive with storage `V`.
//!
//! Held over a control period by `Controller::step`, its spring force is the
//! secant of `V` over the period's motion ([`JointLimitBarrier::evaluate_held`]),
//! and what the hold still generates is paid from a reserve of what the
//! barrier dissipated ([`BarrierDiagnostics::reserve`], docs/joint_limits.md §6).

use nalgebra::SVector;

use crate::error::{Field, Quantity, Site};
use crate::{Error, Real};

/// The core `u_c` of the barrier in zone units: below `u = s/δ < u_c` the
/// potential is continued quadratically (finite torque at and beyond the
/// bound). At `u_c` the torque is `½ k δ (1/u_c² − 1) ≈ 200 k δ`.
pub const CORE: f64 = 0.05;

/// The barrier of one joint: its bounds, zone, stiffness and damping.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointLimit<T> {
    q_min: T,
    q_max: T,
    zone: T,
    stiffness: T,
    damping: T,
}

impl<T: Real> JointLimit<T> {
    /// A barrier on `[q_min, q_max]` (rad, or m for a prismatic joint) with
    /// zone width `δ = zone > 0`, stiffness at the zone edge `k ≥ 0`
    /// \[N·m/rad\] and damping `d ≥ 0` \[N·m·s/rad\] in the zone. A bound may
    /// be infinite (`q_min = −∞` or `q_max = +∞`: one-sided or no barrier).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidParameter`] at [`Site::Part`] with
    /// [`Field::JointLimit`] (a NaN bound, `q_min = +∞`, `q_max = −∞`,
    /// `q_min ≥ q_max`), [`Field::BarrierZone`] (`δ` not finite or `≤ 0`,
    /// `2δ > q_max − q_min`: the zones would overlap),
    /// [`Field::BarrierStiffness`] or [`Field::BarrierDamping`] (not finite,
    /// or negative).
    pub fn new(q_min: T, q_max: T, zone: T, stiffness: T, damping: T) -> Result<Self, Error> {
        let bad = |field| Error::InvalidParameter {
            site: Site::Part,
            field,
        };
        // NaN fails every comparison; a bound may be infinite on its side only.
        let lo_ok = q_min.is_finite() || q_min < T::zero();
        let hi_ok = q_max.is_finite() || q_max > T::zero();
        if !(lo_ok && hi_ok && q_min < q_max) {
            return Err(bad(Field::JointLimit));
        }
        if !(zone.is_finite() && zone > T::zero()) {
            return Err(bad(Field::BarrierZone));
        }
        if q_min.is_finite() && q_max.is_finite() {
            let two: T = nalgebra::convert(2.0);
            // `q_max − q_min` may overflow to +∞: then any finite zone fits.
            if two * zone > q_max - q_min {
                return Err(bad(Field::BarrierZone));
            }
        }
        if !(stiffness.is_finite() && stiffness >= T::zero()) {
            return Err(bad(Field::BarrierStiffness));
        }
        if !(damping.is_finite() && damping >= T::zero()) {
            return Err(bad(Field::BarrierDamping));
        }
        Ok(Self {
            q_min,
            q_max,
            zone,
            stiffness,
            damping,
        })
    }

    /// Lower bound `q_min` (may be `−∞`).
    pub fn q_min(&self) -> T {
        self.q_min
    }

    /// Upper bound `q_max` (may be `+∞`).
    pub fn q_max(&self) -> T {
        self.q_max
    }

    /// Zone width `δ`.
    pub fn zone(&self) -> T {
        self.zone
    }

    /// Stiffness `k` at the zone edge \[N·m/rad\].
    pub fn stiffness(&self) -> T {
        self.stiffness
    }

    /// Damping `d` in the zone \[N·m·s/rad\].
    pub fn damping(&self) -> T {
        self.damping
    }

    /// `V` at a bound, `½ k δ² (3/u_c − 2)` \[J\]: a motion whose total
    /// storage stays below it never reaches the bound.
    pub fn potential_at_limit(&self) -> T {
        let uc: T = nalgebra::convert(CORE);
        let half: T = nalgebra::convert(0.5);
        let three: T = nalgebra::convert(3.0);
        let two: T = nalgebra::convert(2.0);
        half * self.stiffness * self.zone * self.zone * (three / uc - two)
    }

    /// One bound at distance `s` (positive inside): `(V, ∂V/∂s, w)` with the
    /// damping weight `w`.
    fn side(&self, s: T) -> (T, T, T) {
        let zero = T::zero();
        let one = T::one();
        let delta = self.zone;
        let u = s / delta;
        if u >= one {
            // Outside the zone: nothing (inputs are finite, so u is not NaN).
            return (zero, zero, zero);
        }
        let half: T = nalgebra::convert(0.5);
        let uc: T = nalgebra::convert(CORE);
        let (psi, dpsi) = if u >= uc {
            let r = one - u;
            (half * r * r / u, -half * (one / (u * u) - one))
        } else {
            let rc = one - uc;
            let psi_c = half * rc * rc / uc;
            let dpsi_c = -half * (one / (uc * uc) - one);
            let ddpsi_c = one / (uc * uc * uc);
            let e = u - uc;
            (
                psi_c + dpsi_c * e + half * ddpsi_c * e * e,
                dpsi_c + ddpsi_c * e,
            )
        };
        let kd = self.stiffness * delta;
        let w = {
            let c = one - u.max(zero);
            c * c
        };
        (kd * delta * psi, kd * dpsi, w)
    }

    /// `(V, ∂V/∂q, d(q))` of this joint at position `q` \[J, N·m, N·m·s/rad\].
    pub fn evaluate(&self, q: T) -> (T, T, T) {
        let (mut v, mut g, mut w) = (T::zero(), T::zero(), T::zero());
        if self.q_min.is_finite() {
            let (a, b, c) = self.side(q - self.q_min);
            v += a;
            g += b; // ∂s/∂q = +1
            w += c;
        }
        if self.q_max.is_finite() {
            let (a, b, c) = self.side(self.q_max - q);
            v += a;
            g -= b; // ∂s/∂q = −1
            w += c;
        }
        (v, g, self.damping * w)
    }
}

/// What the barrier contributes at one `(q, q̇)`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BarrierTerms<T: Real, const N: usize> {
    /// `τ_b = −∂V/∂q − D(q) q̇` \[N·m\] (held: the secant of `V` over the
    /// period's motion, [`JointLimitBarrier::evaluate_held`]).
    pub torque: SVector<T, N>,
    /// `V_b(q) = Σ_j V_j(q_j)` \[J\].
    pub potential: T,
    /// `V̇_b = (∂V/∂q) q̇` \[W\].
    pub potential_rate: T,
    /// Port power `q̇ᵀ τ_b = −V̇_b − dissipation` \[W\].
    pub power: T,
    /// `q̇ᵀ D q̇ ≥ 0` \[W\] (held: plus the secant's share, see
    /// [`JointLimitBarrier::evaluate_held`]).
    pub dissipation: T,
}

impl<T: Real, const N: usize> Default for BarrierTerms<T, N> {
    fn default() -> Self {
        Self {
            torque: SVector::zeros(),
            potential: T::zero(),
            potential_rate: T::zero(),
            power: T::zero(),
            dissipation: T::zero(),
        }
    }
}

/// What the barrier reports per cycle ([`crate::controller::Diagnostics::barrier`]).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BarrierDiagnostics<T> {
    /// `V_b` \[J\] (part of the total storage).
    pub potential: T,
    /// Port power `q̇ᵀ τ_b` \[W\].
    pub power: T,
    /// `V̇_b` \[W\].
    pub potential_rate: T,
    /// `q̇ᵀ D q̇ ≥ 0` \[W\].
    pub dissipation: T,
    /// Sampled mode ([`crate::controller::Controller::step`] with a measured
    /// booking): the held barrier torque's work on the robot over the last
    /// period, `W_b = τ_{b,k−1}ᵀ (q_k − q_{k−1})` \[J\], booked as the sum of
    /// the levels' shares `Σ_i W_{b,i}`
    /// ([`crate::controller::LevelDiagnostics::barrier_work`], equal to
    /// rounding) (0 if the period was not booked).
    pub work: T,
    /// Sampled mode: the hold error of the last period,
    /// `e_b = W_b + V_b(q_k) − V_b(q_{k−1})` \[J\] (`V_b` of the barrier set
    /// now on both ends): positive, energy the held barrier torque
    /// generated; negative, what its damping and the hold dissipated.
    pub hold_error: T,
    /// Sampled mode: the sum since [`crate::controller::Controller::reset`]
    /// of the hold errors nothing paid \[J\], this period's included. Under
    /// [`crate::controller::Policy::GlobalTank`] with
    /// [`crate::controller::Accounting::Storage`] the global tank pays
    /// `e_b` (netted with the kinetic leak) and this stays 0; otherwise the
    /// barrier's reserve pays it ([`BarrierDiagnostics::reserve`]), and
    /// what the reserve cannot pay is summed here (docs/joint_limits.md §6).
    pub unpaid: T,
    /// Sampled mode, where the global tank does not pay the barrier: the
    /// barrier's reserve `E_b` after booking the last period \[J\] (part of
    /// the total storage): what its damping and hold dissipated, up to
    /// [`JointLimitBarrier::reserve_capacity`], less the hold errors it paid.
    /// 0 after a reset and after [`crate::controller::Controller::set_joint_limits`].
    pub reserve: T,
}

/// Books one period's hold error `e_b` \[J\] against the barrier's reserve
/// `E_b ∈ [0, E_b^max]` (docs/joint_limits.md §6): returns `(E_b', unpaid)`,
///
/// ```text
/// e_b ≤ 0 (dissipated):  E_b' = min(E_b − e_b, E_b^max),      unpaid = 0
/// e_b > 0 (generated):   E_b' = E_b − min(E_b, e_b),          unpaid = e_b − min(E_b, e_b)
/// ```
///
/// so `V_b + E_b` rises by no more than `unpaid` over the period.
pub(crate) fn book_hold_error<T: Real>(reserve: T, hold_error: T, capacity: T) -> (T, T) {
    if hold_error <= T::zero() {
        ((reserve - hold_error).min(capacity), T::zero())
    } else {
        let paid = reserve.min(hold_error);
        (reserve - paid, hold_error - paid)
    }
}

impl<T: Real, const N: usize> BarrierTerms<T, N> {
    /// The scalar part for the diagnostics.
    pub fn diagnostics(&self) -> BarrierDiagnostics<T> {
        BarrierDiagnostics {
            potential: self.potential,
            power: self.power,
            potential_rate: self.potential_rate,
            dissipation: self.dissipation,
            work: T::zero(),
            hold_error: T::zero(),
            unpaid: T::zero(),
            reserve: T::zero(),
        }
    }
}

/// The controller's hook: the terms of `barrier` at `(q, q̇)`, zero without one.
/// (`h`: the held period of [`JointLimitBarrier::evaluate_held`], 0 for the
/// continuous law.)
pub(crate) fn terms<T: Real, const N: usize>(
    barrier: Option<&JointLimitBarrier<T, N>>,
    q: &SVector<T, N>,
    qd: &SVector<T, N>,
    h: T,
) -> Result<Option<BarrierTerms<T, N>>, Error> {
    barrier.map(|b| b.evaluate_held(q, qd, h)).transpose()
}

/// Joint-limit barriers of an `N`-joint robot; a joint without one is
/// unlimited. Added to the commanded torque outside the hierarchy
/// ([`crate::controller::Controller::set_joint_limits`]).
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointLimitBarrier<T, const N: usize> {
    joints: [Option<JointLimit<T>>; N],
}

impl<T: Real, const N: usize> JointLimitBarrier<T, N> {
    /// The barrier from per-joint limits (`None`: unlimited joint).
    pub fn new(joints: [Option<JointLimit<T>>; N]) -> Self {
        Self { joints }
    }

    /// One barrier design for all joints: bounds per joint (infinite bounds
    /// leave a side unlimited; a joint with both bounds infinite has no
    /// barrier), one zone width, stiffness and damping.
    ///
    /// # Errors
    ///
    /// As [`JointLimit::new`], placed at [`Site::Joint`] of the first
    /// offending joint.
    pub fn uniform(
        q_min: &SVector<T, N>,
        q_max: &SVector<T, N>,
        zone: T,
        stiffness: T,
        damping: T,
    ) -> Result<Self, Error> {
        let mut joints = [None; N];
        for (j, (slot, (lo, hi))) in joints
            .iter_mut()
            .zip(q_min.iter().zip(q_max.iter()))
            .enumerate()
        {
            let unlimited =
                !lo.is_finite() && *lo < T::zero() && !hi.is_finite() && *hi > T::zero();
            if !unlimited {
                let site = Site::Joint(u16::try_from(j).unwrap_or(u16::MAX));
                *slot = Some(
                    JointLimit::new(*lo, *hi, zone, stiffness, damping).map_err(|e| e.at(site))?,
                );
            }
        }
        Ok(Self { joints })
    }

    /// The limit of joint `j`, if any.
    pub fn joint(&self, j: usize) -> Option<&JointLimit<T>> {
        self.joints.get(j).and_then(Option::as_ref)
    }

    /// All joints.
    pub fn joints(&self) -> &[Option<JointLimit<T>>; N] {
        &self.joints
    }

    /// The smallest [`JointLimit::potential_at_limit`] over the limited
    /// joints with a nonzero stiffness (`None` if there is none) \[J\].
    pub fn potential_at_limits(&self) -> Option<T> {
        self.joints
            .iter()
            .flatten()
            .filter(|l| l.stiffness > T::zero())
            .map(JointLimit::potential_at_limit)
            .reduce(|a, b| a.min(b))
    }

    /// The capacity `E_b^max` of the barrier's reserve (docs/joint_limits.md
    /// §6): [`Self::potential_at_limits`], 0 without a stiff joint \[J\].
    /// Whatever the reserve gives back as hold error is then less than the
    /// potential that keeps a motion off the nearest bound.
    pub fn reserve_capacity(&self) -> T {
        self.potential_at_limits().unwrap_or_else(T::zero)
    }

    /// The potential `V_b(q)` \[J\] (no finiteness check).
    pub fn potential(&self, q: &SVector<T, N>) -> T {
        let mut v = T::zero();
        for (l, qj) in self.joints.iter().zip(q.iter()) {
            if let Some(l) = l {
                v += l.evaluate(*qj).0;
            }
        }
        v
    }

    /// The barrier's torque, potential and powers at `(q, q̇)`.
    ///
    /// # Errors
    ///
    /// [`Error::NonFinite`] for a non-finite `q` or `q̇`
    /// ([`Quantity::Position`], [`Quantity::Velocity`]) or a result that
    /// overflowed ([`Quantity::Torque`]).
    pub fn evaluate(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<BarrierTerms<T, N>, Error> {
        self.evaluate_held(q, qd, T::zero())
    }

    /// The barrier as [`Controller::step`](crate::controller::Controller::step)
    /// holds it over a period `h` \[s\] (docs/joint_limits.md §6): the same,
    /// but each joint's spring force is the secant of its potential over the
    /// motion `Δ_j = h q̇_j` the period would make at the sampled velocity (a
    /// discrete gradient),
    ///
    /// ```text
    /// τ_b,j = −(V_j(q_j + Δ_j) − V_j(q_j)) / Δ_j − d_j(q_j) q̇_j        (|Δ_j| > √ε δ_j)
    /// τ_b,j = −∂V_j/∂q_j (q_j + ½ Δ_j) − d_j(q_j) q̇_j                   (else: no cancellation)
    /// ```
    ///
    /// (the secant divided by the step its arguments really span,
    /// `(q_j + Δ_j) − q_j`), so that, if the joint moves by `Δ_j`, the held
    /// spring's work is exactly `−ΔV_j`, also across the zone edge where
    /// `V_j''` jumps; what
    /// is left is of the order of how far the actual motion strays from `Δ`
    /// (a spring held at the sample is off by about `½ K Δq²` per period).
    /// `V_j` is convex, so the secant's excess over `∂V_j/∂q_j (q_j)` has the
    /// sign of `q̇_j` and only adds dissipation: [`BarrierTerms::dissipation`]
    /// includes `Σ_j q̇_j (secant_j − ∂V_j/∂q_j (q_j)) ≥ 0` and
    /// `power = −V̇_b − dissipation` still holds. `h = 0` is [`Self::evaluate`].
    ///
    /// # Errors
    ///
    /// As [`Self::evaluate`].
    pub fn evaluate_held(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        h: T,
    ) -> Result<BarrierTerms<T, N>, Error> {
        if !crate::linalg::finite(q) {
            return Err(Error::NonFinite(Quantity::Position));
        }
        if !crate::linalg::finite(qd) {
            return Err(Error::NonFinite(Quantity::Velocity));
        }
        let half: T = nalgebra::convert(0.5);
        let mut out = BarrierTerms::<T, N>::default();
        for ((l, (qj, vj)), tj) in self
            .joints
            .iter()
            .zip(q.iter().zip(qd.iter()))
            .zip(out.torque.iter_mut())
        {
            let Some(l) = l else { continue };
            let (v, g, d) = l.evaluate(*qj);
            // The secant over Δ = h q̇_j; its excess over ∂V/∂q_j has the
            // sign of q̇_j (V_j is convex), so it dissipates.
            let (g_held, held_loss) = if h > T::zero() {
                // Over the step the arguments really span, `(q + Δ) − q`,
                // not over Δ, which `q + Δ` rounds (by ε |q| / |Δ|
                // relative: 1e-3 in f32 at the switch).
                let delta = h * *vj;
                let end = *qj + delta;
                let step = end - *qj;
                let g_held = if step.abs() > T::default_epsilon().sqrt() * l.zone {
                    (l.evaluate(end).0 - v) / step
                } else {
                    l.evaluate(*qj + half * delta).1
                };
                (g_held, ((g_held - g) * *vj).max(T::zero()))
            } else {
                (g, T::zero())
            };
            *tj = -g_held - d * *vj;
            out.potential += v;
            out.potential_rate += g * *vj;
            out.dissipation += d * *vj * *vj + held_loss;
        }
        out.power = -out.potential_rate - out.dissipation;
        if !(crate::linalg::finite(&out.torque)
            && out.potential.is_finite()
            && out.power.is_finite())
        {
            return Err(Error::NonFinite(Quantity::Torque));
        }
        Ok(out)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limit(lo: f64, hi: f64) -> JointLimit<f64> {
        JointLimit::new(lo, hi, 0.1, 200.0, 5.0).unwrap()
    }

    fn field(e: Error) -> Field {
        match e {
            Error::InvalidParameter { field, .. } => field,
            other => panic!("{other:?}"),
        }
    }

    /// Inconsistent parameters are refused with the field that is wrong.
    #[test]
    fn validation_names_the_field() {
        let nan = f64::NAN;
        let inf = f64::INFINITY;
        let new = |a, b, z, k, d| JointLimit::new(a, b, z, k, d).map_err(field);
        assert_eq!(new(1.0, 1.0, 0.1, 1.0, 1.0), Err(Field::JointLimit));
        assert_eq!(new(1.0, 0.0, 0.1, 1.0, 1.0), Err(Field::JointLimit));
        assert_eq!(new(nan, 1.0, 0.1, 1.0, 1.0), Err(Field::JointLimit));
        assert_eq!(new(inf, inf, 0.1, 1.0, 1.0), Err(Field::JointLimit));
        assert_eq!(new(-inf, -inf, 0.1, 1.0, 1.0), Err(Field::JointLimit));
        assert_eq!(new(0.0, 1.0, 0.0, 1.0, 1.0), Err(Field::BarrierZone));
        assert_eq!(new(0.0, 1.0, -0.1, 1.0, 1.0), Err(Field::BarrierZone));
        assert_eq!(new(0.0, 1.0, nan, 1.0, 1.0), Err(Field::BarrierZone));
        assert_eq!(new(0.0, 1.0, 0.51, 1.0, 1.0), Err(Field::BarrierZone));
        assert_eq!(new(0.0, 1.0, 0.1, -1.0, 1.0), Err(Field::BarrierStiffness));
        assert_eq!(new(0.0, 1.0, 0.1, inf, 1.0), Err(Field::BarrierStiffness));
        assert_eq!(new(0.0, 1.0, 0.1, 1.0, -1.0), Err(Field::BarrierDamping));
        assert_eq!(new(0.0, 1.0, 0.1, 1.0, nan), Err(Field::BarrierDamping));
        assert!(new(0.0, 1.0, 0.5, 0.0, 0.0).is_ok());
        assert!(new(-inf, 1.0, 5.0, 1.0, 1.0).is_ok());
        assert!(new(-inf, inf, 5.0, 1.0, 1.0).is_ok());
        // The joint is named by the uniform constructor.
        let lo = SVector::<f64, 3>::from([-1.0, -f64::INFINITY, 0.0]);
        let hi = SVector::<f64, 3>::from([1.0, f64::INFINITY, 0.0]);
        assert_eq!(
            JointLimitBarrier::uniform(&lo, &hi, 0.1, 1.0, 1.0),
            Err(Error::InvalidParameter {
                site: Site::Joint(2),
                field: Field::JointLimit
            })
        );
        let hi = SVector::<f64, 3>::from([1.0, f64::INFINITY, 1.0]);
        let b = JointLimitBarrier::uniform(&lo, &hi, 0.1, 1.0, 1.0).unwrap();
        assert!(b.joint(0).is_some() && b.joint(1).is_none() && b.joint(2).is_some());
    }

    /// Zero outside the zones; positive, pushing inwards, and growing
    /// towards the bound inside; `V` at the bound as stated.
    #[test]
    fn shape() {
        let l = limit(-1.0, 1.0);
        for q in [-0.89, -0.5, 0.0, 0.5, 0.89] {
            assert_eq!(l.evaluate(q), (0.0, 0.0, 0.0));
        }
        let mut last = 0.0;
        for i in 1..=100 {
            let q = 0.9 + 0.1 * f64::from(i) / 100.0; // into the upper bound
            let (v, g, d) = l.evaluate(q);
            assert!(
                v > last && g > 0.0 && d > 0.0 && d <= 5.0,
                "{q}: {v} {g} {d}"
            );
            last = v;
            let (vm, gm, _) = l.evaluate(-q);
            assert!((vm - v).abs() <= 1e-12 * v && (gm + g).abs() <= 1e-9 * g);
        }
        let at = l.potential_at_limit();
        assert!((l.evaluate(1.0).0 - at).abs() < 1e-9 * at);
        assert!((at - 0.5 * 200.0 * 0.01 * (3.0 / CORE - 2.0)).abs() < 1e-9);
        // Beyond the bound: finite, larger, still pushing back.
        let (v, g, _) = l.evaluate(1.5);
        assert!(v.is_finite() && v > at && g.is_finite() && g > 0.0);
        // Stiffness at the zone edge is k.
        let e = 1e-6;
        let k = l.evaluate(0.9 + e).1 / e;
        assert!((k - 200.0).abs() < 1e-2, "{k}");
    }

    #[test]
    fn non_finite_input_is_an_error() {
        let b = JointLimitBarrier::new([Some(limit(-1.0, 1.0)), None]);
        let ok = SVector::<f64, 2>::zeros();
        let bad = SVector::<f64, 2>::from([0.0, f64::NAN]);
        assert_eq!(
            b.evaluate(&bad, &ok),
            Err(Error::NonFinite(Quantity::Position))
        );
        assert_eq!(
            b.evaluate(&ok, &bad),
            Err(Error::NonFinite(Quantity::Velocity))
        );
        let huge = JointLimitBarrier::new([
            Some(JointLimit::new(-1.0, 1.0, 0.1, 1e308, 0.0).unwrap()),
            None,
        ]);
        let q = SVector::<f64, 2>::from([0.99, 0.0]);
        assert_eq!(
            huge.evaluate(&q, &ok),
            Err(Error::NonFinite(Quantity::Torque))
        );
    }

    proptest! {
        /// Passivity: `q̇ᵀ τ_b = −V̇_b − q̇ᵀ D q̇ ≤ −V̇_b`, with `V̇_b` checked
        /// against a central difference of `V_b` along `q̇`; and the
        /// gradient against a central difference per joint.
        #[test]
        fn passive_and_gradient_matches_finite_differences(
            q in proptest::array::uniform3(-1.3f64..1.3),
            qd in proptest::array::uniform3(-5.0f64..5.0),
            k in 0.0f64..500.0,
            d in 0.0f64..20.0,
            zone in 0.01f64..0.5,
        ) {
            let l = JointLimit::new(-1.0, 1.0, zone, k, d).unwrap();
            let b = JointLimitBarrier::new([Some(l), None, Some(JointLimit::new(-1.0, f64::INFINITY, zone, k, d).unwrap())]);
            let q = SVector::<f64, 3>::from(q);
            let qd = SVector::<f64, 3>::from(qd);
            let t = b.evaluate(&q, &qd).unwrap();
            prop_assert!(t.dissipation >= 0.0);
            let power = qd.dot(&t.torque);
            let scale = 1.0 + t.potential_rate.abs() + t.dissipation;
            prop_assert!((power - t.power).abs() <= 1e-9 * scale);
            prop_assert!(power <= -t.potential_rate + 1e-9 * scale);
            // V̇ against a finite difference along q̇.
            let e = 1e-7;
            let fd = (b.potential(&(q + qd * e)) - b.potential(&(q - qd * e))) / (2.0 * e);
            prop_assert!((fd - t.potential_rate).abs() <= 1e-4 * (1.0 + fd.abs()), "{} {}", fd, t.potential_rate);
            // Per joint: ∂V_j/∂q_j, from that joint's own potential (the
            // others' can be large beyond their bounds, and their rounding
            // would swamp the difference).
            for j in 0..3 {
                let Some(l) = b.joint(j) else { continue };
                let fd = (l.evaluate(q[j] + e).0 - l.evaluate(q[j] - e).0) / (2.0 * e);
                let g = l.evaluate(q[j]).1;
                prop_assert!((fd - g).abs() <= 1e-4 * (1.0 + g.abs()), "joint {} {} {}", j, fd, g);
            }
        }
    }

    proptest! {
        /// The held barrier (`evaluate_held`, period `h`): at `h = 0` it is
        /// `evaluate` bit for bit; for `h > 0` `V_b` and `V̇_b` are those at
        /// `q`, the secant only adds dissipation (`dissipation ≥ q̇ᵀ D q̇`),
        /// and `q̇ᵀ τ_b = −V̇_b − dissipation` to rounding. Without damping,
        /// over the motion `Δq = h q̇` the held torque's work is `−ΔV_b` to
        /// rounding (the hold error `e = τᵀ Δq + ΔV_b` vanishes), also
        /// across the zone edge and the core, where the gradient at the
        /// sample is off by about `½ K Δq²`.
        #[test]
        fn held_barrier_is_a_discrete_gradient(
            q in proptest::array::uniform3(-1.0f64..1.0),
            qd in proptest::array::uniform3(-2.0f64..2.0),
            k in 1.0f64..500.0,
            d in 0.0f64..20.0,
            zone in 0.05f64..0.5,
            h in 1e-4f64..4e-3,
        ) {
            let l = JointLimit::new(-1.05, 1.05, zone, k, d).unwrap();
            let b = JointLimitBarrier::new([Some(l); 3]);
            let q = SVector::<f64, 3>::from(q);
            let qd = SVector::<f64, 3>::from(qd);
            prop_assert_eq!(b.evaluate_held(&q, &qd, 0.0).unwrap(), b.evaluate(&q, &qd).unwrap());
            let at = b.evaluate(&q, &qd).unwrap();
            let held = b.evaluate_held(&q, &qd, h).unwrap();
            prop_assert_eq!((held.potential, held.potential_rate), (at.potential, at.potential_rate));
            prop_assert!(held.dissipation >= at.dissipation);
            let scale = 1.0 + held.potential_rate.abs() + held.dissipation;
            prop_assert!((qd.dot(&held.torque) - held.power).abs() <= 1e-9 * scale);
            // Without damping: the hold error over Δq = h q̇.
            let spring = JointLimitBarrier::new([Some(JointLimit::new(-1.05, 1.05, zone, k, 0.0).unwrap()); 3]);
            let dq = qd * h;
            let (v0, v1) = (spring.potential(&q), spring.potential(&(q + dq)));
            let e0 = spring.evaluate(&q, &qd).unwrap().torque.dot(&dq) + v1 - v0;
            let e1 = spring.evaluate_held(&q, &qd, h).unwrap().torque.dot(&dq) + v1 - v0;
            prop_assert!(e1.abs() <= 1e-12 * (1.0 + v0 + v1), "e(held) = {} e(sample) = {}", e1, e0);
        }

        /// The reserve (`book_hold_error`): from `E_b ∈ [0, E_b^max]` it stays
        /// in `[0, E_b^max]`; `ΔE_b + e_b ≤ unpaid` (so `V_b + E_b` rises by
        /// no more than the unpaid part); `0 ≤ unpaid ≤ max(0, e_b)`, and
        /// unpaid only once the reserve is empty.
        #[test]
        fn reserve_pays_what_it_holds(
            cap in 0.0f64..10.0,
            fill in 0.0f64..1.0,
            hold in -20.0f64..20.0,
        ) {
            let e = cap * fill;
            let (e1, unpaid) = book_hold_error(e, hold, cap);
            prop_assert!((0.0..=cap).contains(&e1));
            prop_assert!(e1 - e + hold <= unpaid + 1e-12 * (1.0 + cap + hold.abs()));
            prop_assert!(unpaid >= 0.0 && unpaid <= hold.max(0.0));
            prop_assert!(unpaid == 0.0 || e1 == 0.0);
        }
    }

    /// `f32` (the firmware scalar) gives the `f64` values to single precision.
    #[test]
    fn f32_matches_f64() {
        let l32 = JointLimit::<f32>::new(-1.0, 1.0, 0.1, 200.0, 5.0).unwrap();
        let l64 = limit(-1.0, 1.0);
        for i in 0..=200 {
            let q = 0.85 + 0.2 * f64::from(i) / 200.0;
            let (v32, g32, _) = l32.evaluate(q as f32);
            let (v64, g64, _) = l64.evaluate(f64::from(q as f32));
            assert!((f64::from(v32) - v64).abs() <= 1e-5 * (1.0 + v64));
            assert!((f64::from(g32) - g64).abs() <= 1e-5 * (1.0 + g64.abs()));
        }
    }

    /// The held barrier in `f32` (the firmware's `step`) gives the `f64`
    /// torque to 1e-3 relative of its scale (the firmware's torque
    /// tolerance) over the zone, the core and beyond the bound, for
    /// velocities whose period motion `h q̇` spans both sides of the
    /// secant's switch `√ε δ` (f32: 3.5e-4 δ): the secant's rounding there
    /// is about `√ε` of the spring force.
    #[test]
    fn held_f32_matches_f64() {
        let b32 = JointLimitBarrier::new([Some(
            JointLimit::<f32>::new(-1.0, 1.0, 0.1, 200.0, 5.0).unwrap(),
        )]);
        let b64 = JointLimitBarrier::new([Some(limit(-1.0, 1.0))]);
        let h = 1e-3;
        for i in 0..=400 {
            let q = 0.85 + 0.2 * f64::from(i) / 400.0;
            for qd in [-3.0, -0.5, -0.05, -0.03, -0.01, 1e-4, 0.02, 0.04, 0.3, 2.0] {
                let (q32, qd32) = (q as f32, qd as f32);
                let t32 = b32
                    .evaluate_held(&SVector::from([q32]), &SVector::from([qd32]), h as f32)
                    .unwrap()
                    .torque[0];
                let t64 = b64
                    .evaluate_held(
                        &SVector::from([f64::from(q32)]),
                        &SVector::from([f64::from(qd32)]),
                        f64::from(h as f32),
                    )
                    .unwrap()
                    .torque[0];
                assert!(
                    (f64::from(t32) - t64).abs() <= 1e-3 * (1.0 + t64.abs()),
                    "q = {q}, q̇ = {qd}: f32 {t32} f64 {t64}"
                );
            }
        }
    }
}
