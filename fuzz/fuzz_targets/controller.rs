//! Fuzzes `phic::controller` on the planar Table I set-up: arbitrary policies,
//! clutch ramps and periods, then arbitrary sequences of `step` (states with
//! NaN, ±∞ and huge values), reference changes, `set_state` and `reset`, in
//! f32 and f64, with each tank booking (`Accounting`: Euler, Port, Storage).
//! Asserts the loop's promises, not only the absence of panics: on `Ok` a
//! finite torque, tank energies in `[0, E^max]` (with the Euler tank never
//! below `E^min` once there), `β, α ∈ [0, 1]`; with the measured booking
//! (docs/tanks.md §9), between two consecutive successful steps with the same
//! references, the delivered energy `W_i` is paid by the storage: per local
//! tank level `S_i` (Storage) or `V_i + E_i + W_i` (Port) does not rise by
//! more than the reported unpaid debit (≥ 0, finite), net of its debt not at
//! all (the debt ≥ 0, only while the tank is empty), and the same for the
//! global tank (its debt too); on `Err` state and output unchanged.
//! With an arbitrary fade band (docs/singularities.md; on levels 2–4, and on
//! level 1 too for half the policies), arbitrary configurations carry
//! levels into algorithmic and kinematic singularities: a faded level
//! owns no motion and only dissipates, the reported unpaid transfers are
//! finite and non-negative, and the loop keeps all the promises above.
//! With an arbitrary joint-limit barrier (docs/joint_limits.md; invalid
//! parameters must be refused, valid ones accepted): its reported potential,
//! power and dissipation are finite, `V_b ≥ 0`, dissipation `≥ 0`,
//! `q̇ᵀ τ_b = −V̇_b − dissipation`, its reserve in `[0, E_b^max]`, and the
//! promises above still hold.
//! With an arbitrary momentum observer (`phic::observer`; invalid gains and
//! dead bands must be refused, valid ones accepted) set in the controller
//! (`Controller::set_observer`), `step` books its estimate: the estimate is
//! finite, it is 0 after a step that booked nothing, and the promises above
//! still hold.
#![no_main]

use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;
use nalgebra::SVector;
use phic::barrier::JointLimitBarrier;
use phic::controller::{Accounting, Diagnostics, TorqueLimits};
use phic::error::Field;
use phic::model::planar_arm;
use phic::observer::MomentumObserver;
use phic::paper::{self, Kind, PlanarController, PlanarModel, PlanarParams};
use phic::{Error, Real};

/// A scalar: raw bits, a decimal `m · 10^e`, or a small offset `k / 32`.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Val {
    Raw(f64),
    Dec(i16, i8),
    Small(i8),
    Zero,
}

impl Val {
    fn get(self) -> f64 {
        match self {
            Val::Raw(x) => x,
            Val::Dec(m, e) => f64::from(m) / 1000.0 * 10f64.powi(i32::from(e % 40)),
            Val::Small(k) => f64::from(k) / 32.0,
            Val::Zero => 0.0,
        }
    }
}

#[derive(Arbitrary, Debug)]
enum Op {
    /// One `step` (`step_with_external` with `ext`); `q` relative to the
    /// §6 start unless `absolute`.
    Step {
        q: [Val; 6],
        qd: [Val; 6],
        absolute: bool,
        repeat: u8,
        ext: Option<[Val; 6]>,
    },
    /// `set_reference` on level `level % 5 + 1` (first entries of `v`).
    Reference { level: u8, v: [Val; 2] },
    /// `set_state` from arbitrary values (NaN rejected, energies clamped to `E^max`, a negative entry a debt).
    SetState { v: Vec<Val> },
    /// `reset` at a configuration relative to the start.
    Reset { q: [Val; 6] },
}

/// Joint-limit barrier: bounds relative to the start, zone, stiffness, damping.
type BarrierInput = ([Val; 6], [Val; 6], Val, Val, Val);

#[derive(Arbitrary, Debug)]
struct Input {
    policy: u8,
    accounting: u8,
    /// Per-joint torque limits (`TorqueLimits`; invalid ones must be refused).
    limits: Option<([Val; 6], Option<[Val; 6]>, bool)>,
    single: bool,
    ramp: Val,
    period: Option<Val>,
    fade: Option<(Val, Val)>,
    barrier: Option<BarrierInput>,
    /// The gain `K_O` and dead band `θ` of a momentum observer.
    observer: Option<(Val, Val)>,
    ops: Vec<Op>,
}

