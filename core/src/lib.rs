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
//! Data flows one way: [`model`] (rigid-body terms `M`, `C`, `g`) →
//! [`hierarchy`] (projectors, `J̄_i`, `Λ_i`, `τ_μ`) → [`task`] forces and
//! [`tank`]s → [`controller`].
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
//! - `std`: nothing but the `std` link (the error type implements
//!   `core::error::Error` either way).
//! - `defmt`: derives `defmt::Format` on the public types.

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
