//! The planar 6-DOF arm of docs/model.md §4 (Fig. 3 of the paper) on the kinematic tree.
//!
//! ```text
//!   y ^                      φ_3 ... φ_6: absolute link angles from +x
//!     |          o----*----o----*----o ... (five 0.5 m links, • = 1 kg at the middle)
//!     |         / φ_2 = q_2
//!     |  joint 2 o   (revolute about z, at the top of the leg)
//!     |          |
//!     |          *  1 kg at 0.125 m (middle of the 0.25 m leg)
//!     |          |
//!     +--[=======#=======]-----------> x     joint 1: prismatic slider, q_1 = x (m)
//!   g = (0, −9.81, 0) m/s²
//! ```
//!
//! - Joint 1: prismatic along world `x`, `q_1` in m; the slider carries the
//!   0.25 m leg pointing `+y` from the slider to joint 2 (link 1, point mass
//!   1 kg at its middle).
//! - Joints 2–6: revolute about `z`, relative angles (rad); the absolute angle of
//!   link `k` is `φ_k = Σ_{j=2}^{k} q_j`, measured from `+x` (all zero: the five
//!   0.5 m links lie along `+x`). Each link is a massless bar with a 1 kg point
//!   mass in its middle (zero rotational inertia).
//! - TCP at the end of link 6: `x = q_1 + Σ_k 0.5 cos φ_k`,
//!   `y = 0.25 + Σ_k 0.5 sin φ_k`.
//! - Gravity along `−y`, 9.81 m/s².
//!
//! Body index `i` (0-based) carries joint `i + 1` of the paper's numbering.

use super::tree::{BodyDesc, FrameDesc, JointKind, KinematicTree, Placement, TreeDesc};
use super::FrameId;
use crate::{Error, Real};

/// Length of the leg carried by the slider (m).
pub const LEG_LENGTH: f64 = 0.25;
/// Length of each of the five revolute links (m).
pub const LINK_LENGTH: f64 = 0.5;
/// Point mass of each link (kg).
pub const LINK_MASS: f64 = 1.0;
/// Gravitational acceleration magnitude (m/s²), acting along `−y`.
pub const GRAVITY: f64 = 9.81;

/// The TCP frame (end of link 6, axes aligned with link 6).
pub const TCP: FrameId = FrameId(0);

/// The paper's start configuration (docs/model.md §4, "The start configuration q0"): `q_1` in m, `q_2..q_6` in rad.
pub const Q0: [f64; 6] = [0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355];

const Z: [f64; 3] = [0.0, 0.0, 1.0];

const fn link(name: &'static str, parent: usize, origin: Placement) -> BodyDesc {
    BodyDesc::point_mass(
        name,
        Some(parent),
        JointKind::Revolute,
        Z,
        origin,
        LINK_MASS,
        [0.5 * LINK_LENGTH, 0.0, 0.0],
    )
}

