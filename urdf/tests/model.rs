//! Import against models known otherwise: the built-in models through their
//! URDF export, a fixed joint against the same robot merged by hand, and a
//! locked joint against the full model.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{close, dynamics, random, same_model};
use nalgebra::SVector;
use phic::model::{JointKind, KinematicTree, TreeDesc, JUSTIN, PLANAR_ARM};
use phic_urdf::{load, Options};

fn export<const N: usize, const F: usize>(d: &TreeDesc<N, F>) -> String {
    let mut s = String::new();
    d.write_urdf("exported", &mut s).unwrap();
    s
}

fn frames<const N: usize, const F: usize>(d: &TreeDesc<N, F>) -> Options {
    Options {
        frames: d.frames.iter().map(|f| f.name.to_string()).collect(),
        gravity: d.gravity,
        ..Options::default()
    }
}

/// import(export(d)) reproduces the description bit for bit (numbers are
/// written in shortest round-trip form, coordinate axes stay exact) and the
/// same `M`, `C`, `g`, frame poses, `J`, `J̇` at 32 random states.
fn round_trip<const N: usize, const F: usize>(d: &TreeDesc<N, F>, exact: bool) {
    let robot = load::<N, F>(&export(d), &frames(d)).unwrap();
    if exact {
        assert_eq!(robot.desc, *d);
    }
    let names: Vec<String> = d
        .bodies
        .iter()
        .map(|b| format!("{}_joint", b.name))
        .collect();
    assert_eq!(robot.joint_names().to_vec(), names);
    let a = KinematicTree::<f64, N, F>::new(d).unwrap();
    let b = robot.model::<f64>().unwrap();
    let mut seed = 0xabcdef_u64 + N as u64;
    for _ in 0..32 {
        let q: SVector<f64, N> = random(&mut seed, 3.0);
        let qd: SVector<f64, N> = random(&mut seed, 2.0);
        same_model(&a, &b, &q, &qd, 1e-12);
    }
}

#[test]
fn planar_arm_round_trip() {
    round_trip(&PLANAR_ARM, true);
}

#[test]
fn justin_round_trip() {
    round_trip(&JUSTIN, true);
}

/// Skewed (non-coordinate) axes, a skewed prismatic joint, rotated joint
/// origins and full inertia tensors: the same dynamics to 1e-12 (the axes
/// are renormalised, so bits may differ).
#[test]
fn skewed_justin_round_trip() {
    let unit = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let mut d = JUSTIN;
    d.bodies[0].axis = unit([0.1, -0.2, 1.0]);
    d.bodies[4].axis = unit([0.3, -0.5, 0.81]);
    d.bodies[9].axis = unit([-0.7, 0.2, 0.4]);
    d.bodies[12].joint = JointKind::Prismatic;
    d.bodies[12].axis = unit([0.6, 0.0, 0.8]);
    d.bodies[5].origin.rpy = [0.3, -1.2, 2.5];
    d.bodies[7].inertia = [
        [0.02, 0.003, -0.001],
        [0.003, 0.03, 0.002],
        [-0.001, 0.002, 0.025],
    ];
    d.frames[1].origin.rpy = [1.0, 0.5, -0.25];
    round_trip(&d, false);
}

