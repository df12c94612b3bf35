//! Scenarios as data: the TOML files in `sim-host/scenarios/`, embedded in the
//! binary, with file overrides (`--config`) and `--set key=value` overrides.

use anyhow::{anyhow, bail, Context, Result};
use phic::paper::{FirstLevelFade, JustinParams, PandaParams, PlanarParams, TankSpec};
use serde::{Deserialize, Serialize};

/// The embedded planar scenario (Sect. V-A, Table I).
pub const PLANAR_TOML: &str = include_str!("../scenarios/planar.toml");
/// The embedded Justin-like scenario (Sect. V-B).
pub const JUSTIN_TOML: &str = include_str!("../scenarios/justin.toml");
/// The embedded Franka Panda scenario (`phic-urdf`, [`phic::paper::panda_controller`]).
pub const PANDA_TOML: &str = include_str!("../scenarios/panda.toml");

/// The base of a user's robot scenario (`--robot FILE.urdf --config
/// hierarchy.toml`; the `[robot]` table and `q0` come from the config).
pub const ROBOT_TOML: &str = include_str!("../scenarios/robot.toml");

/// Names of the shipped scenarios.
pub const SCENARIOS: [&str; 3] = ["planar", "justin", "panda"];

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

/// What the simulated firmware knows of the external torque when it books
/// a period (the scenario's `external_torque_known` and `observer_gain`).
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum ExternalTorque {
    /// Joint torque sensing: the exact mean of the period
    /// (`Controller::step_with_external`).
    Sensed,
    /// A momentum observer (`phic::observer`, set in the controller)
    /// estimates it from `(q, q̇)` and the held torque; `step` books the
    /// estimate beyond the dead band.
    Observed {
        /// `K_O` \[1/s\].
        gain: f64,
        /// The dead band `θ` \[N·m, N\].
        threshold: f64,
    },
    /// Nothing (`Controller::step`).
    Unknown,
}

impl ExternalTorque {
    /// How the controller is stepped, for summaries.
    pub fn describe(self) -> String {
        match self {
            Self::Sensed => {
                "Controller::step_with_external, told the period's mean external torque (torque sensing)"
                    .into()
            }
            Self::Observed { gain, threshold } => format!(
                "Controller::step with a momentum observer set, booking its estimate (K_O = {gain} 1/s, dead band {threshold} N·m; no torque sensing)"
            ),
            Self::Unknown => "Controller::step (no torque sensing, no observer)".into(),
        }
    }
}

/// How sampled mode books the tanks ([`phic::controller::Accounting`],
/// docs/tanks.md §9; continuous mode ignores it).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Accounting {
    /// Paper-faithful: explicit Euler of the tank, `E ← E + h Ė`.
    Euler,
    /// Measured port energy `W_{i,k} = (τ^p_{i,k})ᵀ Δq_k` and spring change.
    Port,
    /// Port plus the kinetic observer: the level storages never rise (default).
    #[default]
    Storage,
}

impl From<Accounting> for phic::controller::Accounting {
    fn from(a: Accounting) -> Self {
        match a {
            Accounting::Euler => Self::Euler,
            Accounting::Port => Self::Port,
            Accounting::Storage => Self::Storage,
        }
    }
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
    /// Fade band `[c_off, c_on]` of levels 2–4 (docs/singularities.md);
    /// absent: a singular level stops the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade: Option<[f64; 2]>,
    /// Fade band of level 1 (the TCP) with the drift gain and tank it then
    /// needs (docs/singularities.md §2, "Level 1"); absent: level 1 as in
    /// the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade_first: Option<FirstFade>,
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
            fade: self.fade,
            fade_first: self.fade_first.map(Into::into),
        }
    }
}

/// A fade band for level 1 with what it then needs (fields of
/// [`FirstLevelFade`]).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FirstFade {
    /// `[c_off, c_on]`.
    pub band: [f64; 2],
    /// `K_P,1` \[1/s\].
    pub drift_gain: f64,
    /// Level 1's local tank (local tanks only).
    pub tank: Tank,
}

impl From<FirstFade> for FirstLevelFade {
    fn from(f: FirstFade) -> Self {
        FirstLevelFade {
            band: f.band,
            drift_gain: f.drift_gain,
            tank: f.tank.into(),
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
    /// Fade band `[c_off, c_on]` of level 2 (docs/singularities.md);
    /// absent: a singular level stops the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade: Option<[f64; 2]>,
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
            fade: self.fade,
        }
    }
}

