//! Unit tests of the linear algebra.

use super::*;
use nalgebra::SVector;
use proptest::prelude::*;

fn random_sym<const M: usize>(seed: &[f64]) -> SMatrix<f64, M, M> {
    let b = SMatrix::<f64, M, M>::from_fn(|i, j| {
        seed[(i * M + j) % seed.len()] + (i as f64) * 0.1 - (j as f64) * 0.03
    });
    b + b.transpose()
}

proptest! {
    /// A V = V diag(λ), Vᵀ V = I for random symmetric matrices (the decomposition is exact),
    /// and the values alone agree with nalgebra's own solver.
    #[test]
    fn eigen_decomposes(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17)) {
        fn check<const M: usize>(seed: &[f64]) {
            let a = random_sym::<M>(seed);
            let (l, v) = symmetric_eigen(&a).expect("converges");
            let scale = a.norm().max(1.0);
            assert!((a * v - v * SMatrix::from_diagonal(&l)).norm() < 1e-12 * scale);
            assert!((v.transpose() * v - SMatrix::<f64, M, M>::identity()).norm() < 1e-12);
            let mut ours: std::vec::Vec<f64> = symmetric_eigenvalues(&a).expect("converges").iter().copied().collect();
            let dynamic = nalgebra::DMatrix::from_fn(M, M, |r, c| a[(r, c)]);
            let mut theirs: std::vec::Vec<f64> = dynamic.symmetric_eigenvalues().iter().copied().collect();
            ours.sort_by(f64::total_cmp);
            theirs.sort_by(f64::total_cmp);
            for (x, y) in ours.iter().zip(theirs.iter()) {
                assert!((x - y).abs() < 1e-12 * scale, "{x} vs {y}");
            }
        }
        check::<1>(&seed);
        check::<2>(&seed);
        check::<3>(&seed);
        check::<12>(&seed);
        check::<17>(&seed);
    }
}

fn random_spd<const M: usize>(seed: &[f64]) -> SMatrix<f64, M, M> {
    let b = SMatrix::<f64, M, M>::from_fn(|i, j| seed[(i * M + j) % seed.len()]);
    b * b.transpose() + SMatrix::identity() * 0.1
}

proptest! {
    /// L Lᵀ = A with L lower triangular and a positive diagonal, equal to
    /// nalgebra's factor; the solves invert A (and L) to rounding.
    #[test]
    fn cholesky_factors_and_solves(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17)) {
        fn check<const M: usize>(seed: &[f64]) {
            let a = random_spd::<M>(seed);
            let c = Cholesky::new(&a).expect("SPD");
            let l = c.l();
            assert!(l.upper_triangle() == SMatrix::from_diagonal(&l.diagonal()));
            assert!(l.diagonal().iter().all(|d| *d > 0.0));
            assert!((l * l.transpose() - a).norm() < 1e-12 * a.norm());
            let theirs = nalgebra::Cholesky::new(a).expect("SPD").unpack();
            assert!((l - theirs).norm() < 1e-10 * theirs.norm());
            let b = SMatrix::<f64, M, 3>::from_fn(|i, j| seed[(7 * i + j) % seed.len()]);
            let kappa = a.norm() * c.inverse().norm();
            assert!((a * c.solve(&b) - b).norm() < 1e-13 * kappa * b.norm().max(1.0));
            assert!((c.solve_tr(&b.transpose()) - c.solve(&b)).norm() == 0.0);
            let mut y = b;
            c.solve_lower_mut(&mut y);
            assert!((l * y - b).norm() < 1e-13 * kappa * b.norm().max(1.0));
            assert!((a * c.inverse() - SMatrix::<f64, M, M>::identity()).norm() < 1e-13 * kappa);
        }
        check::<1>(&seed);
        check::<3>(&seed);
        check::<12>(&seed);
        check::<17>(&seed);
    }
}

/// Only the lower triangle is read; indefinite, singular and non-finite
/// matrices are refused.
#[test]
fn cholesky_refuses_what_is_not_spd() {
    let mut a = SMatrix::<f64, 3, 3>::new(4.0, 2.0, 0.0, 2.0, 3.0, 1.0, 0.0, 1.0, 2.0);
    let c = Cholesky::new(&a).expect("SPD");
    a[(0, 2)] = 99.0; // upper triangle: ignored
    assert_eq!(Cholesky::new(&a), Some(c));
    let indefinite = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
    assert!(Cholesky::new(&indefinite).is_none());
    let singular = SMatrix::<f64, 2, 2>::new(1.0, 1.0, 1.0, 1.0);
    assert!(Cholesky::new(&singular).is_none());
    let mut nan = SMatrix::<f64, 2, 2>::identity();
    nan[(1, 0)] = f64::NAN;
    assert!(Cholesky::new(&nan).is_none());
    nan[(1, 0)] = 0.0;
    nan[(1, 1)] = f64::INFINITY;
    assert!(Cholesky::new(&nan).is_none());
}

