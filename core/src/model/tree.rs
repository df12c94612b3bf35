//! The kinematic tree: description, validation, and the shared kinematic pass.
//!
//! A tree of `N` bodies, each attached to its parent (or to the world) by one
//! joint, plus `F` named frames rigidly attached to bodies. The description
//! ([`TreeDesc`]) is plain `f64` data, `const`-constructible, and mirrors URDF
//! (`<origin xyz rpy>`, `<axis>`, `<inertial>`), so the same description runs
//! on an MCU and can be exported as URDF. [`KinematicTree::new`] validates it
//! and converts it to the scalar type `T` (`f32` or `f64`).
//!
//! ## Conventions
//!
//! - Body `i` has a joint frame placed in its parent body frame (or the world)
//!   by `origin` (translation `xyz` in m, then rotation `R = Rz(yaw) Ry(pitch)
//!   Rx(roll)` from `rpy` in rad, as in URDF). The body frame is the joint frame
//!   moved by the joint: rotated by `q_i` (rad) about `axis` for a revolute
//!   joint, translated by `q_i` (m) along `axis` for a prismatic one. The axis
//!   is a unit vector in the joint frame (hence also in the body frame).
//! - Parents precede children (topological order): `parent < i`.
//! - Inertial data are in the body frame: mass `m` (kg), centre of mass `c`
//!   (m), rotational inertia `I_c` about the centre of mass (kg·m²).
//! - All dynamics algorithms work with spatial vectors in world coordinates
//!   (Plücker coordinates at the world origin, angular part first):
//!   motion `v = (ω, v_O)`, force `f = (n_O, f)`, where `v_O` is the velocity of
//!   the body point that coincides with the world origin.

use nalgebra::{Matrix3, Matrix6, Rotation3, SVector, Vector3, Vector6};

use crate::error::{Field, Quantity};
use crate::{Error, Real};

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