/// The Franka Panda scenario as data (fields of [`PandaParams`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PandaSection {
    /// Level 1 \[N/m\].
    pub hand_stiffness: f64,
    /// Level 2 \[N·m/rad\].
    pub elbow_stiffness: f64,
    /// Level 3, per joint \[N·m/rad\].
    pub posture_stiffness: f64,
    /// `ζ`.
    pub damping_ratio: f64,
    /// `K_P,2`, `K_P,3`.
    pub drift_gain: [f64; 2],
    /// Clutch ramp `δ` \[J\].
    pub clutch_ramp: f64,
    /// Fade band `[c_off, c_on]` of level 2 (docs/singularities.md);
    /// absent: a singular level stops the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade: Option<[f64; 2]>,
    /// Local tanks, levels 2–3.
    pub tanks: [Tank; 2],
    /// Global tank.
    pub global_tank: Tank,
}

impl PandaSection {
    /// The core parameters.
    pub fn params(&self) -> PandaParams {
        PandaParams {
            hand_stiffness: self.hand_stiffness,
            elbow_stiffness: self.elbow_stiffness,
            posture_stiffness: self.posture_stiffness,
            damping_ratio: self.damping_ratio,
            drift_gain: self.drift_gain,
            tanks: self.tanks.map(Into::into),
            global_tank: self.global_tank.into(),
            clutch_ramp: self.clutch_ramp,
            fade: self.fade,
        }
    }
}

/// A reference step (offsets from the initial posture): Justin uses
/// `left_hand`, `right_hand`, `torso`; the Panda `hand`, `elbow`. Entries
/// left out are 0; entries of the other scenario are rejected by
/// [`Scenario::validate`].
#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// Time of the step \[s\].
    pub time: f64,
    /// Justin: left hand position offset \[m\] (world frame).
    #[serde(default)]
    pub left_hand: [f64; 3],
    /// Justin: right hand position offset \[m\].
    #[serde(default)]
    pub right_hand: [f64; 3],
    /// Justin: torso joint offsets \[rad\].
    #[serde(default)]
    pub torso: [f64; 3],
    /// Panda: hand position offset \[m\] (world frame).
    #[serde(default)]
    pub hand: [f64; 3],
    /// Panda: elbow joint (`panda_joint4`) offset \[rad\].
    #[serde(default)]
    pub elbow: f64,
    /// Robot: orientation offset of the level-1 frame, a rotation vector
    /// \[rad\] in the world frame (`R_d = exp(rotation) R_0`).
    #[serde(default)]
    pub rotation: [f64; 3],
    /// Robot: offset of the level-2 joint \[rad or m\].
    #[serde(default)]
    pub joint: f64,
    /// Robot: offset of the level-2 point coordinate \[m\].
    #[serde(default)]
    pub point: f64,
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
    /// Sampled mode: how the tanks are booked.
    #[serde(default)]
    pub accounting: Accounting,
    /// Sampled mode: per-joint torque limits `|τ_j| ≤ τ_j^max` (N·m or N,
    /// including gravity compensation; empty: none). In a scenario file or
    /// `--set`, `torque_limits = "urdf"` takes the URDF's `effort` limits
    /// (robot and panda scenarios; [`Scenario::load`]).
    #[serde(default)]
    pub torque_limits: Vec<f64>,
    /// Sampled mode: per-joint slew limits (N·m/s or N/s; empty: none).
    #[serde(default)]
    pub slew_limits: Vec<f64>,
    /// The limits apply to `τ − g` (the gravity load carried elsewhere).
    #[serde(default)]
    pub limits_exclude_gravity: bool,
    /// Time between CSV rows \[s\].
    pub record_every: f64,
    /// Derive the tanks from a classical run (docs/experiments.md §1, "Deriving the tanks").
    pub derive_tanks: bool,
    /// Initial configuration (at rest).
    pub q0: Vec<f64>,
    /// External joint-torque pulses.
    #[serde(default)]
    pub pulses: Vec<Pulse>,
    /// Sampled mode: the firmware knows the external torque (joint torque
    /// sensing or an observer) and tells `step` the pulses' mean torque of
    /// each period (`Controller::step_with_external`, docs/tanks.md §9,
    /// "External work"); `false`: a firmware without, whose booking cannot
    /// tell a pulse's work from a hold error.
    #[serde(default = "default_true")]
    pub external_torque_known: bool,
    /// A firmware without torque sensing (`external_torque_known = false`)
    /// that estimates the external torque with a generalized-momentum
    /// observer of this gain `K_O` \[1/s\] (`phic::observer`, docs/observer.md;
    /// `inf`: the unfiltered period mean) and tells `step` its estimate;
    /// unset: it tells nothing.
    #[serde(default)]
    pub observer_gain: Option<f64>,
    /// The observer's dead band `θ` \[N·m, N\]: what is booked of its
    /// estimate is shrunk towards 0 by `θ` per joint, so that its error in
    /// free motion is not booked as external work (docs/observer.md).
    #[serde(default = "default_observer_threshold")]
    pub observer_threshold: f64,
    /// Planar parameters.
    #[serde(default)]
    pub planar: Option<PlanarSection>,
    /// Justin parameters.
    #[serde(default)]
    pub justin: Option<JustinSection>,
    /// Panda parameters.
    #[serde(default)]
    pub panda: Option<PandaSection>,
    /// The user's robot and hierarchy (`scenario = "robot"`, docs/robots.md).
    #[serde(default)]
    pub robot: Option<crate::robot::RobotSection>,
    /// Reference steps (Justin, Panda).
    #[serde(default)]
    pub steps: Vec<Step>,
    /// A passive joint-limit barrier (docs/joint_limits.md; none if absent).
    #[serde(default)]
    pub joint_limits: Option<JointLimits>,
}

