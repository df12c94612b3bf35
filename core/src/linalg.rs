//! Small dense linear algebra, written for the sizes of a control cycle.
//!
//! - [`Cholesky`]: `A = L Lᵀ` of a symmetric positive definite matrix and the
//!   solves with it. nalgebra's own factorisation is correct but its
//!   triangular solves walk generic strided views: on a Cortex-M4F they cost
//!   about 12 instructions per multiply-add, the solves here (right-hand
//!   sides as rows, fixed-length column updates) about 2–3.
//! - The symmetric eigen-decomposition used by the damping designs and the
//!   conditioning diagnostic: nalgebra's `SymmetricEigen` needs
//!   `Const<M>: ToTypenum`-style bounds that cannot be stated for a generic
//!   const `M` on stable Rust. Householder reduction to tridiagonal form, then
//!   the implicit QL method with Wilkinson-type shifts, with a fixed cap of
//!   [`QL_MAX_ITERATIONS`] iterations per eigenvalue, so the work per call is
//!   bounded (`O(M³)`, about `(4/3)M³` flops for the values alone).
//!
//! All loops run over slices and iterators: no indexing that could panic.

use nalgebra::{SMatrix, SVector};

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

/// `x ← x − s y` on fixed-length columns.
fn sub_scaled<T: Real, const K: usize>(x: &mut [T; K], s: T, y: &[T; K]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a -= s * *b;
    }
}

