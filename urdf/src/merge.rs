//! Inertial data: the checks of one link's `<inertial>` and the merging of
//! rigidly attached links into one body.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Vector3};

use crate::UrdfError;

/// Relative tolerance of the semi-definiteness and triangle checks (that of
/// `phic::model::KinematicTree::new`).
const INERTIA_TOL: f64 = 1e-9;

/// Mass (kg), centre of mass (m) and rotational inertia about the centre of
/// mass (kg·m²), in one frame.
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Mass {
    pub mass: f64,
    pub com: Vector3<f64>,
    pub inertia: Matrix3<f64>,
}

impl Mass {
    const ZERO: Self = Self {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// The same body described in a frame in which its own frame has
    /// placement `pose`: `c' = p + R c`, `I' = R I Rᵀ` (exact for the identity).
    pub fn placed(&self, pose: &Isometry3<f64>) -> Self {
        if *pose == Isometry3::identity() {
            return *self;
        }
        let r = pose.rotation.to_rotation_matrix();
        let r = r.matrix();
        Self {
            mass: self.mass,
            com: (pose * Point3::from(self.com)).coords,
            inertia: symmetric(&(r * self.inertia * r.transpose())),
        }
    }

    /// Bodies in one frame merged into one: masses add, the centre of mass
    /// is the mass-weighted mean, each inertia moves to it by the
    /// parallel-axis theorem `I_c + m (|d|² 1 − d dᵀ)`, `d = c_k − c`.
    /// A single massive part is returned unchanged.
    pub fn merge(parts: &[Self]) -> Self {
        let parts: Vec<&Self> = parts.iter().filter(|p| p.mass > 0.0).collect();
        match parts.as_slice() {
            [] => Self::ZERO,
            [one] => **one,
            _ => {
                let mass: f64 = parts.iter().map(|p| p.mass).sum();
                let com = parts
                    .iter()
                    .fold(Vector3::zeros(), |a, p| a + p.com * p.mass)
                    / mass;
                let inertia = parts.iter().fold(Matrix3::zeros(), |a, p| {
                    let d = p.com - com;
                    a + p.inertia
                        + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * p.mass
                });
                Self {
                    mass,
                    com,
                    inertia: symmetric(&inertia),
                }
            }
        }
    }
}

fn symmetric(m: &Matrix3<f64>) -> Matrix3<f64> {
    (m + m.transpose()) * 0.5
}

/// Checks one link's inertial and returns it in the link frame: the centre
/// of mass at the inertial origin, the tensor rotated from the inertial
/// frame (its `rpy`) into the link frame, `I_link = R I Rᵀ`.
pub(crate) fn check_inertial(link: &str, i: &urdf_rs::Inertial) -> Result<Mass, UrdfError> {
    let bad = |reason| UrdfError::BadInertia {
        link: link.to_string(),
        reason,
    };
    let mass = i.mass.value;
    if !mass.is_finite() || mass < 0.0 {
        return Err(UrdfError::BadMass {
            link: link.to_string(),
            mass,
        });
    }
    let t = &i.inertia;
    let tensor = Matrix3::new(
        t.ixx, t.ixy, t.ixz, //
        t.ixy, t.iyy, t.iyz, //
        t.ixz, t.iyz, t.izz,
    );
    let com = Vector3::from(i.origin.xyz.0);
    let rpy = i.origin.rpy.0;
    if !tensor.iter().all(|x| x.is_finite()) {
        return Err(bad("not finite"));
    }
    if !com.iter().chain(rpy.iter()).all(|x| x.is_finite()) {
        return Err(bad("inertial origin not finite"));
    }
    let scale = tensor.amax();
    if mass == 0.0 {
        return if scale == 0.0 {
            Ok(Mass::ZERO)
        } else {
            Err(bad("nonzero inertia on a zero mass"))
        };
    }
    if scale > 0.0 {
        let tol = INERTIA_TOL * scale;
        let ev = tensor.symmetric_eigenvalues();
        if ev.iter().any(|&e| e < -tol) {
            return Err(bad("not positive semi-definite"));
        }
        let [a, b, c]: [f64; 3] = ev.into();
        if a + b < c - tol || a + c < b - tol || b + c < a - tol {
            return Err(bad("principal moments violate the triangle inequality"));
        }
    }
    let inertia = if rpy == [0.0; 3] {
        tensor
    } else {
        let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        let r = r.matrix();
        symmetric(&(r * tensor * r.transpose()))
    };
    Ok(Mass { mass, com, inertia })
}
