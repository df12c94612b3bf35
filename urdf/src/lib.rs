//! URDF import for [`phic`]: a URDF document to a [`TreeDesc`] and a
//! [`KinematicTree`], as a robot-control engineer starting from a robot's
//! URDF needs it (the reduced model of Pinocchio, with locked joints).
//!
//! ```
//! use nalgebra::SVector;
//! use phic::model::{KinematicTree, RobotModel};
//! use phic_urdf::{load, Options};
//!
//! let urdf = r#"<robot name="pendulum">
//!   <link name="base"/>
//!   <link name="arm">
//!     <inertial>
//!       <origin xyz="0 0 -0.5"/>
//!       <mass value="2"/>
//!       <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/>
//!     </inertial>
//!   </link>
//!   <link name="tip"/>
//!   <joint name="shoulder" type="revolute">
//!     <parent link="base"/> <child link="arm"/>
//!     <origin xyz="0 0 1" rpy="0 0 0"/> <axis xyz="0 1 0"/>
//!     <limit lower="-2" upper="2" effort="30" velocity="3"/>
//!   </joint>
//!   <joint name="tip_joint" type="fixed">
//!     <parent link="arm"/> <child link="tip"/> <origin xyz="0 0 -1"/>
//!   </joint>
//! </robot>"#;
//! let options = Options { frames: vec!["tip".into()], ..Options::default() };
//! let robot = load::<1, 1>(urdf, &options)?;
//! assert_eq!(robot.joint_names(), ["shoulder"]);
//! assert_eq!(robot.joints[0].limits.upper, 2.0);
//! let model: KinematicTree<f64, 1, 1> = robot.model()?;
//! let mut g = SVector::<f64, 1>::zeros();
//! model.gravity(&SVector::from([0.5]), &mut g)?;
//! // g = ∂U/∂q = m g_0 l sin q for a mass 2 kg at 0.5 m below the axis.
//! assert!((g[0] - 2.0 * 9.81 * 0.5 * 0.5f64.sin()).abs() < 1e-12);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## Mapping
//!
//! - The URDF joint frame convention is the one of [`TreeDesc`]: a joint's
//!   `<origin>` places the joint frame in the parent *link* frame, the child
//!   link frame is the joint frame moved by the joint (rotated by `q` about
//!   `<axis>`, or translated by `q` along it), and `<axis>` is expressed in
//!   the joint frame. So a movable joint becomes the [`BodyDesc`] of its child
//!   link with `origin` and `axis` copied (the axis normalised; an omitted
//!   `<axis>` is `(1, 0, 0)`, as URDF specifies), and
//!   [`TreeDesc::write_urdf`] is the inverse mapping: import(export(d))
//!   gives `d` back bit for bit for the built-in models.
//! - Body names are the child link names; joint names are in
//!   [`Robot::joints`]. Bodies are in document order of their joints as far
//!   as parents precede children (a stable topological order).
//! - The root link is the fixed base (the world frame): URDF has no
//!   gravity, [`Options::gravity`] gives it.
//! - A `fixed` joint, and a joint locked by [`Options::lock`] (a fixed joint
//!   at the given position, like Pinocchio's `buildReducedModel`), merges its
//!   child link into the body that carries its parent link: masses add, the
//!   centre of mass is the mass-weighted mean, inertias are rotated into the
//!   body frame and moved to the common centre of mass with the
//!   parallel-axis theorem; a movable joint below it has its `origin`
//!   composed with the fixed placement. Links on the fixed base (merged into
//!   the root) do not move and are dropped from the dynamics (their
//!   inertials are still checked).
//! - An `<inertial>` `<origin>` places the inertial frame in the link: the
//!   centre of mass is its `xyz`, the inertia tensor is rotated by its `rpy`
//!   into the link frame. A link without `<inertial>` is massless.
//! - [`Options::frames`] names links: each becomes a [`FrameDesc`] on the
//!   body carrying the link, placed where the link's frame is.
//! - `continuous` is revolute without position limits; `floating`, `planar`,
//!   `spherical` joints and movable `mimic` joints are refused (a locked
//!   mimic joint is fine: it is fixed).
//!
//! ## Checks
//!
//! Besides the structure (one root, no loop, no link with two parents, known
//! links, joint types and names), every link's inertial is checked: the mass
//! finite and `≥ 0`; the inertia finite, symmetric positive semi-definite
//! with principal moments satisfying the triangle inequality (relative
//! tolerance 1e-9), zero on a zero mass ([`UrdfError::BadMass`],
//! [`UrdfError::BadInertia`]). A movable joint whose *subtree* is massless —
//! its child link, everything merged into it and every body below it all
//! have zero mass — moves no inertia at all, so its column of `M(q)` is zero
//! at every `q`: [`UrdfError::MasslessSubtree`]. A massless link is otherwise
//! fine (an intermediate link carrying only further joints). Not caught:
//! mass distributions that make `M` singular only through geometry (a
//! revolute joint whose subtree is a point mass on its axis).
//!
//! ## Names
//!
//! [`TreeDesc`] holds `&'static str` names. [`load`] leaks the names it uses
//! (body, joint and frame names: a few hundred bytes for a typical arm) once
//! per call with [`Box::leak`]; load a model once at start-up, not in a loop.
//!
//! ## A custom robot and a custom hierarchy
//!
//! A three-joint arm of your own (a base yaw joint, two pitch joints, a
//! tool frame on a fixed joint) and a hierarchy of your own: level 1 the
//! tool's height `z` and forward position `x` (2), level 2 the posture of
//! all joints (over-full: 1 direction left), with a local tank on level 2.
//! Any task of `phic::task` stacks the same way, up to 8 levels.
//!
//! ```
//! use nalgebra::{SMatrix, SVector};
//! use phic::controller::{Controller, Policy, TaskLevel};
//! use phic::model::FrameKinematics;
//! use phic::tank::TankParams;
//! use phic::task::{Damping, FramePosition, JointTask, LinearSpring};
//!
//! let link = |name: &str, mass: f64, z: f64| format!(
//!     r#"<link name="{name}"><inertial><origin xyz="0 0 {z}"/><mass value="{mass}"/>
//!        <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.005"/></inertial></link>"#);
//! let joint = |name: &str, parent: &str, child: &str, z: f64, axis: &str| format!(
//!     r#"<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
//!        <origin xyz="0 0 {z}"/><axis xyz="{axis}"/>
//!        <limit lower="-3" upper="3" effort="50" velocity="2"/></joint>"#);
//! let urdf = format!(
//!     r#"<robot name="arm3"><link name="base"/>{}{}{}<link name="tool"/>{}{}{}
//!        <joint name="tool_joint" type="fixed"><parent link="upper"/><child link="tool"/>
//!        <origin xyz="0 0 0.4"/></joint></robot>"#,
//!     link("turret", 2.0, 0.05), link("lower", 1.5, 0.2), link("upper", 1.0, 0.2),
//!     joint("yaw", "base", "turret", 0.1, "0 0 1"),
//!     joint("shoulder", "turret", "lower", 0.1, "0 1 0"),
//!     joint("elbow", "lower", "upper", 0.4, "0 1 0"));
//! let options = phic_urdf::Options { frames: vec!["tool".into()], ..Default::default() };
//! let robot = phic_urdf::load::<3, 1>(&urdf, &options)?;
//! let model = robot.model::<f64>()?;
//! let tool = robot.frame("tool").ok_or("no tool frame")?;
//!
//! let q0 = SVector::<f64, 3>::new(0.0, 0.4, 0.8);
//! let p0 = model.frame_pose(tool, &q0)?.translation.vector;
//! let l1 = TaskLevel::new(
//!     FramePosition::<2>::new(tool, [2, 0])?,        // world z, then x (m)
//!     LinearSpring::isotropic(300.0)?,               // N/m
//!     Damping::modal(0.7)?,
//!     SVector::<f64, 2>::new(p0.z + 0.05, p0.x),     // 5 cm up
//! );
//! let l2 = TaskLevel::new(
//!     JointTask::identity(),
//!     LinearSpring::isotropic(10.0)?,                // N·m/rad
//!     Damping::modal(0.7)?,
//!     q0,
//! )
//! .with_drift_gain(SMatrix::identity() * 5.0)        // 1/s
//! .with_tank(TankParams::new(0.0, 0.1, 1.0, 0.0)?);  // E^init, E^min, E^max, δ (J)
//! let mut ctl = Controller::new((l1, l2), Policy::LocalTanks, 1e-3)?;
//! ctl.reset(&model, &q0)?;
//! let out = ctl.step(&model, &q0, &SVector::zeros())?;
//! // At rest the torque is the gravity compensation plus the level-1 spring
//! // pulling the tool up: J_1ᵀ F_1 (level 2 is at its goal, its tank empty).
//! let mut g = SVector::<f64, 3>::zeros();
//! phic::model::RobotModel::gravity(&model, &q0, &mut g)?;
//! assert!((out.torque - g).norm() > 1.0);
//! assert_eq!(out.diagnostics.levels().len(), 2);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## The Panda
//!
//! [`panda`] ships the Franka Emika Panda (`data/panda.urdf`, from
//! `example-robot-data` 6.0.0) and loads it reduced to its seven arm joints;
//! the tests check it against finite differences of itself and against
//! Pinocchio's reduced model of the same file.

