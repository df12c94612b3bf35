//! The one error type of the crate.
//!
//! Every fallible operation of `phic` returns [`Error`]. It is `Copy`, carries
//! no heap data, and names the place of the fault (the level, the field, the
//! joint) so that firmware can log it with one `defmt` call.

use core::fmt;

/// Where a parameter that failed validation belongs (see [`Error::InvalidParameter`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Site {
    /// A part checked on its own, before a controller placed it (a spring,
    /// a damping design, a task, tank parameters): the caller knows where
    /// it goes. [`Error::at_level`] places it.
    Part,
    /// Level `i` of a controller, counted from 1 (highest priority).
    Level(u8),
    /// The global tank of [`crate::controller::Policy::GlobalTank`].
    GlobalTank,
    /// The controller as a whole (its period, the length of a state vector).
    Controller,
    /// Body (and joint) `k` of a kinematic tree, counted from 0 in the order
    /// of the description.
    Body(u16),
    /// A frame of a kinematic tree, counted from 0.
    Frame(u16),
    /// A kinematic tree as a whole (its gravity vector).
    Model,
    /// Joint `j` of a robot, counted from 0 (a joint-limit barrier).
    Joint(u16),
    /// A momentum observer ([`crate::observer::MomentumObserver`]).
    Observer,
}

impl fmt::Display for Site {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Site::Part => f.write_str("a part not yet placed in a controller"),
            Site::Level(i) => write!(f, "level {i}"),
            Site::GlobalTank => f.write_str("the global tank"),
            Site::Controller => f.write_str("the controller"),
            Site::Body(k) => write!(f, "body {k}"),
            Site::Frame(k) => write!(f, "frame {k}"),
            Site::Model => f.write_str("the model"),
            Site::Joint(j) => write!(f, "joint {j}"),
            Site::Observer => f.write_str("the momentum observer"),
        }
    }
}

/// A field of a parameter set that failed validation (see [`Error::InvalidParameter`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Field {
    /// Lower tank threshold `E^min` (must satisfy `0 ≤ E^min < E^max`).
    TankMin,
    /// Upper tank limit `E^max`.
    TankMax,
    /// Initial tank energy `E^init` (must satisfy `0 ≤ E^init ≤ E^max`).
    TankInit,
    /// Width `δ` of the smooth clutch ramp (must satisfy `0 ≤ δ ≤ E^max − E^min`:
    /// a wider ramp would keep `β < 1` even with a full tank).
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
    /// A local tank where none may be: on level 1 without a fade band, or
    /// under a policy other than [`crate::controller::Policy::LocalTanks`]
    /// (missing under it: also this field).
    LocalTank,
    /// The fade band of a level (`0 < c_off < c_on ≤ 1`, finite; not on the
    /// last level, docs/singularities.md).
    Fade,
    /// A per-joint torque limit (finite, ≥ 0; N·m or N).
    TorqueLimit,
    /// A per-joint torque slew limit (finite, ≥ 0; N·m/s or N/s).
    SlewLimit,
    /// The bounds of a joint-limit barrier (`q_min < q_max`, not NaN; a
    /// bound may be infinite on its own side).
    JointLimit,
    /// The zone width `δ` of a joint-limit barrier (finite, `> 0`,
    /// `2δ ≤ q_max − q_min`).
    BarrierZone,
    /// The stiffness `k` of a joint-limit barrier (finite, ≥ 0; N·m/rad).
    BarrierStiffness,
    /// The damping `d` of a joint-limit barrier (finite, ≥ 0; N·m·s/rad).
    BarrierDamping,
    /// The gain `K_O` of a momentum observer (`> 0`, `∞` allowed; 1/s).
    ObserverGain,
    /// The dead band `θ` of a momentum observer (finite, `≥ 0`; N·m, N).
    ObserverThreshold,
}

