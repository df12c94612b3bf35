//! The one error type of the crate.
//!
//! Every fallible operation of `phic` returns [`Error`]. It is `Copy`, carries
//! no heap data, and names the place of the fault (the level, the field, the
//! joint) so that firmware can log it with one `defmt` call.

use core::fmt;

/// A field of a parameter set that failed validation (see [`Error::InvalidParameter`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Field {
    /// Lower tank threshold `E^min` (must satisfy `0 ≤ E^min < E^max`).
    TankMin,
    /// Upper tank limit `E^max`.
    TankMax,
    /// Initial tank energy `E^init` (must satisfy `0 ≤ E^init ≤ E^max`).
    TankInit,
    /// Width `δ` of the smooth clutch ramp (must be `≥ 0`).
    ClutchWidth,
    /// Spring stiffness `K_i` (symmetric positive (semi-)definite, finite).
    Stiffness,
    /// Damping `D_i` (symmetric positive definite) or damping ratio `ζ > 0`.
    Damping,
    /// Drift-compensation gain `K_P,i` (symmetric positive definite).
    DriftGain,
    /// Control period `h > 0`.
    Period,
    /// A reference (desired task value `x_i^d`).
    Reference,
    /// A task description (selection index out of range, bad frame, ...).
    Task,
    /// A kinematic-tree joint axis (must be a unit vector).
    JointAxis,
    /// A kinematic-tree parent index (must precede the body: topological order).
    Parent,
    /// A body's mass or rotational inertia.
    Inertia,
    /// A placement, centre of mass or gravity vector.
    Geometry,
    /// The number of levels or their dimensions.
    Dimensions,
}

/// Which input of a computation was not finite.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Quantity {
    /// Joint positions `q`.
    Position,
    /// Joint velocities `q̇`.
    Velocity,
    /// Mass matrix `M(q)`.
    MassMatrix,
    /// Coriolis matrix `C(q, q̇)`.
    Coriolis,
    /// Gravity torque `g(q)`.
    Gravity,
    /// A task Jacobian `J_i` or its derivative `J̇_i` (level given separately).
    Jacobian,
    /// Task coordinates `x_i`.
    TaskCoordinates,
    /// Controller internal state (`x̂_i` or a tank energy).
    ControllerState,
    /// A computed torque (overflow of intermediate results).
    Torque,
}

/// Everything that can go wrong in `phic`.
///
/// Levels are numbered from 1 (highest priority) as in the paper.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// An input was NaN or infinite.
    NonFinite(Quantity),
    /// The mass matrix `M(q)` is not symmetric positive definite (Cholesky failed).
    MassMatrixNotPositiveDefinite,
    /// Level `level` (above the last) has a singular or conflicting task:
    /// `J̄_i M⁻¹ J̄_iᵀ` is not positive definite, so `Λ_i` does not exist.
    SingularLevel {
        /// The level, counted from 1.
        level: u8,
    },
    /// The task dimensions add up to less than the number of joints
    /// (`Σ m_i < n`): some joints would be neither controlled nor damped.
    Underdetermined {
        /// `Σ m_i`.
        task_dims: u16,
        /// `n`.
        joints: u16,
    },
    /// A parameter failed validation at construction.
    InvalidParameter {
        /// The level it belongs to (0 for parameters that belong to no level).
        level: u8,
        /// The offending field.
        field: Field,
    },
    /// A level above the last needs `J̇_i`, but its task cannot provide it.
    MissingJacobianDerivative {
        /// The level, counted from 1.
        level: u8,
    },
    /// A level with an energy tank needs Euclidean task coordinates
    /// (`x̂_i` is integrated in `R^{m_i}`), but its task lives on a manifold.
    TankOnManifold {
        /// The level, counted from 1.
        level: u8,
    },
    /// A modal damping design did not converge within its fixed iteration cap.
    DampingDesign {
        /// The level, counted from 1.
        level: u8,
    },
    /// A frame or body index is out of range for the model.
    UnknownFrame,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NonFinite(q) => write!(f, "non-finite input: {q:?}"),
            Error::MassMatrixNotPositiveDefinite => {
                f.write_str("mass matrix is not symmetric positive definite")
            }
            Error::SingularLevel { level } => write!(
                f,
                "level {level} is singular: J̄ M⁻¹ J̄ᵀ is not positive definite"
            ),
            Error::Underdetermined { task_dims, joints } => write!(
                f,
                "task dimensions add up to {task_dims} < {joints} joints: some joints stay uncontrolled"
            ),
            Error::InvalidParameter { level, field } => {
                write!(f, "invalid parameter {field:?} on level {level}")
            }
            Error::MissingJacobianDerivative { level } => write!(
                f,
                "level {level} is above the last but its task provides no J̇"
            ),
            Error::TankOnManifold { level } => write!(
                f,
                "level {level} has a tank but its task coordinates are not Euclidean"
            ),
            Error::DampingDesign { level } => {
                write!(f, "modal damping design did not converge on level {level}")
            }
            Error::UnknownFrame => f.write_str("frame or body index out of range"),
        }
    }
}

impl core::error::Error for Error {}
