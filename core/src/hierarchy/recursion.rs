//! The recursion: one level at a time, with what it carries from level to level (docs/hierarchy.md §2–§6).

use nalgebra::{SMatrix, SVector};

use super::{Level, SINGULAR};
use crate::error::Quantity;
use crate::linalg::{self, all_finite_slice, finite, symmetrize, Cholesky};
use crate::task::Structure;
use crate::{Error, Real};

impl<T: Real, const N: usize, const M: usize> Level<T, N, M> {
    fn check_inputs(&self, level: u8) -> Result<(), Error> {
        if !(all_finite_slice(self.task.j.as_slice())
            && all_finite_slice(self.task.jdot.as_slice()))
        {
            return Err(Error::NonFinite(Quantity::Jacobian));
        }
        if let Structure::Selection(idx) = self.structure {
            if idx.iter().any(|&k| k >= N) {
                return Err(Error::InvalidParameter {
                    site: crate::error::Site::Level(level),
                    field: crate::error::Field::Task,
                });
            }
        }
        Ok(())
    }

    /// `J̄ = J P` using the structure of `J` and `P_1 = I`.
    fn compute_jbar(&mut self, rec: &Recursion<T, N>) {
        match (&self.structure, rec.first) {
            (_, true) => self.jbar = self.task.j,
            (Structure::Selection(idx), false) => {
                for (r, &k) in idx.iter().enumerate() {
                    self.jbar.set_row(r, &rec.p.row(k));
                }
            }
            (Structure::Dense, false) => self.jbar.gemm(T::one(), &self.task.j, &rec.p, T::zero()),
        }
    }

    /// `J̄̇ = J̇ P + J Ṗ` using the structure of `J`, `P_1 = I` and `Ṗ_1 = 0`.
    fn compute_jbar_dot(&mut self, rec: &Recursion<T, N>) {
        match (&self.structure, rec.first) {
            (Structure::Selection(_), true) => self.jbar_dot.fill(T::zero()),
            (Structure::Dense, true) => self.jbar_dot = self.task.jdot,
            (Structure::Selection(idx), false) => {
                for (r, &k) in idx.iter().enumerate() {
                    self.jbar_dot.set_row(r, &rec.pdot.row(k));
                }
            }
            (Structure::Dense, false) => {
                self.jbar_dot
                    .gemm(T::one(), &self.task.jdot, &rec.p, T::zero());
                self.jbar_dot
                    .gemm(T::one(), &self.task.j, &rec.pdot, T::one());
            }
        }
    }

    fn common_velocities(&mut self, shared: &Shared<T, N>) {
        self.xdot = match &self.structure {
            Structure::Selection(idx) => SVector::from_fn(|r, _| {
                let k = idx.get(r).copied().unwrap_or(N);
                shared.qd.get(k).copied().unwrap_or_else(T::zero)
            }),
            Structure::Dense => self.task.j * shared.qd,
        };
        self.kappa = self.jbar * shared.qd;
        self.w = self.xdot - self.kappa;
    }

    /// An inactive level: `J̄_i` and its conditioning are computed; the
    /// recursion passes through unchanged.
    fn decompose_inactive(&mut self, shared: &Shared<T, N>, rec: &Recursion<T, N>) {
        self.last = false;
        self.p = rec.p;
        self.compute_jbar(rec);
        let y: SMatrix<T, N, M> = shared.chol.solve_tr(&self.jbar);
        let mut a: SMatrix<T, M, M> = self.jbar * y;
        symmetrize(&mut a);
        let mobility = if rec.first {
            a.trace()
        } else {
            unprojected_mobility(&shared.chol, &self.task.j)
        };
        let conditioning = linalg::min_eigenvalue(&a).unwrap_or_else(T::zero);
        self.conditioning = Some(conditioning);
        let m = nalgebra::convert::<f64, T>(M as f64);
        self.relative_conditioning = Some(if mobility > T::zero() {
            conditioning * m / mobility
        } else {
            T::zero()
        });
        self.common_velocities(shared);
        // The level owns no motion: everything it sees comes from above.
        self.w = self.xdot;
        self.kappa.fill(T::zero());
        self.jbar_dot.fill(T::zero());
        self.lambda.fill(T::zero());
        self.zt.fill(T::zero());
        self.qd_level.fill(T::zero());
        self.kinetic = T::zero();
    }