#![forbid(unsafe_code)]

pub mod codegen;
mod error;
mod merge;
pub mod panda;

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap, HashSet};

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use phic::error::Site;
use phic::model::{BodyDesc, FrameDesc, FrameId, JointKind, KinematicTree, Placement, TreeDesc};
use phic::Real;

pub use error::UrdfError;
use merge::{check_inertial, Mass};

/// Options of [`load`].
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// Joints to lock, with their positions (rad or m): each becomes a fixed
    /// joint at that position.
    pub lock: Vec<(String, f64)>,
    /// Links that become the `F` frames of the model, in order (frame `k` is
    /// `FrameId(k)`).
    pub frames: Vec<String>,
    /// Gravitational acceleration in the world (root link) frame, m/s².
    pub gravity: [f64; 3],
}

impl Default for Options {
    /// No locked joint, no frame, gravity `[0, 0, −9.81]`.
    fn default() -> Self {
        Self {
            lock: Vec::new(),
            frames: Vec::new(),
            gravity: [0.0, 0.0, -9.81],
        }
    }
}

/// Joint limits as the URDF `<limit>` gives them.
///
/// `lower`/`upper` are `∓∞` for a `continuous` joint. Otherwise the numbers
/// are those `urdf-rs` reads: an omitted `<limit>` or attribute reads as its
/// default (zero in URDF 1.0/1.1 documents; per `urdf-rs`, "no limit",
/// infinity, from URDF 1.2 on).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower position limit (rad or m).
    pub lower: f64,
    /// Upper position limit (rad or m).
    pub upper: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// Effort limit (N·m or N).
    pub effort: f64,
}

