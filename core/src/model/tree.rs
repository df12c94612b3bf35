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
//! - Internally each body is described in its *axis frame*, the body frame
//!   turned by a constant rotation `Q` with `Q e_z = axis` (see `Body`), so
//!   every joint moves about or along the local `z`; the public poses
//!   ([`KinematicTree::body_poses`]) are those of the body frames.

use nalgebra::{Matrix3, Rotation3, SVector, Vector3};

use super::spatial::{Inertia, Sv, Sym3};
use crate::error::Quantity;
use crate::linalg::all_finite;
use crate::{Error, Real};

mod desc;

use desc::inertia_entry;
pub use desc::{BodyDesc, FrameDesc, JointKind, Placement, TreeDesc};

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
    pub(crate) bodies: [Body<T>; N],
    /// `support[i][j]`: body `j` is body `i` or one of its ancestors.
    pub(crate) support: [[bool; N]; N],
    pub(crate) frames: [Frame<T>; F],
    pub(crate) gravity: Vector3<T>,
}

/// One body and its joint, as the algorithms use them.
///
/// Each body carries an *axis frame*: its body frame turned by a constant
/// rotation `Q` with `Q e_z = axis` (`Q = 1` for a `z` axis, a signed
/// permutation for the other coordinate axes). All constants are stored in
/// axis frames, so every joint moves about or along its local `z`: the joint
/// rotation is `Rz(q)` (a mix of two columns, no Rodrigues matrix) and the
/// world joint axis is the third column of the world orientation.
#[derive(Clone, Debug)]
pub(crate) struct Body<T: Real> {
    pub name: &'static str,
    pub parent: Option<usize>,
    pub kind: JointKind,
    /// Joint frame orientation in the parent's axis frame (the world for a
    /// root), `Q_pᵀ R_origin Q`.
    pub rot: Matrix3<T>,
    /// `rot ≠ I`: the joint frame is turned against the parent's axis
    /// frame (`false` for every body of a planar chain, whose product
    /// `R_p rot` [`KinematicTree::link`] then skips).
    pub turned: bool,
    /// Joint frame origin in the parent's axis frame, `Q_pᵀ xyz` (m).
    pub trans: Vector3<T>,
    /// Mass (kg).
    pub mass: T,
    /// Centre of mass in the axis frame, `Qᵀ c` (m).
    pub com: Vector3<T>,
    /// Rotational inertia about the centre of mass in axis-frame axes,
    /// `Qᵀ I_c Q` (kg·m²).
    pub inertia: Sym3<T>,
    /// `Q`: axis frame → body frame.
    pub axis_frame: Matrix3<T>,
}

/// A named frame, placed in the axis frame of its body.
#[derive(Clone, Debug)]
pub(crate) struct Frame<T: Real> {
    pub name: &'static str,
    pub body: usize,
    /// Orientation in the body's axis frame, `Qᵀ R` (frame → axis frame).
    pub rot: Matrix3<T>,
    /// Origin in the body's axis frame, `Qᵀ xyz` (m).
    pub trans: Vector3<T>,
}

/// One body after the forward recursion, world coordinates.
#[derive(Copy, Clone, Debug)]
pub(crate) struct Link<T: Real> {
    /// Orientation of the body's axis frame (axis frame → world).
    pub rot: Matrix3<T>,
    /// Body origin `p_i` (m).
    pub pos: Vector3<T>,
    /// Body spatial velocity `v_i = v_parent + S_i q̇_i` (zero without `q̇`).
    pub v: Sv<T>,
    /// Joint motion subspace `S_i`.
    pub s: Sv<T>,
    /// `Ṡ_i = v_i ×ₘ S_i` (zero without `q̇`).
    pub sdot: Sv<T>,
}

impl<T: Real> Link<T> {
    /// A placeholder (all entries zero).
    pub fn zero() -> Self {
        Self {
            rot: Matrix3::zeros(),
            pos: Vector3::zeros(),
            v: Sv::zero(),
            s: Sv::zero(),
            sdot: Sv::zero(),
        }
    }
}

