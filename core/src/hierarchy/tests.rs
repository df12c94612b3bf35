//! Tests of docs/hierarchy.md on random SPD `M` and random full-rank Jacobians, in
//! `f64` and `f32`, for the shapes (n = 6: 2,1,1,1,1) and (n = 17: 12,3,17).
//!
//! The reference computations use dynamically sized `f64` matrices built
//! straight from the definitions (explicit inverses, explicit bases), so they
//! share no code with the recursion under test.

use super::*;
use crate::task::Structure;
use crate::testing::Rng;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use std::vec::Vec;

/// Random vectors with entries uniform in `[-1, 1)`.
trait Vectors {
    fn vec(&mut self, n: usize) -> DVector<f64>;
}

impl Vectors for Rng {
    fn vec(&mut self, n: usize) -> DVector<f64> {
        DVector::from_fn(n, |_, _| self.sym(1.0))
    }
}

/// A smooth synthetic robot: `M(q) = A(q) A(q)ᵀ + c I` with `A_ab = sin(α_ab·q + φ_ab)`,
/// and level Jacobians `J_i(q) = G_i + ½ sin(γ·q + ψ)` entrywise.
struct Synth {
    n: usize,
    a: Vec<(DVector<f64>, f64)>,
    jac: Vec<(usize, Vec<JacEntry>)>,
}

/// One Jacobian entry `g + ½ sin(γ·q + ψ)` as `(g, γ, ψ)`.
type JacEntry = (f64, DVector<f64>, f64);

impl Synth {
    fn new(seed: u64, n: usize, dims: &[usize]) -> Self {
        let mut rng = Rng::new(seed);
        let a = (0..n * n)
            .map(|_| (rng.vec(n) * 0.7, rng.sym(1.0) * 3.0))
            .collect();
        let jac = dims
            .iter()
            .map(|&m| {
                let e = (0..m * n)
                    .map(|_| (rng.sym(1.0) * 1.5, rng.vec(n) * 0.7, rng.sym(1.0) * 3.0))
                    .collect();
                (m, e)
            })
            .collect();
        Synth { n, a, jac }
    }
    fn a_mat(&self, q: &DVector<f64>) -> (DMatrix<f64>, Vec<DMatrix<f64>>) {
        let n = self.n;
        let a = DMatrix::from_fn(n, n, |r, c| {
            let (al, ph) = &self.a[r * n + c];
            (al.dot(q) + ph).sin()
        });
        let da = (0..n)
            .map(|k| {
                DMatrix::from_fn(n, n, |r, c| {
                    let (al, ph) = &self.a[r * n + c];
                    (al.dot(q) + ph).cos() * al[k]
                })
            })
            .collect();
        (a, da)
    }
    fn mass(&self, q: &DVector<f64>) -> DMatrix<f64> {
        let (a, _) = self.a_mat(q);
        &a * a.transpose() + DMatrix::identity(self.n, self.n) * 0.5
    }
    fn dmass(&self, q: &DVector<f64>) -> Vec<DMatrix<f64>> {
        let (a, da) = self.a_mat(q);
        da.iter()
            .map(|d| d * a.transpose() + &a * d.transpose())
            .collect()
    }
    /// Christoffel-consistent `C_ij = Σ_k ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk) q̇_k`.
    fn coriolis(&self, q: &DVector<f64>, qd: &DVector<f64>) -> DMatrix<f64> {
        let n = self.n;
        let dm = self.dmass(q);
        DMatrix::from_fn(n, n, |i, j| {
            (0..n)
                .map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * qd[k])
                .sum()
        })
    }
    fn jacobian(&self, i: usize, q: &DVector<f64>) -> DMatrix<f64> {
        let (m, e) = &self.jac[i];
        DMatrix::from_fn(*m, self.n, |r, c| {
            let (g, ga, ps) = &e[r * self.n + c];
            g + 0.5 * (ga.dot(q) + ps).sin()
        })
    }
    fn jacobian_dot(&self, i: usize, q: &DVector<f64>, qd: &DVector<f64>) -> DMatrix<f64> {
        let (m, e) = &self.jac[i];
        DMatrix::from_fn(*m, self.n, |r, c| {
            let (_, ga, ps) = &e[r * self.n + c];
            0.5 * (ga.dot(q) + ps).cos() * ga.dot(qd)
        })
    }
}

