//! Model-independent checks of the tree algorithms, run on both built-in models.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

extern crate std;

use std::vec::Vec;

use nalgebra::{Isometry3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use super::tree::{JointKind, KinematicTree, Placement, TreeDesc};
use super::{justin, planar_arm, Dynamics, FrameId, FrameKinematics, Pass, RobotModel};
use super::{JUSTIN, JUSTIN_Q0, LEFT_HAND, RIGHT_HAND, TCP};

/// `‖a − b‖_max ≤ tol · (1 + ‖b‖_max)`.
fn close<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    tol: f64,
) -> Result<(), TestCaseError> {
    let err = (a - b).amax();
    let scale = 1.0 + b.amax();
    prop_assert!(
        err <= tol * scale,
        "error {err:e} > {tol:e} * {scale}\n a = {a}\n b = {b}"
    );
    Ok(())
}

fn mass<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    q: &SVector<f64, N>,
) -> SMatrix<f64, N, N> {
    let mut out = SMatrix::zeros();
    m.mass_matrix(q, &mut out).unwrap();
    out
}

fn dynamics<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) -> Dynamics<f64, N> {
    let mut d = Dynamics::default();
    m.dynamics(q, qd, &mut d).unwrap();
    d
}

const EPS: f64 = 1e-6;
/// Central differences with step 1e-6: truncation O(ε²) ~ 1e-12, rounding
/// O(1e-16/ε) ~ 1e-10 relative; 1e-7 leaves a margin.
const FD_TOL: f64 = 1e-7;