    fn decompose_upper(
        &mut self,
        level: u8,
        shared: &Shared<T, N>,
        rec: &mut Recursion<T, N>,
    ) -> Result<(), Error> {
        self.last = false;
        self.p = rec.p;
        self.compute_jbar(rec);
        // Y = M⁻¹ J̄ᵀ, A = J̄ Y (symmetric), Λ = A⁻¹.
        let y: SMatrix<T, N, M> = shared.chol.solve_tr(&self.jbar);
        let mut a: SMatrix<T, M, M> = self.jbar * y;
        symmetrize(&mut a);
        // Singular when the projection has left only rounding-level mobility:
        // λ_min(A) ≤ 100 ε tr(J_i M⁻¹ J_iᵀ) (the unprojected task's mobility).
        let mobility = if rec.first {
            a.trace()
        } else {
            unprojected_mobility(&shared.chol, &self.task.j)
        };
        let conditioning = linalg::min_eigenvalue(&a).ok_or(Error::SingularLevel { level })?;
        let threshold = mobility * T::default_epsilon() * nalgebra::convert::<f64, T>(SINGULAR);
        if !conditioning.is_finite() || conditioning <= threshold {
            return Err(Error::SingularLevel { level });
        }
        self.conditioning = Some(conditioning);
        let m = nalgebra::convert::<f64, T>(M as f64);
        self.relative_conditioning = Some(conditioning * m / mobility);
        let chol_a = Cholesky::new(&a).ok_or(Error::SingularLevel { level })?;
        let mut lambda = chol_a.inverse();
        symmetrize(&mut lambda);
        if !finite(&lambda) {
            return Err(Error::SingularLevel { level });
        }
        self.lambda = lambda;
        self.mobility = a.trace();
        self.zt = y * self.lambda;

        // Exact J̄̇ (needed by τ_μ on every level above the last).
        self.compute_jbar_dot(rec);

        self.common_velocities(shared);
        self.qd_level = self.zt * self.kappa;
        self.kinetic = half::<T>() * self.kappa.dot(&(self.lambda * self.kappa));

        // τ_μ contribution of this level and its share of the last-level term.
        let u = shared.qd - self.qd_level;
        let cu = shared.cqd - shared.coriolis * self.qd_level;
        let lam_v = self.lambda * self.kappa;
        let inner = self.zt.tr_mul(&cu) - self.lambda * (self.jbar_dot * u);
        rec.tau_mu.gemv_tr(T::one(), &self.jbar, &inner, T::one());
        rec.tail
            .gemv_tr(T::one(), &shared.coriolis, &self.qd_level, T::one());
        rec.tail
            .gemv_tr(-T::one(), &self.jbar_dot, &lam_v, T::one());

        // Ṗ_{i+1}, only where a later level above the last needs it.
        if rec.need_pdot_next {
            // The row-restricted path pays off only when the rows are few
            // against the level's size (multiply-add counts of the two paths).
            let rows_path = rec.pdot_rows.filter(|&count| {
                let chunks = count.div_ceil(4);
                4 * chunks * (2 * N * N + 6 * N * M + M * M) < 4 * N * N * M + 4 * N * M * M
            });
            match rows_path {
                None => self.pdot_full(shared, rec, &y),
                Some(count) => self.pdot_rows(shared, rec, &y, count),
            }
        }
        // P_{i+1} = P_i − Zᵀ J̄
        rec.p.gemm(-T::one(), &self.zt, &self.jbar, T::one());
        rec.first = false;
        Ok(())
    }

