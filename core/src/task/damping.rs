//! Task damping `D_i`: constant, or the modal design by double diagonalization (SPEC §4).

use nalgebra::{Cholesky, SMatrix};

use super::spring::check_spd;
use crate::error::Field;
use crate::{Error, Real};

/// Damping of one task, in the units of force per task velocity
/// (N·s/m, N·m·s/rad, ...).
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum Damping<T: Real, const M: usize> {
    /// A constant symmetric positive definite `D`.
    Constant(SMatrix<T, M, M>),
    /// Damping ratio `ζ` in every modal direction of `Λ ẍ + D ẋ + K x`,
    /// recomputed from the level inertia `Λ` and stiffness `K` each cycle
    /// (see [`Damping::matrix`]).
    Modal {
        /// Damping ratio `ζ > 0` (dimensionless; 1 = critical).
        zeta: T,
    },
}

fn invalid_damping() -> Error {
    Error::InvalidParameter {
        level: 0,
        field: Field::Damping,
    }
}

impl<T: Real, const M: usize> Damping<T, M> {
    /// Constant damping `D` (symmetric positive definite, finite).
    ///
    /// Table I: level 1 `Damping::<f64, 2>::isotropic(8.0)` (N·s/m), levels
    /// 2–5 `Damping::<f64, 1>::isotropic(0.7 / 0.8 / 3.0 / 2.0)`.
    ///
    /// Errors: `Error::InvalidParameter { level: 0, field: Field::Damping }`.
    pub fn constant(d: SMatrix<T, M, M>) -> Result<Self, Error> {
        if !check_spd(&d) {
            return Err(invalid_damping());
        }
        Ok(Self::Constant(d))
    }

    /// Constant `D = d I`, `d > 0`.
    pub fn isotropic(d: T) -> Result<Self, Error> {
        Self::constant(SMatrix::identity() * d)
    }

    /// Modal damping with ratio `ζ > 0` (finite). Sect. V-B uses `ζ = 0.7` on
    /// all three levels.
    ///
    /// Errors: `Error::InvalidParameter { level: 0, field: Field::Damping }`.
    pub fn modal(zeta: T) -> Result<Self, Error> {
        if !(zeta.is_finite() && zeta > T::zero()) {
            return Err(invalid_damping());
        }
        Ok(Self::Modal { zeta })
    }

    /// The damping matrix `D` for level inertia `Λ` and stiffness `K`
    /// (both symmetric; only the lower triangle of `Λ` is read by the
    /// Cholesky factorisation).
    ///
    /// `Constant`: `D` itself (`Λ`, `K` unused). `Modal`: double
    /// diagonalization,
    ///
    /// ```text
    /// Λ = L Lᵀ (Cholesky),   L⁻¹ K L⁻ᵀ = U diag(k₀) Uᵀ (symmetric eigen),
    /// Q = Uᵀ Lᵀ:  Λ = Qᵀ Q,  K = Qᵀ diag(k₀) Q,
    /// D = 2 Qᵀ diag(ζ √k₀ⱼ) Q = 2 (L U) diag(ζ √k₀ⱼ) (L U)ᵀ,
    /// ```
    ///
    /// so in the modal coordinates `z = Q x` the loop `Λ ẍ + D ẋ + K x = 0`
    /// decouples into `z̈ⱼ + 2 ζ √k₀ⱼ żⱼ + k₀ⱼ zⱼ = 0`. Eigenvalues `k₀ⱼ` that
    /// come out slightly negative (positive semi-definite `K`) are clamped to 0.
    /// If `Λ` and `K` are both diagonal the result `Dⱼⱼ = 2ζ√(Λⱼⱼ Kⱼⱼ)` is
    /// taken directly (no factorisation).
    ///
    /// The eigen-decomposition is the cyclic Jacobi method of
    /// [`crate::linalg::symmetric_eigen`], capped at
    /// [`crate::linalg::JACOBI_MAX_SWEEPS`] sweeps (bounded work; it needs no
    /// extra trait bounds on `M`, unlike nalgebra's `SymmetricEigen` on const
    /// dimensions). Cost: one `M×M` Cholesky, two triangular solves, the
    /// Jacobi sweeps (dominant, `O(M³)` per sweep) and one `M×M` product.
    ///
    /// Errors: `Λ` not positive definite or non-finite inputs, or no
    /// convergence within the cap: `Error::DampingDesign { level: 0 }` (the
    /// controller fills in the level).
    pub fn matrix(
        &self,
        lambda: &SMatrix<T, M, M>,
        stiffness: &SMatrix<T, M, M>,
        out: &mut SMatrix<T, M, M>,
    ) -> Result<(), Error> {
        let zeta = match self {
            Damping::Constant(d) => {
                out.copy_from(d);
                return Ok(());
            }
            Damping::Modal { zeta } => *zeta,
        };
        let fail = Error::DampingDesign { level: 0 };
        if !lambda.iter().chain(stiffness.iter()).all(|v| v.is_finite()) {
            return Err(fail);
        }
        let two = nalgebra::convert::<f64, T>(2.0);
        if is_diagonal(lambda) && is_diagonal(stiffness) {
            out.fill(T::zero());
            for j in 0..M {
                let (l, k) = (lambda[(j, j)], stiffness[(j, j)]);
                if l <= T::zero() {
                    return Err(fail);
                }
                out[(j, j)] = two * zeta * (l * k.max(T::zero())).sqrt();
            }
            return Ok(());
        }
        let l = Cholesky::new(*lambda).ok_or(fail)?.unpack();
        // A = L⁻¹ K L⁻ᵀ: X = L⁻¹ K, then A = L⁻¹ Xᵀ (K symmetric).
        let mut x = *stiffness;
        if !l.solve_lower_triangular_mut(&mut x) {
            return Err(fail);
        }
        let mut a = x.transpose();
        if !l.solve_lower_triangular_mut(&mut a) {
            return Err(fail);
        }
        let a = (a + a.transpose()) * nalgebra::convert::<f64, T>(0.5);
        let (k0, u) = crate::linalg::symmetric_eigen(&a).ok_or(fail)?;
        let w = l * u;
        // D = 2 W diag(ζ √k₀) Wᵀ.
        let mut ws = w;
        for j in 0..M {
            let s = two * zeta * k0[j].max(T::zero()).sqrt();
            for i in 0..M {
                ws[(i, j)] *= s;
            }
        }
        out.gemm(T::one(), &ws, &w.transpose(), T::zero());
        let sym = (*out + out.transpose()) * nalgebra::convert::<f64, T>(0.5);
        out.copy_from(&sym);
        if !out.iter().all(|v| v.is_finite()) {
            return Err(fail);
        }
        Ok(())
    }
}

