//! Tests of the tank.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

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

fn params<T: Real>(e_init: f64, e_min: f64, e_max: f64, ramp: f64) -> Result<TankParams<T>, Error> {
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
        assert_eq!(tank.plan(c(0.0), c(1.0), c(1.0), c(h)), period, "h = {h}");
    }
    let nonfinite = Err(Error::NonFinite(Quantity::ControllerState));
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(tank.plan(c(0.0), c(bad), c(1.0), c(1e-3)), nonfinite);
        assert_eq!(tank.plan(c(0.0), c(1.0), c(bad), c(1e-3)), nonfinite);
    }
    // Overflow of p(β) = p0 + β p1.
    let big: T = T::max_value().unwrap();
    assert_eq!(tank.plan(c(0.0), big, big, c(1e-3)), nonfinite);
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
    let f = match tank.plan(c(0.0), p0, p1, h) {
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
    prop_assert_eq!(f.power, p0 + f.beta * p1);
    // At or below E_min the tank pays out only the excess of this period's
    // inflow over E_min (β ≤ the clutch at the predicted energy), so that it
    // lands on E_min; otherwise β = 0 there (15).
    let slides = e <= e_min && tank.params().ramp() == zero && p1 < zero && p0 > (e_min - e) / h;
    if slides {
        let landing = e + h * f.power;
        let tol = (e_max + h * (p0.abs() + p1.abs())) * c(8.0) * eps::<T>();
        prop_assert!(landing >= e_min - tol, "{:?} -> {:?}", e, landing);
    } else {
        prop_assert!(f.beta <= beta_n);
    }
    // β = β_n unless the nominal step would cross E_min
    let crosses = e > e_min && e + h * (p0 + beta_n * p1) < e_min;
    if !crosses && !slides {
        prop_assert_eq!(f.beta, beta_n);
    }
    if e <= e_min && !slides {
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
    // slides on E_min, spending exactly the inflow p0 (β = p0/|p1|, the
    // discrete Filippov clutch), instead of alternating between β = 0 and a
    // scaled step
    let beta_eq = 0.5 / 10.5;
    for k in 0..1000 {
        let e = tank.energy();
        let f = tank.plan(c(0.0), c(0.5), c(-10.5), h).unwrap();
        tank.commit(&f, h);
        assert!(tank.energy() >= c(0.2));
        if f.beta > T::zero() && f.beta < T::one() {
            assert_eq!(tank.energy(), c(0.2), "scaled from {e:?}");
        }
        if k > 100 {
            let b = f.beta.to_subset().unwrap_or(f64::NAN);
            assert!((b - beta_eq).abs() < 1e-4, "step {k}: β = {b}, not sliding");
        }
    }
    assert_eq!(tank.energy(), c(0.2));
    // at E_min: β = β_eq, the tank neither fills nor pays
    let f = tank.plan(c(0.0), c(0.5), c(-10.5), h).unwrap();
    assert!((f.beta.to_subset().unwrap_or(f64::NAN) - beta_eq).abs() < 1e-6);
    assert!(f.rate.abs() <= c::<T>(16.0) * eps::<T>());
    // below it, p0 refills the deficit first: β = 0 while h p0 cannot
    tank.set_energy(c(0.1)).unwrap();
    let f = tank.plan(c(0.0), c(0.5), c(-10.5), h).unwrap();
    assert_eq!((f.beta, f.rate), (T::zero(), c(0.5)));
    // filling stops at E_max with the valve
    for _ in 0..10_000 {
        let f = tank.plan(c(0.0), c(1000.0), c(0.0), h).unwrap();
        tank.commit(&f, h);
    }
    assert_eq!(tank.energy(), c(2.0));
    let f = tank.plan(c(0.0), c(1000.0), c(0.0), h).unwrap();
    assert_eq!((f.alpha, f.rate), (T::one(), T::zero()));
}

/// The Filippov clutch on `E == E^min` (δ = 0), the switching functions
/// and the thresholds; `plan` slides on it the same way.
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
    // The discrete-time law on the threshold is the same sliding clutch:
    // β = −p0/p1, no flow.
    let f = tank.plan(c(0.0), c(0.5), c(-2.0), c(1e-3)).unwrap();
    assert_eq!(f.beta, c(0.25));
    assert!(f.rate.abs() <= c::<T>(4.0) * eps::<T>());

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

/// A tank that owes `D` plans from its entry `E − D` (docs/tanks.md §9,
/// "A debt"): the inflow pays the debt back and refills to `E^min` before
/// the clutch closes on anything, as the continuous law evaluated at `E − D`.
fn plan_owing<T: Real + Debug>() {
    let mut tank = Tank::new(params::<T>(1.0, 0.2, 2.0, 0.0).unwrap());
    tank.set_energy(T::zero()).unwrap();
    let h: T = c(1e-3);
    let zero = T::zero();
    // Without a debt an empty tank spends this period's inflow beyond
    // E^min (h p0 = 0.5 J > 0.2 J): the sliding clutch of step 3.
    let f = tank.plan(zero, c(500.0), c(-1000.0), h).unwrap();
    assert!(f.beta > zero);
    // Owing 0.4 J, the inflow repays it first: 0.5 J < 0.4 + 0.2 J, no payout.
    let f = tank.plan(c(0.4), c(500.0), c(-1000.0), h).unwrap();
    assert_eq!((f.beta, f.rate), (zero, c(500.0)));
    // Owing 0.1 J: what is left beyond 0.1 + 0.2 J may be spent, and the
    // entry lands on E^min, `E − D + h p = E^min`.
    let f = tank.plan(c(0.1), c(500.0), c(-1000.0), h).unwrap();
    assert!(f.beta > zero && f.beta < T::one());
    let landed = h * f.power - c(0.1);
    assert!(
        (landed - c(0.2)).abs() <= c::<T>(64.0) * eps::<T>(),
        "{landed:?}"
    );
    // A negative debt counts as none; a non-finite one is refused.
    assert_eq!(
        tank.plan(c(-1.0), c(500.0), c(-1000.0), h),
        tank.plan(zero, c(500.0), c(-1000.0), h)
    );
    for bad in [c::<T>(f64::NAN), c(f64::INFINITY)] {
        assert_eq!(
            tank.plan(bad, c(500.0), c(-1000.0), h),
            Err(Error::NonFinite(Quantity::ControllerState))
        );
    }
    // A ramp is 0 at E^min and below: a tank in debt keeps β = 0.
    let mut ramped = Tank::new(params::<T>(1.0, 0.2, 2.0, 0.1).unwrap());
    ramped.set_energy(T::zero()).unwrap();
    let f = ramped.plan(c(0.1), c(500.0), c(-1000.0), h).unwrap();
    assert_eq!(f.beta, zero);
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
    settle_books,
    plan_owing
);
