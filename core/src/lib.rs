#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]
//! # phic — passive hierarchical impedance control
//!
//! A `no_std`, allocation-free implementation of Dietrich et al., "Passive
//! Hierarchical Impedance Control Via Energy Tanks" (IEEE RA-L 2017): a
//! torque-controlled redundant robot executes several tasks in strict priority
//! (null-space hierarchy with dynamic decoupling) without generating energy,
//! thanks to energy tanks on the lower-priority levels.
//!
//! Data flows one way, and each equation of the math documentation (docs/README.md) lives in one module:
//!
//! | module | what it holds | docs |
//! |---|---|---|
//! | [`model`] | robot-model traits; kinematic tree with CRBA, Coriolis matrix, RNEA; planar and Justin-like models | model.md |
//! | [`hierarchy`] | projectors `P_i`, `J̄_i`, `Λ_i`, `Z_i`, `κ_i`, `w_i`, `T_i`, exact `J̄̇_i`, `τ_μ` | hierarchy.md |
//! | [`task`] | tasks (`x_i`, `J_i`, `J̇_i`), springs (potentials), damping designs | tasks.md |
//! | [`tank`] | clutch `β`, valve `α`, continuous and discrete tank law | tanks.md |
//! | [`barrier`] | passive joint-limit barrier `τ_b = −∂V_b/∂q − D(q) q̇` | joint_limits.md |
//! | [`observer`] | generalized-momentum observer of `τ_ext`, for a firmware without torque sensing | observer.md |
//! | [`controller`] | `τ = g + τ_μ + Σ τ_i^p`, the three policies, diagnostics | tasks.md, tanks.md |
//! | [`paper`] | Table I and Sect. V-B as ready-made controllers | experiments.md |
//! | [`linalg`] | bounded symmetric eigen-decomposition | — |
//! | [`error`] | the one error type | — |
//!
//! ## Example: the paper's planar set-up at 1 kHz
//!
//! ```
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
//!     // (gravity of the last good cycle, joint damping 1 N·m·s/rad).
//!     Err(_) => controller.fallback_torque(&qd, 1.0),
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
//! docs/hierarchy.md §2 only passes `n × n` matrices and `n`-vectors from one level to the
//! next, so the tuple ([`hierarchy::LevelSet`], [`controller::ControlLevels`])
//! is walked through object-safe per-level traits whose methods only take
//! `N`-sized arguments (crate-internal: both tuple traits are sealed). This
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
//! - `testing`: the `testing` module, the reproducible random generator
//!   of the tests and of the simulator's campaigns (not used by the
//!   controller).
//!
//! ## Guarantees
//!
//! No heap, no panics on data (bad input gives an [`Error`] and leaves the
//! controller state as it was), bounded work per cycle (every iteration has a
//! fixed cap), no `unsafe`.

#[cfg(any(feature = "std", test))]
extern crate std;

pub mod barrier;
pub mod controller;
pub mod error;
pub mod hierarchy;
pub mod linalg;
pub mod model;
pub mod observer;
pub mod paper;
pub mod tank;
pub mod task;
#[cfg(any(test, feature = "testing"))]
pub mod testing;

pub use error::Error;

/// The scalar type of all computations: `f32` or `f64`.
pub trait Real: nalgebra::RealField + Copy + Default {
    /// `(sin x, cos x)` of a joint angle, the one transcendental function of
    /// every kinematic pass.
    ///
    /// For `f64` this is `libm`'s `sin_cos`. For `f32` it is a
    /// single-precision routine ([`sin_cos_f32`]): `libm`'s `sinf`/`cosf`
    /// work in `f64` internally, which a Cortex-M4F emulates in software
    /// (about 2 000 instructions per call there).
    fn joint_sin_cos(self) -> (Self, Self) {
        self.sin_cos()
    }
}

impl Real for f32 {
    fn joint_sin_cos(self) -> (f32, f32) {
        sin_cos_f32(self)
    }
}
impl Real for f64 {}

/// `(sin x, cos x)` in single precision: Cody–Waite reduction by `π/2`
/// (three-part constant, exact for `|x| < 2¹⁵`), then Taylor polynomials of
/// degree 9 (sin) and 10 (cos) on `|r| ≤ π/4`, whose truncation error
/// (< 2·10⁻⁹) is below `f32` rounding; the result is within a few ulp of the
/// correctly rounded value. Larger or non-finite `x` fall back to `libm`.
pub fn sin_cos_f32(x: f32) -> (f32, f32) {
    const TWO_OVER_PI: f32 = core::f32::consts::FRAC_2_PI;
    const P1: f32 = 1.570_312_5;
    const P2: f32 = 4.837_513e-4;
    const P3: f32 = 7.549_79e-8;
    if !x.is_finite() || x.abs() >= 32_768.0 {
        return (libm::sinf(x), libm::cosf(x));
    }
    let k = libm::roundf(x * TWO_OVER_PI);
    let r = ((x - k * P1) - k * P2) - k * P3;
    let r2 = r * r;
    let s = r
        * (1.0
            + r2 * (-1.0 / 6.0
                + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5_040.0 + r2 * (1.0 / 362_880.0)))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    // k is an integer below 2¹⁵ in magnitude, so the cast is exact.
    match (k as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    /// The single-precision `sin_cos` is within 3 ulp-scale (2.5e-7 absolute)
    /// of the `f64` values over the whole reduced range and beyond.
    #[test]
    fn sin_cos_f32_matches_f64() {
        let mut worst: f64 = 0.0;
        for i in -2_000_000..=2_000_000 {
            let x = i as f32 * 1e-4 * 1.618_034;
            let (s, c) = super::sin_cos_f32(x);
            let xd = f64::from(x);
            worst = worst
                .max((f64::from(s) - xd.sin()).abs())
                .max((f64::from(c) - xd.cos()).abs());
        }
        assert!(worst < 2.5e-7, "max error {worst}");
        for x in [0.0f32, -0.0, 1e-30, 40_000.0, f32::NAN, f32::INFINITY] {
            let (s, c) = super::sin_cos_f32(x);
            assert_eq!(s.is_nan(), !x.is_finite());
            if x.is_finite() {
                assert!(
                    (f64::from(s) - f64::from(x).sin()).abs() < 1e-6
                        && (f64::from(c) - f64::from(x).cos()).abs() < 1e-6
                );
            }
        }
    }
}
