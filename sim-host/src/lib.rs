//! `phic-sim`: the host-side simulator of `phic`.
//!
//! - [`scenario`]: the paper's set-ups as TOML data (embedded), overrides;
//! - [`sim`]: closed-loop integration, continuous (plant and controller
//!   state together, error-controlled with events at the law's switches, the
//!   law in every stage) or sampled (the firmware `step` at its period,
//!   torques held, plant in RK4 sub-steps);
//! - [`integrator`]: Dormand–Prince 5(4) with dense output and event location;
//! - [`run`]: controllers, reference steps, derived tanks;
//! - [`output`]: CSV, summary figures and JSON;
//! - [`plot`]: the paper's figures as PNG and SVG;
//! - [`robot`]: the user's robot from a URDF file and a hierarchy template;
//! - [`campaign`]: the passivity campaign on random valid inputs;
//! - [`mujoco`]: contact scenarios on MuJoCo (feature `mujoco`, docs/contact.md);
//! - [`cli`]: the command line of the `phic-sim` binary.

pub mod campaign;
pub mod cli;
pub mod integrator;
pub mod mujoco;
pub mod output;
pub mod plot;
pub mod robot;
pub mod run;
pub mod scenario;
pub mod sim;