/// `[joint_limits]`: a passive barrier near each joint bound (docs/joint_limits.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower bounds per joint (rad, m for a prismatic joint; `-inf`: none).
    /// Without `lower` and `upper`: the URDF's position limits (the robot
    /// and panda scenarios; [`Scenario::load`]).
    #[serde(default)]
    pub lower: Vec<f64>,
    /// Upper bounds per joint (`inf`: none).
    #[serde(default)]
    pub upper: Vec<f64>,
    /// Zone width `δ` inside each bound (rad or m).
    pub zone: f64,
    /// Stiffness `k` at the zone edge (N·m/rad or N/m).
    pub stiffness: f64,
    /// Damping `d` in the zone (N·m·s/rad or N·s/m).
    pub damping: f64,
}

fn default_rtol() -> f64 {
    crate::sim::SimOptions::RTOL
}

fn default_observer_threshold() -> f64 {
    0.01
}

fn default_true() -> bool {
    true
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
        "panda" => Ok(PANDA_TOML),
        "robot" => Ok(ROBOT_TOML),
        other => bail!(
            "unknown scenario `{other}` (known: {}; a robot of your own: --robot FILE.urdf \
             --config hierarchy.toml)",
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
    /// Loads scenario `name` with an optional override file and `key=value`
    /// overrides, and validates it.
    pub fn load(name: &str, config: Option<&std::path::Path>, sets: &[String]) -> Result<Self> {
        let sc = Self::load_unchecked(name, config, sets)?;
        sc.validate()?;
        Ok(sc)
    }

    /// [`Scenario::load`] without [`Scenario::validate`] (for further
    /// overrides before the check).
    pub fn load_unchecked(
        name: &str,
        config: Option<&std::path::Path>,
        sets: &[String],
    ) -> Result<Self> {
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
            // robot.urdf is relative to the file that names it.
            if let Some(toml::Value::String(u)) = table
                .get_mut("robot")
                .and_then(|r| r.as_table_mut())
                .and_then(|r| r.get_mut("urdf"))
            {
                let p = std::path::Path::new(u.as_str());
                if p.is_relative() {
                    if let Some(dir) = path.parent() {
                        *u = dir.join(p).display().to_string();
                    }
                }
            }
        }
        for s in sets {
            set(&mut table, s)?;
        }
        let efforts = match table.get("torque_limits") {
            Some(toml::Value::String(s)) if s == "urdf" => {
                table.remove("torque_limits");
                true
            }
            Some(toml::Value::String(s)) => {
                bail!("torque_limits = \"{s}\": a list of limits per joint, or \"urdf\"")
            }
            _ => false,
        };
        let mut sc: Scenario = table
            .try_into()
            .context("invalid scenario (check field names and types)")?;
        if efforts {
            sc.efforts_from_urdf()?;
        }
        sc.bounds_from_urdf()?;
        Ok(sc)
    }

    /// `torque_limits = "urdf"`: each movable joint's URDF `effort` limit
    /// (a joint without one is an error).
    fn efforts_from_urdf(&mut self) -> Result<()> {
        let what = "torque_limits = \"urdf\"";
        self.torque_limits = self
            .urdf_joints(what)?
            .iter()
            .map(|j| match j.limits.effort {
                e if e > 0.0 && e.is_finite() => Ok(e),
                e => Err(anyhow!(
                    "{what}: joint `{}` has effort = {e} in the URDF (no limit to take)",
                    j.name
                )),
            })
            .collect::<Result<_>>()?;
        Ok(())
    }

    /// The movable joints of the scenario's URDF (robot: `robot.urdf`; panda:
    /// the Panda URDF); `what` names the entry that needs them.
    fn urdf_joints(&self, what: &str) -> Result<Vec<phic_urdf::JointInfo>> {
        match (self.scenario.as_str(), self.robot.as_ref()) {
            ("robot", Some(r)) => Ok(r.parts()?.joints),
            ("panda", _) => Ok(phic_urdf::panda::load()
                .map_err(|e| anyhow!("panda URDF: {e}"))?
                .joints
                .to_vec()),
            (other, _) => bail!("{what}: the {other} scenario has no URDF to take them from"),
        }
    }

    /// A `[joint_limits]` table without `lower` and `upper` takes the
    /// position limits of the robot's URDF (robot: `robot.urdf`; panda: the
    /// Panda URDF); a joint without a range there (`continuous`, or no
    /// `<limit>`) is unlimited. Other scenarios have no URDF: an error.
    fn bounds_from_urdf(&mut self) -> Result<()> {
        let Some(jl) = self.joint_limits.as_ref() else {
            return Ok(());
        };
        if !(jl.lower.is_empty() && jl.upper.is_empty()) {
            return Ok(());
        }
        let joints = self.urdf_joints("joint_limits needs lower and upper")?;
        let (lower, upper) = joints
            .iter()
            .map(|j| {
                let l = j.limits;
                if l.lower < l.upper {
                    (l.lower, l.upper)
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
            })
            .unzip();
        if let Some(jl) = self.joint_limits.as_mut() {
            (jl.lower, jl.upper) = (lower, upper);
        }
        Ok(())
    }

    /// What a valid scenario does that its author may not expect (printed
    /// as notes by the CLI): reference steps after the end of the run.
    pub fn warnings(&self) -> Vec<String> {
        let late: Vec<String> = self
            .steps
            .iter()
            .enumerate()
            .filter(|(_, s)| s.time > self.duration)
            .map(|(k, s)| format!("steps[{k}] at {} s", s.time))
            .collect();
        let mut notes = Vec::new();
        if !late.is_empty() {
            notes.push(format!(
                "{} after the end of the run (duration = {} s): not applied",
                late.join(", "),
                self.duration
            ));
        }
        if let Some(r) = &self.robot {
            let dims: usize = r.template.dims().iter().sum();
            if dims >= self.q0.len() {
                let what = if r.fade.is_some() {
                    "while level 2 is active (it holds nothing then); robot.fade gives it \
                     level 2's directions while that is faded out (modal damping)"
                } else {
                    "(it holds nothing; constant damping, its torque is rounding)"
                };
                notes.push(format!(
                    "template {} fills the robot's {} joints above the posture level: the \
                     posture level has no direction left {what}",
                    r.template.name(),
                    self.q0.len()
                ));
            }
        }
        notes
    }

    /// Checks ranges, dimensions and combinations; every message names the
    /// scenario entry and its value.
    pub fn validate(&self) -> Result<()> {
        if self.scenario != "robot" {
            if self.robot.is_some() {
                bail!(
                    "a [robot] table in the {} scenario would be ignored: remove it (a robot of \
                     your own runs with --robot FILE.urdf)",
                    self.scenario
                );
            }
            for (k, s) in self.steps.iter().enumerate() {
                if s.rotation != [0.0; 3] || s.joint != 0.0 || s.point != 0.0 {
                    bail!(
                        "steps[{k}]: rotation, joint and point are entries of a robot scenario \
                         (--robot); the {} scenario does not use them",
                        self.scenario
                    );
                }
            }
        }
        let n = match self.scenario.as_str() {
            "planar" => {
                if self.planar.is_none() {
                    bail!("scenario planar needs a [planar] table");
                }
                if self.justin.is_some() {
                    bail!("a [justin] table in the planar scenario would be ignored: remove it");
                }
                if self.panda.is_some() {
                    bail!("a [panda] table in the planar scenario would be ignored: remove it");
                }
                if !self.steps.is_empty() {
                    bail!(
                        "steps ({} given) are the reference steps of the justin and panda \
                         scenarios; the planar scenario has none (its goals are in [planar]): \
                         remove them",
                        self.steps.len()
                    );
                }
                6
            }
            "justin" => {
                if self.justin.is_none() {
                    bail!("scenario justin needs a [justin] table");
                }
                if self.planar.is_some() {
                    bail!("a [planar] table in the justin scenario would be ignored: remove it");
                }
                if self.panda.is_some() {
                    bail!("a [panda] table in the justin scenario would be ignored: remove it");
                }
                for (k, s) in self.steps.iter().enumerate() {
                    if s.hand != [0.0; 3] || s.elbow != 0.0 {
                        bail!(
                            "steps[{k}]: hand = {:?}, elbow = {} are Panda entries; the justin \
                             scenario steps left_hand, right_hand and torso",
                            s.hand,
                            s.elbow
                        );
                    }
                }
                17
            }
            "panda" => {
                if self.panda.is_none() {
                    bail!("scenario panda needs a [panda] table");
                }
                if self.planar.is_some() || self.justin.is_some() {
                    bail!(
                        "a [planar] or [justin] table in the panda scenario would be ignored: \
                         remove it"
                    );
                }
                for (k, s) in self.steps.iter().enumerate() {
                    if s.left_hand != [0.0; 3] || s.right_hand != [0.0; 3] || s.torso != [0.0; 3] {
                        bail!(
                            "steps[{k}]: left_hand = {:?}, right_hand = {:?}, torso = {:?} are \
                             Justin entries; the panda scenario steps hand [m] and elbow [rad]",
                            s.left_hand,
                            s.right_hand,
                            s.torso
                        );
                    }
                }
                7
            }
            "robot" => {
                let Some(r) = &self.robot else {
                    bail!(
                        "scenario robot needs a [robot] table (the URDF, the template and its \
                         gains: docs/robots.md)"
                    );
                };
                if self.planar.is_some() || self.justin.is_some() || self.panda.is_some() {
                    bail!(
                        "a [planar], [justin] or [panda] table in a robot scenario would be \
                         ignored: remove it"
                    );
                }
                crate::robot::validate(r, &self.steps)?
            }
            other => bail!("unknown scenario kind `{other}` (planar, justin, panda, robot)"),
        };
        if self.q0.len() != n {
            bail!(
                "q0 has {} entries, the {} model has {n} joints",
                self.q0.len(),
                self.scenario
            );
        }
        for (j, v) in self.q0.iter().enumerate() {
            if !v.is_finite() {
                bail!("q0[{j}] = {v}: must be finite");
            }
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            bail!(
                "duration = {}: must be a positive number of seconds",
                self.duration
            );
        }
        if !(self.rate.is_finite() && self.rate > 0.0) {
            bail!("rate = {}: must be a positive number of Hz", self.rate);
        }
        if self.rate > MAX_RATE {
            bail!(
                "rate = {} Hz: above the limit of {MAX_RATE:e} Hz (1 MHz); no robot \
                 controller runs faster (joint torque loops run at 1 to 40 kHz)",
                self.rate
            );
        }
        if 1.0 / self.rate > self.duration {
            bail!(
                "rate = {} Hz: its control period of {} s is longer than duration = {} s: \
                 the run would hold no control step; raise the rate or lengthen the run",
                self.rate,
                1.0 / self.rate,
                self.duration
            );
        }
        let steps = self.duration * self.rate;
        if steps > MAX_STEPS {
            bail!(
                "duration = {} s at rate = {} Hz is {steps:.3e} control steps: above the \
                 limit of {MAX_STEPS:e} (days of computation); shorten the duration or \
                 lower the rate",
                self.duration,
                self.rate
            );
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
            bail!("substeps = 0: must be at least 1");
        }
        if let Some(k) = self.observer_gain {
            if self.external_torque_known {
                bail!(
                    "observer_gain = {k}: an observer stands in for torque sensing; set \
                     external_torque_known = false to use it"
                );
            }
            if k.is_nan() || k <= 0.0 {
                bail!("observer_gain = {k}: must be > 0 (1/s; inf for the unfiltered period mean)");
            }
        }
        let th = self.observer_threshold;
        if !(th.is_finite() && th >= 0.0) {
            bail!("observer_threshold = {th}: must be finite and ≥ 0 (N·m)");
        }
        if self.substeps > MAX_SUBSTEPS {
            bail!(
                "substeps = {}: above the limit of {MAX_SUBSTEPS}; RK4 sub-steps that \
                 fine only add rounding error and time",
                self.substeps
            );
        }
        let sub = self.period() / self.substeps as f64;
        if self.mode == Mode::Sampled && sub < MIN_SUBSTEP {
            bail!(
                "substeps = {} at rate = {} Hz gives plant sub-steps of {sub:.3e} s, below \
                 the limit of 1 µs (rounding error grows, accuracy does not); use fewer \
                 substeps",
                self.substeps,
                self.rate
            );
        }
        if self.mode == Mode::Continuous
            && !(self.torque_limits.is_empty() && self.slew_limits.is_empty())
        {
            bail!(
                "torque_limits / slew_limits need mode = sampled: the continuous law \
                 (evaluate) is the unlimited one"
            );
        }
        for (name, v) in [
            ("torque_limits", &self.torque_limits),
            ("slew_limits", &self.slew_limits),
        ] {
            if !(v.is_empty() || v.len() == self.q0.len()) {
                bail!(
                    "{name}: {} entries, the robot has {} joints",
                    v.len(),
                    self.q0.len()
                );
            }
            if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                bail!("{name}: every entry must be a finite number ≥ 0");
            }
        }
        if self.torque_limits.is_empty() && !self.slew_limits.is_empty() {
            bail!("slew_limits need torque_limits");
        }
        if let Some(jl) = &self.joint_limits {
            let n = self.q0.len();
            if jl.lower.len() != n || jl.upper.len() != n {
                bail!(
                    "joint_limits: {} lower and {} upper bounds, the robot has {n} joints",
                    jl.lower.len(),
                    jl.upper.len()
                );
            }
            for (j, ((lo, hi), q)) in jl.lower.iter().zip(&jl.upper).zip(&self.q0).enumerate() {
                if !(lo < q && q < hi) {
                    bail!("joint_limits: q0[{j}] = {q} is not inside ({lo}, {hi})");
                }
            }
        }
        if self.mode == Mode::Continuous && self.gravity == Gravity::Sampled {
            bail!(
                "gravity = sampled needs mode = sampled: in continuous mode g(q) is \
                 evaluated in every RK4 stage, so sampled and exact compensation are the \
                 same (use --mode sampled, or gravity = exact)"
            );
        }
        if !(self.record_every.is_finite() && self.record_every > 0.0) {
            bail!(
                "record_every = {}: must be a positive number of seconds",
                self.record_every
            );
        }
        if self.record_every > self.duration {
            bail!(
                "record_every = {} s is longer than duration = {} s: the CSV would hold \
                 only the first and the last sample",
                self.record_every,
                self.duration
            );
        }
        for (k, p) in self.pulses.iter().enumerate() {
            if p.joint >= n {
                bail!(
                    "pulses[{k}].joint = {}: out of range (0..{n}, 0-based)",
                    p.joint
                );
            }
            for (name, v) in [
                ("start", p.start),
                ("length", p.length),
                ("torque", p.torque),
            ] {
                if !v.is_finite() {
                    bail!("pulses[{k}].{name} = {v}: must be finite");
                }
            }
            if p.start < 0.0 || p.length <= 0.0 {
                bail!(
                    "pulses[{k}]: start = {} s, length = {} s: need start >= 0 and length > 0",
                    p.start,
                    p.length
                );
            }
        }
        self.validate_steps()?;
        if let Some(p) = &self.planar {
            validate_planar(p)?;
        }
        if let Some(j) = &self.justin {
            validate_justin(j)?;
        }
        if let Some(p) = &self.panda {
            validate_panda(p)?;
        }
        Ok(())
    }

    fn validate_steps(&self) -> Result<()> {
        let h = self.period();
        let mut prev: Option<f64> = None;
        for (k, s) in self.steps.iter().enumerate() {
            let t = s.time;
            if !t.is_finite() || t < 0.0 {
                bail!("steps[{k}].time = {t}: must be a time >= 0 s");
            }
            if let Some(p) = prev {
                if t < p + 0.5 * h {
                    bail!(
                        "steps[{k}].time = {t} s: steps must be in time order and at least \
                         one control period ({h} s) apart; steps[{}].time = {p} s",
                        k - 1
                    );
                }
            }
            prev = Some(t);
            for (name, v) in [
                ("left_hand", &s.left_hand),
                ("right_hand", &s.right_hand),
                ("torso", &s.torso),
                ("hand", &s.hand),
            ] {
                for (i, x) in v.iter().enumerate() {
                    if !x.is_finite() {
                        bail!("steps[{k}].{name}[{i}] = {x}: must be finite");
                    }
                }
            }
            for (name, v) in [("elbow", s.elbow), ("joint", s.joint), ("point", s.point)] {
                if !v.is_finite() {
                    bail!("steps[{k}].{name} = {v}: must be finite");
                }
            }
            for (i, x) in s.rotation.iter().enumerate() {
                if !x.is_finite() {
                    bail!("steps[{k}].rotation[{i}] = {x}: must be finite");
                }
            }
        }
        Ok(())
    }

    /// Control period `h = 1 / rate` \[s\].
    pub fn period(&self) -> f64 {
        1.0 / self.rate
    }

    /// What the firmware knows of the external torque.
    pub fn external_torque(&self) -> ExternalTorque {
        match (self.external_torque_known, self.observer_gain) {
            (true, _) => ExternalTorque::Sensed,
            (false, Some(gain)) => ExternalTorque::Observed {
                gain,
                threshold: self.observer_threshold,
            },
            (false, None) => ExternalTorque::Unknown,
        }
    }
}