proptest! {
    /// For A = B Bᵀ of rank r (B is N × r), the pivoted factor has r
    /// columns and reproduces A to rounding; asked for fewer columns it
    /// stops there.
    #[test]
    fn psd_factor_reproduces_low_rank(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 3), r in 1usize..4) {
        let b = SMatrix::<f64, 17, 3>::from_fn(|i, j| if j < r { seed[i * 3 + j] } else { 0.0 });
        let a = b * b.transpose();
        let (f, used) = psd_factor(&a, 17).expect("PSD");
        prop_assert_eq!(used, r);
        prop_assert!((f * f.transpose() - a).norm() < 1e-12 * a.norm());
        prop_assert!(f.columns(r, 17 - r).iter().all(|v| *v == 0.0));
        let (f1, used1) = psd_factor(&a, 1).expect("PSD");
        prop_assert_eq!(used1, 1);
        prop_assert!(f1.columns(1, 16).iter().all(|v| *v == 0.0));
        // Full rank: a pivoted Cholesky factor.
        let spd = random_spd::<5>(&seed);
        let (g, k) = psd_factor(&spd, 5).expect("SPD");
        prop_assert_eq!(k, 5);
        prop_assert!((g * g.transpose() - spd).norm() < 1e-12 * spd.norm());
    }
}

/// The textbook right-looking pivoted Cholesky (the whole Schur complement
/// updated at every step), the reference of the left-looking
/// [`psd_factor`]: the same operations on every entry, in the same order.
fn psd_factor_right_looking<const N: usize>(
    a: &SMatrix<f64, N, N>,
    rank: usize,
) -> (SMatrix<f64, N, N>, usize) {
    let tol = N as f64 * f64::EPSILON * a.trace().abs();
    let mut w = *a;
    let mut f = SMatrix::<f64, N, N>::zeros();
    let mut used = 0;
    for j in 0..rank.min(N) {
        let mut p = 0;
        for i in 1..N {
            if w[(i, i)] > w[(p, p)] {
                p = i;
            }
        }
        if w[(p, p)] <= tol {
            break;
        }
        let inv = 1.0 / w[(p, p)].sqrt();
        for r in 0..N {
            f[(r, j)] = w[(r, p)] * inv;
        }
        for c in 0..N {
            for r in 0..N {
                w[(r, c)] -= f[(c, j)] * f[(r, j)];
            }
        }
        used += 1;
    }
    (f, used)
}

proptest! {
    /// The left-looking factor (pivot columns only) is the right-looking
    /// one bit for bit, for every rank asked, on matrices of rank 1–17.
    #[test]
    fn psd_factor_is_the_right_looking_factor(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17), r in 1usize..18, asked in 1usize..18) {
        let b = SMatrix::<f64, 17, 17>::from_fn(|i, j| if j < r { seed[i * 17 + j] } else { 0.0 });
        let a = b * b.transpose();
        let (f, used) = psd_factor(&a, asked).expect("PSD");
        let (g, k) = psd_factor_right_looking(&a, asked);
        prop_assert_eq!(used, k);
        for (x, y) in f.iter().zip(g.iter()) {
            prop_assert_eq!(x.to_bits(), y.to_bits());
        }
    }
}

#[test]
fn psd_factor_refuses_indefinite_and_non_finite() {
    let mut a = SMatrix::<f64, 2, 2>::new(1.0, 0.0, 0.0, -1.0);
    assert!(psd_factor(&a, 2).is_none());
    a[(1, 1)] = f64::NAN;
    assert!(psd_factor(&a, 2).is_none());
    let zero = SMatrix::<f64, 3, 3>::zeros();
    assert_eq!(psd_factor(&zero, 3), Some((zero, 0)));
}

