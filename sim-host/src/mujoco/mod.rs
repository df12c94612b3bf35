//! Contact on MuJoCo: phic's firmware path in the loop with a physics engine
//! nobody here wrote (docs/contact.md).
//!
//! - [`mjcf`]: MJCF from a phic [`phic::model::TreeDesc`] plus the contact
//!   geometry (always built: plain text);
//! - `engine` (feature `mujoco`): the MuJoCo model, held torques, the work of
//!   every force per MuJoCo step;
//! - `contact` (feature `mujoco`): the contact scenarios, the co-simulation
//!   loop (the controller's `step` at its rate, MuJoCo in sub-steps), the
//!   dynamics cross-check, CSV, JSON and plots.

#[cfg(feature = "mujoco")]
pub mod contact;
#[cfg(feature = "mujoco")]
pub mod engine;
pub mod mjcf;
#[cfg(feature = "mujoco")]
pub mod plot;