/// A validated kinematic tree in scalar type `T`, `N` joints (= bodies), `F` frames.
///
/// Implements [`crate::model::RobotModel`] and [`crate::model::FrameKinematics`].
///
/// ```
/// use nalgebra::{SMatrix, SVector};
/// use phic::model::{justin, Dynamics, FrameKinematics, RobotModel, JUSTIN_Q0, LEFT_HAND, RIGHT_HAND};
///
/// let robot = justin::<f64>()?;
/// let q = SVector::<f64, 17>::from_row_slice(&JUSTIN_Q0);
/// let qd = SVector::<f64, 17>::zeros();
/// let mut d = Dynamics::default();
/// robot.dynamics(&q, &qd, &mut d)?; // M (kg·m²), C, g (N·m)
/// let (mut j, mut jdot) = (SMatrix::<f64, 6, 17>::zeros(), SMatrix::<f64, 6, 17>::zeros());
/// robot.frame_jacobian(LEFT_HAND, &q, &qd, &mut j, &mut jdot)?;
/// // Or everything at once, sharing one kinematic pass:
/// let (mut js, mut jds) = ([SMatrix::zeros(); 2], [SMatrix::zeros(); 2]);
/// robot.dynamics_and_jacobians(&q, &qd, &mut d, &[LEFT_HAND, RIGHT_HAND], &mut js, &mut jds)?;
/// assert_eq!(js[0], j);
/// # Ok::<(), phic::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct KinematicTree<T: Real, const N: usize, const F: usize> {
    pub(crate) names: [&'static str; N],
    pub(crate) parent: [Option<usize>; N],
    pub(crate) kind: [JointKind; N],
    pub(crate) axis: [Vector3<T>; N],
    pub(crate) place_rot: [Matrix3<T>; N],
    pub(crate) place_trans: [Vector3<T>; N],
    pub(crate) mass: [T; N],
    pub(crate) com: [Vector3<T>; N],
    pub(crate) inertia: [Matrix3<T>; N],
    /// `support[i][j]`: body `j` is body `i` or one of its ancestors.
    pub(crate) support: [[bool; N]; N],
    pub(crate) frame_names: [&'static str; F],
    pub(crate) frame_body: [usize; F],
    pub(crate) frame_rot: [Matrix3<T>; F],
    pub(crate) frame_trans: [Vector3<T>; F],
    pub(crate) gravity: Vector3<T>,
}

/// Relative tolerance of the unit-axis check.
const AXIS_TOL: f64 = 1e-6;
/// Relative tolerance of the symmetry, semi-definiteness and triangle checks.
const INERTIA_TOL: f64 = 1e-9;

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn invalid(field: Field) -> Error {
    Error::InvalidParameter { level: 0, field }
}

/// Rotation matrix from roll-pitch-yaw, with entries below 1e-15 in magnitude
/// (the `cos(π/2) ≈ 6e-17` residue of quarter turns) set to exactly zero: the
/// change is below f64 resolution, and in `f32` products of such residues
/// along a chain would otherwise become subnormal numbers, which are very slow
/// on some FPUs.
fn rot_rpy<T: Real>(rpy: &[f64; 3]) -> Matrix3<T> {
    let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
    r.matrix()
        .map(|x| nalgebra::convert::<f64, T>(if x.abs() < 1e-15 { 0.0 } else { x }))
}

fn vec3<T: Real>(v: &[f64; 3]) -> Vector3<T> {
    Vector3::new(
        nalgebra::convert(v[0]),
        nalgebra::convert(v[1]),
        nalgebra::convert(v[2]),
    )
}

fn check_placement(p: &Placement) -> Result<(), Error> {
    if finite3(&p.xyz) && finite3(&p.rpy) {
        Ok(())
    } else {
        Err(invalid(Field::Geometry))
    }
}

fn check_inertia(b: &BodyDesc) -> Result<(), Error> {
    let i = Matrix3::from_fn(|r, c| b.inertia[r][c]);
    if !b.mass.is_finite() || b.mass < 0.0 || !i.iter().all(|x| x.is_finite()) {
        return Err(invalid(Field::Inertia));
    }
    let scale = i.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    if b.mass == 0.0 {
        return if scale == 0.0 {
            Ok(())
        } else {
            Err(invalid(Field::Inertia))
        };
    }
    if scale == 0.0 {
        return Ok(());
    }
    let tol = INERTIA_TOL * scale;
    if (i - i.transpose()).iter().any(|x| x.abs() > tol) {
        return Err(invalid(Field::Inertia));
    }
    let ev = i.symmetric_eigenvalues();
    if ev.iter().any(|&e| e < -tol) {
        return Err(invalid(Field::Inertia));
    }
    // Principal moments of a physical body satisfy the triangle inequality.
    let (a, b2, c) = (ev[0], ev[1], ev[2]);
    if a + b2 < c - tol || a + c < b2 - tol || b2 + c < a - tol {
        return Err(invalid(Field::Inertia));
    }
    Ok(())
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Validates `desc` and converts it to scalar type `T`.
    ///
    /// Errors (all `Error::InvalidParameter { level: 0, field }`):
    /// - `Field::Parent`: a parent index `≥` the body's own index (not
    ///   topologically ordered), or a frame on a body `≥ N`;
    /// - `Field::JointAxis`: an axis that is non-finite or not of unit length
    ///   (relative tolerance 1e-6);
    /// - `Field::Inertia`: negative or non-finite mass, non-finite, non-symmetric
    ///   or non-positive-semi-definite inertia, inertia violating the triangle
    ///   inequality, or nonzero inertia on a zero mass;
    /// - `Field::Geometry`: a non-finite placement, centre of mass or gravity.
    pub fn new(desc: &TreeDesc<N, F>) -> Result<Self, Error> {
        for (i, b) in desc.bodies.iter().enumerate() {
            if let Some(p) = b.parent {
                if p >= i {
                    return Err(invalid(Field::Parent));
                }
            }
            let n2 = b.axis.iter().map(|x| x * x).sum::<f64>();
            if !finite3(&b.axis) || (nalgebra::ComplexField::sqrt(n2) - 1.0).abs() > AXIS_TOL {
                return Err(invalid(Field::JointAxis));
            }
            check_placement(&b.origin)?;
            if !finite3(&b.com) {
                return Err(invalid(Field::Geometry));
            }
            check_inertia(b)?;
        }
        for f in desc.frames.iter() {
            if f.body >= N {
                return Err(invalid(Field::Parent));
            }
            check_placement(&f.origin)?;
        }
        if !finite3(&desc.gravity) {
            return Err(invalid(Field::Geometry));
        }

        let parent: [Option<usize>; N] = core::array::from_fn(|i| desc.bodies[i].parent);
        let mut support = [[false; N]; N];
        for i in 0..N {
            support[i][i] = true;
            if let Some(p) = parent[i] {
                // p < i was checked above, so row p is complete.
                let row = support[p];
                for j in 0..N {
                    support[i][j] |= row[j];
                }
            }
        }
        Ok(Self {
            names: core::array::from_fn(|i| desc.bodies[i].name),
            parent,
            kind: core::array::from_fn(|i| desc.bodies[i].joint),
            axis: core::array::from_fn(|i| {
                let a = desc.bodies[i].axis;
                let n = nalgebra::ComplexField::sqrt(a.iter().map(|x| x * x).sum::<f64>());
                vec3(&[a[0] / n, a[1] / n, a[2] / n])
            }),
            place_rot: core::array::from_fn(|i| rot_rpy(&desc.bodies[i].origin.rpy)),
            place_trans: core::array::from_fn(|i| vec3(&desc.bodies[i].origin.xyz)),
            mass: core::array::from_fn(|i| nalgebra::convert(desc.bodies[i].mass)),
            com: core::array::from_fn(|i| vec3(&desc.bodies[i].com)),
            inertia: core::array::from_fn(|i| {
                let m = desc.bodies[i].inertia;
                // Symmetrise exactly (the check allowed a tiny asymmetry).
                Matrix3::from_fn(|r, c| nalgebra::convert(0.5 * (m[r][c] + m[c][r])))
            }),
            support,
            frame_names: core::array::from_fn(|k| desc.frames[k].name),
            frame_body: core::array::from_fn(|k| desc.frames[k].body),
            frame_rot: core::array::from_fn(|k| rot_rpy(&desc.frames[k].origin.rpy)),
            frame_trans: core::array::from_fn(|k| vec3(&desc.frames[k].origin.xyz)),
            gravity: vec3(&desc.gravity),
        })
    }

    /// Name of body `i` (`None` if out of range).
    pub fn body_name(&self, i: usize) -> Option<&'static str> {
        self.names.get(i).copied()
    }

    /// Parent of body `i` (`Some(None)` for a root body, `None` if out of range).
    pub fn parent(&self, i: usize) -> Option<Option<usize>> {
        self.parent.get(i).copied()
    }

    /// Joint kind of body `i` (`None` if out of range).
    pub fn joint_kind(&self, i: usize) -> Option<JointKind> {
        self.kind.get(i).copied()
    }

    /// The frame called `name`, if any.
    pub fn frame_by_name(&self, name: &str) -> Option<crate::model::FrameId> {
        self.frame_names
            .iter()
            .position(|n| *n == name)
            .and_then(|k| u8::try_from(k).ok())
            .map(crate::model::FrameId)
    }

    /// Name of frame `id` (`None` if out of range).
    pub fn frame_name(&self, id: crate::model::FrameId) -> Option<&'static str> {
        self.frame_names.get(usize::from(id.0)).copied()
    }

    /// Gravitational acceleration in the world frame (m/s²).
    pub fn gravity_vector(&self) -> Vector3<T> {
        self.gravity
    }

    /// Total mass (kg).
    pub fn total_mass(&self) -> T {
        self.mass.iter().fold(T::zero(), |a, &m| a + m)
    }

    /// The kinematic pass shared by all algorithms (see [`Kin`]).
    ///
    /// Without `qd` the velocities and `Ṡ` are zero. Errors on non-finite input.
    pub(crate) fn kin(
        &self,
        q: &SVector<T, N>,
        qd: Option<&SVector<T, N>>,
    ) -> Result<Kin<T, N>, Error> {
        if !q.iter().all(|x| x.is_finite()) {
            return Err(Error::NonFinite(Quantity::Position));
        }
        if let Some(qd) = qd {
            if !qd.iter().all(|x| x.is_finite()) {
                return Err(Error::NonFinite(Quantity::Velocity));
            }
        }
        let mut k = Kin {
            rot: [Matrix3::identity(); N],
            pos: [Vector3::zeros(); N],
            s: [Vector6::zeros(); N],
            v: [Vector6::zeros(); N],
            sdot: [Vector6::zeros(); N],
        };
        for i in 0..N {
            let (r_p, p_p, v_p) = match self.parent[i]
                .and_then(|p| Some((*k.rot.get(p)?, *k.pos.get(p)?, *k.v.get(p)?)))
            {
                Some(x) => x,
                None => (Matrix3::identity(), Vector3::zeros(), Vector6::zeros()),
            };
            let r_j = r_p * self.place_rot[i];
            let p_j = p_p + r_p * self.place_trans[i];
            let z = r_j * self.axis[i];
            let qi = q[i];
            let (r_b, p_b, s) = match self.kind[i] {
                JointKind::Revolute => {
                    let r = r_j * axis_rotation(&self.axis[i], qi);
                    let s = Vector6::new(z.x, z.y, z.z, T::zero(), T::zero(), T::zero());
                    let lin = p_j.cross(&z);
                    let mut s = s;
                    s.fixed_rows_mut::<3>(3).copy_from(&lin);
                    (r, p_j, s)
                }
                JointKind::Prismatic => {
                    let s = Vector6::new(T::zero(), T::zero(), T::zero(), z.x, z.y, z.z);
                    (r_j, p_j + z * qi, s)
                }
            };
            k.rot[i] = r_b;
            k.pos[i] = p_b;
            k.s[i] = s;
            if let Some(qd) = qd {
                let v = v_p + s * qd[i];
                k.v[i] = v;
                // S_i is fixed in body i (and in its parent): Ṡ_i = v_i ×ₘ S_i.
                k.sdot[i] = cross_motion(&v, &s);
            }
        }
        Ok(k)
    }

    /// Spatial inertia of body `i` in world coordinates at the world origin,
    /// `I = [[I_c + m [c]×[c]×ᵀ, m [c]×], [m [c]×ᵀ, m 1]]` with `c` the world
    /// centre of mass and `I_c = R I_c,body Rᵀ`.
    pub(crate) fn spatial_inertia(&self, k: &Kin<T, N>, i: usize) -> Matrix6<T> {
        let r = &k.rot[i];
        let m = self.mass[i];
        let c = k.pos[i] + r * self.com[i];
        let ic = r * self.inertia[i] * r.transpose();
        let cx = c.cross_matrix();
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(ic + cx * cx.transpose() * m));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(cx * m));
        out.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(cx.transpose() * m));
        out.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * m));
        out
    }

    /// World centre of mass of body `i` (m).
    pub(crate) fn com_world(&self, k: &Kin<T, N>, i: usize) -> Vector3<T> {
        k.pos[i] + k.rot[i] * self.com[i]
    }

    /// Adds `x[i]` into `x[parent(i)]` for `i = N−1 … 0` (subtree sums).
    pub(crate) fn accumulate<X: Copy + core::ops::AddAssign>(&self, x: &mut [X; N]) {
        for i in (0..N).rev() {
            let xi = x[i];
            if let Some(slot) = self.parent[i].and_then(|p| x.get_mut(p)) {
                *slot += xi;
            }
        }
    }
}

