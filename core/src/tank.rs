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
//! 3. **Below the threshold.** If `E_k ≤ E_min`, then `β = 0`, so
//!    `p = p0 ≥ 0` and the tank only fills; the tank never pays out there:
//!    `Ė = max(p0, 0)`.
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

/// Validated tank parameters: `0 ≤ E_min < E_max`, `0 ≤ E_init ≤ E_max`,
/// `0 ≤ δ ≤ E_max − E_min`, all finite (energies in J).
///
/// The parameters do not know which level (or the global tank) they belong
/// to: the controller does, and names it in its errors.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TankParams<T> {
    e_init: T,
    e_min: T,
    e_max: T,
    ramp: T,
}

impl<T: Real> TankParams<T> {
    /// Validates the parameters of a tank.
    ///
    /// - `e_init` `E^init` \[J\]: initial energy, `0 ≤ E^init ≤ E^max`, else
    ///   [`Field::TankInit`];
    /// - `e_min` `E^min` \[J\]: clutch threshold of (15), `0 ≤ E^min < E^max`,
    ///   else [`Field::TankMin`];
    /// - `e_max` `E^max` \[J\]: valve limit of (21), finite and `> 0`, else
    ///   [`Field::TankMax`];
    /// - `ramp` `δ` \[J\]: width of the smooth clutch,
    ///   `0 ≤ δ ≤ E^max − E^min`, else [`Field::ClutchWidth`]. The clutch
    ///   reaches `β = 1` at `E^min + δ`; a wider ramp would keep `β < 1` even
    ///   with a full tank, so the level could never track the higher levels
    ///   fully (with `δ = 5 J` on the planar tanks of 0.01–0.5 J, `β` stays
    ///   below 4·10⁻⁴: levels 4 and 5 are switched off and the arm drifts into
    ///   an algorithmic singularity).
    ///
    /// Checked in the order `E^max`, `E^min`, `E^init`, `δ`; NaN and ±∞ fail
    /// the check of their own field. Errors are
    /// [`Error::InvalidParameter`] with [`Site::Part`]: the controller (or
    /// [`Error::at`]) names the level or the global tank.
    pub fn new(e_init: T, e_min: T, e_max: T, ramp: T) -> Result<Self, Error> {
        let zero = T::zero();
        let bad = |field| {
            Err(Error::InvalidParameter {
                site: Site::Part,
                field,
            })
        };
        if !(e_max.is_finite() && e_max > zero) {
            return bad(Field::TankMax);
        }
        if !(e_min.is_finite() && e_min >= zero && e_min < e_max) {
            return bad(Field::TankMin);
        }
        if !(e_init.is_finite() && e_init >= zero && e_init <= e_max) {
            return bad(Field::TankInit);
        }
        if !(ramp.is_finite() && ramp >= zero && ramp <= e_max - e_min) {
            return bad(Field::ClutchWidth);
        }
        Ok(Self {
            e_init,
            e_min,
            e_max,
            ramp,
        })
    }

    /// Initial energy `E^init` \[J\].
    pub fn e_init(&self) -> T {
        self.e_init
    }

    /// Clutch threshold `E^min` \[J\] of (15).
    pub fn e_min(&self) -> T {
        self.e_min
    }

    /// Valve limit `E^max` \[J\] of (21).
    pub fn e_max(&self) -> T {
        self.e_max
    }