    /// All of `Ṗ_{i+1} = Ṗ_i − Żᵀ J̄ − Zᵀ J̄̇` (docs/hierarchy.md §6). Out of
    /// line, as [`Self::pdot_rows`].
    #[inline(never)]
    fn pdot_full(&self, shared: &Shared<T, N>, rec: &mut Recursion<T, N>, y: &SMatrix<T, N, M>) {
        // B = J̄̇ᵀ − Ṁ Y, so that Ẏ = M⁻¹ B.
        let mdy: SMatrix<T, N, M> = shared.mdot * y;
        let b: SMatrix<T, N, M> = self.jbar_dot.transpose() - mdy;
        // Ȧ = J̄̇ Y + (J̄̇ Y)ᵀ − Yᵀ Ṁ Y
        let jdy: SMatrix<T, M, M> = self.jbar_dot * y;
        let mut adot: SMatrix<T, M, M> = jdy + jdy.transpose();
        adot.gemm_tr(-T::one(), y, &mdy, T::one());
        symmetrize(&mut adot);
        let mut ydot = b;
        shared.chol.solve_mut(&mut ydot);
        // Żᵀ = Ẏ Λ + Y Λ̇ with Λ̇ = −Λ Ȧ Λ, i.e. Żᵀ = (Ẏ − Zᵀ Ȧ) Λ
        let mut t: SMatrix<T, N, M> = ydot;
        t.gemm(-T::one(), &self.zt, &adot, T::one());
        let zt_dot: SMatrix<T, N, M> = t * self.lambda;
        // Ṗ_{i+1} = Ṗ_i − Żᵀ J̄ − Zᵀ J̄̇  (Ṗ_1 = 0 is already in place)
        rec.pdot.gemm(-T::one(), &zt_dot, &self.jbar, T::one());
        rec.pdot.gemm(-T::one(), &self.zt, &self.jbar_dot, T::one());
    }

    /// The rows `rec.rows[..count]` of `Ṗ_{i+1}` (the next level, the last
    /// one that needs `Ṗ`, selects those joints), four at a time, with no
    /// `n × n` or `m × m` intermediate: with `Q = M⁻¹ − Zᵀ Yᵀ` restricted to
    /// those rows (the rows of `P_{i+1} M⁻¹`), the rows of `Ẏ − Zᵀ Ȧ` are
    /// `Q J̄̇ᵀ − (Q Ṁ + Zᵀ J̄̇) Y` (`Ẏ` and `Ȧ` written out, docs/hierarchy.md
    /// §6). Out of line: its temporaries stay off the stack of the levels
    /// that do not take it.
    #[inline(never)]
    fn pdot_rows(
        &self,
        shared: &Shared<T, N>,
        rec: &mut Recursion<T, N>,
        y: &SMatrix<T, N, M>,
        count: usize,
    ) {
        let rows = rec.rows.get(..count).unwrap_or(&[]);
        let yt = y.transpose();
        let jdt = self.jbar_dot.transpose();
        for chunk in rows.chunks(4) {
            let pick = |r: usize| chunk.get(r).copied();
            let mut q = SMatrix::<T, 4, N>::from_fn(|r, c| {
                if pick(r) == Some(c) {
                    T::one()
                } else {
                    T::zero()
                }
            });
            shared.chol.right_solve_mut(&mut q);
            let zt_rows = SMatrix::<T, 4, M>::from_fn(|r, c| {
                pick(r)
                    .and_then(|k| self.zt.get((k, c)).copied())
                    .unwrap_or_else(T::zero)
            });
            q.gemm(-T::one(), &zt_rows, &yt, T::one());
            let zj: SMatrix<T, 4, N> = zt_rows * self.jbar_dot;
            let mut g: SMatrix<T, 4, N> = q * shared.mdot;
            g += zj;
            let mut t: SMatrix<T, 4, M> = q * jdt;
            t.gemm(-T::one(), &g, y, T::one());
            let zt_dot: SMatrix<T, 4, M> = t * self.lambda;
            let pd: SMatrix<T, 4, N> = zt_dot * self.jbar + zj;
            for (r, &k) in chunk.iter().enumerate() {
                for c in 0..N {
                    if let (Some(dst), Some(v)) = (rec.pdot.get_mut((k, c)), pd.get((r, c))) {
                        *dst -= *v;
                    }
                }
            }
        }
    }

