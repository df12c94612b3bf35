//! Sect. V-B (Justin-like upper body, four step transients), continuous mode.

use phic::paper::Kind;
use phic_sim::output::figures;
use phic_sim::run;
use phic_sim::scenario::Scenario;

#[test]
fn justin_steps() {
    let sc = Scenario::load("justin", None, &[]).expect("scenario");
    let runs: Vec<_> = Kind::ALL
        .iter()
        .map(|&k| run::run(&sc, k, false).expect("run"))
        .collect();
    let f: Vec<_> = runs.iter().map(figures).collect();
    let (c, l, g) = (&f[0], &f[1], &f[2]);
    for (r, x) in runs.iter().zip(&f) {
        println!("{:?}: {:?}", r.kind, x);
    }
    assert_eq!(runs[0].kind, Kind::Classical);
    // Classical: active intervals (the total storage rises between steps, by
    // 17.7 J measured) and a large level-3 potential (max T_3 + V_3 ≈ 37 J).
    assert!(
        c.energy_generated > 1.0,
        "classical total rise {}",
        c.energy_generated
    );
    let v3_max = |r: &run::Run| {
        r.samples
            .iter()
            .map(|s| s.levels[2].potential)
            .fold(0.0, f64::max)
    };
    assert!(v3_max(&runs[0]) > 10.0);
    // Both tank controllers: no energy generated (integration error only:
    // measured 0 J and 9e-6 J against 17.7 J).
    assert!(
        l.energy_generated < 1e-4,
        "local total rise {}",
        l.energy_generated
    );
    assert!(
        g.energy_generated < 1e-4,
        "global total rise {}",
        g.energy_generated
    );
    // Level-2 deviations small (paper: < 0.031 rad; measured 0.002 and 0.035
    // rad for our steps), level-3 deviations large (measured 1.1 and 0.7 rad).
    assert!(l.max_deviation[1] < 0.05 && g.max_deviation[1] < 0.05);
    assert!(l.max_deviation[2] > 0.3 && g.max_deviation[2] > 0.3);
    // The global tank tracks level 3 at least as well as the local tanks
    // (time-averaged level-3 task error).
    let mean3 = |r: &run::Run| {
        r.samples
            .iter()
            .map(|s| s.levels[2].task_error)
            .sum::<f64>()
            / r.samples.len() as f64
    };
    let (ml, mg) = (mean3(&runs[1]), mean3(&runs[2]));
    println!("mean level-3 task error: local {ml}, global {mg}");
    assert!(mg <= ml, "global {mg} vs local {ml}");
}