/// A two-joint arm whose upper arm is two links joined by a fixed joint with
/// a rotated origin (and whose forearm inertial is rotated), against the same
/// arm with the merge done by hand (see the comments for the arithmetic):
/// the same dynamics and frames to 1e-12.
#[test]
fn fixed_joint_equals_hand_merged_link() {
    let split = r#"<robot name="split">
      <link name="base"/>
      <link name="upper">
        <inertial><origin xyz="0 0 0.1"/><mass value="2"/>
          <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/></inertial>
      </link>
      <link name="upper_ext">
        <inertial><origin xyz="0.1 0 0"/><mass value="2"/>
          <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="0.02"/></inertial>
      </link>
      <link name="fore">
        <inertial><origin xyz="0.2 0 0" rpy="0 0 1.5707963267948966"/><mass value="1"/>
          <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
      </link>
      <joint name="shoulder" type="revolute">
        <parent link="base"/><child link="upper"/>
        <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="10" velocity="1"/>
      </joint>
      <joint name="upper_fix" type="fixed">
        <parent link="upper"/><child link="upper_ext"/>
        <origin xyz="0 0 0.2" rpy="0 0 1.5707963267948966"/>
      </joint>
      <joint name="elbow" type="continuous">
        <parent link="upper_ext"/><child link="fore"/>
        <origin xyz="0.3 0 0" rpy="0.1 0 0"/><axis xyz="0 1 0"/>
      </joint>
    </robot>"#;
    // In the frame of `upper`, `upper_ext`'s centre of mass is
    // (0,0,0.2) + Rz(π/2)(0.1,0,0) = (0, 0.1, 0.2) and its inertia
    // Rz diag(0.03, 0.04, 0.02) Rzᵀ = diag(0.04, 0.03, 0.02). Together with
    // `upper`: m = 4, c = (0, 0.05, 0.15), d = ±(0, 0.05, 0.05) and
    // 2 · 2 (|d|² 1 − d dᵀ) = [[0.02,0,0],[0,0.01,−0.01],[0,−0.01,0.01]], so
    // I = diag(0.06, 0.06, 0.03) + that. The elbow origin becomes
    // (0,0,0.2) + Rz(π/2)(0.3,0,0) = (0, 0.3, 0.2), rotation Rz(π/2) Rx(0.1),
    // i.e. rpy (0.1, 0, π/2). The forearm inertia Rz(π/2) diag(0.01, 0.02,
    // 0.03) Rz(π/2)ᵀ = diag(0.02, 0.01, 0.03). `upper_ext` stays a frame.
    let merged = r#"<robot name="merged">
      <link name="base"/>
      <link name="upper">
        <inertial><origin xyz="0 0.05 0.15"/><mass value="4"/>
          <inertia ixx="0.08" ixy="0" ixz="0" iyy="0.07" iyz="-0.01" izz="0.04"/></inertial>
      </link>
      <link name="upper_ext"/>
      <link name="fore">
        <inertial><origin xyz="0.2 0 0"/><mass value="1"/>
          <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.03"/></inertial>
      </link>
      <joint name="shoulder" type="revolute">
        <parent link="base"/><child link="upper"/>
        <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="10" velocity="1"/>
      </joint>
      <joint name="frame" type="fixed">
        <parent link="upper"/><child link="upper_ext"/>
        <origin xyz="0 0 0.2" rpy="0 0 1.5707963267948966"/>
      </joint>
      <joint name="elbow" type="continuous">
        <parent link="upper"/><child link="fore"/>
        <origin xyz="0 0.3 0.2" rpy="0.1 0 1.5707963267948966"/><axis xyz="0 1 0"/>
      </joint>
    </robot>"#;
    let opts = Options {
        frames: vec!["upper_ext".into(), "fore".into()],
        ..Options::default()
    };
    let a = load::<2, 2>(split, &opts).unwrap();
    let b = load::<2, 2>(merged, &opts).unwrap();
    assert_eq!(a.joint_names(), ["shoulder", "elbow"]);
    assert_eq!(a.joints[1].limits.lower, f64::NEG_INFINITY);
    let (ba, bb) = (a.desc.bodies[0], b.desc.bodies[0]);
    assert_eq!(ba.mass, 4.0);
    for r in 0..3 {
        assert!((ba.com[r] - bb.com[r]).abs() < 1e-15, "com {:?}", ba.com);
        for c in 0..3 {
            assert!(
                (ba.inertia[r][c] - bb.inertia[r][c]).abs() < 1e-15,
                "inertia {:?}",
                ba.inertia
            );
        }
    }
    let (ma, mb) = (a.model::<f64>().unwrap(), b.model::<f64>().unwrap());
    let mut seed = 77;
    for _ in 0..32 {
        let q: SVector<f64, 2> = random(&mut seed, 3.0);
        let qd: SVector<f64, 2> = random(&mut seed, 2.0);
        same_model(&ma, &mb, &q, &qd, 1e-12);
    }
}

