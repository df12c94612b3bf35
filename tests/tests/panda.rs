//! The Franka Panda (phic-urdf) under `phic::paper::panda_controller`: hand
//! position, elbow joint, posture; four step transients, continuous mode.

use phic::paper::Kind;
use phic_sim::campaign::tolerance;
use phic_sim::output::figures;
use phic_sim::run;
use phic_sim::scenario::Scenario;

#[test]
fn panda_steps() {
    let sc = Scenario::load("panda", None, &[]).expect("scenario");
    let runs: Vec<_> = Kind::ALL
        .iter()
        .map(|&k| run::run(&sc, k, false).expect("run"))
        .collect();
    let f: Vec<_> = runs.iter().map(figures).collect();
    for (r, x) in runs.iter().zip(&f) {
        println!("{:?}: {:?}", r.kind, x);
    }
    assert_eq!(runs[0].kind, Kind::Classical);
    assert_eq!(runs[0].step_times, vec![0.5, 2.5, 4.5, 6.5]);
    // Classical: the total storage rises after some step (measured 0.54 J,
    // levels 2 and 3 by 0.16 J and 1.8 J).
    assert!(
        f[0].energy_generated > 0.1,
        "classical total rise {}",
        f[0].energy_generated
    );
    // Both tank controllers: none beyond the campaign's tolerance
    // (measured 0 J for both).
    for (r, x) in runs.iter().zip(&f).skip(1) {
        let largest = r.samples.iter().map(|s| s.storage).fold(0.0, f64::max);
        let tol = tolerance(largest);
        assert!(
            x.energy_generated <= tol,
            "{:?}: total rise {} > {tol}",
            r.kind,
            x.energy_generated
        );
    }
    // Local tanks: no level's storage rises either.
    let tol = tolerance(
        runs[1]
            .samples
            .iter()
            .map(|s| s.storage)
            .fold(0.0, f64::max),
    );
    assert!(
        f[1].level_energy_generated.iter().all(|r| *r <= tol),
        "local level rises {:?}",
        f[1].level_energy_generated
    );
    // The hierarchy holds on level 1: the hand reaches its goal under every
    // controller (measured 8e-6 m and 1e-5 m), and the tanks, which act on
    // levels 2–3 only, leave level 1's energy as it is under the classical
    // law (max T_1 + V_1 = 13.38 J in all three).
    for x in &f {
        assert!(x.final_task_error[0] < 1e-3, "{:?}", x.final_task_error);
        let rel =
            (x.max_level_energy[0] - f[0].max_level_energy[0]).abs() / f[0].max_level_energy[0];
        assert!(rel < 1e-3, "level 1 energy {:?}", x.max_level_energy);
    }
    // Under local tanks the posture level gives up (its tank runs dry: final
    // level-3 error 0.5 rad) where the classical law tracks it by generating energy.
    assert!(f[1].final_task_error[2] > 0.1);
    assert!(f[0].final_task_error[2] < 0.01);
}

#[test]
fn panda_errors_name_their_level() {
    use phic::error::Site;
    use phic::paper::{panda_controller, PandaParams};
    use phic::Error;
    let model = phic::model::KinematicTree::<f64, 7, 2>::new(run::panda_desc().expect("urdf"))
        .expect("model");
    let q = nalgebra::SVector::<f64, 7>::from(phic_urdf_q_home());
    let hand = phic::model::FrameId(0);
    let site = |p: &PandaParams, kind: Kind, elbow: usize| match panda_controller(
        p, kind, &model, hand, elbow, &q, 1e-3,
    ) {
        Err(Error::InvalidParameter { site, .. }) => Some(site),
        Err(e) => panic!("unexpected {e:?}"),
        Ok(_) => None,
    };
    let ok = PandaParams::default();
    assert_eq!(site(&ok, Kind::LocalTanks, 3), None);
    assert_eq!(site(&ok, Kind::LocalTanks, 7), Some(Site::Level(2)));
    let p = PandaParams {
        hand_stiffness: -1.0,
        ..ok
    };
    assert_eq!(site(&p, Kind::Classical, 3), Some(Site::Level(1)));
    let p = PandaParams {
        posture_stiffness: 0.0,
        ..ok
    };
    assert_eq!(site(&p, Kind::Classical, 3), Some(Site::Level(3)));
    let mut p = ok;
    p.tanks[1].max = -1.0;
    assert_eq!(site(&p, Kind::LocalTanks, 3), Some(Site::Level(3)));
    assert_eq!(site(&p, Kind::GlobalTank, 3), None);
    let mut p = ok;
    p.global_tank.max = -1.0;
    assert_eq!(site(&p, Kind::GlobalTank, 3), Some(Site::GlobalTank));
}

/// `phic_urdf::panda::Q_HOME` (the tests crate reaches the model through phic-sim).
fn phic_urdf_q_home() -> [f64; 7] {
    let sc = Scenario::load("panda", None, &[]).expect("scenario");
    let mut q = [0.0; 7];
    q.copy_from_slice(&sc.q0);
    q
}
