//! Energy tanks (docs/tanks.md; paper Sect. III, eqs. (13)–(24)).
//!
//! A tank stores the energy `E = ½ s²` (13) \[J\] that the active damping of a
//! level dissipated, and lets the level spend it on tracking the higher
//! levels. The controller computes, before it knows the clutch `β`, the two
//! parts of the flow towards the tank (18) (times `s`):
//!
//! ```text
//! p0 = κᵀ D κ ≥ 0                   [W]   (damping of the level's own motion)
//! p1 = ŵᵀ (D κ − ∂V/∂x̂ᵀ)            [W]   (coupling to the higher levels)
//! p(β) = p0 + β p1                  [W]
//! ```
//!
//! This is (18) times `s`, `x̂̇ᵀ D x̂̇ + β ŵᵀ F` with `x̂̇ = β ŵ + κ` (14) and
//! `F = −∂V/∂x̂ᵀ − D x̂̇` (16), exactly: the `β² ŵᵀ D ŵ` terms cancel, so the
//! flow is affine in `β`. The tank decides `β`, the valve `α` and the
//! rate `Ė`. The same [`Tank`] serves a local tank (one level's `p0`, `p1`) and
//! the global tank of Sect. IV (the controller sums `p0` and `p1` over the
//! levels `i ≥ 2` and uses one `β` for all of them).
//!
//! # Continuous time ([`Tank::evaluate`])
//!
//! The paper's law, a pure function of `(E, p0, p1)`:
//!
//! ```text
//! β = 0 if E ≤ E_min else 1                              (15)
//!     (or the smooth ramp below, footnote 4)
//! α = 1 if E ≥ E_max and p(β) > 0 else 0                 (21)
//! Ė = (1 − α) p(β)                                       (22)
//! ```
//!
//! A simulator evaluates this inside every integrator stage and integrates `E`
//! itself; then the closed loop is the paper's system and (24)–(28) hold.
//!
//! **Sliding on `E^min` (Filippov).** With the paper's switch (`δ = 0`) the
//! right-hand side of (22) is discontinuous at `E = E^min`: just below,
//! `β = 0` and `Ė = p0 ≥ 0`; just above, `β = 1` and `Ė = p0 + p1`. When
//! `p0 + p1 < 0` both sides point at the surface, and the solution of the
//! switched system (in the sense of Filippov: the convex combination of the
//! two fields that is tangent to the surface) stays on it with the
//! *equivalent clutch*
//!
//! ```text
//! β_eq = −p0 / p1 ∈ [0, 1],    p(β_eq) = p0 + β_eq p1 = 0,    Ė = 0   (E = E^min)
//! ```
//!
//! The level then tracks the higher levels with exactly the part `β_eq` of
//! `ŵ` that its own damping pays for. [`Tank::evaluate`] returns this flow
//! when `energy == E^min` exactly and `p1 < 0` (so an integrator that puts
//! `E` onto `E^min` at the crossing stays there bitwise, without chattering);
//! with `−p0/p1 > 1` the clamped `β = 1` gives `Ė = p0 + p1 ≥ 0` (the tank
//! leaves the surface upwards), and with `p1 ≥ 0` the clutch stays at `β = 0`
//! as in (15). Strictly below `E^min` (a tank that starts there) `β = 0`.
//! At `E^max` no special case is needed: the valve (21) already gives `Ė = 0`
//! there for an inflow, and `Ė = p < 0` for an outflow.
//!
//! **Smooth clutch.** With a ramp width `δ > 0` \[J\], `β` rises C¹ from 0 at
//! `E_min` to 1 at `E_min + δ`: with `s = (E − E_min)/δ ∈ [0, 1]`,
//! `β = s² (3 − 2s)` (a cubic smoothstep: `β(0) = 0`, `β(1) = 1`,
//! `β'(0) = β'(1) = 0`, monotone, Lipschitz with constant `3/(2δ)` \[1/J\]).
//! `δ = 0` is exactly the paper's switch (15).
//!
//! # Discrete time ([`Tank::plan`] then [`Tank::commit`])
//!
//! On a robot the law runs once per control period `h > 0` \[s\] and the torques
//! are held in between. The tank energy is integrated by explicit Euler of (22)
//! with the flow held over the period:
//!
//! ```text
//! E_{k+1} = E_k + h Ė_k,      Ė_k = rate chosen by plan from E_k
//! ```
//!
//! and the rate is limited so that the tank keeps its promises for *every*
//! finite input:
//!
//! 1. **Nominal.** `β_n = clutch(E_k)`, `p = p0 + β_n p1`, `α = 0`, `Ė = p`.
//! 2. **Clutch scaling (no overdraft).** If `E_k > E_min` and a full step would
//!    cross the threshold, `E_k + h p(β_n) < E_min`, the step may only take the
//!    tank down to `E_min`: the target rate is `p* = (E_min − E_k)/h < 0` and,
//!    since `p` is affine in `β`, `β = (p* − p0)/p1` (one division, clamped to
//!    `[0, β_n]`, only when `p1 < 0`, i.e. when a smaller `β` drains less).
//!    Then `Ė = max(p(β), p*)`: the tank lands exactly on `E_min`.
//! 3. **At or below the threshold.** If `E_k ≤ E_min`, then `β = 0`, so
//!    `p = p0 ≥ 0` and the tank only fills — unless this period's inflow
//!    lifts it above the threshold (`E_k + h p0 > E_min`, `p1 < 0`): then
//!    the excess may be spent with the switch clutch (`δ = 0`; a ramp is
//!    continuous at `E_min` and keeps `β = 0`): `β = (p* − p0)/p1` with
//!    `p* = (E_min − E_k)/h` (clamped to `[0, 1]`), and the tank lands on `E_min`.
//!    On the threshold this is the sliding clutch `β = −p0/p1` of the
//!    continuous law; without it a sampled tank at `E_min` alternates
//!    between `β = 0` and a full scaled payout every other period (a
//!    period-2 chatter of the torque). The tank never pays out below `E_k`
//!    there: `Ė ≥ 0`. **A tank that owes** `D > 0` (its debits were larger
//!    than it held, docs/tanks.md §9 "A debt"; then `E_k = 0`) plans from
//!    its entry `ℓ_k = E_k − D` in place of `E_k`, as the continuous law is
//!    evaluated at `ℓ`: `p* = (E_min − ℓ_k)/h`, so it spends only the inflow
//!    beyond what pays the debt back and lifts it to `E_min`.
//! 4. **Valve clamp.** If `p > 0` and `E_k ≥ E_max` or `E_k + h p > E_max`,
//!    the valve discards the excess: `Ė = (E_max − E_k)/h` and
//!    `α = 1 − Ė/p ∈ (0, 1]` (the fraction of the inflow that is dissipated),
//!    so the tank lands exactly on `E_max`; `α = 1` and `Ė = 0` when the tank
//!    is already full (or the room left is below rounding).
//!
//! `p0 < 0` is impossible for a positive definite `D`, but `plan` takes `p0`
//! as given: if even the least draining `β ∈ [0, β_n]` would take the tank
//! below `E_min` (or, at or below `E_min`, below `E_k`), the rate is still
//! limited as above, so then `Ė > (1 − α) p`. In every other case
//! `Ė = (1 − α) p` up to rounding.
//!
//! [`Tank::commit`] applies `E_{k+1} = E_k + h Ė` and clamps the result into
//! `[0, E_max]`, and into `[E_min, E_max]` when `E_k ≥ E_min`, which removes
//! the rounding of the landing steps 2 and 4. Hence, for `plan` followed by
//! `commit` with the same `h`, exactly (no tolerance):
//!
//! - `0 ≤ E ≤ E_max`, no NaN, `β ∈ [0, 1]`, `α ∈ [0, 1]`;
//! - `E_k ≥ E_min ⇒ E_{k+1} ≥ E_min` (no cycle draws more than the tank holds
//!   above its threshold);
//! - `α = 1 ⇒ E_{k+1} = E_k` (a full tank does not rise);
//! - `E_k > E_min` and no crossing `⇒ β = β_n`.
//!
//! If instead the caller integrates `E_k + h Ė` itself (no clamps), the
//! bounds hold up to rounding: `E_{k+1} ≤ E_max + τ` and, if `E_k ≥ E_min`,
//! `E_{k+1} ≥ E_min − τ`, with `τ = 4 ε (E_max + h λ)`, `ε` the machine
//! epsilon and `λ` the smallest positive normal number of `T` (the `h λ` part
//! only matters when `Ė` underflows into the subnormals; tested and fuzzed).
//!
//! **Measured booking** ([`Tank::settle`], docs/tanks.md §9). In sampled
//! mode the controller by default does not apply `h Ė`: at the next sample it
//! debits the tank by the energy its level(s) actually exchanged over the
//! period (delivered work `(τ^p)ᵀ Δq`, spring change, kinetic leak),
//! `E ← clamp(E − d, 0, E^max)`, and [`Tank::plan`] decides the next clutch
//! from that energy. The promises above then hold for the prediction `h Ė`;
//! the booked energy keeps `0 ≤ E ≤ E^max` exactly, and a debit the tank
//! cannot pay is reported ([`Settlement::unpaid`]).
//!
//! **How this differs from the continuous law.** Continuous time switches `β`
//! and `α` exactly at the thresholds, so `E` can never cross them; sampled,
//! one held step can overshoot either threshold by `h |p|`, which steps 2 and
//! 4 prevent by scaling `β` (the level tracks the higher levels less in that
//! one cycle) and by opening the valve partially (`0 < α < 1`). Away from the
//! thresholds the two coincide.