/// Joint dynamics as the URDF `<dynamics>` gives them (zero when absent).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct JointDynamics {
    /// Viscous damping (N·m·s/rad or N·s/m).
    pub damping: f64,
    /// Static friction (N·m or N).
    pub friction: f64,
}

/// What the URDF says about one movable joint (body `i` of the tree).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct JointInfo {
    /// The joint name.
    pub name: &'static str,
    /// Its child link (the body name).
    pub link: &'static str,
    /// Revolute (also `continuous`) or prismatic.
    pub kind: JointKind,
    /// Position, velocity and effort limits.
    pub limits: JointLimits,
    /// Damping and friction.
    pub dynamics: JointDynamics,
}

/// A robot loaded from URDF: `N` movable joints, `F` frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot<const N: usize, const F: usize> {
    /// The robot name (`<robot name>`).
    pub name: String,
    /// The tree description (validated: [`Robot::model`] succeeds).
    pub desc: TreeDesc<N, F>,
    /// Joint `i` of the tree (body `i`).
    pub joints: [JointInfo; N],
    /// The frames by name (the link names of [`Options::frames`]).
    pub frames: [(&'static str, FrameId); F],
}

impl<const N: usize, const F: usize> Robot<N, F> {
    /// The validated kinematic tree in scalar type `T`.
    pub fn model<T: Real>(&self) -> Result<KinematicTree<T, N, F>, UrdfError> {
        KinematicTree::new(&self.desc).map_err(|e| model_error(&self.desc, e))
    }

    /// The joint names, in body order.
    pub fn joint_names(&self) -> [&'static str; N] {
        self.joints.map(|j| j.name)
    }

    /// The frame on link `name`, if it was requested.
    pub fn frame(&self, name: &str) -> Option<FrameId> {
        self.frames.iter().find(|(n, _)| *n == name).map(|f| f.1)
    }

    /// Index of the joint (body) called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
}

/// Maps an error of [`KinematicTree::new`] back to the link or frame name.
fn model_error<const N: usize, const F: usize>(desc: &TreeDesc<N, F>, e: phic::Error) -> UrdfError {
    match e {
        phic::Error::InvalidParameter { site, field } => {
            let name = match site {
                Site::Body(k) => desc.bodies.get(usize::from(k)).map(|b| b.name),
                Site::Frame(k) => desc.frames.get(usize::from(k)).map(|f| f.name),
                _ => Some("gravity"),
            };
            UrdfError::Model {
                site: name.unwrap_or("?").to_string(),
                field,
            }
        }
        other => UrdfError::Parse(format!("unexpected model error: {other}")),
    }
}

fn leak(s: &str) -> &'static str {
    Box::leak(s.to_owned().into_boxed_str())
}