/// The plain-data description of the planar arm.
pub const PLANAR_ARM: TreeDesc<6, 1> = TreeDesc {
    bodies: [
        BodyDesc::point_mass(
            "slider",
            None,
            JointKind::Prismatic,
            [1.0, 0.0, 0.0],
            Placement::IDENTITY,
            LINK_MASS,
            [0.0, 0.5 * LEG_LENGTH, 0.0],
        ),
        link("link2", 0, Placement::xyz(0.0, LEG_LENGTH, 0.0)),
        link("link3", 1, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link4", 2, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link5", 3, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link6", 4, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
    ],
    frames: [FrameDesc {
        name: "tcp",
        body: 5,
        origin: Placement::xyz(LINK_LENGTH, 0.0, 0.0),
    }],
    gravity: [0.0, -GRAVITY, 0.0],
};

/// The planar 6-DOF arm as a kinematic tree in scalar type `T`.
///
/// The description is a constant that passes validation (tested), so this
/// never fails in practice; it returns `Result` to stay panic-free.
pub fn planar_arm<T: Real>() -> Result<KinematicTree<T, 6, 1>, Error> {
    KinematicTree::new(&PLANAR_ARM)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]
mod tests {
    //! An independent closed-form model of the arm (point masses on massless
    //! bars) to test the general tree against.

    extern crate std;

    use nalgebra::{SMatrix, SVector, Vector2};
    use proptest::prelude::*;

    use super::*;
    use crate::model::{Dynamics, FrameKinematics, RobotModel};

    type V6 = SVector<f64, 6>;
    type M6 = SMatrix<f64, 6, 6>;
    type J2 = SMatrix<f64, 2, 6>;

    /// Absolute link angles `φ_k`, k = 2..6 (index 0..5 holds φ of joint k+1;
    /// index 0 unused).
    fn phi(q: &V6) -> [f64; 6] {
        let mut p = [0.0; 6];
        let mut acc = 0.0;
        for k in 1..6 {
            acc += q[k];
            p[k] = acc;
        }
        p
    }

    /// Position and Jacobian of the point at fraction `frac` along link `k`
    /// (k = 0: the leg; k = 1..5: the revolute links).
    fn point(q: &V6, k: usize, frac: f64) -> (Vector2<f64>, J2, [J2; 6]) {
        let p = phi(q);
        let mut pos = Vector2::new(q[0], 0.0);
        let mut j = J2::zeros();
        j[(0, 0)] = 1.0;
        // ∂J/∂q_l, only nonzero for revolute l.
        let mut dj = [J2::zeros(); 6];
        if k == 0 {
            pos.y += frac * LEG_LENGTH;
            return (pos, j, dj);
        }
        pos.y += LEG_LENGTH;
        for s in 1..=k {
            let len = if s == k {
                frac * LINK_LENGTH
            } else {
                LINK_LENGTH
            };
            let (sn, cs) = p[s].sin_cos();
            pos += Vector2::new(cs, sn) * len;
            // segment s depends on joints 1..=s (indices)
            for i in 1..=s {
                j[(0, i)] -= len * sn;
                j[(1, i)] += len * cs;
                for l in 1..=s {
                    dj[l][(0, i)] -= len * cs;
                    dj[l][(1, i)] -= len * sn;
                }
            }
        }
        (pos, j, dj)
    }

    fn masses(q: &V6) -> [(Vector2<f64>, J2, [J2; 6]); 6] {
        core::array::from_fn(|k| point(q, k, 0.5))
    }

    fn closed_mass(q: &V6) -> M6 {
        masses(q).iter().fold(M6::zeros(), |m, (_, j, _)| {
            m + j.transpose() * j * LINK_MASS
        })
    }

    fn closed_dmass(q: &V6) -> [M6; 6] {
        core::array::from_fn(|l| {
            masses(q).iter().fold(M6::zeros(), |m, (_, j, dj)| {
                m + (dj[l].transpose() * j + j.transpose() * dj[l]) * LINK_MASS
            })
        })
    }

    fn closed_coriolis(q: &V6, qd: &V6) -> M6 {
        let dm = closed_dmass(q);
        M6::from_fn(|i, j| {
            (0..6)
                .map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * qd[k])
                .sum()
        })
    }

    fn closed_gravity(q: &V6) -> V6 {
        masses(q).iter().fold(V6::zeros(), |g, (_, j, _)| {
            g + j.transpose() * Vector2::new(0.0, GRAVITY) * LINK_MASS
        })
    }

    fn rel_close<const R: usize, const C: usize>(
        a: &SMatrix<f64, R, C>,
        b: &SMatrix<f64, R, C>,
        tol: f64,
    ) -> Result<(), TestCaseError> {
        let err = (a - b).amax();
        prop_assert!(err <= tol * (1.0 + b.amax()), "error {err:e}\n{a}\n{b}");
        Ok(())
    }

    fn v6(v: &[f64]) -> V6 {
        V6::from_fn(|i, _| v[i])
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn tree_matches_closed_form(
            q in prop::collection::vec(-3.0..3.0f64, 6),
            qd in prop::collection::vec(-2.0..2.0f64, 6),
        ) {
            let (q, qd) = (v6(&q), v6(&qd));
            let arm = planar_arm::<f64>().unwrap();
            let mut d = Dynamics::default();
            arm.dynamics(&q, &qd, &mut d).unwrap();
            rel_close(&d.mass, &closed_mass(&q), 1e-12)?;
            rel_close(&d.coriolis, &closed_coriolis(&q, &qd), 1e-12)?;
            rel_close(&d.gravity, &closed_gravity(&q), 1e-12)?;
            // Forward kinematics of the point masses.
            let mut coms = [nalgebra::Vector3::zeros(); 6];
            arm.com_positions(&q, &mut coms).unwrap();
            for (c, (p, _, _)) in coms.iter().zip(masses(&q).iter()) {
                prop_assert!((c.x - p.x).abs() < 1e-12 && (c.y - p.y).abs() < 1e-12 && c.z == 0.0);
            }
            let mut poses = [nalgebra::Isometry3::identity(); 6];
            arm.body_poses(&q, &mut poses).unwrap();
            prop_assert!((poses[0].translation.vector.x - q[0]).abs() < 1e-15);
            let (joint6, _, _) = point(&q, 5, 0.0);
            prop_assert!((poses[5].translation.vector.xy() - joint6).amax() < 1e-12);
            // TCP position and translation Jacobian.
            let (p, jt, _) = point(&q, 5, 1.0);
            let pose = arm.frame_pose(TCP, &q).unwrap();
            let t = pose.translation.vector;
            prop_assert!((t.x - p.x).abs() < 1e-12 && (t.y - p.y).abs() < 1e-12 && t.z.abs() < 1e-15);
            let mut j = SMatrix::<f64, 6, 6>::zeros();
            let mut jd = SMatrix::<f64, 6, 6>::zeros();
            arm.frame_jacobian(TCP, &q, &qd, &mut j, &mut jd).unwrap();
            rel_close(&j.fixed_rows::<2>(0).into_owned(), &jt, 1e-12)?;
            // Angular velocity about z: 0 for the slider, 1 for each revolute joint.
            let wz = SMatrix::<f64, 1, 6>::from_row_slice(&[0.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
            rel_close(&j.fixed_rows::<1>(5).into_owned(), &wz, 1e-15)?;
        }
    }

    #[test]
    fn start_configuration_matches_spec() {
        let arm = planar_arm::<f64>().unwrap();
        let q = V6::from_row_slice(&Q0);
        let t = arm.frame_pose(TCP, &q).unwrap();
        let (x, y) = (t.translation.vector.x, t.translation.vector.y);
        assert!((x - 1.34).abs() < 1e-3, "TCP x = {x}");
        assert!((y - 1.836).abs() < 1e-3, "TCP y = {y}");
        let sum: f64 = Q0[1..].iter().sum();
        assert!((sum - 0.65).abs() < 1e-12);
        // TCP orientation about z equals Σ q_2..6.
        let (_, angle) = t.rotation.axis_angle().unwrap();
        let angle = angle * t.rotation.axis().unwrap().z.signum();
        assert!((angle - sum).abs() < 1e-12);
        let mut j = SMatrix::<f64, 6, 6>::zeros();
        let mut jd = SMatrix::<f64, 6, 6>::zeros();
        arm.frame_jacobian(TCP, &q, &V6::zeros(), &mut j, &mut jd)
            .unwrap();
        let jt = j.fixed_rows::<2>(0).into_owned();
        let mkin = (jt * jt.transpose()).determinant().sqrt();
        assert!((mkin - 1.89).abs() < 5e-3, "m_kin = {mkin}");
        assert_eq!(arm.frame_by_name("tcp"), Some(TCP));
        assert_eq!(arm.total_mass(), 6.0);
    }
}
