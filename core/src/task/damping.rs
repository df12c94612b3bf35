//! Task damping `D_i`: constant, or the modal design by double diagonalization (docs/tasks.md §6).

use nalgebra::SMatrix;

use super::spring::check_spd;
use crate::error::{Field, Site};
use crate::linalg::{finite, symmetrize, Cholesky};
use crate::{Error, Real};

/// Damping of one task, in the units of force per task velocity
/// (N·s/m, N·m·s/rad, ...).
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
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
        site: Site::Part,
        field: Field::Damping,
    }
}

impl<T: Real, const M: usize> Damping<T, M> {
    /// Constant damping `D` (symmetric positive definite, finite).
    ///
    /// Table I: level 1 `Damping::<f64, 2>::isotropic(8.0)` (N·s/m), levels
    /// 2–5 `Damping::<f64, 1>::isotropic(0.7 / 0.8 / 3.0 / 2.0)`.
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Damping }`.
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

    /// `Some(ζ)` for the modal design; for a constant `D`, writes it into
    /// `out` and returns `None` (both designs start this way).
    fn modal_ratio(&self, out: &mut SMatrix<T, M, M>) -> Option<T> {
        match self {
            Damping::Constant(d) => {
                out.copy_from(d);
                None
            }
            Damping::Modal { zeta } => Some(*zeta),
        }
    }

    /// Modal damping with ratio `ζ > 0` (finite). Sect. V-B uses `ζ = 0.7` on
    /// all three levels.
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Damping }`.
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
    /// **Positive semi-definite `Λ`** (an over-full last level whose inertia is
    /// `P_rᵀ M P_r`, docs/tasks.md §6): when the Cholesky factorisation of `Λ` fails, the
    /// roles are swapped — `K = L Lᵀ`, `L⁻¹ Λ L⁻ᵀ = U diag(μ) Uᵀ` (`μⱼ = 1/k₀ⱼ`
    /// where both exist), `Q' = Uᵀ Lᵀ`, `D = 2 Q'ᵀ diag(ζ √μⱼ) Q'`. This is the
    /// same matrix when `Λ` is SPD, and gives zero damping in directions
    /// without inertia. It needs `K` SPD and `Λ` PSD (eigenvalues `μⱼ`
    /// above `−√ε max|μ|`, the rest clamped to 0).
    ///
    /// The eigen-decomposition is [`crate::linalg::symmetric_eigen`]
    /// (Householder tridiagonalisation and implicit QL with a fixed iteration
    /// cap): bounded work, and no extra trait bounds on `M`, unlike nalgebra's
    /// `SymmetricEigen` on const dimensions. Cost: one `M×M` Cholesky, two
    /// triangular solves, the eigen-decomposition (dominant, `O(M³)`) and one
    /// `M×M` product (figures in the README).
    ///
    /// Errors: `Λ` not positive definite and (`K` not positive definite or `Λ`
    /// indefinite), non-finite inputs, or no convergence within the cap:
    /// `Error::DampingDesign { level: 0 }` (the controller fills in the level).
    pub fn matrix(
        &self,
        lambda: &SMatrix<T, M, M>,
        stiffness: &SMatrix<T, M, M>,
        out: &mut SMatrix<T, M, M>,
    ) -> Result<(), Error> {
        let Some(zeta) = self.modal_ratio(out) else {
            return Ok(());
        };
        let fail = Error::DampingDesign { level: 0 };
        if !(finite(lambda) && finite(stiffness)) {
            return Err(fail);
        }
        let two = nalgebra::convert::<f64, T>(2.0);
        if is_diagonal(lambda) && is_diagonal(stiffness) {
            out.fill(T::zero());
            for j in 0..M {
                let (l, k) = (lambda[(j, j)], stiffness[(j, j)]);
                if l < T::zero() {
                    return Err(fail);
                }
                out[(j, j)] = two * zeta * (l * k.max(T::zero())).sqrt();
            }
            return Ok(());
        }
        let two_zeta = two * zeta;
        // D = 2ζ (Λ # K) is symmetric in Λ and K (the matrix geometric
        // mean), so with a diagonal K (every spring of the paper) factor K:
        // its square root is free and no triangular solves are needed.
        if is_diagonal(stiffness) && stiffness.diagonal().iter().all(|k| *k > T::zero()) {
            let d = congruence_design(stiffness, lambda, two_zeta, true).ok_or(fail)?;
            out.copy_from(&d);
            return Ok(());
        }
        if let Some(d) = congruence_design(lambda, stiffness, two_zeta, false) {
            out.copy_from(&d);
            return Ok(());
        }
        // Λ only positive semi-definite (over-full last level, `P_rᵀ M P_r`):
        // factor K instead (see the doc above).
        let d = congruence_design(stiffness, lambda, two_zeta, true).ok_or(fail)?;
        out.copy_from(&d);
        Ok(())
    }
}