    fn decompose_last(&mut self, shared: &Shared<T, N>, rec: &mut Recursion<T, N>) {
        self.last = true;
        self.p = rec.p;
        self.compute_jbar(rec);
        self.jbar_dot.fill(T::zero());
        self.lambda.fill(T::zero());
        self.zt.fill(T::zero());
        self.conditioning = None;
        self.relative_conditioning = None;
        self.common_velocities(shared);
        // q̇_r = P_r q̇, T_r = ½ q̇_rᵀ M q̇_r
        self.qd_level = if rec.first {
            shared.qd
        } else {
            self.p * shared.qd
        };
        self.kinetic = half::<T>() * self.qd_level.dot(&(shared.mass * self.qd_level));
        // τ_μ −= P_rᵀ tail
        if !rec.first {
            rec.tau_mu.gemv_tr(-T::one(), &self.p, &rec.tail, T::one());
        }
    }
}

/// `tr(J M⁻¹ Jᵀ) = ‖L⁻¹ Jᵀ‖²_F` with `M = L Lᵀ`.
fn unprojected_mobility<T: Real, const N: usize, const M: usize>(
    chol: &Cholesky<T, N>,
    j: &SMatrix<T, M, N>,
) -> T {
    let mut x: SMatrix<T, N, M> = j.transpose();
    chol.solve_lower_mut(&mut x);
    x.norm_squared()
}

pub(super) fn half<T: Real>() -> T {
    T::one() / (T::one() + T::one())
}

/// Quantities shared by all levels within one decomposition.
#[derive(Clone, Debug)]
pub struct Shared<T: Real, const N: usize> {
    pub(super) chol: Cholesky<T, N>,
    pub(super) mass: SMatrix<T, N, N>,
    pub(super) coriolis: SMatrix<T, N, N>,
    pub(super) mdot: SMatrix<T, N, N>,
    pub(super) qd: SVector<T, N>,
    pub(super) cqd: SVector<T, N>,
}

/// What the recursion carries from one level to the next.
#[derive(Clone, Debug)]
pub struct Recursion<T: Real, const N: usize> {
    pub(super) p: SMatrix<T, N, N>,
    pub(super) pdot: SMatrix<T, N, N>,
    pub(super) tail: SVector<T, N>,
    pub(super) tau_mu: SVector<T, N>,
    pub(super) first: bool,
    pub(super) need_pdot_next: bool,
    /// `Some(count)`: only rows `rows[..count]` of `Ṗ_{i+1}` are needed (the
    /// next level is the last one that needs `Ṗ` and selects those joints).
    pub(super) pdot_rows: Option<usize>,
    pub(super) rows: [usize; N],
}

/// Object-safe view of one level, through which [`Hierarchy::decompose`]
/// walks a tuple of levels of different dimensions (all arguments are
/// `N`-sized).
pub trait LevelOps<T: Real, const N: usize> {
    /// Task dimension `m_i`.
    fn dim(&self) -> usize;
    /// For a joint-selection task, writes the selected joints into `out` and
    /// returns how many; `None` otherwise.
    fn selected_joints(&self, out: &mut [usize; N]) -> Option<usize>;
    /// One step of the recursion for level `level` (counted from 1).
    fn step(
        &mut self,
        level: u8,
        last: bool,
        shared: &Shared<T, N>,
        rec: &mut Recursion<T, N>,
    ) -> Result<(), Error>;
}

impl<T: Real, const N: usize, const M: usize> LevelOps<T, N> for Level<T, N, M> {
    fn dim(&self) -> usize {
        M
    }

    fn selected_joints(&self, out: &mut [usize; N]) -> Option<usize> {
        match &self.structure {
            Structure::Selection(idx) if M <= N => {
                for (o, k) in out.iter_mut().zip(idx.iter()) {
                    *o = *k;
                }
                Some(M)
            }
            _ => None,
        }
    }

    fn step(
        &mut self,
        level: u8,
        last: bool,
        shared: &Shared<T, N>,
        rec: &mut Recursion<T, N>,
    ) -> Result<(), Error> {
        self.check_inputs(level)?;
        if last {
            self.decompose_last(shared, rec);
            Ok(())
        } else if self.active {
            self.decompose_upper(level, shared, rec)
        } else {
            self.decompose_inactive(shared, rec);
            Ok(())
        }
    }
}
