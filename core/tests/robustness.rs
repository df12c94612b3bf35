//! Inputs a user may pass that the paper never tried (issue: every accepted
//! input keeps the guarantee). Each test reproduces one reported failure.

use nalgebra::{SMatrix, SVector};
use phic::controller::{fallback_torque, Controller, Policy, TaskLevel};
use phic::model::{
    BodyDesc, FrameDesc, FrameId, FrameKinematics, JointKind, KinematicTree, Placement, TreeDesc,
};
use phic::paper::{justin_controller, JustinParams, Kind};
use phic::task::{Damping, FramePosition, JointTask, LinearSpring};
use phic::{Error, Real};

use phic::testing::Rng;

const Z: [f64; 3] = [0.0, 0.0, 1.0];
const Y: [f64; 3] = [0.0, 1.0, 0.0];

/// A link whose joint sits `z` m above its parent's joint along the parent's `z`.
const fn link(
    name: &'static str,
    parent: Option<usize>,
    axis: [f64; 3],
    z: f64,
    m: f64,
) -> BodyDesc {
    BodyDesc {
        name,
        parent,
        joint: JointKind::Revolute,
        axis,
        origin: Placement {
            xyz: [0.0, 0.0, z],
            rpy: [0.0; 3],
        },
        mass: m,
        com: [0.0, 0.0, 0.1],
        inertia: [
            [0.01 * m, 0.0, 0.0],
            [0.0, 0.01 * m, 0.0],
            [0.0, 0.0, 0.002 * m],
        ],
    }
}

/// A 7-DOF z-y-z-y-z-y-z arm (spherical shoulder, elbow, spherical wrist),
/// frame 0 at the hand.
const ZYZ_ARM: TreeDesc<7, 1> = TreeDesc {
    bodies: [
        link("l1", None, Z, 0.0, 3.0),
        link("l2", Some(0), Y, 0.3, 3.0),
        link("l3", Some(1), Z, 0.25, 2.5),
        link("l4", Some(2), Y, 0.15, 2.5),
        link("l5", Some(3), Z, 0.15, 1.5),
        link("l6", Some(4), Y, 0.15, 1.0),
        link("l7", Some(5), Z, 0.1, 0.5),
    ],
    frames: [FrameDesc {
        name: "hand",
        body: 6,
        origin: Placement {
            xyz: [0.0, 0.0, 0.1],
            rpy: [0.0; 3],
        },
    }],
    gravity: [0.0, 0.0, -9.81],
};

const HAND: FrameId = FrameId(0);

type Arm<T> = KinematicTree<T, 7, 1>;
type ArmLevels<T> = (
    TaskLevel<T, 7, 3, FramePosition<3>, LinearSpring<T, 3>>,
    TaskLevel<T, 7, 1, JointTask<T, 7, 1>, LinearSpring<T, 1>>,
    TaskLevel<T, 7, 7, JointTask<T, 7, 7>, LinearSpring<T, 7>>,
);

/// Hand position (3), elbow joint q₄ (1), posture of all 7 joints (over-full
/// last level, 3 joints left free), modal damping ζ = 0.7 everywhere.
fn zyz_controller<T: Real>(
    arm: &Arm<T>,
    q: &SVector<T, 7>,
) -> Controller<T, Arm<T>, ArmLevels<T>, 7> {
    let c = |v: f64| nalgebra::convert::<f64, T>(v);
    let hand = arm.frame_pose(HAND, q).expect("pose").translation.vector;
    let levels = (
        TaskLevel::new(
            FramePosition::<3>::new(HAND, [0, 1, 2]).expect("task"),
            LinearSpring::isotropic(c(400.0)).expect("K"),
            Damping::modal(c(0.7)).expect("ζ"),
            hand,
        ),
        TaskLevel::new(
            JointTask::select([3]).expect("task"),
            LinearSpring::isotropic(c(100.0)).expect("K"),
            Damping::modal(c(0.7)).expect("ζ"),
            SVector::from([q[3]]),
        ),
        TaskLevel::new(
            JointTask::identity(),
            LinearSpring::isotropic(c(50.0)).expect("K"),
            Damping::modal(c(0.7)).expect("ζ"),
            *q,
        ),
    );
    Controller::new(levels, Policy::Classical, c(1e-3)).expect("controller")
}

