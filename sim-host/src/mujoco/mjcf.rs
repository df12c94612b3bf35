//! MJCF (MuJoCo's XML) from a phic [`TreeDesc`], plus contact geometry.
//!
//! Mapping (the same conventions as [`TreeDesc`], so MuJoCo integrates the
//! very model the controller uses):
//!
//! - body `i` → `<body name>` nested in its parent (a root in `<worldbody>`),
//!   placed by `pos = origin.xyz` (m) and `quat` = the unit quaternion of
//!   `R = Rz(yaw) Ry(pitch) Rx(roll)`; MuJoCo's body frame at `q = 0` is the
//!   joint frame, as in phic;
//! - its joint → `<joint name="<body>_joint" type="hinge|slide" axis>` at the
//!   body origin, `armature = 0`, `damping = 0`, `frictionloss = 0`, no
//!   limits (phic's tree has none);
//! - the inertial → `<inertial pos = com mass fullinertia = "ixx iyy izz ixy
//!   ixz iyz">` (kg, m, kg·m² about the centre of mass, body axes); the
//!   compiler does not derive inertia from geometry (`inertiafromgeom =
//!   false`), so the contact geoms are massless; a point mass (zero
//!   inertia, which MuJoCo refuses) gets [`POINT_MASS_INERTIA`];
//! - gravity → `<option gravity>` (m/s²).
//!
//! Contact geometry ([`Contact`]): collision spheres on named frames
//! (`contype = 1`, `conaffinity = 0`) and boxes in the world
//! (`contype = 0`, `conaffinity = 1`), so only sphere–box pairs collide: no
//! self-collision, no collision between obstacles. A box may sit on a mocap
//! body, so that a scenario can move it (or take it away) during the run.
//!
//! Every number is written with Rust's shortest round-trip `f64` format, so
//! MuJoCo reads exactly the `f64` values of the description.

use std::fmt::Write as _;

use nalgebra::UnitQuaternion;
use phic::model::{JointKind, Placement, TreeDesc};

/// A collision sphere rigidly attached to a body, placed like a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Sphere {
    /// Geom name.
    pub name: String,
    /// Index of the body carrying it.
    pub body: usize,
    /// Centre in the body frame (m).
    pub pos: [f64; 3],
    /// Radius (m).
    pub radius: f64,
}

/// A box obstacle (a wall, a table).
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Geom name (the mocap body, if any, is `<name>_body`).
    pub name: String,
    /// Centre in the world (m).
    pub pos: [f64; 3],
    /// Half sizes along the world axes (m).
    pub half: [f64; 3],
    /// On a mocap body (movable during the run through `mocap_pos`).
    pub mocap: bool,
}

/// Contact geometry and contact parameters of a scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Contact {
    /// Collision spheres on the robot.
    pub spheres: Vec<Sphere>,
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// MuJoCo `solref = (timeconst, dampratio)` of the obstacles' contacts
    /// (s, 1): the stiffness and damping of the soft contact.
    pub solref: [f64; 2],
    /// Sliding friction coefficient.
    pub friction: f64,
}

impl Default for Contact {
    /// No geometry; `solref = (0.005 s, 1)` (a stiff, critically damped
    /// wall), friction 0.5.
    fn default() -> Self {
        Self {
            spheres: Vec::new(),
            obstacles: Vec::new(),
            solref: [0.005, 1.0],
            friction: 0.5,
        }
    }
}

/// The MuJoCo integrator written into `<option integrator>`.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Integrator {
    /// Semi-implicit Euler (`v ← v + dt q̈`, then `q ← q + dt v`).
    Euler,
    /// Euler with implicit velocity-dependent forces (none in these models).
    ImplicitFast,
    /// Fourth-order Runge–Kutta.
    Rk4,
}

impl Integrator {
    fn mjcf(self) -> &'static str {
        match self {
            Integrator::Euler => "Euler",
            Integrator::ImplicitFast => "implicitfast",
            Integrator::Rk4 => "RK4",
        }
    }
}

