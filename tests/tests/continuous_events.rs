//! Continuous mode with error control and events (issue 10, items 2 and 5):
//! the tanks keep their thresholds exactly, the figures converge with the
//! tolerances, local tanks keep every level passive within the integration
//! error, and runs that cannot be integrated say why.

use phic::paper::{Kind, PlanarController};
use phic::testing::Rng;
use phic_sim::output::figures;
use phic_sim::run::{self, Run};
use phic_sim::scenario::{PlanarSection, Scenario, Tank};
use phic_sim::sim::{simulate, simulate_with_stats, Hooks, Sample};

fn planar(sets: &[String]) -> Scenario {
    Scenario::load("planar", None, sets).expect("planar scenario")
}

/// Runs the planar scenario; returns the run and the accepted steps.
fn go(sc: &Scenario, kind: Kind) -> Result<(Run, usize), String> {
    let (plant, mut ctl, q0) = run::planar_setup(sc, kind).expect("setup");
    let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
    let hooks = Hooks {
        events: &mut none,
        observer: None,
        progress: None,
        sink: None,
    };
    simulate_with_stats(&plant, &mut ctl, q0, &run::options(sc), hooks)
        .map(|(samples, stats)| {
            (
                Run {
                    kind,
                    samples,
                    step_times: vec![],
                },
                stats.accepted,
            )
        })
        .map_err(|e| format!("{e:#}"))
}

/// Item 5 of the issue: in the default planar run with local tanks (and
/// with the global tank) no tank that started at or above `E^min` is ever
/// below it — exactly, no tolerance. The level-2 tank does reach its
/// threshold and slides on it (Filippov clutch `0 < β < 1`, `E = E^min`
/// bitwise) instead of chattering across it.
#[test]
fn tanks_never_cross_their_threshold() {
    let sc = planar(&[]);
    let p = sc.planar.as_ref().expect("planar table");
    let (local, _) = go(&sc, Kind::LocalTanks).expect("local run");
    let mut sliding = 0;
    for (i, t) in p.tanks.iter().enumerate() {
        let level = i + 1;
        assert!(t.init >= t.min);
        for s in &local.samples {
            let e = s.levels[level].tank.expect("local tank");
            assert!(
                e >= t.min,
                "level {} tank {e} below E^min {} at t = {}",
                level + 1,
                t.min,
                s.t
            );
            if e == t.min && s.levels[level].beta > 0.0 && s.levels[level].beta < 1.0 {
                sliding += 1;
            }
        }
    }
    println!("samples sliding on E^min with 0 < β < 1: {sliding}");
    assert!(sliding > 10, "the level-2 tank slides on its threshold");
    let (global, _) = go(&sc, Kind::GlobalTank).expect("global run");
    for s in &global.samples {
        let e = s.global_tank.expect("global tank");
        assert!(e >= p.global_tank.min, "global tank {e} at t = {}", s.t);
    }
}

/// Log-uniform in `[a, b]`.
fn log_uniform(r: &mut Rng, a: f64, b: f64) -> f64 {
    (a.ln() + (b.ln() - a.ln()) * r.unit()).exp()
}

/// The planar scenario (4 s) with random but reasonable parameters: gains
/// `K ∈ [5, 200]`, `D ∈ [0.2, 12]`, drift gains `[1, 20]` (log-uniform),
/// local tanks `E^max ∈ [0.01, 0.6]` J starting full with `E^min` 2–30 % of
/// it, the global tank their sums.
fn random_scenario(seed: u64) -> Scenario {
    let mut sc = planar(&["duration=4.0".to_string()]);
    let mut r = Rng::new(seed);
    let p = sc.planar.as_mut().expect("planar table");
    for i in 0..5 {
        p.stiffness[i] = log_uniform(&mut r, 5.0, 200.0);
        p.damping[i] = log_uniform(&mut r, 0.2, 12.0);
    }
    for g in p.drift_gain.iter_mut() {
        *g = log_uniform(&mut r, 1.0, 20.0);
    }
    let tanks = [(); 4].map(|_| {
        let max = log_uniform(&mut r, 0.01, 0.6);
        ((0.02 + 0.28 * r.unit()) * max, max)
    });
    full_tanks(p, tanks);
    sc
}

