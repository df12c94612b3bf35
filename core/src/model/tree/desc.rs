//! The plain-data description of a tree ([`TreeDesc`]) and its validation.

use nalgebra::Matrix3;

use crate::error::{Field, Site};
use crate::Error;

/// The kind of a joint.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum JointKind {
    /// Rotation by `q` (rad) about the axis.
    Revolute,
    /// Translation by `q` (m) along the axis.
    Prismatic,
}

/// A fixed placement: translation `xyz` (m), then rotation from roll-pitch-yaw
/// `rpy` (rad), `R = Rz(yaw) Ry(pitch) Rx(roll)` (URDF convention).
///
/// A point `p` of the child frame has coordinates `xyz + R p` in the parent frame.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Placement {
    /// Translation of the child origin in the parent frame (m).
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw (rad).
    pub rpy: [f64; 3],
}

impl Placement {
    /// The identity placement.
    pub const IDENTITY: Self = Self {
        xyz: [0.0; 3],
        rpy: [0.0; 3],
    };

    /// A placement from translation (m) and roll-pitch-yaw (rad).
    pub const fn new(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self { xyz, rpy }
    }

    /// A pure translation (m).
    pub const fn xyz(x: f64, y: f64, z: f64) -> Self {
        Self {
            xyz: [x, y, z],
            rpy: [0.0; 3],
        }
    }
}

/// Description of one body and the joint that attaches it to its parent.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct BodyDesc {
    /// Name of the body (and of its joint).
    pub name: &'static str,
    /// Parent body index (`None`: attached to the world); must be `< ` this body's index.
    pub parent: Option<usize>,
    /// Joint kind.
    pub joint: JointKind,
    /// Unit joint axis in the joint frame.
    pub axis: [f64; 3],
    /// Placement of the joint frame in the parent body frame (or the world).
    pub origin: Placement,
    /// Mass (kg), `≥ 0`.
    pub mass: f64,
    /// Centre of mass in the body frame (m).
    pub com: [f64; 3],
    /// Rotational inertia about the centre of mass, body-frame axes (kg·m²);
    /// symmetric positive semi-definite, zero when the mass is zero.
    pub inertia: [[f64; 3]; 3],
}

impl BodyDesc {
    /// A body whose inertia is a point mass `mass` (kg) at `com` (m).
    pub const fn point_mass(
        name: &'static str,
        parent: Option<usize>,
        joint: JointKind,
        axis: [f64; 3],
        origin: Placement,
        mass: f64,
        com: [f64; 3],
    ) -> Self {
        Self {
            name,
            parent,
            joint,
            axis,
            origin,
            mass,
            com,
            inertia: [[0.0; 3]; 3],
        }
    }
}

/// Description of a named frame rigidly attached to a body.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FrameDesc {
    /// Name of the frame.
    pub name: &'static str,
    /// Index of the body carrying the frame.
    pub body: usize,
    /// Placement of the frame in the body frame.
    pub origin: Placement,
}

/// Plain-data description of a kinematic tree with `N` bodies and `F` frames.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct TreeDesc<const N: usize, const F: usize> {
    /// Bodies in topological order.
    pub bodies: [BodyDesc; N],
    /// Named frames.
    pub frames: [FrameDesc; F],
    /// Gravitational acceleration in the world frame (m/s²), e.g. `[0, 0, −9.81]`.
    pub gravity: [f64; 3],
}

impl<const N: usize, const F: usize> TreeDesc<N, F> {
    /// Checks the description (the errors are those of
    /// [`KinematicTree::new`](super::KinematicTree::new)).
    pub(super) fn validate(&self) -> Result<(), Error> {
        let desc = self;
        for (i, b) in desc.bodies.iter().enumerate() {
            let site = Site::Body(index16(i));
            if let Some(p) = b.parent {
                if p >= i {
                    return Err(invalid(site, Field::Parent));
                }
            }
            let n2 = b.axis.iter().map(|x| x * x).sum::<f64>();
            if !finite3(&b.axis) || (nalgebra::ComplexField::sqrt(n2) - 1.0).abs() > AXIS_TOL {
                return Err(invalid(site, Field::JointAxis));
            }
            check_placement(&b.origin).map_err(|e| e.at(site))?;
            if !finite3(&b.com) {
                return Err(invalid(site, Field::Geometry));
            }
            check_inertia(b).map_err(|e| e.at(site))?;
        }
        for (k, f) in desc.frames.iter().enumerate() {
            let site = Site::Frame(index16(k));
            if f.body >= N {
                return Err(invalid(site, Field::Parent));
            }
            check_placement(&f.origin).map_err(|e| e.at(site))?;
        }
        if !finite3(&desc.gravity) {
            return Err(invalid(Site::Model, Field::Geometry));
        }
        Ok(())
    }
}

/// Relative tolerance of the unit-axis check.
const AXIS_TOL: f64 = 1e-6;
/// Relative tolerance of the symmetry, semi-definiteness and triangle checks.
const INERTIA_TOL: f64 = 1e-9;

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn invalid(site: Site, field: Field) -> Error {
    Error::InvalidParameter { site, field }
}

/// The site of body (or frame) index `i`.
fn index16(i: usize) -> u16 {
    u16::try_from(i).unwrap_or(u16::MAX)
}

fn check_placement(p: &Placement) -> Result<(), Error> {
    if finite3(&p.xyz) && finite3(&p.rpy) {
        Ok(())
    } else {
        Err(invalid(Site::Part, Field::Geometry))
    }
}

/// Entry `(r, c)` of a body description's inertia (NaN out of range, which
/// the checks reject).
pub(super) fn inertia_entry(i: &[[f64; 3]; 3], r: usize, c: usize) -> f64 {
    i.get(r)
        .and_then(|row| row.get(c))
        .copied()
        .unwrap_or(f64::NAN)
}

fn check_inertia(b: &BodyDesc) -> Result<(), Error> {
    let i = Matrix3::from_fn(|r, c| inertia_entry(&b.inertia, r, c));
    if !b.mass.is_finite() || b.mass < 0.0 || !i.iter().all(|x| x.is_finite()) {
        return Err(invalid(Site::Part, Field::Inertia));
    }
    let scale = i.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    if b.mass == 0.0 {
        return if scale == 0.0 {
            Ok(())
        } else {
            Err(invalid(Site::Part, Field::Inertia))
        };
    }
    if scale == 0.0 {
        return Ok(());
    }
    let tol = INERTIA_TOL * scale;
    if (i - i.transpose()).iter().any(|x| x.abs() > tol) {
        return Err(invalid(Site::Part, Field::Inertia));
    }
    let ev = i.symmetric_eigenvalues();
    if ev.iter().any(|&e| e < -tol) {
        return Err(invalid(Site::Part, Field::Inertia));
    }
    // Principal moments of a physical body satisfy the triangle inequality.
    let [a, b2, c]: [f64; 3] = ev.into();
    if a + b2 < c - tol || a + c < b2 - tol || b2 + c < a - tol {
        return Err(invalid(Site::Part, Field::Inertia));
    }
    Ok(())
}
