//! The user's robot: a URDF file and a hierarchy template from the TOML
//! (`phic-sim compare --robot FILE.urdf --config hierarchy.toml`), and the
//! URDF tools of the command line (`codegen`, `urdf --robot`, `dynamics
//! --robot`). See docs/robots.md.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use phic::controller::{ControlLevels, Controller, Policy, TaskLevel};
use phic::model::{FrameId, KinematicTree};
use phic::paper::{Kind, TankSpec};
use phic::task::{
    Damping, FrameOrientation, FramePose, FramePosition, JointTask, LinearSpring, PoseSpring,
};
use phic_urdf::{Options, RobotParts};
use serde::{Deserialize, Serialize};

use crate::scenario::{validate_tank, FirstFade, Scenario, Step, Tank};
use crate::sim::{Ctl, Plant, Sample, SimOptions, Tree};

/// Parses `--lock joint=value` arguments.
pub fn parse_locks(locks: &[String]) -> Result<Vec<(String, f64)>> {
    locks
        .iter()
        .map(|a| {
            let (name, value) = a
                .split_once('=')
                .ok_or_else(|| anyhow!("--lock expects joint=value, got `{a}`"))?;
            let v: f64 = value
                .trim()
                .parse()
                .map_err(|_| anyhow!("--lock {a}: `{}` is not a number", value.trim()))?;
            Ok((name.trim().to_string(), v))
        })
        .collect()
}

/// Reads a URDF file.
pub fn read_urdf(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read URDF `{}`", path.display()))
}

/// Loads `path` with `options` (any joint count).
pub fn load_parts(path: &Path, options: &Options) -> Result<RobotParts> {
    let text = read_urdf(path)?;
    phic_urdf::load_parts(&text, options).map_err(|e| anyhow!("URDF `{}`: {e}", path.display()))
}

/// `codegen`: the Rust source of a URDF robot (see [`phic_urdf::codegen`]).
pub fn codegen(path: &Path, options: &Options, name: &str, out: Option<&Path>) -> Result<()> {
    let valid = name.chars().next().is_some_and(|c| c.is_ascii_uppercase())
        && name
            .chars()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_');
    if !valid {
        bail!("--name {name}: must be an upper-case Rust identifier (A-Z, 0-9, _), e.g. PANDA");
    }
    let parts = load_parts(path, options)?;
    let src = phic_urdf::codegen::rust_source(&parts, name);
    match out {
        Some(o) => {
            std::fs::write(o, &src).with_context(|| format!("cannot write `{}`", o.display()))?;
            eprintln!(
                "phic-sim: wrote {} ({} joints, {} frames)",
                o.display(),
                parts.bodies.len(),
                parts.frames.len()
            );
        }
        None => print!("{src}"),
    }
    Ok(())
}

// ------------------------------------------------------------ the [robot] table

/// The hierarchy templates of `[robot] template` (docs/robots.md). The
/// last level is always the posture of all joints (over-full: it acts in
/// what the levels above leave free, `n − Σ m_i` directions).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Template {
    /// 1: pose of `frame` (6); 2: posture.
    PosePosture,
    /// 1: position of `frame` (3); 2: its orientation (3, roll-pitch-yaw
    /// about the start orientation); 3: posture.
    PositionOrientationPosture,
    /// 1: pose of `frame` (6); 2: joint `joint` (1); 3: posture.
    PoseJointPosture,
    /// 1: pose of `frame` (6); 2: position of link `point` along world
    /// `point_axis` (1); 3: posture.
    PosePointPosture,
    /// 1: position of `frame` (3); 2: joint `joint` (1); 3: posture (the
    /// Panda preset's shape).
    PositionJointPosture,
}

/// Every template with its name and levels (for messages and docs).
pub const TEMPLATES: [(Template, &str, &str); 5] = [
    (Template::PosePosture, "pose_posture", "pose (6) + posture"),
    (
        Template::PositionOrientationPosture,
        "position_orientation_posture",
        "position (3) + orientation (3) + posture",
    ),
    (
        Template::PoseJointPosture,
        "pose_joint_posture",
        "pose (6) + one joint (1) + posture",
    ),
    (
        Template::PosePointPosture,
        "pose_point_posture",
        "pose (6) + one coordinate of a frame position (1) + posture",
    ),
    (
        Template::PositionJointPosture,
        "position_joint_posture",
        "position (3) + one joint (1) + posture",
    ),
];

impl Template {
    /// The TOML name.
    pub fn name(self) -> &'static str {
        TEMPLATES.iter().find(|t| t.0 == self).map_or("?", |t| t.1)
    }

    /// Number of levels (the posture included).
    pub fn levels(self) -> usize {
        match self {
            Template::PosePosture => 2,
            _ => 3,
        }
    }

    /// Task dimensions of the levels above the posture.
    pub fn dims(self) -> &'static [usize] {
        match self {
            Template::PosePosture => &[6],
            Template::PositionOrientationPosture => &[3, 3],
            Template::PoseJointPosture | Template::PosePointPosture => &[6, 1],
            Template::PositionJointPosture => &[3, 1],
        }
    }

    fn rotation(self) -> bool {
        !matches!(self, Template::PositionJointPosture)
    }

    fn joint(self) -> bool {
        matches!(
            self,
            Template::PoseJointPosture | Template::PositionJointPosture
        )
    }

    fn point(self) -> bool {
        self == Template::PosePointPosture
    }

    fn position_first(self) -> bool {
        matches!(
            self,
            Template::PositionOrientationPosture | Template::PositionJointPosture
        )
    }
}

fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}

/// The user's robot and hierarchy (`[robot]` of the TOML, docs/robots.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// The URDF file (relative to the TOML file; `--robot` sets it).
    #[serde(default)]
    pub urdf: Option<String>,
    /// Joints locked at a position (rad or m), by URDF joint name.
    #[serde(default)]
    pub lock: BTreeMap<String, f64>,
    /// Gravity in the world (root link) frame \[m/s²\].
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    /// The hierarchy template.
    pub template: Template,
    /// Link of the level-1 frame (pose or position; the orientation level's frame too).
    pub frame: String,
    /// Joint of level 2 (`*_joint_posture`), URDF joint name.
    #[serde(default)]
    pub joint: Option<String>,
    /// Link of level 2 (`pose_point_posture`).
    #[serde(default)]
    pub point: Option<String>,
    /// World axis of the level-2 point coordinate: `x`, `y` or `z` (default `z`).
    #[serde(default)]
    pub point_axis: Option<String>,
    /// Translational stiffness of level 1 \[N/m\].
    pub position_stiffness: f64,
    /// Rotational stiffness of the pose or orientation level \[N·m/rad\].
    #[serde(default)]
    pub rotation_stiffness: Option<f64>,
    /// Stiffness of the level-2 joint \[N·m/rad or N/m\].
    #[serde(default)]
    pub joint_stiffness: Option<f64>,
    /// Stiffness of the level-2 point coordinate \[N/m\].
    #[serde(default)]
    pub point_stiffness: Option<f64>,
    /// Posture stiffness per joint, last level \[N·m/rad or N/m\].
    pub posture_stiffness: f64,
    /// Modal damping ratio `ζ` on every level.
    pub damping_ratio: f64,
    /// Drift gains `K_P,i` of levels 2.. (one per level below the first) \[1/s\].
    pub drift_gain: Vec<f64>,
    /// Smooth clutch width `δ` \[J\].
    #[serde(default)]
    pub clutch_ramp: f64,
    /// Fade band `[c_off, c_on]` of level 2 where it lies above the posture
    /// level (three-level templates; docs/singularities.md); absent: a
    /// singular level stops the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade: Option<[f64; 2]>,
    /// Fade band of level 1 where it is a position (`position_*`
    /// templates: at the arm's kinematic singularities, e.g. stretched
    /// towards a goal out of reach) with the drift gain and tank it then
    /// needs (docs/singularities.md §2, "Level 1"); absent: level 1 as in
    /// the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fade_first: Option<FirstFade>,
    /// Local tanks of levels 2.. (one per level below the first) \[J\].
    pub tanks: Vec<Tank>,
    /// The global tank \[J\].
    pub global_tank: Tank,
}

impl RobotSection {
    /// [`RobotSection::fade`] as the controller takes it.
    fn fade_band(&self) -> Option<(f64, f64)> {
        self.fade.map(|[off, on]| (off, on))
    }

    /// The URDF load options: locks, the frames `[frame, point or frame]`, gravity.
    pub fn options(&self) -> Options {
        Options {
            lock: self.lock.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            frames: vec![
                self.frame.clone(),
                self.point.clone().unwrap_or_else(|| self.frame.clone()),
            ],
            gravity: self.gravity,
        }
    }

    fn urdf_path(&self) -> Result<&Path> {
        self.urdf.as_deref().map(Path::new).ok_or_else(|| {
            anyhow!(
                "robot.urdf: no URDF file given (--robot FILE.urdf, or urdf = \"…\" in [robot])"
            )
        })
    }

    /// The robot, any joint count, with every entry naming a URDF element checked.
    pub fn parts(&self) -> Result<RobotParts> {
        let path = self.urdf_path()?;
        let text = read_urdf(path)?;
        phic_urdf::load_parts(&text, &self.options()).map_err(|e| {
            let what = match &e {
                phic_urdf::UrdfError::UnknownFrame { frame } => {
                    let entry = if *frame == self.frame {
                        "robot.frame"
                    } else {
                        "robot.point"
                    };
                    format!("{entry} = \"{frame}\": ")
                }
                phic_urdf::UrdfError::FrameOnFixedBase { frame } => {
                    let entry = if *frame == self.frame {
                        "robot.frame"
                    } else {
                        "robot.point"
                    };
                    format!("{entry} = \"{frame}\": ")
                }
                phic_urdf::UrdfError::UnknownLockedJoint { joint }
                | phic_urdf::UrdfError::CannotLock { joint } => format!("robot.lock.{joint}: "),
                _ => String::new(),
            };
            anyhow!("{what}URDF `{}`: {e}", path.display())
        })
    }

    /// The joints whose range over a run, `range[j] = [min, max]` of `q_j`,
    /// left their URDF position limits, one line each. Joints without a
    /// range (`continuous`, or an omitted `<limit>` read as `lower ≥ upper`)
    /// are skipped.
    pub fn outside_limits(&self, range: &[[f64; 2]]) -> Result<Vec<String>> {
        let parts = self.parts()?;
        let mut out = Vec::new();
        for (joint, [min, max]) in parts.joints.iter().zip(range) {
            let phic_urdf::JointLimits { lower, upper, .. } = joint.limits;
            let has_range = lower < upper;
            if !has_range || (*min >= lower && *max <= upper) {
                continue;
            }
            let unit = match joint.kind {
                phic::model::JointKind::Prismatic => "m",
                phic::model::JointKind::Revolute => "rad",
            };
            out.push(format!(
                "joint `{}` left its URDF range [{lower}, {upper}] {unit}: it moved \
                 over [{min:.4}, {max:.4}] {unit}",
                joint.name
            ));
        }
        Ok(out)
    }

