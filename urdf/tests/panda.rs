//! The Franka Panda of `data/panda.urdf`, loaded with the two finger joints
//! locked: structure, and the model identities against finite differences.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{check_identities, random};
use nalgebra::SVector;
use phic::model::{FrameId, JointKind, KinematicTree};
use phic_urdf::{load, Options, Robot};

const PANDA: &str = include_str!("../data/panda.urdf");

/// Loaded by hand here (the `panda` module's `load` does the same).
fn panda() -> Robot<7, 2> {
    let options = Options {
        lock: vec![
            ("panda_finger_joint1".into(), 0.02),
            ("panda_finger_joint2".into(), 0.02),
        ],
        frames: vec!["panda_hand".into(), "panda_link4".into()],
        ..Options::default()
    };
    let r = load::<7, 2>(PANDA, &options).expect("the Panda loads");
    assert_eq!(r, phic_urdf::panda::load().unwrap());
    r
}

/// Seven revolute joints `panda_joint1..7` in order, limits and dynamics from
/// the file, the hand frame on the last body (link 8 and the hand merged into
/// link 7), the elbow frame on body 3.
#[test]
fn panda_structure() {
    let r = panda();
    let names: Vec<String> = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    assert_eq!(r.joint_names().to_vec(), names);
    assert!(r.joints.iter().all(|j| j.kind == JointKind::Revolute));
    assert_eq!(r.desc.bodies[6].name, "panda_link7");
    assert_eq!(r.joints[3].limits.lower, -3.0718);
    assert_eq!(r.joints[3].limits.upper, -0.0698);
    assert_eq!(r.joints[0].limits.effort, 87.0);
    assert_eq!(r.joints[6].limits.velocity, 2.61);
    assert_eq!(r.joints[0].dynamics.damping, 0.003);
    assert_eq!(r.frame("panda_hand"), Some(FrameId(0)));
    assert_eq!(r.frame("panda_link4"), Some(FrameId(1)));
    assert_eq!(r.desc.frames[0].body, 6);
    assert_eq!(r.desc.frames[1].body, 3);
    // Hand frame: 0.107 m along z of link 7, turned by −π/4 about z.
    let hand = r.desc.frames[0].origin;
    assert!((hand.xyz[2] - 0.107).abs() < 1e-15 && hand.xyz[0].abs() < 1e-15);
    assert!((hand.rpy[2] + std::f64::consts::FRAC_PI_4).abs() < 1e-15);
    // Link 7 carries link 7 + hand (0.73) + two fingers (0.015 each).
    assert!((r.desc.bodies[6].mass - (0.735522 + 0.73 + 0.03)).abs() < 1e-12);
    // The base link 0 is the fixed base: not in the model.
    let total: f64 = r.desc.bodies.iter().map(|b| b.mass).sum();
    let links_1_to_7 = 4.970684 + 0.646926 + 3.228604 + 3.587895 + 1.225946 + 1.666555;
    assert!((total - (links_1_to_7 + 0.735522 + 0.76)).abs() < 1e-12);
}

/// At 64 random states within ±2.5 rad, `q̇` within ±2 rad/s: `M` SPD,
/// `Ṁ = C + Cᵀ`, `g = ∂U/∂q`, and `J`, `J̇` of both frames against finite
/// differences of the model itself.
#[test]
fn panda_identities() {
    let r = panda();
    let m: KinematicTree<f64, 7, 2> = r.model().unwrap();
    let mut seed = 0x5eed_1234_u64;
    for _ in 0..64 {
        let q: SVector<f64, 7> = random(&mut seed, 2.5);
        let qd: SVector<f64, 7> = random(&mut seed, 2.0);
        check_identities(&m, &r.desc, &[FrameId(0), FrameId(1)], &q, &qd);
    }
    // f32 builds too.
    assert!(r.model::<f32>().is_ok());
}

/// The hand frame at the home posture `q = (0, −π/4, 0, −3π/4, 0, π/2, π/4)`:
/// 0.088 m forward of the flange axis, pointing down (as in Franka's docs,
/// flange at 0.107 m below link 7), at a height of 0.333 + 0.316·cos(π/4) …
/// checked against a forward kinematics written out from the joint origins.
#[test]
fn panda_home_pose_matches_hand_written_kinematics() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
    let r = panda();
    let m: KinematicTree<f64, 7, 2> = r.model().unwrap();
    let q = [
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ];
    let t = |x: f64, y: f64, z: f64, roll: f64| {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, 0.0, 0.0),
        )
    };
    let rz = |a: f64| {
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a),
        )
    };
    let h = FRAC_PI_2;
    let chain = [
        t(0.0, 0.0, 0.333, 0.0),
        t(0.0, 0.0, 0.0, -h),
        t(0.0, -0.316, 0.0, h),
        t(0.0825, 0.0, 0.0, h),
        t(-0.0825, 0.384, 0.0, -h),
        t(0.0, 0.0, 0.0, h),
        t(0.088, 0.0, 0.0, h),
    ];
    let mut x = Isometry3::identity();
    for (c, qi) in chain.iter().zip(q) {
        x = x * c * rz(qi);
    }
    let hand = x * t(0.0, 0.0, 0.107, 0.0) * rz(-FRAC_PI_4);
    let got = phic::model::FrameKinematics::frame_pose(&m, FrameId(0), &SVector::from(q)).unwrap();
    assert!(
        (got.to_homogeneous() - hand.to_homogeneous()).amax() < 1e-12,
        "{got} vs {hand}"
    );
    // Hand pointing down (z axis of the hand along −z of the world).
    let z = got.rotation * Vector3::z();
    assert!((z + Vector3::z()).norm() < 1e-12, "{z}");
}

/// Figures at the home posture: the hand (flange) at about (0.307, 0,
/// 0.590) m, the published position of Franka's home posture (the TCP, 0.1034 m
/// further, at z ≈ 0.487), and `M(q_home)` well conditioned.
#[test]
fn panda_home_posture_figures() {
    use phic::model::{FrameKinematics, RobotModel};
    let r = panda();
    let m: KinematicTree<f64, 7, 2> = r.model().unwrap();
    let q = SVector::from(phic_urdf::panda::Q_HOME);
    let hand = m.frame_pose(phic_urdf::panda::HAND, &q).unwrap();
    let elbow = m.frame_pose(phic_urdf::panda::ELBOW, &q).unwrap();
    let mut mm = nalgebra::SMatrix::<f64, 7, 7>::zeros();
    m.mass_matrix(&q, &mut mm).unwrap();
    let mut g = SVector::<f64, 7>::zeros();
    m.gravity(&q, &mut g).unwrap();
    let ev = mm.symmetric_eigenvalues();
    let moving: f64 = r.desc.bodies.iter().map(|b| b.mass).sum();
    println!("moving mass {moving:.4} kg");
    println!("hand at {:?}", hand.translation.vector.as_slice());
    println!("elbow at {:?}", elbow.translation.vector.as_slice());
    println!("eig M(q_home) {:.5?}", ev.as_slice());
    println!("g(q_home) {:.4?}", g.as_slice());
    let p = hand.translation.vector;
    assert!(
        (p - nalgebra::Vector3::new(0.307, 0.0, 0.590)).norm() < 2e-3,
        "{p}"
    );
    assert!(ev.min() > 1e-3 && ev.max() / ev.min() < 1e4, "{ev}");
}