fn scale<T: Real, const K: usize>(x: &mut [T; K], s: T) {
    for a in x.iter_mut() {
        *a *= s;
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
/// Step `j`: the largest remaining diagonal `w_pp` is the pivot,
/// `f_j = w_p / √w_pp`, `W ← W − f_j f_jᵀ` (`N²` multiply-adds per step).
/// The factorisation stops early at a pivot `≤ N ε tr(A)` (what remains is
/// rounding), so `r ≤ rank`; it returns `(F, r)`. Rows keep their order (no
/// permutation is stored). `a` must be symmetric (both triangles are read).
///
/// Negative diagonal entries of the size of rounding are never pivots. `a`
/// usually comes from a product (`M P_r`), whose rounding error scales with
/// the factors' norms, not with `tr(A)`: in `f32` a locked direction of the
/// remaining inertia can read `−1.3·10⁻⁶` against `tr = 1.2`. So only a
/// diagonal entry below `−√ε max_i a_ii` marks `a` as indefinite: `None`
/// then, and if `a` is not finite.
pub fn psd_factor<T: Real, const N: usize>(
    a: &SMatrix<T, N, N>,
    rank: usize,
) -> Option<(SMatrix<T, N, N>, usize)> {
    if !finite(a) {
        return None;
    }
    let n = nalgebra::convert::<f64, T>(N as f64);
    let tol = n * T::default_epsilon() * a.trace().abs();
    let diag = a.diagonal();
    let max = diag.as_slice().iter().fold(T::zero(), |m, d| m.max(*d));
    let indefinite = -T::default_epsilon().sqrt() * max;
    if diag.as_slice().iter().any(|d| *d < indefinite) {
        return None;
    }
    let mut w = *a;
    let mut f = SMatrix::<T, N, N>::zeros();
    let mut used = 0;
    for f_j in f.data.0.iter_mut().take(rank) {
        let cols = &mut w.data.0;
        let mut best: Option<(usize, T)> = None;
        for (i, col) in cols.iter().enumerate() {
            let d = col.get(i).copied().unwrap_or_else(T::zero);
            if best.is_none_or(|(_, b)| d > b) {
                best = Some((i, d));
            }
        }
        let Some((p, pivot)) = best else {
            break;
        };
        if pivot <= tol {
            break;
        }
        let Some(col_p) = cols.get(p) else {
            break;
        };
        let inv = T::one() / pivot.sqrt();
        *f_j = *col_p;
        scale(f_j, inv);
        for (col, s) in cols.iter_mut().zip(f_j.iter()) {
            sub_scaled(col, *s, f_j);
        }
        used += 1;
    }
    finite(&f).then_some((f, used))
}

/// Maximal number of implicit QL iterations per eigenvalue (typically 1–3
/// are needed; 30 is the classical safe cap).
pub const QL_MAX_ITERATIONS: usize = 30;

/// Reduces symmetric `a` (upper triangle read) to tridiagonal form
/// `Qᵀ A Q = T`, returning the diagonal `d`, the sub-diagonal `e`
/// (`e[k]` couples `k` and `k+1`, `e[M−1] = 0`), and `Q` if `vectors`.
///
/// Householder step `k`: `v` (zero in `0..=k`) with `H = I − 2vvᵀ`,
/// `S ← H S H = S − 2 v wᵀ − 2 w vᵀ` with `p = S v`, `w = p − (vᵀp) v`.
/// The loops run over whole fixed-length columns (`v` is zero where a
/// column lies outside the trailing block; row `k`, the only one that picks
/// up anything outside it, is overwritten at the end of the step).
fn tridiagonalize<T: Real, const M: usize>(
    a: &SMatrix<T, M, M>,
    vectors: bool,
) -> (SVector<T, M>, SVector<T, M>, SMatrix<T, M, M>) {
    // Full symmetric copy from the upper triangle.
    let mut s = SMatrix::<T, M, M>::from_fn(|i, j| {
        let (r, c) = if i <= j { (i, j) } else { (j, i) };
        a.get((r, c)).copied().unwrap_or_else(T::zero)
    });
    let mut qm = SMatrix::<T, M, M>::identity();
    let two = T::one() + T::one();
    for k in 0..M.saturating_sub(2) {
        let cols = &mut s.data.0;
        let Some(col_k) = cols.get(k) else {
            break;
        };
        // Householder vector v (entries k+1..M) with H x = α e_{k+1}.
        let mut v = [T::zero(); M];
        for (vi, x) in v.iter_mut().zip(col_k).skip(k + 1) {
            *vi = *x;
        }
        let norm = v.iter().fold(T::zero(), |acc, x| acc + *x * *x).sqrt();
        if norm == T::zero() {
            continue;
        }
        let x0 = v.get(k + 1).copied().unwrap_or_else(T::zero);
        let alpha = if x0 >= T::zero() { -norm } else { norm };
        if let Some(v1) = v.get_mut(k + 1) {
            *v1 = x0 - alpha;
        }
        let vnorm = v.iter().fold(T::zero(), |acc, x| acc + *x * *x).sqrt();
        if vnorm == T::zero() {
            continue;
        }
        scale(&mut v, T::one() / vnorm);
        // p = S v over the trailing columns, then w = p − (vᵀ p) v.
        let mut w = [T::zero(); M];
        for (col, vj) in cols.iter().zip(v.iter()).skip(k + 1) {
            sub_scaled(&mut w, -*vj, col);
        }
        let kk = v
            .iter()
            .zip(w.iter())
            .fold(T::zero(), |acc, (x, y)| acc + *x * *y);
        sub_scaled(&mut w, kk, &v);
        for ((col, vj), wj) in cols.iter_mut().zip(v.iter()).zip(w.iter()).skip(k + 1) {
            sub_scaled(col, two * *wj, &v);
            sub_scaled(col, two * *vj, &w);
        }
        // Column and row k of the reduced matrix: α at (k+1, k), zeros below.
        if let Some(col_k) = cols.get_mut(k) {
            for (i, x) in col_k.iter_mut().enumerate().skip(k + 1) {
                *x = if i == k + 1 { alpha } else { T::zero() };
            }
        }
        for (j, col) in cols.iter_mut().enumerate().skip(k + 1) {
            if let Some(x) = col.get_mut(k) {
                *x = if j == k + 1 { alpha } else { T::zero() };
            }
        }
        if vectors {
            // Q ← Q H = Q − 2 (Q v) vᵀ.
            let mut qv = [T::zero(); M];
            for (col, vj) in qm.data.0.iter().zip(v.iter()).skip(k + 1) {
                sub_scaled(&mut qv, -*vj, col);
            }
            for (col, vj) in qm.data.0.iter_mut().zip(v.iter()).skip(k + 1) {
                sub_scaled(col, two * *vj, &qv);
            }
        }
    }
    let d = SVector::<T, M>::from_fn(|i, _| s.get((i, i)).copied().unwrap_or_else(T::zero));
    let e = SVector::<T, M>::from_fn(|i, _| s.get((i + 1, i)).copied().unwrap_or_else(T::zero));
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
    let (d, e) = (d.as_mut_slice(), e.as_mut_slice());
    let eps = T::default_epsilon();
    let two = T::one() + T::one();
    for l in 0..M {
        let mut iter = 0;
        loop {
            let mut m = l;
            while m + 1 < M {
                let dd = at(d, m).abs() + at(d, m + 1).abs();
                if at(e, m).abs() <= eps * dd {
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
            let mut g = (at(d, l + 1) - at(d, l)) / (two * at(e, l));
            let mut r = (g * g + T::one()).sqrt();
            let signed_r = if g >= T::zero() { r } else { -r };
            g = at(d, m) - at(d, l) + at(e, l) / (g + signed_r);
            let (mut s, mut c, mut p) = (T::one(), T::one(), T::zero());
            let mut underflow = false;
            let mut i = m;
            while i > l {
                i -= 1;
                let f = s * at(e, i);
                let b = c * at(e, i);
                r = (f * f + g * g).sqrt();
                put(e, i + 1, r);
                if r == T::zero() {
                    put(d, i + 1, at(d, i + 1) - p);
                    put(e, m, T::zero());
                    underflow = true;
                    break;
                }
                s = f / r;
                c = g / r;
                g = at(d, i + 1) - p;
                r = (at(d, i) - g) * s + two * c * b;
                p = s * r;
                put(d, i + 1, g + p);
                g = c * r - b;
                if let Some(z) = z.as_deref_mut() {
                    // Columns i and i+1 of the column-major storage.
                    let Some((left, right)) = z.as_mut_slice().split_at_mut_checked((i + 1) * M)
                    else {
                        return false;
                    };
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
            put(d, l, at(d, l) - p);
            put(e, l, g);
            put(e, m, T::zero());
        }
    }
    true
}

/// `v[i]`, or zero past the end (never, for the loop bounds used here).
fn at<T: Real>(v: &[T], i: usize) -> T {
    v.get(i).copied().unwrap_or_else(T::zero)
}

/// `v[i] = x` (no-op past the end).
fn put<T: Real>(v: &mut [T], i: usize, x: T) {
    if let Some(s) = v.get_mut(i) {
        *s = x;
    }
}

/// Whether every value is finite, without a branch per value: `Σ v · 0` is
/// `0` while all `v` are finite and NaN from the first `±∞` or NaN on
/// (`∞ · 0 = NaN`), and a sum of zeros cannot overflow.
pub(crate) fn all_finite<'a, T: Real>(values: impl IntoIterator<Item = &'a T>) -> bool {
    values
        .into_iter()
        .fold(T::zero(), |acc, &v| acc + v * T::zero())
        == T::zero()
}

/// [`all_finite`] on a slice, with four interleaved sums over chunks of
/// four (the same answer): one chain of dependent additions costs an
/// addition's latency per value, four chains a quarter of that. On x86-64
/// this took ≈ 11 % off the CPU time of a Justin-like step (a few thousand
/// values are checked per step); on the Cortex-M4F the instructions per step
/// changed by less than 1 % (SPEED_NOTES.md, issue 15).
pub(crate) fn all_finite_slice<T: Real>(values: &[T]) -> bool {
    let mut acc = [T::zero(); 4];
    let chunks = values.chunks_exact(4);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (a, v) in acc.iter_mut().zip(chunk) {
            *a += *v * T::zero();
        }
    }
    let [a0, a1, a2, a3] = acc;
    (a0 + a1) + (a2 + a3) + rest.iter().fold(T::zero(), |s, &v| s + v * T::zero()) == T::zero()
}

/// Whether every entry of `a` is finite.
pub(crate) fn finite<T: Real, const R: usize, const C: usize>(a: &SMatrix<T, R, C>) -> bool {
    all_finite_slice(a.as_slice())
}

/// `A ← (A + Aᵀ) / 2`, in place.
pub(crate) fn symmetrize<T: Real, const M: usize>(a: &mut SMatrix<T, M, M>) {
    let h = nalgebra::convert::<f64, T>(0.5);
    for r in 0..M {
        for c in (r + 1)..M {
            let (Some(x), Some(y)) = (a.get((r, c)).copied(), a.get((c, r)).copied()) else {
                continue;
            };
            let s = (x + y) * h;
            for (i, j) in [(r, c), (c, r)] {
                if let Some(v) = a.get_mut((i, j)) {
                    *v = s;
                }
            }
        }
    }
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

/// Bisection steps of [`min_eigenvalue`] at most (the loop stops earlier,
/// once the bracket is `ε` times the Gershgorin width).
pub const BISECTION_MAX_STEPS: usize = 64;

/// Smallest eigenvalue of a symmetric matrix (only the upper triangle is
/// read): Householder reduction to tridiagonal `(d, e)`, then bisection of the
/// Gershgorin interval `[lo, hi]` on the Sturm count
///
/// ```text
/// ν(x) = #{i : qᵢ < 0},  q₀ = d₀ − x,  qᵢ = dᵢ − x − eᵢ₋₁² / qᵢ₋₁,
/// ```
///
/// the number of eigenvalues below `x`, until the bracket is `ε (hi − lo)`
/// wide (at most [`BISECTION_MAX_STEPS`] steps of `O(M)`, no square roots):
/// the absolute accuracy of a backward-stable solver, for a fraction of the
/// cost of the full spectrum. `None` if `a` is not finite.
pub fn min_eigenvalue<T: Real, const M: usize>(a: &SMatrix<T, M, M>) -> Option<T> {
    if M == 1 {
        return a.get((0, 0)).copied().filter(|v| v.is_finite());
    }
    if !finite(a) {
        return None;
    }
    let (d, e, _) = tridiagonalize(a, false);
    let (d, e) = (d.as_slice(), e.as_slice());
    // Gershgorin bounds of the tridiagonal: |e_{i−1}| + |e_i| around d_i.
    let mut lo = T::max_value()?;
    let mut hi = -lo;
    let mut prev = T::zero();
    for (di, ei) in d.iter().zip(e) {
        let r = prev + ei.abs();
        lo = lo.min(*di - r);
        hi = hi.max(*di + r);
        prev = ei.abs();
    }
    let width = hi - lo;
    if !width.is_finite() {
        return None;
    }
    let eps = T::default_epsilon();
    let pivmin = eps * width.max(hi.abs());
    // Whether `ν(x) ≥ 1`, i.e. some pivot `qᵢ` is negative: the recurrence
    // stops at the first one (the pivots before it, and so the answer, are
    // those of the full count).
    let any_below = |x: T| -> bool {
        let mut q = T::one();
        let mut e_prev = T::zero();
        for (di, ei) in d.iter().zip(e) {
            q = *di
                - x
                - if q == T::zero() {
                    T::zero()
                } else {
                    e_prev * e_prev / q
                };
            if q.abs() < pivmin {
                q = -pivmin;
            }
            if q < T::zero() {
                return true;
            }
            e_prev = *ei;
        }
        false
    };
    let two = T::one() + T::one();
    for _ in 0..BISECTION_MAX_STEPS {
        if hi - lo <= eps * width {
            break;
        }
        let mid = lo + (hi - lo) / two;
        if any_below(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(lo + (hi - lo) / two)
}

/// The symmetry tolerance of every check in the crate: `a` counts as
/// symmetric when `|a_ij − a_ji| ≤ SYMMETRY_TOLERANCE · ε · max|a_kl|`
/// (`ε` the machine epsilon of `T`). Loose enough for a mass matrix summed
/// link by link (CRBA) and for gains computed by the user, tight enough to
/// refuse a matrix that is not symmetric by construction.
pub const SYMMETRY_TOLERANCE: f64 = 64.0;

/// Whether `a` is symmetric to [`SYMMETRY_TOLERANCE`] (a NaN off the
/// diagonal: no; check finiteness separately, as [`is_spd`] does).
pub fn is_symmetric<T: Real, const N: usize>(a: &SMatrix<T, N, N>) -> bool {
    let cols = &a.data.0;
    let scale = cols.iter().flatten().fold(T::zero(), |m, v| m.max(v.abs()));
    let tol = scale * T::default_epsilon() * nalgebra::convert::<f64, T>(SYMMETRY_TOLERANCE);
    // Column c below the diagonal against row c right of it.
    for (c, col) in cols.iter().enumerate() {
        for (r, x) in col.iter().enumerate().skip(c + 1) {
            let y = cols.get(r).and_then(|col_r| col_r.get(c));
            match y {
                Some(y) if (*x - *y).abs() <= tol => {}
                _ => return false,
            }
        }
    }
    true
}

/// Whether `a` is finite, symmetric ([`is_symmetric`]) and positive definite
/// (its [`Cholesky`] factorisation succeeds): the check of every SPD
/// parameter and of the mass matrix.
pub fn is_spd<T: Real, const N: usize>(a: &SMatrix<T, N, N>) -> bool {
    finite(a) && is_symmetric(a) && Cholesky::new(a).is_some()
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
        /// The bisection's smallest eigenvalue agrees with nalgebra's solver
        /// to a few ε of the matrix norm, also for indefinite and
        /// nearly singular matrices.
        #[test]
        fn min_eigenvalue_by_bisection(seed in proptest::collection::vec(-2.0f64..2.0, 17 * 17), shift in -1.0f64..1.0) {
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
}