/// Highest control rate accepted \[Hz\].
pub const MAX_RATE: f64 = 1e6;
/// Most control steps in one run.
pub const MAX_STEPS: f64 = 1e9;
/// Most plant sub-steps per control period.
pub const MAX_SUBSTEPS: usize = 10_000;
/// Shortest plant sub-step \[s\].
pub const MIN_SUBSTEP: f64 = 1e-6;

fn positive(entry: &str, v: f64, what: &str, whose: &str) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{entry} = {v}: {what} must be positive and finite ({whose})");
    }
    Ok(())
}

fn finite(entry: &str, v: f64) -> Result<()> {
    if !v.is_finite() {
        bail!("{entry} = {v}: must be finite");
    }
    Ok(())
}

/// Checks one tank: `0 ≤ min < max`, `0 ≤ init ≤ max`, finite, and the
/// clutch ramp within `max − min`. `entry` names it (`planar.tanks[0]`).
pub fn validate_tank(entry: &str, t: &Tank, ramp: f64, whose: &str) -> Result<()> {
    let Tank { init, min, max } = *t;
    if !(max.is_finite() && max > 0.0) {
        bail!("{entry}.max = {max}: must be positive and finite ({whose})");
    }
    if !(min.is_finite() && min >= 0.0 && min < max) {
        bail!("{entry}.min = {min}: must satisfy 0 <= min < max = {max} ({whose})");
    }
    if !(init.is_finite() && init >= 0.0 && init <= max) {
        bail!("{entry}.init = {init}: must satisfy 0 <= init <= max = {max} ({whose})");
    }
    if ramp > max - min {
        bail!(
            "clutch_ramp = {ramp} J is wider than max - min = {} J of {entry} ({whose}): \
             the clutch could never close fully (β < 1 even when the tank is full)",
            max - min
        );
    }
    Ok(())
}