fn c<T: Real>(v: f64) -> T {
    nalgebra::convert(v)
}

fn vec6<T: Real>(v: &[Val; 6], base: Option<&[f64; 6]>) -> SVector<T, 6> {
    SVector::from_fn(|i, _| c(v[i].get() + base.map_or(0.0, |b| b[i])))
}

/// Every tank's energy before a step (local tanks in level order, then the global one).
fn energies<T: Real>(ctl: &PlanarController<T>) -> Vec<T> {
    ctl.tanks().iter().map(|(_, t)| t.energy()).collect()
}

fn snapshot<T: Real>(ctl: &PlanarController<T>) -> Vec<T> {
    let mut s = vec![T::zero(); ctl.state_len()];
    assert!(ctl.state(&mut s).is_ok());
    s
}

/// The tank promises of one step, checked by the library's own
/// `Tank::check_step` (the unit tests use the same check): finite, in
/// `[0, E^max]`, and under the Euler booking no fall below `E^min` from at
/// or above it.
fn check_tanks<T: Real>(ctl: &PlanarController<T>, before: &[T], euler: bool) {
    let now = ctl.tanks();
    assert_eq!(now.len(), before.len());
    for ((site, t), e0) in now.iter().zip(before) {
        if let Err(v) = t.check_step(*e0, euler) {
            panic!("{site:?}: {v:?}");
        }
    }
}

fn unit<T: Real>(x: T) -> bool {
    x >= T::zero() && x <= T::one()
}

