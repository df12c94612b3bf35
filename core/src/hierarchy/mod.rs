//! The task hierarchy: null-space projectors, dynamically decoupled level
//! quantities and the Coriolis decoupling torque (docs/hierarchy.md).
//!
//! # Recursion (docs/hierarchy.md §2)
//!
//! ```text
//! P_1 = I
//! for i = 1..r−1:
//!     J̄_i = J_i P_i                      hierarchy-consistent Jacobian (m_i × n)
//!     Λ_i = (J̄_i M⁻¹ J̄_iᵀ)⁻¹            level inertia (m_i × m_i)
//!     Z_iᵀ = M⁻¹ J̄_iᵀ Λ_i               null-space base, transposed (n × m_i)
//!     P_{i+1} = P_i − Z_iᵀ J̄_i           projector onto what levels 1..i leave free
//! J̄_r = J_r P_r                          last level: basis-free, no inverse
//! ```
//!
//! Per level this module also provides the level velocity `v_i = κ_i = J̄_i q̇`,
//! the part of the task velocity caused by higher levels `w_i = J_i q̇ − κ_i`,
//! the level joint velocity `q̇_i = Q_i q̇` (`Q_i = Z_iᵀ J̄_i`, `Q_r = P_r`),
//! the level kinetic energy `T_i = ½ v_iᵀ Λ_i v_i = ½ q̇_iᵀ M q̇_i`
//! (`T_r = ½ q̇ᵀ P_rᵀ M P_r q̇`), and the projected torque `τ_i^p = J̄_iᵀ F_i`.
//! The last level never needs an inverse: an over-full last level
//! (`m_r > n − Σ_{i<r} m_i`, the Justin case) or a last-level task that loses
//! rank is no error.
//!
//! # Coriolis decoupling (docs/hierarchy.md §6)
//!
//! ```text
//! τ_μ = Σ_{i<r} J̄_iᵀ [ Z_i C (q̇ − q̇_i) − Λ_i J̄̇_i (q̇ − q̇_i) ]
//!       − P_rᵀ Σ_{j<r} [ Cᵀ q̇_j − J̄̇_jᵀ Λ_j v_j ]
//! ```
//!
//! (`Q_iᵀ = J̄_iᵀ Z_i` for `i < r`), the basis-free form of `J̄ᵀ μ_off v`; it does
//! no work (`q̇ᵀ τ_μ = 0`). `J̄̇_i = J̇_i P_i + J_i Ṗ_i` is exact: `Ṗ_i` comes from
//! differentiating the recursion along `q̇`, with `Ṁ = C + Cᵀ`:
//!
//! ```text
//! Y_i  = M⁻¹ J̄_iᵀ,            Ẏ_i = M⁻¹ (J̄̇_iᵀ − Ṁ Y_i)
//! Ȧ_i  = J̄̇_i Y_i + (J̄̇_i Y_i)ᵀ − Y_iᵀ Ṁ Y_i      (A_i = J̄_i M⁻¹ J̄_iᵀ = Λ_i⁻¹)
//! Λ̇_i  = −Λ_i Ȧ_i Λ_i,         Ż_iᵀ = Ẏ_i Λ_i + Y_i Λ̇_i = (Ẏ_i − Z_iᵀ Ȧ_i) Λ_i
//! Ṗ_{i+1} = Ṗ_i − Ż_iᵀ J̄_i − Z_iᵀ J̄̇_i
//! ```
//!
//! `Ṗ_{i+1}` is only formed where a level above the last needs it.
//!
//! # Structure used for speed
//!
//! `P_1 = I` and `Ṗ_1 = 0` are never multiplied; for joint-selection tasks
//! ([`Structure::Selection`](crate::task::Structure::Selection)) `J̄_i` and `J_i Ṗ_i` are rows of `P_i` and `Ṗ_i`
//! and `J̇_i = 0`; `M⁻¹` is never formed (Cholesky solves); symmetric results
//! are symmetrised once.

mod level;
mod recursion;
mod set;

pub use level::Level;
pub(crate) use recursion::LevelOps;
use recursion::{Recursion, Shared};
pub(crate) use set::AsLevel;
pub use set::LevelSet;

use nalgebra::{SMatrix, SVector};

use crate::error::Quantity;
use crate::linalg::{finite, Cholesky};
use crate::model::Dynamics;
use crate::{Error, Real};

/// Below this relative conditioning `c_i` ([`Level::relative_conditioning`])
/// a level is near an algorithmic singularity: its inertia `Λ_i` is `10³`
/// times what the task alone would have in its weakest direction, and the
/// decoupling torque grows like `1/c_i`. Diagnostic only (nothing changes
/// in the law); the simulator reports it.
pub const NEAR_SINGULAR: f64 = 1e-3;

