//! Fuzzes `phic::tank`: arbitrary (possibly invalid) parameters and arbitrary
//! sequences of `evaluate` / `plan` / `commit` / `set_energy` / `reset`, in f32
//! and f64, asserting the tank's promises (not only the absence of panics).
#![no_main]

use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;
use phic::error::{Field, Quantity, Site};
use phic::tank::{Flow, Tank, TankParams};
use phic::{Error, Real};

/// A scalar: raw bits (NaN, ±∞, subnormals, ...) or a decimal `m · 10^e`.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Val {
    Raw(f64),
    Dec(i16, i8),
    Zero,
}

impl Val {
    fn get(self) -> f64 {
        match self {
            Val::Raw(x) => x,
            Val::Dec(m, e) => f64::from(m) / 1000.0 * 10f64.powi(i32::from(e % 40)),
            Val::Zero => 0.0,
        }
    }
}

#[derive(Arbitrary, Debug)]
enum Op {
    /// Continuous-time evaluation at an arbitrary energy.
    Evaluate {
        e: Val,
        p0: Val,
        p1: Val,
    },
    /// `plan`, and `commit` of the planned flow if `commit`.
    Plan {
        p0: Val,
        p1: Val,
        h: Val,
        commit: bool,
    },
    /// `plan` of a tank that owes `debt` (checked, not committed).
    PlanOwing {
        debt: Val,
        p0: Val,
        p1: Val,
        h: Val,
    },
    /// `commit` of an arbitrary flow (misuse, but must keep 0 ≤ E ≤ E_max, no NaN).
    CommitRaw {
        rate: Val,
        h: Val,
    },
    /// `set_energy`, as a fraction of E_max or raw.
    SetEnergy {
        v: Val,
        fraction: bool,
    },
    Reset,
}

#[derive(Arbitrary, Debug)]
struct Input {
    /// Take `e_init`, `e_min`, `ramp` as fractions of `e_max` (mostly valid).
    relative: bool,
    e_init: Val,
    e_min: Val,
    e_max: Val,
    ramp: Val,
    ops: Vec<Op>,
}

trait F: Real + core::fmt::Debug {
    fn of(x: f64) -> Self;
    const EPS: Self;
    const MIN_POSITIVE: Self;
}
impl F for f32 {
    fn of(x: f64) -> Self {
        x as f32
    }
    const EPS: Self = f32::EPSILON;
    const MIN_POSITIVE: Self = f32::MIN_POSITIVE;
}
impl F for f64 {
    fn of(x: f64) -> Self {
        x
    }
    const EPS: Self = f64::EPSILON;
    const MIN_POSITIVE: Self = f64::MIN_POSITIVE;
}

fn fin<T: F>(x: T) -> bool {
    x.is_finite()
}

fn expected_params<T: F>(i: T, lo: T, hi: T, d: T) -> Result<(), Error> {
    let z = T::zero();
    let bad = |field| {
        Err(Error::InvalidParameter {
            site: Site::Part,
            field,
        })
    };
    if !(fin(hi) && hi > z) {
        return bad(Field::TankMax);
    }
    if !(fin(lo) && lo >= z && lo < hi) {
        return bad(Field::TankMin);
    }
    if !(fin(i) && i >= z && i <= hi) {
        return bad(Field::TankInit);
    }
    if !(fin(d) && d >= z && d <= hi - lo) {
        return bad(Field::ClutchWidth);
    }
    Ok(())
}

fn check_energy<T: F>(tank: &Tank<T>) {
    let e = tank.energy();
    assert!(fin(e), "energy {e:?}");
    assert!(e >= T::zero() && e <= tank.params().e_max(), "energy {e:?}");
}