/// The results of one level in `f64` dynamic matrices.
#[derive(Clone, Debug)]
struct Snap {
    j: DMatrix<f64>,
    jbar: DMatrix<f64>,
    jbar_dot: DMatrix<f64>,
    lambda: Option<DMatrix<f64>>,
    zt: Option<DMatrix<f64>>,
    p: DMatrix<f64>,
    q: DMatrix<f64>,
    xdot: DVector<f64>,
    kappa: DVector<f64>,
    w: DVector<f64>,
    qd_level: DVector<f64>,
    kinetic: f64,
    conditioning: Option<f64>,
    relative_conditioning: Option<f64>,
    tau_p_of: DMatrix<f64>, // columns: τ^p for unit forces, i.e. J̄ᵀ
}

fn f<T: Real>(v: T) -> f64 {
    nalgebra::try_convert::<T, f64>(v).unwrap_or(f64::NAN)
}
fn dm<T: Real, const R: usize, const C: usize>(m: &SMatrix<T, R, C>) -> DMatrix<f64> {
    DMatrix::from_fn(R, C, |r, c| f(m[(r, c)]))
}
fn dv<T: Real, const R: usize>(m: &SVector<T, R>) -> DVector<f64> {
    DVector::from_fn(R, |r, _| f(m[r]))
}
fn sm<T: Real, const R: usize, const C: usize>(m: &DMatrix<f64>) -> SMatrix<T, R, C> {
    SMatrix::from_fn(|r, c| nalgebra::convert(m[(r, c)]))
}

fn snap<T: Real, const N: usize, const M: usize>(l: &Level<T, N, M>) -> Snap {
    let tau_p_of = DMatrix::from_fn(N, M, |r, c| {
        let e = SVector::<T, M>::from_fn(|k, _| if k == c { T::one() } else { T::zero() });
        f(l.projected_torque(&e)[r])
    });
    Snap {
        j: dm(&l.task.j),
        jbar: dm(l.jbar()),
        jbar_dot: dm(l.jbar_dot()),
        lambda: l.lambda().map(dm),
        zt: l.zt().map(dm),
        p: dm(l.p()),
        q: dm(&l.q_matrix()),
        xdot: dv(l.xdot()),
        kappa: dv(l.kappa()),
        w: dv(l.w()),
        qd_level: dv(l.qd_level()),
        kinetic: f(l.kinetic_energy()),
        conditioning: l.conditioning().map(f),
        relative_conditioning: l.relative_conditioning().map(f),
        tau_p_of,
    }
}

/// Runs the recursion on the synthetic model at `(q, q̇)` for one shape.
macro_rules! shape {
    ($name:ident, $n:expr, [$($m:expr => $idx:tt),+]) => {
        #[allow(non_camel_case_types)]
        struct $name;
        impl $name {
            const N: usize = $n;
            const DIMS: &'static [usize] = &[$($m),+];
            fn run<T: Real>(
                s: &Synth,
                q: &DVector<f64>,
                qd: &DVector<f64>,
                selection: bool,
            ) -> Result<(Vec<Snap>, DVector<f64>), Error> {
                let mut levels = ($(Level::<T, $n, $m>::default(),)+);
                $(
                    levels.$idx.task.j = sm(&s.jacobian($idx, q));
                    levels.$idx.task.jdot = sm(&s.jacobian_dot($idx, q, qd));
                    if selection {
                        levels.$idx.structure = detect_selection(&levels.$idx.task.j);
                    }
                )+
                let mut dynamics = Dynamics::<T, $n>::default();
                dynamics.mass = sm(&s.mass(q));
                dynamics.coriolis = sm(&s.coriolis(q, qd));
                let qd_s: SVector<T, $n> = SVector::from_fn(|r, _| nalgebra::convert(qd[r]));
                let mut h = Hierarchy::<T, $n>::new();
                h.decompose(&mut levels, &dynamics, &qd_s)?;
                Ok((std::vec![$(snap(&levels.$idx)),+], dv(h.tau_mu())))
            }
        }
    };
}

fn detect_selection<T: Real, const N: usize, const M: usize>(j: &SMatrix<T, M, N>) -> Structure<M> {
    let mut idx = [0usize; M];
    for (r, slot) in idx.iter_mut().enumerate() {
        let row = j.row(r);
        let ones: Vec<usize> = (0..N).filter(|&c| row[c] == T::one()).collect();
        let zeros = (0..N).filter(|&c| row[c] == T::zero()).count();
        if ones.len() != 1 || zeros != N - 1 {
            return Structure::Dense;
        }
        *slot = ones[0];
    }
    Structure::Selection(idx)
}

shape!(Planar, 6, [2 => 0, 1 => 1, 1 => 2, 1 => 3, 1 => 4]);
shape!(Justin, 17, [12 => 0, 3 => 1, 17 => 2]);
// A wider level 2 (six rows of Ṗ₂ read: two chunks of the row path).
shape!(Wide, 17, [10 => 0, 6 => 1, 17 => 2]);