fn validate_ramp(entry: &str, ramp: f64) -> Result<()> {
    if !(ramp.is_finite() && ramp >= 0.0) {
        bail!("{entry} = {ramp}: the clutch ramp must be >= 0 J and finite");
    }
    Ok(())
}

/// A fade band (docs/singularities.md): `0 < c_off < c_on ≤ 1`.
pub(crate) fn validate_fade(entry: &str, fade: Option<[f64; 2]>) -> Result<()> {
    if let Some([off, on]) = fade {
        if !(off > 0.0 && off < on && on <= 1.0) {
            bail!("{entry} = [{off}, {on}]: the fade band needs 0 < c_off < c_on <= 1");
        }
    }
    Ok(())
}

fn validate_planar(p: &PlanarSection) -> Result<()> {
    validate_fade("planar.fade", p.fade)?;
    if let Some(f) = &p.fade_first {
        validate_fade("planar.fade_first.band", Some(f.band))?;
        positive(
            "planar.fade_first.drift_gain",
            f.drift_gain,
            "drift gain K_P",
            "level 1",
        )?;
        validate_tank(
            "planar.fade_first.tank",
            &f.tank,
            p.clutch_ramp,
            "local tank of level 1",
        )?;
    }
    for (i, v) in p.tcp_goal.iter().enumerate() {
        finite(&format!("planar.tcp_goal[{i}]"), *v)?;
    }
    finite("planar.orientation_goal", p.orientation_goal)?;
    finite("planar.q2_goal", p.q2_goal)?;
    finite("planar.q1_goal", p.q1_goal)?;
    let m = p.manipulability_min;
    if !(m.is_finite() && m >= 0.0) {
        bail!("planar.manipulability_min = {m}: must be >= 0 and finite (level 5)");
    }
    for (i, v) in p.stiffness.iter().enumerate() {
        positive(
            &format!("planar.stiffness[{i}]"),
            *v,
            "stiffness",
            &format!("level {}", i + 1),
        )?;
    }
    for (i, v) in p.damping.iter().enumerate() {
        positive(
            &format!("planar.damping[{i}]"),
            *v,
            "damping",
            &format!("level {}", i + 1),
        )?;
    }
    for (i, v) in p.drift_gain.iter().enumerate() {
        positive(
            &format!("planar.drift_gain[{i}]"),
            *v,
            "drift gain K_P",
            &format!("level {}", i + 2),
        )?;
    }
    validate_ramp("planar.clutch_ramp", p.clutch_ramp)?;
    for (i, t) in p.tanks.iter().enumerate() {
        validate_tank(
            &format!("planar.tanks[{i}]"),
            t,
            p.clutch_ramp,
            &format!("local tank of level {}", i + 2),
        )?;
    }
    validate_tank(
        "planar.global_tank",
        &p.global_tank,
        p.clutch_ramp,
        "global tank",
    )
}

