//! Actuator limits of the sampled loop (docs/tanks.md §9).

use nalgebra::SVector;

use super::{ControlLevels, Controller, MAX_LEVELS};
use crate::error::{Field, Site};
use crate::model::RobotModel;
use crate::{Error, Real};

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

    /// The joints where `base` is outside the box.
    fn outside(&self, base: &SVector<T, N>, prev: Option<&SVector<T, N>>, h: T) -> usize {
        (0..N)
            .filter(|&j| {
                let (lo, hi) = self.bounds(j, prev, h);
                let a = base.get(j).copied().unwrap_or_else(T::zero);
                !(a >= lo && a <= hi)
            })
            .count()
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

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// Limits the torque of the last law evaluation (docs/tanks.md §9): with
    /// `base = g + τ_μ + τ_f + τ_h` (without `g` with limits on `τ − g`; `τ_f` the
    /// free-motion damping of faded levels, `τ_h` the hold compensation), the levels in priority
    /// order get the largest scale `s_i ∈ [0, 1]` that keeps
    /// `base + Σ_{j≤i} s_j τ_j^p` inside the limits, and once a level is
    /// scaled (`s_i < 1`) every lower level gets `s = 0`; a joint where
    /// `base` alone is outside is clamped (counted in
    /// `Diagnostics::clamped_joints`). Writes the torque, the per-level
    /// `torque_scale` and the clamped count into the output. Out of line: its `N`-vector
    /// temporaries stay off the stack of a step without limits.
    #[inline(never)]
    pub(super) fn limit(&mut self, lim: &TorqueLimits<T, N>, scales: &mut [T; MAX_LEVELS], h: T) {
        let g = self.output.gravity;
        // τ_f (faded levels) and τ_h (the hold compensation), both
        // dissipative, belong to the base with τ_μ.
        let mut acc =
            self.output.tau_mu + self.free_damping + self.hold_damping + self.barrier_torque;
        if !lim.gravity_excluded {
            acc += g;
        }
        let prev = self.prev_applied;
        self.output.diagnostics.clamped_joints = lim.outside(&acc, prev.as_ref(), h);
        let mut open = true;
        let diagnostics = &mut self.output.diagnostics.levels;
        self.levels.each_ref(|i, l| {
            let tau = l.applied_torque();
            let s = if open {
                lim.fit(&acc, tau, prev.as_ref(), h)
            } else {
                T::zero()
            };
            open = s >= T::one();
            acc += tau * s;
            if let Some(slot) = scales.get_mut(i) {
                *slot = s;
            }
            if let Some(d) = diagnostics.get_mut(i) {
                d.torque_scale = s;
            }
        });
        let boxed = lim.clamp(&acc, prev.as_ref(), h);
        self.output.torque = if lim.gravity_excluded {
            g + boxed
        } else {
            boxed
        };
        // The slew limit acts on the limited quantity (τ, or τ − g).
        self.prev_applied = Some(boxed);
    }
}
