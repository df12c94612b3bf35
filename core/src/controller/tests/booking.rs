//! Measured booking (sampled-data passivity, docs/tanks.md §9).

use super::*;

/// One step's checks of the measured booking against the previous step's
/// diagnostics (same references): every local-tank level's storage
/// `S_i = T_i + V_i + E_i` (Storage) or controller storage `V_i + E_i`
/// plus the delivered `W_i` (Port) does not rise by more than the unpaid
/// debit, and a local-tank level reports an unpaid debit only once its
/// spring has given up all of its potential (Storage: `V_i = 0`, docs/tanks.md
/// §9, "An empty tank"); so does level 1's `S_1 = T_1 + σ_1 V_1` (Storage) or
/// `σ_1 V_1 + W_1` (Port), whose spring softens instead (it has no tank); the global tank's
/// `Σ_{i≥2} (T_i + V_i) + E_g` likewise; every tank in `[0, E^max]`; the
/// delivered energy is what the held torque did; a tank that owes closes
/// its clutch on nothing but the inflow that pays its debt back first.
fn booking_checks(
    acc: crate::controller::Accounting,
    prev: &crate::controller::Diagnostics<f64>,
    now: &crate::controller::Diagnostics<f64>,
    tanks: &[(Site, Tank<f64>)],
) -> Result<(), TestCaseError> {
    // A tank that owes `D` (and so holds `E = 0`) plans from its entry
    // `E − D`, as continuous time evaluates the law (docs/tanks.md §9, "A
    // debt"): it pays out (`β > 0`) only from the period's predicted inflow
    // beyond what repays the debt and lifts it back to `E^min`.
    let owes_nothing_it_spends = |site: Site, debt: f64, beta: f64, power: f64| {
        let e_min = tanks
            .iter()
            .find(|(s, _)| *s == site)
            .map_or(0.0, |(_, t)| t.params().e_min());
        debt == 0.0 || beta == 0.0 || H * power >= debt + e_min - 1e-10 * (1.0 + debt + e_min)
    };
    for (i, l) in now.levels().iter().enumerate() {
        let site = Site::Level(u8::try_from(i + 1).unwrap_or(u8::MAX));
        prop_assert!(
            l.tank.is_none() || owes_nothing_it_spends(site, l.debt, l.beta, l.tank_power),
            "level {}: owes {} J and pays out (β {}, h p {} J)",
            i + 1,
            l.debt,
            l.beta,
            H * l.tank_power
        );
    }
    if let Some(g) = now.global {
        prop_assert!(
            owes_nothing_it_spends(Site::GlobalTank, g.debt, g.beta, g.power),
            "global: owes {} J and pays out (β {}, h p {} J)",
            g.debt,
            g.beta,
            H * g.power
        );
    }
    for (_, t) in tanks {
        // A measured booking may take a tank below E^min: range only.
        let check = t.check_step(t.energy(), false);
        prop_assert!(check.is_ok(), "{check:?}");
    }
    let tol = |x: f64| 1e-10 * (1.0 + x.abs());
    for (i, (a, b)) in prev.levels().iter().zip(now.levels()).enumerate() {
        prop_assert!(b.unpaid >= 0.0 && b.unpaid.is_finite());
        let (Some(ea), Some(eb)) = (a.tank, b.tank) else {
            if i == 0 {
                // Level 1 has no tank: its spring softens (σ₁ V₁) by what
                // its storage would gain, and an unpaid debit is left only
                // once it holds nothing (docs/tanks.md §9, "Level 1").
                let scale = a.storage.abs() + b.storage.abs() + b.delivered.abs();
                prop_assert!(b.spring_scale >= 0.0 && b.spring_scale <= 1.0);
                if acc == crate::controller::Accounting::Storage {
                    prop_assert!(
                        b.storage <= a.storage + b.unpaid + tol(scale),
                        "level 1: S {} -> {} (unpaid {})",
                        a.storage,
                        b.storage,
                        b.unpaid
                    );
                } else {
                    prop_assert!(
                        b.potential + b.delivered <= a.potential + b.unpaid + tol(scale),
                        "level 1: V {} -> {} with W {} (unpaid {})",
                        a.potential,
                        b.potential,
                        b.delivered,
                        b.unpaid
                    );
                }
                prop_assert!(
                    b.unpaid <= tol(scale) || b.potential <= tol(scale),
                    "level 1: unpaid {} while the spring holds σV = {}",
                    b.unpaid,
                    b.potential
                );
                // What it could not pay level 1 owes, and only that: its
                // debt grows by at most the unpaid debit, and net of it
                // `S_1` never rises (docs/tanks.md §9, "Level 1").
                prop_assert!(b.debt >= 0.0 && b.debt.is_finite());
                prop_assert!(b.debt <= a.debt + b.unpaid + tol(scale));
                if acc == crate::controller::Accounting::Storage {
                    prop_assert!(
                        b.storage - b.debt <= a.storage - a.debt + tol(scale + a.debt),
                        "level 1: S − debt {} -> {}",
                        a.storage - a.debt,
                        b.storage - b.debt
                    );
                }
            } else {
                prop_assert_eq!(b.unpaid, 0.0);
            }
            continue;
        };
        let scale = a.storage.abs() + b.storage.abs() + b.delivered.abs() + b.kinetic_leak.abs();
        // A debt is what unpaid debits left, paid back before the tank
        // fills: positive only while the tank is empty, and the storage net
        // of it never rises (docs/tanks.md §9, "An empty tank").
        prop_assert!(b.debt >= 0.0 && b.debt.is_finite());
        prop_assert!(
            b.debt == 0.0 || eb == 0.0,
            "level {}: debt {} with E {eb}",
            i + 1,
            b.debt
        );
        prop_assert!(b.debt <= a.debt + b.unpaid + tol(scale));
        if acc == crate::controller::Accounting::Storage {
            // Kinetic energy that leaves the level without a port (a
            // negative leak) pays its debt back, as it came (docs/tanks.md
            // §9, "A debt"; a switch's rule in continuous time,
            // docs/singularities.md §3).
            let carried = (a.debt + b.kinetic_leak.min(0.0)).max(0.0);
            prop_assert!(
                b.debt <= carried + b.unpaid + tol(scale + a.debt),
                "level {}: debt {} -> {} with leak {} (unpaid {})",
                i + 1,
                a.debt,
                b.debt,
                b.kinetic_leak,
                b.unpaid
            );
        }
        match acc {
            crate::controller::Accounting::Storage => {
                prop_assert!(
                    b.storage <= a.storage + b.unpaid + tol(scale),
                    "level {}: S {} -> {} (unpaid {})",
                    i + 1,
                    a.storage,
                    b.storage,
                    b.unpaid
                );
                prop_assert!(
                    b.storage - b.debt <= a.storage - a.debt + tol(scale + a.debt),
                    "level {}: S − debt {} -> {}",
                    i + 1,
                    a.storage - a.debt,
                    b.storage - b.debt
                );
                prop_assert!(
                    // (Up to the rounding of V: a debit below it cannot
                    // move x̂.)
                    b.unpaid <= tol(scale) || b.potential <= tol(scale),
                    "level {}: unpaid {} while the spring holds V = {}",
                    i + 1,
                    b.unpaid,
                    b.potential
                );
            }
            _ => prop_assert!(
                b.potential + eb + b.delivered <= a.potential + ea + b.unpaid + tol(scale),
                "level {}: V + E {} -> {} with W {}",
                i + 1,
                a.potential + ea,
                b.potential + eb,
                b.delivered
            ),
        }
        // The kinetic leak is what it says.
        prop_assert!((b.kinetic - a.kinetic - b.delivered - b.kinetic_leak).abs() <= tol(scale));
    }
    if let (Some(ga), Some(gb)) = (prev.global, now.global) {
        let lower = |d: &crate::controller::Diagnostics<f64>, kin: bool| -> f64 {
            d.levels()
                .iter()
                .skip(1)
                .map(|l| l.potential + if kin { l.kinetic } else { -l.delivered })
                .sum()
        };
        let kin = acc == crate::controller::Accounting::Storage;
        let before = lower(prev, kin) + ga.energy;
        let mut after = lower(now, kin) + gb.energy;
        if !kin {
            // V + E_g + Σ W against V + E_g of the previous sample
            after = now
                .levels()
                .iter()
                .skip(1)
                .map(|l| l.potential + l.delivered)
                .sum::<f64>()
                + gb.energy;
        }
        let before = if kin {
            before
        } else {
            prev.levels()
                .iter()
                .skip(1)
                .map(|l| l.potential)
                .sum::<f64>()
                + ga.energy
        };
        prop_assert!(
            after <= before + gb.unpaid + tol(before.abs() + after.abs()),
            "global: {before} -> {after} (unpaid {})",
            gb.unpaid
        );
        // What it could not pay the global tank owes, and only that: the
        // debt is positive only while the tank is empty, grows by at most
        // the unpaid debit, and net of it the storage never rises
        // (docs/tanks.md §9, "A debt").
        let scale = before.abs() + after.abs() + ga.debt;
        prop_assert!(gb.debt >= 0.0 && gb.debt.is_finite());
        prop_assert!(
            gb.debt == 0.0 || gb.energy == 0.0,
            "global: debt {} with E_g {}",
            gb.debt,
            gb.energy
        );
        prop_assert!(gb.debt <= ga.debt + gb.unpaid + tol(scale));
        if kin {
            // ... and the kinetic energy that leaves the levels under it
            // without a port pays it back, as a local tank's.
            let leak: f64 = now.levels().iter().skip(1).map(|l| l.kinetic_leak).sum();
            let carried = (ga.debt + leak.min(0.0)).max(0.0);
            prop_assert!(
                gb.debt <= carried + gb.unpaid + tol(scale),
                "global: debt {} -> {} with leak {leak} (unpaid {})",
                ga.debt,
                gb.debt,
                gb.unpaid
            );
        }
        prop_assert!(
            after - gb.debt <= before - ga.debt + tol(scale),
            "global: S − D_g {} -> {}",
            before - ga.debt,
            after - gb.debt
        );
        // What the global tank cannot pay, the springs of the levels the
        // torque limits scaled give up, the lowest level first: with such a
        // level, an unpaid debit is left only once they hold nothing
        // (docs/tanks.md §9, "Torque and slew limits").
        let scaled = prev.levels().iter().skip(1).map(|l| l.torque_scale < 1.0);
        let springs: f64 = now
            .levels()
            .iter()
            .skip(1)
            .zip(scaled.clone())
            .filter(|(_, s)| *s)
            .map(|(l, _)| l.potential)
            .sum();
        let scale = before.abs() + after.abs();
        if scaled.into_iter().any(|s| s) {
            prop_assert!(
                gb.unpaid <= tol(scale) || springs <= tol(scale),
                "global: unpaid {} while the scaled levels' springs hold V = {springs}",
                gb.unpaid
            );
        }
    }
    Ok(())
}

