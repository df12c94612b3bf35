//! The planar 6-DOF arm of SPEC §6 (Fig. 3 of the paper) on the kinematic tree.
//!
//! ```text
//!   y ^                      φ_3 ... φ_6: absolute link angles from +x
//!     |          o----*----o----*----o ... (five 0.5 m links, • = 1 kg at the middle)
//!     |         / φ_2 = q_2
//!     |  joint 2 o   (revolute about z, at the top of the leg)
//!     |          |
//!     |          *  1 kg at 0.125 m (middle of the 0.25 m leg)
//!     |          |
//!     +--[=======#=======]-----------> x     joint 1: prismatic slider, q_1 = x (m)
//!   g = (0, −9.81, 0) m/s²
//! ```
//!
//! - Joint 1: prismatic along world `x`, `q_1` in m; the slider carries the
//!   0.25 m leg pointing `+y` from the slider to joint 2 (link 1, point mass
//!   1 kg at its middle).
//! - Joints 2–6: revolute about `z`, relative angles (rad); the absolute angle of
//!   link `k` is `φ_k = Σ_{j=2}^{k} q_j`, measured from `+x` (all zero: the five
//!   0.5 m links lie along `+x`). Each link is a massless bar with a 1 kg point
//!   mass in its middle (zero rotational inertia).
//! - TCP at the end of link 6: `x = q_1 + Σ_k 0.5 cos φ_k`,
//!   `y = 0.25 + Σ_k 0.5 sin φ_k`.
//! - Gravity along `−y`, 9.81 m/s².
//!
//! Body index `i` (0-based) carries joint `i + 1` of the paper's numbering.

use super::tree::{BodyDesc, FrameDesc, JointKind, KinematicTree, Placement, TreeDesc};
use super::FrameId;
use crate::{Error, Real};

/// Length of the leg carried by the slider (m).
pub const LEG_LENGTH: f64 = 0.25;
/// Length of each of the five revolute links (m).
pub const LINK_LENGTH: f64 = 0.5;
/// Point mass of each link (kg).
pub const LINK_MASS: f64 = 1.0;
/// Gravitational acceleration magnitude (m/s²), acting along `−y`.
pub const GRAVITY: f64 = 9.81;

/// The TCP frame (end of link 6, axes aligned with link 6).
pub const TCP: FrameId = FrameId(0);

/// The paper's start configuration (SPEC §6): `q_1` in m, `q_2..q_6` in rad.
pub const Q0: [f64; 6] = [0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355];

const Z: [f64; 3] = [0.0, 0.0, 1.0];

const fn link(name: &'static str, parent: usize, origin: Placement) -> BodyDesc {
    BodyDesc::point_mass(
        name,
        Some(parent),
        JointKind::Revolute,
        Z,
        origin,
        LINK_MASS,
        [0.5 * LINK_LENGTH, 0.0, 0.0],
    )
}

/// The plain-data description of the planar arm.
pub const PLANAR_ARM: TreeDesc<6, 1> = TreeDesc {
    bodies: [
        BodyDesc::point_mass(
            "slider",
            None,
            JointKind::Prismatic,
            [1.0, 0.0, 0.0],
            Placement::IDENTITY,
            LINK_MASS,
            [0.0, 0.5 * LEG_LENGTH, 0.0],
        ),
        link("link2", 0, Placement::xyz(0.0, LEG_LENGTH, 0.0)),
        link("link3", 1, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link4", 2, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link5", 3, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
        link("link6", 4, Placement::xyz(LINK_LENGTH, 0.0, 0.0)),
    ],
    frames: [FrameDesc {
        name: "tcp",
        body: 5,
        origin: Placement::xyz(LINK_LENGTH, 0.0, 0.0),
    }],
    gravity: [0.0, -GRAVITY, 0.0],
};

/// The planar 6-DOF arm as a kinematic tree in scalar type `T`.
///
/// The description is a constant that passes validation (tested), so this
/// never fails in practice; it returns `Result` to stay panic-free.
pub fn planar_arm<T: Real>() -> Result<KinematicTree<T, 6, 1>, Error> {
    KinematicTree::new(&PLANAR_ARM)
}
