//! A Justin-like 17-DOF upper body (docs/model.md §5): a 3-DOF torso and two 7-DOF
//! LWR-type arms.
//!
//! **All parameters are synthetic.** DLR's Rollin' Justin parameters are not
//! public. The arm kinematics follow the published modified Denavit–Hartenberg
//! (Craig) structure of the DLR LWR III / KUKA LWR4 (0.4 m upper arm, 0.39 m
//! forearm, `α = (·, π/2, −π/2, −π/2, π/2, π/2, −π/2)`, 0.078 m flange); the link
//! masses are of the LWR4 order (2.3 kg for links 1–4, 1.6, 1.5, 0.1 kg) plus a
//! 1 kg hand lumped into link 7; the centres of mass are placed along the links
//! and the inertias are those of slender cylinders/boxes of plausible size.
//! Torso: three 0.3 m segments (15, 10, 8 kg), the shoulders 0.2 m to either
//! side at the top of the last segment. Every number is in this file.
//!
//! ```text
//!            left hand                 right hand
//!                \                        /
//!       (left arm 3..10)  o---[chest]---o  (right arm 10..17)   shoulders at y = ±0.2 m
//!                              |  torso 3 (pitch, about y)        0.3 m
//!                              o
//!                              |  torso 2 (pitch, about y)        0.3 m
//!                              o
//!                              |  torso 1 (yaw, about z)          0.3 m
//!                           ===#=== world (z up, x forward, y left), g = (0, 0, −9.81)
//! ```
//!
//! Joint order: torso `0..3`, left arm `3..10`, right arm `10..17`. The first arm
//! axis points laterally outwards (`+y` on the left, `−y` on the right); with all
//! arm joints at zero the arms stretch sideways (T-pose).

use core::f64::consts::FRAC_PI_2;

use super::tree::{BodyDesc, FrameDesc, JointKind, KinematicTree, Placement, TreeDesc};
use super::FrameId;
use crate::{Error, Real};

/// Number of joints of the Justin-like model.
pub const JUSTIN_DOF: usize = 17;

/// Left hand frame (0.1 m beyond the flange of the left arm).
pub const LEFT_HAND: FrameId = FrameId(0);
/// Right hand frame (0.1 m beyond the flange of the right arm).
pub const RIGHT_HAND: FrameId = FrameId(1);

/// Torso segment length (m).
pub const TORSO_SEGMENT: f64 = 0.3;
/// Lateral shoulder offset from the torso axis (m).
pub const SHOULDER_OFFSET: f64 = 0.2;
/// Upper arm length (m), DH `d_3`.
pub const UPPER_ARM: f64 = 0.4;
/// Forearm length (m), DH `d_5`.
pub const FOREARM: f64 = 0.39;
/// Flange distance from the wrist (m), LWR `d_7`.
pub const FLANGE: f64 = 0.078;
/// Hand frame beyond the flange (m).
pub const HAND_OFFSET: f64 = 0.1;

const Z: [f64; 3] = [0.0, 0.0, 1.0];
const Y: [f64; 3] = [0.0, 1.0, 0.0];

const fn diag(a: f64, b: f64, c: f64) -> [[f64; 3]; 3] {
    [[a, 0.0, 0.0], [0.0, b, 0.0], [0.0, 0.0, c]]
}

/// Modified DH placement `Rx(α) Tx(a) Tz(d)` for `α = s·π/2`, `s ∈ {−1, 0, 1}`:
/// translation `(a, −d sin α, d cos α)`, rotation `Rx(α)`.
const fn mdh(s: f64, a: f64, d: f64) -> Placement {
    let cos = if s == 0.0 { 1.0 } else { 0.0 };
    Placement::new([a, -d * s, d * cos], [s * FRAC_PI_2, 0.0, 0.0])
}

const fn body(
    name: &'static str,
    parent: usize,
    origin: Placement,
    mass: f64,
    com: [f64; 3],
    inertia: [[f64; 3]; 3],
) -> BodyDesc {
    BodyDesc {
        name,
        parent: Some(parent),
        joint: JointKind::Revolute,
        axis: Z,
        origin,
        mass,
        com,
        inertia,
    }
}

/// Mass of link 7 plus the hand (kg): 0.1 + 1.0.
const WRIST_HAND_MASS: f64 = 1.1;
/// Centre of mass of link 7 (0.1 kg at 0.04 m) and hand (1 kg at 0.128 m), lumped (m).
const WRIST_HAND_COM: f64 = (0.1 * 0.04 + 1.0 * (FLANGE + 0.05)) / WRIST_HAND_MASS;

