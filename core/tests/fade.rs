//! Fading a level out and back in (docs/singularities.md): the mode switch
//! moves kinetic energy between levels and creates none; the local tanks
//! pay what their level receives.

use nalgebra::SVector;
use phic::controller::MAX_LEVELS;
use phic::error::{Field, Site};
use phic::model::planar::planar_arm;
use phic::paper::{planar_controller, planar_q0, FirstLevelFade, Kind, PlanarParams, TankSpec};
use phic::Error;

use phic::testing::Rng;

/// A configuration within 0.3 of the start and joint velocities within ±2.
fn random_state(rng: &mut Rng) -> (SVector<f64, 6>, SVector<f64, 6>) {
    let q = planar_q0::<f64>() + SVector::<f64, 6>::from_fn(|_, _| 0.3 * rng.uniform(-1.0, 1.0));
    let qd = SVector::<f64, 6>::from_fn(|_, _| 2.0 * rng.uniform(-1.0, 1.0));
    (q, qd)
}

#[test]
fn a_mode_switch_moves_kinetic_energy_and_the_tanks_pay_for_it() {
    let arm = planar_arm::<f64>().expect("arm");
    let mut rng = Rng::new(7);
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        for _ in 0..50 {
            // A band above every ordinary conditioning: every fadeable level
            // (2–4) is told to fade out at once.
            let p = PlanarParams {
                fade: Some([0.999, 0.9999]),
                ..PlanarParams::default()
            };
            let mut ctl = planar_controller::<f64>(&p, kind, 1e-3).expect("controller");
            let (q, qd) = random_state(&mut rng);
            ctl.reset(&arm, &q).expect("reset");
            // Random tank levels: some can pay, some cannot.
            let mut s = vec![0.0; ctl.state_len()];
            ctl.state(&mut s).expect("state");
            let before = *ctl.evaluate(&arm, &q, &qd).expect("law");
            let n = s.len();
            if kind == Kind::LocalTanks {
                for e in s[n - 4..].iter_mut() {
                    *e *= 0.5 * (1.0 + rng.uniform(-1.0, 1.0));
                }
            }
            let before = if kind == Kind::LocalTanks {
                ctl.set_state(&s).expect("set");
                *ctl.evaluate(&arm, &q, &qd).expect("law")
            } else {
                before
            };
            let switched = ctl.update_modes(&arm, &q, &qd, &mut s).expect("modes");
            let after = ctl.output().diagnostics;
            // The levels above the faded ones are not disturbed: the torque
            // change lies in their null space, J_1 M⁻¹ Δτ = 0 (level 1
            // stays; levels 2–4 faded).
            let dtau = ctl.output().torque - before.torque;
            let m = ctl.dynamics().mass;
            let chol = m.cholesky().expect("M is SPD");
            let j1 = *ctl.levels().0.hierarchy().jbar();
            let acc = j1 * chol.solve(&dtau);
            let scale = (j1 * chol.solve(&before.torque)).norm() + 1.0;
            assert!(acc.norm() <= 1e-9 * scale, "{kind:?}: J_1 M⁻¹ Δτ = {acc}");
            let active = ctl.active_levels();
            assert!(switched >= 1, "{kind:?}: nothing switched");
            assert_eq!(switched, active.iter().filter(|a| !**a).count());
            let d0 = &before.diagnostics;
            // Σ T_i = ½ q̇ᵀ M q̇ in either mode: the switch creates no
            // kinetic energy.
            let tol = 1e-12 * (1.0 + d0.kinetic);
            assert!((after.kinetic - d0.kinetic).abs() <= tol);
            // The total storage does not rise.
            assert!(after.storage <= d0.storage + tol, "{kind:?}");
            for (i, (a, b)) in after.levels().iter().zip(d0.levels()).enumerate() {
                // A faded level owns no motion; it only damps what falls to
                // the last level (its port power is dissipative).
                if !a.active {
                    assert_eq!(a.kinetic, 0.0);
                    assert!(a.port_power <= 0.0);
                    assert!((1..=3).contains(&i), "level {} faded", i + 1);
                }
                if kind == Kind::LocalTanks {
                    // A level's storage rises at most by what its tank
                    // could not pay, and the tanks stay in [0, E^max].
                    assert!(
                        a.storage <= b.storage + a.unpaid_transfer + tol,
                        "level {}: {} -> {} (unpaid {})",
                        i + 1,
                        b.storage,
                        a.storage,
                        a.unpaid_transfer
                    );
                    if let Some(e) = a.tank {
                        assert!(e >= 0.0);
                    }
                    // What the tank could not pay, the spring paid: only a
                    // spring with nothing left to give (V = 0) leaves some
                    // unpaid.
                    assert!(
                        a.unpaid_transfer <= tol || a.potential <= tol,
                        "level {}: unpaid {} while V = {}",
                        i + 1,
                        a.unpaid_transfer,
                        a.potential
                    );
                    assert!(a.spring_payment >= 0.0);
                    // What neither paid the level owes (docs/singularities.md
                    // §3): net of the debt its storage does not rise, the
                    // debt came from this switch's unpaid rest and stands
                    // only on an empty tank.
                    assert!(
                        a.storage - a.debt <= b.storage - b.debt + tol,
                        "level {}: S − D {} -> {}",
                        i + 1,
                        b.storage - b.debt,
                        a.storage - a.debt
                    );
                    assert!(a.debt >= 0.0 && a.debt <= a.unpaid_transfer + tol);
                    if a.debt > 0.0 {
                        assert_eq!(a.tank, Some(0.0), "level {} owes", i + 1);
                    }
                }
            }
            // The state written back holds the paid tanks.
            let mut s2 = vec![0.0; n];
            ctl.state(&mut s2).expect("state");
            assert_eq!(s, s2);
        }
    }
}

