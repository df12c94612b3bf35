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
use super::tree::{Kin, KinematicTree};
use super::{FrameId, FrameKinematics};
use crate::error::Quantity;
use crate::{Error, Real};

fn isometry<T: Real>(r: &Matrix3<T>, p: &Vector3<T>) -> Isometry3<T> {
    let rot = Rotation3::from_matrix_unchecked(*r);
    Isometry3::from_parts(
        Translation3::from(*p),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// World poses of all body frames at `q` (forward kinematics).
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn body_poses(&self, q: &SVector<T, N>, out: &mut [Isometry3<T>; N]) -> Result<(), Error> {
        let k = self.kin(q, None)?;
        for (o, (r, p)) in out.iter_mut().zip(k.rot.iter().zip(k.pos.iter())) {
            *o = isometry(r, p);
        }
        Ok(())
    }

    /// World positions of the body centres of mass at `q` (m).
    pub fn com_positions(&self, q: &SVector<T, N>, out: &mut [Vector3<T>; N]) -> Result<(), Error> {
        let k = self.kin(q, None)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.com_world(&k, i);
        }
        Ok(())
    }

    /// Orientation (frame → world) and origin (m) of frame `frame` from a kinematic pass.
    pub(crate) fn frame_rp(
        &self,
        k: &Kin<T, N>,
        frame: FrameId,
    ) -> Result<(usize, Matrix3<T>, Vector3<T>), Error> {
        let f = usize::from(frame.0);
        let b = *self.frame_body.get(f).ok_or(Error::UnknownFrame)?;
        let (rb, pb) = match (k.rot.get(b), k.pos.get(b)) {
            (Some(r), Some(p)) => (*r, *p),
            _ => return Err(Error::UnknownFrame),
        };
        let (fr, ft) = match (self.frame_rot.get(f), self.frame_trans.get(f)) {
            (Some(r), Some(t)) => (*r, *t),
            _ => return Err(Error::UnknownFrame),
        };
        Ok((b, rb * fr, pb + rb * ft))
    }

    /// Frame Jacobian and `J̇` from a kinematic pass with velocities.
    pub(crate) fn frame_jacobian_from(
        &self,
        k: &Kin<T, N>,
        frame: FrameId,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<(), Error> {
        let (b, _, p) = self.frame_rp(k, frame)?;
        let support = self.support.get(b).ok_or(Error::UnknownFrame)?;
        let vb = k.v.get(b).ok_or(Error::UnknownFrame)?;
        let wb = Vector3::new(vb[0], vb[1], vb[2]);
        let pdot = Vector3::new(vb[3], vb[4], vb[5]) + wb.cross(&p);
        j.fill(T::zero());
        jdot.fill(T::zero());
        for c in 0..N {
            if support[c] {
                let s = &k.s[c];
                let sd = &k.sdot[c];
                let w = Vector3::new(s[0], s[1], s[2]);
                let lin = Vector3::new(s[3], s[4], s[5]) + w.cross(&p);
                let wd = Vector3::new(sd[0], sd[1], sd[2]);
                let lind = Vector3::new(sd[3], sd[4], sd[5]) + wd.cross(&p) + w.cross(&pdot);
                for r in 0..3 {
                    j[(r, c)] = lin[r];
                    j[(r + 3, c)] = w[r];
                    jdot[(r, c)] = lind[r];
                    jdot[(r + 3, c)] = wd[r];
                }
            }
        }
        Ok(())
    }
}

impl<T: Real, const N: usize, const F: usize> FrameKinematics<T, N> for KinematicTree<T, N, F> {
    fn frame_pose(&self, frame: FrameId, q: &SVector<T, N>) -> Result<Isometry3<T>, Error> {
        let k = self.kin(q, None)?;
        let (_, r, p) = self.frame_rp(&k, frame)?;
        finite(r.iter().chain(p.iter()), Quantity::Position)?;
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
        let k = self.kin(q, Some(qd))?;
        self.frame_jacobian_from(&k, frame, j, jdot)?;
        finite(j.iter().chain(jdot.iter()), Quantity::Jacobian)
    }

    fn frame_pose_jacobian(
        &self,
        frame: FrameId,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        j: &mut SMatrix<T, 6, N>,
        jdot: &mut SMatrix<T, 6, N>,
    ) -> Result<Isometry3<T>, Error> {
        let k = self.kin(q, Some(qd))?;
        let (_, r, p) = self.frame_rp(&k, frame)?;
        finite(r.iter().chain(p.iter()), Quantity::Position)?;
        self.frame_jacobian_from(&k, frame, j, jdot)?;
        finite(j.iter().chain(jdot.iter()), Quantity::Jacobian)?;
        Ok(isometry(&r, &p))
    }

    /// One kinematic pass: with the world-aligned columns `J_j = (v_j, ω_j)`
    /// (`ω_j = 0` for prismatic joints, zero columns off the path to the
    /// frame), and joints on the path ordered from the base (parents precede
    /// children),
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
        let mut unused = SMatrix::<T, 6, N>::zeros();
        self.frame_jacobian(frame, q, &SVector::zeros(), j, &mut unused)?;
        let col = |c: usize| {
            let v = Vector3::new(j[(0, c)], j[(1, c)], j[(2, c)]);
            let w = Vector3::new(j[(3, c)], j[(4, c)], j[(5, c)]);
            (v, w)
        };
        for (k, dj) in partials.iter_mut().enumerate() {
            let (vk, wk) = col(k);
            for c in 0..N {
                let (vc, wc) = col(c);
                let (dv, dw) = if k <= c {
                    (wk.cross(&vc), wk.cross(&wc))
                } else {
                    (wc.cross(&vk), Vector3::zeros())
                };
                for r in 0..3 {
                    dj[(r, c)] = dv[r];
                    dj[(r + 3, c)] = dw[r];
                }
            }
        }
        Ok(())
    }
}