/// A smooth sample path with occasional jumps (finite only): `q` integrates
/// `q̇` over `H`, `q̇` is a random walk, sometimes `q` or `q̇` jumps.
fn wander<const N: usize>(rng: &mut Rng, q: &mut SVector<f64, N>, qd: &mut SVector<f64, N>) {
    match rng.index(25) {
        0 => *q += SVector::from_fn(|_, _| rng.sym(0.2)),
        1 => *qd = SVector::from_fn(|_, _| rng.sym(10.0)),
        _ => {
            for i in 0..N {
                qd[i] = (qd[i] + rng.sym(0.3)).clamp(-3.0, 3.0);
                q[i] += H * qd[i];
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Measured booking (Storage and Port) over random states, references,
    /// tank energies and sample paths with jumps: the storages of
    /// `booking_checks` never rise by more than the reported unpaid debit.
    #[test]
    fn measured_booking_never_generates_planar(seed in any::<u64>()) {
        let model = planar_model();
        let cases = [
            (crate::controller::Accounting::Storage, false),
            (crate::controller::Accounting::Port, false),
            (crate::controller::Accounting::Storage, true),
        ];
        for (acc, limited) in cases {
            for kind in [Kind::LocalTanks, Kind::GlobalTank] {
                let mut rng = Rng::new(seed);
                let mut ctl = planar(kind);
                ctl.set_accounting(acc);
                if limited {
                    // Torque limits on τ − g that scale the levels often.
                    let max = SVector::<f64, 6>::from_fn(|_, _| rng.uniform(0.5, 20.0));
                    let lim = crate::controller::TorqueLimits::new(max, None)
                        .expect("limits")
                        .with_gravity_excluded(true);
                    ctl.set_torque_limits(Some(lim));
                }
                let (mut q, mut qd) = planar_random(&mut rng, &model, &mut ctl, kind, 1.0);
                if rng.index(2) == 0 {
                    // Debts from 1 to 1e300 J, as arbitrary samples can run
                    // up: this period's unpaid rest must still be reported
                    // exactly (found by the fuzz target).
                    let l = ctl.levels_mut();
                    l.0.state.debt = 10f64.powf(rng.uniform(0.0, 300.0));
                    l.2.state.debt = 10f64.powf(rng.uniform(0.0, 300.0));
                    l.4.state.debt = 10f64.powf(rng.uniform(0.0, 300.0));
                }
                let mut prev: Option<crate::controller::Diagnostics<f64>> = None;
                for _ in 0..200 {
                    wander(&mut rng, &mut q, &mut qd);
                    match ctl.step(&model, &q, &qd) {
                        Ok(o) => {
                            prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                            let d = o.diagnostics;
                            if let Some(p) = prev.as_ref() {
                                booking_checks(acc, p, &d, &ctl.tanks())?;
                            }
                            prev = Some(d);
                        }
                        Err(_) => prev = None,
                    }
                }
            }
        }
    }

    #[test]
    fn measured_booking_never_generates_justin(seed in any::<u64>()) {
        let model = justin_model();
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let acc = crate::controller::Accounting::Storage;
            let mut rng = Rng::new(seed);
            let mut ctl = justin(kind, &model);
            let (mut q, mut qd) = justin_random(&mut rng, &model, &mut ctl, kind, 1.0);
            let mut prev: Option<crate::controller::Diagnostics<f64>> = None;
            for _ in 0..40 {
                wander(&mut rng, &mut q, &mut qd);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        let d = o.diagnostics;
                        if let Some(p) = prev.as_ref() {
                            booking_checks(acc, p, &d, &ctl.tanks())?;
                        }
                        prev = Some(d);
                    }
                    Err(_) => prev = None,
                }
            }
        }
    }
}