fn eye(n: usize) -> DMatrix<f64> {
    DMatrix::identity(n, n)
}
fn inv(a: &DMatrix<f64>) -> DMatrix<f64> {
    a.clone().try_inverse().expect("invertible in test")
}
fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / (1.0 + a.norm().max(b.norm()))
}
fn relv(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).norm() / (1.0 + a.norm().max(b.norm()))
}

/// Condition of a level including what the projection took away:
/// `λ_max(J_i M⁻¹ J_iᵀ) / λ_min(J̄_i M⁻¹ J̄_iᵀ)`.
fn level_cond(l: &Snap, minv: &DMatrix<f64>) -> f64 {
    let full = (&l.j * minv * l.j.transpose())
        .symmetric_eigenvalues()
        .max();
    let proj = (&l.jbar * minv * l.jbar.transpose())
        .symmetric_eigenvalues()
        .min();
    full / proj
}

/// An explicit basis `Z_rᵀ` of the space left to the last level, `P_r G`
/// with `n_r = n − Σ_{i<r} m_i` random columns, and the last level's basis-
/// dependent `J̄_r = (Z_r M Z_rᵀ)⁻¹ Z_r M`, `Λ_r = Z_r M Z_rᵀ`.
fn last_basis(
    p_r: &DMatrix<f64>,
    mass: &DMatrix<f64>,
    nr: usize,
    seed: u64,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let mut rng = Rng::new(seed ^ 0xABCD);
    let n = p_r.nrows();
    // A random G can meet P_r badly: for a drawn Justin-shape case the
    // smallest singular value of P_r G was 8.5e-6 (typically 0.1–1), and
    // the block form of τ_μ built on it was off by 1.5e-8. Such a G is
    // drawn again (at most 16 times; the last draw is kept).
    let mut pg = p_r * DMatrix::from_fn(n, nr, |_, _| rng.sym(1.0));
    for _ in 0..16 {
        let sv = pg.singular_values();
        if sv.min() > 1e-2 * sv.max() {
            break;
        }
        pg = p_r * DMatrix::from_fn(n, nr, |_, _| rng.sym(1.0));
    }
    // An orthonormal basis of range(P_r G): a random G can be badly
    // conditioned, and in f32 the reference would then amplify the rounding
    // of P_r (a drawn case gave 0.094 against a tolerance of 0.041).
    let zt = pg.qr().q();
    let lam = zt.transpose() * mass * &zt;
    let jbar = inv(&lam) * zt.transpose() * mass;
    (zt, jbar, lam)
}

