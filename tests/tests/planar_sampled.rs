//! Sampled mode (firmware `step`, torques held): the order-h energy of
//! sampling shrinks with the period and stays below the classical controller's.

use phic::paper::Kind;
use phic_sim::output::figures;
use phic_sim::run;
use phic_sim::scenario::{Mode, Scenario};

fn figs(kind: Kind, rate: f64) -> phic_sim::output::Figures {
    let mut sc = Scenario::load("planar", None, &[]).expect("scenario");
    sc.mode = Mode::Sampled;
    sc.rate = rate;
    sc.duration = 4.0; // the transients are over by 3 s
    figures(&run::run(&sc, kind, false).expect("run"))
}

#[test]
fn sampling_energy_shrinks_with_the_period() {
    let classical = figs(Kind::Classical, 1000.0);
    let level_sum =
        |f: &phic_sim::output::Figures| f.level_energy_generated[1..].iter().sum::<f64>();
    let (l1, l4) = (
        figs(Kind::LocalTanks, 1000.0),
        figs(Kind::LocalTanks, 4000.0),
    );
    let (g1, g4) = (
        figs(Kind::GlobalTank, 1000.0),
        figs(Kind::GlobalTank, 4000.0),
    );
    println!(
        "local level rises: 1 kHz {:?}, 4 kHz {:?}; global total: 1 kHz {:e}, 4 kHz {:e}",
        l1.level_energy_generated,
        l4.level_energy_generated,
        g1.energy_generated,
        g4.energy_generated
    );
    // Local tanks: the level storages' rise (sum over levels 2-5) shrinks ~4×
    // (measured 0.046 J -> 0.0116 J).
    let ratio = level_sum(&l1) / level_sum(&l4);
    assert!(
        ratio > 3.0 && ratio < 6.0,
        "local tanks: 1 kHz / 4 kHz = {ratio}"
    );
    for i in 1..5 {
        assert!(
            l1.level_energy_generated[i] < 0.2 * classical.level_energy_generated[i],
            "local level {} rise {} vs classical {}",
            i + 1,
            l1.level_energy_generated[i],
            classical.level_energy_generated[i]
        );
    }
    // Global tank: the total's rise shrinks at least ~4× and stays far below
    // the classical total rise.
    assert!(g1.energy_generated / g4.energy_generated > 3.0);
    assert!(g1.energy_generated < 0.01 * classical.energy_generated);
    assert!(l1.energy_generated < 0.02 * classical.energy_generated);
}

#[test]
fn sampled_gravity_adds_its_own_error() {
    // Holding g(q_k) instead of compensating inside the plant is another
    // order-h error source; it must not break the run, and it is reported.
    // (Sampled gravity needs sampled mode: the scenario check refuses it in
    // continuous mode, where it would be ignored.)
    let sets = ["gravity=\"sampled\"".into(), "mode=\"sampled\"".into()];
    let mut sc = Scenario::load("planar", None, &sets).expect("scenario");
    assert_eq!(sc.mode, Mode::Sampled);
    sc.duration = 2.0;
    let f = figures(&run::run(&sc, Kind::LocalTanks, false).expect("run"));
    println!(
        "local tanks, sampled gravity: {:?}",
        f.level_energy_generated
    );
    assert!(f.final_task_error[0] < 1e-2);
}