/// The Euler accounting is the old `step` exactly: the tank energy after a
/// step is `E + h Ė` of the plan; the default books nothing on the first step
/// and then the measured debit.
#[test]
fn euler_accounting_is_the_paper_step_and_storage_books_the_port() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.2 * (i as f64 - 2.5));
    let mut euler = planar(Kind::LocalTanks);
    euler.set_accounting(crate::controller::Accounting::Euler);
    let mut storage = planar(Kind::LocalTanks);
    assert_eq!(storage.accounting(), crate::controller::Accounting::Storage);
    for c in [&mut euler, &mut storage] {
        c.reset(&model, &q0).expect("reset");
    }
    let e0 = euler
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    let o = *euler.step(&model, &q0, &qd).expect("step");
    let rate = o.diagnostics.levels[1].tank_rate;
    let e1 = euler
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    assert_eq!(e1, (e0 + H * rate).clamp(0.0, f64::INFINITY));
    // First step: nothing to book, the energy stays.
    storage.step(&model, &q0, &qd).expect("step");
    let s1 = storage
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    assert_eq!(s1, e0);
    let tau_prev = *storage.levels().1.projected_torque();
    let v_prev = storage.output().diagnostics.levels[1].potential;
    let t_prev = storage.output().diagnostics.levels[1].kinetic;
    // Second step at q0 + h q̇: delivered W = τ^pᵀ Δq, and the tank pays
    // W + ΔV + max(0, leak).
    let q1 = q0 + qd * H;
    let o = *storage.step(&model, &q1, &qd).expect("step");
    let l = o.diagnostics.levels[1];
    assert!((l.delivered - tau_prev.dot(&(qd * H))).abs() < 1e-15);
    let v_xhat_prev = v_prev; // same reference, spring and x̂_{k−1}
    let debit =
        l.delivered + l.potential - v_xhat_prev + (l.kinetic - t_prev - l.delivered).max(0.0);
    let e2 = l.tank.unwrap_or(f64::NAN);
    assert!(
        (e2 - (s1 - debit).min(
            storage
                .levels()
                .1
                .tank()
                .map_or(0.0, |t| t.params().e_max())
        ))
        .abs()
            < 1e-14
    );
}

/// The barrier as a port of the sampled booking (docs/tanks.md §9): with
/// every joint of the planar arm in a barrier zone, over one period
/// `W_b = τ_{b,k}ᵀ Δq` is the held barrier torque's work, its shares
/// `W_{b,i} = τ_{b,k}ᵀ Q_{i,k} Δq` sum to `W_b` to rounding
/// (`Σ_i Q_i = I`), each level's kinetic leak is `ΔT_i − W_i − W_{b,i}`, and
/// the hold error is `W_b + V_b(q_{k+1}) − V_b(q_k)`, booked against the
/// global tank or the barrier's reserve (docs/joint_limits.md §6); for the
/// three policies and random states.
#[test]
fn barrier_work_splits_over_the_levels() {
    let model = planar_model();
    let mut rng = Rng::new(0xB0B);
    for kind in KINDS {
        for _ in 0..20 {
            let mut ctl = planar(kind);
            let (q0, qd0) = planar_random(&mut rng, &model, &mut ctl, kind, 1.0);
            // Every joint 0.02 rad above a lower bound (zone 0.05 rad).
            let lo = q0 - SVector::from_fn(|_, _| 0.02);
            let hi = SVector::from_fn(|_, _| f64::INFINITY);
            let b = crate::barrier::JointLimitBarrier::uniform(&lo, &hi, 0.05, 100.0, 2.0)
                .expect("barrier");
            ctl.set_joint_limits(Some(b));
            ctl.reset(&model, &q0).expect("reset");
            let a = ctl.step(&model, &q0, &qd0).expect("step").diagnostics;
            let tau_b = ctl.barrier_torque;
            assert!(tau_b.norm() > 1.0, "the barrier does not act: {tau_b}");
            let dq = SVector::<f64, 6>::from_fn(|_, _| rng.sym(0.01));
            let q1 = q0 + dq;
            let qd1 = qd0 + SVector::from_fn(|_, _| rng.sym(0.1));
            let Ok(out) = ctl.step(&model, &q1, &qd1) else {
                continue; // a singular draw
            };
            let d = out.diagnostics;
            let bd = d.barrier.expect("barrier diagnostics");
            // What the controller measures: q_{k+1} − q_k (not dq: rounding).
            let wb = tau_b.dot(&(q1 - q0));
            let split: f64 = d.levels().iter().map(|l| l.barrier_work).sum();
            assert_eq!(bd.work, split);
            let scale: f64 = 1.0 + d.levels().iter().map(|l| l.barrier_work.abs()).sum::<f64>();
            assert!(
                (split - wb).abs() <= 1e-10 * scale,
                "{kind:?}: Σ W_b,i = {split} != W_b = {wb}"
            );
            for (i, (la, lb)) in a.levels().iter().zip(d.levels()).enumerate() {
                let r = lb.kinetic - la.kinetic - lb.delivered - lb.barrier_work - lb.kinetic_leak;
                assert!(
                    r.abs() <= 1e-10 * (1.0 + la.kinetic + lb.kinetic),
                    "level {}: {r}",
                    i + 1
                );
            }
            let hold = wb + b.potential(&q1) - b.potential(&q0);
            assert!((bd.hold_error - hold).abs() <= 1e-10 * scale);
            // The global tank (Storage booking) pays the hold error; else the
            // barrier's reserve, empty after the reset, keeps what it
            // dissipated (up to its capacity) and cannot pay a gain yet.
            match kind {
                Kind::GlobalTank => assert_eq!((bd.unpaid, bd.reserve), (0.0, 0.0)),
                _ => {
                    assert_eq!(bd.unpaid, bd.hold_error.max(0.0));
                    let kept = (-bd.hold_error).max(0.0).min(b.reserve_capacity());
                    assert_eq!(bd.reserve, kept);
                }
            }
            // The reserve is part of the total storage.
            let levels: f64 = d.levels().iter().map(|l| l.storage).sum();
            let global = d.global.map_or(0.0, |g| g.energy);
            let total = levels + global + bd.potential + bd.reserve;
            assert!((d.storage - total).abs() <= 1e-12 * (1.0 + total));
        }
    }
}