    /// The robot with `N` joints.
    pub fn robot<const N: usize>(&self) -> Result<phic_urdf::Robot<N, 2>> {
        let parts = self.parts()?;
        phic_urdf::Robot::try_from_parts(&parts).map_err(|e| anyhow!("robot: {e}"))
    }

    fn axis(&self) -> Result<usize> {
        match self.point_axis.as_deref().unwrap_or("z") {
            "x" => Ok(0),
            "y" => Ok(1),
            "z" => Ok(2),
            other => bail!("robot.point_axis = \"{other}\": must be \"x\", \"y\" or \"z\""),
        }
    }
}

fn positive(entry: &str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{entry} = {v}: must be positive and finite");
    }
    Ok(())
}

/// Checks the `[robot]` table and the steps against the template and the
/// loaded robot; returns the joint count. Every message names the entry.
pub fn validate(sec: &RobotSection, steps: &[Step]) -> Result<usize> {
    let t = sec.template;
    let name = t.name();
    let need = |entry: &str, given: bool, used: bool| -> Result<()> {
        match (given, used) {
            (false, true) => bail!("robot.{entry} is missing: template {name} needs it"),
            (true, false) => {
                bail!("robot.{entry} is not used by template {name}: remove it")
            }
            _ => Ok(()),
        }
    };
    need(
        "rotation_stiffness",
        sec.rotation_stiffness.is_some(),
        t.rotation(),
    )?;
    need("joint", sec.joint.is_some(), t.joint())?;
    need("joint_stiffness", sec.joint_stiffness.is_some(), t.joint())?;
    need("point", sec.point.is_some(), t.point())?;
    need("point_stiffness", sec.point_stiffness.is_some(), t.point())?;
    if sec.point_axis.is_some() && !t.point() {
        bail!("robot.point_axis is not used by template {name}: remove it");
    }
    if sec.fade.is_some() && t.levels() < 3 {
        bail!(
            "robot.fade is not used by template {name}: its level 2 is the posture level, \
             which has no singularity to fade through; remove it"
        );
    }
    crate::scenario::validate_fade("robot.fade", sec.fade)?;
    if let Some(f) = &sec.fade_first {
        if !t.position_first() {
            bail!(
                "robot.fade_first is not used by template {name}: its level 1 is a pose, whose \
                 orientation lives on SO(3) and can have no tank, which a fading level needs \
                 (docs/singularities.md §2); choose a position_* template, or remove it"
            );
        }
        crate::scenario::validate_fade("robot.fade_first.band", Some(f.band))?;
        positive("robot.fade_first.drift_gain", f.drift_gain)?;
        validate_tank(
            "robot.fade_first.tank",
            &f.tank,
            sec.clutch_ramp,
            "local tank of level 1",
        )?;
    }
    sec.axis()?;
    positive("robot.position_stiffness", sec.position_stiffness)?;
    for (entry, v) in [
        ("rotation_stiffness", sec.rotation_stiffness),
        ("joint_stiffness", sec.joint_stiffness),
        ("point_stiffness", sec.point_stiffness),
    ] {
        if let Some(v) = v {
            positive(&format!("robot.{entry}"), v)?;
        }
    }
    positive("robot.posture_stiffness", sec.posture_stiffness)?;
    positive("robot.damping_ratio", sec.damping_ratio)?;
    let below = t.levels() - 1;
    let levels_below = if below == 1 {
        "level 2".to_string()
    } else {
        "levels 2 and 3".to_string()
    };
    if sec.drift_gain.len() != below {
        bail!(
            "robot.drift_gain has {} entries: template {name} has {} levels, so it needs {below} \
             ({levels_below})",
            sec.drift_gain.len(),
            t.levels()
        );
    }
    for (i, v) in sec.drift_gain.iter().enumerate() {
        positive(&format!("robot.drift_gain[{i}]"), *v)?;
    }
    if sec.tanks.len() != below {
        bail!(
            "robot.tanks has {} entries: template {name} has {} levels, so it needs {below} \
             ({levels_below})",
            sec.tanks.len(),
            t.levels()
        );
    }
    if !(sec.clutch_ramp.is_finite() && sec.clutch_ramp >= 0.0) {
        bail!(
            "robot.clutch_ramp = {}: must be >= 0 J and finite",
            sec.clutch_ramp
        );
    }
    for (i, tank) in sec.tanks.iter().enumerate() {
        validate_tank(
            &format!("robot.tanks[{i}]"),
            tank,
            sec.clutch_ramp,
            &format!("local tank of level {}", i + 2),
        )?;
    }
    validate_tank(
        "robot.global_tank",
        &sec.global_tank,
        sec.clutch_ramp,
        "global tank",
    )?;
    for (i, g) in sec.gravity.iter().enumerate() {
        if !g.is_finite() {
            bail!("robot.gravity[{i}] = {g}: must be finite");
        }
    }
    for (k, s) in steps.iter().enumerate() {
        if s.left_hand != [0.0; 3]
            || s.right_hand != [0.0; 3]
            || s.torso != [0.0; 3]
            || s.elbow != 0.0
        {
            bail!(
                "steps[{k}]: left_hand, right_hand, torso and elbow are entries of the justin and \
                 panda scenarios; a robot steps hand [m], rotation [rad], joint and point"
            );
        }
        if s.rotation != [0.0; 3] && !t.rotation() {
            bail!("steps[{k}].rotation: template {name} has no orientation level");
        }
        if s.joint != 0.0 && !t.joint() {
            bail!("steps[{k}].joint: template {name} has no joint level");
        }
        if s.point != 0.0 && !t.point() {
            bail!("steps[{k}].point: template {name} has no point level");
        }
    }
    let parts = sec.parts()?;
    let n = parts.bodies.len();
    let movable: Vec<&str> = parts.joints.iter().map(|j| j.name).collect();
    if n != 6 && n != 7 {
        bail!(
            "the robot has {n} movable joints after locking ({}); --robot handles 6 or 7 \
             (lock joints with [robot] lock = {{ name = value }}, or use the library for other \
             counts: docs/robots.md)",
            movable.join(", ")
        );
    }
    if let Some(j) = &sec.joint {
        if !movable.contains(&j.as_str()) {
            bail!(
                "robot.joint = \"{j}\": no movable joint of that name in the URDF (movable \
                 after locking: {})",
                movable.join(", ")
            );
        }
    }
    let dims: usize = t.dims().iter().sum();
    if dims > n {
        bail!(
            "template {name} puts {dims} task dimensions above the posture level ({}), more \
             than the robot's {n} joints: the levels would conflict (choose a template with \
             fewer, e.g. position_joint_posture)",
            t.dims()
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(" + ")
        );
    }
    Ok(n)
}