fn validate_justin(j: &JustinSection) -> Result<()> {
    validate_fade("justin.fade", j.fade)?;
    positive(
        "justin.hand_translation_stiffness",
        j.hand_translation_stiffness,
        "stiffness",
        "level 1",
    )?;
    positive(
        "justin.hand_rotation_stiffness",
        j.hand_rotation_stiffness,
        "stiffness",
        "level 1",
    )?;
    for (i, v) in j.torso_stiffness.iter().enumerate() {
        positive(
            &format!("justin.torso_stiffness[{i}]"),
            *v,
            "stiffness",
            "levels 2 and 3",
        )?;
    }
    positive(
        "justin.arm_stiffness",
        j.arm_stiffness,
        "stiffness",
        "level 3",
    )?;
    positive(
        "justin.damping_ratio",
        j.damping_ratio,
        "the damping ratio ζ",
        "all levels",
    )?;
    for (i, v) in j.drift_gain.iter().enumerate() {
        positive(
            &format!("justin.drift_gain[{i}]"),
            *v,
            "drift gain K_P",
            &format!("level {}", i + 2),
        )?;
    }
    validate_ramp("justin.clutch_ramp", j.clutch_ramp)?;
    for (i, t) in j.tanks.iter().enumerate() {
        validate_tank(
            &format!("justin.tanks[{i}]"),
            t,
            j.clutch_ramp,
            &format!("local tank of level {}", i + 2),
        )?;
    }
    validate_tank(
        "justin.global_tank",
        &j.global_tank,
        j.clutch_ramp,
        "global tank",
    )
}