/// The decomposition fails ([`Error::SingularLevel`]) when
/// `c_i ≤ SINGULAR · ε · m_i` (`ε` the machine epsilon of the scalar type),
/// i.e. `λ_min(J̄_i M⁻¹ J̄_iᵀ) ≤ 100 ε tr(J_i M⁻¹ J_iᵀ)`: what is left is
/// rounding.
pub const SINGULAR: f64 = 100.0;

/// The decomposition workspace: everything shared by the levels, and `τ_μ`.
///
/// Holds no per-level data (that lives in each [`Level`]); create one per
/// controller and reuse it every cycle.
#[derive(Clone, Debug)]
pub struct Hierarchy<T: Real, const N: usize> {
    shared: Shared<T, N>,
    rec: Recursion<T, N>,
}

impl<T: Real, const N: usize> Default for Hierarchy<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real, const N: usize> Hierarchy<T, N> {
    /// A fresh workspace.
    pub fn new() -> Self {
        let eye = SMatrix::<T, N, N>::identity();
        Self {
            shared: Shared {
                chol: Cholesky::default(),
                mass: eye,
                coriolis: SMatrix::zeros(),
                mdot: SMatrix::zeros(),
                qd: SVector::zeros(),
                cqd: SVector::zeros(),
            },
            rec: Recursion {
                p: eye,
                pdot: SMatrix::zeros(),
                tail: SVector::zeros(),
                tau_mu: SVector::zeros(),
                first: true,
                need_pdot_next: false,
                pdot_rows: None,
                rows: [0; N],
            },
        }
    }

    /// Decomposes the whole hierarchy at one state: fills every level's
    /// results and `τ_μ` from the levels' task inputs, `M`, `C` and `q̇`.
    ///
    /// Errors: non-finite inputs, a mass matrix that is not symmetric positive
    /// definite, `Σ m_i < n`, or a level above the last whose `J̄_i M⁻¹ J̄_iᵀ`
    /// is not positive definite ([`Error::SingularLevel`]). After an error the
    /// level results are unspecified and must not be used (the inputs are untouched).
    pub fn decompose<L: LevelSet<T, N> + ?Sized>(
        &mut self,
        levels: &mut L,
        dynamics: &Dynamics<T, N>,
        qd: &SVector<T, N>,
    ) -> Result<(), Error> {
        let count = L::COUNT;
        if L::DIM < N || count == 0 {
            return Err(Error::Underdetermined {
                task_dims: u16::try_from(L::DIM).unwrap_or(u16::MAX),
                joints: u16::try_from(N).unwrap_or(u16::MAX),
            });
        }
        if !finite(qd) {
            return Err(Error::NonFinite(Quantity::Velocity));
        }
        dynamics.check_finite()?;
        let m = &dynamics.mass;
        if !crate::linalg::is_symmetric(m) || !self.shared.chol.factor(m) {
            return Err(Error::MassMatrixNotPositiveDefinite);
        }
        self.shared.mass.copy_from(m);
        let c = &dynamics.coriolis;
        self.shared.coriolis.copy_from(c);
        // Ṁ = C + Cᵀ, in place (no N × N temporaries on the control stack).
        for (j, col) in self.shared.mdot.data.0.iter_mut().enumerate() {
            for (i, v) in col.iter_mut().enumerate() {
                *v = match (c.get((i, j)), c.get((j, i))) {
                    (Some(a), Some(b)) => *a + *b,
                    _ => T::zero(),
                };
            }
        }
        self.shared.qd = *qd;
        self.shared.cqd = c * qd;

        let rec = &mut self.rec;
        rec.p = SMatrix::identity();
        rec.pdot.fill(T::zero());
        rec.tail.fill(T::zero());
        rec.tau_mu.fill(T::zero());
        rec.first = true;
        for i in 0..count {
            rec.need_pdot_next = i + 2 < count;
            // The next level is the last that needs Ṗ (the one after it is
            // the last level): a selection there needs only its rows.
            rec.pdot_rows = None;
            if rec.need_pdot_next && i + 3 == count {
                if let Some(next) = levels.level(i + 1) {
                    rec.pdot_rows = next.selected_joints(&mut rec.rows);
                }
            }
            let Some(level) = levels.level(i) else {
                break;
            };
            let last = i + 1 == count;
            let index = u8::try_from(i + 1).unwrap_or(u8::MAX);
            level.step(index, last, &self.shared, rec)?;
        }
        Ok(())
    }

    /// The Coriolis decoupling torque `τ_μ` of the last decomposition (N·m / N).
    pub fn tau_mu(&self) -> &SVector<T, N> {
        &self.rec.tau_mu
    }

    /// The Cholesky factorisation of `M` of the last decomposition
    /// (for forward dynamics and tests).
    pub fn mass_cholesky(&self) -> &Cholesky<T, N> {
        &self.shared.chol
    }
}

#[cfg(test)]
mod tests;
