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
pub(super) fn tridiagonalize<T: Real, const M: usize>(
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

/// Laguerre steps of [`min_eigenvalue`] at most, counting every evaluation
/// of the pivots (the loop stops earlier, once a step is below `ε` times
/// the Gershgorin width). Measured on 2 000 random SPD and 2 000 nearly
/// singular ones per size (`M` = 3, 12, 17): median 2 steps, at most 10
/// (7–8 and 12 with plain steps from the Gershgorin bound alone); a double
/// eigenvalue 9 and a triple one 8 for `M = 12`, where plain steps approach
/// it linearly and reach the cap.
pub const LAGUERRE_MAX_STEPS: usize = 32;

/// Smallest eigenvalue of a symmetric matrix (only the upper triangle is
/// read): Householder reduction to tridiagonal `T = (d, e)`, then Laguerre's
/// method on the characteristic polynomial `f(x) = det(T − x I)`,
///
/// ```text
/// G = Σⱼ 1/(λⱼ − x) = −f′/f,   H = Σⱼ 1/(λⱼ − x)² = G² − f″/f,
/// x ← x + M / (G + √((M/r − 1)(M H − G²))),
/// ```
///
/// with `f′/f` and `f″/f` from the pivots of `T − x I = L D Lᵀ`,
/// `q₀ = d₀ − x`, `qᵢ = dᵢ − x − eᵢ₋₁² / qᵢ₋₁` (`f = Πᵢ qᵢ`) and their
/// derivatives (one division per entry); a 2 × 2 matrix in closed form.
/// It starts from `x₀ = 0` where
/// that is a lower bound (every pivot of `T` positive: a positive definite
/// matrix, as the hierarchy's are), else from the Gershgorin bound
/// `minᵢ (dᵢ − |eᵢ₋₁| − |eᵢ|)`.
///
/// All roots of `f` are real, so from the left of them the plain step
/// (`r = 1`) never passes `λ_min` and the iterates rise monotonically to it
/// (cubically for a simple root): the result is a lower bound up to
/// rounding, which keeps the singularity test that uses it conservative.
/// Near a double eigenvalue, or a pair closer together than their distance
/// from `x` (the two hands of a robot in a symmetric posture), the plain
/// step goes only a fixed fraction of the way (≈ 0.7 for `M = 12`). So each
/// step tries the step for the multiplicity `r = ⌊G²/H⌋` (`G²/H = r` at
/// `r` equal roots and none other), which lands on such a cluster, and
/// keeps it only if every pivot at the new point is positive (Sturm: no
/// eigenvalue below it). Otherwise it tries once a point `8 ε (hi − lo)`
/// short of it, where `G²/H` was within 0.05 of `r` (a true cluster,
/// passed by rounding), and then goes to the plain step's point, with `r`
/// halved for the next trial.
///
/// It stops when a plain step is below `ε (hi − lo)` or moves `x` no more,
/// when a pivot is not positive after a plain step (`x` has reached
/// `λ_min` within rounding), or after [`LAGUERRE_MAX_STEPS`] evaluations of
/// `O(M)`; the accuracy is that of a backward-stable solver, a few
/// `ε ‖A‖`, for a fraction of the cost of the full spectrum. `None` if `a`
/// is not finite.
pub fn min_eigenvalue<T: Real, const M: usize>(a: &SMatrix<T, M, M>) -> Option<T> {
    if M == 1 {
        return a.get((0, 0)).copied().filter(|v| v.is_finite());
    }
    if !finite(a) {
        return None;
    }
    if let (2, Some(p), Some(b), Some(c)) = (M, a.get((0, 0)), a.get((0, 1)), a.get((1, 1))) {
        // Closed form: λ = m ∓ √(δ² + b²) (m, δ the mean and half the
        // difference of the diagonal); a positive smaller one as
        // det / λ_max, which does not cancel as m − √(δ² + b²) does.
        let two = T::one() + T::one();
        let (m, delta) = ((*p + *c) / two, (*p - *c) / two);
        let radius = (delta * delta + *b * *b).sqrt();
        let direct = m - radius;
        let min = if direct > T::zero() {
            (*p * *c - *b * *b) / (m + radius)
        } else {
            direct
        };
        return min.is_finite().then_some(min);
    }
    let (d, e, _) = tridiagonalize(a, false);
    Some(laguerre_min(d.as_slice(), e.as_slice())?.0)
}

/// A cluster step of [`laguerre_min`] on trial.
#[derive(Copy, Clone)]
struct Trial<T> {
    /// The plain step's point, a lower bound to go back to.
    plain: T,
    /// The multiplicity tried.
    multiplicity: T,
    /// Whether a point just short of the cluster step is still to try.
    short: bool,
}

/// The iteration of [`min_eigenvalue`] on the tridiagonal `(d, e)`: the
/// smallest eigenvalue and the number of evaluations of the pivots. `None`
/// if the Gershgorin width is not finite.
pub(crate) fn laguerre_min<T: Real>(d: &[T], e: &[T]) -> Option<(T, usize)> {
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
    let short = tol * nalgebra::convert::<f64, T>(8.0);
    let (one, two) = (T::one(), T::one() + T::one());
    let n = nalgebra::convert::<f64, T>(d.len() as f64);
    // The terms at zero, if it is a lower bound: the first step's.
    let mut at_zero = if T::zero() > lo {
        laguerre_terms(d, e, T::zero())
    } else {
        None
    };
    let mut x = if at_zero.is_some() { T::zero() } else { lo };
    let mut trial: Option<Trial<T>> = None;
    // The largest multiplicity the next cluster step may try.
    let mut most = n;
    for steps in 0..LAGUERRE_MAX_STEPS {
        let Some((g, h)) = at_zero.take().or_else(|| laguerre_terms(d, e, x)) else {
            // An eigenvalue at or below x.
            match trial.take() {
                // x is at λ_min within rounding (or past it by rounding).
                None => return Some((x, steps)),
                Some(t) if t.short && x - short > t.plain => {
                    x -= short;
                    trial = Some(Trial { short: false, ..t });
                }
                Some(t) => {
                    x = t.plain;
                    most = t.multiplicity / two;
                }
            }
            continue;
        };
        if trial.take().is_some() {
            most = n;
        }
        let spread = (n * h - g * g).max(T::zero());
        let plain = n / (g + ((n - one) * spread).sqrt());
        if !(plain > T::zero() && plain.is_finite()) {
            return Some((x, steps + 1));
        }
        if plain <= tol || x + plain == x {
            return Some((x + plain, steps + 1));
        }
        let estimate = (g * g / h).min(most);
        // r = ⌊estimate⌋ ∈ [1, M] (no rounding instruction on a small core).
        let mut r = one;
        while r + one <= estimate {
            r += one;
        }
        let cluster = if r > one {
            n / (g + ((n / r - one) * spread).sqrt())
        } else {
            plain
        };
        if cluster > plain && cluster.is_finite() {
            trial = Some(Trial {
                plain: x + plain,
                multiplicity: r,
                short: estimate - r < nalgebra::convert::<f64, T>(0.05),
            });
            x += cluster;
        } else {
            x += plain;
        }
    }
    Some((trial.map_or(x, |t| t.plain), LAGUERRE_MAX_STEPS))
}

/// `G = −f′/f` and `H = G² − f″/f` of `f(x) = det(T − x I)` from the
/// pivots `qᵢ` of `T − x I = L D Lᵀ` and their derivatives `q′ᵢ`, `q″ᵢ`:
/// `f′/f = Σ q′ᵢ/qᵢ`, `(f′/f)′ = Σ (q″ᵢ/qᵢ − (q′ᵢ/qᵢ)²)`. `None` at the
/// first pivot that is not positive (an eigenvalue at or below `x`).
fn laguerre_terms<T: Real>(d: &[T], e: &[T], x: T) -> Option<(T, T)> {
    let (one, two) = (T::one(), T::one() + T::one());
    let (mut g, mut h) = (T::zero(), T::zero());
    // r = 1/q of the previous pivot (none before the first: e₋₁ = 0).
    let (mut r, mut dq, mut ddq) = (one, T::zero(), T::zero());
    let mut e_prev = T::zero();
    for (di, ei) in d.iter().zip(e) {
        let e2 = e_prev * e_prev;
        let e2r2 = e2 * r * r;
        let next_dq = -one + e2r2 * dq;
        ddq = e2r2 * (ddq - two * dq * dq * r);
        let q = *di - x - e2 * r;
        dq = next_dq;
        if q <= T::zero() || !q.is_finite() {
            return None;
        }
        r = one / q;
        let u = dq * r;
        g -= u;
        h += u * u - ddq * r;
        e_prev = *ei;
    }
    Some((g, h))
}
