//! Forward kinematics of bodies and frames, frame Jacobians and their time
//! derivative ([`FrameKinematics`]).
//!
//! A frame on body `b` at world position `p_f` has the world-aligned Jacobian
//! column, for each joint `j ⪯ b` with world motion subspace `S_j = (ω_j, v_j)`
//! (at the world origin),
//!
//! ```text
//! J_j = ( v_j + ω_j × p_f ,  ω_j )      (rows 0–2: m/s, rows 3–5: rad/s per unit rate)
//! ```
//!
//! i.e. `(z_j × (p_f − p_j), z_j)` for a revolute and `(z_j, 0)` for a
//! prismatic joint; other columns are zero. Its exact time derivative uses
//! `Ṡ_j = v_j ×ₘ S_j = (ω̇_j, v̇_j)` and the frame-origin velocity
//! `ṗ_f = v_b + ω_b × p_f` (body spatial velocity `(ω_b, v_b)`):
//!
//! ```text
//! J̇_j = ( v̇_j + ω̇_j × p_f + ω_j × ṗ_f ,  ω̇_j ).
//! ```

use nalgebra::{
    Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3,
};

use super::dynamics::finite;
use super::spatial::Sv;
use super::tree::{Frame, KinematicTree, Link};
use super::{FrameId, FrameKinematics, Pass};
use crate::error::Quantity;
use crate::{Error, Real};