// ------------------------------------------------------------ controllers

/// The frame of level 1 (and of the orientation level).
pub const FRAME: FrameId = FrameId(0);
/// The frame of the level-2 point (`pose_point_posture`; else `FRAME` again).
pub const POINT: FrameId = FrameId(1);

type Model<const N: usize> = KinematicTree<f64, N, 2>;
type Posture<const N: usize> = TaskLevel<f64, N, N, JointTask<f64, N, N>, LinearSpring<f64, N>>;
type PoseLevel<const N: usize> = TaskLevel<f64, N, 6, FramePose, PoseSpring<f64>>;
type PositionLevel<const N: usize> = TaskLevel<f64, N, 3, FramePosition<3>, LinearSpring<f64, 3>>;
type JointLevel<const N: usize> = TaskLevel<f64, N, 1, JointTask<f64, N, 1>, LinearSpring<f64, 1>>;
/// Levels of `pose_posture`.
pub type PosePosture<const N: usize> = (PoseLevel<N>, Posture<N>);
/// Levels of `position_orientation_posture`.
pub type PositionOrientationPosture<const N: usize> = (
    PositionLevel<N>,
    TaskLevel<f64, N, 3, FrameOrientation<f64>, LinearSpring<f64, 3>>,
    Posture<N>,
);
/// Levels of `pose_joint_posture`.
pub type PoseJointPosture<const N: usize> = (PoseLevel<N>, JointLevel<N>, Posture<N>);
/// Levels of `pose_point_posture`.
pub type PosePointPosture<const N: usize> = (
    PoseLevel<N>,
    TaskLevel<f64, N, 1, FramePosition<1>, LinearSpring<f64, 1>>,
    Posture<N>,
);
/// Levels of `position_joint_posture`.
pub type PositionJointPosture<const N: usize> = (PositionLevel<N>, JointLevel<N>, Posture<N>);

/// What the reference steps move: level-1 position and orientation, the
/// level-2 joint or point coordinate (world frame; rad or m).
#[derive(Copy, Clone, Debug)]
pub struct Targets {
    /// Position of `frame` \[m\].
    pub position: Vector3<f64>,
    /// Orientation of `frame`.
    pub orientation: UnitQuaternion<f64>,
    /// The orientation at `q0` (centre of the orientation chart).
    pub start_orientation: UnitQuaternion<f64>,
    /// Level-2 joint position.
    pub joint: f64,
    /// Level-2 point coordinate \[m\].
    pub point: f64,
}

impl Targets {
    /// Everything as at `q0`.
    fn at<const N: usize>(
        model: &Model<N>,
        q0: &SVector<f64, N>,
        joint: usize,
        axis: usize,
    ) -> Result<Self> {
        use phic::model::FrameKinematics;
        let e = |e: phic::Error| anyhow!("{e}");
        let pose = model.frame_pose(FRAME, q0).map_err(e)?;
        let point = model.frame_pose(POINT, q0).map_err(e)?;
        Ok(Self {
            position: pose.translation.vector,
            orientation: pose.rotation,
            start_orientation: pose.rotation,
            joint: q0.get(joint).copied().unwrap_or(0.0),
            point: point.translation.vector.get(axis).copied().unwrap_or(0.0),
        })
    }

    /// The targets of a step (offsets from `start`).
    fn stepped(start: &Self, s: &Step) -> Self {
        Self {
            position: start.position + Vector3::from(s.hand),
            orientation: UnitQuaternion::from_scaled_axis(Vector3::from(s.rotation))
                * start.orientation,
            start_orientation: start.start_orientation,
            joint: start.joint + s.joint,
            point: start.point + s.point,
        }
    }