/// Local tanks `(E^min, E^max)` that start full, the global tank their sums.
fn full_tanks(p: &mut PlanarSection, tanks: [(f64, f64); 4]) {
    for (t, (min, max)) in p.tanks.iter_mut().zip(tanks) {
        *t = Tank {
            init: max,
            min,
            max,
        };
    }
    let sum = |f: fn(&Tank) -> f64| p.tanks.iter().map(f).sum::<f64>();
    p.global_tank = Tank {
        init: sum(|t| t.init),
        min: sum(|t| t.min),
        max: sum(|t| t.max),
    };
}

/// What a run at the scenario's tolerances and at half of them says.
enum Outcome {
    /// Both finished: largest change of a figure, largest level rise, scale.
    Converged { change: f64, rise: f64, scale: f64 },
    /// A run stopped at a singularity of the hierarchy (message).
    Singular(String),
}

/// The tolerance scale of a run: `10 · atol · (accepted steps)` \[J\]. Each
/// accepted step may leave a local error of order `atol` in every entry of
/// the state, the tank energies among them (in J); the errors add at most
/// linearly, and the factor 10 covers the root-mean-square norm over the
/// state (√20 ≈ 4.5) and the gap between the estimated fourth-order error
/// and the propagated fifth-order solution.
fn compare(sc: &Scenario, kind: Kind) -> Outcome {
    let mut fine = sc.clone();
    fine.rtol *= 0.5;
    fine.atol *= 0.5;
    let (a, b) = (go(sc, kind), go(&fine, kind));
    let (a, steps, b) = match (a, b) {
        (Ok((a, steps)), Ok((b, _))) => (a, steps, b),
        (Err(e), _) | (_, Err(e)) => {
            // Honest errors only: the time, and the singular level or the
            // tanks sliding on their thresholds.
            assert!(
                e.contains(" at t = ")
                    && (e.contains("near a singularity") || e.contains("E_min: with the paper's")),
                "a run failed without naming a singularity or a sliding tank: {e}"
            );
            return Outcome::Singular(e);
        }
    };
    let (fa, fb) = (figures(&a), figures(&b));
    let mut change = (fa.energy_generated - fb.energy_generated).abs();
    for (x, y) in fa
        .level_energy_generated
        .iter()
        .zip(&fb.level_energy_generated)
    {
        change = change.max((x - y).abs());
    }
    let rise = fa
        .level_energy_generated
        .iter()
        .chain([&fa.energy_generated])
        .fold(0.0f64, |m, v| m.max(*v));
    Outcome::Converged {
        change,
        rise,
        scale: 10.0 * sc.atol * steps as f64,
    }
}

/// Halving the tolerances changes `energy_generated` and every
/// `level_energy_generated` by less than the tolerance scale, and with local
/// tanks no level's storage (nor the total) rises by more than that scale:
/// on the default planar scenario (classical and local tanks) and on seeded
/// random parameter sets. Random runs in which a level passes an algorithmic
/// singularity (its conditioning falls by orders of magnitude) must stop
/// with the "near a singularity" error instead; they are counted.
#[test]
fn figures_converge_and_levels_stay_passive() {
    let sc = planar(&[]);
    for kind in [Kind::Classical, Kind::LocalTanks] {
        let Outcome::Converged {
            change,
            rise,
            scale,
        } = compare(&sc, kind)
        else {
            panic!("the default scenario has no singularity");
        };
        println!("default {kind:?}: change {change:.1e} J, largest rise {rise:.3e} J, scale {scale:.1e} J");
        assert!(
            change < scale,
            "{kind:?}: figures change by {change:e} > {scale:e}"
        );
        if kind == Kind::LocalTanks {
            assert!(
                rise < scale,
                "local tanks: a storage rises by {rise:e} > {scale:e}"
            );
        }
    }
    let mut singular = Vec::new();
    let mut converged = 0;
    for seed in 1..=14 {
        match compare(&random_scenario(seed), Kind::LocalTanks) {
            Outcome::Converged {
                change,
                rise,
                scale,
            } => {
                println!("seed {seed}: change {change:.1e} J, largest rise {rise:.1e} J, scale {scale:.1e} J");
                assert!(
                    change < scale,
                    "seed {seed}: figures change by {change:e} > {scale:e}"
                );
                assert!(
                    rise < scale,
                    "seed {seed}: a storage rises by {rise:e} > {scale:e}"
                );
                converged += 1;
            }
            Outcome::Singular(e) => {
                println!("seed {seed}: {e}");
                singular.push(seed);
            }
        }
    }
    println!("{converged} random runs converged; stopped at a singular level or a sliding tank: seeds {singular:?}");
    assert!(converged >= 8, "most random runs integrate");
}