/// A z-y-z-y-z-y-z arm with random link offsets and masses; every third one
/// made of point masses (no rotational inertia), every fifth with the
/// centres of mass on the joint axes.
fn random_arm(rng: &mut Rng, k: usize) -> TreeDesc<7, 1> {
    let mut d = ZYZ_ARM;
    for b in d.bodies.iter_mut().skip(1) {
        b.origin.xyz = [rng.uniform(-0.1, 0.1), 0.0, rng.uniform(0.05, 0.4)];
        b.mass = rng.uniform(0.2, 4.0);
        b.com = [
            rng.uniform(-0.05, 0.05),
            rng.uniform(-0.05, 0.05),
            rng.uniform(0.0, 0.2),
        ];
        if k % 3 == 0 {
            b.inertia = [[0.0; 3]; 3];
        }
        if k % 5 == 0 {
            b.com = [0.0, 0.0, b.com[2]];
        }
    }
    d.frames[0].origin.xyz = [rng.uniform(-0.1, 0.1), 0.0, rng.uniform(0.05, 0.2)];
    d
}

/// The modal design on the over-full last level at `q` gives a symmetric
/// positive semi-definite `D₃` of rank 3 (the free directions). Returns
/// `false` if the pose is singular for the hierarchy or the inertia (not this
/// test's concern), panics on any other error.
fn check_overfull_design<T: Real>(desc: &TreeDesc<7, 1>, q: &SVector<f64, 7>, what: &str) -> bool {
    let Ok(arm) = Arm::<T>::new(desc) else {
        return false;
    };
    let q: SVector<T, 7> = q.map(nalgebra::convert::<f64, T>);
    let mut c = zyz_controller(&arm, &q);
    c.reset(&arm, &q).expect("reset");
    let qd = SVector::<T, 7>::from_fn(|i, _| nalgebra::convert(0.1 * (i as f64 - 3.0)));
    match c.evaluate(&arm, &q, &qd) {
        Ok(_) => {}
        Err(Error::SingularLevel { .. } | Error::MassMatrixNotPositiveDefinite) => return false,
        Err(e) => panic!("{what}: {e:?} at {q:?}"),
    }
    let d: SMatrix<f64, 7, 7> = c
        .levels()
        .2
        .damping_matrix()
        .map(|v| nalgebra::try_convert::<T, f64>(v).unwrap_or(f64::NAN));
    let e = d.symmetric_eigen().eigenvalues;
    let max = e.max();
    let tol = if core::mem::size_of::<T>() == 4 {
        1e-4
    } else {
        1e-9
    };
    assert!(e.min() > -tol * max, "{what}: D₃ not PSD {e:?}");
    let rank = e.iter().filter(|v| **v > tol * max).count();
    assert_eq!(rank, 3, "{what}: rank of D₃ {e:?}");
    true
}

/// Issue item 3: the modal design on an over-full last level works wherever
/// the remaining inertia `P_rᵀ M P_r` has the rank of the free directions:
/// at the reported pose `(0, 0.5, 0, −1.2, 0, 0.6, 0)` of random
/// z-y-z-y-z-y-z arms (in `f32`, point-mass arms failed there with
/// `DampingDesign { level: 3 }`: rounding of `M P₃` left diagonal entries of
/// `−1.3·10⁻⁶`, below the factorisation's `−N ε tr` threshold) and at random
/// poses, in `f64` and `f32`.
#[test]
fn modal_damping_on_overfull_last_level_at_ordinary_poses() {
    let reported = SVector::from([0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0]);
    let mut rng = Rng::new(3);
    let mut checked = 0;
    for k in 0..300 {
        let desc = random_arm(&mut rng, k);
        let mut q = SVector::<f64, 7>::from_fn(|_, _| rng.uniform(-2.5, 2.5));
        for j in [1, 3, 5] {
            let s = if rng.uniform(0.0, 1.0) < 0.5 {
                -1.0
            } else {
                1.0
            };
            q[j] = s * rng.uniform(0.3, 2.0);
        }
        for pose in [reported, q] {
            let what = format!("arm {k}");
            checked += usize::from(check_overfull_design::<f64>(&desc, &pose, &what));
            checked += usize::from(check_overfull_design::<f32>(&desc, &pose, &what));
        }
    }
    // Most poses are regular; the test must not pass by skipping them all.
    assert!(checked > 900, "only {checked} of 1200 designs checked");
}
/// Issue item 4: the fallback torque is what reaches the motors after an
/// error; it must be finite for any input (non-finite velocities are ignored,
/// a non-finite gravity vector is not used).
#[test]
fn fallback_torque_is_finite_for_any_input() {
    let g = SVector::<f64, 3>::from([1.0, -2.0, 0.5]);
    let qd = SVector::<f64, 3>::from([f64::NAN, 0.5, f64::INFINITY]);
    let t = fallback_torque(&g, &qd, 1.0);
    assert!(t.iter().all(|v| v.is_finite()), "{t:?}");
    assert_eq!(t[1], -2.0 - 0.5);
    let bad_g = SVector::<f64, 3>::from([f64::NAN, 1.0, 1.0]);
    let t = fallback_torque(&bad_g, &SVector::zeros(), f64::NAN);
    assert!(t.iter().all(|v| v.is_finite()), "{t:?}");
}