/// With the measured booking `x̂_i` moves by the measured level motion
/// `J̄_{i,k} Δq_k` (docs/tanks.md §9): for a loaded spring at rest (`κ = ŵ = 0`,
/// so `x̂̇ = 0`), held half-way along the motion its force causes (`hold.rs`), the
/// port debit `W + ΔV` of a period is exactly `½ (δ − δ̂)ᵀ K δ`,
/// `δ = J̄_{i,k} Δq`, three orders below the work `W` the spring delivered
/// (with `x̂` advanced by `h x̂̇ = 0` the debit would be all of `W`), and zero
/// for the predicted motion (held at `x̂` it would be `½ δᵀ K δ`); a position
/// jump that the velocities do not show leaves `x̂` alone.
#[test]
fn measured_xhat_cancels_the_held_spring_work() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let zero = SVector::<f64, 6>::zeros();
    let mut c = planar(Kind::LocalTanks);
    c.reset(&model, &q0).expect("reset");
    let r = *c.levels().1.reference() + SVector::repeat(0.05);
    c.levels_mut().1.set_reference(r).expect("reference");
    let o1 = *c.step(&model, &q0, &zero).expect("step");
    let jbar = *c.levels().1.hierarchy().jbar();
    let k = c.levels().1.spring().stiffness();
    let v1 = o1.diagnostics.levels()[1].potential;
    let tau = *c.levels().1.projected_torque();
    // From rest x̂̇ = 0: the force of (16) is the spring's at x̂, and the
    // period's predicted motion δ̂ = ½ h² J̄ M⁻¹ J̄ᵀ F⁰ (hold.rs).
    let f0 = -(k * (c.levels().1.xhat() - r));
    let mut m = SMatrix::<f64, 6, 6>::zeros();
    model.mass_matrix(&q0, &mut m).expect("mass");
    let minv_tau0 = m.cholesky().expect("SPD").solve(&(jbar.transpose() * f0));
    let predicted = minv_tau0 * (0.5 * H * H);
    let delta_hat = jbar * predicted;
    // The held force is the spring's half-way along δ̂.
    let f_mid = -(k * (c.levels().1.xhat() + delta_hat * 0.5 - r));
    assert!((c.levels().1.force() - f_mid).amax() < 1e-12 * f_mid.amax());
    let dq = SVector::<f64, 6>::from_fn(|i, _| 1e-4 * (1.0 + i as f64));
    // A jump the velocities do not show is booked but not followed: x̂
    // stays where it was (the potential is the one of step 1).
    let mut jumped = c.clone();
    let oj = *jumped.step(&model, &(q0 + dq), &zero).expect("step");
    assert_eq!(oj.diagnostics.levels()[1].potential, v1);
    // A Δq from a constant acceleration out of rest, Δq = ½ h (0 + q̇_1):
    // W + ΔV = ½ (δ − δ̂)ᵀ K δ with δ = J̄ Δq. For the predicted motion itself
    // that is zero, where the spring held at x̂ leaves ½ δᵀ K δ.
    for (dq, name) in [(dq, "arbitrary"), (predicted, "predicted")] {
        let mut c = c.clone();
        let qd1 = dq * (2.0 / H);
        let o2 = *c.step(&model, &(q0 + dq), &qd1).expect("step");
        let l = o2.diagnostics.levels()[1];
        assert!((l.delivered - tau.dot(&dq)).abs() < 1e-15);
        // The arbitrary Δq's kinetic leak empties the tank: the spring pays
        // the rest from V (docs/tanks.md §9, "An empty tank"); the held
        // spring's work is about V before that payment.
        let port = l.delivered + l.potential + l.spring_payment - v1;
        let delta = jbar * dq;
        let hold = 0.5 * delta.dot(&(k * delta));
        let expected = 0.5 * (delta - delta_hat).dot(&(k * delta));
        assert!(
            l.delivered.abs() > 1e3 * hold,
            "{name}: W {} hold {hold}",
            l.delivered
        );
        assert!(
            (port - expected).abs() < 1e-9 * l.delivered.abs(),
            "{name}: W + ΔV = {port:e}, ½(δ − δ̂)ᵀKδ = {expected:e}, W = {:e}",
            l.delivered
        );
        if name == "predicted" {
            assert!(
                port.abs() < 1e-3 * hold,
                "W + ΔV = {port:e}, ½δᵀKδ = {hold:e}"
            );
        }
    }
}

/// `∫₀ʰ f(t) dt` by Simpson's rule on 64 intervals.
fn simpson<const M: usize>(h: f64, mut f: impl FnMut(f64) -> SVector<f64, M>) -> SVector<f64, M> {
    let n = 64;
    let dt = h / n as f64;
    let mut sum = f(0.0) + f(h);
    for i in 1..n {
        sum += f(i as f64 * dt) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    sum * (dt / 3.0)
}

/// Over one period `h` (the controller's) of a motion of constant
/// acceleration, `q(t) = q_k + t q̇_k + ½ t² a`: the error of the last
/// level's measured motion against the exact `∫ J̄_r(q(t)) q̇(t) dt`, and
/// the error `J̄_{r,k} Δq` would have. The measured motion is read from `x̂`
/// at the two commits, `x̂_{k+1} = x̂_k + h β ŵ + (measured motion)`:
/// it is `(x̂ committed at k+1 − h x̂̇_{k+1}) − (x̂ committed at k) + h κ_k`.
macro_rules! last_level_motion_errors {
    ($ctl:expr, $model:expr, $q:expr, $qd:expr, $a:expr, $i:tt) => {{
        let (q, qd, a) = ($q, $qd, $a);
        let mut ctl = $ctl;
        let h = ctl.period();
        // A full tank: an empty one would make the spring pay at k+1
        // (docs/tanks.md §9, "An empty tank"), which moves x̂ by an amount
        // of order h that is not the level's motion (found by a full test run on seed
        // 7951312074608257175: five of nine ratios at 2).
        if let Some(t) = ctl.levels_mut().$i.tank_mut() {
            let full = t.params().e_max();
            t.set_energy(full).expect("E^max");
        }
        ctl.step($model, &q, &qd).expect("step k");
        let committed = *ctl.levels().$i.xhat();
        let kappa = *ctl.levels().$i.hierarchy().kappa();
        let jbar = *ctl.levels().$i.hierarchy().jbar();
        let mut probe = ctl.clone();
        let exact = simpson(h, |t| {
            let (qt, qdt) = (q + qd * t + a * (0.5 * t * t), qd + a * t);
            probe.evaluate($model, &qt, &qdt).expect("evaluate");
            probe.levels().$i.hierarchy().jbar() * qdt
        });
        let (q1, qd1) = (q + qd * h + a * (0.5 * h * h), qd + a * h);
        ctl.step($model, &q1, &qd1).expect("step k+1");
        let refined = ctl.levels().$i.xhat() - ctl.levels().$i.xhat_dot() * h;
        let measured = refined - committed + kappa * h;
        assert_eq!(ctl.output().diagnostics.levels()[$i].spring_payment, 0.0);
        ((measured - exact).amax(), (jbar * (q1 - q) - exact).amax())
    }};
}

/// The median of `STATES` ratios `e(h) / e(h/2)` of a per-period error
/// `e`, for states drawn one after another from `rng`.
///
/// One state is a poor judge of an error's order: the planar last level is
/// one-dimensional, so its error is one signed number whose `h³` and `h⁴`
/// terms can cancel near a given `h`, and some states are still far from
/// the asymptotic regime at the paper's period (about 0.2 % of random
/// states give a ratio below 6 there, found by CI on seed
/// 6078681478145018291: 5.93). The median of nine is below 6 only if five
/// of them are, while a first-order error gives about 4 for every state.
fn median_ratio(rng: &mut Rng, mut errors: impl FnMut(&mut Rng, f64) -> f64) -> f64 {
    const STATES: usize = 9;
    let mut ratios = [0.0; STATES];
    for r in &mut ratios {
        // The same state at both periods; the second call moves `rng` on.
        let coarse = errors(&mut rng.clone(), H);
        *r = coarse / errors(rng, 0.5 * H);
    }
    ratios.sort_by(f64::total_cmp);
    ratios[STATES / 2]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, .. ProptestConfig::default() })]

    /// The last level's `x̂` follows its own motion over a period to
    /// second order: its measured motion is taken through the period's mean
    /// projector `½ (J̄_{r,k} + J̄_{r,k+1})`, whose error per period falls
    /// like `h³` (halving the period divides it by about 8), where
    /// `J̄_{r,k} Δq` errs by the first-order share of the higher levels'
    /// motion while `P_r` turns (falls like `h²`, by 4). That share made the
    /// Justin-like level 3 drift from its reference (tests/justin_sampled).
    /// The ratio is the median over nine random states (`median_ratio`).
    #[test]
    fn the_last_level_follows_its_motion_to_second_order(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let planar = median_ratio(&mut rng, |rng, h| {
            let model = planar_model();
            let p = paper::PlanarParams::default();
            let mut ctl = paper::planar_controller::<f64>(&p, Kind::LocalTanks, h).expect("planar");
            let (q, qd) = planar_random(rng, &model, &mut ctl, Kind::LocalTanks, 1.0);
            let a = SVector::<f64, 6>::from_fn(|_, _| rng.sym(20.0));
            last_level_motion_errors!(ctl, &model, q, qd, a, 4).0
        });
        prop_assert!(planar > 6.0, "planar: median e(h) / e(h/2) = {planar}");

        let justin = median_ratio(&mut rng, |rng, h| {
            let model = justin_model();
            let mut ctl = paper::justin_controller::<f64>(
                &paper::JustinParams::default(),
                Kind::LocalTanks,
                &model,
                &paper::justin_q0(),
                h,
            )
            .expect("justin");
            let (q, qd) = justin_random(rng, &model, &mut ctl, Kind::LocalTanks, 1.0);
            let a = SVector::<f64, 17>::from_fn(|_, _| rng.sym(20.0));
            last_level_motion_errors!(ctl, &model, q, qd, a, 2).0
        });
        prop_assert!(justin > 6.0, "Justin-like: median e(h) / e(h/2) = {justin}");
    }
}