pub(crate) fn check_all<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    frames: &[FrameId],
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    qdd: &SVector<f64, N>,
) -> Result<(), TestCaseError> {
    let d = dynamics(m, q, qd);
    // The combined call agrees with the separate ones.
    {
        let mut d2 = Dynamics::default();
        let mut js = [SMatrix::<f64, 6, N>::zeros(); 2];
        let mut jds = [SMatrix::<f64, 6, N>::zeros(); 2];
        let two = [frames[0], frames[frames.len() - 1]];
        m.dynamics_and_jacobians(q, qd, &mut d2, &two, &mut js, &mut jds)
            .unwrap();
        prop_assert_eq!(&d2, &d);
        for k in 0..2 {
            let mut j = SMatrix::<f64, 6, N>::zeros();
            let mut jd = SMatrix::<f64, 6, N>::zeros();
            m.frame_jacobian(two[k], q, qd, &mut j, &mut jd).unwrap();
            prop_assert_eq!(j, js[k]);
            prop_assert_eq!(jd, jds[k]);
        }
    }
    // `dynamics` agrees with the separate methods.
    let mut c = SMatrix::zeros();
    m.coriolis_matrix(q, qd, &mut c).unwrap();
    let mut g = SVector::zeros();
    m.gravity(q, &mut g).unwrap();
    close(&mass(m, q), &d.mass, 1e-14)?;
    close(&c, &d.coriolis, 1e-14)?;
    close(&g, &d.gravity, 1e-14)?;

    // U(q) = −g_vecᵀ Σ_b m_b c_b from the bodies' centres of mass, the same
    // from every entry point, and ∂U/∂q = g (central differences).
    let potential = |q: &SVector<f64, N>| m.potential_energy(q).unwrap();
    let mut coms = [nalgebra::Vector3::zeros(); N];
    m.com_positions(q, &mut coms).unwrap();
    let by_coms: f64 = -(0..N)
        .map(|b| m.bodies[b].mass * m.gravity_vector().dot(&coms[b]))
        .sum::<f64>();
    let scale = 1.0 + by_coms.abs();
    prop_assert!(
        (d.potential - by_coms).abs() <= 1e-13 * scale,
        "U {} vs {}",
        d.potential,
        by_coms
    );
    prop_assert_eq!(potential(q), d.potential);
    let dudq = SVector::<f64, N>::from_fn(|k, _| {
        let mut e = SVector::<f64, N>::zeros();
        e[k] = EPS;
        (potential(&(q + e)) - potential(&(q - e))) / (2.0 * EPS)
    });
    close(&dudq, &d.gravity, FD_TOL)?;

    // Ṁ = C + Cᵀ against central differences of M along q̇.
    let mdot = (mass(m, &(q + qd * EPS)) - mass(m, &(q - qd * EPS))) / (2.0 * EPS);
    close(&(d.coriolis + d.coriolis.transpose()), &mdot, FD_TOL)?;

    // C against Christoffel symbols of the first kind from differences of M.
    let dm: [SMatrix<f64, N, N>; N] = core::array::from_fn(|k| {
        let mut e = SVector::<f64, N>::zeros();
        e[k] = EPS;
        (mass(m, &(q + e)) - mass(m, &(q - e))) / (2.0 * EPS)
    });
    let christoffel = SMatrix::<f64, N, N>::from_fn(|i, j| {
        (0..N)
            .map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * qd[k])
            .sum()
    });
    close(&d.coriolis, &christoffel, FD_TOL)?;

    // M symmetric positive definite.
    close(&d.mass.transpose(), &d.mass, 1e-15)?;
    // λ_min(M) > 1e-6 · trace(M) / N: M − δ I is still positive definite.
    let delta = 1e-6 * d.mass.trace() / N as f64;
    let shifted = d.mass - SMatrix::<f64, N, N>::identity() * delta;
    prop_assert!(shifted.cholesky().is_some(), "M not SPD: {}", d.mass);

    // RNEA = M q̈ + C q̇ + g, and forward dynamics inverts it.
    let mut tau = SVector::zeros();
    m.inverse_dynamics(q, qd, qdd, &mut tau).unwrap();
    let expect = d.mass * qdd + d.coriolis * qd + d.gravity;
    close(&tau, &expect, 1e-11)?;
    let mut qdd2 = SVector::zeros();
    m.forward_dynamics(q, qd, &tau, &SVector::zeros(), &mut qdd2)
        .unwrap();
    // Backward error: M q̈_fd reproduces M q̈.
    close(&(d.mass * qdd2), &(d.mass * qdd), 1e-12)?;

    // Frame Jacobians.
    for &f in frames {
        let mut j = SMatrix::<f64, 6, N>::zeros();
        let mut jd = SMatrix::<f64, 6, N>::zeros();
        m.frame_jacobian(f, q, qd, &mut j, &mut jd).unwrap();
        let mut jfd = SMatrix::<f64, 6, N>::zeros();
        for k in 0..N {
            let mut e = SVector::<f64, N>::zeros();
            e[k] = EPS;
            let xp = m.frame_pose(f, &(q + e)).unwrap();
            let xm = m.frame_pose(f, &(q - e)).unwrap();
            let dp = (xp.translation.vector - xm.translation.vector) / (2.0 * EPS);
            // log(R₊ R₋ᵀ) for a tiny rotation: vee of the skew part (error O(θ³));
            // acos-based `scaled_axis` would lose half the digits here.
            let rel = (xp.rotation * xm.rotation.inverse()).to_rotation_matrix();
            let r = rel.matrix();
            let w = nalgebra::Vector3::new(
                r[(2, 1)] - r[(1, 2)],
                r[(0, 2)] - r[(2, 0)],
                r[(1, 0)] - r[(0, 1)],
            ) / (4.0 * EPS);
            for r in 0..3 {
                jfd[(r, k)] = dp[r];
                jfd[(r + 3, k)] = w[r];
            }
        }
        close(&j, &jfd, FD_TOL)?;
        // J̇ against central differences of J along q̇.
        let mut jp = SMatrix::<f64, 6, N>::zeros();
        let mut jm = SMatrix::<f64, 6, N>::zeros();
        let mut tmp = SMatrix::<f64, 6, N>::zeros();
        m.frame_jacobian(f, &(q + qd * EPS), qd, &mut jp, &mut tmp)
            .unwrap();
        m.frame_jacobian(f, &(q - qd * EPS), qd, &mut jm, &mut tmp)
            .unwrap();
        close(&jd, &((jp - jm) / (2.0 * EPS)), FD_TOL)?;
    }
    Ok(())
}

