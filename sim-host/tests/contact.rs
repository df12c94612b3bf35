//! The contact claims on MuJoCo (docs/contact.md), feature `mujoco`:
//! `cargo test --release -p phic-sim --features mujoco --test contact`
//! (after `eval "$(bash sim-host/mujoco/setup.sh)"`).
#![cfg(feature = "mujoco")]
#![allow(clippy::expect_used, clippy::unwrap_used)]

use phic::paper::Kind;
use phic_sim::mujoco::contact::{
    self, cross_check, ContactRun, ContactScenario, CosimOptions, SCENARIOS,
};

fn run(cs: &ContactScenario, kind: Kind, substeps: usize, rate: Option<f64>) -> ContactRun {
    run_with(cs, kind, substeps, rate, &[])
}

/// [`run`] with overrides of the robot's scenario (`--set` syntax).
fn run_with(
    cs: &ContactScenario,
    kind: Kind,
    substeps: usize,
    rate: Option<f64>,
    sets: &[String],
) -> ContactRun {
    contact::run(
        cs,
        kind,
        &CosimOptions {
            substeps,
            duration: None,
            rate,
            sets: sets.to_vec(),
        },
    )
    .expect("co-simulation")
}

/// `max_t |a(t) − b(t)|` over the common control instants of two runs
/// (`b` may have a finer control grid: every `ratio`-th sample).
fn max_diff(a: &ContactRun, b: &ContactRun, f: fn(&contact::ContactSample) -> f64) -> f64 {
    let ratio = ((b.samples.len() - 1) / (a.samples.len() - 1)).max(1);
    a.samples
        .iter()
        .zip(b.samples.iter().step_by(ratio))
        .map(|(x, y)| {
            assert!((x.t - y.t).abs() < 1e-9);
            (f(x) - f(y)).abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn mujoco_dynamics_agree_with_phic() {
    // Property: MuJoCo integrates the controller's model: at random states
    // its mass matrix (mj_fullM) and bias force (qfrc_bias = C q̇ + g) agree
    // with phic's M and C q̇ + g to 1e-9 relative (a wrong placement, axis,
    // inertia convention or nesting in the MJCF gives errors of order 1).
    for (name, (m, b)) in [
        (
            "panda",
            cross_check(phic_sim::run::panda_desc().unwrap(), 100, 7).unwrap(),
        ),
        (
            "planar",
            cross_check(&phic::model::PLANAR_ARM, 100, 7).unwrap(),
        ),
    ] {
        eprintln!("{name}: |dM|/|M| = {m:.2e}, |db|/max(|b|,1) = {b:.2e}");
        assert!(m <= 1e-9, "{name}: mass matrix differs by {m:e}");
        assert!(b <= 1e-9, "{name}: bias force differs by {b:e}");
    }
}

#[test]
fn the_work_of_mujocos_forces_closes_the_energy_balance() {
    // Property: the environment's work W_env computed from MuJoCo's contact
    // forces (qfrc_constraint) and applied forces, with the motor work,
    // accounts for the robot's mechanical energy change up to the
    // integrator's first-order error: halving dt at least 1.6x shrinks
    // the balance error (a sign error or a missing force in W_env leaves an
    // error of the size of W_env, which does not shrink).
    for name in ["panda-impact", "panda-elbow", "planar-wall"] {
        let cs = contact::scenario(name).unwrap();
        let coarse = run(&cs, Kind::LocalTanks, 4, None).figures();
        let fine = run(&cs, Kind::LocalTanks, 8, None).figures();
        let env = coarse.max_given.abs().max(coarse.final_env_work.abs());
        eprintln!(
            "{name}: balance error {:.2e} J (dt/2: {:.2e} J), |W_env| up to {env:.2e} J",
            coarse.max_balance_error, fine.max_balance_error
        );
        assert!(env > 1e-3, "{name}: the environment does work");
        assert!(
            fine.max_balance_error * 1.6 <= coarse.max_balance_error,
            "{name}: balance error does not shrink with dt"
        );
    }
}

/// The engine and sampling errors of `generated(t)` of a controller on a
/// scenario: `(max generated, tolerance, engine part, sampling part)`.
///
/// The engine part is measured by halving MuJoCo's step (4 → 8 steps per
/// period): `e_dt = max_t |g_dt(t) − g_dt/2(t)|` bounds the first-order
/// error of `g_dt` (times 2: `g_dt − g_0 ≈ 2 (g_dt − g_dt/2)`). The
/// sampling part — the firmware law's torque held over `h` — by halving the
/// control period as well: `e_h` likewise from `h` and `h/2`. The tolerance
/// is `2 e_dt + 2 e_h + 1e-9 J`.
///
/// A positive `max generated` must moreover be a discretisation effect: it
/// shrinks (by a quarter at least) when `h` and `dt` are halved.
fn judged(cs: &ContactScenario, kind: Kind, sets: &[String]) -> (f64, f64, f64, f64) {
    let base = run_with(cs, kind, 4, None, sets);
    let fine_dt = run_with(cs, kind, 8, None, sets);
    let fine_h = run_with(cs, kind, 4, Some(2000.0), sets);
    let g = |x: &contact::ContactSample| x.generated;
    let e_dt = max_diff(&base, &fine_dt, g);
    // The h/2 run also has dt/2: remove the engine part.
    let e_h = (max_diff(&base, &fine_h, g) - e_dt).max(0.0);
    let tol = 2.0 * e_dt + 2.0 * e_h + 1e-9;
    let (g0, g1) = (base.figures().max_generated, fine_h.figures().max_generated);
    if kind != Kind::Classical && g0 > 1e-12 {
        eprintln!(
            "{} {}: max generated {g0:.3e} J, with h/2 and dt/2 {g1:.3e} J",
            cs.name,
            kind.name()
        );
        assert!(
            g1 <= 0.75 * g0,
            "{} {}: {g0:e} J does not shrink with h ({g1:e} J)",
            cs.name,
            kind.name()
        );
    }
    (g0, tol, e_dt, e_h)
}

#[test]
fn tank_controllers_are_passive_at_the_contact_port_and_classical_is_not() {
    // Property (the claim of the issue): with local tanks (and with the
    // global tank) the energy robot and controller give to the environment
    // never exceeds their initial storage plus what the environment put in,
    // S(t) − S(0) ≤ ∫ q̇ᵀ τ_ext dt for all t, up to the measured engine and
    // sampling errors — in every contact scenario. The classical law breaks
    // it in panda-release (taking the wall away after a push) by far more
    // than those errors: the test would fail if the tank bookkeeping or the
    // work accounting were wrong in either direction. Both with the
    // environment's torque told to the booking (`step_with_external`),
    // without (`step`, a firmware without torque sensing), and with a
    // momentum observer's estimate told instead (whose errors the booking
    // trusts: a run would show them as generated energy).
    let unsensed = ["external_torque_known=false".to_string()];
    let observed = [unsensed[0].clone(), "observer_gain=100".to_string()];
    for (sets, label) in [
        (&[][..], ""),
        (&unsensed[..], "(no torque sensing)"),
        (&observed[..], "(observer, K_O = 100/s)"),
    ] {
        for cs in SCENARIOS.iter() {
            for kind in [Kind::LocalTanks, Kind::GlobalTank] {
                let (g, tol, e_dt, e_h) = judged(cs, kind, sets);
                eprintln!(
                    "{:<15} {:<9} {label} max generated {g:+.2e} J, tolerance {tol:.2e} J (engine {e_dt:.1e}, sampling {e_h:.1e})",
                    cs.name,
                    kind.name(),
                );
                assert!(
                    g <= tol,
                    "{} {} {label}: generated {g:e} J > {tol:e} J",
                    cs.name,
                    kind.name()
                );
            }
        }
    }
    let cs = contact::scenario("panda-release").unwrap();
    let (g, tol, _, _) = judged(&cs, Kind::Classical, &[]);
    eprintln!("panda-release classical: max generated {g:+.3e} J, tolerance {tol:.2e} J");
    assert!(
        g > 100.0 * tol && g > 0.5,
        "classical generated only {g:e} J"
    );
}

#[test]
fn the_observers_energy_balance_follows_the_environments_work() {
    // Property: a firmware without torque sensing whose momentum observer
    // is confirmed by the energy balance of phic's model (docs/observer.md
    // §1) sees in that balance the environment's work in MuJoCo, up to
    // MuJoCo's own energy error: `|Σ W_bal − W_env| ≤ 1.1 max |H − H(0) −
    // W_motor − W_env| + 1e-6 J` in every scenario (measured: equal to the
    // engine's error to 3 digits, 1.5e-3 J on panda-elbow, 0.17 J on
    // panda-impact). A balance with a wrong sign, a missing potential or a
    // torque other than the one held would stray by the environment's work
    // itself (0.06–5 J).
    let observed = [
        "external_torque_known=false".to_string(),
        "observer_gain=100".to_string(),
    ];
    for cs in SCENARIOS.iter() {
        let r = run_with(cs, Kind::LocalTanks, 4, None, &observed);
        let f = r.figures();
        eprintln!(
            "{:<15} W_env {:+.3e} J: balance off by {:.3e} J, engine {:.3e} J, taken back {:.3e} J",
            cs.name,
            f.final_env_work,
            f.max_observer_balance_error,
            f.max_balance_error,
            f.observer_unconfirmed
        );
        assert!(
            f.final_env_work.abs() > 1e-2,
            "{}: nothing to observe",
            cs.name
        );
        assert!(
            f.max_observer_balance_error <= 1.1 * f.max_balance_error + 1e-6,
            "{}: the balance strays by {} J, the engine's error is {} J",
            cs.name,
            f.max_observer_balance_error,
            f.max_balance_error
        );
    }
}

#[test]
fn no_contact_scenario_makes_a_tank_controller_unstable() {
    // Property: in every scenario the tank controllers' runs stay finite,
    // never need the fallback torque, keep the kinetic energy below the
    // energy available (initial storage plus the environment's largest
    // input), and come (nearly) to rest: the final kinetic energy is below
    // 5 % of the largest (a diverging or oscillating run fails one of them).
    for cs in SCENARIOS.iter() {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let r = run(cs, kind, 4, None);
            let f = r.figures();
            let input = r.samples.iter().map(|x| x.work.env()).fold(0.0, f64::max);
            assert!(f.finite, "{} {}", cs.name, kind.name());
            assert_eq!(f.fallback_cycles, 0, "{} {}", cs.name, kind.name());
            assert!(
                f.max_kinetic <= f.initial_storage + input + 1e-6,
                "{} {}: T up to {} J",
                cs.name,
                kind.name(),
                f.max_kinetic
            );
            assert!(
                f.final_kinetic <= 0.05 * f.max_kinetic,
                "{} {}: final T {} J of {} J",
                cs.name,
                kind.name(),
                f.final_kinetic,
                f.max_kinetic
            );
        }
    }
}

#[test]
fn contact_command_writes_csv_json_and_figures() {
    // Property: `phic-sim contact <scenario>` writes one CSV per controller
    // with a row every 10 ms and the energy columns, a summary.json naming
    // the engine, the time steps and each controller's figures, and the two
    // figures in PNG and SVG (a missing file or column fails).
    let dir = std::env::temp_dir().join(format!("phic-contact-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    phic_sim::cli::execute(
        <phic_sim::cli::Cli as clap::Parser>::try_parse_from([
            "phic-sim",
            "contact",
            "panda-release",
            "--engine",
            "mujoco",
            "--duration",
            "0.2",
            "--out",
            dir.to_str().unwrap(),
        ])
        .unwrap(),
    )
    .unwrap();
    for kind in ["classical", "local", "global"] {
        let text = std::fs::read_to_string(dir.join(format!("{kind}.csv"))).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        for col in [
            "t[s]",
            "S[J]",
            "W_env[J]",
            "generated[J]",
            "F_contact[N]",
            "V_3[J]",
            "tau_7",
        ] {
            assert!(
                header.split(',').any(|h| h == col),
                "{kind}: no column {col}"
            );
        }
        assert_eq!(lines.count(), 21, "{kind}: rows at 0, 10, …, 200 ms");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scenario"], "panda-release");
    assert_eq!(summary["mujoco_timestep_s"], 0.00025);
    assert!(summary["engine"]
        .as_str()
        .unwrap()
        .contains("MuJoCo 3.17.0"));
    for kind in ["classical", "local", "global"] {
        assert!(summary["controllers"][kind]["max_generated_J"].is_number());
    }
    let path =
        |summary: &serde_json::Value| summary["controller_path"].as_str().unwrap().to_string();
    assert!(
        path(&summary).starts_with("Controller::step_with_external"),
        "{}",
        path(&summary)
    );
    let font = std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").exists()
        || std::env::var("PHIC_SIM_FONT").is_ok();
    if font {
        for f in ["energy.png", "energy.svg", "scene.png", "scene.svg"] {
            assert!(dir.join(f).exists(), "no {f}");
        }
    }
    // `--set` overrides the robot's scenario after the contact scenario's
    // own: a firmware without torque sensing runs `step`; an unknown field
    // is an error naming it.
    let parse = |extra: &[&str]| {
        let mut args = vec![
            "phic-sim",
            "contact",
            "panda-elbow",
            "--duration",
            "0.05",
            "--no-plots",
        ];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", dir.to_str().unwrap()]);
        <phic_sim::cli::Cli as clap::Parser>::try_parse_from(args).unwrap()
    };
    phic_sim::cli::execute(parse(&["--set", "external_torque_known=false"])).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert!(
        path(&summary).starts_with("Controller::step (no torque sensing"),
        "{}",
        path(&summary)
    );
    phic_sim::cli::execute(parse(&[
        "--set",
        "external_torque_known=false",
        "--set",
        "observer_gain=100",
    ]))
    .unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert!(
        path(&summary).contains("booking its estimate (K_O = 100 1/s"),
        "{}",
        path(&summary)
    );
    // An observer stands in for torque sensing: asked for beside it, it is
    // an error that says so.
    let err = phic_sim::cli::execute(parse(&["--set", "observer_gain=100"])).unwrap_err();
    assert!(
        format!("{err:#}").contains("external_torque_known = false"),
        "{err:#}"
    );
    let err = phic_sim::cli::execute(parse(&["--set", "no_such_field=1"])).unwrap_err();
    assert!(format!("{err:#}").contains("no_such_field"), "{err:#}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unstable_engine_state_is_an_error_not_a_silent_reset() {
    // Property: MuJoCo resets a state with a non-finite or huge acceleration
    // to qpos0 and goes on; the engine reports it as an error instead (a
    // silent reset would make q jump and spoil every energy figure).
    use phic_sim::mujoco::engine::Engine;
    use phic_sim::mujoco::mjcf::{self, Contact, Integrator};
    let desc = &phic::model::PLANAR_ARM;
    let xml = mjcf::mjcf(
        desc,
        "t",
        &Contact::default(),
        1e-4,
        Integrator::ImplicitFast,
    );
    let mut e = Engine::<6>::new(&xml, desc.bodies.map(|b| b.name)).unwrap();
    let q = nalgebra::SVector::<f64, 6>::from_column_slice(&phic::model::planar::Q0);
    e.set_state(&q, &nalgebra::SVector::zeros());
    assert!(e.step(&nalgebra::SVector::repeat(1.0), 4).is_ok());
    assert_eq!(e.bad_state_warnings(), 0);
    let err = e
        .step(&nalgebra::SVector::repeat(f64::NAN), 1)
        .expect_err("a NaN torque gives a bad acceleration");
    assert!(format!("{err}").contains("unstable"), "{err}");
}

/// Largest and final distance (m) of the hand from where it started.
fn hand_excursion(r: &ContactRun) -> (f64, f64) {
    let h0 = r.samples[0].hand;
    let d = |x: &contact::ContactSample| {
        (0..3)
            .map(|i| (x.hand[i] - h0[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let max = r.samples.iter().map(d).fold(0.0, f64::max);
    (max, r.samples.last().map_or(f64::NAN, d))
}

#[test]
fn a_push_on_the_elbow_does_not_make_the_hand_let_go() {
    // Property: in `panda-elbow` (30 N on the elbow for 1 s, the hand
    // holding its position) the tank controllers, told the environment's
    // joint torque as a torque-sensing firmware is
    // (`Controller::step_with_external`), book the push's work as the
    // environment's, not as energy their hold generated: the hand spring
    // (level 1) keeps its strength, so the hand yields about as much as
    // under the classical law (within 10 % of its excursion) and returns to
    // its reference once the push ends (within 0.1 mm). Was red: the loop
    // called `step`, the booking charged level 1 with the push's 0.45 J,
    // its spring gave itself up (`σ_1 = 0`) and the hand stayed 2.9 mm off.
    //
    // The same holds for a firmware without torque sensing that tells the
    // booking a momentum observer's estimate instead (`phic::observer`,
    // unfiltered and at K_O = 100/s); told nothing, the hand stays 2.9 mm
    // off (docs/contact.md, "Without torque sensing").
    let firmwares: [&[&str]; 3] = [
        &[],
        &["external_torque_known=false", "observer_gain=inf"],
        &["external_torque_known=false", "observer_gain=100"],
    ];
    for sets in firmwares {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let cs = contact::scenario("panda-elbow").expect("scenario");
        let (classical, _) = hand_excursion(&run(&cs, Kind::Classical, 4, None));
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let r = run_with(&cs, kind, 4, None, &sets);
            let (max, last) = hand_excursion(&r);
            assert!(
                (max - classical).abs() <= 0.1 * classical,
                "{} {sets:?}: the hand moved {max} m, classical {classical} m",
                kind.name()
            );
            assert!(
                last <= 1e-4,
                "{} {sets:?}: the hand ends {last} m off",
                kind.name()
            );
            let spring = r
                .samples
                .iter()
                .map(|x| x.level_potential[0])
                .fold(0.0, f64::max);
            assert!(
                spring > 1e-3,
                "{} {sets:?}: level 1 stored at most {spring} J",
                kind.name()
            );
        }
        // The planar arm pushed on link 4 (`planar-elbow`) goes on to its
        // goal: its TCP ends within 5 mm of where the classical law ends it
        // (was 61 mm from it: level 1's spring had given itself up).
        let cs = contact::scenario("planar-elbow").expect("scenario");
        let end = |r: &ContactRun| r.samples.last().map(|x| x.hand).expect("samples");
        let classical = end(&run(&cs, Kind::Classical, 4, None));
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let tcp = end(&run_with(&cs, kind, 4, None, &sets));
            let off = (0..3)
                .map(|i| (tcp[i] - classical[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                off <= 5e-3,
                "{} {sets:?}: the TCP ends {off} m from the classical's",
                kind.name()
            );
        }
    }
}
