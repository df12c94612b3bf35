//! Tests of `tree.rs`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use super::*;
use crate::error::{Field, Site};
use crate::model::{JUSTIN, PLANAR_ARM};

fn err(site: Site, field: Field) -> Result<(), Error> {
    Err(Error::InvalidParameter { site, field })
}

fn build<const N: usize, const F: usize>(d: &TreeDesc<N, F>) -> Result<(), Error> {
    KinematicTree::<f64, N, F>::new(d).map(|_| ())
}

#[test]
fn builtin_descriptions_are_valid() {
    assert_eq!(build(&PLANAR_ARM), Ok(()));
    assert_eq!(build(&JUSTIN), Ok(()));
    assert!(KinematicTree::<f32, 17, 2>::new(&JUSTIN).is_ok());
}

#[test]
fn parents_must_be_topologically_ordered() {
    let mut d = PLANAR_ARM;
    d.bodies[2].parent = Some(2);
    assert_eq!(build(&d), err(Site::Body(2), Field::Parent));
    d.bodies[2].parent = Some(4);
    assert_eq!(build(&d), err(Site::Body(2), Field::Parent));
    let mut d = PLANAR_ARM;
    d.frames[0].body = 6;
    assert_eq!(build(&d), err(Site::Frame(0), Field::Parent));
}

#[test]
fn axis_must_be_unit_and_finite() {
    let mut d = PLANAR_ARM;
    d.bodies[1].axis = [0.0, 0.0, 1.0 + 1e-5];
    assert_eq!(build(&d), err(Site::Body(1), Field::JointAxis));
    d.bodies[1].axis = [0.0, 0.0, 0.0];
    assert_eq!(build(&d), err(Site::Body(1), Field::JointAxis));
    d.bodies[1].axis = [f64::NAN, 0.0, 1.0];
    assert_eq!(build(&d), err(Site::Body(1), Field::JointAxis));
    // Within tolerance: accepted (and renormalised).
    d.bodies[1].axis = [0.0, 0.0, 1.0 + 1e-8];
    assert_eq!(build(&d), Ok(()));
}

#[test]
fn inertia_must_be_physical() {
    let base = JUSTIN;
    let bad_inertias = [
        [[0.1, 0.01, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]], // not symmetric
        [[0.1, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 0.1]], // not PSD
        [[0.1, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]], // triangle inequality
        [[f64::INFINITY, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]],
    ];
    for i in bad_inertias {
        let mut d = base;
        d.bodies[4].inertia = i;
        assert_eq!(build(&d), err(Site::Body(4), Field::Inertia), "{i:?}");
    }
    let mut d = base;
    d.bodies[4].mass = -1.0;
    assert_eq!(build(&d), err(Site::Body(4), Field::Inertia));
    d.bodies[4].mass = f64::NAN;
    assert_eq!(build(&d), err(Site::Body(4), Field::Inertia));
    // Zero mass with nonzero inertia.
    d.bodies[4].mass = 0.0;
    assert_eq!(build(&d), err(Site::Body(4), Field::Inertia));
    // Zero mass and zero inertia: a massless body is allowed.
    d.bodies[4].inertia = [[0.0; 3]; 3];
    assert_eq!(build(&d), Ok(()));
}

#[test]
fn geometry_must_be_finite() {
    let mut d = PLANAR_ARM;
    d.bodies[3].origin.xyz[1] = f64::NAN;
    assert_eq!(build(&d), err(Site::Body(3), Field::Geometry));
    let mut d = PLANAR_ARM;
    d.bodies[3].origin.rpy[2] = f64::INFINITY;
    assert_eq!(build(&d), err(Site::Body(3), Field::Geometry));
    let mut d = PLANAR_ARM;
    d.bodies[3].com[0] = f64::NAN;
    assert_eq!(build(&d), err(Site::Body(3), Field::Geometry));
    let mut d = PLANAR_ARM;
    d.frames[0].origin.xyz[0] = f64::NEG_INFINITY;
    assert_eq!(build(&d), err(Site::Frame(0), Field::Geometry));
    let mut d = PLANAR_ARM;
    d.gravity[1] = f64::NAN;
    assert_eq!(build(&d), err(Site::Model, Field::Geometry));
}

#[test]
fn singular_mass_matrix_is_reported() {
    // A massless chain: M = 0, forward dynamics must fail cleanly.
    let mut d = PLANAR_ARM;
    for b in d.bodies.iter_mut() {
        b.mass = 0.0;
    }
    let t = KinematicTree::<f64, 6, 1>::new(&d).unwrap();
    let z = SVector::<f64, 6>::zeros();
    assert_eq!(
        t.forward_dynamics(&z, &z, &z, &z, &mut SVector::zeros()),
        Err(Error::MassMatrixNotPositiveDefinite)
    );
}

#[test]
fn accessors() {
    let t = KinematicTree::<f64, 17, 2>::new(&JUSTIN).unwrap();
    assert_eq!(t.body_name(0), Some("torso1"));
    assert_eq!(t.body_name(17), None);
    assert_eq!(t.parent(3), Some(Some(2)));
    assert_eq!(t.parent(0), Some(None));
    assert_eq!(t.joint_kind(5), Some(JointKind::Revolute));
    assert_eq!(
        t.frame_by_name("right_hand"),
        Some(crate::model::RIGHT_HAND)
    );
    assert_eq!(t.frame_name(crate::model::LEFT_HAND), Some("left_hand"));
    let m = t.total_mass();
    assert!((m - (33.0 + 2.0 * (4.0 * 2.3 + 1.6 + 1.5 + 1.1))).abs() < 1e-12);
}