/// Issue item 3 on the Justin-like body: the level-3 design (17 joints, 2
/// left free) works at random poses around the initial posture, in `f64`
/// and `f32`, for every policy.
#[test]
fn justin_overfull_design_at_random_poses() {
    fn check<T: Real>(q: &SVector<f64, 17>, kind: Kind) -> bool {
        let model = phic::model::justin::<T>().expect("model");
        let q: SVector<T, 17> = q.map(nalgebra::convert::<f64, T>);
        let mut c = justin_controller(
            &JustinParams::default(),
            kind,
            &model,
            &q,
            nalgebra::convert(1e-3),
        )
        .expect("controller");
        c.reset(&model, &q).expect("reset");
        let qd =
            SVector::<T, 17>::from_fn(|i, _| nalgebra::convert(0.05 * ((i as f64) * 1.3).sin()));
        match c.evaluate(&model, &q, &qd) {
            Ok(_) => true,
            Err(Error::SingularLevel { .. }) => false,
            Err(e) => panic!("{kind:?}: {e:?} at {q:?}"),
        }
    }
    let q0 = SVector::<f64, 17>::from_row_slice(&phic::model::JUSTIN_Q0);
    let mut rng = Rng::new(11);
    let mut checked = 0;
    for _ in 0..100 {
        let q = q0 + SVector::<f64, 17>::from_fn(|_, _| rng.uniform(-0.6, 0.6));
        for kind in [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank] {
            checked += usize::from(check::<f64>(&q, kind));
            checked += usize::from(check::<f32>(&q, kind));
        }
    }
    assert!(checked > 500, "only {checked} of 600 designs checked");
}

/// Issue item 9: the presets' errors name the level (or the global tank) and
/// the field of the offending value; a clutch ramp wider than a tank's
/// `E^max − E^min` is refused (issue item 1).
#[test]
fn preset_errors_name_level_and_field() {
    use phic::error::{Field, Site};
    use phic::paper::{planar_controller, PlanarParams};
    let invalid = |site, field| Err(Error::InvalidParameter { site, field });
    let build = |p: &PlanarParams, kind| planar_controller::<f64>(p, kind, 1e-3).map(|_| ());
    let mut p = PlanarParams::default();
    p.stiffness[2] = -40.0;
    for kind in [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank] {
        assert_eq!(build(&p, kind), invalid(Site::Level(3), Field::Stiffness));
    }
    let e = build(&p, Kind::Classical).unwrap_err();
    assert!(e.to_string().contains("level 3"), "{e}");
    let mut p = PlanarParams::default();
    p.damping[0] = f64::NAN;
    assert_eq!(
        build(&p, Kind::Classical),
        invalid(Site::Level(1), Field::Damping)
    );
    let mut p = PlanarParams::default();
    p.tanks[2].min = 1.0;
    assert_eq!(
        build(&p, Kind::LocalTanks),
        invalid(Site::Level(4), Field::TankMin)
    );
    assert_eq!(build(&p, Kind::GlobalTank), Ok(()), "local tanks unused");
    let mut p = PlanarParams::default();
    p.global_tank.init = 2.0;
    assert_eq!(
        build(&p, Kind::GlobalTank),
        invalid(Site::GlobalTank, Field::TankInit)
    );
    let e = build(&p, Kind::GlobalTank).unwrap_err();
    assert!(e.to_string().contains("global tank"), "{e}");
    // The clutch ramp of the issue: 5 J on tanks of 0.012–0.41 J.
    let p = PlanarParams {
        clutch_ramp: 5.0,
        ..Default::default()
    };
    assert_eq!(
        build(&p, Kind::LocalTanks),
        invalid(Site::Level(2), Field::ClutchWidth)
    );
    assert_eq!(
        build(&p, Kind::GlobalTank),
        invalid(Site::GlobalTank, Field::ClutchWidth)
    );
    assert_eq!(build(&p, Kind::Classical), Ok(()), "no tank, no clutch");
    // Level 5 has E^max − E^min = 0.012 J: 0.012 is accepted, 0.013 is not.
    let ramp = |r| PlanarParams {
        clutch_ramp: r,
        ..Default::default()
    };
    assert_eq!(build(&ramp(0.012), Kind::LocalTanks), Ok(()));
    assert_eq!(
        build(&ramp(0.013), Kind::LocalTanks),
        invalid(Site::Level(5), Field::ClutchWidth)
    );
    // Justin-like: the damping ratio names level 1, the level-3 tank level 3.
    let model = phic::model::justin::<f64>().expect("model");
    let q = phic::paper::justin_q0::<f64>();
    let jb = |p: &JustinParams, kind| justin_controller(p, kind, &model, &q, 1e-3).map(|_| ());
    let p = JustinParams {
        damping_ratio: 0.0,
        ..Default::default()
    };
    assert_eq!(
        jb(&p, Kind::Classical),
        invalid(Site::Level(1), Field::Damping)
    );
    let mut p = JustinParams::default();
    p.tanks[1].max = -1.0;
    assert_eq!(
        jb(&p, Kind::LocalTanks),
        invalid(Site::Level(3), Field::TankMax)
    );
}