/// Locking joint `k` of the planar arm at `v` gives the full model at
/// `q_k = v` with row and column `k` removed (for `M` and `g`, and for `C`
/// at `q̇_k = 0`), like Pinocchio's reduced model.
#[test]
fn locked_joint_is_the_full_model_at_that_position() {
    let urdf = export(&PLANAR_ARM);
    for (k, v) in [(2usize, 0.7), (3, -0.15), (5, 1.3)] {
        let name = format!("{}_joint", PLANAR_ARM.bodies[k].name);
        let opts = Options {
            lock: vec![(name, v)],
            frames: vec!["tcp".into()],
            gravity: PLANAR_ARM.gravity,
        };
        let reduced = load::<5, 1>(&urdf, &opts).unwrap();
        assert!(reduced
            .joint_index(&format!("{}_joint", PLANAR_ARM.bodies[k].name))
            .is_none());
        let small = reduced.model::<f64>().unwrap();
        let full = KinematicTree::<f64, 6, 1>::new(&PLANAR_ARM).unwrap();
        let keep: Vec<usize> = (0..6).filter(|&i| i != k).collect();
        let mut seed = 99 + k as u64;
        for _ in 0..16 {
            let qs: SVector<f64, 5> = random(&mut seed, 3.0);
            let qds: SVector<f64, 5> = random(&mut seed, 2.0);
            let mut q = SVector::<f64, 6>::zeros();
            let mut qd = SVector::<f64, 6>::zeros();
            for (s, &i) in keep.iter().enumerate() {
                q[i] = qs[s];
                qd[i] = qds[s];
            }
            q[k] = v;
            let (df, ds) = (dynamics(&full, &q, &qd), dynamics(&small, &qs, &qds));
            let pick = |m: &nalgebra::SMatrix<f64, 6, 6>| {
                nalgebra::SMatrix::<f64, 5, 5>::from_fn(|r, c| m[(keep[r], keep[c])])
            };
            close("M", &ds.mass, &pick(&df.mass), 1e-12);
            close("C", &ds.coriolis, &pick(&df.coriolis), 1e-12);
            let g = SVector::<f64, 5>::from_fn(|r, _| df.gravity[keep[r]]);
            close("g", &ds.gravity, &g, 1e-12);
            let pf = phic::model::FrameKinematics::frame_pose(&full, phic::model::TCP, &q).unwrap();
            let ps =
                phic::model::FrameKinematics::frame_pose(&small, phic::model::TCP, &qs).unwrap();
            close("pose", &ps.to_homogeneous(), &pf.to_homogeneous(), 1e-12);
        }
    }
}