/// Results of the kinematic pass, all in world coordinates.
#[derive(Clone, Debug)]
pub(crate) struct Kin<T: Real, const N: usize> {
    /// Body orientation `R_i` (body → world).
    pub rot: [Matrix3<T>; N],
    /// Body origin `p_i` (m).
    pub pos: [Vector3<T>; N],
    /// Joint motion subspace `S_i` (spatial, at the world origin).
    pub s: [Vector6<T>; N],
    /// Body spatial velocity `v_i = Σ_{j ⪯ i} S_j q̇_j`.
    pub v: [Vector6<T>; N],
    /// `Ṡ_i = v_i ×ₘ S_i`.
    pub sdot: [Vector6<T>; N],
}

/// Rotation by `angle` about the unit `axis` (Rodrigues):
/// `R = I + sin θ [a]× + (1 − cos θ) [a]×²`.
pub(crate) fn axis_rotation<T: Real>(axis: &Vector3<T>, angle: T) -> Matrix3<T> {
    let (s, c) = angle.joint_sin_cos();
    let k = axis.cross_matrix();
    Matrix3::identity() + k * s + k * k * (T::one() - c)
}

/// Spatial motion cross product `v ×ₘ u = (ω × u_ω, v_O × u_ω + ω × u_O)`.
pub(crate) fn cross_motion<T: Real>(v: &Vector6<T>, u: &Vector6<T>) -> Vector6<T> {
    let w = v.fixed_rows::<3>(0);
    let v0 = v.fixed_rows::<3>(3);
    let uw = u.fixed_rows::<3>(0);
    let u0 = u.fixed_rows::<3>(3);
    let a = w.cross(&uw);
    let b = v0.cross(&uw) + w.cross(&u0);
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

/// Spatial force cross product `v ×* f = (ω × n + v_O × f, ω × f)`.
pub(crate) fn cross_force<T: Real>(v: &Vector6<T>, f: &Vector6<T>) -> Vector6<T> {
    let w = v.fixed_rows::<3>(0);
    let v0 = v.fixed_rows::<3>(3);
    let n = f.fixed_rows::<3>(0);
    let f0 = f.fixed_rows::<3>(3);
    let a = w.cross(&n) + v0.cross(&f0);
    let b = w.cross(&f0);
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::model::{JUSTIN, PLANAR_ARM};

    fn err(field: Field) -> Result<(), Error> {
        Err(Error::InvalidParameter { level: 0, field })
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
        assert_eq!(build(&d), err(Field::Parent));
        d.bodies[2].parent = Some(4);
        assert_eq!(build(&d), err(Field::Parent));
        let mut d = PLANAR_ARM;
        d.frames[0].body = 6;
        assert_eq!(build(&d), err(Field::Parent));
    }

    #[test]
    fn axis_must_be_unit_and_finite() {
        let mut d = PLANAR_ARM;
        d.bodies[1].axis = [0.0, 0.0, 1.0 + 1e-5];
        assert_eq!(build(&d), err(Field::JointAxis));
        d.bodies[1].axis = [0.0, 0.0, 0.0];
        assert_eq!(build(&d), err(Field::JointAxis));
        d.bodies[1].axis = [f64::NAN, 0.0, 1.0];
        assert_eq!(build(&d), err(Field::JointAxis));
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
            assert_eq!(build(&d), err(Field::Inertia), "{i:?}");
        }
        let mut d = base;
        d.bodies[4].mass = -1.0;
        assert_eq!(build(&d), err(Field::Inertia));
        d.bodies[4].mass = f64::NAN;
        assert_eq!(build(&d), err(Field::Inertia));
        // Zero mass with nonzero inertia.
        d.bodies[4].mass = 0.0;
        assert_eq!(build(&d), err(Field::Inertia));
        // Zero mass and zero inertia: a massless body is allowed.
        d.bodies[4].inertia = [[0.0; 3]; 3];
        assert_eq!(build(&d), Ok(()));
    }

    #[test]
    fn geometry_must_be_finite() {
        let mut d = PLANAR_ARM;
        d.bodies[3].origin.xyz[1] = f64::NAN;
        assert_eq!(build(&d), err(Field::Geometry));
        let mut d = PLANAR_ARM;
        d.bodies[3].origin.rpy[2] = f64::INFINITY;
        assert_eq!(build(&d), err(Field::Geometry));
        let mut d = PLANAR_ARM;
        d.bodies[3].com[0] = f64::NAN;
        assert_eq!(build(&d), err(Field::Geometry));
        let mut d = PLANAR_ARM;
        d.frames[0].origin.xyz[0] = f64::NEG_INFINITY;
        assert_eq!(build(&d), err(Field::Geometry));
        let mut d = PLANAR_ARM;
        d.gravity[1] = f64::NAN;
        assert_eq!(build(&d), err(Field::Geometry));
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
            t.forward_dynamics(&z, &z, &z, &z),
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
}
