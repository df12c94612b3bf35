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
//! ([`Structure::Selection`]) `J̄_i` and `J_i Ṗ_i` are rows of `P_i` and `Ṗ_i`
//! and `J̇_i = 0`; `M⁻¹` is never formed (Cholesky solves); symmetric results
//! are symmetrised once.

use nalgebra::{SMatrix, SVector};

use crate::error::Quantity;
use crate::linalg::{self, all_finite_slice, finite, symmetrize, Cholesky};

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
use crate::model::Dynamics;
use crate::task::{Structure, TaskEval};
use crate::{Error, Real};

/// One level of the hierarchy: its task inputs (`x_i`, `J_i`, `J̇_i`) and
/// everything [`Hierarchy::decompose`] computes for it.
///
/// `M` is the task dimension `m_i`, `N` the number of joints.
#[derive(Clone, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Level<T: Real, const N: usize, const M: usize> {
    /// Task evaluation `x_i`, `J_i`, `J̇_i` (input, filled before [`Hierarchy::decompose`]).
    pub task: TaskEval<T, N, M>,
    /// Known structure of `J_i` (input).
    pub structure: Structure<M>,
    jbar: SMatrix<T, M, N>,
    jbar_dot: SMatrix<T, M, N>,
    lambda: SMatrix<T, M, M>,
    zt: SMatrix<T, N, M>,
    p: SMatrix<T, N, N>,
    xdot: SVector<T, M>,
    kappa: SVector<T, M>,
    w: SVector<T, M>,
    qd_level: SVector<T, N>,
    kinetic: T,
    conditioning: Option<T>,
    relative_conditioning: Option<T>,
    last: bool,
    active: bool,
}

impl<T: Real, const N: usize, const M: usize> Default for Level<T, N, M> {
    fn default() -> Self {
        Self::new(Structure::Dense)
    }
}

impl<T: Real, const N: usize, const M: usize> Level<T, N, M> {
    /// An empty level with the given Jacobian structure.
    pub fn new(structure: Structure<M>) -> Self {
        Self {
            task: TaskEval::default(),
            structure,
            jbar: SMatrix::zeros(),
            jbar_dot: SMatrix::zeros(),
            lambda: SMatrix::zeros(),
            zt: SMatrix::zeros(),
            p: SMatrix::identity(),
            xdot: SVector::zeros(),
            kappa: SVector::zeros(),
            w: SVector::zeros(),
            qd_level: SVector::zeros(),
            kinetic: T::zero(),
            conditioning: None,
            relative_conditioning: None,
            last: false,
            active: true,
        }
    }

    /// Whether the level takes part in the recursion (default `true`).
    ///
    /// An *inactive* level (docs/singularities.md) is evaluated but owns no
    /// motion: `P_{i+1} = P_i`, `Ṗ_{i+1} = Ṗ_i`, no share of `τ_μ`,
    /// `κ_i = 0`, `T_i = 0`, `q̇_i = 0`, `J̄_i = J_i P_i` and its conditioning
    /// are still computed (to see when it may come back), and a singular
    /// `J̄_i M⁻¹ J̄_iᵀ` is no error. Only levels above the last can be inactive.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Makes the level active or inactive for the next decompositions
    /// (ignored on the last level, which is always active).
    pub fn set_active(&mut self, active: bool) {
        self.active = active;
    }

    /// Hierarchy-consistent Jacobian `J̄_i = J_i P_i` (`m_i × n`).
    pub fn jbar(&self) -> &SMatrix<T, M, N> {
        &self.jbar
    }

    /// Its exact time derivative `J̄̇_i = J̇_i P_i + J_i Ṗ_i` (levels above the
    /// last; zero on the last level, which never needs it).
    pub fn jbar_dot(&self) -> &SMatrix<T, M, N> {
        &self.jbar_dot
    }

    /// Level inertia `Λ_i = (J̄_i M⁻¹ J̄_iᵀ)⁻¹` (kg, kg·m², ...), `None` on the
    /// last level (docs/hierarchy.md §3: it need not exist there).
    pub fn lambda(&self) -> Option<&SMatrix<T, M, M>> {
        (!self.last).then_some(&self.lambda)
    }

    /// Transposed null-space base `Z_iᵀ = M⁻¹ J̄_iᵀ Λ_i` (`n × m_i`), `None` on the last level.
    pub fn zt(&self) -> Option<&SMatrix<T, N, M>> {
        (!self.last).then_some(&self.zt)
    }

    /// Projector `P_i` onto the velocities that levels `1..i−1` leave free (`P_1 = I`).
    pub fn p(&self) -> &SMatrix<T, N, N> {
        &self.p
    }