fn run<T: Real>(input: &Input) {
    let Ok(model) = planar_arm::<T>() else {
        panic!("planar model")
    };
    let kind = match input.policy % 3 {
        0 => Kind::Classical,
        1 => Kind::LocalTanks,
        _ => Kind::GlobalTank,
    };
    // The upper half of `policy` also fades level 1 (a tank level then,
    // docs/singularities.md §2 "Level 1"), with the same band; the byte
    // layout of the committed seeds stays as it was.
    let fade = input.fade.map(|(a, b)| [a.get(), b.get()]);
    let first_fades = fade.is_some() && input.policy >= 128;
    let params = PlanarParams {
        clutch_ramp: input.ramp.get(),
        fade,
        fade_first: fade
            .filter(|_| first_fades)
            .map(|band| paper::FirstLevelFade {
                band,
                drift_gain: 10.0,
                tank: paper::TankSpec {
                    init: 0.4,
                    min: 0.04,
                    max: 0.4,
                },
            }),
        ..PlanarParams::default()
    };
    let h = input.period.map_or(1e-3, Val::get);
    let mut ctl = match paper::planar_controller::<T>(&params, kind, c(h)) {
        Ok(ctl) => ctl,
        Err(Error::InvalidParameter {
            field: Field::Period,
            ..
        }) => {
            let hh: T = c(h);
            assert!(
                !(hh.is_finite() && hh > T::zero()),
                "valid period {h} rejected"
            );
            return;
        }
        Err(Error::InvalidParameter {
            field: Field::ClutchWidth | Field::Fade,
            ..
        }) => return,
        Err(e) => panic!("unexpected construction error {e:?}"),
    };
    let q0 = phic::model::planar::Q0;
    if ctl.reset(&model, &paper::planar_q0()).is_err() {
        panic!("reset at the start failed");
    }
    let accounting = match input.accounting % 3 {
        0 => Accounting::Euler,
        1 => Accounting::Port,
        _ => Accounting::Storage,
    };
    ctl.set_accounting(accounting);
    if let Some((max, slew, excl)) = input.limits.as_ref() {
        let m: SVector<T, 6> = vec6(max, None);
        let r: Option<SVector<T, 6>> = slew.as_ref().map(|v| vec6(v, None));
        let valid = |v: &SVector<T, 6>| v.iter().all(|x| x.is_finite() && *x >= T::zero());
        match TorqueLimits::new(m, r) {
            Ok(l) => {
                assert!(
                    valid(&m) && r.as_ref().is_none_or(valid),
                    "bad limits accepted"
                );
                ctl.set_torque_limits(Some(l.with_gravity_excluded(*excl)));
            }
            Err(_) => assert!(
                !(valid(&m) && r.as_ref().is_none_or(valid)),
                "limits refused"
            ),
        }
    }
    if let Some((lo, hi, zone, k, d)) = input.barrier.as_ref() {
        let (lo, hi): (SVector<T, 6>, SVector<T, 6>) = (vec6(lo, Some(&q0)), vec6(hi, Some(&q0)));
        let (zone, k, d): (T, T, T) = (c(zone.get()), c(k.get()), c(d.get()));
        let two: T = c(2.0);
        let bounds_ok = |a: T, b: T| {
            let unlimited = !a.is_finite() && a < T::zero() && !b.is_finite() && b > T::zero();
            unlimited
                || ((a.is_finite() || a < T::zero())
                    && (b.is_finite() || b > T::zero())
                    && a < b
                    && zone.is_finite()
                    && zone > T::zero()
                    && !(a.is_finite() && b.is_finite() && two * zone > b - a)
                    && k.is_finite()
                    && k >= T::zero()
                    && d.is_finite()
                    && d >= T::zero())
        };
        let valid = lo.iter().zip(hi.iter()).all(|(a, b)| bounds_ok(*a, *b));
        match JointLimitBarrier::uniform(&lo, &hi, zone, k, d) {
            Ok(b) => {
                assert!(valid, "bad barrier accepted");
                ctl.set_joint_limits(Some(b));
            }
            Err(_) => assert!(!valid, "valid barrier refused"),
        }
    }
    if let Some((gain, th)) = input.observer {
        let (gain, th): (T, T) = (c(gain.get()), c(th.get()));
        let valid = gain.partial_cmp(&T::zero()) == Some(core::cmp::Ordering::Greater)
            && th.is_finite()
            && th >= T::zero();
        match MomentumObserver::<T, 6>::new(gain, th, c(h)) {
            Ok(o) => {
                assert!(valid, "observer {gain:?}, {th:?} accepted");
                ctl.set_observer(Some(o)).expect("the controller's period");
            }
            Err(_) => assert!(!valid, "observer {gain:?}, {th:?} refused"),
        }
    }
    let euler = accounting == Accounting::Euler;
    // Diagnostics of the last successful step, while nothing in between
    // invalidates the comparison (a reference change, set_state, reset or
    // a failed step).
    let mut prev: Option<Diagnostics<T>> = None;
    // Whether the next step books nothing (`Some(true)`), books a period
    // (`Some(false)`), or either (after `set_state` or `reset`).
    let mut fresh = Some(true);
    for op in &input.ops {
        match op {
            Op::Step {
                q,
                qd,
                absolute,
                repeat,
                ext,
            } => {
                let q: SVector<T, 6> = vec6(q, (!absolute).then_some(&q0));
                let qd: SVector<T, 6> = vec6(qd, None);
                let ext: Option<SVector<T, 6>> = ext.as_ref().map(|e| vec6(e, None));
                for _ in 0..=(repeat % 8) {
                    let before = energies(&ctl);
                    let s0 = snapshot(&ctl);
                    let o0 = *ctl.output();
                    match step(&mut ctl, &model, &q, &qd, ext.as_ref()) {
                        Ok(()) => {
                            if let Some(o) = ctl.observer() {
                                let r = o.estimate();
                                assert!(r.iter().all(|v| v.is_finite()), "estimate {r:?}");
                                let booked = o.external_torque();
                                let taken_back = o.unconfirmed();
                                assert!(
                                    taken_back >= T::zero() && o.balance().is_finite(),
                                    "balance {} unconfirmed {taken_back}",
                                    o.balance()
                                );
                                // Unless the energy balance took some of it
                                // back, what is booked is the estimate
                                // shrunk by the dead band.
                                assert!(
                                    taken_back > T::zero()
                                        || booked
                                            .iter()
                                            .zip(r.iter())
                                            .all(|(b, r)| b.abs() <= r.abs()),
                                    "booked {booked:?} beyond the estimate {r:?}"
                                );
                                if fresh == Some(true) && ext.is_none() {
                                    // This step booked nothing (the first, or
                                    // the one after a failed step): the
                                    // observer restarted.
                                    assert!(r.iter().all(|v| *v == T::zero()), "estimate {r:?}");
                                }
                            }
                            fresh = Some(false);
                            check_tanks(&ctl, &before, euler);
                            let d = ctl.output().diagnostics;
                            if let (false, Some(p)) = (euler, prev.as_ref()) {
                                check_booking(accounting, p, &d, first_fades);
                            }
                            prev = Some(d);
                        }
                        Err(_) => {
                            prev = None;
                            // A refused `τ_ext` changes nothing; any other
                            // failure leaves the next step booking nothing.
                            if ext.is_none_or(|e| e.iter().all(|v| v.is_finite())) {
                                fresh = Some(true);
                            }
                            assert_eq!(snapshot(&ctl), s0, "state changed by a failed step");
                            assert!(
                                same_output(&o0, ctl.output()),
                                "output changed by a failed step"
                            );
                            break;
                        }
                    }
                }
            }
            Op::Reference { level, v } => {
                let (a, b): (T, T) = (c(v[0].get()), c(v[1].get()));
                let finite = a.is_finite() && b.is_finite();
                let l = ctl.levels_mut();
                let ok = match level % 5 {
                    0 => l.0.set_reference(SVector::from([a, b])).is_ok(),
                    1 => l.1.set_reference(SVector::from([a])).is_ok(),
                    2 => l.2.set_reference(SVector::from([a])).is_ok(),
                    3 => l.3.set_reference(SVector::from([a])).is_ok(),
                    _ => l.4.set_reference(SVector::from([a])).is_ok(),
                };
                let finite = if level % 5 == 0 {
                    finite
                } else {
                    a.is_finite()
                };
                assert_eq!(ok, finite, "set_reference accepted {a:?}, {b:?}: {ok}");
                prev = None;
            }
            Op::SetState { v } => {
                let n = ctl.state_len();
                let s: Vec<T> = (0..n)
                    .map(|i| c(v.get(i).copied().unwrap_or(Val::Zero).get()))
                    .collect();
                let s0 = snapshot(&ctl);
                prev = None;
                fresh = None;
                match ctl.set_state(&s) {
                    Ok(()) => {
                        for (site, t) in ctl.tanks() {
                            if let Err(v) = t.check_step(t.energy(), false) {
                                panic!("{site:?} after set_state: {v:?}");
                            }
                        }
                    }
                    Err(_) => assert_eq!(snapshot(&ctl), s0, "state changed by a failed set_state"),
                }
            }
            Op::Reset { q } => {
                let q: SVector<T, 6> = vec6(q, Some(&q0));
                let s0 = snapshot(&ctl);
                prev = None;
                fresh = None;
                if ctl.reset(&model, &q).is_err() {
                    assert_eq!(snapshot(&ctl), s0, "state changed by a failed reset");
                }
            }
        }
    }
}