fn run<T: F>(input: &Input) {
    let (mut i, mut lo, hi, mut d) = (
        input.e_init.get(),
        input.e_min.get(),
        input.e_max.get(),
        input.ramp.get(),
    );
    if input.relative {
        let frac = |x: f64| if x.is_finite() { x.abs().fract() } else { x };
        i = frac(i) * hi;
        lo = frac(lo) * hi;
        d = frac(d) * (hi - lo);
    }
    let (i, lo, hi, d) = (T::of(i), T::of(lo), T::of(hi), T::of(d));
    let params = TankParams::new(i, lo, hi, d);
    assert_eq!(params.map(|_| ()), expected_params(i, lo, hi, d));
    let Ok(params) = params else { return };
    let (zero, one) = (T::zero(), T::one());
    let (e_min, e_max) = (params.e_min(), params.e_max());
    let mut tank = Tank::new(params);
    assert_eq!(tank.energy(), i);

    for op in &input.ops {
        check_energy(&tank);
        let e = tank.energy();
        match *op {
            Op::Evaluate { e: ee, p0, p1 } => {
                let (ee, p0, p1) = (T::of(ee.get()), T::of(p0.get()), T::of(p1.get()));
                let f = tank.evaluate(ee, p0, p1);
                assert_eq!(tank.energy(), e, "evaluate mutated");
                // On the δ = 0 switch with p1 < 0: the Filippov clutch
                // β = clamp(−p0/p1, 0, 1), sliding (Ė = 0) when in [0, 1].
                if ee == e_min && params.ramp() == zero && p1 < zero {
                    let beta_eq = -p0 / p1;
                    if beta_eq >= zero && beta_eq <= one {
                        assert!(f.beta.to_bits_eq(beta_eq), "{f:?} vs β_eq = {beta_eq:?}");
                        assert_eq!((f.alpha, f.rate), (zero, zero), "{f:?}");
                    } else {
                        let b = if beta_eq > one { one } else { zero };
                        assert!(f.beta.to_bits_eq(b), "{f:?} vs β = {b:?}");
                    }
                    continue;
                }
                let b = tank.clutch(ee);
                assert!(b >= zero && b <= one, "clutch {b:?}");
                assert!(f.beta.to_bits_eq(b), "{f:?} vs β = {b:?}");
                if ee > e_min {
                    // β = 1 beyond the ramp
                    if ee >= e_min + params.ramp() {
                        assert_eq!(f.beta, one);
                    }
                } else {
                    // E ≤ E_min, −∞ and NaN: clutch open
                    assert_eq!(f.beta, zero);
                }
                if fin(p0) && fin(p1) {
                    let p = p0 + f.beta * p1;
                    assert!(f.power.to_bits_eq(p), "{f:?} vs p = {p:?}");
                    let open = ee >= e_max && p > zero;
                    assert_eq!(f.alpha, if open { one } else { zero });
                    if fin(p) {
                        assert_eq!(f.rate, (one - f.alpha) * p);
                    }
                }
            }
            Op::Plan { p0, p1, h, commit } => {
                let (p0, p1, h) = (T::of(p0.get()), T::of(p1.get()), T::of(h.get()));
                let r = tank.plan(zero, p0, p1, h);
                assert_eq!(tank.energy(), e, "plan mutated");
                if !(fin(h) && h > zero) {
                    assert_eq!(
                        r,
                        Err(Error::InvalidParameter {
                            site: Site::Controller,
                            field: Field::Period
                        })
                    );
                    continue;
                }
                if !(fin(p0) && fin(p1)) {
                    assert_eq!(r, Err(Error::NonFinite(Quantity::ControllerState)));
                    continue;
                }
                let f = match r {
                    Ok(f) => f,
                    Err(err) => {
                        assert_eq!(err, Error::NonFinite(Quantity::ControllerState));
                        // only an overflow of p(β) may fail
                        assert!(!fin(p0 + tank.clutch(e) * p1) || !fin(p0 + p1) || !fin(p0 - p1));
                        continue;
                    }
                };
                check_plan(&tank, &f, p0, p1, h);
                // raw explicit Euler without the clamps of commit
                let raw = e + h * f.rate;
                let tau = T::of(4.0) * T::EPS * (e_max + h * T::MIN_POSITIVE);
                assert!(raw <= e_max + tau, "raw {raw:?}");
                if e >= e_min {
                    assert!(raw >= e_min - tau, "raw {raw:?}");
                }
                if commit {
                    tank.commit(&f, h);
                    check_energy(&tank);
                    let e1 = tank.energy();
                    if f.alpha == one {
                        assert!(e1 <= e, "rose with α = 1: {e:?} -> {e1:?}");
                    }
                    if e >= e_min {
                        assert!(e1 >= e_min, "paid out below E_min: {e:?} -> {e1:?}");
                    } else {
                        assert!(e1 >= e, "paid out below E_min: {e:?} -> {e1:?}");
                    }
                    let tol =
                        (e_max + h * (p0.abs() + p1.abs() + T::MIN_POSITIVE)) * T::of(8.0) * T::EPS;
                    if f.beta < tank.clutch(e) && p0 >= zero {
                        assert!(e1 - e_min <= tol, "scaled but missed E_min: {e1:?}");
                    }
                    if f.alpha > zero && f.alpha < one {
                        assert!(e_max - e1 <= tol, "valve but missed E_max: {e1:?}");
                    }
                }
            }
            Op::PlanOwing { debt, p0, p1, h } => {
                // A tank that owes plans from its entry ℓ = E − D: it pays
                // out (β > 0) only from the inflow beyond the debt and
                // E^min, and never below its energy while ℓ ≤ E^min.
                let (d, p0, p1, h) = (
                    T::of(debt.get()),
                    T::of(p0.get()),
                    T::of(p1.get()),
                    T::of(h.get()),
                );
                let r = tank.plan(d, p0, p1, h);
                assert_eq!(tank.energy(), e, "plan mutated");
                if !(fin(h) && h > zero) {
                    continue;
                }
                if !(fin(p0) && fin(p1) && fin(d)) {
                    assert_eq!(r, Err(Error::NonFinite(Quantity::ControllerState)));
                    continue;
                }
                let Ok(f) = r else { continue };
                assert!(f.beta >= zero && f.beta <= one, "β {:?}", f.beta);
                let owed = if d > zero { d } else { zero };
                let entry = e - owed;
                if !(fin(entry) && fin(h * f.power)) {
                    continue;
                }
                let tol = (e_max + owed + h * (p0.abs() + p1.abs()) + T::MIN_POSITIVE)
                    * T::of(8.0)
                    * T::EPS;
                // (`p0 < 0`, impossible for an SPD damping, may drain it
                // anyway: `plan` then only limits the rate.)
                if owed > zero && f.beta > zero && p0 >= zero {
                    assert!(
                        entry + h * f.power >= e_min - tol,
                        "owes {owed:?}, pays out: E {e:?}, h p {:?}",
                        h * f.power
                    );
                }
                if entry <= e_min && p0 >= zero {
                    assert!(
                        f.rate >= zero,
                        "owes {owed:?}, paid out below E: {:?}",
                        f.rate
                    );
                }
            }
            Op::CommitRaw { rate, h } => {
                let (rate, h) = (T::of(rate.get()), T::of(h.get()));
                let flow = Flow {
                    beta: zero,
                    alpha: zero,
                    power: rate,
                    rate,
                };
                tank.commit(&flow, h);
                check_energy(&tank);
                if !(fin(h) && h > zero && fin(rate)) {
                    assert_eq!(tank.energy(), e, "commit with bad h/rate changed E");
                }
            }
            Op::SetEnergy { v, fraction } => {
                let v = if fraction {
                    T::of(v.get()) * e_max
                } else {
                    T::of(v.get())
                };
                let r = tank.set_energy(v);
                if !fin(v) {
                    assert_eq!(r, Err(Error::NonFinite(Quantity::ControllerState)));
                    assert_eq!(tank.energy(), e);
                } else if v < zero || v > e_max {
                    assert_eq!(
                        r,
                        Err(Error::InvalidParameter {
                            site: Site::Part,
                            field: Field::TankInit
                        })
                    );
                    assert_eq!(tank.energy(), e);
                } else {
                    assert_eq!(r, Ok(()));
                    assert_eq!(tank.energy(), v);
                }
            }
            Op::Reset => {
                tank.reset();
                assert_eq!(tank.energy(), i);
            }
        }
    }
    check_energy(&tank);
}