/// The joint types of the document by joint name, read before `urdf-rs`
/// (which only reports "unknown variant" for an unknown type).
fn check_joint_types(text: &str) -> Result<(), UrdfError> {
    const KNOWN: [&str; 7] = [
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "spherical",
    ];
    let doc = roxmltree::Document::parse(text).map_err(|e| UrdfError::Parse(e.to_string()))?;
    for j in doc
        .root_element()
        .children()
        .filter(|n| n.has_tag_name("joint"))
    {
        let kind = j.attribute("type").unwrap_or("");
        if !KNOWN.contains(&kind) {
            return Err(UrdfError::UnknownJointType {
                joint: j.attribute("name").unwrap_or("").to_string(),
                kind: kind.to_string(),
            });
        }
    }
    Ok(())
}

fn iso(p: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(Vector3::from(p.xyz.0)),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

/// Roll, pitch, yaw of `R = Rz(yaw) Ry(pitch) Rx(roll)`, accurate at and
/// near the singularity `pitch = ±π/2`.
///
/// `pitch = atan2(−r₂₀, |(r₀₀, r₁₀)|)` (well conditioned, unlike `asin`),
/// `yaw = atan2(r₁₀, r₀₀)` (0 at the singularity), and the roll from what is
/// left, `Rx(roll) = Ry(pitch)ᵀ Rz(yaw)ᵀ R`, so that an inaccurate yaw near
/// the singularity is absorbed by the roll. (`nalgebra`'s `euler_angles`
/// uses `asin` and loses half the digits near the singularity, and its
/// branch at the singularity does not reproduce the rotation.)
pub(crate) fn rpy_of(r: &Rotation3<f64>) -> [f64; 3] {
    let m = r.matrix();
    let c = m[(0, 0)].hypot(m[(1, 0)]);
    let pitch = (-m[(2, 0)]).atan2(c);
    let yaw = if c > 0.0 {
        m[(1, 0)].atan2(m[(0, 0)])
    } else {
        0.0
    };
    let rest = Rotation3::from_axis_angle(&Vector3::y_axis(), -pitch)
        * Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw)
        * r;
    let k = rest.matrix();
    let roll = k[(2, 1)].atan2(k[(1, 1)]);
    [roll, pitch, yaw]
}

/// A placement from an isometry (roll-pitch-yaw of its rotation).
fn placement(t: &Isometry3<f64>) -> Placement {
    Placement {
        xyz: t.translation.vector.into(),
        rpy: rpy_of(&t.rotation.to_rotation_matrix()),
    }
}

/// `parent * origin` as a placement; exactly `origin` when `parent` is the
/// identity (so that export followed by import reproduces the numbers).
fn compose(parent: &Isometry3<f64>, origin: &urdf_rs::Pose) -> Placement {
    if *parent == Isometry3::identity() {
        Placement {
            xyz: origin.xyz.0,
            rpy: origin.rpy.0,
        }
    } else {
        placement(&(parent * iso(origin)))
    }
}