/// The measured booking's promise between two consecutive successful steps
/// (same references): the storage pays what the level delivered, up to the
/// unpaid debit and rounding (relative to the magnitudes involved).
/// `first_fades`: level 1 has a fade band, so it is a tank level (under the
/// global tank its storage is the global tank's to pay, checked there).
fn check_booking<T: Real>(
    acc: Accounting,
    a: &Diagnostics<T>,
    b: &Diagnostics<T>,
    first_fades: bool,
) {
    let eps: T = c(64.0 * f64::from(f32::EPSILON));
    let eps = if core::mem::size_of::<T>() == 8 {
        eps * c(1e-8)
    } else {
        eps
    };
    let tank_policy = a.global.is_some() || a.levels().iter().any(|l| l.tank.is_some());
    for (i, (la, lb)) in a.levels().iter().zip(b.levels()).enumerate() {
        assert!(
            lb.unpaid.is_finite() && lb.unpaid >= T::zero(),
            "unpaid {:?}",
            lb.unpaid
        );
        let (Some(ea), Some(eb)) = (la.tank, lb.tank) else {
            // Level 1 has no tank: under a tank policy its spring softens
            // (σ₁ V₁) by what its storage would gain (beyond the barrier's
            // work on it, an external port); what is left once σ₁ = 0 is its
            // unpaid debit.
            if i == 0 && tank_policy && !first_fades && acc != Accounting::Euler {
                let mag = la.kinetic.abs()
                    + lb.kinetic.abs()
                    + la.potential.abs()
                    + lb.potential.abs()
                    + lb.delivered.abs()
                    + lb.barrier_work.abs()
                    + lb.external_work.abs()
                    + T::one();
                let (before, after) = match acc {
                    Accounting::Storage => {
                        (la.storage, lb.storage - lb.barrier_work - lb.external_work)
                    }
                    _ => (la.potential, lb.potential + lb.delivered),
                };
                assert!(
                    after <= before + lb.unpaid + eps * mag,
                    "level 1 ({acc:?}): {before:?} -> {after:?} (unpaid {:?}; {la:?} -> {lb:?})",
                    lb.unpaid
                );
                assert!(
                    lb.unpaid <= eps * mag || lb.potential <= eps * mag,
                    "level 1: unpaid {:?} while its spring holds {:?}",
                    lb.unpaid,
                    lb.potential
                );
            }
            continue;
        };
        let mag = la.kinetic.abs()
            + lb.kinetic.abs()
            + la.potential.abs()
            + lb.potential.abs()
            + ea.abs()
            + eb.abs()
            + lb.delivered.abs()
            + lb.barrier_work.abs()
            + lb.external_work.abs()
            + T::one();
        let (before, after) = match acc {
            // The barrier's and the external torque's work on the level are
            // external ports.
            Accounting::Storage => (la.storage, lb.storage - lb.barrier_work - lb.external_work),
            _ => (la.potential + ea, lb.potential + eb + lb.delivered),
        };
        assert!(
            after <= before + lb.unpaid + eps * mag,
            "level {}: {before:?} -> {after:?} (unpaid {:?}, W {:?})",
            i + 1,
            lb.unpaid,
            lb.delivered
        );
        // What the level owes: finite, ≥ 0, only while its tank is empty,
        // grown by at most this period's unpaid debit; net of it the
        // storage never rises (docs/tanks.md §9, "A debt").
        assert!(
            lb.debt.is_finite() && lb.debt >= T::zero(),
            "debt {:?}",
            lb.debt
        );
        assert!(
            lb.debt == T::zero() || eb == T::zero(),
            "debt {:?} with E {eb:?}",
            lb.debt
        );
        assert!(lb.debt <= la.debt + lb.unpaid + eps * mag);
        if acc == Accounting::Storage {
            assert!(
                after - lb.debt <= before - la.debt + eps * (mag + la.debt),
                "level {}: S − debt {:?} -> {:?}",
                i + 1,
                before - la.debt,
                after - lb.debt
            );
        }
    }
    if let (Some(ga), Some(gb)) = (a.global, b.global) {
        assert!(gb.unpaid.is_finite() && gb.unpaid >= T::zero());
        let sum = |d: &Diagnostics<T>, w: bool| -> (T, T) {
            let mut v = T::zero();
            let mut m = T::one();
            // The global tank's levels: 2.., and level 1 when it may fade.
            for l in d.levels().iter().skip(usize::from(!first_fades)) {
                // The external torque's work is an external port.
                let ext = if w { l.external_work } else { T::zero() };
                let x = match acc {
                    Accounting::Storage => l.kinetic + l.potential - ext,
                    _ => l.potential + if w { l.delivered } else { T::zero() },
                };
                v += x;
                m += l.kinetic.abs() + l.potential.abs() + l.delivered.abs() + ext.abs();
            }
            (v, m)
        };
        let (va, ma) = sum(a, false);
        let (vb, mb) = sum(b, true);
        let (before, after) = (va + ga.energy, vb + gb.energy);
        let mag = ma + mb + ga.energy + gb.energy + ga.debt;
        assert!(
            after <= before + gb.unpaid + eps * mag,
            "global: {before:?} -> {after:?} (unpaid {:?})",
            gb.unpaid
        );
        // What it could not pay the global tank owes: only while empty, by
        // at most the unpaid debit, and net of it the storage never rises.
        assert!(gb.debt.is_finite() && gb.debt >= T::zero());
        assert!(
            gb.debt == T::zero() || gb.energy == T::zero(),
            "global debt {:?} with E {:?}",
            gb.debt,
            gb.energy
        );
        assert!(
            gb.debt <= ga.debt + gb.unpaid + eps * mag,
            "global debt {:?} -> {:?} (unpaid {:?})",
            ga.debt,
            gb.debt,
            gb.unpaid
        );
        assert!(
            after - gb.debt <= before - ga.debt + eps * mag,
            "global: S − D {:?} -> {:?}",
            before - ga.debt,
            after - gb.debt
        );
    }
}