/// The booking's `V_i(x̂_k)` is the potential the last committed step
/// evaluated, kept instead of evaluated again (`State::prev_potential`): it
/// must equal the fresh evaluation, and a new reference or spring between
/// two steps must be booked with the new one on both ends (a command, not a
/// debit). Checked against controllers whose kept potential is dropped, so
/// that they evaluate it anew: tank energies, torques and unpaid debits agree
/// bit for bit.
#[test]
fn the_kept_potential_is_the_fresh_one() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.2 - 0.05 * i as f64);
    let mut c = planar(Kind::LocalTanks);
    c.reset(&model, &q0).expect("reset");
    let mut q = q0;
    for _ in 0..3 {
        c.step(&model, &q, &qd).expect("step");
        q += qd * H;
    }
    let forget = |c: &mut PlanarCtl| {
        let l = c.levels_mut();
        l.0.state.prev_potential = None;
        l.1.state.prev_potential = None;
        l.2.state.prev_potential = None;
        l.3.state.prev_potential = None;
        l.4.state.prev_potential = None;
    };
    let same = |a: &mut PlanarCtl, b: &mut PlanarCtl| {
        let oa = *a.step(&model, &q, &qd).expect("step");
        let ob = *b.step(&model, &q, &qd).expect("step");
        assert_eq!(oa.torque, ob.torque);
        for (la, lb) in oa.diagnostics.levels().iter().zip(ob.diagnostics.levels()) {
            assert_eq!((la.tank, la.unpaid), (lb.tank, lb.unpaid));
        }
    };
    // Unchanged spring and reference: kept = fresh.
    let (mut kept, mut fresh) = (c.clone(), c.clone());
    forget(&mut fresh);
    same(&mut kept, &mut fresh);
    // A new reference (level 2) and a new spring (level 3) between steps.
    let change = |c: &mut PlanarCtl| {
        let l = c.levels_mut();
        let r = *l.1.reference() + SVector::repeat(0.3);
        l.1.set_reference(r).expect("reference");
        l.2.set_spring(LinearSpring::isotropic(77.0).expect("spring"));
    };
    let (mut kept, mut fresh) = (c.clone(), c.clone());
    change(&mut kept);
    change(&mut fresh);
    forget(&mut fresh);
    same(&mut kept, &mut fresh);
}

/// Level 1 (no tank) pays a gain by softening its spring, and a new
/// reference keeps the joules it gave up, `(1 − σ₁) V₁`, not the share `σ₁`
/// (docs/tanks.md §9, "Level 1"): a softened level 1 given a far reference
/// pulls nearly at full strength, and one given a near reference not at all.
/// From rest, a jump of `q` away from the goal books the held spring's hold
/// error `½ Δxᵀ K Δx > 0`, so the spring softens; a period without motion
/// books nothing, so what the next step shows is the new reference alone.
#[test]
fn a_new_reference_keeps_the_joules_level_1_gave_up() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let zero = SVector::<f64, 6>::zeros();
    let full = |l: &crate::controller::LevelDiagnostics<f64>| l.potential / l.spring_scale;
    // (Storage booking with q̇ = 0: the gain is ΔS₁ = ΔV₁; a jump towards
    // the goal would lower it, so the jump goes the other way.)
    let jump = |ctl: &mut crate::controller::Controller<_, _, _, 6>, d: f64| {
        ctl.reset(&model, &q0).expect("reset");
        ctl.step(&model, &q0, &zero).expect("step");
        let mut q = q0;
        q[0] += d;
        (
            q,
            ctl.step(&model, &q, &zero)
                .expect("step")
                .diagnostics
                .levels[0],
        )
    };
    for far in [true, false] {
        let mut ctl = planar(Kind::LocalTanks);
        let (mut q, mut a) = jump(&mut ctl, 0.05);
        if a.spring_scale == 1.0 {
            (q, a) = jump(&mut ctl, -0.05);
        }
        assert!(
            a.spring_scale < 1.0 && a.spring_scale > 0.0,
            "σ₁ {}",
            a.spring_scale
        );
        let owed = full(&a) - a.potential;
        let x = ctl.levels().0.hierarchy().task.x;
        let r = if far {
            *ctl.levels().0.reference() * 1.5
        } else {
            x + (ctl.levels().0.reference() - x) * 1e-3
        };
        ctl.levels_mut().0.set_reference(r).expect("reference");
        let b = ctl
            .step(&model, &q, &zero)
            .expect("step")
            .diagnostics
            .levels[0];
        let v = if b.spring_scale > 0.0 { full(&b) } else { 0.0 };
        if far {
            assert!(b.spring_scale > a.spring_scale, "{a:?} -> {b:?}");
            let kept = v - b.potential;
            assert!(
                (kept - owed).abs() <= 1e-9 * (1.0 + v),
                "owed {owed}, kept {kept}"
            );
        } else {
            assert_eq!(b.spring_scale, 0.0, "{b:?}");
            assert_eq!(b.potential, 0.0);
        }
    }
}

