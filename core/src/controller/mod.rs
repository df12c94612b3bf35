//! The control law `τ = g + τ_μ + Σ τ_i^p` with its three policies (docs/tasks.md, docs/tanks.md).
//!
//! # The law
//!
//! Per level `i` the hierarchy ([`crate::hierarchy`]) gives `J̄_i`, `Λ_i`,
//! `κ_i`, `w_i`; the task's spring gives the potential `V_i` and its gradient
//! `G_i`; the damping design gives `D_i`. Then:
//!
//! - **Classical** (eqs. 5–6), and level 1 under every policy (unless it
//!   may fade): `F_i = −G_i(x_i − x_i^d) − D_i ẋ_i`.
//! - **With a tank** (levels `i ≥ 2` under [`Policy::LocalTanks`] or
//!   [`Policy::GlobalTank`], docs/tanks.md §3, §5; and a level 1 with a
//!   fade band, docs/singularities.md §2):
//!
//! ```text
//! ŵ_i  = w_i + K_P,i (x_i − x̂_i)                  drift-compensated higher-level velocity
//! p0_i = κ_iᵀ D_i κ_i,  p1_i = ŵ_iᵀ (D_i κ_i − G_i(x̂_i − x_i^d))
//! β, α, Ė  from the tank (crate::tank), with p(β) = p0 + β p1
//! x̂̇_i = β ŵ_i + κ_i                               (14)
//! F_i  = −G_i(x̂_i − x_i^d) − D_i x̂̇_i               (16)
//! ```
//!
//!   A local tank decides with its own `p0_i`, `p1_i`; the global tank with
//!   `Σ p0_i`, `Σ p1_i` and one `β` for all levels `i ≥ 2`.
//! - Every level: `τ_i^p = J̄_iᵀ F_i`; `τ = g + τ_μ + Σ_i τ_i^p`.
//!
//! # Two ways to run it (docs/tanks.md §7)
//!
//! [`Controller::evaluate`] is the continuous-time law: a pure function of
//! `(q, q̇)` and the controller state `(x̂, E)` that returns `τ` and leaves the
//! rates `x̂̇`, `Ė` in [`Controller::rates`]; a simulator integrates the state
//! together with the plant ([`Controller::state`], [`Controller::set_state`]).
//! [`Controller::step`] is the same law run once per control period `h` with
//! the discrete-time tank ([`crate::tank::Tank::plan`]: the clutch is scaled
//! so that no cycle's predicted payout overdraws a tank, the valve clamps at
//! `E^max`), followed by `x̂ ← x̂ + h x̂̇`. Its tanks are booked from the
//! measured exchange of the last period ([`Accounting`], docs/tanks.md §9:
//! `W_{i,k} = (τ^p_{i,k})ᵀ (q_{k+1} − q_k)`, the spring change and the kinetic
//! leak), or with [`Accounting::Euler`] by `E ← E + h Ė` as in the paper.
//! Both share every line of the law; they differ only in the tank call.
//!
//! # Energies reported ([`Diagnostics`])
//!
//! Per level: `T_i` (kinetic, from the hierarchy), `V_i` (at `x̂_i` where the
//! level has a tank, else at `x_i`; on level 1 under a tank policy in `step`
//! the share `σ_1 V_1` its spring holds, docs/tanks.md §9), the local tank energy `E_i`, the storage
//! `S_i = T_i + V_i + E_i`, the port power `q̇ᵀ τ_i^p`, the potential rate
//! `V̇_i = G_iᵀ x̂̇_i` (or `G_iᵀ ẋ_i`) and `Ė_i`, so that the passivity
//! inequality (24) `V̇_i + Ė_i ≤ −q̇ᵀ τ_i^p` can be read off each cycle.
//! Totals add the global tank. Gravity is compensated and excluded.
//!
//! # When a cycle fails
//!
//! Any error (non-finite measurement, a model or task error, a singular
//! level, a failed damping design) leaves the controller state `(x̂, E)` and
//! the last good [`Output`] untouched, and no torque is produced. Firmware
//! should then command the safe fallback [`fallback_torque`] (gravity
//! compensation plus joint damping) for that cycle and keep calling
//! [`Controller::step`]: the controller resumes as soon as the data are valid.
//!
//! # Where each part lives
//!
//! | file | what it holds |
//! |---|---|
//! | `policy.rs` | [`Policy`] (which controller), [`Accounting`] (how `step` books the tanks) |
//! | `level.rs` | [`TaskLevel`]: what one level holds (parameters, state `x̂_i`, tank, workspace) and its builders |
//! | `law.rs` | the per-level law: spring `V_i`, `G_i`, damping design `D_i`, `ŵ_i`, `p0_i`, `p1_i`, the clutch, `x̂̇_i` (14), `F_i` (16), `τ_i^p` |
//! | `booking.rs` | a level's measured booking over a period, `W_{i,k}`, `ΔV_i`, the kinetic leak (docs/tanks.md §9), and the commit of a step |
//! | `hold.rs` | the held `τ_μ`: its hold work `½ h² τ_μᵀ M⁻¹ τ_μ` and the compensation `τ_h = −(γ/h) M q̇` of `step` (docs/tanks.md §9) |
//! | `fade.rs` | fading levels out and in: modes, transfers, free-motion damping `τ_f`, undo (docs/singularities.md) |
//! | `state.rs` | the flat state `(x̂, E)`, its rates and switching functions (docs/tanks.md §7) |
//! | `limits.rs` | [`TorqueLimits`] and the priority-ordered scaling of `step` |
//! | `output.rs` | [`Output`], [`Diagnostics`], [`fallback_torque`] |
//! | `cycle.rs` | [`Controller`]: construction, `evaluate`, `step`, and the law of one cycle, `τ = g + τ_μ + Σ τ_i^p (+ τ_f)` |
//! | `protocol.rs` | [`ControlLevels`]: the one walk over a tuple of levels |

mod booking;
mod cycle;
mod fade;
mod hold;
mod law;
mod level;
mod limits;
mod output;
mod policy;
mod protocol;
mod state;

pub use cycle::Controller;
pub use level::TaskLevel;
pub use limits::TorqueLimits;
pub use output::{fallback_torque, Diagnostics, GlobalDiagnostics, LevelDiagnostics, Output};
pub use policy::{Accounting, Policy};
pub use protocol::ControlLevels;

use booking::{Booking, LevelBooking};
use fade::LevelFade;
use law::{LawContext, LevelLaw};
use state::LevelState;

/// Maximal number of levels of a controller (the diagnostics are stored inline).
pub const MAX_LEVELS: usize = 8;

/// Most switching functions one level reports (its share of [`Controller::switching`]):
/// three of a local tank, one of its spring and one of its fade band.
pub const MAX_LEVEL_SWITCHES: usize = 5;

/// Bound on the number of switching functions of a controller
/// ([`Controller::switching`]): [`MAX_LEVEL_SWITCHES`] per level and three of
/// the global tank.
pub const MAX_SWITCHES: usize = MAX_LEVEL_SWITCHES * MAX_LEVELS + 3;

use crate::linalg::check_finite;

#[cfg(test)]
mod tests;