/// f32 against f64. Each entry is a sum over at most N ≈ 17 bodies of products
/// along kinematic chains of ≤ 10 transforms: about 10² rounding steps of
/// relative size ε₃₂ ≈ 6e-8, i.e. ≲ 1e-5 of the largest entry; the test
/// allows 1e-4 (also covering trigonometry and the f32 cancellation in C).
pub(crate) fn check_f32<const N: usize, const F: usize>(
    m64: &KinematicTree<f64, N, F>,
    m32: &KinematicTree<f32, N, F>,
    frames: &[FrameId],
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) -> Result<(), TestCaseError> {
    const TOL: f64 = 1e-4;
    let q32 = q.map(|x| x as f32);
    let qd32 = qd.map(|x| x as f32);
    let d64 = dynamics(m64, q, qd);
    let mut d32 = Dynamics::<f32, N>::default();
    m32.dynamics(&q32, &qd32, &mut d32).unwrap();
    close(&d32.mass.map(f64::from), &d64.mass, TOL)?;
    close(&d32.coriolis.map(f64::from), &d64.coriolis, TOL)?;
    close(&d32.gravity.map(f64::from), &d64.gravity, TOL)?;
    for &f in frames {
        let (mut j, mut jd) = (SMatrix::<f64, 6, N>::zeros(), SMatrix::<f64, 6, N>::zeros());
        let (mut j3, mut jd3) = (SMatrix::<f32, 6, N>::zeros(), SMatrix::<f32, 6, N>::zeros());
        m64.frame_jacobian(f, q, qd, &mut j, &mut jd).unwrap();
        m32.frame_jacobian(f, &q32, &qd32, &mut j3, &mut jd3)
            .unwrap();
        close(&j3.map(f64::from), &j, TOL)?;
        close(&jd3.map(f64::from), &jd, TOL)?;
    }
    Ok(())
}

/// The Justin-like tree with some axes skewed (root included, both hand
/// bodies) and one skewed prismatic joint.
fn skewed() -> TreeDesc<17, 2> {
    let unit = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let mut d = JUSTIN;
    d.bodies[0].axis = unit([0.1, -0.2, 1.0]);
    d.bodies[4].axis = unit([0.3, -0.5, 0.81]);
    d.bodies[9].axis = unit([-0.7, 0.2, 0.4]);
    d.bodies[12].joint = JointKind::Prismatic;
    d.bodies[12].axis = unit([0.6, 0.0, 0.8]);
    d.bodies[16].axis = unit([0.0, 0.9, -0.3]);
    d
}

fn vec_n<const N: usize>(v: &[f64]) -> SVector<f64, N> {
    SVector::from_fn(|i, _| v[i])
}

