//! Small dense linear algebra that nalgebra offers only with typenum bounds.
//!
//! nalgebra's `SymmetricEigen` needs `Const<M>: ToTypenum`-style bounds that
//! cannot be stated for a generic const `M` on stable Rust, so the symmetric
//! eigen-decomposition used by the damping designs and the conditioning
//! diagnostic lives here: Householder reduction to tridiagonal form followed
//! by the implicit QL method with Wilkinson-type shifts, with a fixed cap of
//! [`QL_MAX_ITERATIONS`] iterations per eigenvalue, so the work per call is
//! bounded (`O(M³)`, about `(4/3)M³` flops for the values alone).

use nalgebra::{SMatrix, SVector};

use crate::Real;

/// Maximal number of implicit QL iterations per eigenvalue (typically 1–3
/// are needed; 30 is the classical safe cap).
pub const QL_MAX_ITERATIONS: usize = 30;

/// Reduces symmetric `a` (upper triangle read) to tridiagonal form
/// `Qᵀ A Q = T`, returning the diagonal `d`, the sub-diagonal `e`
/// (`e[k]` couples `k` and `k+1`, `e[M−1] = 0`), and `Q` if `vectors`.
fn tridiagonalize<T: Real, const M: usize>(
    a: &SMatrix<T, M, M>,
    vectors: bool,
) -> (SVector<T, M>, SVector<T, M>, SMatrix<T, M, M>) {
    let mut a = *a;
    for p in 0..M {
        for q in (p + 1)..M {
            a[(q, p)] = a[(p, q)];
        }
    }
    let mut qm = SMatrix::<T, M, M>::identity();
    let two = T::one() + T::one();
    let mut v = SVector::<T, M>::zeros();
    let mut w = SVector::<T, M>::zeros();
    for k in 0..M.saturating_sub(2) {
        // Householder vector v (entries k+1..M) with H x = α e_{k+1}.
        let mut norm2 = T::zero();
        for i in (k + 1)..M {
            norm2 += a[(i, k)] * a[(i, k)];
        }
        let norm = norm2.sqrt();
        if norm == T::zero() {
            continue;
        }
        let x0 = a[(k + 1, k)];
        let alpha = if x0 >= T::zero() { -norm } else { norm };
        v.fill(T::zero());
        for i in (k + 1)..M {
            v[i] = a[(i, k)];
        }
        v[k + 1] = x0 - alpha;
        let vnorm = v.norm();
        if vnorm == T::zero() {
            continue;
        }
        v /= vnorm;
        // S ← H S H on the trailing block: S − 2 v wᵀ − 2 w vᵀ with
        // p = S v, w = p − (vᵀ p) v. Column-major loops (contiguous columns;
        // S is symmetric, so column j is also row j).
        w.fill(T::zero());
        for j in (k + 1)..M {
            let vj = v[j];
            for i in (k + 1)..M {
                w[i] += a[(i, j)] * vj;
            }
        }
        let kk = v.dot(&w);
        for i in (k + 1)..M {
            w[i] -= kk * v[i];
        }
        for j in (k + 1)..M {
            let (vj, wj) = (two * v[j], two * w[j]);
            for i in (k + 1)..M {
                a[(i, j)] -= v[i] * wj + w[i] * vj;
            }
        }
        a[(k + 1, k)] = alpha;
        a[(k, k + 1)] = alpha;
        for i in (k + 2)..M {
            a[(i, k)] = T::zero();
            a[(k, i)] = T::zero();
        }
        if vectors {
            // Q ← Q H = Q − 2 (Q v) vᵀ, column by column.
            let mut qv = SVector::<T, M>::zeros();
            for j in (k + 1)..M {
                let vj = v[j];
                for i in 0..M {
                    qv[i] += qm[(i, j)] * vj;
                }
            }
            for j in (k + 1)..M {
                let vj = two * v[j];
                for i in 0..M {
                    qm[(i, j)] -= qv[i] * vj;
                }
            }
        }
    }
    let d = SVector::<T, M>::from_fn(|i, _| a[(i, i)]);
    let e = SVector::<T, M>::from_fn(|i, _| if i + 1 < M { a[(i + 1, i)] } else { T::zero() });
    (d, e, qm)
}