/// How a joint enters the tree.
#[derive(Copy, Clone, Debug, PartialEq)]
enum Role {
    /// A movable joint: a body.
    Movable(JointKind),
    /// Fixed (or locked) at this motion (identity for a fixed joint).
    Fixed(Isometry3<f64>),
}

fn unit_axis(j: &urdf_rs::Joint) -> Result<Vector3<f64>, UrdfError> {
    let a = Vector3::from(j.axis.xyz.0);
    let n = a.norm();
    if !n.is_finite() || n == 0.0 {
        return Err(UrdfError::BadAxis {
            joint: j.name.clone(),
        });
    }
    Ok(a / n)
}

fn kind_name(t: &urdf_rs::JointType) -> &'static str {
    use urdf_rs::JointType as J;
    match t {
        J::Revolute => "revolute",
        J::Continuous => "continuous",
        J::Prismatic => "prismatic",
        J::Fixed => "fixed",
        J::Floating => "floating",
        J::Planar => "planar",
        J::Spherical => "spherical",
    }
}

/// The role of each joint, after locking.
fn roles(joints: &[urdf_rs::Joint], lock: &[(String, f64)]) -> Result<Vec<Role>, UrdfError> {
    use urdf_rs::JointType as J;
    let mut locked: HashMap<&str, f64> = HashMap::new();
    for (name, value) in lock {
        let Some(j) = joints.iter().find(|j| &j.name == name) else {
            return Err(UrdfError::UnknownLockedJoint {
                joint: name.clone(),
            });
        };
        let movable = matches!(j.joint_type, J::Revolute | J::Continuous | J::Prismatic);
        if !movable || !value.is_finite() || locked.insert(name, *value).is_some() {
            return Err(UrdfError::CannotLock {
                joint: name.clone(),
            });
        }
    }
    joints
        .iter()
        .map(|j| {
            let kind = match j.joint_type {
                J::Revolute | J::Continuous => JointKind::Revolute,
                J::Prismatic => JointKind::Prismatic,
                J::Fixed => return Ok(Role::Fixed(Isometry3::identity())),
                ref other => {
                    return Err(UrdfError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: kind_name(other),
                    })
                }
            };
            let axis = unit_axis(j)?;
            if let Some(&q) = locked.get(j.name.as_str()) {
                let motion = match kind {
                    JointKind::Revolute => Isometry3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::from_scaled_axis(axis * q),
                    ),
                    JointKind::Prismatic => Isometry3::from_parts(
                        Translation3::from(axis * q),
                        UnitQuaternion::identity(),
                    ),
                };
                return Ok(Role::Fixed(motion));
            }
            if let Some(m) = &j.mimic {
                return Err(UrdfError::Mimic {
                    joint: j.name.clone(),
                    mimics: m.joint.clone(),
                });
            }
            Ok(Role::Movable(kind))
        })
        .collect()
}

/// Where a link ended up: on the body of movable joint `owner` (`None`: the
/// fixed base), at placement `pose` in that body's frame.
#[derive(Copy, Clone, Debug)]
struct Placed {
    owner: Option<usize>,
    pose: Isometry3<f64>,
    /// `pose` as the document wrote it, when it is one joint origin (a link
    /// fixed straight to a body): kept so that frames exported by
    /// [`TreeDesc::write_urdf`] come back bit for bit.
    written: Option<Placement>,
}

/// The tree of the document: links by name, the joints below each link, the
/// root link.
struct Structure<'a> {
    link_index: HashMap<&'a str, usize>,
    children: Vec<Vec<usize>>,
    root: usize,
}