/// Checks every fact of docs/hierarchy.md §2 on one decomposition.
fn check_facts(
    s: &Synth,
    q: &DVector<f64>,
    qd: &DVector<f64>,
    lv: &[Snap],
    dims: &[usize],
    tol: f64,
    explicit_basis: bool,
) {
    let n = s.n;
    let r = lv.len();
    let mass = s.mass(q);
    let minv = inv(&mass);
    // J̄_1 = J_1, Z_1 = (J_1^{M+})ᵀ, P_1 = I.
    assert!(rel(&lv[0].jbar, &lv[0].j) < tol);
    let j1 = &lv[0].j;
    let pinv = &minv * j1.transpose() * inv(&(j1 * &minv * j1.transpose()));
    assert!(
        rel(lv[0].zt.as_ref().expect("upper"), &pinv) < tol,
        "Z_1ᵀ = J_1^(M+)"
    );
    assert!(rel(&lv[0].p, &eye(n)) < tol);
    for i in 0..r - 1 {
        let li = &lv[i];
        let zi = li.zt.as_ref().expect("upper level has Z");
        let lam = li.lambda.as_ref().expect("upper level has Λ");
        let m = dims[i];
        // J̄_i = J_i P_i; Λ_i = (J̄ M⁻¹ J̄ᵀ)⁻¹; Z_iᵀ = M⁻¹ J̄ᵀ Λ; P_{i+1} = P_i − Zᵀ J̄.
        assert!(rel(&li.jbar, &(&li.j * &li.p)) < tol, "J̄_{} = J P", i + 1);
        assert!(rel(lam, &inv(&(&li.jbar * &minv * li.jbar.transpose()))) < tol);
        assert!(
            rel(&lv[i + 1].p, &(&li.p - zi * &li.jbar)) < tol,
            "P recursion"
        );
        // J̄_i Z_jᵀ = δ_ij I (upper levels).
        for (j, lj) in lv.iter().enumerate().take(r - 1) {
            let expect = if i == j {
                eye(m)
            } else {
                DMatrix::zeros(m, dims[j])
            };
            assert!(
                rel(&(&li.jbar * lj.zt.as_ref().expect("upper")), &expect) < tol,
                "J̄_{} Z_{}ᵀ",
                i + 1,
                j + 1
            );
            // Z_i M Z_jᵀ = δ_ij Λ_i.
            let zmz = zi.transpose() * &mass * lj.zt.as_ref().expect("upper");
            let expect = if i == j {
                lam.clone()
            } else {
                DMatrix::zeros(m, dims[j])
            };
            assert!(rel(&zmz, &expect) < tol, "Z_{} M Z_{}ᵀ", i + 1, j + 1);
        }
        // J_j Z_iᵀ = 0 for j < i; J_i Z_iᵀ = I.
        for lj in lv.iter().take(i) {
            assert!(
                (&lj.j * zi).norm() < tol * (1.0 + lj.j.norm() * zi.norm()),
                "annihilation"
            );
        }
        assert!(rel(&(&li.j * zi), &eye(m)) < tol, "J_i Z_iᵀ = I");
        // J̄_i = (Z_i M Z_iᵀ)⁻¹ Z_i M (the paper's definition).
        let paper = inv(&(zi.transpose() * &mass * zi)) * zi.transpose() * &mass;
        assert!(rel(&li.jbar, &paper) < tol, "paper's J̄_{}", i + 1);
        // τ_i^p = J̄ᵀ F = J̄ᵀ Z_i J_iᵀ F = P_iᵀ J_iᵀ F.
        assert!(rel(&li.tau_p_of, &li.jbar.transpose()) < tol);
        assert!(
            rel(
                &li.tau_p_of,
                &(li.jbar.transpose() * zi.transpose() * li.j.transpose())
            ) < tol
        );
        // Q_i = Z_iᵀ J̄_i = P_i − P_{i+1}; q̇_i = Q_i q̇; T_i = ½ vᵀΛv = ½ q̇_iᵀ M q̇_i.
        assert!(rel(&li.q, &(&li.p - &lv[i + 1].p)) < tol);
        assert!(relv(&li.qd_level, &(&li.q * qd)) < tol);
        let t1 = 0.5 * li.kappa.dot(&(lam * &li.kappa));
        let t2 = 0.5 * li.qd_level.dot(&(&mass * &li.qd_level));
        assert!(
            (li.kinetic - t1).abs() < tol * (1.0 + t1.abs())
                && (li.kinetic - t2).abs() < tol * (1.0 + t2.abs())
        );
        // Conditioning = smallest eigenvalue of J̄ M⁻¹ J̄ᵀ.
        let a = &li.jbar * &minv * li.jbar.transpose();
        let lmin = a.symmetric_eigenvalues().min();
        assert!((li.conditioning.expect("upper") - lmin).abs() < tol * (1.0 + lmin.abs()));
        // Relative conditioning: λ_min over the task's mean mobility tr(J M⁻¹ Jᵀ)/m,
        // in (0, 1] (projection only removes mobility).
        let mean = (&li.j * &minv * li.j.transpose()).trace() / li.j.nrows() as f64;
        let c = li.relative_conditioning.expect("upper");
        assert!(
            (c - lmin / mean).abs() < tol * (1.0 + c),
            "c = {c} vs {}",
            lmin / mean
        );
        assert!(c > 0.0 && c <= 1.0 + tol, "c = {c}");
    }
    for li in lv {
        // κ = J̄ q̇ = J P q̇, w = ẋ − κ = J (I − P) q̇, ẋ = J q̇.
        assert!(relv(&li.kappa, &(&li.j * &li.p * qd)) < tol);
        assert!(relv(&li.w, &(&li.j * (eye(n) - &li.p) * qd)) < tol);
        assert!(relv(&li.xdot, &(&li.j * qd)) < tol);
        assert!(
            rel(&li.tau_p_of, &(li.p.transpose() * li.j.transpose())) < tol,
            "τ^p = Pᵀ Jᵀ F"
        );
    }
    // Last level: Q_r = P_r, T_r = ½ q̇ᵀ P_rᵀ M P_r q̇, no Λ_r.
    let lr = &lv[r - 1];
    assert!(lr.lambda.is_none() && lr.zt.is_none() && lr.conditioning.is_none());
    assert!(lr.relative_conditioning.is_none());
    assert!(rel(&lr.q, &lr.p) < tol);
    let tr = 0.5 * (&lr.p * qd).dot(&(&mass * &lr.p * qd));
    assert!((lr.kinetic - tr).abs() < tol * (1.0 + tr));
    // Σ Q_i = I, Σ q̇_i = q̇, Σ T_i = ½ q̇ᵀ M q̇.
    let sum_q = lv.iter().fold(DMatrix::zeros(n, n), |acc, l| acc + &l.q);
    assert!(rel(&sum_q, &eye(n)) < tol, "Σ Q_i = I");
    let sum_qd = lv
        .iter()
        .fold(DVector::zeros(n), |acc, l| acc + &l.qd_level);
    assert!(relv(&sum_qd, qd) < tol);
    let tsum: f64 = lv.iter().map(|l| l.kinetic).sum();
    let t = 0.5 * qd.dot(&(&mass * qd));
    assert!((tsum - t).abs() < tol * (1.0 + t));
    // Explicit basis of the last level: Z_rᵀ J̄_r = P_r, J̄_rᵀ Z_r = P_rᵀ.
    let nr = n - dims[..r - 1].iter().sum::<usize>();
    let (zr, jbr, _) = last_basis(&lr.p, &mass, nr, 7);
    if explicit_basis {
        assert!(rel(&(&zr * &jbr), &lr.p) < tol, "Z_rᵀ J̄_r = P_r");
    }
    // Square case: J̄⁻¹ = [Z_1ᵀ … Z_rᵀ] with the last level's own Λ_r, Z_r.
    if dims.iter().sum::<usize>() == n {
        let mut cols = Vec::new();
        let mut rows = Vec::new();
        for l in &lv[..r - 1] {
            cols.push(l.zt.clone().expect("upper"));
            rows.push(l.jbar.clone());
        }
        let lam_r = inv(&(&lr.jbar * &minv * lr.jbar.transpose()));
        cols.push(&minv * lr.jbar.transpose() * lam_r);
        rows.push(lr.jbar.clone());
        let zt_all = DMatrix::from_columns(
            &cols
                .iter()
                .flat_map(|c| c.column_iter().map(|x| x.into_owned()))
                .collect::<Vec<_>>(),
        );
        let jbar_all = DMatrix::from_rows(
            &rows
                .iter()
                .flat_map(|c| c.row_iter().map(|x| x.into_owned()))
                .collect::<Vec<_>>(),
        );
        let cond_r = level_cond(lr, &minv);
        assert!(
            rel(&(&jbar_all * &zt_all), &eye(n)) < tol * cond_r.max(1.0),
            "J̄⁻¹ = [Z_1ᵀ … Z_rᵀ]: {} (cond {})",
            rel(&(&jbar_all * &zt_all), &eye(n)),
            cond_r
        );
    }
}