/// Issue item 10: `rates()` after a failed `evaluate` is an error, not a mix
/// of old and new values; it works again after the next good evaluation.
#[test]
fn rates_after_a_failed_evaluation_are_refused() {
    use phic::paper::{planar_controller, planar_q0, PlanarParams};
    let model = phic::model::planar_arm::<f64>().expect("model");
    let mut c = planar_controller::<f64>(&PlanarParams::default(), Kind::LocalTanks, 1e-3)
        .expect("controller");
    let q = planar_q0::<f64>();
    c.reset(&model, &q).expect("reset");
    let mut rates = vec![0.0; c.state_len()];
    assert_eq!(
        c.rates(&mut rates),
        Err(Error::NotEvaluated),
        "before any evaluation"
    );
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.3 - 0.1 * i as f64);
    c.evaluate(&model, &q, &qd).expect("evaluate");
    c.rates(&mut rates).expect("rates");
    let good = rates.clone();
    let bad = SVector::<f64, 6>::from_fn(|i, _| if i == 3 { f64::NAN } else { 0.0 });
    assert!(c.evaluate(&model, &q, &bad).is_err());
    let mut after = vec![7.0; c.state_len()];
    assert_eq!(c.rates(&mut after), Err(Error::NotEvaluated));
    assert!(after.iter().all(|v| *v == 7.0), "out untouched");
    c.evaluate(&model, &q, &qd).expect("evaluate");
    c.rates(&mut after).expect("rates");
    assert_eq!(after, good);
    // A new state invalidates the rates of the old one.
    let mut s = vec![0.0; c.state_len()];
    c.state(&mut s).expect("state");
    c.set_state(&s).expect("set state");
    assert_eq!(c.rates(&mut after), Err(Error::NotEvaluated));
    // The fallback uses the gravity of the last good cycle, finite for a NaN q̇.
    let t = c.fallback_torque(&bad, 1.0);
    assert!(t.iter().all(|v| v.is_finite()));
    assert_eq!(
        t,
        c.output().gravity - SVector::from_fn(|i, _| if i == 3 { 0.0 } else { bad[i] })
    );
}

/// Issue item 10: under the global tank each level's `tank_power` is its own
/// flow `p_i(β)`; together they make the tank's total flow.
#[test]
fn global_tank_reports_each_levels_own_flow() {
    use phic::paper::{planar_controller, planar_q0, PlanarParams};
    let model = phic::model::planar_arm::<f64>().expect("model");
    let mut c = planar_controller::<f64>(&PlanarParams::default(), Kind::GlobalTank, 1e-3)
        .expect("controller");
    let q = planar_q0::<f64>();
    c.reset(&model, &q).expect("reset");
    let q1 = q + SVector::from_fn(|i, _| 0.05 * (i as f64 - 2.0));
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.4 - 0.15 * i as f64);
    let d = c.evaluate(&model, &q1, &qd).expect("evaluate").diagnostics;
    let g = d.global.expect("global tank");
    let levels = d.levels();
    let sum: f64 = levels.iter().skip(1).map(|l| l.tank_power).sum();
    assert!(
        (sum - g.power).abs() <= 1e-12 * (1.0 + g.power.abs()),
        "{sum} vs {}",
        g.power
    );
    let distinct = levels
        .iter()
        .skip(1)
        .filter(|l| (l.tank_power - g.power).abs() > 1e-9)
        .count();
    assert!(distinct >= 3, "levels report the global sum: {levels:?}");
}
