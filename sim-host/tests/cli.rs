//! The `phic-sim` binary: parseable outputs and clean errors.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_phic-sim"))
}

#[test]
fn dynamics_prints_json() {
    let out = bin()
        .args([
            "dynamics",
            "planar",
            "--q",
            "0.4,-0.4,1.7,0.2611,0.1244,-1.0355",
            "--qd",
            "0,0.1,0,0,0,0",
        ])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let m = v["M"].as_array().expect("M");
    assert_eq!(m.len(), 6);
    assert_eq!(m[0].as_array().expect("row").len(), 6);
    assert_eq!(v["C"].as_array().expect("C").len(), 6);
    assert_eq!(v["g"].as_array().expect("g").len(), 6);
    let levels = v["levels"].as_array().expect("levels");
    assert_eq!(levels.len(), 5);
    // Level 1: TCP x, y at q0 (SPEC §6: 1.34 m, 1.836 m).
    let x = levels[0]["x"].as_array().expect("x");
    assert!((x[0].as_f64().expect("x") - 1.34).abs() < 1e-3);
    assert!((x[1].as_f64().expect("y") - 1.836).abs() < 1e-3);
    assert_eq!(levels[0]["J"].as_array().expect("J").len(), 2);

    let out = bin().args(["dynamics", "justin"]).output().expect("run");
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["M"].as_array().expect("M").len(), 17);
    assert_eq!(v["levels"][0]["J"].as_array().expect("J").len(), 12);
}

fn check_urdf(model: &str, joints: usize) {
    let out = bin().args(["urdf", model]).output().expect("run");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf8");
    let doc = roxmltree::Document::parse(&text).expect("well-formed XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "robot");
    let count = |tag: &str| root.children().filter(|n| n.has_tag_name(tag)).count();
    let moving = root
        .children()
        .filter(|n| n.has_tag_name("joint") && n.attribute("type") != Some("fixed"))
        .count();
    assert_eq!(moving, joints, "{model}: actuated joints");
    assert!(count("link") > joints, "{model}: links {}", count("link"));
    assert_eq!(
        count("link"),
        count("joint") + 1,
        "{model}: a tree has links = joints + 1"
    );
}

#[test]
fn urdf_is_well_formed() {
    check_urdf("planar", 6);
    check_urdf("justin", 17);
}

fn fails(args: &[&str], needle: &str) {
    let out = bin().args(args).output().expect("run");
    assert_eq!(out.status.code(), Some(2), "{args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "{args:?}: stderr `{err}` lacks `{needle}`"
    );
    assert!(!err.contains("panicked"), "{args:?} panicked");
}

#[test]
fn bad_arguments_exit_with_2() {
    fails(&["compare", "nosuch"], "unknown scenario");
    fails(&["dynamics", "planar", "--q", "1,2,3"], "needs 6 values");
    fails(
        &["dynamics", "planar", "--q", "1,2,x,4,5,6"],
        "not a number",
    );
    fails(&["compare", "planar", "--duration", "abc"], "invalid value");
    fails(&["compare", "planar", "--duration", "-1"], "duration");
    fails(
        &["compare", "planar", "--config", "/nonexistent/x.toml"],
        "cannot read config",
    );
    fails(&["run", "planar", "--controller", "nope"], "invalid value");
    fails(&["urdf", "robot"], "invalid value");
}

#[test]
fn short_run_writes_outputs() {
    let dir = std::env::temp_dir().join(format!("phic-sim-cli-{}", std::process::id()));
    let out = bin()
        .args([
            "run",
            "planar",
            "--controller",
            "local",
            "--duration",
            "0.2",
            "--no-plots",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert!(summary["controllers"]["local"]["energy_generated"].is_number());
    let csv = std::fs::read_to_string(dir.join("local.csv")).expect("csv");
    assert!(csv.lines().next().expect("header").contains("T_1[J]"));
    let _ = std::fs::remove_dir_all(&dir);
}