/// The block form `τ_μ = J̄ᵀ μ_off v` from explicit bases, with
/// `μ_ij = Z_i C Z_jᵀ − Λ_i J̄̇_i Z_jᵀ` for `i < r` and `μ_rj = −μ_jrᵀ`
/// (which holds because `Λ̇ = μ + μᵀ` is block-diagonal); also returns `vᵀ μ_off v`.
fn tau_mu_block(
    s: &Synth,
    q: &DVector<f64>,
    qd: &DVector<f64>,
    lv: &[Snap],
    dims: &[usize],
) -> (DVector<f64>, f64) {
    let n = s.n;
    let r = lv.len();
    let mass = s.mass(q);
    let c = s.coriolis(q, qd);
    let nr = n - dims[..r - 1].iter().sum::<usize>();
    let (zr, jbr, _) = last_basis(&lv[r - 1].p, &mass, nr, 11);
    let mut zts: Vec<DMatrix<f64>> = lv[..r - 1]
        .iter()
        .map(|l| l.zt.clone().expect("upper"))
        .collect();
    zts.push(zr);
    let mut jbars: Vec<DMatrix<f64>> = lv[..r - 1].iter().map(|l| l.jbar.clone()).collect();
    jbars.push(jbr);
    let v: Vec<DVector<f64>> = jbars.iter().map(|j| j * qd).collect();
    let mu = |i: usize, j: usize| -> DMatrix<f64> {
        let lam = lv[i].lambda.as_ref().expect("upper");
        zts[i].transpose() * &c * &zts[j] - lam * &lv[i].jbar_dot * &zts[j]
    };
    let mut tau = DVector::zeros(n);
    let mut work = 0.0;
    for i in 0..r {
        let mut f_i = DVector::zeros(v[i].len());
        for (j, v_j) in v.iter().enumerate() {
            if i == j {
                continue;
            }
            let m_ij = if i < r - 1 {
                mu(i, j)
            } else {
                -mu(j, i).transpose()
            };
            f_i += m_ij * v_j;
        }
        work += v[i].dot(&f_i);
        tau += jbars[i].transpose() * f_i;
    }
    (tau, work)
}

