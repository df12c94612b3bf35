//! Code generation (`phic_urdf::codegen::rust_source`): the committed
//! generated sources are fresh (equal to what the generator writes today),
//! and compiled here they give the same description, `M`, `C`, `g`, frame
//! poses, `J` and `J̇` as the model loaded from the URDF.
//!
//! The Panda's generated source is the firmware's model
//! (`firmware/src/panda_model.rs`); the planar arm's (exported to URDF and
//! imported: a prismatic root, a frame) is a test fixture.
//! Regenerate both with `PHIC_REGENERATE=1 cargo test --release -p phic-urdf
//! --test codegen` (or the Panda's with `phic-sim codegen`, see the message).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{random, same_model};
use nalgebra::SVector;
use phic::model::{KinematicTree, TreeDesc, PLANAR_ARM};
use phic_urdf::codegen::rust_source;
use phic_urdf::{load, Options};

// Generated numbers are the URDF's (π/2 written out), not all items are read.
#[allow(dead_code, clippy::approx_constant)]
mod panda_gen {
    include!("../../firmware/src/panda_model.rs");
}
#[allow(dead_code, clippy::approx_constant)]
mod planar_gen {
    include!("generated/planar.rs");
}

const PANDA_FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/src/panda_model.rs"
);
const PLANAR_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/generated/planar.rs");

/// Fails unless `path` holds `text`; rewrites it under `PHIC_REGENERATE=1`.
fn fresh(path: &str, text: &str, how: &str) {
    if std::env::var_os("PHIC_REGENERATE").is_some() {
        std::fs::write(path, text).unwrap();
    }
    let on_disk = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        on_disk == text,
        "{path} is stale: regenerate it ({how}, or PHIC_REGENERATE=1 cargo test --release \
         -p phic-urdf --test codegen)"
    );
}

/// The generated description equals the loaded one bit for bit, and both
/// give the same dynamics and frame kinematics to 1e-12 at 32 random states.
fn same<const N: usize, const F: usize>(generated: &TreeDesc<N, F>, loaded: &TreeDesc<N, F>) {
    assert_eq!(generated, loaded);
    let a = KinematicTree::<f64, N, F>::new(generated).unwrap();
    let b = KinematicTree::<f64, N, F>::new(loaded).unwrap();
    let mut seed = 0x5eed_u64 + N as u64;
    for _ in 0..32 {
        let q: SVector<f64, N> = random(&mut seed, 3.0);
        let qd: SVector<f64, N> = random(&mut seed, 2.0);
        same_model(&a, &b, &q, &qd, 1e-12);
    }
}

#[test]
fn generated_panda_is_fresh_and_is_the_loaded_panda() {
    // Property: the firmware's Panda model is what codegen writes for the
    // Panda of phic_urdf::panda::load (fingers locked at 0.02 m, frames
    // panda_hand and panda_link4), and it is the same model.
    let robot = phic_urdf::panda::load().unwrap();
    fresh(
        PANDA_FILE,
        &rust_source(&robot.parts(), "PANDA"),
        "phic-sim codegen urdf/data/panda.urdf --lock panda_finger_joint1=0.02 \
         --lock panda_finger_joint2=0.02 --frame panda_hand --frame panda_link4 \
         --name PANDA -o firmware/src/panda_model.rs",
    );
    same(&panda_gen::PANDA, &robot.desc);
    assert_eq!(panda_gen::PANDA_PANDA_HAND, phic_urdf::panda::HAND);
    assert_eq!(panda_gen::PANDA_PANDA_LINK4, phic_urdf::panda::ELBOW);
    assert_eq!(panda_gen::PANDA_JOINTS, robot.joint_names());
    for (i, j) in robot.joints.iter().enumerate() {
        assert_eq!(panda_gen::PANDA_LOWER[i], j.limits.lower);
        assert_eq!(panda_gen::PANDA_UPPER[i], j.limits.upper);
        assert_eq!(panda_gen::PANDA_VELOCITY[i], j.limits.velocity);
        assert_eq!(panda_gen::PANDA_EFFORT[i], j.limits.effort);
    }
}

#[test]
fn generated_planar_arm_is_fresh_and_is_the_planar_arm() {
    // Property: a prismatic root joint and continuous joints (infinite
    // position limits) survive generation; the generated constant is the
    // built-in PLANAR_ARM through its URDF.
    let mut text = String::new();
    PLANAR_ARM.write_urdf("phic_planar_arm", &mut text).unwrap();
    let options = Options {
        frames: vec!["tcp".into()],
        gravity: PLANAR_ARM.gravity,
        ..Options::default()
    };
    let robot = load::<6, 1>(&text, &options).unwrap();
    fresh(
        PLANAR_FILE,
        &rust_source(&robot.parts(), "PLANAR"),
        "phic-sim urdf planar > planar.urdf && phic-sim codegen planar.urdf --frame tcp \
         --gravity 0,-9.81,0 --name PLANAR -o urdf/tests/generated/planar.rs",
    );
    same(&planar_gen::PLANAR, &robot.desc);
    same(&planar_gen::PLANAR, &PLANAR_ARM);
    assert_eq!(planar_gen::PLANAR_TCP, phic::model::TCP);
    assert_eq!(planar_gen::PLANAR_UPPER[1], f64::INFINITY);
}

#[test]
fn literals_read_back_to_the_same_bits() {
    // Property: the generator's number format round-trips awkward values
    // (not only the ones in the two models).
    let robot = phic_urdf::panda::load().unwrap();
    let mut parts = robot.parts();
    parts.bodies[0].com = [0.1 + 0.2, -1e-300, 1.0 / 3.0];
    let src = rust_source(&parts, "X");
    assert!(src.contains("com: [0.30000000000000004, -1e-300, 0.3333333333333333]"));
    for lit in ["0.30000000000000004", "-1e-300", "0.3333333333333333"] {
        let v: f64 = lit.parse().unwrap();
        assert_eq!(format!("{v:?}"), lit);
    }
}
