#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! # phic — passive hierarchical impedance control
//!
//! A `no_std`, allocation-free implementation of Dietrich et al., "Passive
//! Hierarchical Impedance Control Via Energy Tanks" (IEEE RA-L 2017): a
//! torque-controlled redundant robot executes several tasks in strict priority
//! (null-space hierarchy with dynamic decoupling) without generating energy,
//! thanks to energy tanks on the lower-priority levels.
//!
//! Data flows one way, and each equation of the SPEC lives in one module:
//!
//! | module | what it holds | SPEC |
//! |---|---|---|
//! | [`model`] | robot-model traits; kinematic tree with CRBA, Coriolis matrix, RNEA; planar and Justin-like models | §1, §6 |
//! | [`hierarchy`] | projectors `P_i`, `J̄_i`, `Λ_i`, `Z_i`, `κ_i`, `w_i`, `T_i`, exact `J̄̇_i`, `τ_μ` | §2, §3 |
//! | [`task`] | tasks (`x_i`, `J_i`, `J̇_i`), springs (potentials), damping designs | §4 |
//! | [`tank`] | clutch `β`, valve `α`, continuous and discrete tank law | §5 |
//! | [`controller`] | `τ = g + τ_μ + Σ τ_i^p`, the three policies, diagnostics | §4, §5 |
//! | [`paper`] | Table I and Sect. V-B as ready-made controllers | §7 |
//! | [`linalg`] | bounded symmetric eigen-decomposition | — |
//! | [`error`] | the one error type | — |
//!
//! ## Example: the paper's planar set-up at 1 kHz
//!
//! ```
//! use phic::controller::fallback_torque;
//! use phic::model::planar_arm;
//! use phic::paper::{planar_controller, planar_q0, Kind, PlanarParams};
//! use nalgebra::SVector;
//!
//! # fn main() -> Result<(), phic::Error> {
//! let model = planar_arm::<f32>()?;
//! let mut controller = planar_controller::<f32>(&PlanarParams::default(), Kind::LocalTanks, 1e-3)?;
//! let q = planar_q0::<f32>();
//! let qd = SVector::<f32, 6>::zeros();
//! controller.reset(&model, &q)?; // x̂_i = x_i(q), tanks at E^init
//! // Once per control period, with the measured q, q̇:
//! let torque = match controller.step(&model, &q, &qd) {
//!     Ok(out) => {
//!         let d = &out.diagnostics;
//!         assert!(d.levels()[1].tank.is_some()); // level 2 has a local tank
//!         out.torque
//!     }
//!     // Bad data or a singular hierarchy: state untouched, hold a safe torque.
//!     Err(_) => fallback_torque(&controller.dynamics().gravity, &qd, 1.0),
//! };
//! assert!(torque.iter().all(|t| t.is_finite()));
//! // A step command on level 3 (q_2), any cycle:
//! controller.levels_mut().2.set_reference(SVector::from([-0.3]))?;
//! # Ok(())
//! # }
//! ```
//!
//! ## Why const generics and a tuple of levels
//!
//! Every size is a const generic: `N` joints, and each level's task dimension
//! `M` is part of that level's type (`Level<T, N, M>`), so every matrix is a
//! stack-allocated `nalgebra::SMatrix` and no heap is needed. A hierarchy of
//! `r` levels of *different* dimensions is a tuple of levels. The recursion of
//! SPEC §2 only passes `n × n` matrices and `n`-vectors from one level to the
//! next, so the tuple is walked through an object-safe per-level trait
//! ([`hierarchy::LevelOps`]) whose methods only take `N`-sized arguments. This
//! works on stable Rust (no `generic_const_exprs`), gives each level its own
//! exact dimension, and costs one indirect call per level and cycle. The total
//! `Σ m_i ≥ n` is an associated constant of the tuple and is checked at compile
//! time when a controller is built; the rank conditions that no type can
//! express are checked at run time and return [`Error`].
//!
//! ## Scalars
//!
//! All code is generic over [`Real`], implemented for `f32` (firmware) and
//! `f64` (simulation); there is one code path for both.
//!
//! ## Features
//!
//! Gated here and nowhere else:
//!
//! - `std`: links `std` (nothing else changes; the error type implements
//!   `core::error::Error` either way).
//! - `defmt`: derives `defmt::Format` on the public types (errors,
//!   parameters, diagnostics, outputs, tasks, springs, levels).
//!
//! ## Guarantees
//!
//! No heap, no panics on data (bad input gives an [`Error`] and leaves the
//! controller state as it was), bounded work per cycle (every iteration has a
//! fixed cap), no `unsafe`.

#[cfg(any(feature = "std", test))]
extern crate std;

pub mod controller;
pub mod error;
pub mod hierarchy;
pub mod linalg;
pub mod model;
pub mod paper;
pub mod tank;
pub mod task;

pub use error::Error;

/// The scalar type of all computations: `f32` or `f64`.
pub trait Real: nalgebra::RealField + Copy + Default {}

impl Real for f32 {}
impl Real for f64 {}
