//! Synthetic serial chains with closed-form kinematics, for the task tests only.
//!
//! Joint `i` sits at the frame reached by `offset_i` from joint `i−1`; it is
//! revolute (rotation about the local `axis_i`) or prismatic (translation along
//! it). The geometric Jacobian and its derivative are written out analytically
//! (`J_v = z × (p − p_j)`, `J_ω = z`; `ż_j = ω_{<j} × z_j`, ...), so the tests
//! below also check this model against finite differences of its own poses.

use nalgebra::{Isometry3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

use crate::model::{FrameId, FrameKinematics};
use crate::Error;

#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) enum Kind {
    Revolute,
    Prismatic,
}

/// A frame attached after the first `after` joints with a constant placement.
#[derive(Copy, Clone, Debug)]
pub(crate) struct Frame {
    pub after: usize,
    pub placement: Isometry3<f64>,
}

#[derive(Clone, Debug)]
pub(crate) struct Chain<const N: usize, const F: usize> {
    pub kind: [Kind; N],
    pub axis: [Vector3<f64>; N],
    pub offset: [Isometry3<f64>; N],
    pub frames: [Frame; F],
}

fn iso(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
}

/// The planar 6-DOF arm of docs/model.md §4 (prismatic along x, 0.25 m leg along +y,
/// five 0.5 m links, revolute about z). Frame 0: TCP.
pub(crate) fn planar_arm() -> Chain<6, 1> {
    let z = Vector3::z();
    Chain {
        kind: [
            Kind::Prismatic,
            Kind::Revolute,
            Kind::Revolute,
            Kind::Revolute,
            Kind::Revolute,
            Kind::Revolute,
        ],
        axis: [Vector3::x(), z, z, z, z, z],
        offset: [
            iso(0.0, 0.0, 0.0),
            iso(0.0, 0.25, 0.0),
            iso(0.5, 0.0, 0.0),
            iso(0.5, 0.0, 0.0),
            iso(0.5, 0.0, 0.0),
            iso(0.5, 0.0, 0.0),
        ],
        frames: [Frame {
            after: 6,
            placement: iso(0.5, 0.0, 0.0),
        }],
    }
}

/// A spatial 7-joint chain with skewed axes, one prismatic joint and two
/// frames (frame 0 after joint 4, frame 1 at the tip, both rotated).
pub(crate) fn spatial_chain() -> Chain<7, 2> {
    let r = |x: f64, y: f64, z: f64| UnitQuaternion::from_scaled_axis(Vector3::new(x, y, z));
    let place = |t: Vector3<f64>, q: UnitQuaternion<f64>| Isometry3::from_parts(t.into(), q);
    Chain {
        kind: [
            Kind::Revolute,
            Kind::Revolute,
            Kind::Prismatic,
            Kind::Revolute,
            Kind::Revolute,
            Kind::Revolute,
            Kind::Revolute,
        ],
        axis: [
            Vector3::z(),
            Vector3::y(),
            Vector3::new(0.6, 0.0, 0.8),
            Vector3::x(),
            Vector3::new(0.0, 0.6, 0.8),
            Vector3::z(),
            Vector3::new(0.48, 0.6, 0.64),
        ],
        offset: [
            place(Vector3::new(0.0, 0.0, 0.1), r(0.0, 0.0, 0.0)),
            place(Vector3::new(0.0, 0.1, 0.3), r(0.2, 0.0, 0.0)),
            place(Vector3::new(0.3, 0.0, 0.0), r(0.0, 0.3, 0.1)),
            place(Vector3::new(0.0, 0.4, 0.0), r(0.0, 0.0, -0.4)),
            place(Vector3::new(0.1, 0.0, 0.39), r(0.5, 0.0, 0.0)),
            place(Vector3::new(0.0, 0.2, 0.1), r(0.0, -0.3, 0.2)),
            place(Vector3::new(0.05, 0.0, 0.1), r(0.1, 0.1, 0.1)),
        ],
        frames: [
            Frame {
                after: 4,
                placement: place(Vector3::new(0.1, 0.05, 0.2), r(0.3, -0.2, 0.5)),
            },
            Frame {
                after: 7,
                placement: place(Vector3::new(0.0, 0.0, 0.15), r(-0.4, 0.7, 0.1)),
            },
        ],
    }
}

/// `(z_j, p_j, frame pose, number of joints moving the frame)`.
type Fk<const N: usize> = ([Vector3<f64>; N], [Vector3<f64>; N], Isometry3<f64>, usize);

impl<const N: usize, const F: usize> Chain<N, F> {
    /// World axes `z_j`, joint origins `p_j` and the frame pose.
    fn fk(&self, frame: FrameId, q: &SVector<f64, N>) -> Result<Fk<N>, Error> {
        let f = self
            .frames
            .get(usize::from(frame.0))
            .ok_or(Error::UnknownFrame)?;
        let mut t = Isometry3::identity();
        let mut z = [Vector3::zeros(); N];
        let mut p = [Vector3::zeros(); N];
        let mut pose = None;
        for i in 0..N {
            if f.after == i {
                pose = Some(t * f.placement);
            }
            t *= self.offset[i];
            z[i] = t.rotation * self.axis[i];
            p[i] = t.translation.vector;
            let motion = match self.kind[i] {
                Kind::Revolute => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_scaled_axis(self.axis[i] * q[i]),
                ),
                Kind::Prismatic => Isometry3::from_parts(
                    Translation3::from(self.axis[i] * q[i]),
                    UnitQuaternion::identity(),
                ),
            };
            t *= motion;
        }
        let pose = pose.unwrap_or(t * f.placement);
        Ok((z, p, pose, f.after))
    }
}