    fn pose(&self) -> SVector<f64, 6> {
        let phi = self.orientation.scaled_axis();
        SVector::<f64, 6>::from_iterator(self.position.iter().chain(phi.iter()).copied())
    }

    fn chart(&self) -> SVector<f64, 3> {
        FrameOrientation::new(FRAME, &self.start_orientation)
            .coordinates(self.orientation.to_rotation_matrix().matrix())
    }
}

/// A template's level tuple: how it is built and how a step sets its references.
pub trait Levels<const N: usize>: ControlLevels<f64, Tree<N, 2>, N> + Sized {
    /// The levels for `sec` at `q0` (all references hold `q0`).
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self>;
    /// Sets the references of levels 1 and 2 to `t`.
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error>;
    /// Task coordinates and Jacobians of every level after an evaluation.
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)>;
}

/// Level `index` (2 or 3) below the top: drift gain and, for local
/// tanks, its tank.
fn lower<const N: usize, const M: usize, Tk, Sp>(
    level: TaskLevel<f64, N, M, Tk, Sp>,
    sec: &RobotSection,
    kind: Kind,
    index: usize,
) -> Result<TaskLevel<f64, N, M, Tk, Sp>, phic::Error>
where
    Sp: phic::task::Spring<f64, M>,
{
    let kp = sec.drift_gain.get(index - 2).copied().unwrap_or(0.0);
    let level = level.with_drift_gain(SMatrix::<f64, M, M>::identity() * kp);
    match (kind, sec.tanks.get(index - 2)) {
        (Kind::LocalTanks, Some(t)) => {
            Ok(level.with_tank(TankSpec::from(*t).params(sec.clutch_ramp)?))
        }
        _ => Ok(level),
    }
}

fn level_err(i: u8) -> impl Fn(phic::Error) -> anyhow::Error {
    move |e| anyhow!("robot: {}", e.at_level(i))
}

fn pose_level<const N: usize>(sec: &RobotSection, t: &Targets) -> Result<PoseLevel<N>> {
    let kr = sec.rotation_stiffness.unwrap_or(0.0);
    (|| -> Result<_, phic::Error> {
        Ok(TaskLevel::new(
            FramePose::new(FRAME),
            PoseSpring::isotropic(sec.position_stiffness, kr)?,
            Damping::modal(sec.damping_ratio)?,
            t.pose(),
        ))
    })()
    .map_err(level_err(1))
}

fn position_level<const N: usize>(
    sec: &RobotSection,
    kind: Kind,
    t: &Targets,
) -> Result<PositionLevel<N>> {
    (|| -> Result<_, phic::Error> {
        let level = TaskLevel::new(
            FramePosition::<3>::new(FRAME, [0, 1, 2])?,
            LinearSpring::isotropic(sec.position_stiffness)?,
            Damping::modal(sec.damping_ratio)?,
            t.position,
        );
        Ok(match &sec.fade_first {
            None => level,
            Some(f) => {
                let level = level
                    .with_fade(f.band[0], f.band[1])
                    .with_drift_gain(SMatrix::<f64, 3, 3>::identity() * f.drift_gain);
                match kind {
                    Kind::LocalTanks => {
                        level.with_tank(TankSpec::from(f.tank).params(sec.clutch_ramp)?)
                    }
                    _ => level,
                }
            }
        })
    })()
    .map_err(level_err(1))
}

fn joint_level<const N: usize>(
    sec: &RobotSection,
    kind: Kind,
    model_joint: usize,
    t: &Targets,
) -> Result<JointLevel<N>> {
    (|| -> Result<_, phic::Error> {
        let level = TaskLevel::new(
            JointTask::select([model_joint])?,
            LinearSpring::isotropic(sec.joint_stiffness.unwrap_or(0.0))?,
            Damping::modal(sec.damping_ratio)?,
            SVector::<f64, 1>::new(t.joint),
        );
        lower(level.with_optional_fade(sec.fade_band()), sec, kind, 2)
    })()
    .map_err(level_err(2))
}

fn posture<const N: usize>(
    sec: &RobotSection,
    kind: Kind,
    q0: &SVector<f64, N>,
    index: usize,
) -> Result<Posture<N>> {
    (|| -> Result<_, phic::Error> {
        // With no direction left (Σ m_i = n above it) the posture level's
        // inertia P_rᵀ M P_r is rounding and a modal design has nothing to
        // diagonalise: constant damping 2ζ√K (per unit inertia) instead; the
        // level's torque P_rᵀ F is rounding either way. Not with a fade
        // band: while level 2 is out the posture owns its directions, and a
        // damping designed per unit inertia there (the light wrist of a
        // six-joint arm) is more than a sampled loop can hold (h d / m ≫ 2).
        let damping = if empty_posture::<N>(sec) {
            Damping::isotropic(2.0 * sec.damping_ratio * sec.posture_stiffness.sqrt())?
        } else {
            Damping::modal(sec.damping_ratio)?
        };
        let level = TaskLevel::new(
            JointTask::identity(),
            LinearSpring::isotropic(sec.posture_stiffness)?,
            damping,
            *q0,
        );
        lower(level, sec, kind, index)
    })()
    .map_err(level_err(index as u8))
}