/// Rotational inertia given to a point mass (kg·m²), which MuJoCo refuses:
/// it changes `M` by at most this per joint (relative 1e-12 for the planar
/// arm, far below the 1e-9 of the dynamics cross-check).
pub const POINT_MASS_INERTIA: f64 = 1e-12;

fn v3(v: &[f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// The unit quaternion `(w, x, y, z)` of a placement's rotation
/// `Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn quat(p: &Placement) -> [f64; 4] {
    let q = UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]);
    [q.w, q.i, q.j, q.k]
}

/// Writes the MJCF document of `desc` with the contact geometry `contact`,
/// MuJoCo time step `timestep` (s) and `integrator`.
pub fn mjcf<const N: usize, const F: usize>(
    desc: &TreeDesc<N, F>,
    name: &str,
    contact: &Contact,
    timestep: f64,
    integrator: Integrator,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "<mujoco model=\"{name}\">");
    let _ = writeln!(
        s,
        "  <compiler angle=\"radian\" inertiafromgeom=\"false\" autolimits=\"true\"/>"
    );
    let _ = writeln!(
        s,
        "  <option timestep=\"{timestep}\" integrator=\"{}\" gravity=\"{}\">",
        integrator.mjcf(),
        v3(&desc.gravity)
    );
    let _ = writeln!(s, "    <flag energy=\"enable\"/>");
    let _ = writeln!(s, "  </option>");
    let _ = writeln!(s, "  <worldbody>");
    for o in &contact.obstacles {
        let geom = format!(
            "<geom name=\"{}\" type=\"box\" size=\"{}\" contype=\"0\" conaffinity=\"1\" \
             condim=\"3\" friction=\"{} 0.005 0.0001\" solref=\"{} {}\"/>",
            o.name,
            v3(&o.half),
            contact.friction,
            contact.solref[0],
            contact.solref[1]
        );
        if o.mocap {
            let _ = writeln!(
                s,
                "    <body name=\"{}_body\" mocap=\"true\" pos=\"{}\">\n      {geom}\n    </body>",
                o.name,
                v3(&o.pos)
            );
        } else {
            let g = geom.replacen(
                "type=\"box\"",
                &format!("type=\"box\" pos=\"{}\"", v3(&o.pos)),
                1,
            );
            let _ = writeln!(s, "    {g}");
        }
    }
    for (i, b) in desc.bodies.iter().enumerate() {
        if b.parent.is_none() {
            body(&mut s, desc, contact, i, 2);
        }
    }
    let _ = writeln!(s, "  </worldbody>");
    let _ = writeln!(s, "</mujoco>");
    s
}

