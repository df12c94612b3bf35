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
//!   bounded (`O(M³)`, about `(4/3)M³` flops for the values alone). The
//!   smallest eigenvalue alone ([`min_eigenvalue`]) takes Laguerre's method
//!   on the tridiagonal form instead of QL, with a fixed cap of
//!   [`LAGUERRE_MAX_STEPS`] steps.
//!
//! All loops run over slices and iterators: no indexing that could panic.
//!
//! | file | holds |
//! |---|---|
//! | `cholesky.rs` | [`Cholesky`] and the pivoted rank-`r` factor [`psd_factor`] |
//! | `eigen.rs` | the tridiagonal reduction, implicit QL, [`symmetric_eigen`], [`min_eigenvalue`] |
//! | `mod.rs` | the finiteness, symmetry and SPD checks shared by the crate |

use nalgebra::SMatrix;

use crate::Real;

mod cholesky;
mod eigen;

pub(crate) use cholesky::psd_factor_of_columns;
pub use cholesky::{psd_factor, Cholesky};
pub use eigen::{
    min_eigenvalue, symmetric_eigen, symmetric_eigenvalues, LAGUERRE_MAX_STEPS, QL_MAX_ITERATIONS,
};

/// `x ← x − s y` on fixed-length columns.
pub(super) fn sub_scaled<T: Real, const K: usize>(x: &mut [T; K], s: T, y: &[T; K]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a -= s * *b;
    }
}

/// `x ← s x` on a fixed-length column.
pub(super) fn scale<T: Real, const K: usize>(x: &mut [T; K], s: T) {
    for a in x.iter_mut() {
        *a *= s;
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

/// [`finite`] as a result: [`Error::NonFinite`] naming `what` otherwise.
pub(crate) fn check_finite<T: Real, const N: usize>(
    v: &nalgebra::SVector<T, N>,
    what: crate::error::Quantity,
) -> Result<(), crate::Error> {
    if finite(v) {
        Ok(())
    } else {
        Err(crate::Error::NonFinite(what))
    }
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
mod tests;
