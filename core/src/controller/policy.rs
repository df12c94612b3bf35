//! Which controller runs, and how the sampled loop books its tanks.

use crate::tank::TankParams;

/// Which of the paper's three controllers to run.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Policy<T> {
    /// The classical, non-passive law (5)–(6).
    Classical,
    /// One tank per level `i ≥ 2` (Sect. III), and on a level 1 with a fade
    /// band; each such level needs
    /// [`TaskLevel::with_tank`](super::TaskLevel::with_tank).
    LocalTanks,
    /// One tank for all levels `i ≥ 2` (Sect. IV; and a level 1 with a fade
    /// band) with these parameters; each
    /// such level needs a drift gain ([`TaskLevel::with_drift_gain`](super::TaskLevel::with_drift_gain)).
    GlobalTank(TankParams<T>),
}

/// How [`Controller::step`](super::Controller::step) books the tanks over a control period
/// (docs/tanks.md §9). [`Controller::evaluate`](super::Controller::evaluate) never uses it.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Accounting {
    /// The paper's tank integrated by explicit Euler, `E ← E + h Ė` with the
    /// flow held over the period: paper-faithful, but the held torque
    /// generates energy of order `h` that no tank sees.
    Euler,
    /// Measured port energy: at sample `k+1` each tank is debited by what its
    /// levels delivered over period `k`, `W_{i,k} = (τ^p_{i,k})ᵀ (q_{k+1} − q_k)`
    /// \[J\], and by what their springs stored,
    /// `V_i(x̂_{k+1}) − V_i(x̂_k)`: `V_i + E_i + Σ W_i` never rises (valve
    /// aside), exactly.
    Port,
    /// [`Accounting::Port`] plus the kinetic observer (default): a tank is
    /// also debited by `max(0, T_{i,k+1} − T_{i,k} − W_{i,k})`, the kinetic
    /// energy that reached its level(s) beyond what they delivered (coupling
    /// of the held torques between levels, work of the held `τ_μ`), so the
    /// level storage `S_i = T_i + V_i + E_i` measured at the samples never
    /// rises while the tank can pay.
    #[default]
    Storage,
}