fn state(n: usize) -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>)> {
    (
        prop::collection::vec(-3.0..3.0f64, n),
        prop::collection::vec(-2.0..2.0f64, n),
        prop::collection::vec(-5.0..5.0f64, n),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn planar_identities((q, qd, qdd) in state(6)) {
        let m = planar_arm::<f64>().unwrap();
        check_all(&m, &[TCP], &vec_n(&q), &vec_n(&qd), &vec_n(&qdd))?;
    }

    #[test]
    fn justin_identities((q, qd, qdd) in state(17)) {
        let m = justin::<f64>().unwrap();
        check_all(&m, &[LEFT_HAND, RIGHT_HAND], &vec_n(&q), &vec_n(&qd), &vec_n(&qdd))?;
    }

    /// The tree's one-pass `∂J/∂q_k` equals `J̇(q, e_k)` (the trait's default), and
    /// its shared pose-and-Jacobian pass equals the separate calls.
    #[test]
    fn jacobian_partials_match_jdot_along_unit_rates((q, _qd, q17) in state(6).prop_flat_map(|s| (Just(s.0), Just(s.1), prop::collection::vec(-2.0..2.0f64, 17)))) {
        fn check<const N: usize, const F: usize>(m: &KinematicTree<f64, N, F>, frames: &[FrameId], q: &SVector<f64, N>) -> Result<(), TestCaseError> {
            for &f in frames {
                let mut j = SMatrix::<f64, 6, N>::zeros();
                let mut parts = [SMatrix::<f64, 6, N>::zeros(); N];
                m.frame_jacobian_partials(f, q, &mut j, &mut parts).unwrap();
                // The shared pass gives the separate calls' pose and Jacobian.
                let (mut j1, mut jd1) = (SMatrix::zeros(), SMatrix::zeros());
                let qd = q.map(|v| 0.5 - v);
                let pose = m.frame_pose_jacobian(f, &Pass::new(q, &qd), &mut j1, &mut jd1).unwrap();
                let (mut j0, mut jd0) = (SMatrix::zeros(), SMatrix::zeros());
                m.frame_jacobian(f, q, &qd, &mut j0, &mut jd0).unwrap();
                prop_assert!(pose == m.frame_pose(f, q).unwrap() && j1 == j0 && jd1 == jd0);
                // Read off the model's forward pass (`dynamics_with`), the
                // frame and the gradient's `J` are the walk's, bit for bit,
                // and so are `M`, `C`, `g`, `U`.
                let w = SMatrix::<f64, 6, N>::from_fn(|r, c| (0.37 * (r * N + c) as f64).sin());
                let (mut d0, mut d1) = (Dynamics::default(), Dynamics::default());
                m.dynamics(q, &qd, &mut d0).unwrap();
                let mut walked = SVector::<f64, N>::zeros();
                m.frame_jacobian_gradient(f, &Pass::new(q, &qd), &mut |_| Some(w), &mut walked).unwrap();
                let mut from_pass = None;
                m.dynamics_with(q, &qd, &mut d1, &mut |at| {
                    let same = at.q() == q && at.qd() == &qd && at.links_of(m.address()).is_some();
                    let (mut j2, mut jd2) = (SMatrix::zeros(), SMatrix::zeros());
                    let pose = m.frame_pose_jacobian(f, at, &mut j2, &mut jd2).unwrap();
                    let mut grad = SVector::<f64, N>::zeros();
                    m.frame_jacobian_gradient(f, at, &mut |_| Some(w), &mut grad).unwrap();
                    from_pass = Some((same, pose, j2, jd2, grad));
                    Ok(())
                }).unwrap();
                prop_assert!(from_pass == Some((true, pose, j1, jd1, walked)));
                prop_assert!(d0 == d1);
                for (k, dj) in parts.iter().enumerate() {
                    let mut e = SVector::<f64, N>::zeros();
                    e[k] = 1.0;
                    let (mut j2, mut jd) = (SMatrix::zeros(), SMatrix::zeros());
                    m.frame_jacobian(f, q, &e, &mut j2, &mut jd).unwrap();
                    prop_assert!((j - j2).amax() < 1e-12);
                    prop_assert!((dj - jd).amax() < 1e-10 * (1.0 + jd.amax()), "∂J/∂q_{k}: {dj} vs {jd}");
                }
                // The O(N) gradient of ⟨W, J⟩ equals the contraction of the partials.
                let w = SMatrix::<f64, 6, N>::from_fn(|r, c| (0.37 * (r * N + c) as f64).sin());
                let mut grad = SVector::<f64, N>::zeros();
                let mut seen = SMatrix::<f64, 6, N>::zeros();
                let done = m.frame_jacobian_gradient(f, &Pass::new(q, q), &mut |jj| { seen = *jj; Some(w) }, &mut grad).unwrap();
                prop_assert!(done && seen == j);
                let expect = SVector::<f64, N>::from_fn(|k, _| w.dot(&parts[k]));
                close(&grad, &expect, 1e-12)?;
                let mut untouched = SVector::<f64, N>::repeat(7.0);
                prop_assert!(!m.frame_jacobian_gradient(f, &Pass::new(q, q), &mut |_| None, &mut untouched).unwrap());
                prop_assert!(untouched.iter().all(|&x| x == 7.0));
            }
            Ok(())
        }
        check(&planar_arm::<f64>().unwrap(), &[TCP], &vec_n(&q))?;
        check(&justin::<f64>().unwrap(), &[LEFT_HAND, RIGHT_HAND], &vec_n(&q17))?;
        check(&KinematicTree::<f64, 17, 2>::new(&skewed()).unwrap(), &[LEFT_HAND, RIGHT_HAND], &vec_n(&q17))?;
    }

    /// All identities on a tree with skewed revolute and prismatic axes
    /// (the built-in models only use coordinate axes).
    #[test]
    fn skewed_axes_identities((q, qd, qdd) in state(17)) {
        let m = KinematicTree::<f64, 17, 2>::new(&skewed()).unwrap();
        check_all(&m, &[LEFT_HAND, RIGHT_HAND], &vec_n(&q), &vec_n(&qd), &vec_n(&qdd))?;
        let m32 = KinematicTree::<f32, 17, 2>::new(&skewed()).unwrap();
        check_f32(&m, &m32, &[LEFT_HAND, RIGHT_HAND], &vec_n(&q), &vec_n(&qd))?;
        // Body and frame poses against a forward kinematics written with
        // isometries straight from the description.
        let d = skewed();
        let q = vec_n::<17>(&q);
        let mut poses = [Isometry3::identity(); 17];
        m.body_poses(&q, &mut poses).unwrap();
        let mut coms = [Vector3::zeros(); 17];
        m.com_positions(&q, &mut coms).unwrap();
        let iso = |p: &Placement| {
            Isometry3::from_parts(
                Translation3::from(Vector3::from(p.xyz)),
                UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
            )
        };
        let mut expect: Vec<Isometry3<f64>> = Vec::new();
        for (i, b) in d.bodies.iter().enumerate() {
            let parent = b.parent.map_or(Isometry3::identity(), |p| expect[p]);
            let axis = Vector3::from(b.axis);
            let motion = match b.joint {
                JointKind::Revolute => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_scaled_axis(axis * q[i]),
                ),
                JointKind::Prismatic => Isometry3::from_parts(
                    Translation3::from(axis * q[i]),
                    UnitQuaternion::identity(),
                ),
            };
            expect.push(parent * iso(&b.origin) * motion);
            let e = expect[i];
            prop_assert!((e.to_homogeneous() - poses[i].to_homogeneous()).amax() < 1e-12, "body {i}");
            prop_assert!((e * nalgebra::Point3::from(Vector3::from(b.com)) - nalgebra::Point3::from(coms[i])).amax() < 1e-12);
        }
        for (k, f) in d.frames.iter().enumerate() {
            let e = expect[f.body] * iso(&f.origin);
            let got = m.frame_pose(FrameId(k as u8), &q).unwrap();
            prop_assert!((e.to_homogeneous() - got.to_homogeneous()).amax() < 1e-12, "frame {k}");
        }
    }

    #[test]
    fn planar_f32_matches_f64((q, qd, _qdd) in state(6)) {
        check_f32(&planar_arm::<f64>().unwrap(), &planar_arm::<f32>().unwrap(), &[TCP], &vec_n(&q), &vec_n(&qd))?;
    }

    #[test]
    fn justin_f32_matches_f64((q, qd, _qdd) in state(17)) {
        check_f32(&justin::<f64>().unwrap(), &justin::<f32>().unwrap(), &[LEFT_HAND, RIGHT_HAND], &vec_n(&q), &vec_n(&qd))?;
    }
}

