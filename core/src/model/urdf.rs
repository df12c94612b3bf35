//! URDF export of a [`TreeDesc`] (no_std: writes to any [`core::fmt::Write`]).
//!
//! Mapping: body `i` becomes link `<name>` and joint `<name>_joint` (parent
//! link: the parent body, or `world`); `origin` → `<origin xyz rpy>` (same
//! convention), `axis` → `<axis>`, mass, centre of mass and rotational inertia
//! about the centre of mass → `<inertial>`. Revolute joints are exported as
//! `continuous` (the tree has no joint limits); prismatic joints get nominal
//! limits of ±1000 m (URDF requires them). Each frame becomes a massless link
//! `<frame name>` attached by a `fixed` joint `<frame name>_joint`.

use core::fmt::{self, Write};

use super::tree::{JointKind, Placement, TreeDesc};

fn origin<W: Write>(w: &mut W, p: &Placement) -> fmt::Result {
    let [x, y, z] = p.xyz;
    let [r, pi, ya] = p.rpy;
    writeln!(w, "    <origin xyz=\"{x} {y} {z}\" rpy=\"{r} {pi} {ya}\"/>")
}

impl<const N: usize, const F: usize> TreeDesc<N, F> {
    /// Writes the description as a URDF document named `robot` (see the module
    /// docs for the mapping).
    pub fn write_urdf<W: Write>(&self, robot: &str, w: &mut W) -> fmt::Result {
        writeln!(w, "<?xml version=\"1.0\"?>")?;
        writeln!(w, "<robot name=\"{robot}\">")?;
        writeln!(w, "  <link name=\"world\"/>")?;
        for b in self.bodies.iter() {
            let [cx, cy, cz] = b.com;
            let i = b.inertia;
            writeln!(w, "  <link name=\"{}\">", b.name)?;
            writeln!(w, "    <inertial>")?;
            writeln!(w, "      <origin xyz=\"{cx} {cy} {cz}\" rpy=\"0 0 0\"/>")?;
            writeln!(w, "      <mass value=\"{}\"/>", b.mass)?;
            writeln!(
                w,
                "      <inertia ixx=\"{}\" ixy=\"{}\" ixz=\"{}\" iyy=\"{}\" iyz=\"{}\" izz=\"{}\"/>",
                i[0][0], i[0][1], i[0][2], i[1][1], i[1][2], i[2][2]
            )?;
            writeln!(w, "    </inertial>")?;
            writeln!(w, "  </link>")?;
            let kind = match b.joint {
                JointKind::Revolute => "continuous",
                JointKind::Prismatic => "prismatic",
            };
            let parent = match b.parent.and_then(|p| self.bodies.get(p)) {
                Some(p) => p.name,
                None => "world",
            };
            writeln!(w, "  <joint name=\"{}_joint\" type=\"{kind}\">", b.name)?;
            writeln!(w, "    <parent link=\"{parent}\"/>")?;
            writeln!(w, "    <child link=\"{}\"/>", b.name)?;
            origin(w, &b.origin)?;
            let [ax, ay, az] = b.axis;
            writeln!(w, "    <axis xyz=\"{ax} {ay} {az}\"/>")?;
            if b.joint == JointKind::Prismatic {
                writeln!(
                    w,
                    "    <limit lower=\"-1000\" upper=\"1000\" effort=\"1000\" velocity=\"1000\"/>"
                )?;
            }
            writeln!(w, "  </joint>")?;
        }
        for f in self.frames.iter() {
            let parent = self.bodies.get(f.body).map_or("world", |b| b.name);
            writeln!(w, "  <link name=\"{}\"/>", f.name)?;
            writeln!(w, "  <joint name=\"{}_joint\" type=\"fixed\">", f.name)?;
            writeln!(w, "    <parent link=\"{parent}\"/>")?;
            writeln!(w, "    <child link=\"{}\"/>", f.name)?;
            origin(w, &f.origin)?;
            writeln!(w, "  </joint>")?;
        }
        writeln!(w, "</robot>")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    extern crate std;
    use std::string::String;

    use crate::model::{JUSTIN, PLANAR_ARM};

    #[test]
    fn urdf_has_every_link_and_joint() {
        let mut s = String::new();
        JUSTIN.write_urdf("justin_like", &mut s).unwrap();
        assert_eq!(s.matches("<link ").count(), 1 + 17 + 2);
        assert_eq!(s.matches("<joint ").count(), 17 + 2);
        assert_eq!(s.matches("type=\"continuous\"").count(), 17);
        assert!(s.contains(
            "<joint name=\"l_arm1_joint\" type=\"continuous\">\n    <parent link=\"torso3\"/>"
        ));
        let mut p = String::new();
        PLANAR_ARM.write_urdf("planar", &mut p).unwrap();
        assert_eq!(p.matches("type=\"prismatic\"").count(), 1);
        assert!(p.contains("<parent link=\"link6\"/>\n    <child link=\"tcp\"/>"));
        assert!(p.trim_end().ends_with("</robot>"));
    }
}