/// Level 1 may fade too, as a tank level (docs/singularities.md §2,
/// "Level 1"): faded out, it hands its kinetic energy to the levels below,
/// which are then decomposed with `P = I`, and its storage (its spring at the
/// anchor `x̂_1`) stays put; faded back in, it takes kinetic energy again,
/// which its tank (local tanks) or the global tank pays. The total storage
/// never rises, nor (local tanks) any level's storage net of its debt.
#[test]
fn level_1_fades_out_and_back_in_and_pays_what_it_receives() {
    let arm = planar_arm::<f64>().expect("arm");
    let mut rng = Rng::new(11);
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        for case in 0..40 {
            // Out: a band above every ordinary conditioning. In: one below.
            let out = case % 2 == 0;
            let band = if out { [0.999, 0.9999] } else { [0.001, 0.002] };
            let p = PlanarParams {
                fade_first: Some(FirstLevelFade {
                    band,
                    drift_gain: 10.0,
                    tank: TankSpec {
                        init: 0.4,
                        min: 0.04,
                        max: 0.4,
                    },
                }),
                ..PlanarParams::default()
            };
            let mut ctl = planar_controller::<f64>(&p, kind, 1e-3).expect("controller");
            let (q, qd) = random_state(&mut rng);
            ctl.reset(&arm, &q).expect("reset");
            if !out {
                // Level 1 out (no transfer: only the mode), to come back.
                let mut modes = [true; MAX_LEVELS];
                modes[0] = false;
                ctl.set_active_levels(&modes).expect("level 1 may fade");
            }
            let mut s = vec![0.0; ctl.state_len()];
            ctl.state(&mut s).expect("state");
            if kind == Kind::LocalTanks {
                // Level 1's tank (after its x̂_1) sometimes nearly empty.
                let e1 = 2;
                s[e1] *= 0.5 * (1.0 + rng.uniform(-1.0, 1.0));
                ctl.set_state(&s).expect("set");
            }
            let before = *ctl.evaluate(&arm, &q, &qd).expect("law");
            let d0 = before.diagnostics;
            assert_eq!(d0.levels()[0].active, out);
            let switched = ctl.update_modes(&arm, &q, &qd, &mut s).expect("modes");
            assert_eq!(switched, 1, "{kind:?}: level 1 alone switches");
            let after = ctl.output().diagnostics;
            let l1 = after.levels()[0];
            assert_eq!(l1.active, !out);
            let tol = 1e-12 * (1.0 + d0.kinetic);
            assert!(
                (after.kinetic - d0.kinetic).abs() <= tol,
                "Σ T_i = ½ q̇ᵀ M q̇"
            );
            if out {
                assert_eq!(l1.kinetic, 0.0);
                assert!(l1.port_power <= 0.0, "a faded level only damps");
                // It keeps its spring at x̂_1 and its tank; only T_1 left.
                let b = d0.levels()[0];
                assert!((l1.storage - (b.storage - b.kinetic)).abs() <= tol);
                // Level 2 now sees the whole joint space: P_2 = I, and it
                // owns all of its task velocity (w_2 = 0).
                let l2 = ctl.levels().1.hierarchy();
                assert_eq!(l2.p(), &nalgebra::SMatrix::<f64, 6, 6>::identity());
                assert_eq!(l2.w().norm(), 0.0);
            } else {
                assert!(l1.kinetic > 0.0);
            }
            assert!(after.storage - after.global.map_or(0.0, |g| g.debt) <= d0.storage + tol);
            if kind == Kind::LocalTanks {
                for (i, (a, b)) in after.levels().iter().zip(d0.levels()).enumerate() {
                    assert!(
                        a.storage - a.debt <= b.storage - b.debt + tol,
                        "level {}: S − D {} -> {}",
                        i + 1,
                        b.storage - b.debt,
                        a.storage - a.debt
                    );
                }
                if !out {
                    // Level 1 paid its kinetic energy: from its tank down to
                    // E^min (0.04 J), then from its spring, then from what
                    // the tank holds below E^min; the rest it owes.
                    let (a, b) = (after.levels()[0], d0.levels()[0]);
                    let (e0, e1) = (b.tank.expect("tank"), a.tank.expect("tank"));
                    let spare = (e0 - 0.04).max(0.0);
                    if a.kinetic <= spare {
                        assert!((e0 - e1 - a.kinetic).abs() <= tol, "E_1 {e0} -> {e1}");
                    }
                    let paid = e0 - e1 + a.spring_payment + a.debt;
                    assert!(
                        (paid - a.kinetic).abs() <= tol,
                        "T_1 = {} paid {paid} (E_1 {e0} -> {e1})",
                        a.kinetic
                    );
                }
            }
        }
    }
}

