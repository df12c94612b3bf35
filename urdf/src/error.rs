//! The error type of the URDF import.

use std::fmt;

use phic::error::Field;

/// Everything that can go wrong when importing a URDF document.
///
/// Each variant names the link, joint or frame at fault (as written in the
/// document or in [`crate::Options`]).
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum UrdfError {
    /// The document is not well-formed XML or not a URDF `urdf-rs` can read
    /// (its message is kept).
    Parse(String),
    /// Two `<link>` elements with the same name.
    DuplicateLink {
        /// The link.
        link: String,
    },
    /// Two `<joint>` elements with the same name.
    DuplicateJoint {
        /// The joint.
        joint: String,
    },
    /// A joint type URDF does not define.
    UnknownJointType {
        /// The joint.
        joint: String,
        /// Its `type` attribute.
        kind: String,
    },
    /// A `floating`, `planar` or `spherical` joint (the tree has one degree
    /// of freedom per joint and a fixed base).
    UnsupportedJoint {
        /// The joint.
        joint: String,
        /// Its type.
        kind: &'static str,
    },
    /// A movable joint with `<mimic>` (its coordinate would not be
    /// independent); lock it (see [`crate::Options::lock`]) to keep it out.
    Mimic {
        /// The joint.
        joint: String,
        /// The joint it mimics.
        mimics: String,
    },
    /// A joint names a link the document does not define.
    UnknownLink {
        /// The joint.
        joint: String,
        /// The missing link.
        link: String,
    },
    /// A link is the child of two joints.
    TwoParents {
        /// The link.
        link: String,
        /// The two joints.
        joints: [String; 2],
    },
    /// More than one link is the child of no joint.
    MultipleRoots {
        /// The root links.
        links: Vec<String>,
    },
    /// Links that cannot be reached from the root: they lie on a kinematic
    /// loop (or the document has no root at all).
    KinematicLoop {
        /// The links on or behind the loop.
        links: Vec<String>,
    },
    /// The document has no link.
    NoLinks,
    /// A joint axis of zero length or not finite.
    BadAxis {
        /// The joint.
        joint: String,
    },
    /// [`crate::Options::lock`] names a joint the document does not define.
    UnknownLockedJoint {
        /// The joint.
        joint: String,
    },
    /// [`crate::Options::lock`] names a joint that is not revolute,
    /// continuous or prismatic, or names it twice, or gives a non-finite value.
    CannotLock {
        /// The joint.
        joint: String,
    },
    /// [`crate::Options::frames`] names a link the document does not define.
    UnknownFrame {
        /// The link name.
        frame: String,
    },
    /// A requested frame is on the fixed base (the root link or a link fixed
    /// to it): it does not move, and a [`phic::model::FrameDesc`] must be on
    /// a body.
    FrameOnFixedBase {
        /// The link name.
        frame: String,
    },
    /// [`crate::Options::frames`] does not have `F` entries.
    FrameCount {
        /// `F`.
        expected: usize,
        /// The length of [`crate::Options::frames`].
        given: usize,
    },
    /// After locking, the number of movable joints differs from `N`.
    JointCount {
        /// `N`.
        expected: usize,
        /// The movable joints found.
        found: usize,
        /// Their names, in body order.
        movable: Vec<String>,
    },
    /// A link's mass is negative or not finite.
    BadMass {
        /// The link.
        link: String,
        /// The mass (kg).
        mass: f64,
    },
    /// A link's inertia is not finite, not positive semi-definite, violates
    /// the triangle inequality of principal moments, or is nonzero on a zero
    /// mass (`reason` says which).
    BadInertia {
        /// The link.
        link: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// A movable joint carries no mass at all: its child link and every link
    /// downstream of it (after merging) have zero mass, so its column of
    /// `M(q)` is zero and `M` is singular.
    MasslessSubtree {
        /// The joint.
        joint: String,
        /// Its child link.
        link: String,
    },
    /// [`phic::model::KinematicTree::new`] refused the description; `site` is
    /// the link of the body, the frame, or `gravity`.
    Model {
        /// The link (body), frame, or `gravity`.
        site: String,
        /// The field it refused.
        field: Field,
    },
}

fn list(names: &[String]) -> String {
    names.join(", ")
}

impl fmt::Display for UrdfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Parse(m) => write!(f, "URDF parse error: {m}"),
            Self::DuplicateLink { link } => write!(f, "link `{link}` is defined twice"),
            Self::DuplicateJoint { joint } => write!(f, "joint `{joint}` is defined twice"),
            Self::UnknownJointType { joint, kind } => {
                write!(f, "joint `{joint}` has unknown type `{kind}`")
            }
            Self::UnsupportedJoint { joint, kind } => write!(
                f,
                "joint `{joint}` is {kind}: only revolute, continuous, prismatic and fixed joints are supported"
            ),
            Self::Mimic { joint, mimics } => write!(
                f,
                "joint `{joint}` mimics `{mimics}`: mimic joints are not supported (lock it)"
            ),
            Self::UnknownLink { joint, link } => {
                write!(f, "joint `{joint}` refers to undefined link `{link}`")
            }
            Self::TwoParents { link, joints } => write!(
                f,
                "link `{link}` has two parents (joints `{}` and `{}`)",
                joints[0], joints[1]
            ),
            Self::MultipleRoots { links } => {
                write!(f, "more than one root link: {}", list(links))
            }
            Self::KinematicLoop { links } => write!(
                f,
                "kinematic loop: links not reachable from the root: {}",
                list(links)
            ),
            Self::NoLinks => f.write_str("the document has no link"),
            Self::BadAxis { joint } => {
                write!(f, "joint `{joint}` has a zero or non-finite axis")
            }
            Self::UnknownLockedJoint { joint } => {
                write!(f, "cannot lock joint `{joint}`: no such joint")
            }
            Self::CannotLock { joint } => write!(
                f,
                "cannot lock joint `{joint}`: not revolute, continuous or prismatic, locked twice, or a non-finite value"
            ),
            Self::UnknownFrame { frame } => write!(f, "frame `{frame}`: no such link"),
            Self::FrameOnFixedBase { frame } => write!(
                f,
                "frame `{frame}` is on the fixed base (no movable joint above it)"
            ),
            Self::FrameCount { expected, given } => {
                write!(f, "{given} frames requested, the model has {expected}")
            }
            Self::JointCount {
                expected,
                found,
                movable,
            } => write!(
                f,
                "the model has {expected} joints but the URDF has {found} movable joints after locking: {}",
                list(movable)
            ),
            Self::BadMass { link, mass } => write!(f, "link `{link}` has mass {mass}"),
            Self::BadInertia { link, reason } => {
                write!(f, "link `{link}` has an unphysical inertia: {reason}")
            }
            Self::MasslessSubtree { joint, link } => write!(
                f,
                "joint `{joint}` moves no mass: link `{link}` and everything below it are massless"
            ),
            Self::Model { site, field } => {
                write!(f, "the model refused `{site}`: invalid {field:?}")
            }
        }
    }
}

impl std::error::Error for UrdfError {}
