//! Every error variant: a URDF snippet (or options) that triggers it, and the
//! error (and its message) naming the right link, joint or frame.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use phic::error::Field;
use phic_urdf::{load, Options, UrdfError};

const PANDA: &str = include_str!("../data/panda.urdf");

fn inertial(mass: &str, inertia: &str) -> String {
    format!(r#"<inertial><mass value="{mass}"/><inertia {inertia}/></inertial>"#)
}

const UNIT: &str = r#"ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01""#;

/// A link named `name` with a unit-ish inertial.
fn link(name: &str) -> String {
    format!(r#"<link name="{name}">{}</link>"#, inertial("1", UNIT))
}

fn joint(name: &str, kind: &str, parent: &str, child: &str, extra: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>{extra}</joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!(r#"<robot name="r">{}</robot>"#, parts.concat())
}

/// A base and one revolute joint `j1` to link `a`, plus `more`.
fn arm(more: &[String]) -> String {
    let mut parts = vec![
        r#"<link name="base"/>"#.to_string(),
        link("a"),
        joint("j1", "revolute", "base", "a", ""),
    ];
    parts.extend_from_slice(more);
    robot(&parts)
}

fn err<const N: usize, const F: usize>(text: &str, options: &Options) -> UrdfError {
    match load::<N, F>(text, options) {
        Ok(_) => panic!("loaded, expected an error:\n{text}"),
        Err(e) => e,
    }
}

/// The error, whose message must mention every one of `names`.
fn err1(text: &str, names: &[&str]) -> UrdfError {
    err_n::<1>(text, names)
}

/// As [`err1`] for a model of `N` joints.
fn err_n<const N: usize>(text: &str, names: &[&str]) -> UrdfError {
    let e = err::<N, 0>(text, &Options::default());
    let msg = e.to_string();
    for n in names {
        assert!(msg.contains(n), "`{msg}` does not name `{n}`");
    }
    e
}

#[test]
fn the_valid_base_case_loads() {
    assert!(load::<1, 0>(&arm(&[]), &Options::default()).is_ok());
}

#[test]
fn parse_error() {
    assert!(matches!(
        err1("<robot name=\"r\"><link name=\"a\">", &[]),
        UrdfError::Parse(_)
    ));
    // A joint without a child element.
    let t = robot(&[
        link("a"),
        r#"<joint name="j" type="fixed"><parent link="a"/></joint>"#.into(),
    ]);
    assert!(matches!(err1(&t, &[]), UrdfError::Parse(_)));
}

#[test]
fn duplicate_link_and_joint() {
    let e = err1(&arm(&[link("a")]), &["a"]);
    assert_eq!(e, UrdfError::DuplicateLink { link: "a".into() });
    let e = err1(
        &arm(&[link("b"), joint("j1", "fixed", "a", "b", "")]),
        &["j1"],
    );
    assert_eq!(e, UrdfError::DuplicateJoint { joint: "j1".into() });
}

#[test]
fn unknown_joint_type() {
    let e = err1(
        &arm(&[link("b"), joint("wrist", "ball", "a", "b", "")]),
        &["wrist", "ball"],
    );
    assert_eq!(
        e,
        UrdfError::UnknownJointType {
            joint: "wrist".into(),
            kind: "ball".into()
        }
    );
}

#[test]
fn floating_planar_spherical_are_unsupported() {
    for kind in ["floating", "planar", "spherical"] {
        let e = err1(
            &arm(&[link("b"), joint("odd", kind, "a", "b", "")]),
            &["odd", kind],
        );
        assert!(
            matches!(&e, UrdfError::UnsupportedJoint { joint, kind: k } if joint == "odd" && *k == kind),
            "{e:?}"
        );
    }
}

#[test]
fn movable_mimic_joint() {
    // The Panda with only the first finger locked: the second mimics it.
    let opts = Options {
        lock: vec![("panda_finger_joint1".into(), 0.0)],
        ..Options::default()
    };
    let e = err::<8, 0>(PANDA, &opts);
    assert_eq!(
        e,
        UrdfError::Mimic {
            joint: "panda_finger_joint2".into(),
            mimics: "panda_finger_joint1".into()
        }
    );
    assert!(e.to_string().contains("panda_finger_joint2"));
}

#[test]
fn unknown_link() {
    let e = err1(
        &arm(&[joint("j2", "revolute", "a", "ghost", "")]),
        &["j2", "ghost"],
    );
    assert_eq!(
        e,
        UrdfError::UnknownLink {
            joint: "j2".into(),
            link: "ghost".into()
        }
    );
    let e = err1(
        &arm(&[link("b"), joint("j3", "revolute", "nowhere", "b", "")]),
        &["j3", "nowhere"],
    );
    assert!(matches!(e, UrdfError::UnknownLink { .. }));
}

#[test]
fn two_parents() {
    let t = arm(&[
        link("b"),
        joint("j2", "revolute", "a", "b", ""),
        joint("j3", "revolute", "base", "b", ""),
    ]);
    let e = err1(&t, &["b", "j2", "j3"]);
    assert_eq!(
        e,
        UrdfError::TwoParents {
            link: "b".into(),
            joints: ["j2".into(), "j3".into()]
        }
    );
}

#[test]
fn multiple_roots() {
    let e = err1(&arm(&[link("stray")]), &["base", "stray"]);
    assert_eq!(
        e,
        UrdfError::MultipleRoots {
            links: vec!["base".into(), "stray".into()]
        }
    );
}

#[test]
fn kinematic_loop() {
    // b and c form a loop apart from the tree rooted at `base`.
    let t = arm(&[
        link("b"),
        link("c"),
        joint("bc", "fixed", "b", "c", ""),
        joint("cb", "fixed", "c", "b", ""),
    ]);
    let e = err1(&t, &["b", "c"]);
    assert_eq!(
        e,
        UrdfError::KinematicLoop {
            links: vec!["b".into(), "c".into()]
        }
    );
    // Every link on a loop: no root at all.
    let t = robot(&[
        link("a"),
        link("b"),
        joint("ab", "revolute", "a", "b", ""),
        joint("ba", "revolute", "b", "a", ""),
    ]);
    assert!(matches!(
        err1(&t, &["a", "b"]),
        UrdfError::KinematicLoop { .. }
    ));
}

#[test]
fn no_links() {
    let e = err::<0, 0>(r#"<robot name="empty"></robot>"#, &Options::default());
    assert_eq!(e, UrdfError::NoLinks);
}

#[test]
fn zero_axis() {
    let t = robot(&[
        r#"<link name="base"/>"#.into(),
        link("a"),
        r#"<joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#.into(),
    ]);
    assert_eq!(err1(&t, &["j1"]), UrdfError::BadAxis { joint: "j1".into() });
}

#[test]
fn lock_errors() {
    let t = arm(&[
        link("b"),
        joint("j2", "revolute", "a", "b", ""),
        link("c"),
        joint("fix", "fixed", "b", "c", ""),
    ]);
    let lock = |l: Vec<(&str, f64)>| Options {
        lock: l.into_iter().map(|(n, v)| (n.to_string(), v)).collect(),
        ..Options::default()
    };
    let e = err::<1, 0>(&t, &lock(vec![("nope", 0.0)]));
    assert_eq!(
        e,
        UrdfError::UnknownLockedJoint {
            joint: "nope".into()
        }
    );
    assert!(e.to_string().contains("nope"));
    for l in [
        vec![("fix", 0.0)],
        vec![("j2", 0.1), ("j2", 0.2)],
        vec![("j2", f64::NAN)],
    ] {
        let name = l[0].0;
        let e = err::<1, 0>(&t, &lock(l));
        assert_eq!(e, UrdfError::CannotLock { joint: name.into() });
        assert!(e.to_string().contains(name));
    }
    assert!(load::<1, 0>(&t, &lock(vec![("j2", 0.3)])).is_ok());
}

#[test]
fn frame_errors() {
    let t = arm(&[]);
    let frames = |f: &[&str]| Options {
        frames: f.iter().map(|s| s.to_string()).collect(),
        ..Options::default()
    };
    let e = err::<1, 1>(&t, &frames(&["tool"]));
    assert_eq!(
        e,
        UrdfError::UnknownFrame {
            frame: "tool".into()
        }
    );
    assert!(e.to_string().contains("tool"));
    let e = err::<1, 1>(&t, &frames(&["base"]));
    assert_eq!(
        e,
        UrdfError::FrameOnFixedBase {
            frame: "base".into()
        }
    );
    assert!(e.to_string().contains("base"));
    let e = err::<1, 1>(&t, &frames(&["a", "a"]));
    assert_eq!(
        e,
        UrdfError::FrameCount {
            expected: 1,
            given: 2
        }
    );
    assert!(load::<1, 1>(&t, &frames(&["a"])).is_ok());
}

#[test]
fn joint_count() {
    // The Panda with only the mimic finger locked has 8 movable joints.
    let opts = Options {
        lock: vec![("panda_finger_joint2".into(), 0.0)],
        ..Options::default()
    };
    let e = err::<7, 0>(PANDA, &opts);
    let UrdfError::JointCount {
        expected,
        found,
        movable,
    } = &e
    else {
        panic!("{e:?}")
    };
    assert_eq!((*expected, *found), (7, 8));
    assert_eq!(
        movable.last().map(String::as_str),
        Some("panda_finger_joint1")
    );
    let msg = e.to_string();
    assert!(
        msg.contains('7') && msg.contains('8') && msg.contains("panda_finger_joint1"),
        "{msg}"
    );
}

#[test]
fn bad_mass() {
    for m in ["-1", "nan", "inf"] {
        let t = arm(&[
            format!(r#"<link name="b">{}</link>"#, inertial(m, UNIT)),
            joint("j2", "revolute", "a", "b", ""),
        ]);
        let e = err_n::<2>(&t, &["b"]);
        assert!(
            matches!(&e, UrdfError::BadMass { link, .. } if link == "b"),
            "{m}: {e:?}"
        );
    }
}

#[test]
fn bad_inertia() {
    let cases = [
        (
            r#"ixx="0.1" ixy="0" ixz="0" iyy="-0.1" iyz="0" izz="0.1""#,
            "semi-definite",
        ),
        (
            r#"ixx="0.1" ixy="0.2" ixz="0" iyy="0.1" iyz="0" izz="0.1""#,
            "semi-definite",
        ),
        (
            r#"ixx="0.1" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01""#,
            "triangle",
        ),
        (
            r#"ixx="inf" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1""#,
            "finite",
        ),
    ];
    for (inertia, why) in cases {
        let t = arm(&[
            format!(r#"<link name="b">{}</link>"#, inertial("1", inertia)),
            joint("j2", "revolute", "a", "b", ""),
        ]);
        let e = err_n::<2>(&t, &["b", why]);
        assert!(
            matches!(&e, UrdfError::BadInertia { link, .. } if link == "b"),
            "{e:?}"
        );
    }
    // Nonzero inertia on a zero mass, even on a link merged away or on the base.
    let t = arm(&[
        format!(r#"<link name="c">{}</link>"#, inertial("0", UNIT)),
        joint("fix", "fixed", "base", "c", ""),
    ]);
    let e = err1(&t, &["c", "zero mass"]);
    assert!(
        matches!(&e, UrdfError::BadInertia { link, .. } if link == "c"),
        "{e:?}"
    );
}

#[test]
fn massless_subtree() {
    // `tip` carries joint j2 and nothing below it has mass.
    let t = arm(&[
        r#"<link name="tip"/>"#.into(),
        joint("j2", "revolute", "a", "tip", ""),
    ]);
    let e = err::<2, 0>(&t, &Options::default());
    assert_eq!(
        e,
        UrdfError::MasslessSubtree {
            joint: "j2".into(),
            link: "tip".into()
        }
    );
    assert!(e.to_string().contains("j2") && e.to_string().contains("tip"));
    // A massless link with a massive link fixed to it is fine, and so is a
    // massless link carrying a massive body further down.
    let t = arm(&[
        r#"<link name="tip"/>"#.into(),
        joint("j2", "revolute", "a", "tip", ""),
        link("pad"),
        joint(
            "pad_fix",
            "fixed",
            "tip",
            "pad",
            r#"<origin xyz="0.1 0 0"/>"#,
        ),
    ]);
    assert!(load::<2, 0>(&t, &Options::default()).is_ok());
    let t = arm(&[
        r#"<link name="tip"/>"#.into(),
        joint("j2", "revolute", "a", "tip", ""),
        link("pad"),
        joint("j3", "prismatic", "tip", "pad", ""),
    ]);
    assert!(load::<3, 0>(&t, &Options::default()).is_ok());
}

#[test]
fn model_errors_name_the_link_or_frame() {
    // A non-finite joint origin: refused by KinematicTree::new for body 1,
    // reported with the link name.
    let t = arm(&[
        link("b"),
        joint("j2", "revolute", "a", "b", r#"<origin xyz="0 nan 0"/>"#),
    ]);
    let e = err::<2, 0>(&t, &Options::default());
    assert_eq!(
        e,
        UrdfError::Model {
            site: "b".into(),
            field: Field::Geometry
        }
    );
    assert!(e.to_string().contains("`b`"));
    // A frame fixed by a non-finite origin.
    let t = arm(&[
        r#"<link name="tool"/>"#.into(),
        joint(
            "tool_fix",
            "fixed",
            "a",
            "tool",
            r#"<origin xyz="0 0 inf"/>"#,
        ),
    ]);
    let opts = Options {
        frames: vec!["tool".into()],
        ..Options::default()
    };
    let e = err::<1, 1>(&t, &opts);
    assert_eq!(
        e,
        UrdfError::Model {
            site: "tool".into(),
            field: Field::Geometry
        }
    );
    // Non-finite gravity.
    let opts = Options {
        gravity: [0.0, f64::NAN, 0.0],
        ..Options::default()
    };
    let e = err::<1, 0>(&arm(&[]), &opts);
    assert_eq!(
        e,
        UrdfError::Model {
            site: "gravity".into(),
            field: Field::Geometry
        }
    );
}