proptest! {
    /// Laguerre's smallest eigenvalue agrees with nalgebra's solver
    /// to a few ε of the matrix norm, also for indefinite and
    /// nearly singular matrices.
    #[test]
    fn min_eigenvalue_by_laguerre(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17), shift in -1.0f64..1.0) {
        fn check<const M: usize>(seed: &[f64], shift: f64) {
            let b = random_sym::<M>(seed);
            let theirs0 = nalgebra::DMatrix::from_fn(M, M, |r, c| b[(r, c)]).symmetric_eigenvalues().min();
            // Shift so that the smallest eigenvalue is `shift` · 1e-6 (nearly singular) or exactly as drawn.
            for a in [b, b - SMatrix::<f64, M, M>::identity() * (theirs0 - shift * 1e-6)] {
                let ev = nalgebra::DMatrix::from_fn(M, M, |r, c| a[(r, c)]).symmetric_eigenvalues();
                // Both solvers err by a few ε of ‖A‖ (not of the
                // spectrum's width: a shifted matrix keeps its width
                // but not its norm).
                let norm = ev.max().abs().max(ev.min().abs());
                let ours = min_eigenvalue(&a).expect("finite");
                assert!((ours - ev.min()).abs() <= 8.0 * f64::EPSILON * norm.max(1.0) * M as f64,
                    "{ours} vs {}", ev.min());
            }
        }
        check::<2>(&seed, shift);
        check::<3>(&seed, shift);
        check::<12>(&seed, shift);
        check::<17>(&seed, shift);
    }

    /// The same in `f32` (the firmware's scalar, where the singularity test
    /// runs on this value): within a few `ε_f32` of the norm of the `f64`
    /// answer, and never above it by more than that (a lower bound up to
    /// rounding).
    #[test]
    fn min_eigenvalue_in_f32(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17), shift in -1.0f64..1.0) {
        fn check<const M: usize>(seed: &[f64], shift: f64) {
            let b = random_sym::<M>(seed);
            let lo = min_eigenvalue(&b).expect("finite");
            for a in [b, b - SMatrix::<f64, M, M>::identity() * (lo - shift * 1e-3)] {
                let exact = min_eigenvalue(&a).expect("finite");
                let norm = a.norm();
                let ours = f64::from(min_eigenvalue(&a.cast::<f32>()).expect("finite"));
                let tol = 8.0 * f64::from(f32::EPSILON) * norm.max(1.0) * M as f64;
                assert!((ours - exact).abs() <= tol, "M = {M}: {ours} vs {exact} (tol {tol:e})");
            }
        }
        check::<3>(&seed, shift);
        check::<12>(&seed, shift);
        check::<17>(&seed, shift);
    }
}

/// The four-sum check agrees with the single sum for every length and
/// every position of a NaN or infinity.
#[test]
fn all_finite_slice_finds_every_non_finite_value() {
    for len in 0..11 {
        let ok: std::vec::Vec<f64> = (0..len).map(|i| i as f64 - 3.5).collect();
        assert!(all_finite_slice(&ok) && all_finite(&ok));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in 0..len {
                let mut v = ok.clone();
                v[at] = bad;
                assert!(!all_finite_slice(&v) && !all_finite(&v), "{len} {at} {bad}");
            }
        }
    }
}

/// Laguerre's method converges only linearly to a multiple eigenvalue: a
/// double and a triple smallest eigenvalue, and a pair split by 1e-9, are
/// still found to a few ε within the step cap (a rotated diagonal, so the
/// tridiagonal form is not already diagonal).
#[test]
fn min_eigenvalue_of_multiple_and_clustered_eigenvalues() {
    let angles: [f64; 6] = [0.3, -0.7, 1.1, 0.4, -0.2, 0.9];
    let mut q = SMatrix::<f64, 5, 5>::identity();
    for (k, t) in angles.iter().enumerate() {
        let (i, j) = (k % 5, (k + 2) % 5);
        let mut g = SMatrix::<f64, 5, 5>::identity();
        g[(i, i)] = t.cos();
        g[(j, j)] = t.cos();
        g[(i, j)] = -t.sin();
        g[(j, i)] = t.sin();
        q *= g;
    }
    for spectrum in [
        [0.5, 0.5, 2.0, 3.0, 7.0],
        [-1.0, -1.0, -1.0, 4.0, 6.0],
        [1e-3, 1e-3 + 1e-9, 1.0, 2.0, 3.0],
        [2.0, 2.0, 2.0, 2.0, 2.0],
    ] {
        let a = q * SMatrix::from_diagonal(&SVector::from(spectrum)) * q.transpose();
        let ours = min_eigenvalue(&a).expect("finite");
        assert!(
            (ours - spectrum[0]).abs() <= 40.0 * f64::EPSILON * 7.0,
            "{spectrum:?}: {ours}"
        );
    }
}