/// Checks `τ_d,i` of `booking::debt_damping` on one level of an evaluated
/// controller against its definition: held over `H` with `M` it turns the
/// level's joint velocity `q̇_i` into `(1 − γ) q̇_i` whose kinetic energy is
/// `T_i − min(d, ρ H p0)`, and it moves no other level (`J̄_j M⁻¹ τ_d = 0`,
/// `P_r M⁻¹ τ_d = 0` on the last level `r ≠ i`).
fn check_debt_damping<const N: usize, const M: usize>(
    level: &crate::hierarchy::Level<f64, N, M>,
    others: &[SMatrix<f64, 1, N>],
    mass: &SMatrix<f64, N, N>,
    rng: &mut Rng,
) -> Result<(), TestCaseError> {
    let kinetic = level.kinetic_energy();
    let debt = kinetic * rng.uniform(0.0, 0.9);
    let p0 = rng.uniform(0.0, 2.0) * debt / H;
    let (tau, _) = crate::controller::booking::debt_damping(level, mass, debt, p0, H, 1.0);
    let removed = debt.min(16.0 * H * p0);
    let chol = mass.cholesky().expect("SPD");
    let v = level.qd_level() + chol.solve(&tau) * H;
    let end = 0.5 * v.dot(&(mass * v));
    prop_assert!(
        (end - (kinetic - removed)).abs() <= 1e-9 * kinetic,
        "T {kinetic} − {removed} vs {end}"
    );
    let dir = chol.solve(&tau) * H;
    let scale = level.qd_level().amax().max(1e-300);
    for row in others {
        prop_assert!((row * dir)[0].abs() <= 1e-9 * scale * (1.0 + row.amax()));
    }
    // A debt beyond the level's kinetic energy stops it, no more.
    let (all, _) =
        crate::controller::booking::debt_damping(level, mass, 2.0 * kinetic, 1e9, H, 1.0);
    let v = level.qd_level() + chol.solve(&all) * H;
    prop_assert!(v.amax() <= 1e-9 * scale);
    Ok(())
}

/// The rows of every level's `J̄_j` (the last level's `P_r`) except level `skip`'s.
fn rows_except<const N: usize>(
    levels: &[Vec<SMatrix<f64, 1, N>>],
    skip: usize,
) -> Vec<SMatrix<f64, 1, N>> {
    levels
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != skip)
        .flat_map(|(_, r)| r.iter().copied())
        .collect()
}

fn rows_of<const R: usize, const N: usize>(m: &SMatrix<f64, R, N>) -> Vec<SMatrix<f64, 1, N>> {
    m.row_iter().map(|r| r.into_owned()).collect()
}