    /// Level velocity projector `Q_i = Z_iᵀ J̄_i` (`Q_r = P_r`); `Σ_i Q_i = I`.
    ///
    /// Formed on request (`n² m_i` work); the controller never needs it.
    pub fn q_matrix(&self) -> SMatrix<T, N, N> {
        if self.last {
            self.p
        } else {
            self.zt * self.jbar
        }
    }

    /// Task velocity `ẋ_i = J_i q̇`.
    pub fn xdot(&self) -> &SVector<T, M> {
        &self.xdot
    }

    /// Level velocity `κ_i = v_i = J̄_i q̇` (the part of `ẋ_i` of level `i` itself).
    pub fn kappa(&self) -> &SVector<T, M> {
        &self.kappa
    }

    /// Velocity caused by the higher levels, `w_i = ẋ_i − κ_i = J_i (I − P_i) q̇` (eq. 8).
    pub fn w(&self) -> &SVector<T, M> {
        &self.w
    }

    /// Level joint velocity `q̇_i = Q_i q̇` (rad/s, m/s); `Σ_i q̇_i = q̇`.
    pub fn qd_level(&self) -> &SVector<T, N> {
        &self.qd_level
    }

    /// Level kinetic energy `T_i = ½ q̇_iᵀ M q̇_i` in J; `Σ_i T_i = ½ q̇ᵀ M q̇`.
    pub fn kinetic_energy(&self) -> T {
        self.kinetic
    }

    /// Smallest eigenvalue of `J̄_i M⁻¹ J̄_iᵀ` (= `1/λ_max(Λ_i)`), the distance
    /// of level `i` from an algorithmic singularity (units of `x_i` squared
    /// per kg·m², as `M⁻¹` sees them); `None` on the last level.
    pub fn conditioning(&self) -> Option<T> {
        self.conditioning
    }

    /// The same distance without units:
    ///
    /// ```text
    /// c_i = λ_min(J̄_i M⁻¹ J̄_iᵀ) / (tr(J_i M⁻¹ J_iᵀ) / m_i)     ∈ (0, 1] for a level
    ///                                                          that is not itself singular
    /// ```
    ///
    /// the mobility the higher levels leave to level `i` in its weakest
    /// direction, relative to the task's own mean mobility. `c_1` is the
    /// task's own conditioning; `c_i → 0` at an algorithmic singularity,
    /// where `Λ_i` and the decoupling torque `τ_μ` grow like `1/c_i`. Band
    /// (see [`NEAR_SINGULAR`], [`SINGULAR`]): above [`NEAR_SINGULAR`] the
    /// level is regular (ordinary poses give `10⁻²`–`1`); below it the
    /// level is close to a singularity (its
    /// kinetic energy `T_i` can change fast, simulations need small steps);
    /// at or below `SINGULAR · ε · m_i` ([`SINGULAR`], `ε` the machine
    /// epsilon) the decomposition fails with
    /// [`Error::SingularLevel`]. `None` on the last level.
    ///
    /// The band is for tasks in one unit (joint tasks, positions). A task
    /// that mixes units (positions in m and rotations in rad, like the
    /// Justin-like hands) has a spread spectrum even far from any
    /// singularity (the hands sit near `10⁻³` at ordinary poses): read its
    /// `c_i` against its own value at ordinary poses; a singularity shows as
    /// a drop by orders of magnitude.
    pub fn relative_conditioning(&self) -> Option<T> {
        self.relative_conditioning
    }

    /// Whether this level was decomposed as the last one.
    pub fn is_last(&self) -> bool {
        self.last
    }

