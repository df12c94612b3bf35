//! Sect. V-A (Table I, planar arm) in continuous time: the paper's claims on
//! energy and hierarchy (docs/experiments.md §1), measured against the integrator's error.

use nalgebra::SVector;
use phic::paper::{Kind, PlanarController};
use phic_sim::output::{figures, Figures};
use phic_sim::run::{self, Run};
use phic_sim::scenario::Scenario;
use phic_sim::sim::{free_motion_energy_error, simulate, Hooks, Observation, Plant};

fn scenario() -> Scenario {
    Scenario::load("planar", None, &[]).expect("planar scenario")
}

/// Largest relative residual of `Λ_i v̇_i + μ_ii v_i = F_i` over levels 1–4.
fn hierarchy_residual(o: &Observation<6>, ctl: &PlanarController<f64>) -> f64 {
    let c = ctl.dynamics().coriolis;
    let l = ctl.levels();
    let mut worst: f64 = 0.0;
    macro_rules! check {
        ($lv:expr) => {{
            let h = $lv.hierarchy();
            let (lambda, zt) = (h.lambda().expect("Λ_i"), h.zt().expect("Z_iᵀ"));
            let v = h.jbar() * o.qd;
            let vd = h.jbar() * o.qdd + h.jbar_dot() * o.qd;
            let mu = zt.transpose() * c * zt - lambda * h.jbar_dot() * zt;
            let lhs = lambda * vd + mu * v;
            let f = $lv.force();
            // Relative to the terms' size, with a 1e-6 floor: near rest the
            // forces are ~1e-9 and the residual is pure roundoff (~1e-14).
            let scale = f.norm() + (lambda * vd).norm() + (mu * v).norm() + 1e-6;
            worst = worst.max((lhs - f).norm() / scale);
        }};
    }
    check!(l.0);
    check!(l.1);
    check!(l.2);
    check!(l.3);
    worst
}

/// Runs one controller for 10 s with the integrator tolerances scaled by
/// `tol` (1: the scenario's), checking the hierarchy every 20 ms.
fn run_checked(kind: Kind, tol: f64) -> (Run, f64) {
    let mut sc = scenario();
    sc.rtol *= tol;
    sc.atol *= tol;
    let (plant, mut ctl, q0) = run::planar_setup(&sc, kind).expect("setup");
    let mut worst: f64 = 0.0;
    let mut obs = |o: &Observation<6>, c: &PlanarController<f64>| {
        if ((o.t * 1000.0).round() as i64) % 20 == 0 {
            worst = worst.max(hierarchy_residual(o, c));
        }
    };
    let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
    let samples = simulate(
        &plant,
        &mut ctl,
        q0,
        &run::options(&sc),
        Hooks {
            events: &mut none,
            observer: Some(&mut obs),
            progress: None,
            sink: None,
        },
    )
    .expect("simulation");
    (
        Run {
            kind,
            samples,
            step_times: vec![],
        },
        worst,
    )
}

#[test]
fn integrator_conserves_free_motion_energy() {
    // τ = 0, gravity off: ½ q̇ᵀ M q̇ is conserved by the plant; RK4 at 1 kHz
    // over 5 s from a brisk initial velocity (≈ 2 J) keeps it to 1e-7
    // relative (measured: 1.3e-8, i.e. ~3e-8 J; RK4 drifts linearly in time).
    let plant = Plant::new(&phic::model::PLANAR_ARM).expect("plant");
    let q0 = SVector::from_column_slice(&phic::model::planar::Q0);
    let qd0 = SVector::<f64, 6>::from_column_slice(&[0.3, 1.0, -0.8, 0.5, 0.7, -1.2]);
    let err = free_motion_energy_error(&plant.free, q0, qd0, 1e-3, 5000).expect("free motion");
    assert!(err < 1e-7, "relative energy drift {err:e}");
    let justin = Plant::new(&phic::model::JUSTIN).expect("justin");
    let q0 = SVector::from_column_slice(&phic::model::JUSTIN_Q0);
    let qd0 = SVector::<f64, 17>::from_fn(|i, _| 0.3 * ((i as f64) * 0.7).sin());
    println!("planar: relative drift {err:e}");
    let err = free_motion_energy_error(&justin.free, q0, qd0, 1e-3, 1000).expect("free motion");
    println!("justin: relative drift {err:e}");
    assert!(err < 1e-7, "Justin: relative energy drift {err:e}");
}