/// With these parameters (drawn as seed 10 by an earlier generator of this
/// file) three local tanks (levels 2, 4, 5) slide on `E^min` at once near
/// t = 1.12 s while level 4 drifts towards an algorithmic singularity, and
/// level 4's sliding clutch falls towards 0 (`β_eq ≈ 1e-6`): the error
/// control needs steps of ~1e-10 s (below `min_step = 1e-12` s with a step
/// budget of 200 000). The stop says that tanks slid on their thresholds and
/// names them; it used to say "too stiff". With a fade band for the levels
/// that may fade, the run integrates (6 557 steps) and generates nothing;
/// with a 0.003 J clutch ramp as well, too.
#[test]
fn a_sliding_regime_stall_names_the_sliding_tanks() {
    let mut sc = planar(&["duration=4.0".to_string()]);
    let p = sc.planar.as_mut().expect("planar table");
    p.stiffness = [35.091362, 5.7034544, 31.838773, 105.79158, 6.0599345];
    p.damping = [0.41585106, 0.48765459, 10.078353, 1.2643603, 10.406504];
    p.drift_gain = [9.6848829, 1.2364078, 3.3052892, 2.4180334];
    let tanks = [
        (0.0054199135, 0.024461599),
        (0.037129772, 0.12993804),
        (0.0040861778, 0.035616699),
        (0.0028015592, 0.079778187),
    ];
    full_tanks(p, tanks);
    assert_eq!(p.clutch_ramp, 0.0);
    let e = go(&sc, Kind::LocalTanks).expect_err("stalls");
    println!("{e}");
    assert!(
        e.contains("max_steps = 2000")
            && e.contains("level 4's tank")
            && e.contains("slid on their thresholds E_min")
            && e.contains("clutch_ramp")
            && !e.contains("too stiff"),
        "{e}"
    );
    for ramp in [0.0, 0.003] {
        let mut sc = sc.clone();
        let p = sc.planar.as_mut().expect("planar table");
        p.fade = Some([1e-2, 5e-2]);
        p.clutch_ramp = ramp;
        let (run, steps) = go(&sc, Kind::LocalTanks).expect("integrates");
        let generated = figures(&run).energy_generated;
        println!("clutch ramp {ramp} J, fade band: {steps} steps, generated {generated:e} J");
        assert!(
            generated < 1e-9,
            "clutch ramp {ramp} J: generated {generated:e} J"
        );
    }
}

/// Every sample goes to the sink (and none is collected), the same samples
/// as collected without a sink; a failing run says when and why.
#[test]
fn sink_and_honest_errors() {
    let sc = planar(&["duration=0.5".to_string()]);
    let (collected, _) = go(&sc, Kind::LocalTanks).expect("run");
    let (plant, mut ctl, q0) = run::planar_setup(&sc, Kind::LocalTanks).expect("setup");
    let mut got: Vec<Sample> = Vec::new();
    let mut sink = |s: &Sample| -> anyhow::Result<()> {
        got.push(s.clone());
        Ok(())
    };
    let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
    let returned = simulate(
        &plant,
        &mut ctl,
        q0,
        &run::options(&sc),
        Hooks {
            events: &mut none,
            observer: None,
            progress: None,
            sink: Some(&mut sink),
        },
    )
    .expect("run with sink");
    assert!(returned.is_empty());
    assert_eq!(got.len(), 501);
    assert_eq!(got, collected.samples);

    // A step cap of one attempt per control period cannot be met.
    let sc = planar(&["duration=0.5".to_string(), "max_steps=1".to_string()]);
    let e = go(&sc, Kind::LocalTanks).expect_err("stalls");
    println!("{e}");
    assert!(
        e.starts_with("simulation stalled at t = ") && e.contains("max_steps = 1"),
        "{e}"
    );
}