use core::cmp::Ordering;

use crate::error::{Field, Quantity, Site};
use crate::{Error, Real};

mod check;
mod params;

pub use check::TankViolation;
pub use params::TankParams;

/// What the tank decided for one evaluation.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Flow<T> {
    /// Clutch `β ∈ [0, 1]` of (14)/(15): the weight of the higher levels'
    /// velocity `ŵ` in `x̂̇ = β ŵ + κ`.
    pub beta: T,
    /// Valve `α ∈ [0, 1]` of (21): the fraction of the inflow dissipated.
    pub alpha: T,
    /// Flow towards the tank `p(β) = p0 + β p1` \[W\] at the chosen `β`, (18).
    pub power: T,
    /// Tank rate `Ė` \[W\], (22): `(1 − α) p(β)` (see the module docs for the
    /// discrete-time limits).
    pub rate: T,
}

/// What [`Tank::settle`] did with a measured debit \[J\].
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Settlement<T> {
    /// Energy the valve discarded because the tank was full \[J\] (≥ 0).
    pub discarded: T,
    /// Debit the tank could not pay because it was empty \[J\] (≥ 0): the
    /// only energy a tank level can generate in sampled mode.
    pub unpaid: T,
}

/// An energy tank: parameters and the stored energy `E` \[J\].
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tank<T> {
    params: TankParams<T>,
    energy: T,
}

