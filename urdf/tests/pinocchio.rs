//! The loaded Panda against Pinocchio's reduced model of the same URDF
//! (`buildReducedModel` with both finger joints locked at 0.02 m): `M`, `g`,
//! the Coriolis vector `C q̇`, hand and elbow poses and the hand Jacobian at
//! three states, to 1e-12 relative. The numbers were written by
//! `reference/pinocchio_panda.py` (Pinocchio 4.1.0), an implementation
//! independent of phic's (its own URDF parser, frame and inertia handling).
//!
//! Pinocchio's Coriolis matrix is one of many with `Ṁ = C + Cᵀ`, so only
//! `C q̇` (unique) is compared entry by entry; phic's `C` is the Christoffel
//! one (checked in `core`).

#![allow(clippy::unwrap_used)]

mod common;

use common::close;
use nalgebra::{SMatrix, SVector};
use phic::model::{FrameKinematics, KinematicTree};
use phic_urdf::panda::{ELBOW, HAND};

/// Pinocchio's numbers at one state (matrices row by row).
struct Reference {
    q: [f64; 7],
    qd: [f64; 7],
    mass: [[f64; 7]; 7],
    coriolis: [[f64; 7]; 7],
    gravity: [f64; 7],
    hand_position: [f64; 3],
    hand_rotation: [[f64; 3]; 3],
    elbow_position: [f64; 3],
    hand_jacobian: [[f64; 7]; 6],
}

include!("reference/pinocchio_panda.rs");

fn mat<const R: usize, const C: usize>(a: &[[f64; C]; R]) -> SMatrix<f64, R, C> {
    SMatrix::from_fn(|r, c| a[r][c])
}

#[test]
fn panda_matches_pinocchio() {
    let m: KinematicTree<f64, 7, 2> = phic_urdf::panda::load().unwrap().model().unwrap();
    for r in &REFERENCES {
        let (q, qd) = (SVector::from(r.q), SVector::from(r.qd));
        let d = common::dynamics(&m, &q, &qd);
        println!(
            "max |ΔM| {:.1e}, |Δg| {:.1e}, |Δ(C q̇)| {:.1e}",
            (d.mass - mat(&r.mass)).amax(),
            (d.gravity - SVector::from(r.gravity)).amax(),
            (d.coriolis * qd - mat(&r.coriolis) * qd).amax()
        );
        close("M", &d.mass, &mat(&r.mass), 1e-12);
        close("g", &d.gravity, &SVector::from(r.gravity), 1e-12);
        close("C q̇", &(d.coriolis * qd), &(mat(&r.coriolis) * qd), 1e-12);
        let hand = m.frame_pose(HAND, &q).unwrap();
        close(
            "hand position",
            &hand.translation.vector,
            &SVector::from(r.hand_position),
            1e-12,
        );
        close(
            "hand rotation",
            hand.rotation.to_rotation_matrix().matrix(),
            &mat(&r.hand_rotation),
            1e-12,
        );
        let elbow = m.frame_pose(ELBOW, &q).unwrap();
        close(
            "elbow position",
            &elbow.translation.vector,
            &SVector::from(r.elbow_position),
            1e-12,
        );
        let (j, _) = common::jacobian(&m, HAND, &q, &qd);
        close("hand J", &j, &mat(&r.hand_jacobian), 1e-12);
    }
}