/// A fixed joint whose composed rotation is at or near the roll-pitch-yaw
/// singularity (pitch ±π/2), followed by a movable joint and a frame: the
/// body and frame poses equal the product of the URDF transforms to 1e-12
/// (the composed origin is turned back into roll-pitch-yaw).
#[test]
fn composed_origins_near_gimbal_lock() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use phic::model::{FrameId, FrameKinematics};
    let h = std::f64::consts::FRAC_PI_2;
    for pitch in [h, -h, h - 1e-9, h - 1e-5, -h + 3e-8, 0.4] {
        let text = format!(
            r#"<robot name="g">
          <link name="base"/>
          <link name="a"><inertial><mass value="1"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="mid"/>
          <link name="b"><inertial><origin xyz="0.1 0.2 0.3"/><mass value="1"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="tool"/>
          <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
            <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
          <joint name="fix" type="fixed"><parent link="a"/><child link="mid"/>
            <origin xyz="0.1 0 0.2" rpy="0.3 {pitch} -0.7"/></joint>
          <link name="mid2"/>
          <joint name="fix2" type="fixed"><parent link="mid"/><child link="mid2"/>
            <origin xyz="0.01 0 0.02"/></joint>
          <joint name="j2" type="revolute"><parent link="mid2"/><child link="b"/>
            <origin xyz="0 0.3 0"/><axis xyz="1 0 0"/>
            <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
          <joint name="tool_fix" type="fixed"><parent link="b"/><child link="tool"/>
            <origin xyz="0.05 0 0.1" rpy="-0.4 {pitch} 1.1"/></joint>
          <joint name="tool_fix2" type="fixed"><parent link="tool"/><child link="tool2"/>
            <origin xyz="0 0.02 0"/></joint>
          <link name="tool2"/>
        </robot>"#
        );
        let opts = Options {
            frames: vec!["tool2".into()],
            ..Options::default()
        };
        let r = load::<2, 1>(&text, &opts).unwrap();
        let m = r.model::<f64>().unwrap();
        let t = |xyz: [f64; 3], rpy: [f64; 3]| {
            Isometry3::from_parts(
                Translation3::from(Vector3::from(xyz)),
                UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
            )
        };
        let mut seed = 5;
        for _ in 0..8 {
            let q: SVector<f64, 2> = random(&mut seed, 3.0);
            let expect = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[0])
                * t([0.1, 0.0, 0.2], [0.3, pitch, -0.7])
                * t([0.01, 0.0, 0.02], [0.0; 3])
                * t([0.0, 0.3, 0.0], [0.0; 3])
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), q[1])
                * t([0.05, 0.0, 0.1], [-0.4, pitch, 1.1])
                * t([0.0, 0.02, 0.0], [0.0; 3]);
            let got = m.frame_pose(FrameId(0), &q).unwrap();
            close(
                &format!("pitch {pitch}"),
                &got.to_homogeneous(),
                &expect.to_homogeneous(),
                1e-12,
            );
        }
    }
}

/// An inertial frame rotated by rpy `(0.3, 0.5, 0)` relative to its link,
/// with principal moments `(a, b, c)` at `(0.1, 0, 0)`, on a revolute `z`
/// joint: `M = (R D Rᵀ)_zz + m·0.1² = Σ_k R_zk² D_k + m·0.01` with
/// `R = Ry(0.5) Rx(0.3)` written out by hand (the transposed rotation would
/// give `Σ_k R_kz² D_k`, a different number).
#[test]
fn inertial_origin_rotates_the_tensor_into_the_link() {
    let (a, b, c, m) = (0.05, 0.03, 0.04, 2.0);
    let text = format!(
        r#"<robot name="i"><link name="base"/>
      <link name="l"><inertial><origin xyz="0.1 0 0" rpy="0.3 0.5 0"/><mass value="{m}"/>
        <inertia ixx="{a}" ixy="0" ixz="0" iyy="{b}" iyz="0" izz="{c}"/></inertial></link>
      <joint name="j" type="continuous"><parent link="base"/><child link="l"/><axis xyz="0 0 1"/></joint>
    </robot>"#
    );
    let r = load::<1, 0>(&text, &Options::default()).unwrap();
    let (r_, p_) = (0.3f64, 0.5f64);
    // Row z of Ry(p) Rx(r): (−sin p, cos p sin r, cos p cos r).
    let row = [-p_.sin(), p_.cos() * r_.sin(), p_.cos() * r_.cos()];
    let expect = row[0].powi(2) * a + row[1].powi(2) * b + row[2].powi(2) * c + m * 0.01;
    let mm = common::mass(&r.model::<f64>().unwrap(), &SVector::from([0.7]));
    assert!(
        (mm[(0, 0)] - expect).abs() < 1e-15,
        "{} vs {expect}",
        mm[(0, 0)]
    );
}