/// Bitwise comparison (NaN-safe) of two outputs.
fn same_output<T: Real>(
    a: &phic::controller::Output<T, 6>,
    b: &phic::controller::Output<T, 6>,
) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

fn step<T: Real>(
    ctl: &mut PlanarController<T>,
    model: &PlanarModel<T>,
    q: &SVector<T, 6>,
    qd: &SVector<T, 6>,
    ext: Option<&SVector<T, 6>>,
) -> Result<(), Error> {
    let limits = ctl.torque_limits().copied();
    let capacity = ctl.joint_limits().map(|b| b.reserve_capacity());
    let o = match ext {
        Some(e) => ctl.step_with_external(model, q, qd, e)?,
        None => ctl.step(model, q, qd)?,
    };
    assert!(
        o.torque.iter().all(|t| t.is_finite()),
        "non-finite torque {:?}",
        o.torque
    );
    if let Some(l) = limits {
        // Within the limits: on τ, or on τ − g (then up to the rounding of g + (τ − g)).
        for j in 0..6 {
            let (t, m) = (o.torque[j], l.max()[j]);
            let v = if l.gravity_excluded() {
                t - o.gravity[j]
            } else {
                t
            };
            let tol = if l.gravity_excluded() {
                c::<T>(64.0 * f64::from(f32::EPSILON)) * (o.gravity[j].abs() + m)
            } else {
                T::zero()
            };
            assert!(v.abs() <= m + tol, "joint {j}: |τ| {v:?} > {m:?}");
        }
        for l in o.diagnostics.levels() {
            assert!(unit(l.torque_scale), "torque scale {:?}", l.torque_scale);
        }
    }
    let d = &o.diagnostics;
    if let Some(b) = d.barrier {
        let mag = T::one() + b.potential_rate.abs() + b.dissipation;
        let eps: T = c(64.0 * f64::from(f32::EPSILON));
        assert!(
            b.potential.is_finite() && b.potential >= T::zero(),
            "V_b {:?}",
            b.potential
        );
        assert!(b.dissipation.is_finite() && b.dissipation >= T::zero());
        let cap = capacity.unwrap_or_else(T::zero);
        assert!(
            b.reserve >= T::zero() && b.reserve <= cap,
            "barrier reserve {:?} outside [0, {cap:?}]",
            b.reserve
        );
        assert!(
            b.power.is_finite() && (b.power + b.potential_rate + b.dissipation).abs() <= eps * mag,
            "barrier power {:?}, V̇ {:?}, dissipation {:?}",
            b.power,
            b.potential_rate,
            b.dissipation
        );
    }
    // Every energy of the balance is finite (an overflow is an error).
    assert!(d.storage.is_finite(), "storage {:?}", d.storage);
    for l in d.levels() {
        assert!(
            unit(l.beta) && unit(l.alpha),
            "β {:?}, α {:?}",
            l.beta,
            l.alpha
        );
        if let Some(e) = l.tank {
            assert!(e.is_finite());
        }
        assert!(unit(l.spring_scale), "σ {:?}", l.spring_scale);
        assert!(
            l.unpaid_transfer.is_finite() && l.unpaid_transfer >= T::zero(),
            "unpaid transfer {:?}",
            l.unpaid_transfer
        );
        if !l.active {
            assert!(l.port_power <= T::zero() && l.kinetic == T::zero());
        }
    }
    if let Some(g) = d.global {
        assert!(
            unit(g.beta) && unit(g.alpha),
            "global β {:?}, α {:?}",
            g.beta,
            g.alpha
        );
    }
    Ok(())
}

fuzz_target!(|input: Input| {
    if input.single {
        run::<f32>(&input);
    } else {
        run::<f64>(&input);
    }
});
