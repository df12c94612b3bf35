//! Scenarios as data: the TOML files in `sim-host/scenarios/`, embedded in the
//! binary, with file overrides (`--config`) and `--set key=value` overrides.

use anyhow::{anyhow, bail, Context, Result};
use phic::paper::{JustinParams, PlanarParams, TankSpec};
use serde::{Deserialize, Serialize};

/// The embedded planar scenario (Sect. V-A, Table I).
pub const PLANAR_TOML: &str = include_str!("../scenarios/planar.toml");
/// The embedded Justin-like scenario (Sect. V-B).
pub const JUSTIN_TOML: &str = include_str!("../scenarios/justin.toml");

/// Names of the shipped scenarios.
pub const SCENARIOS: [&str; 2] = ["planar", "justin"];

/// How the closed loop is integrated.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Plant and controller state integrated together (DOPRI5 with error
    /// control and events at the law's switches), the law evaluated in every stage.
    Continuous,
    /// The firmware law (`step`) once per period, torques held, plant in RK4 sub-steps.
    Sampled,
}

/// How gravity is compensated.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Gravity {
    /// Exactly, inside the plant: the plant receives `τ − g` without gravity
    /// (in sampled mode: the held `τ − g(q_k)`, and the exact `g(q)` cancels inside the sub-steps).
    Exact,
    /// The held torque contains `g(q_k)` of the sample (sampled mode only differs).
    Sampled,
}

/// A tank as plain numbers \[J\].
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tank {
    /// `E^init`.
    pub init: f64,
    /// `E^min`.
    pub min: f64,
    /// `E^max`.
    pub max: f64,
}

impl From<Tank> for TankSpec {
    fn from(t: Tank) -> Self {
        TankSpec {
            init: t.init,
            min: t.min,
            max: t.max,
        }
    }
}

/// External joint-torque pulse `τ_ext,j = torque` for `start ≤ t < start + length`.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pulse {
    /// Joint index (0-based).
    pub joint: usize,
    /// Start time \[s\].
    pub start: f64,
    /// Length \[s\].
    pub length: f64,
    /// Torque \[N·m\] or force \[N\].
    pub torque: f64,
}

/// Table I as scenario data (fields of [`PlanarParams`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanarSection {
    /// Level 1 goal: TCP `x, y` \[m\].
    pub tcp_goal: [f64; 2],
    /// Level 2 goal \[rad\].
    pub orientation_goal: f64,
    /// Level 3 goal \[rad\].
    pub q2_goal: f64,
    /// Level 4 goal \[m\].
    pub q1_goal: f64,
    /// Level 5 bound.
    pub manipulability_min: f64,
    /// `K_i`, levels 1–5.
    pub stiffness: [f64; 5],
    /// `D_i`, levels 1–5.
    pub damping: [f64; 5],
    /// `K_P,i`, levels 2–5.
    pub drift_gain: [f64; 4],
    /// Clutch ramp `δ` \[J\].
    pub clutch_ramp: f64,
    /// Local tanks, levels 2–5.
    pub tanks: [Tank; 4],
    /// Global tank.
    pub global_tank: Tank,
}

impl PlanarSection {
    /// The core parameters.
    pub fn params(&self) -> PlanarParams {
        PlanarParams {
            tcp_goal: self.tcp_goal,
            orientation_goal: self.orientation_goal,
            q2_goal: self.q2_goal,
            q1_goal: self.q1_goal,
            manipulability_min: self.manipulability_min,
            stiffness: self.stiffness,
            damping: self.damping,
            drift_gain: self.drift_gain,
            tanks: self.tanks.map(Into::into),
            global_tank: self.global_tank.into(),
            clutch_ramp: self.clutch_ramp,
        }
    }
}

/// Sect. V-B as scenario data (fields of [`JustinParams`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JustinSection {
    /// \[N/m\].
    pub hand_translation_stiffness: f64,
    /// \[N·m/rad\].
    pub hand_rotation_stiffness: f64,
    /// \[N·m/rad\].
    pub torso_stiffness: [f64; 3],
    /// \[N·m/rad\].
    pub arm_stiffness: f64,
    /// `ζ`.
    pub damping_ratio: f64,
    /// `K_P,2`, `K_P,3`.
    pub drift_gain: [f64; 2],
    /// Clutch ramp `δ` \[J\].
    pub clutch_ramp: f64,
    /// Local tanks, levels 2–3.
    pub tanks: [Tank; 2],
    /// Global tank.
    pub global_tank: Tank,
}

impl JustinSection {
    /// The core parameters.
    pub fn params(&self) -> JustinParams {
        JustinParams {
            hand_translation_stiffness: self.hand_translation_stiffness,
            hand_rotation_stiffness: self.hand_rotation_stiffness,
            torso_stiffness: self.torso_stiffness,
            arm_stiffness: self.arm_stiffness,
            damping_ratio: self.damping_ratio,
            drift_gain: self.drift_gain,
            tanks: self.tanks.map(Into::into),
            global_tank: self.global_tank.into(),
            clutch_ramp: self.clutch_ramp,
        }
    }
}

/// A reference step of the Justin scenario (offsets from the initial posture).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// Time of the step \[s\].
    pub time: f64,
    /// Left hand position offset \[m\] (world frame).
    pub left_hand: [f64; 3],
    /// Right hand position offset \[m\].
    pub right_hand: [f64; 3],
    /// Torso joint offsets \[rad\].
    pub torso: [f64; 3],
}

