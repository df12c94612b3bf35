//! Small dense linear algebra that nalgebra offers only with typenum bounds.
//!
//! nalgebra's `SymmetricEigen` needs `Const<M>: ToTypenum`-style bounds that
//! cannot be stated for a generic const `M` on stable Rust, so the symmetric
//! eigen-decomposition used by the damping designs and the conditioning
//! diagnostic lives here: the cyclic Jacobi method with a fixed sweep cap, so
//! the work per call is bounded (`JACOBI_MAX_SWEEPS · M(M−1)/2` rotations).

use nalgebra::{SMatrix, SVector};

use crate::Real;

/// Maximal number of Jacobi sweeps. Cyclic Jacobi converges quadratically;
/// 12 sweeps reach machine precision for every matrix size used here.
pub const JACOBI_MAX_SWEEPS: usize = 12;

/// Eigen-decomposition `A = V diag(λ) Vᵀ` of a symmetric matrix by cyclic
/// Jacobi rotations (only the upper triangle of `a` is read).
///
/// Returns `None` if `a` is not finite or the off-diagonal mass did not fall
/// below `ε²‖A‖²_F` within [`JACOBI_MAX_SWEEPS`] sweeps.
pub fn symmetric_eigen<T: Real, const M: usize>(
    a: &SMatrix<T, M, M>,
) -> Option<(SVector<T, M>, SMatrix<T, M, M>)> {
    let mut a = *a;
    // Work on the symmetrised matrix so that the lower triangle is ignored.
    for p in 0..M {
        for q in (p + 1)..M {
            a[(q, p)] = a[(p, q)];
        }
    }
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut v = SMatrix::<T, M, M>::identity();
    let total: T = a.iter().fold(T::zero(), |s, x| s + *x * *x);
    let tol = T::default_epsilon() * T::default_epsilon() * total;
    let two = T::one() + T::one();
    for _ in 0..JACOBI_MAX_SWEEPS {
        let mut off = T::zero();
        for p in 0..M {
            for q in (p + 1)..M {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        if off <= tol {
            let vals = SVector::<T, M>::from_fn(|i, _| a[(i, i)]);
            return Some((vals, v));
        }
        for p in 0..M {
            for q in (p + 1)..M {
                let apq = a[(p, q)];
                if apq == T::zero() {
                    continue;
                }
                // Rotation angle that annihilates a_pq (Golub & Van Loan, Alg. 8.4.1).
                let theta = (a[(q, q)] - a[(p, p)]) / (two * apq);
                let sign = if theta >= T::zero() {
                    T::one()
                } else {
                    -T::one()
                };
                let t = sign / (theta.abs() + (theta * theta + T::one()).sqrt());
                let c = T::one() / (t * t + T::one()).sqrt();
                let s = t * c;
                for k in 0..M {
                    let akp = a[(k, p)];
                    let akq = a[(k, q)];
                    a[(k, p)] = c * akp - s * akq;
                    a[(k, q)] = s * akp + c * akq;
                }
                for k in 0..M {
                    let apk = a[(p, k)];
                    let aqk = a[(q, k)];
                    a[(p, k)] = c * apk - s * aqk;
                    a[(q, k)] = s * apk + c * aqk;
                }
                for k in 0..M {
                    let vkp = v[(k, p)];
                    let vkq = v[(k, q)];
                    v[(k, p)] = c * vkp - s * vkq;
                    v[(k, q)] = s * vkp + c * vkq;
                }
            }
        }
    }
    None
}

/// Smallest eigenvalue of a symmetric matrix (see [`symmetric_eigen`]).
pub fn min_eigenvalue<T: Real, const M: usize>(a: &SMatrix<T, M, M>) -> Option<T> {
    if M == 1 {
        return a.get((0, 0)).copied();
    }
    let (vals, _) = symmetric_eigen(a)?;
    vals.iter().copied().reduce(|x, y| x.min(y))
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
        /// A V = V diag(λ), Vᵀ V = I for random symmetric matrices (the decomposition is exact).
        #[test]
        fn jacobi_decomposes(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17)) {
            fn check<const M: usize>(seed: &[f64]) {
                let a = random_sym::<M>(seed);
                let (l, v) = symmetric_eigen(&a).expect("converges");
                let scale = a.norm().max(1.0);
                assert!((a * v - v * SMatrix::from_diagonal(&l)).norm() < 1e-12 * scale);
                assert!((v.transpose() * v - SMatrix::<f64, M, M>::identity()).norm() < 1e-12);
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