/// Whether the template leaves the posture level no direction on `N`
/// joints, ever: with a fade band it takes the directions of a level that is out.
pub fn empty_posture<const N: usize>(sec: &RobotSection) -> bool {
    sec.template.dims().iter().sum::<usize>() >= N && sec.fade.is_none() && sec.fade_first.is_none()
}

/// The body index of `sec.joint` (0 when the template has none).
fn joint_index<const N: usize>(sec: &RobotSection) -> Result<usize> {
    let Some(name) = &sec.joint else { return Ok(0) };
    let robot = sec.robot::<N>()?;
    robot
        .joint_index(name)
        .ok_or_else(|| anyhow!("robot.joint = \"{name}\": no movable joint of that name"))
}

fn targets<const N: usize>(
    sec: &RobotSection,
    model: &Model<N>,
    q0: &SVector<f64, N>,
) -> Result<Targets> {
    Targets::at(model, q0, joint_index::<N>(sec)?, sec.axis()?)
}

fn rows<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|r| (0..C).map(|c| m[(r, c)]).collect())
        .collect()
}

macro_rules! tasks {
    ($ctl:expr, $($idx:tt),+) => {{
        let l = $ctl.levels();
        vec![$({
            let e = &l.$idx.hierarchy().task;
            (e.x.iter().copied().collect::<Vec<f64>>(), rows(&e.j))
        }),+]
    }};
}

impl<const N: usize> Levels<N> for PosePosture<N> {
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self> {
        let t = targets(sec, model, q0)?;
        Ok((pose_level(sec, &t)?, posture(sec, kind, q0, 2)?))
    }
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error> {
        ctl.levels_mut().0.set_reference(t.pose())
    }
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        tasks!(ctl, 0, 1)
    }
}

impl<const N: usize> Levels<N> for PositionOrientationPosture<N> {
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self> {
        let t = targets(sec, model, q0)?;
        let l2 = (|| -> Result<_, phic::Error> {
            let level = TaskLevel::new(
                FrameOrientation::new(FRAME, &t.start_orientation),
                LinearSpring::isotropic(sec.rotation_stiffness.unwrap_or(0.0))?,
                Damping::modal(sec.damping_ratio)?,
                t.chart(),
            );
            lower(level.with_optional_fade(sec.fade_band()), sec, kind, 2)
        })()
        .map_err(level_err(2))?;
        Ok((
            position_level(sec, kind, &t)?,
            l2,
            posture(sec, kind, q0, 3)?,
        ))
    }
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error> {
        let l = ctl.levels_mut();
        l.0.set_reference(t.position)?;
        l.1.set_reference(t.chart())
    }
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        tasks!(ctl, 0, 1, 2)
    }
}

impl<const N: usize> Levels<N> for PoseJointPosture<N> {
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self> {
        let t = targets(sec, model, q0)?;
        let j = joint_index::<N>(sec)?;
        Ok((
            pose_level(sec, &t)?,
            joint_level(sec, kind, j, &t)?,
            posture(sec, kind, q0, 3)?,
        ))
    }
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error> {
        let l = ctl.levels_mut();
        l.0.set_reference(t.pose())?;
        l.1.set_reference(SVector::<f64, 1>::new(t.joint))
    }
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        tasks!(ctl, 0, 1, 2)
    }
}

impl<const N: usize> Levels<N> for PosePointPosture<N> {
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self> {
        let t = targets(sec, model, q0)?;
        let axis = sec.axis()?;
        let l2 = (|| -> Result<_, phic::Error> {
            let level = TaskLevel::new(
                FramePosition::<1>::new(POINT, [axis])?,
                LinearSpring::isotropic(sec.point_stiffness.unwrap_or(0.0))?,
                Damping::modal(sec.damping_ratio)?,
                SVector::<f64, 1>::new(t.point),
            );
            lower(level.with_optional_fade(sec.fade_band()), sec, kind, 2)
        })()
        .map_err(level_err(2))?;
        Ok((pose_level(sec, &t)?, l2, posture(sec, kind, q0, 3)?))
    }
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error> {
        let l = ctl.levels_mut();
        l.0.set_reference(t.pose())?;
        l.1.set_reference(SVector::<f64, 1>::new(t.point))
    }
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        tasks!(ctl, 0, 1, 2)
    }
}

impl<const N: usize> Levels<N> for PositionJointPosture<N> {
    fn build(
        sec: &RobotSection,
        kind: Kind,
        model: &Model<N>,
        q0: &SVector<f64, N>,
    ) -> Result<Self> {
        let t = targets(sec, model, q0)?;
        let j = joint_index::<N>(sec)?;
        Ok((
            position_level(sec, kind, &t)?,
            joint_level(sec, kind, j, &t)?,
            posture(sec, kind, q0, 3)?,
        ))
    }
    fn set(ctl: &mut Ctl<Self, N, 2>, t: &Targets) -> Result<(), phic::Error> {
        let l = ctl.levels_mut();
        l.0.set_reference(t.position)?;
        l.1.set_reference(SVector::<f64, 1>::new(t.joint))
    }
    fn tasks(ctl: &Ctl<Self, N, 2>) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        tasks!(ctl, 0, 1, 2)
    }
}

fn policy(kind: Kind, sec: &RobotSection) -> Result<Policy<f64>> {
    Ok(match kind {
        Kind::Classical => Policy::Classical,
        Kind::LocalTanks => Policy::LocalTanks,
        Kind::GlobalTank => Policy::GlobalTank(
            TankSpec::from(sec.global_tank)
                .params(sec.clutch_ramp)
                .map_err(|e| anyhow!("robot: {}", e.at(phic::error::Site::GlobalTank)))?,
        ),
    })
}