/// Per planar level, the rows of its `J̄_i` (the last level's `P_r`): what
/// a torque that moves no other level leaves at zero.
fn planar_rows(c: &PlanarCtl) -> [Vec<SMatrix<f64, 1, 6>>; 5] {
    let l = c.levels();
    [
        rows_of(l.0.hierarchy().jbar()),
        rows_of(l.1.hierarchy().jbar()),
        rows_of(l.2.hierarchy().jbar()),
        rows_of(l.3.hierarchy().jbar()),
        rows_of(l.4.hierarchy().p()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// `τ_d,i` on random planar and Justin-like states, every level.
    #[test]
    fn the_debt_damping_trims_its_level_alone(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let model = planar_model();
        let mut c = planar(Kind::LocalTanks);
        let (q, qd) = planar_random(&mut rng, &model, &mut c, Kind::LocalTanks, 1.0);
        c.step(&model, &q, &qd).expect("step");
        let mass = c.dynamics().mass;
        let l = c.levels();
        let all = planar_rows(&c);
        check_debt_damping(l.0.hierarchy(), &rows_except(&all, 0), &mass, &mut rng)?;
        check_debt_damping(l.1.hierarchy(), &rows_except(&all, 1), &mass, &mut rng)?;
        check_debt_damping(l.2.hierarchy(), &rows_except(&all, 2), &mass, &mut rng)?;
        check_debt_damping(l.3.hierarchy(), &rows_except(&all, 3), &mass, &mut rng)?;
        check_debt_damping(l.4.hierarchy(), &rows_except(&all, 4), &mass, &mut rng)?;

        let model = justin_model();
        let mut c = justin(Kind::LocalTanks, &model);
        let (q, qd) = justin_random(&mut rng, &model, &mut c, Kind::LocalTanks, 1.0);
        c.step(&model, &q, &qd).expect("step");
        let mass = c.dynamics().mass;
        let l = c.levels();
        let all = [
            rows_of(l.0.hierarchy().jbar()),
            rows_of(l.1.hierarchy().jbar()),
            rows_of(l.2.hierarchy().p()),
        ];
        check_debt_damping(l.0.hierarchy(), &rows_except(&all, 0), &mass, &mut rng)?;
        check_debt_damping(l.1.hierarchy(), &rows_except(&all, 1), &mass, &mut rng)?;
        check_debt_damping(l.2.hierarchy(), &rows_except(&all, 2), &mass, &mut rng)?;
    }
}

/// The global tank's debt is its state entry below zero, `E_g − D_g`, as a
/// local tank's (docs/tanks.md §9, "A debt"): it round-trips through
/// `set_state` / `state`, the tank then holds nothing, `step` reports the
/// debt and commits it, and `reset` forgives it with the tank refilled.
#[test]
fn the_global_debt_is_the_tank_entry_below_zero() {
    let model = planar_model();
    let mut rng = Rng::new(23);
    for _ in 0..16 {
        let mut c = planar(Kind::GlobalTank);
        let (q, qd) = planar_random(&mut rng, &model, &mut c, Kind::GlobalTank, 0.5);
        let mut s = vec![0.0; c.state_len()];
        c.state(&mut s).expect("state");
        let at = s.len() - 1;
        let debt = rng.uniform(1e-6, 3.0);
        s[at] = -debt;
        c.set_state(&s).expect("a debt is a valid state");
        let mut back = vec![0.0; s.len()];
        c.state(&mut back).expect("state");
        assert_eq!(back, s);
        assert_eq!(c.global_tank().map(Tank::energy), Some(0.0));
        // The first step after set_state books nothing: the debt stays.
        let out = *c.step(&model, &q, &qd).expect("step");
        let g = out.diagnostics.global.expect("global");
        assert_eq!((g.debt, g.energy), (debt, 0.0));
        c.state(&mut back).expect("state");
        assert_eq!(back[at], -debt);
        c.reset(&model, &q).expect("reset");
        c.state(&mut back).expect("state");
        let init = c.global_tank().map(Tank::energy).expect("global");
        assert!(init > 0.0);
        assert_eq!(back[at], init);
    }
}

/// What the levels dissipate pays a debt before it refills a tank
/// (docs/tanks.md §9, "A debt"): a tank takes at most `E^max − E` of a
/// period's credit and drops the rest, so a debt paid from the refilled
/// tank would fall by at most `E^max` per period however much the levels
/// dissipate. Planar, `step` at 1 kHz in a closed RK4 loop (torque held),
/// tanks of `E^max` = 1e-5 J owing 1 J each (local tanks, levels 2–5) or
/// 1 J in all (the global tank): over 100 periods of a moving arm the
/// debt must fall by far more than the tanks could have held.
#[test]
fn a_credit_pays_the_debt_beyond_the_tanks_capacity() {
    let model = planar_model();
    let tiny = paper::TankSpec {
        init: 5e-6,
        min: 1e-6,
        max: 1e-5,
    };
    let p = paper::PlanarParams {
        tanks: [tiny; 4],
        global_tank: tiny,
        ..Default::default()
    };
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        let mut ctl = paper::planar_controller::<f64>(&p, kind, H).expect("planar");
        let mut q = paper::planar_q0::<f64>();
        let mut qd = SVector::<f64, 6>::from_fn(|i, _| 0.8 * (i as f64 - 2.5));
        ctl.reset(&model, &q).expect("reset");
        if kind == Kind::GlobalTank {
            let mut s = vec![0.0; ctl.state_len()];
            ctl.state(&mut s).expect("state");
            let at = s.len() - 1;
            s[at] = -1.0;
            ctl.set_state(&s).expect("a debt is a valid state");
        } else {
            let l = ctl.levels_mut();
            l.1.state.debt = 1.0;
            l.2.state.debt = 1.0;
            l.3.state.debt = 1.0;
            l.4.state.debt = 1.0;
        }
        let owed = |d: &crate::controller::Diagnostics<f64>| {
            d.levels().iter().map(|l| l.debt).sum::<f64>() + d.global.map_or(0.0, |g| g.debt)
        };
        let periods = 100;
        let mut first = None;
        let mut last = 0.0;
        // Kinetic energy that left the levels without a port pays debts
        // back too (a negative leak), and so do the springs: together at
        // most this much of the fall.
        let mut leaks = 0.0;
        // The springs give up potential for a debt too (summed since the
        // reset).
        let springs = |d: &crate::controller::Diagnostics<f64>| {
            d.levels().iter().map(|l| l.spring_payment).sum::<f64>()
        };
        let mut spring_first = None;
        let mut spring_last = 0.0;
        for _ in 0..periods {
            let out = *ctl.step(&model, &q, &qd).expect("step");
            let owes = owed(&out.diagnostics);
            spring_first.get_or_insert(springs(&out.diagnostics));
            spring_last = springs(&out.diagnostics);
            if first.is_some() {
                leaks += out
                    .diagnostics
                    .levels()
                    .iter()
                    .map(|l| (-l.kinetic_leak).max(0.0))
                    .sum::<f64>();
            }
            first.get_or_insert(owes);
            last = owes;
            let tau = out.torque;
            crate::model::rk4_step(&mut q, &mut qd, H, |_, q, v| {
                let mut d = crate::model::Dynamics::<f64, 6>::default();
                model.dynamics(q, v, &mut d)?;
                let chol = d
                    .mass
                    .cholesky()
                    .ok_or(Error::MassMatrixNotPositiveDefinite)?;
                Ok::<_, Error>(chol.solve(&(tau - d.coriolis * v - d.gravity)))
            })
            .expect("plant");
        }
        let first = first.unwrap_or(0.0);
        let capacity = 4.0 * periods as f64 * tiny.max;
        let given = spring_last - spring_first.unwrap_or(0.0);
        leaks += given;
        std::println!(
            "{kind:?}: owed {first:.4} J → {last:.4} J (the tanks could hold {capacity:.1e} J, leaks and springs paid at most {leaks:.4} J)"
        );
        assert!(
            first > 0.9,
            "{kind:?}: the debt is not in place ({first} J)"
        );
        assert!(
            first - last > capacity + leaks + 0.1,
            "{kind:?}: the debt fell by {} J only: not by what the levels dissipated",
            first - last
        );
    }
}

/// In continuous time (`evaluate`) a local level that owes `D_i` damps its
/// own motion by `step`'s rule as a rate over the control period `h`
/// (docs/tanks.md §9, "A debt"): `τ_d,i = −(P_d / 2T_i) M q̇_i` with
/// `P_d = min(ρ p0_i, D_i / h)`, what `step` removes per period over `h`.
/// It takes `P_d` \[W\] out of the level's kinetic energy (`q̇ᵀ τ_d,i =
/// −P_d`), the state entry `E_i − D_i` gains as much (so the debt falls up
/// to `1 + ρ` times as fast as the level's own damping alone would pay
/// it), it goes to 0 with the debt (no switch for an integrator to
/// locate), it moves no other level (`J̄_j M⁻¹ τ_d,i = 0`, `P_r M⁻¹ τ_d,i
/// = 0` on the last level), and no other rate changes. Without it a debt
/// was paid back at `p0_i` only: campaign case 101885 owed several joules
/// for half a second in continuous time that `step` paid back within 65 ms.
#[test]
fn in_continuous_time_a_level_in_debt_damps_itself() {
    let model = planar_model();
    let mut rng = Rng::new(31);
    let (lay, _) = layout(&PLANAR_DIMS, Kind::LocalTanks);
    let mut both = [false; 2];
    for k in 0..64 {
        let mut c = planar(Kind::LocalTanks);
        let (q, qd) = planar_random(&mut rng, &model, &mut c, Kind::LocalTanks, 1.0);
        let i = 1 + rng.index(4);
        let e = lay[i].and_then(|(_, e)| e).expect("a local tank");
        let mut s = vec![0.0; c.state_len()];
        c.state(&mut s).expect("state");
        let mut evaluate = |entry: f64| {
            s[e] = entry;
            c.set_state(&s).expect("set_state");
            let out = *c.evaluate(&model, &q, &qd).expect("evaluate");
            let mut r = vec![0.0; s.len()];
            c.rates(&mut r).expect("rates");
            (out, r, c.clone())
        };
        // An empty tank (`β = 0`) with and without a debt: large ones, and
        // (every fourth) one of a few µJ, below what one period removes.
        let (clear, r0, _) = evaluate(0.0);
        let debt = if k % 4 == 0 {
            rng.uniform(1e-9, 1e-5)
        } else {
            rng.uniform(1e-3, 5.0)
        };
        let (owing, r1, c1) = evaluate(-debt);
        let l = clear.diagnostics.levels()[i];
        assert_eq!(owing.diagnostics.levels()[i].debt, debt);
        assert_eq!((l.beta, l.debt), (0.0, 0.0));
        let p0 = l.tank_power;
        assert!(p0 > 0.0 && l.kinetic > 0.0, "level {} at rest", i + 1);
        let removed = (16.0 * p0).min(debt / H);
        both[usize::from(removed < 16.0 * p0)] = true;
        let dtau = owing.torque - clear.torque;
        let scale = removed + qd.abs().dot(&dtau.abs());
        assert!(
            (qd.dot(&dtau) + removed).abs() <= 1e-9 * scale,
            "level {}: q̇ᵀ τ_d = {} against −min(ρ p0, D/h) = {}",
            i + 1,
            qd.dot(&dtau),
            -removed
        );
        assert!(
            (r1[e] - r0[e] - removed).abs() <= 1e-9 * scale,
            "level {}: rate {} → {} with p0 = {p0}, D = {debt}",
            i + 1,
            r0[e],
            r1[e]
        );
        for (k, (a, b)) in r0.iter().zip(&r1).enumerate() {
            if k != e {
                assert_eq!(a, b, "rate {k} moved");
            }
        }
        let mass = c1.dynamics().mass;
        let all = planar_rows(&c1);
        let dir = mass.cholesky().expect("SPD").solve(&dtau);
        let moved = dir.amax();
        assert!(moved > 0.0, "level {}: no debt damping", i + 1);
        for row in rows_except(&all, i) {
            assert!(
                (row * dir)[0].abs() <= 1e-9 * moved * (1.0 + row.amax()),
                "level {}: moves another level by {}",
                i + 1,
                (row * dir)[0]
            );
        }
    }
    assert_eq!(both, [true, true], "both sides of min(ρ p0, D/h) drawn");
}

/// `step_with_external` takes the external torque's work out of each
/// level's kinetic leak (docs/tanks.md §9, "External work"): per level
/// `W_ext,i = τ_extᵀ Q_i Δq` with this cycle's decomposition, so the split
/// adds up to the whole, `Σ_i W_ext,i = τ_extᵀ Δq`, and the leak falls by
/// the level's share; with `τ_ext = 0` it is `step`, bit for bit; a
/// non-finite `τ_ext` is refused and changes nothing.
#[test]
fn the_external_torque_is_a_port_of_the_booking() {
    let model = planar_model();
    let mut rng = Rng::new(41);
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        for _ in 0..16 {
            let mut c = planar(kind);
            let (q, qd) = planar_random(&mut rng, &model, &mut c, kind, 1.0);
            c.step(&model, &q, &qd).expect("step");
            let dq = SVector::<f64, 6>::from_fn(|_, _| rng.sym(1e-3));
            let (q1, qd1) = (q + dq, qd + SVector::from_fn(|_, _| rng.sym(0.05)));
            let tau = SVector::<f64, 6>::from_fn(|_, _| rng.sym(5.0));
            let plain = *c.clone().step(&model, &q1, &qd1).expect("step");
            let zero = *c
                .clone()
                .step_with_external(&model, &q1, &qd1, &SVector::zeros())
                .expect("step");
            assert_eq!(plain, zero, "τ_ext = 0 is step");
            let mut told = c.clone();
            let with = *told
                .step_with_external(&model, &q1, &qd1, &tau)
                .expect("step");
            let whole = tau.dot(&dq);
            let split: f64 = with
                .diagnostics
                .levels()
                .iter()
                .map(|l| l.external_work)
                .sum();
            assert!(
                (split - whole).abs() <= 1e-12 * (1.0 + tau.abs().dot(&dq.abs())),
                "{kind:?}: Σ W_ext,i = {split} against τ_extᵀ Δq = {whole}"
            );
            for (a, b) in plain
                .diagnostics
                .levels()
                .iter()
                .zip(with.diagnostics.levels())
            {
                assert_eq!(a.external_work, 0.0);
                assert!((a.kinetic_leak - b.external_work - b.kinetic_leak).abs() <= 1e-12);
            }
            // Refused, nothing changes: the next step books as if it had
            // not been called.
            let mut bad = tau;
            bad[2] = f64::NAN;
            let mut refused = c.clone();
            assert_eq!(
                refused
                    .step_with_external(&model, &q1, &qd1, &bad)
                    .map(|_| ()),
                Err(Error::NonFinite(Quantity::ExternalTorque))
            );
            let again = *refused
                .step_with_external(&model, &q1, &qd1, &tau)
                .expect("step");
            assert_eq!(again, with);
        }
    }
}