/// Checks names, references, one parent per link and one root.
fn structure<'a>(
    links: &'a [urdf_rs::Link],
    joints: &[urdf_rs::Joint],
) -> Result<Structure<'a>, UrdfError> {
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (k, l) in links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), k).is_some() {
            return Err(UrdfError::DuplicateLink {
                link: l.name.clone(),
            });
        }
    }
    let mut seen = HashSet::new();
    for j in joints {
        if !seen.insert(j.name.as_str()) {
            return Err(UrdfError::DuplicateJoint {
                joint: j.name.clone(),
            });
        }
    }
    let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for (k, j) in joints.iter().enumerate() {
        let find = |name: &str| {
            link_index
                .get(name)
                .copied()
                .ok_or_else(|| UrdfError::UnknownLink {
                    joint: j.name.clone(),
                    link: name.to_string(),
                })
        };
        let (p, c) = (find(&j.parent.link)?, find(&j.child.link)?);
        if let Some(other) = parent_joint[c] {
            return Err(UrdfError::TwoParents {
                link: j.child.link.clone(),
                joints: [joints[other].name.clone(), j.name.clone()],
            });
        }
        parent_joint[c] = Some(k);
        children[p].push(k);
    }
    let roots: Vec<usize> = (0..links.len())
        .filter(|&k| parent_joint[k].is_none())
        .collect();
    let root = match roots.as_slice() {
        [r] => *r,
        [] if links.is_empty() => return Err(UrdfError::NoLinks),
        [] => {
            return Err(UrdfError::KinematicLoop {
                links: links.iter().map(|l| l.name.clone()).collect(),
            })
        }
        _ => {
            return Err(UrdfError::MultipleRoots {
                links: roots.iter().map(|&k| links[k].name.clone()).collect(),
            })
        }
    };
    Ok(Structure {
        link_index,
        children,
        root,
    })
}

/// Movable joint `k`: its parent body (a movable joint index, `None`: the
/// fixed base) and its joint-frame origin in the parent body frame.
type Bodies = BTreeMap<usize, (Option<usize>, Placement)>;

/// Places every link, depth first from the root, on the body carrying it;
/// links not reached lie on a loop.
fn place(
    links: &[urdf_rs::Link],
    joints: &[urdf_rs::Joint],
    tree: &Structure<'_>,
    roles: &[Role],
) -> Result<(Vec<Placed>, Bodies), UrdfError> {
    let mut placed: Vec<Option<Placed>> = vec![None; links.len()];
    placed[tree.root] = Some(Placed {
        owner: None,
        pose: Isometry3::identity(),
        written: Some(Placement::IDENTITY),
    });
    let mut bodies = Bodies::new();
    let mut stack = vec![tree.root];
    while let Some(l) = stack.pop() {
        let Some(here) = placed[l] else { continue };
        for &k in tree.children[l].iter().rev() {
            let j = &joints[k];
            let c = tree.link_index[j.child.link.as_str()];
            let child = match roles[k] {
                Role::Movable(_) => {
                    bodies.insert(k, (here.owner, compose(&here.pose, &j.origin)));
                    Placed {
                        owner: Some(k),
                        pose: Isometry3::identity(),
                        written: Some(Placement::IDENTITY),
                    }
                }
                Role::Fixed(motion) => Placed {
                    owner: here.owner,
                    pose: here.pose * iso(&j.origin) * motion,
                    written: (here.pose == Isometry3::identity()
                        && motion == Isometry3::identity())
                    .then(|| compose(&here.pose, &j.origin)),
                },
            };
            placed[c] = Some(child);
            stack.push(c);
        }
    }
    let unreachable: Vec<String> = (0..links.len())
        .filter(|&k| placed[k].is_none())
        .map(|k| links[k].name.clone())
        .collect();
    if !unreachable.is_empty() {
        return Err(UrdfError::KinematicLoop { links: unreachable });
    }
    Ok((placed.into_iter().flatten().collect(), bodies))
}

/// Body order: movable joints in document order, parents first (Kahn's
/// algorithm taking the smallest ready joint index). Returns the joint of
/// each body and the body of each joint.
fn body_order(bodies: &Bodies) -> (Vec<usize>, HashMap<usize, usize>) {
    let mut order: Vec<usize> = Vec::new();
    let mut index_of: HashMap<usize, usize> = HashMap::new();
    let mut waiting: HashMap<usize, Vec<usize>> = HashMap::new();
    let mut ready = BinaryHeap::new();
    for (&k, (parent, _)) in bodies {
        match parent {
            None => ready.push(Reverse(k)),
            Some(p) => waiting.entry(*p).or_default().push(k),
        }
    }
    while let Some(Reverse(k)) = ready.pop() {
        index_of.insert(k, order.len());
        order.push(k);
        for c in waiting.remove(&k).unwrap_or_default() {
            ready.push(Reverse(c));
        }
    }
    (order, index_of)
}