fn rises(f: &Figures) -> [f64; 4] {
    [
        f.level_energy_generated[1],
        f.level_energy_generated[2],
        f.level_energy_generated[3],
        f.level_energy_generated[4],
    ]
}

#[test]
fn planar_table1_energy_and_hierarchy() {
    let (classical, res_c) = run_checked(Kind::Classical, 1.0);
    let (local, res_l) = run_checked(Kind::LocalTanks, 1.0);
    let (global, res_g) = run_checked(Kind::GlobalTank, 1.0);
    let (fc, fl, fg) = (figures(&classical), figures(&local), figures(&global));

    // The integration error budget, measured: the local-tank run with 10×
    // tighter tolerances (rtol, atol). Whatever a level storage rises by at
    // the scenario's tolerances beyond what it does at the tighter ones is
    // integrator error; the budget is the rise itself, bounded below 1e-3 of
    // the classical rise of the same level.
    let (local2, _) = run_checked(Kind::LocalTanks, 0.1);
    let fl2 = figures(&local2);
    let (rc, rl, rl2) = (rises(&fc), rises(&fl), rises(&fl2));
    println!("classical rises {rc:?}, total {:e}", fc.energy_generated);
    println!(
        "local rises {rl:?}, at 10x tighter tolerances {rl2:?}, total {:e}",
        fl.energy_generated
    );
    println!("global total {:e}", fg.energy_generated);
    println!("hierarchy residuals {res_c:e} {res_l:e} {res_g:e}");

    // Classical: energy generated on the total and on levels 2-5 (docs/experiments.md §1
    // reference: 0.055 J total, 0.418, 0.270, 0.040, 0.007 J).
    assert!(
        (fc.energy_generated - 0.055).abs() < 1e-3,
        "classical total rise {}",
        fc.energy_generated
    );
    for (got, want) in rc.iter().zip([0.418, 0.270, 0.040, 0.007]) {
        assert!(
            (got - want).abs() < 1e-3,
            "classical level rise {got} vs {want}"
        );
    }
    // Local tanks: within the integration budget, ≥ 1000× below classical.
    for i in 0..4 {
        let budget = 1e-3 * rc[i];
        assert!(
            rl[i] < budget,
            "local level {} rise {} > budget {budget}",
            i + 2,
            rl[i]
        );
        // The rise is integrator error: it does not grow when the
        // tolerances tighten.
        assert!(
            rl2[i] <= rl[i] * 1.01 + 1e-12,
            "local level {} rise grows with finer tolerances",
            i + 2
        );
    }
    assert!(fl.energy_generated < 1e-3 * fc.energy_generated && fl.energy_generated < 1e-9);
    // Global tank: the total never rises (beyond 1e-9 J), levels may.
    assert!(
        fg.energy_generated < 1e-9,
        "global total rise {}",
        fg.energy_generated
    );
    assert!(
        rises(&fg)[0] > 0.1,
        "global tank: level 2 behaves like the classical one"
    );

    // The hierarchy holds in all three: relative residual of the level
    // dynamics below 1e-6 (measured ≤ 1.6e-8, roundoff amplified by the
    // level inertias; a broken decoupling gives residuals of order 1).
    for r in [res_c, res_l, res_g] {
        assert!(r < 1e-6, "hierarchy residual {r:e}");
    }

    // Convergence of the feasible levels 1-4 after 10 s. Observed final errors:
    // ≤ 4e-10 m (1), 4e-11 rad (2), 4e-6 rad (3), 7e-5 m (4); the slow level-4
    // tail (q_1 acts in the null space of three levels) sets the 1e-3 bound.
    for f in [&fc, &fl, &fg] {
        let e = &f.final_task_error;
        assert!(e[0] < 1e-6 && e[1] < 1e-6, "levels 1-2 final errors {e:?}");
        assert!(e[2] < 1e-4 && e[3] < 1e-3, "levels 3-4 final errors {e:?}");
    }
}