fn validate_panda(p: &PandaSection) -> Result<()> {
    validate_fade("panda.fade", p.fade)?;
    positive(
        "panda.hand_stiffness",
        p.hand_stiffness,
        "stiffness",
        "level 1",
    )?;
    positive(
        "panda.elbow_stiffness",
        p.elbow_stiffness,
        "stiffness",
        "level 2",
    )?;
    positive(
        "panda.posture_stiffness",
        p.posture_stiffness,
        "stiffness",
        "level 3",
    )?;
    positive(
        "panda.damping_ratio",
        p.damping_ratio,
        "the damping ratio ζ",
        "all levels",
    )?;
    for (i, v) in p.drift_gain.iter().enumerate() {
        positive(
            &format!("panda.drift_gain[{i}]"),
            *v,
            "drift gain K_P",
            &format!("level {}", i + 2),
        )?;
    }
    validate_ramp("panda.clutch_ramp", p.clutch_ramp)?;
    for (i, t) in p.tanks.iter().enumerate() {
        validate_tank(
            &format!("panda.tanks[{i}]"),
            t,
            p.clutch_ramp,
            &format!("local tank of level {}", i + 2),
        )?;
    }
    validate_tank(
        "panda.global_tank",
        &p.global_tank,
        p.clutch_ramp,
        "global tank",
    )
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;

    fn refused(name: &str, set: &str) -> String {
        let e = Scenario::load(name, None, &[set.to_string()]).expect_err(set);
        format!("{e:#}")
    }

    #[test]
    fn panda_loads_and_its_errors_name_entry_and_value() {
        // Property: the embedded panda scenario is valid (7 joints, 4 steps);
        // a bad value is refused with its entry, value and level; entries of
        // the other scenarios are refused, not ignored.
        let sc = Scenario::load("panda", None, &[]).expect("panda");
        assert_eq!((sc.q0.len(), sc.steps.len()), (7, 4));
        assert_eq!(
            sc.panda.as_ref().map(|p| p.params()),
            Some(PandaParams::default())
        );
        for (set, needle) in [
            (
                "panda.hand_stiffness=-1",
                "panda.hand_stiffness = -1: stiffness must be positive and finite (level 1)",
            ),
            (
                "panda.elbow_stiffness=0",
                "panda.elbow_stiffness = 0: stiffness must be positive and finite (level 2)",
            ),
            (
                "panda.posture_stiffness=nan",
                "panda.posture_stiffness = NaN: stiffness must be positive and finite (level 3)",
            ),
            (
                "panda.drift_gain=[5,0]",
                "panda.drift_gain[1] = 0: drift gain K_P must be positive and finite (level 3)",
            ),
            (
                "panda.tanks=[{init=0,min=3,max=2},{init=0,min=0.5,max=5}]",
                "panda.tanks[0].min = 3: must satisfy 0 <= min < max = 2 (local tank of level 2)",
            ),
            (
                "steps=[{time=0.5,torso=[0.1,0,0]}]",
                "steps[0]: left_hand = [0.0, 0.0, 0.0], right_hand = [0.0, 0.0, 0.0], \
                 torso = [0.1, 0.0, 0.0] are Justin entries",
            ),
            (
                "steps=[{time=0.5,elbow=inf}]",
                "steps[0].elbow = inf: must be finite",
            ),
            ("q0=[0,0,0]", "q0"),
        ] {
            let msg = refused("panda", set);
            assert!(msg.contains(needle), "{set}: {msg}");
        }
        let msg = refused("justin", "steps=[{time=0.5,elbow=0.1}]");
        assert!(
            msg.contains("steps[0]: hand = [0.0, 0.0, 0.0], elbow = 0.1 are Panda entries"),
            "{msg}"
        );
    }
}
