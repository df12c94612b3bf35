//! Justin-like scenario in sampled mode (1 kHz and 250 Hz, four reference
//! steps), docs/tanks.md §9: with the measured booking a tank level's
//! storage rises only by what its tank could not pay. The paper's tanks
//! (29)–(31) start empty, so early in each transient the kinetic leak of the
//! held torques can exceed what the level's damping has put in; that unpaid
//! energy is reported, and it is far below what the Euler tank generates.

use phic::paper::Kind;
use phic_sim::output::figures;
use phic_sim::run;
use phic_sim::scenario::Scenario;

#[test]
fn justin_sampled_generates_only_what_it_reports() {
    for rate in [1000.0, 250.0] {
        let load = |acc: &str| {
            let sets = [
                "mode=\"sampled\"".to_string(),
                format!("rate={rate}"),
                format!("accounting=\"{acc}\""),
            ];
            Scenario::load("justin", None, &sets).expect("scenario")
        };
        let euler = figures(&run::run(&load("euler"), Kind::LocalTanks, false).expect("run"));
        let r = run::run(&load("storage"), Kind::LocalTanks, false).expect("run");
        let f = figures(&r);
        let mut unpaid = [0.0; 3];
        for s in &r.samples {
            for (u, l) in unpaid.iter_mut().zip(&s.levels) {
                *u += l.unpaid;
            }
        }
        println!(
            "justin {rate} Hz local: rises euler {:?} storage {:?} unpaid {unpaid:?}; \
             final errors euler {:?} storage {:?}",
            euler.level_energy_generated,
            f.level_energy_generated,
            euler.final_task_error,
            f.final_task_error
        );
        for (i, (rise, unpaid)) in f
            .level_energy_generated
            .iter()
            .zip(&unpaid)
            .enumerate()
            .skip(1)
        {
            assert!(
                *rise <= unpaid + 1e-9,
                "{rate} Hz level {}: rise {rise} > unpaid {unpaid}",
                i + 1
            );
        }
        // The booking removes most of what the Euler tank generates (level 2:
        // measured 0.095 J -> 0.0087 J at 1 kHz, 0.85 J -> 0.074 J at 250 Hz).
        assert!(f.level_energy_generated[1] < 0.2 * euler.level_energy_generated[1]);
        // Level 1 (no tank) still tracks.
        assert!(f.final_task_error[0] < 1e-3);

        let g = run::run(&load("storage"), Kind::GlobalTank, false).expect("run");
        let gf = figures(&g);
        let gu: f64 = g.samples.iter().map(|s| s.global_unpaid).sum();
        let s1 = gf.level_energy_generated[0];
        println!(
            "justin {rate} Hz global: total rise {:e}, unpaid {gu:e}, level-1 rise {s1:e}",
            gf.energy_generated
        );
        // The total rises by at most the unpaid debits plus level 1's own
        // rise (level 1 has no tank).
        assert!(gf.energy_generated <= gu + s1 + 1e-9);
    }
}
