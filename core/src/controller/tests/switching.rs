//! Switching functions and snapping onto thresholds.

use super::*;

/// The switching functions follow the documented order and values, and
/// `snap_to_switch` puts exactly the named tank onto its threshold.
#[test]
fn switching_functions_and_snap() {
    use crate::controller::MAX_SWITCHES;
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::zeros();
    let p = paper::PlanarParams::default();
    // Local tanks, δ = 0: levels 2–5 report (E − E^min, E − E^max), level 5
    // also its one-sided spring x̂_5 − 0.2.
    let mut ctl = planar(Kind::LocalTanks);
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let mut g = [0.0; MAX_SWITCHES];
    let n = ctl.switching(&mut g);
    assert_eq!(n, 4 * 2 + 1);
    for (i, t) in p.tanks.iter().enumerate() {
        assert_eq!(g[2 * i], t.init - t.min);
        assert_eq!(g[2 * i + 1], t.init - t.max);
    }
    let xhat5 = ctl.levels().4.xhat()[0];
    assert_eq!(g[8], xhat5 - p.manipulability_min);
    assert!(g[8] > 0.0, "the one-sided spring is inactive at the start");
    // A short buffer is filled as far as it goes.
    assert_eq!(ctl.switching(&mut g[..3]), 3);

    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let before = s.clone();
    // Function 2 is level 3's E − E^min: its energy (after x̂_3) goes to E^min.
    assert_eq!(ctl.snap_to_switch(2, &mut s), Ok(true));
    let e3 = 3; // x̂_2, E_2, then x̂_3, E_3
    assert_eq!(s[e3], p.tanks[1].min);
    for (k, (a, b)) in s.iter().zip(&before).enumerate() {
        if k != e3 {
            assert_eq!(a, b, "entry {k} changed");
        }
    }
    // Function 7 is level 5's E − E^max.
    assert_eq!(ctl.snap_to_switch(7, &mut s), Ok(true));
    assert_eq!(s[s.len() - 1], p.tanks[3].max);
    // The spring switch and out-of-range indices snap nothing.
    let kept = s.clone();
    assert_eq!(ctl.snap_to_switch(8, &mut s), Ok(false));
    assert_eq!(ctl.snap_to_switch(99, &mut s), Ok(false));
    assert_eq!(s, kept);
    let mut short = vec![0.0; 2];
    assert!(ctl.snap_to_switch(0, &mut short).is_err());

    // Global tank with a ramp: level 5's spring (at x̂_5), then the global
    // tank's three functions; snap onto E_g^max.
    let pg = paper::PlanarParams {
        clutch_ramp: 0.05,
        ..paper::PlanarParams::default()
    };
    let mut ctl = paper::planar_controller::<f64>(&pg, Kind::GlobalTank, H).expect("global");
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let n = ctl.switching(&mut g);
    assert_eq!(n, 1 + 3);
    let gt = pg.global_tank;
    assert_eq!(
        &g[1..4],
        &[
            gt.init - gt.min,
            gt.init - gt.max,
            gt.init - (gt.min + 0.05)
        ]
    );
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let last = s.len() - 1;
    s[last] = 0.5;
    assert_eq!(ctl.snap_to_switch(2, &mut s), Ok(true));
    assert_eq!(s[s.len() - 1], gt.max);
    assert_eq!(ctl.snap_to_switch(3, &mut s), Ok(false));

    // Classical: only the spring (at x_5).
    let mut ctl = planar(Kind::Classical);
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    assert_eq!(ctl.switching(&mut g), 1);
    let x5 = ctl.levels().4.hierarchy().task.x[0];
    assert_eq!(g[0], x5 - p.manipulability_min);
}

/// A level reports up to five switching functions (a local tank's three with
/// a clutch ramp, its spring's, its fade band's), and `snap_to_switch` keeps
/// the order for the levels after it: with room for four, level 3's
/// `E − E^min` was taken for its `E − E^max`.
#[test]
fn a_level_with_every_switch_keeps_the_order() {
    use crate::controller::MAX_SWITCHES;
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_element(0.1);
    let tank = TankParams::new(0.5, 0.1, 1.0, 0.05).expect("tank");
    let l1 = TaskLevel::new(
        FramePosition::<2>::new(TCP, [0, 1]).expect("task"),
        LinearSpring::isotropic(20.0).expect("k"),
        Damping::isotropic(8.0).expect("d"),
        SVector::from([1.6, 1.8]),
    );
    let l2 = TaskLevel::new(
        JointTask::select([1]).expect("task"),
        UnilateralSpring::new(40.0).expect("k"),
        Damping::isotropic(0.8).expect("d"),
        SVector::from([-0.55]),
    )
    .with_drift_gain(SMatrix::from([[10.0]]))
    .with_tank(tank)
    .with_fade(1e-2, 5e-2);
    let l3 = TaskLevel::new(
        JointTask::identity(),
        LinearSpring::isotropic(5.0).expect("k"),
        Damping::isotropic(1.0).expect("d"),
        q0,
    )
    .with_drift_gain(SMatrix::identity() * 10.0)
    .with_tank(tank);
    let mut ctl = Controller::<f64, PlanarModelF, _, 6>::new((l1, l2, l3), Policy::LocalTanks, H)
        .expect("controller");
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let mut g = [0.0; MAX_SWITCHES];
    assert_eq!(ctl.switching(&mut g), 5 + 3);
    let c2 = ctl
        .levels()
        .1
        .hierarchy()
        .relative_conditioning()
        .expect("c_2");
    assert_eq!(g[4], c2 - 1e-2, "level 2's fade function");
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let last = s.len() - 1;
    // Functions 5 and 6 are level 3's E − E^min and E − E^max.
    assert_eq!(ctl.snap_to_switch(5, &mut s), Ok(true));
    assert_eq!(s[last], 0.1);
    assert_eq!(ctl.snap_to_switch(6, &mut s), Ok(true));
    assert_eq!(s[last], 1.0);
    // Level 2's spring and fade band have no threshold.
    assert_eq!(ctl.snap_to_switch(3, &mut s), Ok(false));
    assert_eq!(ctl.snap_to_switch(4, &mut s), Ok(false));
}
