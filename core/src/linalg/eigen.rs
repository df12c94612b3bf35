//! The symmetric eigenproblem: Householder reduction to tridiagonal form,
//! implicit QL for the spectrum, Laguerre's method for the smallest eigenvalue.

use nalgebra::{SMatrix, SVector};

use super::{finite, scale, sub_scaled};
use crate::Real;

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
                    // Columns i and i+1, as fixed-length arrays.
                    let Some((left, right)) = z.data.0.split_at_mut_checked(i + 1) else {
                        return false;
                    };
                    let (Some(zi), Some(zi1)) = (left.last_mut(), right.first_mut()) else {
                        return false;
                    };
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

/// Laguerre steps of [`min_eigenvalue`] at most (the loop stops earlier,
/// once a step is below `ε` times the Gershgorin width). Measured on 2 000
/// random symmetric and 2 000 nearly singular SPD matrices per size
/// (`M` = 3, 12, 17): median 4–8 steps, at most 12; a double eigenvalue
/// converges linearly, by a factor of about 0.3 per step for `M = 12`.
pub const LAGUERRE_MAX_STEPS: usize = 32;

/// Smallest eigenvalue of a symmetric matrix (only the upper triangle is
/// read): Householder reduction to tridiagonal `T = (d, e)`, then Laguerre's
/// method on the characteristic polynomial `f(x) = det(T − x I)` from the
/// Gershgorin lower bound `x₀ = minᵢ (dᵢ − |eᵢ₋₁| − |eᵢ|)`:
///
/// ```text
/// G = Σⱼ 1/(λⱼ − x) = −f′/f,   H = Σⱼ 1/(λⱼ − x)² = G² − f″/f,
/// x ← x + M / (G + √((M − 1)(M H − G²))),
/// ```
///
/// with `f′/f` and `f″/f` from the pivots of `T − x I = L D Lᵀ`,
/// `q₀ = d₀ − x`, `qᵢ = dᵢ − x − eᵢ₋₁² / qᵢ₋₁` (`f = Πᵢ qᵢ`) and their
/// derivatives. All roots of `f` are real, so from the left of them the
/// iterates rise monotonically to `λ_min` (cubically for a simple one): the
/// result is a lower bound up to rounding, which keeps the singularity test
/// that uses it conservative. It stops when a step is below `ε (hi − lo)`,
/// when a pivot is not positive (`x` has reached `λ_min` within rounding),
/// or after [`LAGUERRE_MAX_STEPS`] steps of `O(M)`; the accuracy is that of
/// a backward-stable solver, a few `ε ‖A‖`, for a fraction of the cost of
/// the full spectrum. `None` if `a` is not finite.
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
    let tol = T::default_epsilon() * width;
    let (one, two) = (T::one(), T::one() + T::one());
    let n = nalgebra::convert::<f64, T>(M as f64);
    let mut x = lo;
    for _ in 0..LAGUERRE_MAX_STEPS {
        // G and H at x from the pivots qᵢ and their derivatives q′ᵢ, q″ᵢ:
        // f′/f = Σ q′ᵢ/qᵢ, (f′/f)′ = Σ (q″ᵢ/qᵢ − (q′ᵢ/qᵢ)²).
        let (mut g, mut h) = (T::zero(), T::zero());
        let (mut q, mut dq, mut ddq) = (one, T::zero(), T::zero());
        let mut e_prev = T::zero();
        for (di, ei) in d.iter().zip(e) {
            let r = one / q;
            let e2r2 = e_prev * e_prev * r * r;
            let next_dq = -one + e2r2 * dq;
            ddq = e2r2 * (ddq - two * dq * dq * r);
            q = *di - x - e_prev * e_prev * r;
            dq = next_dq;
            if q <= T::zero() || !q.is_finite() {
                // x is at λ_min within rounding (or past it by rounding).
                return Some(x);
            }
            let u = dq / q;
            g -= u;
            h += u * u - ddq / q;
            e_prev = *ei;
        }
        let disc = ((n - one) * (n * h - g * g)).max(T::zero());
        let step = n / (g + disc.sqrt());
        if !(step > T::zero() && step.is_finite()) {
            break;
        }
        x += step;
        if step <= tol {
            break;
        }
    }
    Some(x)
}