/// A controller with a momentum observer (`set_observer`) books in `step`
/// what a firmware gets by running the same observer on its own
/// (`MomentumObserver::update` with the torque the last step returned) and
/// telling `step_with_external` the estimate beyond its dead band
/// (`external_torque`): bit for bit, on a closed loop
/// of the planar arm under a constant external torque, local and global
/// tanks, filtered and not. After a failed step the observer starts afresh
/// (estimate 0, the torque held before it being unknown); an observer of
/// another period is refused.
#[test]
fn a_controller_with_an_observer_books_its_estimate() {
    use crate::model::rk4_step;
    use crate::observer::MomentumObserver;
    let model = planar_model();
    let ext = SVector::<f64, 6>::from([0.8, -0.5, 0.3, 0.2, -0.1, 0.05]);
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        for gain in [f64::INFINITY, 100.0] {
            let obs = MomentumObserver::<f64, 6>::new(gain, 0.05, H).expect("observer");
            let mut inside = planar(kind);
            let mut outside = planar(kind);
            let q0 = paper::planar_q0::<f64>();
            inside.reset(&model, &q0).expect("reset");
            outside.reset(&model, &q0).expect("reset");
            inside.set_observer(Some(obs.clone())).expect("observer");
            let mut own = obs.clone();
            let (mut q, mut qd) = (q0, SVector::<f64, 6>::from_fn(|i, _| 0.2 - 0.05 * i as f64));
            let mut held = SVector::zeros();
            let mut booked = 0.0;
            for k in 0..300 {
                let a = *inside.step(&model, &q, &qd).expect("step");
                own.update(&model, &q, &qd, &held).expect("update");
                let estimate = *own.external_torque();
                let b = *outside
                    .step_with_external(&model, &q, &qd, &estimate)
                    .expect("step");
                assert_eq!(a, b, "{kind:?}, K_O {gain}, step {k}");
                assert_eq!(
                    inside.observer().map(|o| *o.external_torque()),
                    Some(estimate)
                );
                booked += a
                    .diagnostics
                    .levels()
                    .iter()
                    .map(|l| l.external_work)
                    .sum::<f64>();
                held = a.torque;
                rk4_step(&mut q, &mut qd, H, |_, q, qd| {
                    let mut acc = SVector::zeros();
                    model
                        .forward_dynamics(q, qd, &held, &ext, &mut acc)
                        .map(|_| acc)
                })
                .expect("plant");
            }
            assert!(booked.abs() > 1e-6, "{kind:?}: booked {booked} J");
            // A failed step; the next one books nothing and restarts the
            // observer.
            let mut bad = q;
            bad[1] = f64::NAN;
            assert!(inside.step(&model, &bad, &qd).is_err());
            let after = *inside.step(&model, &q, &qd).expect("step");
            assert_eq!(
                inside.observer().map(|o| *o.estimate()),
                Some(SVector::zeros())
            );
            assert!(after
                .diagnostics
                .levels()
                .iter()
                .all(|l| l.external_work == 0.0));
        }
    }
    let mut c = planar(Kind::LocalTanks);
    let other = MomentumObserver::<f64, 6>::new(100.0, 0.0, 2.0 * H).expect("observer");
    assert_eq!(
        c.set_observer(Some(other)),
        Err(Error::InvalidParameter {
            site: Site::Observer,
            field: Field::Period
        })
    );
    assert!(c.observer().is_none());
}