/// `x` clamped into `[lo, hi]`, NaN mapped to `lo`.
fn clamp<T: Real>(x: T, lo: T, hi: T) -> T {
    if x >= hi {
        hi
    } else if x >= lo {
        x
    } else {
        lo
    }
}

impl<T: Real> Tank<T> {
    /// A tank holding `E = E^init`.
    pub fn new(params: TankParams<T>) -> Self {
        Self {
            params,
            energy: params.e_init,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &TankParams<T> {
        &self.params
    }

    /// The stored energy `E` \[J\], always in `[0, E^max]`.
    pub fn energy(&self) -> T {
        self.energy
    }

    /// Refills (or drains) the tank back to `E^init`.
    pub fn reset(&mut self) {
        self.energy = self.params.e_init;
    }

    /// Sets the stored energy to `e` \[J\].
    ///
    /// NaN or ±∞ give [`Error::NonFinite`]`(`[`Quantity::ControllerState`]`)`, a
    /// value outside `[0, E^max]` gives [`Error::InvalidParameter`] with
    /// [`Field::TankInit`]; in both cases the tank is unchanged.
    pub fn set_energy(&mut self, e: T) -> Result<(), Error> {
        if !e.is_finite() {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        if !(e >= T::zero() && e <= self.params.e_max) {
            return Err(Error::InvalidParameter {
                site: Site::Part,
                field: Field::TankInit,
            });
        }
        self.energy = e;
        Ok(())
    }

    /// Nominal clutch `β(E) ∈ [0, 1]` at tank energy `energy` \[J\]:
    /// (15) for `δ = 0`, else the C¹ ramp `β = s²(3 − 2s)`,
    /// `s = (E − E^min)/δ` clamped to `[0, 1]`.
    ///
    /// `β = 0` for `E ≤ E^min` (and for NaN), `β = 1` for `E ≥ E^min + δ`,
    /// monotone non-decreasing in `E`.
    pub fn clutch(&self, energy: T) -> T {
        let zero = T::zero();
        let one = T::one();
        let e_min = self.params.e_min;
        let ramp = self.params.ramp;
        // Anything but E > E_min (including NaN) gives β = 0.
        if energy.partial_cmp(&e_min) != Some(Ordering::Greater) {
            return zero;
        }
        if ramp <= zero || energy >= e_min + ramp {
            return one;
        }
        let s = (energy - e_min) / ramp;
        // E finite or +∞ here, so s is not NaN.
        if s >= one {
            return one;
        }
        let three = one + one + one;
        clamp(s * s * (three - (s + s)), zero, one)
    }

    /// Continuous-time law (15), (21), (22) at tank energy `energy` \[J\] for
    /// the flow parts `p0`, `p1` \[W\]: `β = clutch(E)`, `p = p0 + β p1`,
    /// `α = 1` if `E ≥ E^max` and `p > 0` else 0, `Ė = (1 − α) p`.
    ///
    /// A pure function of its inputs (the simulator integrates `E` itself);
    /// it does not limit anything against a period, and non-finite inputs
    /// give non-finite `power`/`rate`.
    ///
    /// **On the threshold** (`E == E^min` exactly, `δ = 0`) the law is the
    /// Filippov solution (module docs): with `p1 < 0`, `β = clamp(−p0/p1, 0, 1)`,
    /// and when `−p0/p1 ∈ [0, 1]` the tank slides on `E^min` with `Ė = 0`
    /// exactly (`power` is then `p0 + β p1` as computed, zero up to rounding).
    /// With `p1 ≥ 0`, `β = 0` as in (15). Strictly below `E^min`, `β = 0`.
    pub fn evaluate(&self, energy: T, p0: T, p1: T) -> Flow<T> {
        let zero = T::zero();
        let one = T::one();
        let on_switch = energy == self.params.e_min && self.params.ramp <= zero && p1 < zero;
        if on_switch {
            let beta_eq = -p0 / p1;
            if beta_eq >= zero && beta_eq <= one {
                return Flow {
                    beta: beta_eq,
                    alpha: zero,
                    power: p0 + beta_eq * p1,
                    rate: zero,
                };
            }
        }
        let beta = if on_switch {
            clamp(-p0 / p1, zero, one)
        } else {
            self.clutch(energy)
        };
        let power = p0 + beta * p1;
        let full = energy >= self.params.e_max && power > zero;
        let (alpha, rate) = if full { (one, zero) } else { (zero, power) };
        Flow {
            beta,
            alpha,
            power,
            rate,
        }
    }

    /// Number of switching functions [`Tank::switching`] writes: 2, or 3 with
    /// a smooth clutch (`δ > 0`).
    pub fn switch_count(&self) -> usize {
        if self.params.ramp > T::zero() {
            3
        } else {
            2
        }
    }

    /// The switching functions of the continuous law at the stored energy
    /// \[J\]: `E − E^min` (clutch (15)), `E − E^max` (valve (21)) and, for
    /// `δ > 0`, `E − (E^min + δ)` (end of the clutch ramp), in this order,
    /// into `out`; returns how many were written (at most
    /// [`Tank::switch_count`], fewer if `out` is shorter).
    ///
    /// An integrator locates their zeros as events and then puts the energy
    /// exactly onto the threshold ([`Tank::threshold`]), where [`Tank::evaluate`]
    /// gives `Ė = 0` for the sliding and the full tank.
    pub fn switching(&self, out: &mut [T]) -> usize {
        let e = self.energy;
        let p = &self.params;
        let values = [e - p.e_min, e - p.e_max, e - (p.e_min + p.ramp)];
        let mut n = 0;
        for (o, v) in out.iter_mut().zip(values.iter().take(self.switch_count())) {
            *o = *v;
            n += 1;
        }
        n
    }

    /// The energy \[J\] an integrator puts the tank onto after an event of its
    /// switching function `k` (order of [`Tank::switching`]): `E^min` for 0,
    /// `E^max` for 1; `None` for the end of the clutch ramp (a C¹ point where
    /// nothing switches discontinuously) and for `k` out of range.
    pub fn threshold(&self, k: usize) -> Option<T> {
        match k {
            0 => Some(self.params.e_min),
            1 => Some(self.params.e_max),
            _ => None,
        }
    }

    /// Discrete-time law over one control period `h` \[s\] from the tank's
    /// entry `ℓ = E − D` \[J\] (module docs, steps 1–4): nominal clutch,
    /// scaled down when a full step would cross `E^min`, at or below
    /// `E^min` no payout beyond this period's inflow above it (the sliding
    /// clutch), valve opened so that the tank lands on `E^max`. `debt` is
    /// what the tank owes (`D ≥ 0`, docs/tanks.md §9 "A debt"; 0 for a
    /// tank that owes nothing; a negative value counts as 0): it is paid
    /// back before the clutch closes on anything.
    ///
    /// Does not change the tank; apply the result with [`Tank::commit`] and
    /// the same `h`.
    ///
    /// # Errors
    ///
    /// `h` NaN, ±∞ or `≤ 0`: [`Error::InvalidParameter`] with
    /// [`Field::Period`] (level 0). `p0`, `p1` or `debt` NaN/±∞, or `p(β)`
    /// overflowing: [`Error::NonFinite`]`(`[`Quantity::ControllerState`]`)`.
    pub fn plan(&self, debt: T, p0: T, p1: T, h: T) -> Result<Flow<T>, Error> {
        let zero = T::zero();
        let one = T::one();
        if !(h.is_finite() && h > zero) {
            return Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Period,
            });
        }
        if !(p0.is_finite() && p1.is_finite() && debt.is_finite()) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        // The entry ℓ = E − D: a tank that owes plans as one below E^min by
        // its debt (step 3).
        let e = if debt > zero {
            self.energy - debt
        } else {
            self.energy
        };
        let e_min = self.params.e_min;
        let e_max = self.params.e_max;

        // 1. Nominal clutch.
        let beta_n = self.clutch(e);
        let mut beta = beta_n;
        let mut power = p0 + beta_n * p1;
        // Lower bound on the rate (None: unconstrained).
        let mut floor = None;
        if e > e_min {
            // 2. A full step would cross E_min: land on it.
            if e + h * power < e_min {
                let target = (e_min - e) / h;
                if p1 < zero {
                    beta = clamp((target - p0) / p1, zero, beta_n);
                    power = p0 + beta * p1;
                }
                floor = Some(target);
            }
        } else {
            // 3. At or below E_min: no payout. With the switch (δ = 0), if
            //    this period's inflow p0 lifts the tank above E_min, the
            //    excess may be spent: the tank lands on E_min instead of
            //    switching between β = 0 and a full payout every other
            //    period (the sampled sliding regime; E_min itself stays a
            //    reserve the plan never spends). A ramp is continuous at
            //    E_min (β = 0 there) and does not chatter.
            let target = (e_min - e) / h;
            if self.params.ramp == zero && p1 < zero && p0 > target {
                beta = clamp((target - p0) / p1, zero, one);
                power = p0 + beta * p1;
            }
            floor = Some(zero);
        }
        if !power.is_finite() {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }

        // 4. Valve.
        let (alpha, rate) = if power > zero && (e >= e_max || e + h * power > e_max) {
            let room = clamp((e_max - e) / h, zero, power);
            let alpha = one - room / power;
            if alpha >= one {
                (one, zero)
            } else {
                (clamp(alpha, zero, one), room)
            }
        } else {
            let rate = match floor {
                Some(f) if power < f => f,
                _ => power,
            };
            (zero, rate)
        };
        Ok(Flow {
            beta,
            alpha,
            power,
            rate,
        })
    }

    /// Applies a planned flow over the period `h` \[s\]: `E ← E + h Ė`, clamped
    /// into `[0, E^max]`, and into `[E^min, E^max]` if `E ≥ E^min` before the
    /// step (this only removes rounding for a flow from [`Tank::plan`] with
    /// the same `h`; for any other flow the clamp breaks the energy balance).
    ///
    /// Does nothing if `h` is not finite and positive or `flow.rate` is not
    /// finite, so the energy never becomes NaN.
    pub fn commit(&mut self, flow: &Flow<T>, h: T) {
        let zero = T::zero();
        if !(h.is_finite() && h > zero && flow.rate.is_finite()) {
            return;
        }
        let old = self.energy;
        let lo = if old >= self.params.e_min {
            self.params.e_min
        } else {
            zero
        };
        // A NaN cannot arise here (finite old, h, rate); clamp maps it to lo anyway.
        self.energy = clamp(old + h * flow.rate, lo, self.params.e_max);
    }

    /// Books a measured energy exchange (sampled-data passivity, module docs
    /// "Measured booking"): `E ← E − d` for the debit `d` \[J\] (negative: a
    /// credit), then the bounds: above `E^max` the valve discards the excess,
    /// below 0 the tank pays what it holds and the rest is unpaid:
    ///
    /// ```text
    /// E' = clamp(E − d, 0, E^max)
    /// discarded = max(E − d − E^max, 0),   unpaid = max(d − E, 0)     [J]
    /// E' + discarded − unpaid = E − d     (exactly, up to one rounding)
    /// ```
    ///
    /// # Errors
    ///
    /// `d` NaN or ±∞: [`Error::NonFinite`]`(`[`Quantity::ControllerState`]`)`,
    /// and the tank is unchanged.
    pub fn settle(&mut self, debit: T) -> Result<Settlement<T>, Error> {
        let zero = T::zero();
        if !debit.is_finite() {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let e = self.energy;
        let raw = e - debit;
        if !raw.is_finite() {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let e_max = self.params.e_max;
        let s = if raw > e_max {
            Settlement {
                discarded: raw - e_max,
                unpaid: zero,
            }
        } else if raw < zero {
            Settlement {
                discarded: zero,
                unpaid: debit - e,
            }
        } else {
            Settlement {
                discarded: zero,
                unpaid: zero,
            }
        };
        self.energy = clamp(raw, zero, e_max);
        Ok(s)
    }
}

#[cfg(test)]
mod tests;
