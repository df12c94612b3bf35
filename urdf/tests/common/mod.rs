//! Checks shared by the tests: closeness, and the model identities against
//! central finite differences of the model itself (as in
//! `core/src/model/tests.rs`).

#![allow(dead_code, clippy::unwrap_used, clippy::needless_range_loop)]

use nalgebra::{Isometry3, SMatrix, SVector};
use phic::model::{Dynamics, FrameId, FrameKinematics, KinematicTree, RobotModel, TreeDesc};

/// `‖a − b‖_max ≤ tol · (1 + ‖b‖_max)`, panicking with both otherwise.
pub fn close<const R: usize, const C: usize>(
    what: &str,
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    tol: f64,
) {
    let err = (a - b).amax();
    let scale = 1.0 + b.amax();
    assert!(
        err <= tol * scale,
        "{what}: error {err:e} > {tol:e} · {scale}\n a = {a}\n b = {b}"
    );
}

pub fn mass<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    q: &SVector<f64, N>,
) -> SMatrix<f64, N, N> {
    let mut out = SMatrix::zeros();
    m.mass_matrix(q, &mut out).unwrap();
    out
}

pub fn dynamics<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) -> Dynamics<f64, N> {
    let mut d = Dynamics::default();
    m.dynamics(q, qd, &mut d).unwrap();
    d
}

pub fn jacobian<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    f: FrameId,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) -> (SMatrix<f64, 6, N>, SMatrix<f64, 6, N>) {
    let (mut j, mut jd) = (SMatrix::zeros(), SMatrix::zeros());
    m.frame_jacobian(f, q, qd, &mut j, &mut jd).unwrap();
    (j, jd)
}

/// Potential energy `U(q) = −Σ m_i g · c_i(q)` from the body centres of mass.
pub fn potential<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    desc: &TreeDesc<N, F>,
    q: &SVector<f64, N>,
) -> f64 {
    let mut coms = [nalgebra::Vector3::zeros(); N];
    m.com_positions(q, &mut coms).unwrap();
    let g = nalgebra::Vector3::from(desc.gravity);
    -desc
        .bodies
        .iter()
        .zip(coms.iter())
        .map(|(b, c)| b.mass * g.dot(c))
        .sum::<f64>()
}

pub const EPS: f64 = 1e-6;
/// Central differences with step 1e-6: truncation O(ε²) ~ 1e-12, rounding
/// O(1e-16/ε) ~ 1e-10 relative; 1e-7 leaves a margin (as in the core tests).
pub const FD_TOL: f64 = 1e-7;

/// The pose difference `(p₊ − p₋, vee(R₊ R₋ᵀ)/2) / 2ε` (linear, angular).
fn pose_rate(xp: &Isometry3<f64>, xm: &Isometry3<f64>) -> [f64; 6] {
    let dp = (xp.translation.vector - xm.translation.vector) / (2.0 * EPS);
    let rel = (xp.rotation * xm.rotation.inverse()).to_rotation_matrix();
    let r = rel.matrix();
    let w = nalgebra::Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) / (4.0 * EPS);
    [dp.x, dp.y, dp.z, w.x, w.y, w.z]
}

/// `M` symmetric positive definite, `Ṁ = C + Cᵀ` and `g = ∂U/∂q` against
/// central differences, frame `J` against differences of the frame pose and
/// `J̇` against differences of `J` along `q̇`.
pub fn check_identities<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    desc: &TreeDesc<N, F>,
    frames: &[FrameId],
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) {
    let d = dynamics(m, q, qd);
    close("M symmetric", &d.mass.transpose(), &d.mass, 1e-15);
    let delta = 1e-6 * d.mass.trace() / N as f64;
    let shifted = d.mass - SMatrix::<f64, N, N>::identity() * delta;
    assert!(shifted.cholesky().is_some(), "M not SPD: {}", d.mass);

    let mdot = (mass(m, &(q + qd * EPS)) - mass(m, &(q - qd * EPS))) / (2.0 * EPS);
    close(
        "Ṁ = C + Cᵀ",
        &(d.coriolis + d.coriolis.transpose()),
        &mdot,
        FD_TOL,
    );

    let du = SVector::<f64, N>::from_fn(|k, _| {
        let mut e = SVector::<f64, N>::zeros();
        e[k] = EPS;
        (potential(m, desc, &(q + e)) - potential(m, desc, &(q - e))) / (2.0 * EPS)
    });
    close("g = ∂U/∂q", &d.gravity, &du, FD_TOL);

    for &f in frames {
        let (j, jd) = jacobian(m, f, q, qd);
        let mut jfd = SMatrix::<f64, 6, N>::zeros();
        for k in 0..N {
            let mut e = SVector::<f64, N>::zeros();
            e[k] = EPS;
            let rate = pose_rate(
                &m.frame_pose(f, &(q + e)).unwrap(),
                &m.frame_pose(f, &(q - e)).unwrap(),
            );
            for r in 0..6 {
                jfd[(r, k)] = rate[r];
            }
        }
        close("J", &j, &jfd, FD_TOL);
        let (jp, _) = jacobian(m, f, &(q + qd * EPS), qd);
        let (jm, _) = jacobian(m, f, &(q - qd * EPS), qd);
        close("J̇", &jd, &((jp - jm) / (2.0 * EPS)), FD_TOL);
    }
}

/// The same `M`, `C`, `g`, frame poses, `J` and `J̇` to `tol`.
pub fn same_model<const N: usize, const F: usize>(
    a: &KinematicTree<f64, N, F>,
    b: &KinematicTree<f64, N, F>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    tol: f64,
) {
    let (da, db) = (dynamics(a, q, qd), dynamics(b, q, qd));
    close("M", &da.mass, &db.mass, tol);
    close("C", &da.coriolis, &db.coriolis, tol);
    close("g", &da.gravity, &db.gravity, tol);
    for k in 0..F {
        let f = FrameId(k as u8);
        let (pa, pb) = (a.frame_pose(f, q).unwrap(), b.frame_pose(f, q).unwrap());
        close("pose", &pa.to_homogeneous(), &pb.to_homogeneous(), tol);
        let (ja, jda) = jacobian(a, f, q, qd);
        let (jb, jdb) = jacobian(b, f, q, qd);
        close("J", &ja, &jb, tol);
        close("J̇", &jda, &jdb, tol);
    }
}

/// A deterministic pseudo-random state in `[−a, a]^N` (xorshift).
pub fn random<const N: usize>(seed: &mut u64, a: f64) -> SVector<f64, N> {
    SVector::from_fn(|_, _| {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        a * (2.0 * ((*seed >> 11) as f64 / (1u64 << 53) as f64) - 1.0)
    })
}