/// The plant, controller and start of a robot scenario.
pub fn setup<L: Levels<N>, const N: usize>(
    sc: &Scenario,
    kind: Kind,
) -> Result<(Plant<N, 2>, Ctl<L, N, 2>, SVector<f64, N>)> {
    let sec = section(sc)?;
    let robot = sec.robot::<N>()?;
    let plant = Plant::new(&robot.desc)?;
    let q0 = SVector::<f64, N>::from_iterator(sc.q0.iter().copied());
    let levels = L::build(sec, kind, &plant.model, &q0)?;
    let mut ctl = Controller::new(levels, policy(kind, sec)?, sc.period())
        .map_err(|e| anyhow!("robot controller: {e}"))?;
    crate::run::apply_loop_settings(&mut ctl, sc)?;
    Ok((plant, ctl, q0))
}

fn section(sc: &Scenario) -> Result<&RobotSection> {
    sc.robot
        .as_ref()
        .ok_or_else(|| anyhow!("scenario robot needs a [robot] table"))
}

/// One run of a robot scenario through [`crate::run::drive`] (the same
/// closed loop as the built-in scenarios); the reference steps set levels
/// 1 and 2.
fn run_levels<L: Levels<N>, const N: usize>(
    sc: &Scenario,
    kind: Kind,
    opts: &SimOptions,
    step_times: &mut Vec<f64>,
    progress: &dyn Fn(u64),
    sink: &mut dyn FnMut(&Sample) -> Result<()>,
) -> Result<Vec<Sample>> {
    let (plant, mut ctl, q0) = setup::<L, N>(sc, kind)?;
    let start = targets(section(sc)?, &plant.model, &q0)?;
    let mut steps = sc.steps.clone();
    steps.sort_by(|a, b| a.time.total_cmp(&b.time));
    let h = sc.period();
    let mut next = 0;
    let mut events = move |t: f64, ctl: &mut Ctl<L, N, 2>| -> Result<bool> {
        let mut changed = false;
        while next < steps.len() && steps[next].time <= t + 0.5 * h {
            let target = Targets::stepped(&start, &steps[next]);
            L::set(ctl, &target).map_err(|e| anyhow!("step: {e}"))?;
            next += 1;
            changed = true;
        }
        Ok(changed)
    };
    crate::run::drive(
        &plant,
        &mut ctl,
        q0,
        opts,
        &mut events,
        step_times,
        progress,
        sink,
    )
}

/// Calls `$f::<Levels, N>` for the scenario's template and joint count.
macro_rules! dispatch {
    ($sc:expr, $f:ident, $($arg:expr),*) => {{
        let sec = section($sc)?;
        match ($sc.q0.len(), sec.template) {
            (6, Template::PosePosture) => $f::<PosePosture<6>, 6>($($arg),*),
            (7, Template::PosePosture) => $f::<PosePosture<7>, 7>($($arg),*),
            (6, Template::PositionOrientationPosture) => $f::<PositionOrientationPosture<6>, 6>($($arg),*),
            (7, Template::PositionOrientationPosture) => $f::<PositionOrientationPosture<7>, 7>($($arg),*),
            (6, Template::PoseJointPosture) => $f::<PoseJointPosture<6>, 6>($($arg),*),
            (7, Template::PoseJointPosture) => $f::<PoseJointPosture<7>, 7>($($arg),*),
            (6, Template::PosePointPosture) => $f::<PosePointPosture<6>, 6>($($arg),*),
            (7, Template::PosePointPosture) => $f::<PosePointPosture<7>, 7>($($arg),*),
            (6, Template::PositionJointPosture) => $f::<PositionJointPosture<6>, 6>($($arg),*),
            (7, Template::PositionJointPosture) => $f::<PositionJointPosture<7>, 7>($($arg),*),
            (n, _) => Err(anyhow!("q0 has {n} entries: --robot handles robots with 6 or 7 joints")),
        }
    }};
}

/// Runs one controller on a robot scenario (see [`crate::run::run_streaming`]).
pub fn run(
    sc: &Scenario,
    kind: Kind,
    opts: &SimOptions,
    step_times: &mut Vec<f64>,
    progress: &dyn Fn(u64),
    sink: &mut dyn FnMut(&Sample) -> Result<()>,
) -> Result<Vec<Sample>> {
    dispatch!(sc, run_levels, sc, kind, opts, step_times, progress, sink)
}