/// The promises of `plan` that hold before `commit`.
fn check_plan<T: F>(tank: &Tank<T>, f: &Flow<T>, p0: T, p1: T, h: T) {
    let (zero, one) = (T::zero(), T::one());
    let e = tank.energy();
    let e_min = tank.params().e_min();
    for v in [f.beta, f.alpha, f.power, f.rate] {
        assert!(fin(v), "{f:?}");
    }
    assert!(f.beta >= zero && f.beta <= one, "{f:?}");
    assert!(f.alpha >= zero && f.alpha <= one, "{f:?}");
    let beta_n = tank.clutch(e);
    assert_eq!(f.power, p0 + f.beta * p1);
    // At or below E_min with the switch clutch the plan spends only this
    // period's inflow above E_min (it lands on E_min, the sliding clutch);
    // otherwise β = 0 there.
    let slides = e <= e_min && tank.params().ramp() == zero && p1 < zero && p0 > (e_min - e) / h;
    if !slides {
        assert!(f.beta <= beta_n, "{f:?}");
    }
    let crosses = e > e_min && e + h * (p0 + beta_n * p1) < e_min;
    if !crosses && !slides {
        assert_eq!(f.beta, beta_n, "β changed without crossing: {f:?}");
    }
    if e <= e_min && !slides {
        assert_eq!(f.beta, zero);
    }
    if f.alpha == one {
        assert_eq!(f.rate, zero);
    }
    let scale = (p0.abs() + p1.abs() + f.power.abs()) * T::of(8.0) * T::EPS;
    if f.alpha > zero {
        assert!(f.power > zero, "{f:?}");
        let err = (f.rate - (one - f.alpha) * f.power).abs();
        assert!(err <= scale + f.power * T::of(4.0) * T::EPS, "{f:?}");
    } else {
        assert!(f.rate >= f.power, "{f:?}");
        if f.rate > f.power + scale {
            assert!(p0 < zero, "withheld with p0 ≥ 0: {f:?}");
        }
    }
}

/// Bitwise-or-both-NaN equality.
trait BitsEq {
    fn to_bits_eq(self, other: Self) -> bool;
}
impl<T: F> BitsEq for T {
    fn to_bits_eq(self, other: Self) -> bool {
        #[allow(clippy::eq_op)]
        let both_nan = self != self && other != other;
        self == other || both_nan
    }
}

fuzz_target!(|input: Input| {
    run::<f32>(&input);
    run::<f64>(&input);
});