    /// Projected task torque `τ_i^p = J̄_iᵀ F_i` (eq. 5 simplified, docs/hierarchy.md §2), in N·m / N.
    pub fn projected_torque(&self, force: &SVector<T, M>) -> SVector<T, N> {
        self.jbar.tr_mul(force)
    }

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
            // B = J̄̇ᵀ − Ṁ Y, so that Ẏ = M⁻¹ B.
            let mdy: SMatrix<T, N, M> = shared.mdot * y;
            let b: SMatrix<T, N, M> = self.jbar_dot.transpose() - mdy;
            // Ȧ = J̄̇ Y + (J̄̇ Y)ᵀ − Yᵀ Ṁ Y
            let jdy: SMatrix<T, M, M> = self.jbar_dot * y;
            let mut adot: SMatrix<T, M, M> = jdy + jdy.transpose();
            adot.gemm_tr(-T::one(), &y, &mdy, T::one());
            symmetrize(&mut adot);
            // The row-restricted path pays off only when the rows are few
            // against the level's size (multiply-add counts of the two paths).
            let rows_path = rec.pdot_rows.filter(|&count| {
                let chunks = count.div_ceil(4);
                4 * chunks * (N * N + 3 * N * M + 2 * M * M) < 3 * N * N * M + 2 * N * M * M
            });
            match rows_path {
                None => {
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
                Some(count) => {
                    // Only the rows the next (selection) level reads, four at
                    // a time: rows of M⁻¹ by a right solve, then the same
                    // formulas restricted to those rows.
                    let rows = rec.rows.get(..count).unwrap_or(&[]);
                    for chunk in rows.chunks(4) {
                        let pick = |r: usize| chunk.get(r).copied();
                        let mut minv = SMatrix::<T, 4, N>::from_fn(|r, c| {
                            if pick(r) == Some(c) {
                                T::one()
                            } else {
                                T::zero()
                            }
                        });
                        shared.chol.right_solve_mut(&mut minv);
                        let zt_rows = SMatrix::<T, 4, M>::from_fn(|r, c| {
                            pick(r)
                                .and_then(|k| self.zt.get((k, c)).copied())
                                .unwrap_or_else(T::zero)
                        });
                        let mut t: SMatrix<T, 4, M> = minv * b;
                        t.gemm(-T::one(), &zt_rows, &adot, T::one());
                        let zt_dot: SMatrix<T, 4, M> = t * self.lambda;
                        let mut pd: SMatrix<T, 4, N> = zt_dot * self.jbar;
                        pd.gemm(T::one(), &zt_rows, &self.jbar_dot, T::one());
                        for (r, &k) in chunk.iter().enumerate() {
                            for c in 0..N {
                                if let (Some(dst), Some(v)) =
                                    (rec.pdot.get_mut((k, c)), pd.get((r, c)))
                                {
                                    *dst -= *v;
                                }
                            }
                        }
                    }
                }
            }
        }
        // P_{i+1} = P_i − Zᵀ J̄
        rec.p.gemm(-T::one(), &self.zt, &self.jbar, T::one());
        rec.first = false;
        Ok(())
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

fn half<T: Real>() -> T {
    T::one() / (T::one() + T::one())
}

/// Quantities shared by all levels within one decomposition.
#[derive(Clone, Debug)]
pub struct Shared<T: Real, const N: usize> {
    chol: Cholesky<T, N>,
    mass: SMatrix<T, N, N>,
    coriolis: SMatrix<T, N, N>,
    mdot: SMatrix<T, N, N>,
    qd: SVector<T, N>,
    cqd: SVector<T, N>,
}

/// What the recursion carries from one level to the next.
#[derive(Clone, Debug)]
pub struct Recursion<T: Real, const N: usize> {
    p: SMatrix<T, N, N>,
    pdot: SMatrix<T, N, N>,
    tail: SVector<T, N>,
    tau_mu: SVector<T, N>,
    first: bool,
    need_pdot_next: bool,
    /// `Some(count)`: only rows `rows[..count]` of `Ṗ_{i+1}` are needed (the
    /// next level is the last one that needs `Ṗ` and selects those joints).
    pdot_rows: Option<usize>,
    rows: [usize; N],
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

/// Something that holds a hierarchy [`Level`] (a level itself, or a
/// controller level wrapping one).
pub trait AsLevel<T: Real, const N: usize> {
    /// Task dimension `m_i`, known at compile time.
    const DIM: usize;
    /// The level as the recursion sees it.
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N>;
}

impl<T: Real, const N: usize, const M: usize> AsLevel<T, N> for Level<T, N, M> {
    const DIM: usize = M;
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N> {
        self
    }
}

/// An ordered set of levels, highest priority first: a tuple `(L1, L2, …)` of
/// up to eight [`AsLevel`] values.
pub trait LevelSet<T: Real, const N: usize> {
    /// Number of levels `r`.
    const COUNT: usize;
    /// Sum of the task dimensions `Σ m_i`.
    const DIM: usize;
    /// Level `i` (0-based), `None` past the end.
    fn level(&mut self, i: usize) -> Option<&mut dyn LevelOps<T, N>>;
}

macro_rules! level_set_tuple {
    ($count:expr; $($name:ident $idx:tt),+) => {
        impl<T: Real, const N: usize, $($name: AsLevel<T, N>),+> LevelSet<T, N> for ($($name,)+) {
            const COUNT: usize = $count;
            const DIM: usize = 0 $(+ $name::DIM)+;
            fn level(&mut self, i: usize) -> Option<&mut dyn LevelOps<T, N>> {
                match i {
                    $($idx => Some(self.$idx.as_level()),)+
                    _ => None,
                }
            }
        }
    };
}

level_set_tuple!(1; A 0);
level_set_tuple!(2; A 0, B 1);
level_set_tuple!(3; A 0, B 1, C 2);
level_set_tuple!(4; A 0, B 1, C 2, D 3);
level_set_tuple!(5; A 0, B 1, C 2, D 3, E 4);
level_set_tuple!(6; A 0, B 1, C 2, D 3, E 4, F 5);
level_set_tuple!(7; A 0, B 1, C 2, D 3, E 4, F 5, G 6);
level_set_tuple!(8; A 0, B 1, C 2, D 3, E 4, F 5, G 6, H 7);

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