/// Implicit QL on the tridiagonal `(d, e)`, accumulating rotations into `z`
/// if given. Returns `false` if an eigenvalue did not converge.
///
/// Rotation lengths use `√(f² + g²)` rather than a scaled `hypot`: entries
/// beyond `√T::MAX` would overflow to ∞ and end as a non-finite result that
/// the callers reject, never as a wrong finite one.
fn tridiagonal_ql<T: Real, const M: usize>(
    d: &mut SVector<T, M>,
    e: &mut SVector<T, M>,
    mut z: Option<&mut SMatrix<T, M, M>>,
) -> bool {
    let eps = T::default_epsilon();
    let two = T::one() + T::one();
    for l in 0..M {
        let mut iter = 0;
        loop {
            let mut m = l;
            while m + 1 < M {
                let dd = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= eps * dd {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            if iter == QL_MAX_ITERATIONS {
                return false;
            }
            iter += 1;
            let mut g = (d[l + 1] - d[l]) / (two * e[l]);
            let mut r = (g * g + T::one()).sqrt();
            let signed_r = if g >= T::zero() { r } else { -r };
            g = d[m] - d[l] + e[l] / (g + signed_r);
            let (mut s, mut c, mut p) = (T::one(), T::one(), T::zero());
            let mut underflow = false;
            let mut i = m;
            while i > l {
                i -= 1;
                let f = s * e[i];
                let b = c * e[i];
                r = (f * f + g * g).sqrt();
                e[i + 1] = r;
                if r == T::zero() {
                    d[i + 1] -= p;
                    e[m] = T::zero();
                    underflow = true;
                    break;
                }
                s = f / r;
                c = g / r;
                g = d[i + 1] - p;
                r = (d[i] - g) * s + two * c * b;
                p = s * r;
                d[i + 1] = g + p;
                g = c * r - b;
                if let Some(z) = z.as_deref_mut() {
                    // Columns i and i+1 of the column-major storage.
                    let (left, right) = z.as_mut_slice().split_at_mut((i + 1) * M);
                    let zi = left.get_mut(i * M..).unwrap_or_default();
                    let zi1 = right.get_mut(..M).unwrap_or_default();
                    for (zk, zk1) in zi.iter_mut().zip(zi1.iter_mut()) {
                        let (a, b) = (*zk, *zk1);
                        *zk1 = s * a + c * b;
                        *zk = c * a - s * b;
                    }
                }
            }
            if underflow {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = T::zero();
        }
    }
    true
}

fn finite<T: Real, const R: usize, const C: usize>(a: &SMatrix<T, R, C>) -> bool {
    a.as_slice().iter().all(|v| v.is_finite())
}

/// Eigen-decomposition `A = V diag(λ) Vᵀ` of a symmetric matrix (only the
/// upper triangle of `a` is read); `V` is orthogonal.
///
/// Returns `None` if `a` is not finite or an eigenvalue did not converge
/// within [`QL_MAX_ITERATIONS`] iterations.
pub fn symmetric_eigen<T: Real, const M: usize>(
    a: &SMatrix<T, M, M>,
) -> Option<(SVector<T, M>, SMatrix<T, M, M>)> {
    if !finite(a) {
        return None;
    }
    let (mut d, mut e, mut q) = tridiagonalize(a, true);
    let ok = tridiagonal_ql(&mut d, &mut e, Some(&mut q)) && finite(&d) && finite(&q);
    ok.then_some((d, q))
}

/// Eigenvalues of a symmetric matrix (unordered; see [`symmetric_eigen`]).
pub fn symmetric_eigenvalues<T: Real, const M: usize>(
    a: &SMatrix<T, M, M>,
) -> Option<SVector<T, M>> {
    if !finite(a) {
        return None;
    }
    let (mut d, mut e, _) = tridiagonalize(a, false);
    let ok = tridiagonal_ql(&mut d, &mut e, None) && finite(&d);
    ok.then_some(d)
}

/// Smallest eigenvalue of a symmetric matrix.
pub fn min_eigenvalue<T: Real, const M: usize>(a: &SMatrix<T, M, M>) -> Option<T> {
    if M == 1 {
        return a.get((0, 0)).copied().filter(|v| v.is_finite());
    }
    symmetric_eigenvalues(a)?
        .iter()
        .copied()
        .reduce(|x, y| x.min(y))
}

#[cfg(test)]
mod tests {
    use super::*;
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

    #[test]
    fn rejects_non_finite() {
        let mut a = SMatrix::<f64, 3, 3>::identity();
        a[(0, 1)] = f64::NAN;
        assert!(symmetric_eigen(&a).is_none());
        assert_eq!(
            min_eigenvalue(&SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([
                3.0, -1.0, 2.0
            ]))),
            Some(-1.0)
        );
    }
}