fn isometry<T: Real>(r: &Matrix3<T>, p: &Vector3<T>) -> Isometry3<T> {
    let rot = Rotation3::from_matrix_unchecked(*r);
    Isometry3::from_parts(
        Translation3::from(*p),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Writes `(top, bottom)` into column `c` of a 6-row matrix (nothing if `c ≥ N`).
fn put_col<T: Real, const N: usize>(
    m: &mut SMatrix<T, 6, N>,
    c: usize,
    top: &Vector3<T>,
    bottom: &Vector3<T>,
) {
    if let Some(col) = m.as_mut_slice().get_mut(6 * c..6 * c + 6) {
        for (d, s) in col.iter_mut().zip(top.iter().chain(bottom.iter())) {
            *d = *s;
        }
    }
}

/// Column `c` of a 6-row matrix as `(rows 0–2, rows 3–5)` (`None` if `c ≥ N`).
fn get_col<T: Real, const N: usize>(
    m: &SMatrix<T, 6, N>,
    c: usize,
) -> Option<(Vector3<T>, Vector3<T>)> {
    match m.as_slice().get(6 * c..6 * c + 6)? {
        &[a, b, c, d, e, f] => Some((Vector3::new(a, b, c), Vector3::new(d, e, f))),
        _ => None,
    }
}

fn zero_col<T: Real>() -> (Vector3<T>, Vector3<T>) {
    (Vector3::zeros(), Vector3::zeros())
}

/// Linear rows of the Jacobian column of a joint with motion `s` for the
/// frame origin `p`: `v_j + ω_j × p`.
fn jac_lin<T: Real>(s: &Sv<T>, p: &Vector3<T>) -> Vector3<T> {
    s.l + s.a.cross(p)
}

/// Linear rows of the `J̇` column: `v̇_j + ω̇_j × p + ω_j × ṗ`.
fn jacdot_lin<T: Real>(s: &Sv<T>, sd: &Sv<T>, p: &Vector3<T>, pdot: &Vector3<T>) -> Vector3<T> {
    sd.l + sd.a.cross(p) + s.a.cross(pdot)
}

/// Frame orientation (frame → world), origin and origin velocity
/// `ṗ_f = v_b + ω_b × p_f` from the link of its body.
fn frame_state<T: Real>(f: &Frame<T>, lb: &Link<T>) -> (Matrix3<T>, Vector3<T>, Vector3<T>) {
    let p = lb.pos + lb.rot * f.trans;
    let pdot = lb.v.l + lb.v.a.cross(&p);
    (lb.rot * f.rot, p, pdot)
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// World poses of all body frames at `q` (forward kinematics).
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn body_poses(&self, q: &SVector<T, N>, out: &mut [Isometry3<T>; N]) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.links(q, None, &mut links)?;
        for ((o, l), b) in out.iter_mut().zip(links.iter()).zip(self.bodies.iter()) {
            *o = isometry(&(l.rot * b.axis_frame.transpose()), &l.pos);
        }
        Ok(())
    }

    /// World positions of the body centres of mass at `q` (m).
    pub fn com_positions(&self, q: &SVector<T, N>, out: &mut [Vector3<T>; N]) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.links(q, None, &mut links)?;
        for ((o, l), b) in out.iter_mut().zip(links.iter()).zip(self.bodies.iter()) {
            *o = l.pos + l.rot * b.com;
        }
        Ok(())
    }

    /// This tree's address, which a [`Pass`] it filled carries, so that
    /// another tree does not read its links.
    pub(crate) fn address(&self) -> usize {
        core::ptr::from_ref(self) as usize
    }

    fn frame_of(&self, frame: FrameId) -> Result<&Frame<T>, Error> {
        self.frames
            .get(usize::from(frame.0))
            .ok_or(Error::UnknownFrame)
    }

    /// Orientation and origin of `frame`, its Jacobian (into `j`) and, if
    /// `jdot` is given, `J̇`, from the links of a full forward pass (as
    /// [`Self::frame_walk`] computes them, bit for bit).
    pub(crate) fn frame_from(
        &self,
        links: &[Link<T>; N],
        frame: FrameId,
        j: &mut SMatrix<T, 6, N>,
        mut jdot: Option<&mut SMatrix<T, 6, N>>,
    ) -> Result<(Matrix3<T>, Vector3<T>), Error> {
        let f = self.frame_of(frame)?;
        let lb = links.get(f.body).ok_or(Error::UnknownFrame)?;
        let support = self.support.get(f.body).ok_or(Error::UnknownFrame)?;
        let (r, p, pdot) = frame_state(f, lb);
        j.as_mut_slice().fill(T::zero());
        if let Some(jd) = jdot.as_deref_mut() {
            jd.as_mut_slice().fill(T::zero());
        }
        for (c, (l, _)) in links
            .iter()
            .zip(support.iter())
            .enumerate()
            .filter(|(_, (_, &on))| on)
        {
            put_col(j, c, &jac_lin(&l.s, &p), &l.s.a);
            if let Some(jd) = jdot.as_deref_mut() {
                put_col(jd, c, &jacdot_lin(&l.s, &l.sdot, &p, &pdot), &l.sdot.a);
            }
        }
        Ok((r, p))
    }

    /// Pose of `frame` and (into `j`) its Jacobian, plus `J̇` if `jdot` is
    /// given, by one walk along the chain of the frame's body
    /// ([`Self::walk`]): the walk stores `S_j` and `Ṡ_j` in the columns, and
    /// once the frame origin `p` and its velocity `ṗ` are known they become
    /// `J_j = (v_j + ω_j × p, ω_j)`, `J̇_j = (v̇_j + ω̇_j × p + ω_j × ṗ, ω̇_j)`.
    /// No per-body storage beyond the outputs.
    pub(crate) fn frame_walk(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        qd: Option<&SVector<T, N>>,
        j: &mut SMatrix<T, 6, N>,
        mut jdot: Option<&mut SMatrix<T, 6, N>>,
    ) -> Result<(Matrix3<T>, Vector3<T>), Error> {
        let f = self.frame_of(frame)?;
        j.as_mut_slice().fill(T::zero());
        if let Some(jd) = jdot.as_deref_mut() {
            jd.as_mut_slice().fill(T::zero());
        }
        let lb = self.walk(f.body, q, qd, |c, l| {
            put_col(j, c, &l.s.l, &l.s.a);
            if let Some(jd) = jdot.as_deref_mut() {
                put_col(jd, c, &l.sdot.l, &l.sdot.a);
            }
        })?;
        let (r, p, pdot) = frame_state(f, &lb);
        let support = self.support.get(f.body).ok_or(Error::UnknownFrame)?;
        for (c, _) in support.iter().enumerate().filter(|(_, &on)| on) {
            let Some((l, a)) = get_col(j, c) else {
                continue;
            };
            let s = Sv { a, l };
            put_col(j, c, &jac_lin(&s, &p), &s.a);
            if let Some(jd) = jdot.as_deref_mut() {
                if let Some((l, a)) = get_col(jd, c) {
                    let sd = Sv { a, l };
                    put_col(jd, c, &jacdot_lin(&s, &sd, &p, &pdot), &sd.a);
                }
            }
        }
        Ok((r, p))
    }
}

impl<T: Real, const N: usize, const F: usize> FrameKinematics<T, N> for KinematicTree<T, N, F> {
    fn frame_pose(&self, frame: FrameId, q: &SVector<T, N>) -> Result<Isometry3<T>, Error> {
        let f = self.frame_of(frame)?;
        let lb = self.walk(f.body, q, None, |_, _| {})?;
        let (r, p, _) = frame_state(f, &lb);
        finite(
            r.as_slice().iter().chain(p.as_slice().iter()),
            Quantity::Position,
        )?;
        Ok(isometry(&r, &p))
    }