    /// Width `δ` \[J\] of the smooth clutch ramp (0: the paper's switch).
    pub fn ramp(&self) -> T {
        self.ramp
    }
}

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

    /// Discrete-time law over one control period `h` \[s\] from the stored
    /// energy (module docs, steps 1–4): nominal clutch, scaled down when a
    /// full step would cross `E^min`, no payout at or below `E^min`, valve
    /// opened so that the tank lands on `E^max`.
    ///
    /// Does not change the tank; apply the result with [`Tank::commit`] and
    /// the same `h`.
    ///
    /// # Errors
    ///
    /// `h` NaN, ±∞ or `≤ 0`: [`Error::InvalidParameter`] with
    /// [`Field::Period`] (level 0). `p0` or `p1` NaN/±∞, or `p(β)`
    /// overflowing: [`Error::NonFinite`]`(`[`Quantity::ControllerState`]`)`.
    pub fn plan(&self, p0: T, p1: T, h: T) -> Result<Flow<T>, Error> {
        let zero = T::zero();
        let one = T::one();
        if !(h.is_finite() && h > zero) {
            return Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Period,
            });
        }
        if !(p0.is_finite() && p1.is_finite()) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let e = self.energy;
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
            // 3. At or below E_min: beta_n = 0, no payout.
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
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use core::fmt::Debug;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestCaseError, TestRunner};

    fn c<T: Real>(x: f64) -> T {
        nalgebra::convert(x)
    }

    fn eps<T: Real>() -> T {
        T::default_epsilon()
    }

    fn params<T: Real>(
        e_init: f64,
        e_min: f64,
        e_max: f64,
        ramp: f64,
    ) -> Result<TankParams<T>, Error> {
        TankParams::new(c(e_init), c(e_min), c(e_max), c(ramp))
    }

    fn invalid(field: Field) -> Result<(), Error> {
        Err(Error::InvalidParameter {
            site: Site::Part,
            field,
        })
    }

    fn validation<T: Real + Debug>() {
        let ok = |r: Result<TankParams<T>, Error>| r.map(|_| ());
        assert_eq!(ok(params::<T>(1.0, 0.5, 2.0, 0.1)), Ok(()));
        assert_eq!(ok(params::<T>(0.0, 0.0, 2.0, 0.0)), Ok(()));
        assert_eq!(ok(params::<T>(2.0, 0.5, 2.0, 1.5)), Ok(()));
        // E_min > E_max, E_min = E_max, E_min < 0.
        assert_eq!(ok(params::<T>(1.0, 3.0, 2.0, 0.0)), invalid(Field::TankMin));
        assert_eq!(ok(params::<T>(1.0, 2.0, 2.0, 0.0)), invalid(Field::TankMin));
        assert_eq!(
            ok(params::<T>(1.0, -0.1, 2.0, 0.0)),
            invalid(Field::TankMin)
        );
        // E_max ≤ 0.
        assert_eq!(ok(params::<T>(0.0, 0.0, 0.0, 0.0)), invalid(Field::TankMax));
        assert_eq!(
            ok(params::<T>(0.0, 0.0, -1.0, 0.0)),
            invalid(Field::TankMax)
        );
        // E_init > E_max, E_init < 0.
        assert_eq!(
            ok(params::<T>(2.5, 0.5, 2.0, 0.0)),
            invalid(Field::TankInit)
        );
        assert_eq!(
            ok(params::<T>(-0.5, 0.5, 2.0, 0.0)),
            invalid(Field::TankInit)
        );
        // δ < 0.
        assert_eq!(
            ok(params::<T>(1.0, 0.5, 2.0, -0.1)),
            invalid(Field::ClutchWidth)
        );
        // δ > E_max − E_min: β could never reach 1 (issue: clutch ramp 5 J on
        // the planar tanks switched levels 4 and 5 off).
        assert_eq!(
            ok(params::<T>(1.0, 0.5, 2.0, 1.5 + 1e-3)),
            invalid(Field::ClutchWidth)
        );
        assert_eq!(
            ok(params::<T>(0.063, 0.006, 0.063, 5.0)),
            invalid(Field::ClutchWidth)
        );
        // Non-finite anywhere.
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                ok(params::<T>(bad, 0.5, 2.0, 0.1)),
                invalid(Field::TankInit)
            );
            assert_eq!(ok(params::<T>(1.0, bad, 2.0, 0.1)), invalid(Field::TankMin));
            assert_eq!(ok(params::<T>(1.0, 0.5, bad, 0.1)), invalid(Field::TankMax));
            assert_eq!(
                ok(params::<T>(1.0, 0.5, 2.0, bad)),
                invalid(Field::ClutchWidth)
            );
        }
        let p = params::<T>(1.0, 0.5, 2.0, 0.25).unwrap();
        assert_eq!(p.e_init(), c(1.0));
        assert_eq!(p.e_min(), c(0.5));
        assert_eq!(p.e_max(), c(2.0));
        assert_eq!(p.ramp(), c(0.25));
    }

    fn period_and_inputs<T: Real + Debug>() {
        let tank = Tank::new(params::<T>(1.0, 0.5, 2.0, 0.0).unwrap());
        let period = Err(Error::InvalidParameter {
            site: Site::Controller,
            field: Field::Period,
        });
        for h in [0.0, -1e-3, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(tank.plan(c(1.0), c(1.0), c(h)), period, "h = {h}");
        }
        let nonfinite = Err(Error::NonFinite(Quantity::ControllerState));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(tank.plan(c(bad), c(1.0), c(1e-3)), nonfinite);
            assert_eq!(tank.plan(c(1.0), c(bad), c(1e-3)), nonfinite);
        }
        // Overflow of p(β) = p0 + β p1.
        let big: T = T::max_value().unwrap();
        assert_eq!(tank.plan(big, big, c(1e-3)), nonfinite);
        // Nothing changed.
        assert_eq!(tank.energy(), c(1.0));
    }

    fn energy_access<T: Real + Debug>() {
        let mut tank = Tank::new(params::<T>(1.0, 0.5, 2.0, 0.0).unwrap());
        assert_eq!(tank.energy(), c(1.0));
        assert_eq!(tank.set_energy(c(2.0)), Ok(()));
        assert_eq!(tank.energy(), c(2.0));
        assert_eq!(tank.set_energy(c(0.0)), Ok(()));
        let range = Err(Error::InvalidParameter {
            site: Site::Part,
            field: Field::TankInit,
        });
        assert_eq!(tank.set_energy(c(2.0001)), range);
        assert_eq!(tank.set_energy(c(-1e-9)), range);
        let nonfinite = Err(Error::NonFinite(Quantity::ControllerState));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(tank.set_energy(c(bad)), nonfinite);
        }
        assert_eq!(tank.energy(), c(0.0));
        tank.reset();
        assert_eq!(tank.energy(), c(1.0));
        assert_eq!(tank.params().e_max(), c(2.0));
        // commit ignores bad periods and rates.
        let flow = Flow {
            beta: c(1.0),
            alpha: c(0.0),
            power: c(1.0),
            rate: c(1.0),
        };
        for h in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            tank.commit(&flow, c(h));
            assert_eq!(tank.energy(), c(1.0));
        }
        tank.commit(
            &Flow {
                rate: c(f64::NAN),
                ..flow
            },
            c(1e-3),
        );
        assert_eq!(tank.energy(), c(1.0));
    }

    fn clutch_switch<T: Real + Debug>() {
        // δ = 0 is the paper's switch (15) exactly.
        let tank = Tank::new(params::<T>(1.0, 0.5, 2.0, 0.0).unwrap());
        let e_min: T = c(0.5);
        assert_eq!(tank.clutch(e_min), T::zero());
        assert_eq!(tank.clutch(c(0.0)), T::zero());
        assert_eq!(tank.clutch(c(0.25)), T::zero());
        assert_eq!(tank.clutch(c(f64::NAN)), T::zero());
        // the next representable energy above E_min already has β = 1
        let above = e_min + e_min * eps::<T>();
        assert!(above > e_min);
        assert_eq!(tank.clutch(above), T::one());
        assert_eq!(tank.clutch(c(2.0)), T::one());
        for k in 0..=1000 {
            let e: T = c(2.0 * k as f64 / 1000.0);
            let paper = if e <= e_min { T::zero() } else { T::one() };
            assert_eq!(tank.clutch(e), paper);
        }
    }

    fn clutch_smooth<T: Real + Debug>() {
        for (e_min, ramp) in [(0.5, 0.25), (0.0, 1.0), (1.0, 1e-3), (0.1, 1.9)] {
            let tank = Tank::new(params::<T>(0.0, e_min, 2.0, ramp).unwrap());
            let e_min_t: T = c(e_min);
            let ramp_t: T = c(ramp);
            assert_eq!(tank.clutch(e_min_t), T::zero());
            assert_eq!(tank.clutch(e_min_t + ramp_t), T::one());
            assert_eq!(tank.clutch(e_min_t + ramp_t + ramp_t), T::one());
            // Dense sampling of [E_min − δ, E_min + 2δ]: continuity with the
            // Lipschitz constant 3/(2δ), monotonicity, range.
            let n = 20_000;
            let lip = 1.5 / ramp;
            let tol = c::<T>(8.0) * eps::<T>();
            let mut prev_e: T = c(e_min - ramp);
            let mut prev_b = tank.clutch(prev_e);
            for k in 1..=n {
                let e: T = c(e_min - ramp + 3.0 * ramp * k as f64 / n as f64);
                let b = tank.clutch(e);
                assert!(b >= T::zero() && b <= T::one());
                assert!(b + tol >= prev_b, "not monotone at {e:?}");
                assert!(
                    (b - prev_b).abs() <= c::<T>(lip) * (e - prev_e) + tol,
                    "jump at {e:?}"
                );
                // C¹: slope is 0 at both ends, so β is small near them.
                prev_e = e;
                prev_b = b;
            }
            // Derivative vanishes at both ends: β(E_min + η) = O(η²).
            let eta = ramp * 1e-3;
            let b = tank.clutch(c(e_min + eta));
            assert!(b <= c(4e-6), "{b:?}");
            let b = tank.clutch(c(e_min + ramp - eta));
            assert!(T::one() - b <= c(4e-6), "{b:?}");
        }
    }

    /// Magnitudes from 1e-30 to 1e30, both signs, and zero.
    fn mag() -> impl Strategy<Value = f64> {
        prop_oneof![
            1 => Just(0.0),
            3 => -10.0f64..10.0,
            4 => (-1.0f64..1.0, -30i32..30).prop_map(|(m, e)| m * 10f64.powi(e)),
        ]
    }

    fn period() -> impl Strategy<Value = f64> {
        prop_oneof![
            3 => 1e-4f64..1e-2,
            1 => (0.1f64..1.0, -30i32..6).prop_map(|(m, e)| m * 10f64.powi(e)),
        ]
    }

    /// (e_init, e_min, e_max, ramp) with 0 ≤ e_min < e_max mostly valid.
    fn tank_params() -> impl Strategy<Value = (f64, f64, f64, f64)> {
        (
            prop_oneof![3 => 0.1f64..10.0, 1 => (0.1f64..1.0, -20i32..20).prop_map(|(m, e)| m * 10f64.powi(e))],
            prop_oneof![1 => Just(0.0), 3 => 0.0f64..1.0],
            prop_oneof![1 => Just(0.0), 1 => Just(1.0), 3 => 0.0f64..1.0],
            prop_oneof![1 => Just(0.0), 2 => 0.0f64..1.2],
        )
            .prop_map(|(e_max, fmin, finit, framp)| {
                (finit * e_max, fmin * e_max, e_max, framp * (e_max - fmin * e_max))
            })
    }

    fn evaluate_law<T: Real + Debug>() {
        let mut runner = TestRunner::new(Config::with_cases(2000));
        runner
            .run(&(tank_params(), mag(), mag(), mag()), |(pp, fe, p0, p1)| {
                let Ok(p) = params::<T>(pp.0, pp.1, pp.2, pp.3) else {
                    return Ok(());
                };
                let tank = Tank::new(p);
                // energies in and around [0, E_max], including the thresholds
                let e: T = match (fe.abs() * 7.0) as u32 % 4 {
                    0 => p.e_max(),
                    1 => p.e_min(),
                    _ => c::<T>(fe.abs().fract() * 1.2) * p.e_max(),
                };
                let (p0, p1): (T, T) = (c(p0), c(p1));
                let f = tank.evaluate(e, p0, p1);
                prop_assert_eq!(f.power, p0 + f.beta * p1);
                prop_assert!(f.alpha == T::zero() || f.alpha == T::one());
                // On the δ = 0 switch with p1 < 0: the Filippov clutch.
                let on_switch = e == p.e_min() && p.ramp() == T::zero() && p1 < T::zero();
                if on_switch {
                    let beta_eq = -p0 / p1;
                    if beta_eq >= T::zero() && beta_eq <= T::one() {
                        prop_assert_eq!(f.beta, beta_eq);
                        prop_assert_eq!((f.alpha, f.rate), (T::zero(), T::zero()));
                        return Ok(());
                    }
                    prop_assert_eq!(f.beta, clamp(beta_eq, T::zero(), T::one()));
                } else {
                    prop_assert_eq!(f.beta, tank.clutch(e));
                }
                let open = e >= p.e_max() && f.power > T::zero();
                prop_assert_eq!(f.alpha == T::one(), open);
                prop_assert_eq!(f.rate, (T::one() - f.alpha) * f.power);
                if e < p.e_min() || (e == p.e_min() && !on_switch) {
                    prop_assert_eq!(f.beta, T::zero());
                    prop_assert_eq!(f.power, p0);
                }
                Ok(())
            })
            .unwrap();
    }

    /// One `plan` + `commit` step, checking every promise of the module docs.
    fn check_step<T: Real + Debug>(
        tank: &mut Tank<T>,
        p0: T,
        p1: T,
        h: T,
    ) -> Result<(), TestCaseError> {
        let zero = T::zero();
        let one = T::one();
        let (e_min, e_max) = (tank.params().e_min(), tank.params().e_max());
        let e = tank.energy();
        let f = match tank.plan(p0, p1, h) {
            Ok(f) => f,
            Err(err) => {
                // only an overflow of p(β) may fail for finite inputs
                prop_assert_eq!(err, Error::NonFinite(Quantity::ControllerState));
                prop_assert!(
                    !(p0 + tank.clutch(e) * p1).is_finite()
                        || !(p0 + p1).is_finite()
                        || !p0.is_finite()
                );
                prop_assert_eq!(tank.energy(), e);
                return Ok(());
            }
        };
        for v in [f.beta, f.alpha, f.power, f.rate] {
            prop_assert!(v.is_finite(), "{:?}", f);
        }
        prop_assert!(f.beta >= zero && f.beta <= one);
        prop_assert!(f.alpha >= zero && f.alpha <= one);
        let beta_n = tank.clutch(e);
        prop_assert!(f.beta <= beta_n);
        prop_assert_eq!(f.power, p0 + f.beta * p1);
        // β = β_n unless the nominal step would cross E_min
        let crosses = e > e_min && e + h * (p0 + beta_n * p1) < e_min;
        if !crosses {
            prop_assert_eq!(f.beta, beta_n);
        }
        if e <= e_min {
            prop_assert_eq!(f.beta, zero);
        }
        // rate = (1 − α) p up to rounding, except where the tank withholds
        let scale = (p0.abs() + p1.abs() + f.power.abs()) * c(8.0) * eps::<T>();
        if f.alpha > zero {
            prop_assert!(f.power > zero);
            prop_assert!(
                (f.rate - (one - f.alpha) * f.power).abs()
                    <= scale + f.power * c::<T>(4.0) * eps::<T>()
            );
        } else {
            prop_assert!(f.rate >= f.power);
            if f.rate > f.power + scale {
                // only p0 < 0 (impossible for SPD D) makes the tank withhold
                prop_assert!(p0 < zero, "{:?}", f);
            }
        }
        // raw explicit Euler without the clamps of commit
        let raw = e + h * f.rate;
        let lambda: T = if core::mem::size_of::<T>() == 4 {
            c(f64::from(f32::MIN_POSITIVE))
        } else {
            c(f64::MIN_POSITIVE)
        };
        let tau = c::<T>(4.0) * eps::<T>() * (e_max + h * lambda);
        prop_assert!(raw <= e_max + tau, "{:?}", raw);
        if e >= e_min {
            prop_assert!(raw >= e_min - tau, "{:?}", raw);
        }
        let fcopy = f;
        tank.commit(&f, h);
        prop_assert_eq!(f, fcopy);
        let e1 = tank.energy();
        prop_assert!(e1.is_finite());
        prop_assert!(e1 >= zero && e1 <= e_max, "{:?} -> {:?}", e, e1);
        if f.alpha == one {
            prop_assert!(e1 <= e, "rose with α = 1");
        }
        if e >= e_min {
            prop_assert!(e1 >= e_min, "paid out below E_min: {:?} -> {:?}", e, e1);
        } else {
            prop_assert!(e1 >= e, "paid out below E_min: {:?} -> {:?}", e, e1);
        }
        // landings: exactly on the thresholds up to rounding
        let tol = (e_max + h * (p0.abs() + p1.abs() + lambda)) * c(8.0) * eps::<T>();
        if f.beta < beta_n && p0 >= zero {
            prop_assert!(e1 - e_min <= tol, "scaled but missed E_min: {:?}", e1);
        }
        if f.alpha > zero && f.alpha < one {
            prop_assert!(e_max - e1 <= tol, "valve but missed E_max: {:?}", e1);
        }
        Ok(())
    }

    fn invariants<T: Real + Debug>() {
        let mut runner = TestRunner::new(Config::with_cases(1000));
        let steps = prop::collection::vec((mag(), mag(), period()), 1..120);
        runner
            .run(
                &(tank_params(), 0.0f64..1.0, steps),
                |(pp, start, steps)| {
                    let Ok(p) = params::<T>(pp.0, pp.1, pp.2, pp.3) else {
                        return Ok(());
                    };
                    let mut tank = Tank::new(p);
                    let _ = tank.set_energy(c::<T>(start) * p.e_max());
                    for (p0, p1, h) in steps {
                        check_step(&mut tank, c(p0), c(p1), c(h))?;
                    }
                    Ok(())
                },
            )
            .unwrap();
    }

    /// SPD damping (p0 ≥ 0) with the power-ful coupling of a realistic level:
    /// the tank drains to E_min, never below, then fills again.
    fn drain_and_fill<T: Real + Debug>() {
        let mut tank = Tank::new(params::<T>(1.0, 0.2, 2.0, 0.0).unwrap());
        let h: T = c(1e-3);
        // payout 10 W: after ~80 steps the tank reaches E_min; from then on it
        // alternates between filling by p0 at E_min (β = 0) and a scaled step
        // back onto E_min
        for _ in 0..1000 {
            let e = tank.energy();
            let f = tank.plan(c(0.5), c(-10.5), h).unwrap();
            tank.commit(&f, h);
            assert!(tank.energy() >= c(0.2));
            if f.beta > T::zero() && f.beta < T::one() {
                assert_eq!(tank.energy(), c(0.2), "scaled from {e:?}");
            }
        }
        assert!(tank.energy() <= c(0.2 + 0.5e-3 * 1.001));
        tank.set_energy(c(0.2)).unwrap();
        // at E_min: β = 0, only p0 = 0.5 W flows in
        let f = tank.plan(c(0.5), c(-10.5), h).unwrap();
        assert_eq!(f.beta, T::zero());
        assert_eq!(f.rate, c(0.5));
        // filling stops at E_max with the valve
        for _ in 0..10_000 {
            let f = tank.plan(c(1000.0), c(0.0), h).unwrap();
            tank.commit(&f, h);
        }
        assert_eq!(tank.energy(), c(2.0));
        let f = tank.plan(c(1000.0), c(0.0), h).unwrap();
        assert_eq!((f.alpha, f.rate), (T::one(), T::zero()));
    }

    /// The Filippov clutch on `E == E^min` (δ = 0), the switching functions
    /// and the thresholds; `plan` keeps the discrete-time law (β = 0 there).
    fn filippov_sliding<T: Real + Debug>() {
        let tank = Tank::new(params::<T>(0.5, 0.5, 2.0, 0.0).unwrap());
        let (zero, one) = (T::zero(), T::one());
        // Both fields point at the surface: p0 = 0.5 ≥ 0 below, p0 + p1 = −1.5 above.
        let f = tank.evaluate(c(0.5), c(0.5), c(-2.0));
        assert_eq!(f.beta, c(0.25));
        assert_eq!((f.alpha, f.rate), (zero, zero));
        assert!(f.power.abs() <= c::<T>(4.0) * eps::<T>());
        // β_eq = 0 (no own damping flow): sliding with the clutch open.
        let f = tank.evaluate(c(0.5), c(0.0), c(-2.0));
        assert_eq!((f.beta, f.rate), (zero, zero));
        // −p0/p1 > 1: β = 1 and the tank leaves the surface upwards.
        let f = tank.evaluate(c(0.5), c(0.5), c(-0.2));
        assert_eq!(f.beta, one);
        assert_eq!(f.rate, c::<T>(0.5) + c::<T>(-0.2));
        assert!(f.rate > zero);
        // p1 ≥ 0: β = 0 as in (15), the tank fills.
        let f = tank.evaluate(c(0.5), c(0.5), c(0.3));
        assert_eq!((f.beta, f.rate), (zero, c(0.5)));
        // Strictly below E_min: the paper's β = 0, whatever p1.
        let below = c::<T>(0.5) - c::<T>(0.5) * eps::<T>();
        let f = tank.evaluate(below, c(0.5), c(-2.0));
        assert_eq!((f.beta, f.rate), (zero, c(0.5)));
        // Just above: β = 1, the tank drains.
        let above = c::<T>(0.5) + c::<T>(0.5) * eps::<T>();
        let f = tank.evaluate(above, c(0.5), c(-2.0));
        assert_eq!((f.beta, f.rate), (one, c(-1.5)));
        // With a ramp there is no switch to slide on: β(E_min) = 0.
        let ramped = Tank::new(params::<T>(0.5, 0.5, 2.0, 0.1).unwrap());
        let f = ramped.evaluate(c(0.5), c(0.5), c(-2.0));
        assert_eq!((f.beta, f.rate), (zero, c(0.5)));
        // The discrete-time law is unchanged on the threshold.
        let f = tank.plan(c(0.5), c(-2.0), c(1e-3)).unwrap();
        assert_eq!((f.beta, f.rate), (zero, c(0.5)));

        // A crossing located and put onto the surface stays there exactly:
        // explicit Euler of (22) with the snap at the crossing.
        let mut e: T = c(0.6);
        let h: T = c(1e-3);
        let mut on_surface = 0;
        for _ in 0..1000 {
            let f = tank.evaluate(e, c(0.5), c(-2.0));
            let next = e + h * f.rate;
            e = if e > c(0.5) && next <= c(0.5) {
                tank.threshold(0).unwrap()
            } else {
                next
            };
            if e == c(0.5) {
                on_surface += 1;
            }
            assert!(e >= c(0.5), "crossed E_min: {e:?}");
        }
        assert!(on_surface > 900, "{on_surface}");

        // Switching functions and thresholds.
        let mut out = [zero; 4];
        let mut t = Tank::new(params::<T>(1.0, 0.5, 2.0, 0.0).unwrap());
        assert_eq!(t.switch_count(), 2);
        assert_eq!(t.switching(&mut out), 2);
        assert_eq!(&out[..2], &[c(0.5), c(-1.0)]);
        assert_eq!(t.switching(&mut out[..1]), 1);
        t = Tank::new(params::<T>(1.0, 0.5, 2.0, 0.25).unwrap());
        assert_eq!(t.switching(&mut out), 3);
        assert_eq!(&out[..3], &[c(0.5), c(-1.0), c(0.25)]);
        assert_eq!(t.threshold(0), Some(c(0.5)));
        assert_eq!(t.threshold(1), Some(c(2.0)));
        assert_eq!(t.threshold(2), None);
        assert_eq!(t.threshold(7), None);
    }

    /// `settle` books `E − d` exactly inside `[0, E^max]`, reports what the
    /// valve discarded and what the tank could not pay, and refuses
    /// non-finite debits without changing the tank.
    fn settle_books<T: Real + Debug>() {
        let mut tank = Tank::new(params::<T>(1.0, 0.2, 2.0, 0.0).unwrap());
        let s = tank.settle(c(0.25)).unwrap();
        assert_eq!(tank.energy(), c(0.75));
        assert_eq!(s, Settlement::default());
        // A credit beyond E_max: the valve discards the excess.
        let s = tank.settle(c(-1.5)).unwrap();
        assert_eq!(tank.energy(), c(2.0));
        assert_eq!(s.discarded, c(0.25));
        // A debit beyond what the tank holds: it pays all it has.
        let s = tank.settle(c(2.5)).unwrap();
        assert_eq!(tank.energy(), T::zero());
        assert_eq!(s.unpaid, c(0.5));
        // Below E_min the tank still pays (E_min is the clutch threshold,
        // not a floor of the measured booking).
        tank.set_energy(c(0.1)).unwrap();
        tank.settle(c(0.05)).unwrap();
        assert_eq!(tank.energy(), c(0.05));
        for bad in [c::<T>(f64::NAN), c(f64::INFINITY), c(f64::NEG_INFINITY)] {
            assert_eq!(
                tank.settle(bad),
                Err(Error::NonFinite(Quantity::ControllerState))
            );
            assert_eq!(tank.energy(), c(0.05));
        }
    }

    macro_rules! both {
        ($($f:ident),*) => {
            $(mod $f {
                #[test]
                fn f32() {
                    super::$f::<f32>()
                }
                #[test]
                fn f64() {
                    super::$f::<f64>()
                }
            })*
        };
    }

    both!(
        validation,
        period_and_inputs,
        energy_access,
        clutch_switch,
        clutch_smooth,
        evaluate_law,
        invariants,
        drain_and_fill,
        filippov_sliding,
        settle_books
    );
}