/// Continuous time: a level's debt is its tank's state entry below zero,
/// `E_i − D_i` (docs/singularities.md §3). It round-trips through
/// `set_state` / `state`, the tank's switching functions are measured at
/// it, `project_state` keeps it, and the law evaluated at it keeps the
/// clutch open (`β_i = 0`) with `Ė_i = p0_i + min(ρ p0_i, D_i / h) ≥ 0`
/// (its own damping and the debt damping, `ρ = 16`, docs/tanks.md §9) —
/// also with `E^min = 0`,
/// where the tank at `E = 0` would otherwise slide with `β_eq > 0` and
/// track with energy it owes.
#[test]
fn a_level_in_debt_pays_it_back_before_it_tracks() {
    let arm = planar_arm::<f64>().expect("arm");
    let mut rng = Rng::new(11);
    for frac in [0.0, 0.1] {
        let mut p = PlanarParams::default();
        for t in p.tanks.iter_mut() {
            t.min = frac * t.max;
        }
        let e_min = p.tanks[1].min;
        let mut ctl = planar_controller::<f64>(&p, Kind::LocalTanks, 1e-3).expect("controller");
        for _ in 0..20 {
            let (q, qd) = random_state(&mut rng);
            ctl.reset(&arm, &q).expect("reset");
            let mut s = vec![0.0; ctl.state_len()];
            ctl.state(&mut s).expect("state");
            // Level 3 (x̂_2, E_2, x̂_3, E_3: entry 3) owes D; the others keep
            // their tanks.
            let debt = rng.uniform(1e-6, 2.0);
            s[3] = -debt;
            ctl.set_state(&s).expect("a debt is a valid state");
            let mut back = vec![0.0; s.len()];
            ctl.state(&mut back).expect("state");
            assert_eq!(back, s);
            let out = *ctl.evaluate(&arm, &q, &qd).expect("law");
            let l3 = &out.diagnostics.levels()[2];
            assert_eq!(l3.debt, debt);
            assert_eq!(l3.tank, Some(0.0));
            assert_eq!(l3.beta, 0.0, "E^min {e_min}: a level in debt tracks");
            assert!(l3.tank_rate >= 0.0 && l3.tank_rate == l3.tank_power);
            let mut r = vec![0.0; s.len()];
            ctl.rates(&mut r).expect("rates");
            assert_eq!(
                r[3], l3.tank_rate,
                "the debt is paid by its damping and the debt damping"
            );
            // Level 3's switching functions are those of E − D: the clutch's
            // E − E^min is first crossed once the debt is paid.
            let mut g = [0.0; phic::controller::MAX_SWITCHES];
            ctl.switching(&mut g);
            assert_eq!(g[2], -debt - e_min);
            assert_eq!(g[3], -debt - p.tanks[1].max);
            // An overshoot below 0 is owed, not forgiven.
            let mut projected = s.clone();
            ctl.project_state(&mut projected).expect("project");
            assert_eq!(projected[3], -debt);
        }
    }
}