fn dynamics_levels<L: Levels<N>, const N: usize>(
    sc: &Scenario,
    q: &[f64],
    qd: &[f64],
) -> Result<serde_json::Value> {
    use phic::model::{Dynamics, FrameKinematics, RobotModel};
    use serde_json::json;
    let (plant, mut ctl, q0) = setup::<L, N>(sc, Kind::Classical)?;
    let vec = |v: &[f64], what: &str| -> Result<SVector<f64, N>> {
        if v.is_empty() {
            return Ok(if what == "q" { q0 } else { SVector::zeros() });
        }
        if v.len() != N {
            bail!(
                "--{what} needs {N} values (the robot's joints), got {}",
                v.len()
            );
        }
        Ok(SVector::from_column_slice(v))
    };
    let (q, qd) = (vec(q, "q")?, vec(qd, "qd")?);
    let e = |e: phic::Error| anyhow!("{e}");
    let mut d = Dynamics::default();
    plant.model.dynamics(&q, &qd, &mut d).map_err(e)?;
    ctl.reset(&plant.model, &q).map_err(e)?;
    ctl.evaluate(&plant.model, &q, &qd).map_err(e)?;
    let sec = section(sc)?;
    let robot = sec.robot::<N>()?;
    let mut frames = Vec::new();
    for (name, id) in robot
        .frames
        .iter()
        .take(if sec.point.is_some() { 2 } else { 1 })
    {
        let pose = plant.model.frame_pose(*id, &q).map_err(e)?;
        let (mut j, mut jd) = (SMatrix::<f64, 6, N>::zeros(), SMatrix::<f64, 6, N>::zeros());
        plant
            .model
            .frame_jacobian(*id, &q, &qd, &mut j, &mut jd)
            .map_err(e)?;
        frames.push(json!({
            "link": name,
            "position": pose.translation.vector.iter().copied().collect::<Vec<_>>(),
            "rotation": rows(pose.rotation.to_rotation_matrix().matrix()),
            "J": rows(&j),
        }));
    }
    let levels: Vec<_> = L::tasks(&ctl)
        .into_iter()
        .enumerate()
        .map(|(i, (x, j))| json!({"level": i + 1, "x": x, "J": j}))
        .collect();
    Ok(json!({
        "robot": robot.name,
        "template": sec.template.name(),
        "joints": robot.joint_names().to_vec(),
        "q": q.iter().copied().collect::<Vec<_>>(),
        "qd": qd.iter().copied().collect::<Vec<_>>(),
        "M": rows(&d.mass), "C": rows(&d.coriolis),
        "g": d.gravity.iter().copied().collect::<Vec<_>>(),
        "frames": frames,
        "levels": levels,
    }))
}

/// `dynamics --robot`: `M`, `C`, `g`, the frames' poses and Jacobians and
/// the levels' task coordinates and Jacobians at `q` (default `q0`), `q̇`
/// (default 0) as JSON.
pub fn dynamics(sc: &Scenario, q: &[f64], qd: &[f64]) -> Result<serde_json::Value> {
    dispatch!(sc, dynamics_levels, sc, q, qd)
}

/// `urdf --robot`: a summary of the loaded tree (joints with limits, bodies
/// with mass, frames) as JSON.
pub fn summary(parts: &RobotParts) -> serde_json::Value {
    use serde_json::json;
    let total: f64 = parts.bodies.iter().map(|b| b.mass).sum();
    json!({
        "robot": parts.name,
        "joints": parts.bodies.len(),
        "mass_moved_kg": total,
        "gravity": parts.gravity,
        "bodies": parts.bodies.iter().zip(&parts.joints).enumerate().map(|(i, (b, j))| json!({
            "index": i,
            "joint": j.name,
            "link": b.name,
            "kind": match b.joint { phic::model::JointKind::Revolute => "revolute", phic::model::JointKind::Prismatic => "prismatic" },
            "parent": b.parent.and_then(|p| parts.bodies.get(p)).map(|p| p.name),
            "axis": b.axis,
            "mass": b.mass,
            "com": b.com,
            "limits": {"lower": finite_or_null(j.limits.lower), "upper": finite_or_null(j.limits.upper),
                       "velocity": j.limits.velocity, "effort": j.limits.effort},
            "damping": j.dynamics.damping,
            "friction": j.dynamics.friction,
        })).collect::<Vec<_>>(),
        "frames": parts.frames.iter().enumerate().map(|(k, f)| json!({
            "id": k, "link": f.name, "body": parts.bodies.get(f.body).map(|b| b.name),
            "xyz": f.origin.xyz, "rpy": f.origin.rpy,
        })).collect::<Vec<_>>(),
    })
}

/// The CSV units of a robot scenario: per level (`m+rad` a pose, `m` a
/// position or point, `rad` an orientation, a revolute joint or the
/// posture; `m` a prismatic joint), per joint prismatic or not.
pub fn units(sec: &RobotSection, n: usize) -> crate::output::Units {
    let prismatic: Vec<bool> = match sec.parts() {
        Ok(p) => p
            .bodies
            .iter()
            .map(|b| b.joint == phic::model::JointKind::Prismatic)
            .collect(),
        Err(_) => vec![false; n],
    };
    let joint_unit = sec
        .joint
        .as_ref()
        .and_then(|j| {
            sec.parts()
                .ok()?
                .joints
                .iter()
                .find(|i| i.name == j.as_str())
                .map(|i| i.kind == phic::model::JointKind::Prismatic)
        })
        .map_or("rad", |p| if p { "m" } else { "rad" });
    let posture = if prismatic.iter().any(|p| *p) {
        "m+rad"
    } else {
        "rad"
    };
    let task = match sec.template {
        Template::PosePosture => vec!["m+rad", posture],
        Template::PositionOrientationPosture => vec!["m", "rad", posture],
        Template::PoseJointPosture => vec!["m+rad", joint_unit, posture],
        Template::PosePointPosture => vec!["m+rad", "m", posture],
        Template::PositionJointPosture => vec!["m", joint_unit, posture],
    };
    crate::output::Units { task, prismatic }
}

fn finite_or_null(x: f64) -> serde_json::Value {
    if x.is_finite() {
        serde_json::json!(x)
    } else {
        serde_json::Value::Null
    }
}