impl<const N: usize, const F: usize> FrameKinematics<f64, N> for Chain<N, F> {
    fn frame_pose(&self, frame: FrameId, q: &SVector<f64, N>) -> Result<Isometry3<f64>, Error> {
        Ok(self.fk(frame, q)?.2)
    }

    fn frame_jacobian(
        &self,
        frame: FrameId,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        j: &mut SMatrix<f64, 6, N>,
        jdot: &mut SMatrix<f64, 6, N>,
    ) -> Result<(), Error> {
        let (z, p, pose, after) = self.fk(frame, q)?;
        let pf = pose.translation.vector;
        j.fill(0.0);
        jdot.fill(0.0);
        // Velocity of a point `x` fixed to the body after the first `k` joints.
        let point_vel = |x: &Vector3<f64>, k: usize| {
            let mut v = Vector3::zeros();
            for i in 0..k {
                v += match self.kind[i] {
                    Kind::Revolute => z[i].cross(&(x - p[i])) * qd[i],
                    Kind::Prismatic => z[i] * qd[i],
                };
            }
            v
        };
        let ang_vel = |k: usize| {
            let mut w = Vector3::zeros();
            for i in 0..k {
                if self.kind[i] == Kind::Revolute {
                    w += z[i] * qd[i];
                }
            }
            w
        };
        let pf_dot = point_vel(&pf, after);
        for jj in 0..after {
            let zdot = ang_vel(jj).cross(&z[jj]);
            match self.kind[jj] {
                Kind::Revolute => {
                    let r = pf - p[jj];
                    let rdot = pf_dot - point_vel(&p[jj], jj);
                    let jv = z[jj].cross(&r);
                    let jvd = zdot.cross(&r) + z[jj].cross(&rdot);
                    for k in 0..3 {
                        j[(k, jj)] = jv[k];
                        j[(k + 3, jj)] = z[jj][k];
                        jdot[(k, jj)] = jvd[k];
                        jdot[(k + 3, jj)] = zdot[k];
                    }
                }
                Kind::Prismatic => {
                    for k in 0..3 {
                        j[(k, jj)] = z[jj][k];
                        jdot[(k, jj)] = zdot[k];
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn q7() -> SVector<f64, 7> {
        SVector::from([0.3, -0.7, 0.15, 1.1, -0.4, 0.9, 0.2])
    }

    #[test]
    fn chain_jacobian_matches_pose_differences() {
        let m = spatial_chain();
        let q = q7();
        let qd = SVector::from([0.5, -0.2, 0.3, 0.7, -1.1, 0.4, 0.6]);
        for f in 0..2u8 {
            let mut j = SMatrix::zeros();
            let mut jd = SMatrix::zeros();
            m.frame_jacobian(FrameId(f), &q, &qd, &mut j, &mut jd)
                .unwrap();
            let h = 1e-6;
            for k in 0..7 {
                let mut qp = q;
                qp[k] += h;
                let mut qm = q;
                qm[k] -= h;
                let tp = m.frame_pose(FrameId(f), &qp).unwrap();
                let tm = m.frame_pose(FrameId(f), &qm).unwrap();
                let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                for r in 0..3 {
                    assert!((v[r] - j[(r, k)]).abs() < 1e-7, "v {f} {k} {r}");
                    assert!((w[r] - j[(r + 3, k)]).abs() < 1e-7, "w {f} {k} {r}");
                }
            }
            // J̇ against central differences of J along q̇.
            let mut jp = SMatrix::zeros();
            let mut jm = SMatrix::zeros();
            let mut dummy = SMatrix::zeros();
            m.frame_jacobian(FrameId(f), &(q + qd * h), &qd, &mut jp, &mut dummy)
                .unwrap();
            m.frame_jacobian(FrameId(f), &(q - qd * h), &qd, &mut jm, &mut dummy)
                .unwrap();
            let fd = (jp - jm) / (2.0 * h);
            assert!((fd - jd).abs().max() < 1e-7, "jdot frame {f}");
        }
    }

    #[test]
    fn planar_arm_matches_spec_start() {
        let m = planar_arm();
        let q0 = SVector::from([0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355]);
        let p = m.frame_pose(FrameId(0), &q0).unwrap().translation.vector;
        assert!((p[0] - 1.34).abs() < 1e-3, "x = {}", p[0]);
        assert!((p[1] - 1.836).abs() < 1e-3, "y = {}", p[1]);
        assert_eq!(
            m.frame_pose(FrameId(1), &q0).unwrap_err(),
            Error::UnknownFrame
        );
    }
}