/// Which input of a computation was not finite.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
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
    /// An energy of the balance (a level's kinetic or potential energy, a
    /// tank, the total storage) overflowed while the torque stayed finite.
    Energy,
    /// The external joint torque `τ_ext` given to
    /// [`Controller::step_with_external`](crate::controller::Controller::step_with_external).
    ExternalTorque,
    /// The torque held over the last period, given to
    /// [`MomentumObserver::update`](crate::observer::MomentumObserver::update).
    AppliedTorque,
}

/// Everything that can go wrong in `phic`.
///
/// Levels are numbered from 1 (highest priority) as in the paper.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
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
        /// Where it belongs.
        site: Site,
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
    /// Results of an evaluation were requested ([`crate::controller::Controller::rates`]),
    /// but the last evaluation failed, or the state changed since.
    NotEvaluated,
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
            Error::InvalidParameter { site, field } => {
                write!(f, "invalid {} of {site}", field.describe())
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
            Error::NotEvaluated => f.write_str(
                "no successful evaluation at the current state (the last one failed, or the state changed since)",
            ),
        }
    }
}

impl core::error::Error for Error {}

impl Error {
    /// Places an error of a part built on its own ([`Site::Part`], or a
    /// [`Error::DampingDesign`] of level 0) on level `level`; other errors
    /// pass unchanged. Builders that know where a part goes (the presets of
    /// [`crate::paper`]) use it so that errors name the level.
    pub fn at_level(self, level: u8) -> Self {
        match self {
            Error::InvalidParameter {
                site: Site::Part,
                field,
            } => Error::InvalidParameter {
                site: Site::Level(level),
                field,
            },
            Error::DampingDesign { level: 0 } => Error::DampingDesign { level },
            other => other,
        }
    }

    /// Places an error of a part ([`Site::Part`]) on `site`; other errors
    /// pass unchanged.
    pub fn at(self, site: Site) -> Self {
        match self {
            Error::InvalidParameter {
                site: Site::Part,
                field,
            } => Error::InvalidParameter { site, field },
            other => other,
        }
    }
}

impl Field {
    /// What the field is, in words (with its symbol).
    pub fn describe(&self) -> &'static str {
        match self {
            Field::TankMin => "tank threshold E^min (0 ≤ E^min < E^max)",
            Field::TankMax => "tank limit E^max (finite, > 0)",
            Field::TankInit => "tank energy E^init (0 ≤ E^init ≤ E^max)",
            Field::ClutchWidth => "clutch ramp width δ (0 ≤ δ ≤ E^max − E^min)",
            Field::Stiffness => "stiffness K (finite, symmetric positive definite)",
            Field::Damping => "damping D (finite, symmetric positive definite) or ratio ζ > 0",
            Field::DriftGain => "drift gain K_P (finite, symmetric positive definite)",
            Field::Period => "control period h (finite, > 0)",
            Field::Reference => "reference x^d (finite)",
            Field::Task => "task description",
            Field::JointAxis => "joint axis (unit vector)",
            Field::Parent => "parent index (must precede the body)",
            Field::Inertia => "mass or rotational inertia",
            Field::Geometry => "placement, centre of mass or gravity vector",
            Field::Dimensions => "dimensions",
            Field::LocalTank => {
                "local tank (only under Policy::LocalTanks, on level 1 only with a fade band)"
            }
            Field::Fade => "fade band (0 < c_off < c_on <= 1, not on the last level)",
            Field::TorqueLimit => "torque limit (finite, ≥ 0)",
            Field::SlewLimit => "torque slew limit (finite, ≥ 0)",
            Field::JointLimit => "joint-limit bounds (q_min < q_max, not NaN)",
            Field::BarrierZone => "barrier zone width δ (finite, > 0, 2δ ≤ q_max − q_min)",
            Field::BarrierStiffness => "barrier stiffness k (finite, ≥ 0)",
            Field::BarrierDamping => "barrier damping d (finite, ≥ 0)",
            Field::ObserverGain => "observer gain K_O (> 0, ∞ allowed)",
            Field::ObserverThreshold => "observer dead band θ (finite, ≥ 0)",
        }
    }
}