fn random_state(seed: u64, n: usize) -> (DVector<f64>, DVector<f64>) {
    let mut rng = Rng::new(seed.wrapping_mul(31).wrapping_add(5));
    (rng.vec(n) * 2.0, rng.vec(n) * 1.5)
}

macro_rules! shape_tests {
    ($modname:ident, $shape:ident) => {
        mod $modname {
            use super::*;
            proptest! {
                #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

                /// Every fact of docs/hierarchy.md §2 in f64, and τ_μ (docs/hierarchy.md §6) against the block form.
                #[test]
                fn facts_f64(seed in any::<u64>()) {
                    let s = Synth::new(seed, $shape::N, $shape::DIMS);
                    let (q, qd) = random_state(seed, $shape::N);
                    let (lv, tau_mu) = $shape::run::<f64>(&s, &q, &qd, false).expect("regular");
                    check_facts(&s, &q, &qd, &lv, $shape::DIMS, 1e-8, true);
                    let (tau_block, work) = tau_mu_block(&s, &q, &qd, &lv, $shape::DIMS);
                    prop_assert!(relv(&tau_mu, &tau_block) < 1e-8, "projector form {} vs block form {}", tau_mu, tau_block);
                    prop_assert!(work.abs() < 1e-8 * (1.0 + tau_block.norm() * qd.norm()), "vᵀ μ_off v = {}", work);
                    prop_assert!(qd.dot(&tau_mu).abs() < 1e-8 * (1.0 + tau_mu.norm() * qd.norm()), "q̇ᵀ τ_μ = 0");
                }

                /// Selection structure takes the fast path but gives the dense result.
                #[test]
                fn selection_equals_dense(seed in any::<u64>()) {
                    let mut s = Synth::new(seed, $shape::N, $shape::DIMS);
                    // Make every level below the first a constant joint selection.
                    let n = $shape::N;
                    for (i, (m, e)) in s.jac.iter_mut().enumerate().skip(1) {
                        for r in 0..*m {
                            for c in 0..n {
                                let sel = (r + 2 * i) % n == c;
                                e[r * n + c] = (if sel { 1.0 } else { 0.0 }, DVector::zeros(n), 0.0);
                            }
                        }
                    }
                    let (q, qd) = random_state(seed, n);
                    let dense = $shape::run::<f64>(&s, &q, &qd, false);
                    let fast = $shape::run::<f64>(&s, &q, &qd, true);
                    match (dense, fast) {
                        (Ok((d, td)), Ok((f, tf))) => {
                            for (a, b) in d.iter().zip(f.iter()) {
                                prop_assert!(rel(&a.jbar, &b.jbar) < 1e-12 && rel(&a.jbar_dot, &b.jbar_dot) < 1e-12);
                                prop_assert!(rel(&a.p, &b.p) < 1e-12 && relv(&a.kappa, &b.kappa) < 1e-12);
                            }
                            // τ_μ combines the inverses of M and of the level
                            // matrices, so the two paths' roundings differ by up
                            // to ε·κ(M)·κ_levels (seed 2729823510686671255 of the
                            // wide shape: 1.4e-12 at κ(M) = 48).
                            let mass = s.mass(&q);
                            let ev = mass.clone().symmetric_eigenvalues();
                            let minv = inv(&mass);
                            let kappa = d[..d.len() - 1].iter().map(|l| level_cond(l, &minv)).fold(1.0, f64::max);
                            let tol = (16.0 * f64::EPSILON * (ev.max() / ev.min()) * kappa).max(1e-12);
                            let r = relv(&td, &tf);
                            prop_assert!(r < tol, "τ_μ: {:e} (tolerance {:e})", r, tol);
                        }
                        (Err(a), Err(b)) => prop_assert_eq!(a, b),
                        (a, b) => prop_assert!(false, "dense {:?} vs selection {:?}", a.err(), b.err()),
                    }
                }

                /// J̄̇_i and Λ̇_i = μ_ii + μ_iiᵀ (hence Λ̇ = μ + μᵀ block-diagonal) against
                /// central finite differences along q̇, and μ_ij = −μ_jiᵀ.
                #[test]
                fn derivatives_against_finite_differences(seed in any::<u64>()) {
                    let s = Synth::new(seed, $shape::N, $shape::DIMS);
                    let (q, qd) = random_state(seed, $shape::N);
                    let eps = 1e-6;
                    let (lv, _) = $shape::run::<f64>(&s, &q, &qd, false).expect("regular");
                    let (lp, _) = $shape::run::<f64>(&s, &(&q + &qd * eps), &qd, false).expect("regular");
                    let (lm, _) = $shape::run::<f64>(&s, &(&q - &qd * eps), &qd, false).expect("regular");
                    let c = s.coriolis(&q, &qd);
                    let minv = inv(&s.mass(&q));
                    let r = lv.len();
                    for i in 0..r - 1 {
                        let fd = (&lp[i].jbar - &lm[i].jbar) / (2.0 * eps);
                        prop_assert!(rel(&fd, &lv[i].jbar_dot) < 1e-6, "J̄̇_{}", i + 1);
                        let lam = lv[i].lambda.as_ref().expect("upper");
                        let fd_lam = (lp[i].lambda.as_ref().expect("upper") - lm[i].lambda.as_ref().expect("upper")) / (2.0 * eps);
                        let zi = lv[i].zt.as_ref().expect("upper");
                        let mu_ii = zi.transpose() * &c * zi - lam * &lv[i].jbar_dot * zi;
                        // Λ_i grows as 1/c_i near a singularity of the level, and the
                        // difference quotient's error with it: seed 5418903298728256535
                        // of the wide shape (level 2, κ = 2.2e5) is off by 1.8e-6, the
                        // other drawn seeds by at most 7e-8 (κ ≤ 1e4). A wrong
                        // formula is off by O(1).
                        let tol = 1e-6 * (level_cond(&lv[i], &minv) / 1e4).max(1.0);
                        let err = rel(&fd_lam, &(&mu_ii + mu_ii.transpose()));
                        prop_assert!(err < tol, "Λ̇_{}: {:e} (tolerance {:e})", i + 1, err, tol);
                        for j in 0..r - 1 {
                            if i == j { continue; }
                            let zj = lv[j].zt.as_ref().expect("upper");
                            let lj = lv[j].lambda.as_ref().expect("upper");
                            let mu_ij = zi.transpose() * &c * zj - lam * &lv[i].jbar_dot * zj;
                            let mu_ji = zj.transpose() * &c * zi - lj * &lv[j].jbar_dot * zi;
                            prop_assert!(rel(&mu_ij, &(-mu_ji.transpose())) < 1e-8, "μ_ij = −μ_jiᵀ");
                        }
                    }
                }

                /// f32 agrees with f64 within c·ε_f32·κ, κ the condition numbers of M and of
                /// the level matrices J̄_i M⁻¹ J̄_iᵀ.
                #[test]
                fn f32_matches_f64(seed in any::<u64>()) {
                    let s = Synth::new(seed, $shape::N, $shape::DIMS);
                    let (q, qd) = random_state(seed, $shape::N);
                    let (l64, t64) = $shape::run::<f64>(&s, &q, &qd, false).expect("regular");
                    let mass = s.mass(&q);
                    let ev = mass.clone().symmetric_eigenvalues();
                    let minv = inv(&mass);
                    // Levels above the last, and the last one where it is square.
                    let square = $shape::DIMS.iter().sum::<usize>() == $shape::N;
                    let upto = if square { l64.len() } else { l64.len() - 1 };
                    let kappa_levels = l64[..upto].iter().map(|l| level_cond(l, &minv)).fold(1.0, f64::max);
                    let tol = 32.0 * f64::from(f32::EPSILON) * (ev.max() / ev.min()) * kappa_levels;
                    prop_assume!(tol < 0.1);
                    let (l32, t32) = $shape::run::<f32>(&s, &q, &qd, false).expect("regular in f32 as well");
                    for (a, b) in l64.iter().zip(l32.iter()) {
                        prop_assert!(rel(&a.jbar, &b.jbar) < tol, "J̄");
                        prop_assert!(rel(&a.p, &b.p) < tol, "P");
                        prop_assert!(rel(&a.jbar_dot, &b.jbar_dot) < tol, "J̄̇");
                        if let (Some(x), Some(y)) = (&a.lambda, &b.lambda) {
                            prop_assert!(rel(x, y) < tol, "Λ");
                        }
                        prop_assert!((a.kinetic - b.kinetic).abs() < tol * (1.0 + a.kinetic));
                    }
                    prop_assert!(relv(&t64, &t32) < tol, "τ_μ");
                    // ... and the f32 results satisfy the facts to a small multiple of it:
                    // a fact combines several f32 results (each within `tol` of f64), so
                    // their errors add. The explicit-basis identity Z_rᵀ J̄_r = P_r is left
                    // to the f64 test: rebuilding a basis from the f32 P_r amplifies its
                    // rounding by the conditioning of Z_rᵀ M Z_r (drawn Justin cases: P_r
                    // within tol of f64, the identity off by 2–5 tol).
                    check_facts(&s, &q, &qd, &l32, $shape::DIMS, 4.0 * tol, false);
                }
            }
        }
    };
}