impl<T: Real, const M: usize> Damping<T, M> {
    /// The damping matrix for a positive *semi*-definite inertia given by a
    /// factor `Λ = F Fᵀ` whose columns from `rank` on are zero (for instance
    /// from [`crate::linalg::psd_factor`]) and a positive definite stiffness
    /// `K` — the design for what an over-full last level has left
    /// (`P_rᵀ M P_r`, rank `n − Σ_{i<r} m_i`, docs/tasks.md §6).
    ///
    /// `Constant`: `D` itself. `Modal`:
    ///
    /// ```text
    /// G = L_K⁻¹ F  (K = L_K L_Kᵀ; a scaling for diagonal K),
    /// S = Gᵀ G = Fᵀ K⁻¹ F = V diag(s) Vᵀ   (rank × rank),
    /// D = 2ζ F S^{-½} Fᵀ = 2ζ Σⱼ sⱼ^{-½} (F vⱼ)(F vⱼ)ᵀ,
    /// ```
    ///
    /// the matrix geometric mean `2ζ Λ # K`: `D K⁻¹ D = 4ζ² Λ`, and for a
    /// positive definite `Λ` the same matrix as [`Damping::matrix`] (in the
    /// modal coordinates of `(Λ, K)` each mode gets `2ζ√kⱼ`); directions
    /// without inertia get no damping. Work: `O(rank · M²)` plus the
    /// eigen-decomposition of `S`: in closed form for `rank ≤ 2` (one Jacobi
    /// rotation; the Justin-like level 3 has `M = 17`, rank 2), else on `S`
    /// padded with the identity. Modes with `sⱼ ≤ M ε · max s` (a column of
    /// `F` that is rounding) are left out.
    ///
    /// Errors: non-finite inputs, `rank > M`, `K` not positive definite, or
    /// no convergence: `Error::DampingDesign { level: 0 }`.
    pub fn matrix_from_factor(
        &self,
        f: &SMatrix<T, M, M>,
        rank: usize,
        stiffness: &SMatrix<T, M, M>,
        out: &mut SMatrix<T, M, M>,
    ) -> Result<(), Error> {
        let Some(zeta) = self.modal_ratio(out) else {
            return Ok(());
        };
        let fail = Error::DampingDesign { level: 0 };
        if rank > M || !finite(f) || !finite(stiffness) {
            return Err(fail);
        }
        let mut g = *f;
        if is_diagonal(stiffness) {
            for (i, k) in stiffness.diagonal().as_slice().iter().enumerate() {
                if *k <= T::zero() {
                    return Err(fail);
                }
                let inv = T::one() / k.sqrt();
                for col in g.data.0.iter_mut().take(rank) {
                    if let Some(v) = col.get_mut(i) {
                        *v *= inv;
                    }
                }
            }
        } else {
            Cholesky::new(stiffness)
                .ok_or(fail)?
                .solve_lower_mut(&mut g);
        }
        // S = Gᵀ G on the leading rank × rank block.
        let gc = &g.data.0;
        let gram = |i: usize, j: usize| match (gc.get(i), gc.get(j)) {
            (Some(a), Some(b)) => a.iter().zip(b).fold(T::zero(), |acc, (x, y)| acc + *x * *y),
            _ => T::zero(),
        };
        let two_zeta = nalgebra::convert::<f64, T>(2.0) * zeta;
        out.fill(T::zero());
        if rank <= 2 {
            // Closed form (a level left with one or two directions, as the
            // Justin-like last level): s = g₀ᵀg₀, or the Jacobi rotation of
            // the 2 × 2 block [a b; b c].
            let (a, b, c) = (gram(0, 0), gram(0, 1), gram(1, 1));
            let modes = if rank < 2 || b == T::zero() {
                [(a, [T::one(), T::zero()]), (c, [T::zero(), T::one()])]
            } else {
                let two = T::one() + T::one();
                let tau = (c - a) / (two * b);
                let t = tau.signum() / (tau.abs() + (T::one() + tau * tau).sqrt());
                let cs = T::one() / (T::one() + t * t).sqrt();
                let sn = t * cs;
                [(a - t * b, [cs, -sn]), (c + t * b, [sn, cs])]
            };
            let modes = modes.get(..rank).unwrap_or_default();
            let max = modes.iter().fold(T::zero(), |m, (s_j, _)| m.max(*s_j));
            for (s_j, v_j) in modes {
                add_mode(out, f, *s_j, v_j, max, two_zeta);
            }
        } else {
            // The identity outside the block: decoupled modes with no F
            // component, which add nothing below.
            let s = SMatrix::<T, M, M>::from_fn(|i, j| match (i < rank && j < rank, i == j) {
                (true, _) => gram(i, j),
                (false, true) => T::one(),
                (false, false) => T::zero(),
            });
            let (e, v) = crate::linalg::symmetric_eigen(&s).ok_or(fail)?;
            let in_block = |v_j: &[T; M]| v_j.iter().take(rank).any(|x| *x != T::zero());
            let max = e
                .as_slice()
                .iter()
                .zip(v.data.0.iter())
                .filter(|(_, v_j)| in_block(v_j))
                .fold(T::zero(), |m, (s_j, _)| m.max(*s_j));
            for (s_j, v_j) in e.as_slice().iter().zip(v.data.0.iter()) {
                if in_block(v_j) {
                    add_mode(
                        out,
                        f,
                        *s_j,
                        v_j.get(..rank).unwrap_or_default(),
                        max,
                        two_zeta,
                    );
                }
            }
        }
        if finite(out) {
            Ok(())
        } else {
            Err(fail)
        }
    }
}