#[test]
fn justin_nominal_posture_is_regular() {
    let m = justin::<f64>().unwrap();
    let q = SVector::<f64, 17>::from_row_slice(&JUSTIN_Q0);
    let qd = SVector::<f64, 17>::zeros();
    for (f, arm) in [(LEFT_HAND, 3usize), (RIGHT_HAND, 10usize)] {
        let mut j = SMatrix::<f64, 6, 17>::zeros();
        let mut jd = SMatrix::<f64, 6, 17>::zeros();
        m.frame_jacobian(f, &q, &qd, &mut j, &mut jd).unwrap();
        let ja = j.fixed_view::<6, 7>(0, arm).into_owned();
        let sv = ja.singular_values();
        let pose = m.frame_pose(f, &q).unwrap();
        std::println!(
            "{f:?}: hand at {} singular values {}",
            pose.translation.vector.transpose(),
            sv.transpose()
        );
        assert!(sv.min() > 0.05, "arm Jacobian nearly singular: {sv}");
        // Hands in front of the chest.
        assert!(pose.translation.vector.x > 0.1);
    }
}

#[test]
fn non_finite_state_is_an_error() {
    use crate::error::Quantity;
    use crate::Error;
    let m = planar_arm::<f64>().unwrap();
    let ok = SVector::<f64, 6>::zeros();
    let mut bad = ok;
    bad[2] = f64::NAN;
    let mut inf = ok;
    inf[0] = f64::INFINITY;
    let mut mm = SMatrix::<f64, 6, 6>::zeros();
    let mut g = SVector::<f64, 6>::zeros();
    let mut d = Dynamics::default();
    let (mut j, mut jd) = (SMatrix::<f64, 6, 6>::zeros(), SMatrix::<f64, 6, 6>::zeros());
    let pos = Err(Error::NonFinite(Quantity::Position));
    let vel = Err(Error::NonFinite(Quantity::Velocity));
    for b in [bad, inf] {
        assert_eq!(m.mass_matrix(&b, &mut mm), pos);
        assert_eq!(m.gravity(&b, &mut g), pos);
        assert_eq!(m.coriolis_matrix(&b, &ok, &mut mm), pos);
        assert_eq!(m.coriolis_matrix(&ok, &b, &mut mm), vel);
        assert_eq!(m.dynamics(&b, &ok, &mut d), pos);
        assert_eq!(m.dynamics(&ok, &b, &mut d), vel);
        assert_eq!(m.frame_pose(TCP, &b).map(|_| ()), pos);
        assert_eq!(m.frame_jacobian(TCP, &b, &ok, &mut j, &mut jd), pos);
        assert_eq!(m.frame_jacobian(TCP, &ok, &b, &mut j, &mut jd), vel);
        let mut out = ok;
        assert_eq!(m.inverse_dynamics(&b, &ok, &ok, &mut out), pos);
        assert_eq!(m.inverse_dynamics(&ok, &b, &ok, &mut out), vel);
        assert_eq!(m.forward_dynamics(&b, &ok, &ok, &ok, &mut out), pos);
        assert_eq!(m.forward_dynamics(&ok, &b, &ok, &ok, &mut out), vel);
        assert_eq!(
            m.forward_dynamics(&ok, &ok, &b, &ok, &mut out),
            Err(Error::NonFinite(Quantity::Torque))
        );
        assert_eq!(out, ok, "outputs unchanged on error");
    }
    assert_eq!(
        m.frame_pose(FrameId(1), &ok).map(|_| ()),
        Err(Error::UnknownFrame)
    );
    assert_eq!(
        m.frame_jacobian(FrameId(7), &ok, &ok, &mut j, &mut jd),
        Err(Error::UnknownFrame)
    );
}