/// Limits and dynamics of joint `j`.
fn joint_info(j: &urdf_rs::Joint, kind: JointKind, link: &'static str) -> JointInfo {
    let continuous = j.joint_type == urdf_rs::JointType::Continuous;
    let (lower, upper) = if continuous {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        (j.limit.lower, j.limit.upper)
    };
    JointInfo {
        name: leak(&j.name),
        link,
        kind,
        limits: JointLimits {
            lower,
            upper,
            velocity: j.limit.velocity,
            effort: j.limit.effort,
        },
        dynamics: j.dynamics.as_ref().map_or(
            JointDynamics {
                damping: 0.0,
                friction: 0.0,
            },
            |d| JointDynamics {
                damping: d.damping,
                friction: d.friction,
            },
        ),
    }
}

/// A robot loaded from URDF with its joint and frame counts known only at
/// run time ([`load_parts`]): what [`Robot`] holds, in vectors. Used by
/// tools that handle any robot ([`codegen`], the `phic-sim` command line);
/// [`Robot::try_from_parts`] makes a [`Robot`] of it.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotParts {
    /// The robot name (`<robot name>`).
    pub name: String,
    /// Bodies in topological order (one per movable joint).
    pub bodies: Vec<BodyDesc>,
    /// Frames, in the order of [`Options::frames`].
    pub frames: Vec<FrameDesc>,
    /// Joint `i` (body `i`).
    pub joints: Vec<JointInfo>,
    /// Gravitational acceleration in the world frame (m/s²).
    pub gravity: [f64; 3],
}

impl<const N: usize, const F: usize> Robot<N, F> {
    /// The robot of `parts` with `N` joints and `F` frames, validated by
    /// [`KinematicTree::new`]; [`UrdfError::JointCount`] or
    /// [`UrdfError::FrameCount`] if the counts differ.
    pub fn try_from_parts(parts: &RobotParts) -> Result<Self, UrdfError> {
        if parts.bodies.len() != N {
            return Err(UrdfError::JointCount {
                expected: N,
                found: parts.bodies.len(),
                movable: parts.joints.iter().map(|j| j.name.to_string()).collect(),
            });
        }
        if parts.frames.len() != F {
            return Err(UrdfError::FrameCount {
                expected: F,
                given: parts.frames.len(),
            });
        }
        let robot = Robot {
            name: parts.name.clone(),
            desc: TreeDesc {
                bodies: std::array::from_fn(|i| parts.bodies[i]),
                frames: std::array::from_fn(|k| parts.frames[k]),
                gravity: parts.gravity,
            },
            joints: std::array::from_fn(|i| parts.joints[i]),
            frames: std::array::from_fn(|k| {
                (
                    parts.frames[k].name,
                    FrameId(u8::try_from(k).unwrap_or(u8::MAX)),
                )
            }),
        };
        robot.model::<f64>()?;
        Ok(robot)
    }

    /// The robot as [`RobotParts`].
    pub fn parts(&self) -> RobotParts {
        RobotParts {
            name: self.name.clone(),
            bodies: self.desc.bodies.to_vec(),
            frames: self.desc.frames.to_vec(),
            joints: self.joints.to_vec(),
            gravity: self.desc.gravity,
        }
    }
}

/// Loads a URDF document as a robot with `N` movable joints (after locking)
/// and `F` frames (see the crate docs for the mapping and the checks).
///
/// The checks run in this order, the first failing one giving the error:
/// joint types, XML and URDF syntax, structure (names, links, parents,
/// root), every link's inertial, [`Options::lock`], then joint by joint
/// unsupported types, axes and mimic, loops, the joint count `N`, the frame
/// count `F`, massless subtrees, frame names, and last
/// [`KinematicTree::new`].
pub fn load<const N: usize, const F: usize>(
    urdf_text: &str,
    options: &Options,
) -> Result<Robot<N, F>, UrdfError> {
    let parts = load_checked(urdf_text, options, Some((N, F)))?;
    Robot::try_from_parts(&parts)
}