fn body<const N: usize, const F: usize>(
    s: &mut String,
    desc: &TreeDesc<N, F>,
    contact: &Contact,
    i: usize,
    depth: usize,
) {
    let Some(b) = desc.bodies.get(i) else {
        return;
    };
    let pad = "  ".repeat(depth);
    let [w, x, y, z] = quat(&b.origin);
    let _ = writeln!(
        s,
        "{pad}<body name=\"{}\" pos=\"{}\" quat=\"{w} {x} {y} {z}\">",
        b.name,
        v3(&b.origin.xyz)
    );
    // MuJoCo refuses a zero rotational inertia (a point mass, as in the
    // planar arm): such a body gets POINT_MASS_INERTIA on the diagonal.
    let point = b.inertia.iter().flatten().all(|x| *x == 0.0);
    let m = if point && b.mass > 0.0 {
        &[
            [POINT_MASS_INERTIA, 0.0, 0.0],
            [0.0, POINT_MASS_INERTIA, 0.0],
            [0.0, 0.0, POINT_MASS_INERTIA],
        ]
    } else {
        &b.inertia
    };
    let _ = writeln!(
        s,
        "{pad}  <inertial pos=\"{}\" mass=\"{}\" fullinertia=\"{} {} {} {} {} {}\"/>",
        v3(&b.com),
        b.mass,
        m[0][0],
        m[1][1],
        m[2][2],
        m[0][1],
        m[0][2],
        m[1][2]
    );
    let kind = match b.joint {
        JointKind::Revolute => "hinge",
        JointKind::Prismatic => "slide",
    };
    let _ = writeln!(
        s,
        "{pad}  <joint name=\"{}_joint\" type=\"{kind}\" axis=\"{}\" armature=\"0\" \
         damping=\"0\" frictionloss=\"0\" limited=\"false\"/>",
        b.name,
        v3(&b.axis)
    );
    for sp in contact.spheres.iter().filter(|sp| sp.body == i) {
        let _ = writeln!(
            s,
            "{pad}  <geom name=\"{}\" type=\"sphere\" size=\"{}\" pos=\"{}\" contype=\"1\" \
             conaffinity=\"0\" condim=\"3\"/>",
            sp.name,
            sp.radius,
            v3(&sp.pos)
        );
    }
    for (k, c) in desc.bodies.iter().enumerate() {
        if c.parent == Some(i) {
            body(s, desc, contact, k, depth + 1);
        }
    }
    let _ = writeln!(s, "{pad}</body>");
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;
    use phic::model::PLANAR_ARM;

    #[test]
    fn every_body_and_joint_is_written_once_nested_in_its_parent() {
        // Property: the MJCF has one body and one joint per tree body, each
        // body inside its parent's element, the joint kinds and axes of the
        // description, and the contact geoms on the right bodies (a bug in
        // the nesting or the kind mapping would give MuJoCo another robot).
        let contact = Contact {
            spheres: vec![Sphere {
                name: "tip".into(),
                body: 5,
                pos: [0.5, 0.0, 0.0],
                radius: 0.05,
            }],
            obstacles: vec![Obstacle {
                name: "wall".into(),
                pos: [2.0, 1.0, 0.0],
                half: [0.05, 1.0, 0.5],
                mocap: true,
            }],
            ..Contact::default()
        };
        let xml = mjcf(&PLANAR_ARM, "planar", &contact, 2.5e-4, Integrator::Euler);
        let doc = roxmltree::Document::parse(&xml).expect("well-formed XML");
        let bodies: Vec<_> = doc
            .descendants()
            .filter(|n| n.has_tag_name("body") && n.attribute("mocap").is_none())
            .collect();
        assert_eq!(bodies.len(), 6);
        for (i, b) in PLANAR_ARM.bodies.iter().enumerate() {
            let node = bodies
                .iter()
                .find(|n| n.attribute("name") == Some(b.name))
                .expect("body written");
            let parent = node.parent_element().and_then(|p| p.attribute("name"));
            let want = b.parent.map(|p| PLANAR_ARM.bodies[p].name);
            assert_eq!(parent.filter(|_| want.is_some()), want, "body {i}");
            let joint = node
                .children()
                .find(|c| c.has_tag_name("joint"))
                .expect("joint");
            let kind = if i == 0 { "slide" } else { "hinge" };
            assert_eq!(joint.attribute("type"), Some(kind));
            assert_eq!(joint.attribute("armature"), Some("0"));
            assert_eq!(joint.attribute("damping"), Some("0"));
        }
        let tip = doc
            .descendants()
            .find(|n| n.attribute("name") == Some("tip"))
            .expect("sphere");
        assert_eq!(
            tip.parent_element().and_then(|p| p.attribute("name")),
            Some("link6")
        );
        let option = doc
            .descendants()
            .find(|n| n.has_tag_name("option"))
            .expect("option");
        assert_eq!(option.attribute("gravity"), Some("0 -9.81 0"));
        assert_eq!(option.attribute("timestep"), Some("0.00025"));
    }
}