/// Adds the mode `(s_j, v_j)` of `S = Fᵀ K⁻¹ F` (`v_j` its first `rank`
/// entries, the only ones that meet nonzero columns of `F`) to the factored
/// design: `D += 2ζ s_j^{-½} (F v_j)(F v_j)ᵀ`, unless `s_j ≤ M ε max` (a
/// direction of `F` that is rounding).
fn add_mode<T: Real, const M: usize>(
    out: &mut SMatrix<T, M, M>,
    f: &SMatrix<T, M, M>,
    s_j: T,
    v_j: &[T],
    max: T,
    two_zeta: T,
) {
    let floor = nalgebra::convert::<f64, T>(M as f64) * T::default_epsilon() * max;
    if s_j <= floor {
        return;
    }
    let mut h = [T::zero(); M];
    for (f_i, v_ij) in f.data.0.iter().zip(v_j) {
        for (hk, fk) in h.iter_mut().zip(f_i) {
            *hk += *v_ij * *fk;
        }
    }
    let w = two_zeta / s_j.sqrt();
    for (col, hc) in out.data.0.iter_mut().zip(h.iter()) {
        let wc = w * *hc;
        for (o, hr) in col.iter_mut().zip(h.iter()) {
            *o += wc * *hr;
        }
    }
}

