//! The Franka Emika Panda of `data/panda.urdf` (from `example-robot-data`
//! 6.0.0, meshes removed; Apache-2.0, see `data/LICENSE-panda_description`),
//! reduced to its seven arm joints.
//!
//! ```
//! let robot = phic_urdf::panda::load()?;
//! assert_eq!(robot.joint_names()[6], "panda_joint7");
//! let model = robot.model::<f32>()?;
//! # let _ = model;
//! # Ok::<(), phic_urdf::UrdfError>(())
//! ```

use phic::model::FrameId;

use crate::{Options, Robot, UrdfError};

/// The URDF document.
pub const URDF: &str = include_str!("../data/panda.urdf");

/// Frame of the hand (`panda_hand`: the flange, 0.107 m beyond link 7,
/// turned by −π/4 about its `z`).
pub const HAND: FrameId = FrameId(0);
/// Frame of the elbow (`panda_link4`).
pub const ELBOW: FrameId = FrameId(1);

/// Franka's home posture `(0, −π/4, 0, −3π/4, 0, π/2, π/4)` (rad): hand
/// pointing down in front of the base.
pub const Q_HOME: [f64; 7] = [
    0.0,
    -core::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * core::f64::consts::FRAC_PI_4,
    0.0,
    core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_4,
];

/// The options of [`load`]: both finger joints locked at `finger` (m, each
/// finger's opening, `0 … 0.04`), frames [`HAND`] and [`ELBOW`], gravity
/// `−9.81 m/s²` along `z`.
pub fn options(finger: f64) -> Options {
    Options {
        lock: vec![
            ("panda_finger_joint1".into(), finger),
            ("panda_finger_joint2".into(), finger),
        ],
        frames: vec!["panda_hand".into(), "panda_link4".into()],
        ..Options::default()
    }
}

/// The Panda with the fingers locked half open (0.02 m each).
pub fn load() -> Result<Robot<7, 2>, UrdfError> {
    crate::load(URDF, &options(0.02))
}