shape_tests!(planar_shape, Planar);
shape_tests!(justin_shape, Justin);
shape_tests!(wide_shape, Wide);

/// A level that repeats a row of a higher level is singular: typed error naming it.
#[test]
fn rank_deficient_level_is_an_error() {
    let mut levels = (
        Level::<f64, 6, 2>::default(),
        Level::<f64, 6, 1>::default(),
        Level::<f64, 6, 4>::default(),
    );
    let mut rng = Rng::new(3);
    levels.0.task.j = SMatrix::from_fn(|_, _| rng.sym(1.0));
    levels.1.task.j = levels.0.task.j.fixed_rows::<1>(1).into_owned() * 2.0;
    levels.2.task.j = SMatrix::from_fn(|_, _| rng.sym(1.0));
    let dynamics = Dynamics::<f64, 6>::default();
    let err = Hierarchy::new().decompose(&mut levels, &dynamics, &SVector::zeros());
    assert_eq!(err, Err(Error::SingularLevel { level: 2 }));
}

/// The last level may be rank deficient (even zero): no inverse is needed there.
#[test]
fn rank_deficient_last_level_is_fine() {
    let mut levels = (Level::<f64, 6, 5>::default(), Level::<f64, 6, 1>::default());
    let mut rng = Rng::new(4);
    levels.0.task.j = SMatrix::from_fn(|_, _| rng.sym(1.0));
    let dynamics = Dynamics::<f64, 6>::default();
    let qd = SVector::from_fn(|_, _| rng.sym(1.0));
    let mut h = Hierarchy::new();
    assert!(h.decompose(&mut levels, &dynamics, &qd).is_ok());
    assert!(h.tau_mu().iter().all(|v| v.is_finite()));
    assert_eq!(levels.1.kappa()[0], 0.0);
}