fn is_diagonal<T: Real, const M: usize>(a: &SMatrix<T, M, M>) -> bool {
    for j in 0..M {
        for i in 0..M {
            if i != j && a[(i, j)] != T::zero() {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::SVector;
    use proptest::prelude::*;

    fn spd<const M: usize>(a: &[f64], shift: f64) -> SMatrix<f64, M, M> {
        let a = SMatrix::<f64, M, M>::from_row_slice(a);
        a * a.transpose() + SMatrix::identity() * shift
    }

    /// Independent check of the modal property: with `Λ^{-½}` from a
    /// symmetric square root (not Cholesky) and `Λ^{-½} K Λ^{-½} = V diag(k) Vᵀ`,
    /// the modal basis `S = Λ^{-½} V` gives `Sᵀ Λ S = I`, `Sᵀ K S = diag(k)`;
    /// then `Sᵀ D S` must be `diag(2 ζ √k)`.
    fn check_modal<const M: usize>(lam: &SMatrix<f64, M, M>, k: &SMatrix<f64, M, M>, zeta: f64) {
        let d_design = Damping::modal(zeta).unwrap();
        let mut d = SMatrix::zeros();
        d_design.matrix(lam, k, &mut d).unwrap();
        let (el, vl) = crate::linalg::symmetric_eigen(lam).unwrap();
        let inv_sqrt = vl * SMatrix::from_diagonal(&el.map(|x| 1.0 / x.sqrt())) * vl.transpose();
        let (ek, vk) = crate::linalg::symmetric_eigen(&(inv_sqrt * k * inv_sqrt)).unwrap();
        let s = inv_sqrt * vk;
        let modal = s.transpose() * d * s;
        let scale = d.norm() * s.norm() * s.norm();
        for i in 0..M {
            for j in 0..M {
                let want = if i == j {
                    2.0 * zeta * ek[i].sqrt()
                } else {
                    0.0
                };
                assert!(
                    (modal[(i, j)] - want).abs() < 1e-9 * scale,
                    "mode ({i},{j}): {} vs {want}",
                    modal[(i, j)]
                );
            }
        }
        // D symmetric positive definite.
        assert!((d - d.transpose()).abs().max() < 1e-12 * d.norm());
        assert!(Cholesky::new(d).is_some());
    }

    #[test]
    fn scalar_formula() {
        let d = Damping::<f64, 1>::modal(0.7).unwrap();
        let mut out = SMatrix::zeros();
        d.matrix(&SMatrix::from([[2.5]]), &SMatrix::from([[40.0]]), &mut out)
            .unwrap();
        assert!((out[(0, 0)] - 2.0 * 0.7 * (2.5f64 * 40.0).sqrt()).abs() < 1e-12);
        // f32 uses the same code path.
        let d = Damping::<f32, 2>::modal(0.7).unwrap();
        let mut out = SMatrix::zeros();
        let lam = SMatrix::<f32, 2, 2>::new(2.0, 0.3, 0.3, 1.0);
        let k = SMatrix::<f32, 2, 2>::new(20.0, 0.0, 0.0, 20.0);
        d.matrix(&lam, &k, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn diagonal_shortcut_and_constant() {
        let lam = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([1.0, 2.0, 3.0]));
        let k = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([150.0, 400.0, 400.0]));
        check_modal(&lam, &k, 0.7);
        let c = Damping::<f64, 2>::isotropic(8.0).unwrap();
        let mut out = SMatrix::zeros();
        c.matrix(&SMatrix::zeros(), &SMatrix::zeros(), &mut out)
            .unwrap();
        assert_eq!(out, SMatrix::<f64, 2, 2>::identity() * 8.0);
    }

    #[test]
    fn errors() {
        let e = Error::InvalidParameter {
            level: 0,
            field: Field::Damping,
        };
        assert_eq!(Damping::<f64, 2>::modal(0.0).unwrap_err(), e);
        assert_eq!(Damping::<f64, 2>::modal(-0.7).unwrap_err(), e);
        assert_eq!(Damping::<f64, 2>::modal(f64::NAN).unwrap_err(), e);
        assert_eq!(Damping::<f64, 2>::modal(f64::INFINITY).unwrap_err(), e);
        assert_eq!(Damping::<f64, 1>::isotropic(0.0).unwrap_err(), e);
        let mut d = SMatrix::<f64, 2, 2>::identity();
        d[(0, 1)] = 2.0;
        d[(1, 0)] = 2.0; // indefinite
        assert_eq!(Damping::constant(d).unwrap_err(), e);
        let m = Damping::<f64, 2>::modal(0.7).unwrap();
        let mut out = SMatrix::zeros();
        let k = SMatrix::<f64, 2, 2>::identity();
        let fail = Error::DampingDesign { level: 0 };
        // Non-SPD Λ: indefinite, singular, diagonal-negative, NaN.
        assert_eq!(m.matrix(&d, &k, &mut out).unwrap_err(), fail);
        assert_eq!(
            m.matrix(&SMatrix::from([[1.0, 1.0], [1.0, 1.0]]), &k, &mut out)
                .unwrap_err(),
            fail
        );
        assert_eq!(
            m.matrix(&SMatrix::from([[1.0, 0.0], [0.0, -1.0]]), &k, &mut out)
                .unwrap_err(),
            fail
        );
        let mut nan = k;
        nan[(1, 1)] = f64::NAN;
        assert_eq!(m.matrix(&nan, &k, &mut out).unwrap_err(), fail);
        assert_eq!(m.matrix(&k, &nan, &mut out).unwrap_err(), fail);
    }

    #[test]
    fn semidefinite_stiffness() {
        // K = 0 in one direction (e.g. an inactive unilateral spring): finite, PSD D.
        let lam = spd::<3>(&[1.0, 0.2, 0.0, 0.3, 1.0, 0.1, 0.0, 0.4, 1.0], 0.1);
        let mut k = SMatrix::<f64, 3, 3>::zeros();
        k[(0, 0)] = 100.0;
        let mut out = SMatrix::zeros();
        Damping::modal(0.7)
            .unwrap()
            .matrix(&lam, &k, &mut out)
            .unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
        assert!(crate::linalg::symmetric_eigen(&out)
            .unwrap()
            .0
            .iter()
            .all(|&e| e > -1e-9));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn modal_ratio_3(a in proptest::array::uniform9(-1.0..1.0f64),
                         b in proptest::array::uniform9(-1.0..1.0f64),
                         zeta in 0.05..2.0f64) {
            check_modal(&spd::<3>(&a, 0.05), &(spd::<3>(&b, 0.05) * 400.0), zeta);
        }

        #[test]
        fn modal_ratio_12(a in proptest::collection::vec(-1.0..1.0f64, 144),
                          b in proptest::collection::vec(-1.0..1.0f64, 144)) {
            check_modal(&spd::<12>(&a, 0.1), &(spd::<12>(&b, 0.1) * 20.0), 0.7);
        }

        #[test]
        fn modal_ratio_17(a in proptest::collection::vec(-1.0..1.0f64, 289),
                          b in proptest::collection::vec(-1.0..1.0f64, 289)) {
            check_modal(&spd::<17>(&a, 0.1), &(spd::<17>(&b, 0.1) * 50.0), 0.7);
        }
    }
}