/// Sets entries below 1e-15 in magnitude (rounding residues of quarter turns
/// such as `cos(π/2) ≈ 6e-17`) to exactly zero: the change is below f64
/// resolution, and in `f32` products of such residues along a chain would
/// otherwise become subnormal numbers, which are very slow on some FPUs.
fn clean<T: Real>(m: &Matrix3<f64>) -> Matrix3<T> {
    m.map(|x| nalgebra::convert::<f64, T>(if x.abs() < 1e-15 { 0.0 } else { x }))
}

/// Rotation matrix from roll-pitch-yaw (f64, residues cleaned as in [`clean`]).
fn rot_rpy(rpy: &[f64; 3]) -> Matrix3<f64> {
    let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
    r.matrix().map(|x| if x.abs() < 1e-15 { 0.0 } else { x })
}

/// A rotation `Q = [x, y, a]` taking `e_z` to the unit axis `a`: `x` is the
/// coordinate axis least aligned with `a` (first of x, y, z on ties) made
/// orthogonal to it, `y = a × x`. Exact for the coordinate axes (`Q = 1` for
/// `a = e_z`).
fn axis_frame(a: &Vector3<f64>) -> Matrix3<f64> {
    let m = a.abs();
    let e = if m.x <= m.y && m.x <= m.z {
        Vector3::x()
    } else if m.y <= m.z {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let x = (e - a * e.dot(a)).normalize();
    Matrix3::from_columns(&[x, a.cross(&x), *a])
}

fn vec3<T: Real>(v: &Vector3<f64>) -> Vector3<T> {
    v.map(nalgebra::convert::<f64, T>)
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Validates `desc` and converts it to scalar type `T`.
    ///
    /// Errors (all `Error::InvalidParameter { site, field }`, `site` naming
    /// the body — [`Site::Body`](crate::error::Site::Body) — or frame —
    /// [`Site::Frame`](crate::error::Site::Frame) — by its index
    /// in the description, [`Site::Model`](crate::error::Site::Model) for the gravity vector):
    /// - `Field::Parent`: a parent index `≥` the body's own index (not
    ///   topologically ordered), or a frame on a body `≥ N`;
    /// - `Field::JointAxis`: an axis that is non-finite or not of unit length
    ///   (relative tolerance 1e-6);
    /// - `Field::Inertia`: negative or non-finite mass, non-finite, non-symmetric
    ///   or non-positive-semi-definite inertia, inertia violating the triangle
    ///   inequality, or nonzero inertia on a zero mass;
    /// - `Field::Geometry`: a non-finite placement, centre of mass or gravity.
    pub fn new(desc: &TreeDesc<N, F>) -> Result<Self, Error> {
        desc.validate()?;

        let mut support = [[false; N]; N];
        for (i, b) in desc.bodies.iter().enumerate() {
            // parent < i was checked above, so the parent's row is complete.
            let parent_row = b.parent.and_then(|p| support.get(p).copied());
            if let Some(row) = support.get_mut(i) {
                if let Some(pr) = parent_row {
                    *row = pr;
                }
                if let Some(own) = row.get_mut(i) {
                    *own = true;
                }
            }
        }
        // Axis frames (f64): Q_i e_z = axis_i.
        let q: [Matrix3<f64>; N] = desc.bodies.map(|b| {
            let a = Vector3::from(b.axis);
            axis_frame(&(a / a.norm()))
        });
        let q_of = |i: Option<usize>| {
            i.and_then(|i| q.get(i).copied())
                .unwrap_or_else(Matrix3::identity)
        };
        let mut i = 0;
        let bodies = desc.bodies.map(|b| {
            let (qp, qi) = (q_of(b.parent), q_of(Some(i)));
            i += 1;
            let ic = Matrix3::from_fn(|r, c| {
                0.5 * (inertia_entry(&b.inertia, r, c) + inertia_entry(&b.inertia, c, r))
            });
            let rot: Matrix3<T> = clean(&(qp.transpose() * rot_rpy(&b.origin.rpy) * qi));
            Body {
                name: b.name,
                parent: b.parent,
                kind: b.joint,
                turned: rot != Matrix3::identity(),
                rot,
                trans: vec3(&(qp.transpose() * Vector3::from(b.origin.xyz))),
                mass: nalgebra::convert(b.mass),
                com: vec3(&(qi.transpose() * Vector3::from(b.com))),
                inertia: Sym3::from_upper(&clean(&(qi.transpose() * ic * qi))),
                axis_frame: clean(&qi),
            }
        });
        let frames = desc.frames.map(|f| {
            let qb = q_of(Some(f.body));
            Frame {
                name: f.name,
                body: f.body,
                rot: clean(&(qb.transpose() * rot_rpy(&f.origin.rpy))),
                trans: vec3(&(qb.transpose() * Vector3::from(f.origin.xyz))),
            }
        });
        Ok(Self {
            bodies,
            support,
            frames,
            gravity: vec3(&Vector3::from(desc.gravity)),
        })
    }

    /// Name of body `i` (`None` if out of range).
    pub fn body_name(&self, i: usize) -> Option<&'static str> {
        self.bodies.get(i).map(|b| b.name)
    }

    /// Parent of body `i` (`Some(None)` for a root body, `None` if out of range).
    pub fn parent(&self, i: usize) -> Option<Option<usize>> {
        self.bodies.get(i).map(|b| b.parent)
    }

    /// Joint kind of body `i` (`None` if out of range).
    pub fn joint_kind(&self, i: usize) -> Option<JointKind> {
        self.bodies.get(i).map(|b| b.kind)
    }

    /// The frame called `name`, if any.
    pub fn frame_by_name(&self, name: &str) -> Option<crate::model::FrameId> {
        self.frames
            .iter()
            .position(|f| f.name == name)
            .and_then(|k| u8::try_from(k).ok())
            .map(crate::model::FrameId)
    }

    /// Name of frame `id` (`None` if out of range).
    pub fn frame_name(&self, id: crate::model::FrameId) -> Option<&'static str> {
        self.frames.get(usize::from(id.0)).map(|f| f.name)
    }

    /// Gravitational acceleration in the world frame (m/s²).
    pub fn gravity_vector(&self) -> Vector3<T> {
        self.gravity
    }

    /// Total mass (kg).
    pub fn total_mass(&self) -> T {
        self.bodies.iter().fold(T::zero(), |a, b| a + b.mass)
    }

    /// `Error::NonFinite` for a non-finite `q` (`Position`) or `q̇` (`Velocity`).
    fn check_state(q: &SVector<T, N>, qd: Option<&SVector<T, N>>) -> Result<(), Error> {
        if !all_finite(q.as_slice().iter()) {
            return Err(Error::NonFinite(Quantity::Position));
        }
        if !qd.is_none_or(|qd| all_finite(qd.as_slice().iter())) {
            return Err(Error::NonFinite(Quantity::Velocity));
        }
        Ok(())
    }

    /// One step of the forward recursion: body `body` from its parent's link
    /// (`None`: attached to the world, at rest) and its joint position `q`
    /// and rate `q̇` (`None`: velocities and `Ṡ` zero).
    ///
    /// ```text
    /// R_j = R_p A,   p_j = p_p + R_p t,   z = R_j e_z          (joint frame, world axis)
    /// revolute:  R = R_j Rz(q),  p = p_j,      S = (z, p × z)
    /// prismatic: R = R_j,        p = p_j + z q, S = (0, z)
    /// v = v_p + S q̇,   Ṡ = v ×ₘ S   (S is fixed in the body and in its parent)
    /// ```
    pub(crate) fn link(
        body: &Body<T>,
        parent: Option<&Link<T>>,
        q: T,
        qd: Option<T>,
        out: &mut Link<T>,
    ) {
        let (rj, pj, vp) = match parent {
            Some(p) => (
                if body.turned { p.rot * body.rot } else { p.rot },
                p.pos + p.rot * body.trans,
                p.v,
            ),
            None => (body.rot, body.trans, Sv::zero()),
        };
        let z = Vector3::new(rj.m13, rj.m23, rj.m33);
        let (rot, pos, s) = match body.kind {
            JointKind::Revolute => {
                let (sn, cs) = q.joint_sin_cos();
                let x = Vector3::new(rj.m11, rj.m21, rj.m31);
                let y = Vector3::new(rj.m12, rj.m22, rj.m32);
                let rot = Matrix3::from_columns(&[x * cs + y * sn, y * cs - x * sn, z]);
                let s = Sv {
                    a: z,
                    l: pj.cross(&z),
                };
                (rot, pj, s)
            }
            JointKind::Prismatic => {
                let s = Sv {
                    a: Vector3::zeros(),
                    l: z,
                };
                (rj, pj + z * q, s)
            }
        };
        let (v, sdot) = match qd {
            Some(qd) => {
                let v = vp.add_scaled(&s, qd);
                (v, v.cross_motion(&s))
            }
            None => (Sv::zero(), Sv::zero()),
        };
        *out = Link {
            rot,
            pos,
            v,
            s,
            sdot,
        };
    }

    /// The forward recursion over all bodies (see [`Self::link`]).
    ///
    /// Errors on non-finite input.
    pub(crate) fn links(
        &self,
        q: &SVector<T, N>,
        qd: Option<&SVector<T, N>>,
        out: &mut [Link<T>; N],
    ) -> Result<(), Error> {
        Self::check_state(q, qd)?;
        for (i, (body, &qi)) in self.bodies.iter().zip(q.as_slice().iter()).enumerate() {
            let qdi = qd.and_then(|v| v.get(i).copied());
            let Some((done, rest)) = out.split_at_mut_checked(i) else {
                continue;
            };
            if let Some(slot) = rest.first_mut() {
                let parent = body.parent.and_then(|p| done.get(p));
                Self::link(body, parent, qi, qdi, slot);
            }
        }
        Ok(())
    }

    /// The forward recursion along the chain from the root to body `b` only
    /// (the bodies `j ⪯ b`, in index order, each the parent of the next),
    /// calling `visit(j, link_j)` on each; returns the link of `b`.
    ///
    /// Computes exactly what [`Self::links`] computes for those bodies, with
    /// no per-body storage. Errors on non-finite input or `b ≥ N`
    /// (`Error::UnknownFrame`).
    pub(crate) fn walk(
        &self,
        b: usize,
        q: &SVector<T, N>,
        qd: Option<&SVector<T, N>>,
        mut visit: impl FnMut(usize, &Link<T>),
    ) -> Result<Link<T>, Error> {
        Self::check_state(q, qd)?;
        let support = self.support.get(b).ok_or(Error::UnknownFrame)?;
        // Two buffers, parent and child, swapped by reference at each step.
        let (mut parent, mut child) = (Link::zero(), Link::zero());
        let (mut par, mut cur) = (&mut parent, &mut child);
        let mut started = false;
        for (i, ((body, &on), &qi)) in self
            .bodies
            .iter()
            .zip(support.iter())
            .zip(q.as_slice().iter())
            .enumerate()
        {
            if on {
                let qdi = qd.and_then(|v| v.get(i).copied());
                Self::link(body, started.then_some(&*par), qi, qdi, cur);
                visit(i, cur);
                core::mem::swap(&mut par, &mut cur);
                started = true;
            }
        }
        if started {
            Ok(*par)
        } else {
            Err(Error::UnknownFrame)
        }
    }

    /// Body `i` and its ancestors, from `i` towards the root (at most `N`
    /// items: parents have smaller indices).
    pub(crate) fn ancestors(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        core::iter::successors(Some(i), move |&j| self.bodies.get(j).and_then(|b| b.parent))
    }

    /// World spatial inertia of `body` at `link`: centre of mass
    /// `c = p + R c_axis`, `I_c = R I_c,axis Rᵀ` (see [`Inertia::of_body`]).
    pub(crate) fn body_inertia(body: &Body<T>, link: &Link<T>) -> Inertia<T> {
        let c = link.pos + link.rot * body.com;
        Inertia::of_body(body.mass, &c, &body.inertia.rotated(&link.rot))
    }

    /// Adds `x[i]` into `x[parent(i)]` for `i = N−1 … 0` (subtree sums).
    pub(crate) fn accumulate<X: for<'a> core::ops::AddAssign<&'a X>>(&self, x: &mut [X; N]) {
        for (i, body) in self.bodies.iter().enumerate().rev() {
            let (Some(p), Some((done, rest))) = (body.parent, x.split_at_mut_checked(i)) else {
                continue;
            };
            if let (Some(slot), Some(xi)) = (done.get_mut(p), rest.first()) {
                *slot += xi;
            }
        }
    }
}

#[cfg(test)]
mod tests;