/// A pass filled by one tree and handed to another with as many joints is
/// not read by the other: it walks its own chain (reading the first tree's
/// links would give the first tree's frame).
#[test]
fn a_pass_of_another_tree_is_not_read() {
    let a = justin::<f64>().unwrap();
    let b = KinematicTree::<f64, 17, 2>::new(&skewed()).unwrap();
    let q = SVector::<f64, 17>::from_fn(|i, _| 0.1 * i as f64 - 0.5);
    let qd = q.map(|v| 0.3 - v);
    let frame = |m: &KinematicTree<f64, 17, 2>, at: &Pass<'_, f64, 17>| {
        let (mut j, mut jd) = (SMatrix::zeros(), SMatrix::zeros());
        let pose = m
            .frame_pose_jacobian(LEFT_HAND, at, &mut j, &mut jd)
            .unwrap();
        (pose, j, jd)
    };
    let walked = frame(&b, &Pass::new(&q, &qd));
    let (mut own, mut other) = (None, None);
    let mut d = Dynamics::default();
    a.dynamics_with(&q, &qd, &mut d, &mut |at| {
        own = Some(frame(&a, at));
        other = Some(frame(&b, at));
        Ok(())
    })
    .unwrap();
    assert_eq!(other, Some(walked));
    assert_ne!(
        own, other,
        "the two trees must differ for this test to mean anything"
    );
}