#[test]
fn non_spd_mass_matrix_is_an_error() {
    let mut levels = (Level::<f64, 3, 1>::default(), Level::<f64, 3, 3>::default());
    levels.0.task.j = SMatrix::from_row_slice(&[1.0, 0.5, 0.2]);
    levels.1.task.j = SMatrix::identity();
    let mut d = Dynamics::<f64, 3> {
        mass: SMatrix::from_diagonal(&SVector::from([1.0, -2.0, 1.0])),
        ..Default::default()
    };
    let mut h = Hierarchy::new();
    assert_eq!(
        h.decompose(&mut levels, &d, &SVector::zeros()),
        Err(Error::MassMatrixNotPositiveDefinite)
    );
    // A non-symmetric matrix is rejected as well (Cholesky would read one triangle only).
    d.mass = SMatrix::identity();
    d.mass[(0, 2)] = 0.3;
    assert_eq!(
        h.decompose(&mut levels, &d, &SVector::zeros()),
        Err(Error::MassMatrixNotPositiveDefinite)
    );
}

#[test]
fn non_finite_inputs_are_errors() {
    let mut levels = (Level::<f64, 3, 1>::default(), Level::<f64, 3, 3>::default());
    levels.0.task.j = SMatrix::from_row_slice(&[1.0, 0.5, 0.2]);
    levels.1.task.j = SMatrix::identity();
    let d = Dynamics::<f64, 3>::default();
    let mut h = Hierarchy::new();
    let nan_qd = SVector::from([0.0, f64::NAN, 0.0]);
    assert_eq!(
        h.decompose(&mut levels, &d, &nan_qd),
        Err(Error::NonFinite(Quantity::Velocity))
    );
    let mut dn = d.clone();
    dn.mass[(1, 1)] = f64::INFINITY;
    assert_eq!(
        h.decompose(&mut levels, &dn, &SVector::zeros()),
        Err(Error::NonFinite(Quantity::MassMatrix))
    );
    let mut dn = d.clone();
    dn.coriolis[(1, 0)] = f64::NAN;
    assert_eq!(
        h.decompose(&mut levels, &dn, &SVector::zeros()),
        Err(Error::NonFinite(Quantity::Coriolis))
    );
    levels.1.task.jdot[(2, 2)] = f64::NAN;
    assert_eq!(
        h.decompose(&mut levels, &d, &SVector::zeros()),
        Err(Error::NonFinite(Quantity::Jacobian))
    );
}

#[test]
fn too_few_task_dimensions_are_an_error() {
    let mut levels = (Level::<f64, 4, 1>::default(), Level::<f64, 4, 2>::default());
    let d = Dynamics::<f64, 4>::default();
    assert_eq!(
        Hierarchy::new().decompose(&mut levels, &d, &SVector::zeros()),
        Err(Error::Underdetermined {
            task_dims: 3,
            joints: 4
        })
    );
}
