//! Cholesky factorisations: [`Cholesky`] of an SPD matrix with its solves,
//! and the pivoted rank-`r` factor [`psd_factor`] of a PSD one.

use nalgebra::{SMatrix, SVector};

use super::{finite, scale, sub_scaled};
use crate::Real;

/// Cholesky factorisation `A = L Lᵀ` of a symmetric positive definite
/// `N × N` matrix (`L` lower triangular with a positive diagonal).
///
/// Stores `L` and the reciprocals of its diagonal. The solves work on the
/// right-hand sides *as rows* (`X ← X A⁻¹` for `X` with `K` rows): each step
/// of the substitution is then an update of one column of `X` — a
/// fixed-length `K`-vector that stays in registers — by one scalar of `L`,
/// with no per-row loop set-up. Work: `N³/2` multiply-adds and `N` square
/// roots to factor, `N² K` to solve.
#[derive(Clone, Debug, PartialEq)]
pub struct Cholesky<T: Real, const N: usize> {
    l: SMatrix<T, N, N>,
    inv_diag: SVector<T, N>,
}

impl<T: Real, const N: usize> Default for Cholesky<T, N> {
    /// The factorisation of the identity.
    fn default() -> Self {
        Self {
            l: SMatrix::identity(),
            inv_diag: SVector::repeat(T::one()),
        }
    }
}

impl<T: Real, const N: usize> Cholesky<T, N> {
    /// Factors `a` (only its lower triangle is read).
    ///
    /// Right-looking, on whole columns: for each `j`, `l_j = w_j / √w_jj`,
    /// then `w_k ← w_k − L_kj l_j` for `k > j` (fixed-length column updates,
    /// cheaper on a small core than loops of varying length; the entries
    /// above the diagonal are scratch, zeroed at the end).
    ///
    /// `None` if a pivot `w_jj` is not positive and finite, i.e. `a` is not
    /// positive definite (to rounding) or not finite.
    pub fn new(a: &SMatrix<T, N, N>) -> Option<Self> {
        let mut c = Self::default();
        c.factor(a).then_some(c)
    }

    /// Factors `a` in place (as [`Cholesky::new`], without a second copy of
    /// the factor on the stack). On `false` the contents are unspecified and
    /// must not be used until a successful factorisation.
    pub fn factor(&mut self, a: &SMatrix<T, N, N>) -> bool {
        self.l.copy_from(a);
        let cols = &mut self.l.data.0;
        for (j, inv) in self.inv_diag.iter_mut().enumerate() {
            let Some((head, tail)) = cols.split_at_mut_checked(j + 1) else {
                return false;
            };
            let Some(col_j) = head.last_mut() else {
                return false;
            };
            let pivot = col_j.get(j).copied().unwrap_or_else(T::zero);
            if !(pivot > T::zero() && pivot.is_finite()) {
                return false;
            }
            let d = pivot.sqrt();
            *inv = T::one() / d;
            scale(col_j, *inv);
            for (col_k, l_kj) in tail.iter_mut().zip(col_j.iter().skip(j + 1)) {
                sub_scaled(col_k, *l_kj, col_j);
            }
        }
        for (j, col) in cols.iter_mut().enumerate() {
            col.iter_mut().take(j).for_each(|v| *v = T::zero());
        }
        finite(&self.l)
    }

    /// The factor `L`.
    pub fn l(&self) -> &SMatrix<T, N, N> {
        &self.l
    }

    /// `X ← X L⁻ᵀ` (`Y Lᵀ = X`: `y_i = (x_i − Σ_{k<i} L_ik y_k) / L_ii` on
    /// the columns of `X`).
    pub fn right_solve_lt_mut<const K: usize>(&self, x: &mut SMatrix<T, K, N>) {
        let cols = &mut x.data.0;
        for (i, inv) in self.inv_diag.iter().enumerate() {
            let Some((done, rest)) = cols.split_at_mut_checked(i) else {
                return;
            };
            let Some(x_i) = rest.first_mut() else {
                return;
            };
            for (y_k, l_k) in done.iter().zip(self.l.data.0.iter()) {
                if let Some(l_ik) = l_k.get(i) {
                    sub_scaled(x_i, *l_ik, y_k);
                }
            }
            scale(x_i, *inv);
        }
    }

    /// `X ← X L⁻¹` (`Y L = X`: `y_i = (x_i − Σ_{k>i} L_ki y_k) / L_ii`, from
    /// the last column).
    pub fn right_solve_l_mut<const K: usize>(&self, x: &mut SMatrix<T, K, N>) {
        let cols = &mut x.data.0;
        for i in (0..N).rev() {
            let (Some(l_i), Some(inv)) = (self.l.data.0.get(i), self.inv_diag.get(i)) else {
                return;
            };
            let Some((head, done)) = cols.split_at_mut_checked(i + 1) else {
                return;
            };
            let Some(x_i) = head.last_mut() else {
                return;
            };
            let below = l_i.get(i + 1..).unwrap_or(&[]);
            for (y_k, l_ki) in done.iter().zip(below) {
                sub_scaled(x_i, *l_ki, y_k);
            }
            scale(x_i, *inv);
        }
    }

    /// `X ← X A⁻¹` for `X` with `K` rows (the rows are right-hand sides).
    pub fn right_solve_mut<const K: usize>(&self, x: &mut SMatrix<T, K, N>) {
        self.right_solve_lt_mut(x);
        self.right_solve_l_mut(x);
    }

    /// `A⁻¹ Bᵀ` for a `K × N` matrix `B`.
    pub fn solve_tr<const K: usize>(&self, b: &SMatrix<T, K, N>) -> SMatrix<T, N, K> {
        let mut x = *b;
        self.right_solve_mut(&mut x);
        x.transpose()
    }