    fn frame_jacobian(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<(), Error> {
        self.frame_walk(frame, q, Some(qd), j, Some(&mut *jdot))?;
        finite(
            j.as_slice().iter().chain(jdot.as_slice().iter()),
            Quantity::Jacobian,
        )
    }

    /// From the links of `at` if it carries the tree's pass
    /// ([`RobotModel::dynamics_with`](crate::model::RobotModel::dynamics_with)),
    /// else by one walk along the frame's chain.
    fn frame_pose_jacobian(
        &self,
        frame: FrameId,
        at: &Pass<'_, T, N>,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<Isometry3<T>, Error> {
        let (r, p) = match at.links_of(self.address()) {
            Some(links) => self.frame_from(links, frame, j, Some(&mut *jdot))?,
            None => self.frame_walk(frame, at.q(), Some(at.qd()), j, Some(&mut *jdot))?,
        };
        finite(
            r.as_slice().iter().chain(p.as_slice().iter()),
            Quantity::Position,
        )?;
        finite(
            j.as_slice().iter().chain(jdot.as_slice().iter()),
            Quantity::Jacobian,
        )?;
        Ok(isometry(&r, &p))
    }

    /// One walk along the chain for `J` (no `J̇`): with the world-aligned
    /// columns `J_j = (v_j, ω_j)` (`ω_j = 0` for prismatic joints, zero
    /// columns off the path to the frame), and joints on the path ordered
    /// from the base (parents precede children),
    ///
    /// ```text
    /// ∂J_j/∂q_k = (ω_k × v_j, ω_k × ω_j)   for k ≤ j  (k moves joint j's axis and the frame)
    /// ∂J_j/∂q_k = (ω_j × v_k, 0)           for k > j  (k moves only the frame origin)
    /// ```
    ///
    /// (from `v_j = z_j × (p − o_j)`, `∂p/∂q_k = v_k` and the Jacobi identity).
    fn frame_jacobian_partials(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        j: &mut SMatrix<T, 6, N>,
        partials: &mut [SMatrix<T, 6, N>; N],
    ) -> Result<(), Error> {
        self.frame_walk(frame, q, None, j, None)?;
        finite(j.as_slice().iter(), Quantity::Jacobian)?;
        for (k, dj) in partials.iter_mut().enumerate() {
            let (vk, wk) = get_col(j, k).unwrap_or_else(zero_col);
            for c in 0..N {
                let (vc, wc) = get_col(j, c).unwrap_or_else(zero_col);
                let (dv, dw) = if k <= c {
                    (wk.cross(&vc), wk.cross(&wc))
                } else {
                    (wc.cross(&vk), Vector3::zeros())
                };
                put_col(dj, c, &dv, &dw);
            }
        }
        Ok(())
    }

    /// With the partials of [`FrameKinematics::frame_jacobian_partials`]
    /// (columns `W_c = (W^v_c, W^ω_c)` of `W`, `J_c = (v_c, ω_c)`) and the
    /// cyclic property of the triple product,
    ///
    /// ```text
    /// out_k = ω_k · Σ_{c ≥ k} (v_c × W^v_c + ω_c × W^ω_c)  +  v_k · Σ_{c < k} W^v_c × ω_c,
    /// ```
    ///
    /// `J` from the links of `at` if it carries the tree's pass, else by one
    /// walk, then a backward and a forward sweep: `O(N)`, no `N` matrices
    /// of partials.
    fn frame_jacobian_gradient(
        &self,
        frame: FrameId,
        at: &Pass<'_, T, N>,
        weights: &mut dyn FnMut(&SMatrix<T, 6, N>) -> Option<SMatrix<T, 6, N>>,
        out: &mut SVector<T, N>,
    ) -> Result<bool, Error> {
        let mut j = SMatrix::<T, 6, N>::zeros();
        match at.links_of(self.address()) {
            Some(links) => self.frame_from(links, frame, &mut j, None)?,
            None => self.frame_walk(frame, at.q(), None, &mut j, None)?,
        };
        finite(j.as_slice().iter(), Quantity::Jacobian)?;
        let Some(w) = weights(&j) else {
            return Ok(false);
        };
        let mut suffix = Vector3::zeros();
        for (k, o) in out.as_mut_slice().iter_mut().enumerate().rev() {
            let (Some((v, om)), Some((wv, ww))) = (get_col(&j, k), get_col(&w, k)) else {
                continue;
            };
            suffix += v.cross(&wv) + om.cross(&ww);
            *o = om.dot(&suffix);
        }
        let mut prefix = Vector3::zeros();
        for (k, o) in out.as_mut_slice().iter_mut().enumerate() {
            let (Some((v, om)), Some((wv, _))) = (get_col(&j, k), get_col(&w, k)) else {
                continue;
            };
            *o += v.dot(&prefix);
            prefix += wv.cross(&om);
        }
        Ok(true)
    }
}