/// `D = c · W diag(√eⱼ) Wᵀ` with `F = L Lᵀ`, `L⁻¹ G L⁻ᵀ = U diag(e) Uᵀ`,
/// `W = L U`. `None` if `F` is not positive definite, the eigen-decomposition
/// does not converge, or (with `g_psd_check`) `G` has an eigenvalue below
/// `−√ε · max|eⱼ|`. Negative `eⱼ` above that bound are clamped to 0.
fn congruence_design<T: Real, const M: usize>(
    f: &SMatrix<T, M, M>,
    g: &SMatrix<T, M, M>,
    c: T,
    g_psd_check: bool,
) -> Option<SMatrix<T, M, M>> {
    // Few M × M temporaries: this runs on the control stack of a small core.
    let diagonal = is_diagonal(f);
    let l: SMatrix<T, M, M>;
    let mut a = *g;
    if diagonal {
        // F = diag(l)², A = diag(l)⁻¹ G diag(l)⁻¹: a scaling, no solves.
        if !f.diagonal().as_slice().iter().all(|v| *v > T::zero()) {
            return None;
        }
        l = SMatrix::from_diagonal(&f.map_diagonal(|v| v.sqrt()));
        let ld = l.diagonal();
        for (col, lj) in a.data.0.iter_mut().zip(ld.as_slice()) {
            for (v, li) in col.iter_mut().zip(ld.as_slice()) {
                *v /= *li * *lj;
            }
        }
    } else {
        // A = L⁻¹ G L⁻ᵀ: X = L⁻¹ G, then A = L⁻¹ Xᵀ (G symmetric).
        let c = Cholesky::new(f)?;
        c.solve_lower_mut(&mut a);
        a.transpose_mut();
        c.solve_lower_mut(&mut a);
        l = *c.l();
    }
    symmetrize(&mut a);
    let (e, u) = crate::linalg::symmetric_eigen(&a)?;
    if g_psd_check {
        let max = e.iter().fold(T::zero(), |m, v| m.max(v.abs()));
        let min = e.iter().fold(T::zero(), |m, v| m.min(*v));
        if min < -(T::default_epsilon().sqrt() * max) {
            return None;
        }
    }
    // W = L U (into `a`), then D = Σⱼ c √eⱼ wⱼ wⱼᵀ.
    if diagonal {
        let ld = l.diagonal();
        for (col, u_j) in a.data.0.iter_mut().zip(u.data.0.iter()) {
            for ((v, li), uij) in col.iter_mut().zip(ld.as_slice()).zip(u_j) {
                *v = *li * *uij;
            }
        }
    } else {
        l.mul_to(&u, &mut a);
    }
    let mut d = SMatrix::<T, M, M>::zeros();
    for (w_j, e_j) in a.data.0.iter().zip(e.as_slice()) {
        let s = c * e_j.max(T::zero()).sqrt();
        for (col, w_cj) in d.data.0.iter_mut().zip(w_j.iter()) {
            let sw = s * *w_cj;
            for (o, w_rj) in col.iter_mut().zip(w_j.iter()) {
                *o += sw * *w_rj;
            }
        }
    }
    symmetrize(&mut d);
    finite(&d).then_some(d)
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
        assert!(Cholesky::new(&d).is_some());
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
            site: Site::Part,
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
        // Singular Λ with singular K: nothing to factor.
        assert_eq!(
            m.matrix(
                &SMatrix::from([[1.0, 1.0], [1.0, 1.0]]),
                &SMatrix::from([[1.0, 0.0], [0.0, 0.0]]),
                &mut out
            )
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

    /// Λ-based and K-based double diagonalization agree for SPD Λ, and the
    /// PSD-Λ result is the limit of SPD ones.
    #[test]
    fn semidefinite_inertia() {
        let lam = spd::<4>(
            &[
                0.3, -0.2, 0.5, 0.1, 0.9, 0.4, -0.3, 0.2, 0.1, 0.7, 0.2, -0.6, 0.4, 0.0, 0.3, 0.8,
            ],
            0.2,
        );
        let k = spd::<4>(
            &[
                1.0, 0.1, 0.0, 0.2, 0.3, 0.8, 0.1, 0.0, 0.0, 0.2, 1.1, 0.3, 0.1, 0.0, 0.4, 0.9,
            ],
            0.5,
        ) * 50.0;
        let a = congruence_design(&lam, &k, 1.4, false).unwrap();
        let b = congruence_design(&k, &lam, 1.4, true).unwrap();
        assert!((a - b).abs().max() < 1e-10 * a.norm());
        // Rank-2 Λ = B Bᵀ (like P_rᵀ M P_r with 2 joints left).
        let bm = SMatrix::<f64, 4, 2>::from_row_slice(&[1.0, 0.2, -0.3, 0.8, 0.5, 0.5, 0.1, -0.7]);
        let lam = bm * bm.transpose();
        let m = Damping::modal(0.7).unwrap();
        let mut d = SMatrix::zeros();
        m.matrix(&lam, &k, &mut d).unwrap();
        let (e, _) = crate::linalg::symmetric_eigen(&d).unwrap();
        let mut e: [f64; 4] = e.into();
        e.sort_by(f64::total_cmp);
        assert!(e[0].abs() < 1e-6 * e[3] && e[1].abs() < 1e-6 * e[3] && e[2] > 1e-3 * e[3]);
        // The limit of SPD inertias (the difference is O(√δ)).
        let mut d_eps = SMatrix::zeros();
        m.matrix(&(lam + SMatrix::identity() * 1e-10), &k, &mut d_eps)
            .unwrap();
        assert!((d_eps - d).abs().max() < 1e-4 * d.norm(), "continuity");
        // And the factored design from Λ = B Bᵀ gives the same matrix.
        let f = SMatrix::<f64, 4, 4>::from_fn(|i, j| if j < 2 { bm[(i, j)] } else { 0.0 });
        let mut d_f = SMatrix::zeros();
        m.matrix_from_factor(&f, 2, &k, &mut d_f).unwrap();
        assert!((d_f - d).abs().max() < 1e-9 * d.norm());
    }

    /// The closed form of the factored design (rank ≤ 2) on the blocks a
    /// rotation can get wrong: `S` a multiple of the identity (`b = 0`),
    /// equal diagonal with coupling (`τ = 0`), a tiny coupling, and rank 1:
    /// each solves `D K⁻¹ D = 4ζ² F Fᵀ` and vanishes off the columns of `F`.
    #[test]
    fn factored_design_closed_form_degenerate() {
        let m = Damping::<f64, 5>::modal(0.6).unwrap();
        let k = SMatrix::<f64, 5, 5>::from_diagonal(&SVector::from_column_slice(&[
            4.0, 9.0, 1.0, 16.0, 25.0,
        ]));
        let kinv = k.try_inverse().unwrap();
        let cols: [([f64; 5], [f64; 5], usize); 4] = [
            // G = L_K⁻¹ F with orthogonal columns of equal norm: S = 2 I.
            ([2.0, 3.0, 0.0, 0.0, 0.0], [2.0, -3.0, 0.0, 0.0, 0.0], 2),
            // Equal norms, coupled: a = c, b ≠ 0.
            ([2.0, 0.0, 1.0, 0.0, 0.0], [0.0, 3.0, 1.0, 0.0, 0.0], 2),
            // Nearly orthogonal: b of rounding size against a, c.
            ([2.0, 0.0, 0.0, 0.0, 0.0], [1e-9, 3.0, 0.0, 0.0, 0.0], 2),
            ([0.0, 1.0, 0.5, 2.0, 0.0], [0.0; 5], 1),
        ];
        for (c0, c1, rank) in cols {
            let f = SMatrix::<f64, 5, 5>::from_fn(|i, j| match j {
                0 => c0[i],
                1 => c1[i],
                _ => 0.0,
            });
            let lam = f * f.transpose();
            let mut d = SMatrix::zeros();
            m.matrix_from_factor(&f, rank, &k, &mut d).unwrap();
            let err = (d * kinv * d - lam * (4.0 * 0.36)).norm();
            assert!(err < 1e-12 * lam.norm(), "rank {rank}: {err:e}");
            assert!((d - d.transpose()).norm() <= 1e-14 * d.norm());
            // No damping where Λ has no inertia: D v = 0 for v ⊥ columns of F.
            let v = SVector::<f64, 5>::from_column_slice(&[0.0, 0.0, 0.0, 0.0, 1.0]);
            assert!((d * v).norm() <= 1e-14 * d.norm());
        }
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

        /// The diagonal-stiffness path (K factored instead of Λ) keeps the modal property.
        #[test]
        fn modal_ratio_diagonal_stiffness(a in proptest::collection::vec(-1.0..1.0f64, 289),
                                          k in proptest::collection::vec(1.0..500.0f64, 17)) {
            let kd = SMatrix::<f64, 17, 17>::from_diagonal(&nalgebra::SVector::<f64, 17>::from_column_slice(&k));
            check_modal(&spd::<17>(&a, 0.1), &kd, 0.7);
            let k12 = SMatrix::<f64, 12, 12>::from_diagonal(&nalgebra::SVector::<f64, 12>::from_column_slice(&k[..12]));
            check_modal(&spd::<12>(&a[..144], 0.1), &k12, 0.3);
        }

        /// The factored design: for a full-rank factor it is the same matrix
        /// as `matrix` (general and diagonal K); for a rank-deficient
        /// `Λ = F Fᵀ` it solves the geometric-mean equation `D K⁻¹ D = 4ζ² Λ`,
        /// is symmetric positive semi-definite and vanishes on `ker Λ`.
        #[test]
        fn factored_design(a in proptest::collection::vec(-1.0..1.0f64, 289),
                           b in proptest::collection::vec(-1.0..1.0f64, 289),
                           k in proptest::collection::vec(1.0..500.0f64, 17),
                           rank in 1usize..6) {
            let m = Damping::<f64, 17>::modal(0.7).unwrap();
            let lam = spd::<17>(&a, 0.1);
            let f = lam.cholesky().unwrap().unpack();
            let kd = SMatrix::<f64, 17, 17>::from_diagonal(&SVector::<f64, 17>::from_column_slice(&k));
            for stiffness in [kd, spd::<17>(&b, 0.1) * 50.0] {
                let (mut d1, mut d2) = (SMatrix::zeros(), SMatrix::zeros());
                m.matrix(&lam, &stiffness, &mut d1).unwrap();
                m.matrix_from_factor(&f, 17, &stiffness, &mut d2).unwrap();
                prop_assert!((d1 - d2).norm() < 1e-8 * d1.norm(), "{}", (d1 - d2).norm() / d1.norm());
                // Rank-deficient inertia from the first `rank` columns.
                let fr = SMatrix::<f64, 17, 17>::from_fn(|i, j| if j < rank { f[(i, j)] } else { 0.0 });
                let lam_r = fr * fr.transpose();
                let mut d = SMatrix::zeros();
                m.matrix_from_factor(&fr, rank, &stiffness, &mut d).unwrap();
                let kinv = stiffness.try_inverse().unwrap();
                let lhs = d * kinv * d;
                prop_assert!((lhs - lam_r * (4.0 * 0.49)).norm() < 1e-8 * lam_r.norm() * 2.0);
                prop_assert!((d - d.transpose()).norm() < 1e-12 * d.norm());
                let ev = d.symmetric_eigenvalues();
                prop_assert!(ev.min() > -1e-9 * d.norm());
                let rank_d = ev.iter().filter(|e| **e > 1e-9 * d.norm()).count();
                prop_assert_eq!(rank_d, rank);
            }
        }

        #[test]
        fn modal_ratio_17(a in proptest::collection::vec(-1.0..1.0f64, 289),
                          b in proptest::collection::vec(-1.0..1.0f64, 289)) {
            check_modal(&spd::<17>(&a, 0.1), &(spd::<17>(&b, 0.1) * 50.0), 0.7);
        }
    }
}
