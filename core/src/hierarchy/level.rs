//! One level of the hierarchy: its task inputs and what the recursion computes for it.

use nalgebra::{SMatrix, SVector};

use crate::task::{Structure, TaskEval};
use crate::Real;

/// One level of the hierarchy: its task inputs (`x_i`, `J_i`, `J̇_i`) and
/// everything [`Hierarchy::decompose`](super::Hierarchy::decompose) computes for it.
///
/// `M` is the task dimension `m_i`, `N` the number of joints.
#[derive(Clone, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Level<T: Real, const N: usize, const M: usize> {
    /// Task evaluation `x_i`, `J_i`, `J̇_i` (input, filled before [`Hierarchy::decompose`](super::Hierarchy::decompose)).
    pub task: TaskEval<T, N, M>,
    /// Known structure of `J_i` (input).
    pub structure: Structure<M>,
    pub(super) jbar: SMatrix<T, M, N>,
    pub(super) jbar_dot: SMatrix<T, M, N>,
    pub(super) lambda: SMatrix<T, M, M>,
    /// `tr(J̄_i M⁻¹ J̄_iᵀ) = tr(Λ_i⁻¹)` (levels above the last, active).
    pub(super) mobility: T,
    pub(super) zt: SMatrix<T, N, M>,
    pub(super) p: SMatrix<T, N, N>,
    pub(super) xdot: SVector<T, M>,
    pub(super) kappa: SVector<T, M>,
    pub(super) w: SVector<T, M>,
    pub(super) qd_level: SVector<T, N>,
    pub(super) kinetic: T,
    pub(super) conditioning: Option<T>,
    pub(super) relative_conditioning: Option<T>,
    pub(super) last: bool,
    pub(super) active: bool,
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
            mobility: T::zero(),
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

    /// `tr(J̄_i M⁻¹ J̄_iᵀ) = tr(Λ_i⁻¹)` (None on the last level and on
    /// inactive levels).
    pub fn mobility(&self) -> Option<T> {
        (!self.last && self.active).then_some(self.mobility)
    }

    /// `Z_iᵀ` as stored (zero on the last level and on inactive levels).
    pub(crate) fn zt_raw(&self) -> &SMatrix<T, N, M> {
        &self.zt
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
    /// (see [`NEAR_SINGULAR`](super::NEAR_SINGULAR), [`SINGULAR`](super::SINGULAR)): above [`NEAR_SINGULAR`](super::NEAR_SINGULAR) the
    /// level is regular (ordinary poses give `10⁻²`–`1`); below it the
    /// level is close to a singularity (its
    /// kinetic energy `T_i` can change fast, simulations need small steps);
    /// at or below `SINGULAR · ε · m_i` ([`SINGULAR`](super::SINGULAR), `ε` the machine
    /// epsilon) the decomposition fails with
    /// [`Error::SingularLevel`](crate::Error::SingularLevel). `None` on the last level.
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
}