#[test]
fn a_faded_level_stays_out_below_its_band() {
    let arm = planar_arm::<f64>().expect("arm");
    // Fade out at any conditioning below 0.999; come back above 0.9995
    // (never at these states): the level stays out.
    let p = PlanarParams {
        fade: Some([0.999, 0.9995]),
        ..PlanarParams::default()
    };
    let mut ctl = planar_controller::<f64>(&p, Kind::LocalTanks, 1e-3).expect("controller");
    let q = planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_element(0.5);
    ctl.reset(&arm, &q).expect("reset");
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    assert!(ctl.update_modes(&arm, &q, &qd, &mut s).expect("modes") >= 1);
    assert_eq!(ctl.update_modes(&arm, &q, &qd, &mut s).expect("modes"), 0);
    // The sampled path keeps the mode too, and a faded level only dissipates.
    let out = ctl.step(&arm, &q, &qd).expect("step");
    let faded: Vec<usize> = (0..5)
        .filter(|&i| !out.diagnostics.levels()[i].active)
        .collect();
    assert!(!faded.is_empty());
    for i in faded {
        assert!(out.diagnostics.levels()[i].port_power <= 0.0);
    }
}

#[test]
fn bad_fade_bands_are_refused_and_only_fadeable_levels_can_be_set_inactive() {
    for band in [[0.5, 0.1], [0.0, 0.1], [0.1, 1.5], [f64::NAN, 0.5]] {
        let p = PlanarParams {
            fade: Some(band),
            ..PlanarParams::default()
        };
        let e = planar_controller::<f64>(&p, Kind::LocalTanks, 1e-3).err();
        assert_eq!(
            e,
            Some(Error::InvalidParameter {
                site: Site::Level(2),
                field: Field::Fade
            }),
            "{band:?}"
        );
    }
    let mut ctl =
        planar_controller::<f64>(&PlanarParams::default(), Kind::LocalTanks, 1e-3).expect("ctl");
    let mut modes = [true; MAX_LEVELS];
    modes[2] = false;
    assert_eq!(
        ctl.set_active_levels(&modes),
        Err(Error::InvalidParameter {
            site: Site::Level(3),
            field: Field::Fade
        })
    );
    assert!(ctl.active_levels().iter().all(|a| *a));
}

#[test]
fn torque_limits_that_do_not_bind_keep_the_free_motion_damping() {
    // A faded level's damping of the motion that falls to the last level is
    // part of the commanded torque; limits far from binding change nothing.
    use phic::controller::TorqueLimits;
    let arm = planar_arm::<f64>().expect("arm");
    let p = PlanarParams {
        fade: Some([0.999, 0.9995]),
        ..PlanarParams::default()
    };
    let q = planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.7 - 0.3 * i as f64);
    let mut torques = Vec::new();
    for limited in [false, true] {
        let mut ctl = planar_controller::<f64>(&p, Kind::LocalTanks, 1e-3).expect("controller");
        ctl.reset(&arm, &q).expect("reset");
        if limited {
            let big = SVector::<f64, 6>::from_element(1e9);
            ctl.set_torque_limits(Some(TorqueLimits::new(big, None).expect("limits")));
        }
        let out = ctl.step(&arm, &q, &qd).expect("step");
        let faded: Vec<f64> = out
            .diagnostics
            .levels()
            .iter()
            .filter(|l| !l.active)
            .map(|l| l.port_power)
            .collect();
        assert!(
            !faded.is_empty() && faded.iter().any(|p| *p < 0.0),
            "{faded:?}"
        );
        torques.push(out.torque);
    }
    let diff = (torques[1] - torques[0]).norm();
    assert!(
        diff <= 1e-12 * torques[0].norm(),
        "limits changed the torque by {diff}"
    );
}
