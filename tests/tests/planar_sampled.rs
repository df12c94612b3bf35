//! Sampled mode (firmware `step`, torques held over the period, plant
//! integrated in between), docs/tanks.md §7–9.
//!
//! With the default measured booking (`accounting = "storage"`) a tank level's
//! storage `S_i = T_i + V_i + E_i`, measured at the samples, never rises by
//! more than the debits its tank could not pay (reported as `unpaid`); with
//! the paper's Euler tank (`accounting = "euler"`) the held torques generate
//! energy of order `h`.

use phic::paper::Kind;
use phic_sim::output::{figures, Figures};
use phic_sim::run;
use phic_sim::scenario::{Mode, Scenario};

/// Figures, the per-level sum of unpaid debits \[J\] and the global tank's.
fn sampled(kind: Kind, rate: f64, accounting: &str) -> (Figures, Vec<f64>, f64) {
    let sets = [format!("accounting=\"{accounting}\"")];
    let mut sc = Scenario::load("planar", None, &sets).expect("scenario");
    sc.mode = Mode::Sampled;
    sc.rate = rate;
    sc.duration = 4.0; // the transients are over by 3 s
    let r = run::run(&sc, kind, false).expect("run");
    let mut unpaid = vec![0.0; 5];
    let mut global = 0.0;
    for s in &r.samples {
        for (u, l) in unpaid.iter_mut().zip(&s.levels) {
            *u += l.unpaid;
        }
        global += s.global_unpaid;
    }
    (figures(&r), unpaid, global)
}

/// Local tanks at 1 kHz and 250 Hz: no tank ever fails to pay and no tank
/// level's storage rises by more than 1e-6 J (rounding: measured ≤ 7e-16 J);
/// the paper's Euler tank generates energy (the bug the booking removes).
/// With `x̂` integrated by Euler inside the booking, the level-5 tank ran
/// empty at 250 Hz and level 5 rose by 3.7e-3 J (docs/tanks.md §9).
/// Global tank: the total storage rises only by level 1's reported gains.
#[test]
fn measured_booking_generates_nothing() {
    for rate in [1000.0, 250.0] {
        let (euler, _, _) = sampled(Kind::LocalTanks, rate, "euler");
        let (f, unpaid, _) = sampled(Kind::LocalTanks, rate, "storage");
        println!(
            "{rate} Hz local tanks: level rises euler {:?} storage {:?}, unpaid {:?}; \
             final task errors euler {:?} storage {:?}",
            euler.level_energy_generated,
            f.level_energy_generated,
            unpaid,
            euler.final_task_error,
            f.final_task_error
        );
        // Euler: the held torque generates energy on level 2 (measured
        // 0.031 J at 1 kHz, 0.12 J at 250 Hz).
        assert!(euler.level_energy_generated[1] > 1e-2);
        for (i, &rise) in f.level_energy_generated.iter().enumerate().skip(1) {
            assert!(rise <= 1e-6, "{rate} Hz level {}: rise {rise}", i + 1);
        }
        assert!(unpaid.iter().skip(1).all(|&u| u == 0.0), "{unpaid:?}");
        // Level 1 has no tank: its hold error of the first periods (from
        // rest, far from its goal) was reported as its unpaid debit
        // (8.3e-10 J at 1 kHz, 2.1e-7 J at 250 Hz); its spring now softens
        // by as much (docs/tanks.md §9, "Level 1"), and nothing is left.
        let s1 = f.level_energy_generated[0];
        assert!(s1 <= 1e-12 && unpaid[0] == 0.0, "{s1} {unpaid:?}");
        // Tracking still works: level 1 converges as with the Euler tank.
        assert!(f.final_task_error[0] < 1e-3, "{:?}", f.final_task_error);

        let (ge, _, _) = sampled(Kind::GlobalTank, rate, "euler");
        let (g, gunpaid, gu) = sampled(Kind::GlobalTank, rate, "storage");
        println!(
            "{rate} Hz global tank: total rise euler {:e} storage {:e} (unpaid {gu:e}); \
             final task errors euler {:?} storage {:?}",
            ge.energy_generated, g.energy_generated, ge.final_task_error, g.final_task_error
        );
        assert!(ge.energy_generated > 1e-4);
        assert_eq!(gu, 0.0);
        assert!(
            g.energy_generated <= 1e-6,
            "total rise {}",
            g.energy_generated
        );
        // What the total gained (7.8e-10 J at 1 kHz, 2.0e-7 J at 250 Hz)
        // was level 1's hold error, reported as level 1's unpaid debit; its
        // spring pays it now.
        let (gu1, s1) = (gunpaid[0], g.level_energy_generated[0]);
        assert!(
            g.energy_generated <= 1e-12 && s1 <= 1e-12 && gu1 == 0.0,
            "total rise {}, level 1 rise {s1}, reported {gu1}",
            g.energy_generated
        );
    }
}

/// The port-only booking (`accounting = "port"`) makes the controller side
/// exact (`V_i + E_i + Σ W_i` never rises) but leaves the kinetic leak between
/// levels: it is not enough for the level storages (docs/tanks.md §8).
#[test]
fn port_booking_alone_leaves_the_kinetic_leak() {
    let (p, unpaid, _) = sampled(Kind::LocalTanks, 1000.0, "port");
    println!("port booking, 1 kHz: {:?}", p.level_energy_generated);
    assert!(unpaid.iter().all(|&u| u == 0.0));
    // measured 0.025 J on level 2: the held τ_μ's work lands there.
    assert!(p.level_energy_generated[1] > 1e-3);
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