/// [`load`] for a robot whose joint count is not known at compile time:
/// every check of [`load`] but the counts and [`KinematicTree::new`]
/// (which needs them; [`Robot::try_from_parts`] runs it).
pub fn load_parts(urdf_text: &str, options: &Options) -> Result<RobotParts, UrdfError> {
    load_checked(urdf_text, options, None)
}

fn load_checked(
    urdf_text: &str,
    options: &Options,
    counts: Option<(usize, usize)>,
) -> Result<RobotParts, UrdfError> {
    check_joint_types(urdf_text)?;
    let doc = urdf_rs::read_from_string(urdf_text).map_err(|e| UrdfError::Parse(e.to_string()))?;
    let (links, joints) = (&doc.links, &doc.joints);
    let tree = structure(links, joints)?;
    // Every link's inertial, checked in the link frame.
    let inertials = links
        .iter()
        .map(|l| check_inertial(&l.name, &l.inertial))
        .collect::<Result<Vec<Mass>, UrdfError>>()?;
    let roles = roles(joints, &options.lock)?;
    let (placed, body_of_joint) = place(links, joints, &tree, &roles)?;
    let (order, index_of) = body_order(&body_of_joint);
    let n = order.len();
    if let Some((expected, f)) = counts {
        if n != expected {
            return Err(UrdfError::JointCount {
                expected,
                found: n,
                movable: order.iter().map(|&k| joints[k].name.clone()).collect(),
            });
        }
        if options.frames.len() != f {
            return Err(UrdfError::FrameCount {
                expected: f,
                given: options.frames.len(),
            });
        }
    }
    let parent_index = |i: usize| body_of_joint[&order[i]].0.map(|p| index_of[&p]);

    // Inertials, merged into their bodies.
    let mut masses: Vec<Vec<Mass>> = vec![Vec::new(); n];
    for (m, p) in inertials.iter().zip(&placed) {
        if let (Some(k), true) = (p.owner, m.mass > 0.0) {
            masses[index_of[&k]].push(m.placed(&p.pose));
        }
    }
    let merged: Vec<Mass> = masses.iter().map(|m| Mass::merge(m)).collect();

    // Every movable joint must move some mass.
    let mut subtree: Vec<f64> = merged.iter().map(|m| m.mass).collect();
    for i in (0..n).rev() {
        if let Some(p) = parent_index(i) {
            subtree[p] += subtree[i];
        }
    }
    if let Some(i) = subtree.iter().position(|&m| m == 0.0) {
        let j = &joints[order[i]];
        return Err(UrdfError::MasslessSubtree {
            joint: j.name.clone(),
            link: j.child.link.clone(),
        });
    }

    // Frames.
    let mut frames = Vec::with_capacity(options.frames.len());
    for name in &options.frames {
        let Some(&l) = tree.link_index.get(name.as_str()) else {
            return Err(UrdfError::UnknownFrame {
                frame: name.clone(),
            });
        };
        let Placed {
            owner: Some(k),
            pose,
            written,
        } = placed[l]
        else {
            return Err(UrdfError::FrameOnFixedBase {
                frame: name.clone(),
            });
        };
        frames.push(FrameDesc {
            name: leak(name),
            body: index_of[&k],
            origin: written.unwrap_or_else(|| placement(&pose)),
        });
    }

    let mut bodies = Vec::with_capacity(n);
    let mut infos = Vec::with_capacity(n);
    for (i, &k) in order.iter().enumerate() {
        let j = &joints[k];
        let Role::Movable(kind) = roles[k] else {
            unreachable!("only movable joints are ordered")
        };
        let link = leak(&j.child.link);
        let m = &merged[i];
        bodies.push(BodyDesc {
            name: link,
            parent: parent_index(i),
            joint: kind,
            axis: unit_axis(j)?.into(),
            origin: body_of_joint[&k].1,
            mass: m.mass,
            com: m.com.into(),
            inertia: m.inertia.into(),
        });
        infos.push(joint_info(j, kind, link));
    }
    Ok(RobotParts {
        name: doc.name.clone(),
        bodies,
        frames,
        joints: infos,
        gravity: options.gravity,
    })
}