/// The cluster steps of `min_eigenvalue`: a double, a triple and a tight
/// pair of smallest eigenvalues of a 12 × 12 matrix (the spectrum of the
/// Justin-like level 1 in its symmetric posture, rounded: its two hands'
/// smallest mobilities 0.12010 and 0.12083) are found to a few `ε ‖A‖`
/// within 10 evaluations of the pivots; plain Laguerre steps
/// approach a double root linearly (by ≈ 0.3 per step) and took 17–32.
#[test]
fn min_eigenvalue_takes_few_steps_on_clusters() {
    let mut state = 12345u64;
    let seed = SMatrix::<f64, 12, 12>::from_fn(|_, _| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    });
    let q = seed.qr().q();
    let rest = [0.26, 0.27, 0.28, 25.0, 25.0, 53.0, 53.2, 500.0, 500.0];
    for (low, most) in [
        ([0.12, 0.12, 0.25], 10),
        ([0.12, 0.1207, 0.25], 8),
        ([0.12, 0.12, 0.12], 10),
        ([1e-9, 1e-9, 0.12], 6),
        ([0.12, 0.2, 0.25], 8),
    ] {
        let spectrum: std::vec::Vec<f64> = low.iter().chain(rest.iter()).copied().collect();
        let a = q * SMatrix::from_diagonal(&SVector::<f64, 12>::from_vec(spectrum)) * q.transpose();
        let (d, e, _) = super::eigen::tridiagonalize(&a, false);
        let (ours, steps) = super::eigen::laguerre_min(d.as_slice(), e.as_slice()).expect("finite");
        let tol = 4.0 * f64::EPSILON * 500.0;
        assert!((ours - low[0]).abs() <= tol, "{low:?}: {ours}");
        assert!(steps <= most, "{low:?}: {steps} steps");
        assert_eq!(min_eigenvalue(&a), Some(ours));
    }
}

#[test]
fn rejects_non_finite() {
    let mut a = SMatrix::<f64, 3, 3>::identity();
    a[(0, 1)] = f64::NAN;
    assert!(symmetric_eigen(&a).is_none());
    assert!(min_eigenvalue(&a).is_none());
    let diag = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([3.0, -1.0, 2.0]));
    let min = min_eigenvalue(&diag).expect("finite");
    assert!((min + 1.0).abs() <= 4.0 * 4.0 * f64::EPSILON, "{min}");
}

/// The one symmetry test: rounding-level asymmetry (below 64ε of the
/// largest entry) passes, anything above fails, and so does a NaN off
/// the diagonal; `is_spd` also refuses non-finite and indefinite matrices.
#[test]
fn symmetry_and_spd_checks() {
    let a = SMatrix::<f64, 3, 3>::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
    assert!(is_symmetric(&a) && is_spd(&a));
    let mut b = a;
    b[(0, 1)] += 32.0 * f64::EPSILON * 4.0;
    assert!(is_symmetric(&b) && is_spd(&b));
    b[(0, 1)] = 1.0 + 128.0 * f64::EPSILON * 4.0;
    assert!(!is_symmetric(&b) && !is_spd(&b));
    let mut n = a;
    n[(2, 0)] = f64::NAN;
    assert!(!is_symmetric(&n) && !is_spd(&n));
    let mut d = a;
    d[(1, 1)] = f64::INFINITY;
    assert!(!is_spd(&d));
    let indefinite = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
    assert!(is_symmetric(&indefinite) && !is_spd(&indefinite));
}

#[test]
fn psd_factor_of_rank_zero_is_the_zero_factor() {
    // Property: asked for no direction, the factor is zero even for a
    // matrix that reads indefinite (the rounding-level remaining inertia
    // of a last level the levels above leave nothing: a modal design there
    // must give no damping, not fail); a non-finite matrix is still refused.
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    a[(0, 0)] = -1e-17;
    a[(1, 1)] = 3e-18;
    assert!(psd_factor(&a, 1).is_none(), "reads indefinite");
    let (f, r) = psd_factor(&a, 0).expect("rank 0");
    assert_eq!(r, 0);
    assert_eq!(f, SMatrix::<f64, 6, 6>::zeros());
    a[(2, 2)] = f64::NAN;
    assert!(psd_factor(&a, 0).is_none());
}