/// The seven bodies of one arm; `first` is the index of its first body,
/// `mount` the placement of joint 1 on the chest (torso body 2).
const fn arm(names: [&'static str; 7], first: usize, mount: Placement) -> [BodyDesc; 7] {
    [
        body(
            names[0],
            2,
            mount,
            2.3,
            [0.0, 0.03, -0.03],
            [
                [0.012, 0.0004, 0.0],
                [0.0004, 0.010, 0.0],
                [0.0, 0.0, 0.006],
            ],
        ),
        body(
            names[1],
            first,
            mdh(1.0, 0.0, 0.0),
            2.3,
            [0.0, 0.13, 0.0],
            diag(0.015, 0.005, 0.015),
        ),
        body(
            names[2],
            first + 1,
            mdh(-1.0, 0.0, UPPER_ARM),
            2.3,
            [0.0, 0.0, -0.1],
            diag(0.015, 0.015, 0.005),
        ),
        body(
            names[3],
            first + 2,
            mdh(-1.0, 0.0, 0.0),
            2.3,
            [0.0, -0.12, 0.0],
            diag(0.014, 0.005, 0.014),
        ),
        body(
            names[4],
            first + 3,
            mdh(1.0, 0.0, FOREARM),
            1.6,
            [0.0, 0.0, -0.12],
            [
                [0.010, 0.0, 0.0003],
                [0.0, 0.010, 0.0],
                [0.0003, 0.0, 0.003],
            ],
        ),
        body(
            names[5],
            first + 4,
            mdh(1.0, 0.0, 0.0),
            1.5,
            [0.0, 0.01, 0.0],
            diag(0.004, 0.004, 0.003),
        ),
        body(
            names[6],
            first + 5,
            mdh(-1.0, 0.0, 0.0),
            WRIST_HAND_MASS,
            [0.0, 0.0, WRIST_HAND_COM],
            diag(0.005, 0.005, 0.002),
        ),
    ]
}

const LEFT: [BodyDesc; 7] = arm(
    [
        "l_arm1", "l_arm2", "l_arm3", "l_arm4", "l_arm5", "l_arm6", "l_arm7",
    ],
    3,
    Placement::new(
        [0.0, SHOULDER_OFFSET, TORSO_SEGMENT],
        [-FRAC_PI_2, 0.0, 0.0],
    ),
);
const RIGHT: [BodyDesc; 7] = arm(
    [
        "r_arm1", "r_arm2", "r_arm3", "r_arm4", "r_arm5", "r_arm6", "r_arm7",
    ],
    10,
    Placement::new(
        [0.0, -SHOULDER_OFFSET, TORSO_SEGMENT],
        [FRAC_PI_2, 0.0, 0.0],
    ),
);

/// The plain-data description of the Justin-like upper body (synthetic parameters).
pub const JUSTIN: TreeDesc<17, 2> = TreeDesc {
    bodies: [
        BodyDesc {
            name: "torso1",
            parent: None,
            joint: JointKind::Revolute,
            axis: Z,
            origin: Placement::IDENTITY,
            mass: 15.0,
            com: [0.0, 0.0, 0.15],
            inertia: diag(0.2, 0.2, 0.15),
        },
        BodyDesc {
            name: "torso2",
            parent: Some(0),
            joint: JointKind::Revolute,
            axis: Y,
            origin: Placement::xyz(0.0, 0.0, TORSO_SEGMENT),
            mass: 10.0,
            com: [0.02, 0.0, 0.15],
            inertia: diag(0.1, 0.1, 0.06),
        },
        BodyDesc {
            name: "torso3",
            parent: Some(1),
            joint: JointKind::Revolute,
            axis: Y,
            origin: Placement::xyz(0.0, 0.0, TORSO_SEGMENT),
            mass: 8.0,
            com: [0.0, 0.0, 0.15],
            inertia: diag(0.12, 0.06, 0.1),
        },
        LEFT[0],
        LEFT[1],
        LEFT[2],
        LEFT[3],
        LEFT[4],
        LEFT[5],
        LEFT[6],
        RIGHT[0],
        RIGHT[1],
        RIGHT[2],
        RIGHT[3],
        RIGHT[4],
        RIGHT[5],
        RIGHT[6],
    ],
    frames: [
        FrameDesc {
            name: "left_hand",
            body: 9,
            origin: Placement::xyz(0.0, 0.0, FLANGE + HAND_OFFSET),
        },
        FrameDesc {
            name: "right_hand",
            body: 16,
            origin: Placement::xyz(0.0, 0.0, FLANGE + HAND_OFFSET),
        },
    ],
    gravity: [0.0, 0.0, -9.81],
};

/// Nominal initial configuration (rad): torso leaning 0.3 rad forward in the
/// lower pitch joint and back in the upper one (chest upright), upper arms
/// pointing down and forward, elbows at −1.6 rad, hands in front of the body
/// at about shoulder height, mirror-symmetric. Away from kinematic
/// singularities: the smallest singular value of each 6×7 arm Jacobian of the
/// hand is ≈ 0.2 (tested to be > 0.05).
pub const JUSTIN_Q0: [f64; 17] = [
    // torso: yaw, pitch, pitch
    0.0, 0.3, -0.3, // left arm
    1.2, -1.3, 1.0, -1.6, 0.3, 0.6, 0.2,
    // right arm: the mirror image (signs of joints 1, 3, 5, 7 flipped)
    -1.2, -1.3, -1.0, -1.6, -0.3, 0.6, -0.2,
];

/// The Justin-like model as a kinematic tree in scalar type `T`.
///
/// The description is a constant that passes validation (tested), so this
/// never fails in practice; it returns `Result` to stay panic-free.
pub fn justin<T: Real>() -> Result<KinematicTree<T, 17, 2>, Error> {
    KinematicTree::new(&JUSTIN)
}