    /// `A⁻¹ B`.
    pub fn solve<const K: usize>(&self, b: &SMatrix<T, N, K>) -> SMatrix<T, N, K> {
        self.solve_tr(&b.transpose())
    }

    /// `B ← A⁻¹ B`.
    pub fn solve_mut<const K: usize>(&self, b: &mut SMatrix<T, N, K>) {
        *b = self.solve(b);
    }

    /// `B ← L⁻¹ B`.
    pub fn solve_lower_mut<const K: usize>(&self, b: &mut SMatrix<T, N, K>) {
        let mut x = b.transpose();
        self.right_solve_lt_mut(&mut x);
        *b = x.transpose();
    }

    /// `A⁻¹` (symmetric).
    pub fn inverse(&self) -> SMatrix<T, N, N> {
        let mut x = SMatrix::<T, N, N>::identity();
        self.right_solve_mut(&mut x);
        x
    }
}

/// A rank-`r` factor of a symmetric positive semi-definite matrix:
/// `A ≈ F Fᵀ` with `F` `N × N` whose columns from `r` on are zero, by
/// Cholesky with diagonal pivoting stopped after `rank` steps.
///
/// Step `j`: the largest remaining diagonal `w_pp` of `W = A − Σ_{l<j} f_l f_lᵀ`
/// is the pivot, `f_j = w_p / √w_pp`. Only the pivot's column of `W` is
/// formed (left-looking, `N j` multiply-adds) and the diagonal updated; the
/// result is the right-looking factor (the whole `W` updated each step) bit
/// for bit.
/// The factorisation stops early at a pivot `≤ N ε tr(A)` (what remains is
/// rounding), so `r ≤ rank`; it returns `(F, r)`. Rows keep their order (no
/// permutation is stored). `a` must be symmetric (both triangles are read).
///
/// Negative diagonal entries of the size of rounding are never pivots. `a`
/// usually comes from a product (`M P_r`), whose rounding error scales with
/// the factors' norms, not with `tr(A)`: in `f32` a locked direction of the
/// remaining inertia can read `−1.3·10⁻⁶` against `tr = 1.2`. So only a
/// diagonal entry below `−√ε max_i a_ii` marks `a` as indefinite: `None`
/// then, and if `a` is not finite. `rank = 0` asks for nothing: the zero
/// factor, `(0, 0)`, for any finite `a` (a rounding-level `M P_r` with no
/// direction left need not look semi-definite).
pub fn psd_factor<T: Real, const N: usize>(
    a: &SMatrix<T, N, N>,
    rank: usize,
) -> Option<(SMatrix<T, N, N>, usize)> {
    if !finite(a) {
        return None;
    }
    psd_factor_of_columns(&a.diagonal(), |p| a.data.0.get(p).copied(), rank)
}

/// [`psd_factor`] of a matrix given by its diagonal and its columns on
/// demand (`column(p)`, called once per pivot `p`): a rank-`r` factor then
/// needs `r` columns instead of all `N²` entries (the remaining inertia
/// `M P_r`, whose product is the costly part). The same arithmetic in the
/// same order as on the whole matrix: step `j` forms only the pivot's
/// column of the updated `W`, `w_p − Σ_{l<j} f_l[p] f_l` (left-looking), and
/// updates the diagonal. Non-finite values are caught in the diagonal, the
/// pivot columns and the factor.
pub(crate) fn psd_factor_of_columns<T: Real, const N: usize>(
    diag: &SVector<T, N>,
    mut column: impl FnMut(usize) -> Option<[T; N]>,
    rank: usize,
) -> Option<(SMatrix<T, N, N>, usize)> {
    if !finite(diag) {
        return None;
    }
    let mut f = SMatrix::<T, N, N>::zeros();
    if rank == 0 {
        // Nothing to factor: a rounding-level matrix (what an over-full
        // hierarchy leaves its last level) need not even look semi-definite.
        return Some((f, 0));
    }
    let n = nalgebra::convert::<f64, T>(N as f64);
    let trace = diag.iter().fold(T::zero(), |acc, d| acc + *d);
    let tol = n * T::default_epsilon() * trace.abs();
    let max = diag.as_slice().iter().fold(T::zero(), |m, d| m.max(*d));
    let indefinite = -T::default_epsilon().sqrt() * max;
    if diag.as_slice().iter().any(|d| *d < indefinite) {
        return None;
    }
    let [mut w] = diag.data.0;
    let mut used = 0;
    for j in 0..rank.min(N) {
        let mut best: Option<(usize, T)> = None;
        for (i, d) in w.iter().enumerate() {
            if best.is_none_or(|(_, b)| *d > b) {
                best = Some((i, *d));
            }
        }
        let Some((p, pivot)) = best else {
            break;
        };
        if pivot <= tol {
            break;
        }
        let Some(mut col) = column(p) else {
            break;
        };
        let Some((done, rest)) = f.data.0.split_at_mut_checked(j) else {
            break;
        };
        for f_l in done.iter() {
            let s = f_l.get(p).copied().unwrap_or_else(T::zero);
            sub_scaled(&mut col, s, f_l);
        }
        let Some(f_j) = rest.first_mut() else {
            break;
        };
        let inv = T::one() / pivot.sqrt();
        *f_j = col;
        scale(f_j, inv);
        for (d, x) in w.iter_mut().zip(f_j.iter()) {
            *d -= *x * *x;
        }
        used += 1;
    }
    finite(&f).then_some((f, used))
}