/// A complete scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// `planar` or `justin`.
    pub scenario: String,
    /// Simulated time \[s\].
    pub duration: f64,
    /// Control rate \[Hz\] (continuous mode: the output grid).
    pub rate: f64,
    /// Integration mode.
    pub mode: Mode,
    /// Continuous mode: relative tolerance of the integrator.
    #[serde(default = "default_rtol")]
    pub rtol: f64,
    /// Continuous mode: absolute tolerance of the integrator (state units).
    #[serde(default = "default_atol")]
    pub atol: f64,
    /// Continuous mode: most integrator steps per control period.
    #[serde(default = "default_max_steps")]
    pub max_steps: usize,
    /// Continuous mode: smallest integrator step \[s\].
    #[serde(default = "default_min_step")]
    pub min_step: f64,
    /// Plant RK4 sub-steps per period (sampled mode).
    pub substeps: usize,
    /// Gravity compensation.
    pub gravity: Gravity,
    /// Time between CSV rows \[s\].
    pub record_every: f64,
    /// Derive the tanks from a classical run (SPEC §7).
    pub derive_tanks: bool,
    /// Initial configuration (at rest).
    pub q0: Vec<f64>,
    /// External joint-torque pulses.
    #[serde(default)]
    pub pulses: Vec<Pulse>,
    /// Planar parameters.
    #[serde(default)]
    pub planar: Option<PlanarSection>,
    /// Justin parameters.
    #[serde(default)]
    pub justin: Option<JustinSection>,
    /// Justin reference steps.
    #[serde(default)]
    pub steps: Vec<Step>,
}

fn default_rtol() -> f64 {
    crate::sim::SimOptions::RTOL
}

fn default_atol() -> f64 {
    crate::sim::SimOptions::ATOL
}

fn default_max_steps() -> usize {
    crate::sim::SimOptions::MAX_STEPS
}

fn default_min_step() -> f64 {
    crate::sim::SimOptions::MIN_STEP
}

/// The embedded TOML text of a scenario name.
pub fn embedded(name: &str) -> Result<&'static str> {
    match name {
        "planar" => Ok(PLANAR_TOML),
        "justin" => Ok(JUSTIN_TOML),
        other => bail!(
            "unknown scenario `{other}` (known: {})",
            SCENARIOS.join(", ")
        ),
    }
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Parses a `key=value` override (dotted keys, TOML values; a bare word is a string).
fn set(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let (key, value) = assignment
        .split_once('=')
        .ok_or_else(|| anyhow!("--set expects key=value, got `{assignment}`"))?;
    let key = key.trim();
    let value = value.trim();
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.into()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    let Some((last, path)) = parts.split_last() else {
        bail!("--set: empty key");
    };
    let mut t = table;
    for p in path {
        let entry = t
            .entry((*p).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| anyhow!("--set {key}: `{p}` is not a table"))?;
    }
    t.insert((*last).to_string(), parsed);
    Ok(())
}

impl Scenario {
    /// Loads scenario `name` with an optional override file and `key=value` overrides.
    pub fn load(name: &str, config: Option<&std::path::Path>, sets: &[String]) -> Result<Self> {
        let mut table: toml::Table = embedded(name)?
            .parse()
            .context("embedded scenario does not parse")?;
        if let Some(path) = config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config `{}`", path.display()))?;
            let over: toml::Table = text
                .parse()
                .with_context(|| format!("config `{}` is not valid TOML", path.display()))?;
            merge(&mut table, over);
        }
        for s in sets {
            set(&mut table, s)?;
        }
        let sc: Scenario = table
            .try_into()
            .context("invalid scenario (check field names and types)")?;
        sc.validate()?;
        Ok(sc)
    }

    /// Checks ranges and dimensions.
    pub fn validate(&self) -> Result<()> {
        let n = match self.scenario.as_str() {
            "planar" => {
                if self.planar.is_none() {
                    bail!("scenario planar needs a [planar] table");
                }
                6
            }
            "justin" => {
                if self.justin.is_none() {
                    bail!("scenario justin needs a [justin] table");
                }
                17
            }
            other => bail!("unknown scenario kind `{other}`"),
        };
        if self.q0.len() != n {
            bail!(
                "q0 has {} entries, the {} model has {n} joints",
                self.q0.len(),
                self.scenario
            );
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            bail!("duration must be a positive number of seconds");
        }
        if !(self.rate.is_finite() && self.rate > 0.0) {
            bail!("rate must be a positive number of Hz");
        }
        if !(self.rtol.is_finite() && self.rtol > 0.0 && self.rtol < 1.0) {
            bail!("rtol must be in (0, 1)");
        }
        if !(self.atol.is_finite() && self.atol > 0.0) {
            bail!("atol must be positive");
        }
        if self.max_steps == 0 {
            bail!("max_steps must be at least 1");
        }
        if !(self.min_step.is_finite() && self.min_step > 0.0 && self.min_step < self.period()) {
            bail!("min_step must be positive and below the control period");
        }
        if self.substeps == 0 {
            bail!("substeps must be at least 1");
        }
        if !(self.record_every.is_finite() && self.record_every > 0.0) {
            bail!("record_every must be positive");
        }
        if !self.q0.iter().all(|v| v.is_finite()) {
            bail!("q0 must be finite");
        }
        for p in &self.pulses {
            if p.joint >= n {
                bail!("pulse joint {} out of range (0..{n})", p.joint);
            }
        }
        Ok(())
    }

    /// Control period `h = 1 / rate` \[s\].
    pub fn period(&self) -> f64 {
        1.0 / self.rate
    }
}
