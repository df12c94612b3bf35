//! The `phic-sim` binary: parseable outputs and clean errors.

use std::process::Command;

/// The binary under test (`PHIC_SIM_BIN` overrides it, e.g. to check that a
/// test fails on an older build).
fn bin() -> Command {
    Command::new(std::env::var("PHIC_SIM_BIN").unwrap_or(env!("CARGO_BIN_EXE_phic-sim").into()))
}

/// Runs `run planar --controller local` sampled for `duration` s with the
/// overrides `sets` (and `--no-plots` unless `plots`) into a fresh
/// directory named after `tag`, asserts that it succeeded, and returns the
/// directory.
fn sampled_planar_run(tag: &str, sets: &[&str], duration: &str, plots: bool) -> std::path::PathBuf {
    let dir = temp(tag);
    let mut cmd = bin();
    cmd.args(["run", "planar", "--controller", "local"])
        .args(["--set", "mode=\"sampled\"", "--duration", duration])
        .args(["--out", dir.to_str().expect("dir")]);
    if !plots {
        cmd.arg("--no-plots");
    }
    for s in sets {
        cmd.args(["--set", s]);
    }
    let out = cmd.output().expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

/// A fresh temporary directory path (not created).
fn temp(name: &str) -> std::path::PathBuf {
    static COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("phic-sim-cli-{}-{name}-{k}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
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
    // Level 1: TCP x, y at q0 (docs/model.md §4: 1.34 m, 1.836 m).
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

/// Like [`fails`], with `--out DIR`: the failed command must leave no directory.
fn fails_clean(args: &[&str], needles: &[&str]) -> String {
    let dir = temp("failed");
    let out = bin()
        .args(args)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for needle in needles {
        assert!(
            err.contains(needle),
            "{args:?}: stderr `{err}` lacks `{needle}`"
        );
    }
    assert!(!err.contains("panicked"), "{args:?} panicked");
    assert!(!dir.exists(), "{args:?} left `{}` behind", dir.display());
    err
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
    // A fade band is two numbers, and the controller checks their range.
    fails(
        &["campaign", "--cases", "1", "--fade", "0.01"],
        "give two numbers",
    );
    fails(
        &["campaign", "--cases", "1", "--fade", "0.05,x"],
        "not a number",
    );
    fails(
        &[
            "campaign",
            "--cases",
            "1",
            "--invalid",
            "0",
            "--fade",
            "0.05,0.01",
        ],
        "planar.fade = [0.05, 0.01]: the fade band needs 0 < c_off < c_on <= 1",
    );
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

#[test]
fn nonsense_rates_and_sub_steps_are_refused_not_aborted() {
    // Property (item 6): rates, durations and sub-steps that would need
    // absurd memory or time end with a message naming the limit (exit 2),
    // never with an allocation abort (exit 134).
    let run = [
        "run",
        "planar",
        "--controller",
        "local",
        "--mode",
        "sampled",
    ];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        run.iter().chain(extra).copied().collect()
    };
    fails_clean(
        &with(&["--rate", "1e9"]),
        &["rate = 1000000000 Hz", "1 MHz"],
    );
    fails_clean(
        &with(&["--duration", "1e7"]),
        &[
            "duration = 10000000 s at rate = 1000 Hz",
            "1.000e10 control steps",
            "limit of 1e9",
        ],
    );
    fails_clean(
        &with(&["--set", "substeps=1000000"]),
        &["substeps = 1000000", "10000"],
    );
    fails_clean(
        &with(&["--rate", "1e6", "--set", "substeps=4"]),
        &["sub-steps of 2.500e-7 s", "1 µs"],
    );
}

#[test]
fn a_diverging_simulation_is_reported_as_such() {
    // Property (item 7): a run that blows up says "diverged", when, and what
    // to try; `compare` names the controller; no empty directory is left.
    let diverge = [
        "--rate",
        "10",
        "--set",
        "planar.stiffness=[1e12,10,40,50,100]",
        "--set",
        "planar.tcp_goal=[10,10]",
        "--no-plots",
    ];
    let mut args = vec!["run", "planar", "--controller", "local"];
    args.extend(diverge);
    fails_clean(
        &args,
        &[
            "planar local: the simulation diverged in control step 1 (between t = 0.000000 s",
            "--rate, now 10 Hz",
        ],
    );
    let mut args = vec!["compare", "planar"];
    args.extend(diverge);
    fails_clean(&args, &["planar classical: the simulation diverged"]);
}

#[test]
fn a_failure_after_the_first_controller_leaves_no_output() {
    // Property (item 7): when `compare` fails after a controller has written
    // its CSV, nothing it wrote remains (here: the derived level-5 tank is
    // narrower than the clutch ramp, found after the classical run).
    fails_clean(
        &[
            "compare",
            "planar",
            "--duration",
            "0.2",
            "--derive-tanks",
            "--set",
            "planar.clutch_ramp=0.001",
            "--no-plots",
        ],
        &["derived tanks[3]", "level 5", "clutch_ramp = 0.001"],
    );
}

#[test]
fn inputs_that_were_silently_ignored_are_errors() {
    // Property (item 8): every one of these used to run while ignoring or
    // rewriting what was asked; each is now an error naming entry and value.
    let short = ["--duration", "0.05", "--no-plots"];
    let case = |cmd: &[&'static str], needles: &[&str]| {
        let mut a: Vec<&str> = cmd.to_vec();
        a.extend(short);
        fails_clean(&a, needles);
    };
    let step = |time: &str| {
        format!("steps=[{{time={time}, left_hand=[0,0,0], right_hand=[0,0,0], torso=[0,0,0]}}]")
    };
    let neg = step("-1.0");
    let nan = step("nan");
    let unsorted = "steps=[{time=0.03, left_hand=[0,0,0], right_hand=[0,0,0], torso=[0,0,0]}, \
                    {time=0.01, left_hand=[0,0,0], right_hand=[0,0,0], torso=[0,0,0]}]";
    let leak = |s: String| -> &'static str { Box::leak(s.into_boxed_str()) };
    case(
        &[
            "compare",
            "planar",
            "--mode",
            "sampled",
            "--set",
            "substeps=1000000",
        ],
        &["substeps = 1000000"],
    );
    case(
        &["compare", "justin", "--set", leak(neg)],
        &["steps[0].time = -1"],
    );
    case(
        &["compare", "justin", "--set", leak(nan)],
        &["steps[0].time = NaN"],
    );
    case(
        &["compare", "justin", "--set", unsorted],
        &[
            "steps[1].time = 0.01 s",
            "time order",
            "steps[0].time = 0.03 s",
        ],
    );
    case(
        &["compare", "planar", "--gravity", "sampled"],
        &["gravity = sampled needs mode = sampled"],
    );
    case(
        &["compare", "planar", "--set", leak(step("1.0"))],
        &["steps (1 given)", "justin"],
    );
    case(
        &["compare", "planar", "--set", "record_every=1.0"],
        &["record_every = 1 s is longer than duration = 0.05 s"],
    );
    // A control period longer than the run would run no control step at
    // all (it used to write a run of one sample and report its start).
    case(
        &["compare", "planar", "--rate", "10"],
        &[
            "rate = 10 Hz",
            "period of 0.1 s is longer than duration = 0.05 s",
        ],
    );
}

#[test]
fn steps_after_the_end_are_announced() {
    // Property (item 8, documented behaviour): a shortened Justin run names
    // the steps it will not apply instead of dropping them silently.
    let dir = temp("late-steps");
    let out = bin()
        .args([
            "run",
            "justin",
            "--controller",
            "classical",
            "--duration",
            "0.02",
        ])
        .args(["--mode", "sampled", "--no-plots", "--out"])
        .arg(&dir)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("steps[0] at 0.5 s, steps[1] at 3 s, steps[2] at 5.5 s, steps[3] at 8 s after the end of the run (duration = 0.02 s): not applied"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn parameter_errors_name_the_entry_and_the_value() {
    // Property (item 9): a bad scenario value is reported with its entry,
    // index and value before the core sees it.
    let case = |set: &str, needle: &str| {
        fails_clean(
            &["compare", "planar", "--no-plots", "--set", set],
            &[needle],
        );
    };
    case(
        "planar.stiffness=[20,10,-40,50,100]",
        "planar.stiffness[2] = -40: stiffness must be positive and finite (level 3)",
    );
    case(
        "planar.damping=[8,0.7,0.8,0,2]",
        "planar.damping[3] = 0: damping must be positive and finite (level 4)",
    );
    case(
        "planar.drift_gain=[10,nan,10,10]",
        "planar.drift_gain[1] = NaN: drift gain K_P must be positive and finite (level 3)",
    );
    case(
        "planar.tanks=[{init=0.378,min=0.5,max=0.378},{init=0.456,min=0.046,max=0.456},{init=0.063,min=0.006,max=0.063},{init=0.013,min=0.001,max=0.013}]",
        "planar.tanks[0].min = 0.5: must satisfy 0 <= min < max = 0.378 (local tank of level 2)",
    );
    case(
        "planar.global_tank={init=2.0,min=0.091,max=0.91}",
        "planar.global_tank.init = 2: must satisfy 0 <= init <= max = 0.91 (global tank)",
    );
    case(
        "planar.clutch_ramp=0.05",
        "clutch_ramp = 0.05 J is wider than max - min = 0.012 J of planar.tanks[3]",
    );
    case("planar.clutch_ramp=-1", "planar.clutch_ramp = -1");
    case(
        "planar.tcp_goal=[1.6,inf]",
        "planar.tcp_goal[1] = inf: must be finite",
    );
    let out = bin()
        .args([
            "compare",
            "justin",
            "--no-plots",
            "--set",
            "justin.damping_ratio=0",
        ])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("justin.damping_ratio = 0: the damping ratio ζ must be positive"),
        "{err}"
    );
}

#[test]
fn a_sampled_run_names_what_the_booking_is_told() {
    // Property: a sampled run's summary says how the firmware learns the
    // external torque (sensed; or, without torque sensing, a momentum
    // observer's estimate with its gain and dead band, or nothing), so a
    // user reading its energy plots knows what the booking trusted; an
    // observer beside torque sensing is refused, naming the fix.
    let cases: [(&[&str], &str); 3] = [
        (&[], "torque sensing"),
        (
            &[
                "external_torque_known=false",
                "observer_gain=100",
                "gravity=\"sampled\"",
            ],
            "K_O = 100 1/s, dead band 0.01 N·m",
        ),
        (
            &["external_torque_known=false"],
            "no torque sensing, no observer",
        ),
    ];
    for (sets, says) in cases {
        let dir = sampled_planar_run("told", sets, "0.02", false);
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("summary.json")).expect("summary"),
        )
        .expect("json");
        let told = summary["external_torque"]
            .as_str()
            .expect("external_torque");
        assert!(told.contains(says), "{sets:?}: {told}");
        // The observer's energy balance and what it took back: columns of
        // the CSV and figures of the summary (0 without an observer).
        let csv = std::fs::read_to_string(dir.join("local.csv")).expect("csv");
        let header = csv.lines().next().expect("header");
        assert!(
            header.contains("external_balance[J]") && header.contains("external_unconfirmed[J]"),
            "{header}"
        );
        let local = &summary["controllers"]["local"];
        assert!(
            local["external_balance_J"].is_f64() && local["external_unconfirmed_J"].is_f64(),
            "{local}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    let out = bin()
        .args(["run", "planar", "--controller", "local", "--no-plots"])
        .args(["--set", "observer_gain=100", "--duration", "0.02"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("external_torque_known = false"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The observer watches a plant with gravity whose held torque contains
    // g(q_k); beside the exact compensation inside the plant (the default
    // `gravity = "exact"`), which it would see as an external torque, it is
    // refused, naming the fix.
    let out = bin()
        .args(["run", "planar", "--controller", "local", "--no-plots"])
        .args(["--set", "mode=\"sampled\"", "--duration", "0.02"])
        .args([
            "--set",
            "external_torque_known=false",
            "--set",
            "observer_gain=100",
        ])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("gravity = \"sampled\""),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn run_has_its_own_directory_flags_win_and_the_csv_has_joints() {
    // Property (item 11): `run` writes into out/<scenario>-<controller>, not
    // into compare's out/<scenario>; a flag wins over --set; the CSV has
    // q, q̇, τ columns and real units.
    let cwd = temp("cwd");
    std::fs::create_dir_all(&cwd).expect("cwd");
    let out = bin()
        .current_dir(&cwd)
        .args(["run", "planar", "--controller", "global", "--no-plots"])
        .args(["--set", "duration=5", "--duration", "0.05"])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = cwd.join("out/planar-global");
    assert!(!cwd.join("out/planar").exists());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["duration"], 0.05);
    let csv = std::fs::read_to_string(dir.join("global.csv")).expect("csv");
    let header = csv.lines().next().expect("header");
    for col in [
        "task_error_1[m]",
        "task_error_5[-]",
        "q_1[m]",
        "qd_2[rad/s]",
        "tau_6[Nm]",
    ] {
        assert!(
            header.split(',').any(|h| h == col),
            "{col} missing: {header}"
        );
    }
    assert!(!header.contains("[task]"));
    // 0, 0.01, …, 0.05 s.
    assert_eq!(csv.lines().count(), 1 + 6);
    assert!(std::fs::read_dir(&dir).expect("dir").all(|e| !e
        .expect("entry")
        .file_name()
        .to_string_lossy()
        .ends_with(".part")));
    let _ = std::fs::remove_dir_all(&cwd);
}

#[test]
fn the_readme_commands_run() {
    // Property (item 11): the README's `dynamics` and `urdf` examples are
    // complete commands (no `…`) that the binary accepts.
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md"))
        .expect("README");
    let mut checked = 0;
    for line in readme.lines() {
        let Some(rest) = line
            .trim()
            .strip_prefix("cargo run --release -p phic-sim -- ")
        else {
            continue;
        };
        let cmd = rest.split('#').next().unwrap_or("").trim();
        let cmd = cmd.split('>').next().unwrap_or("").trim();
        if !(cmd.starts_with("dynamics") || cmd.starts_with("urdf")) {
            continue;
        }
        assert!(!cmd.contains('…'), "README: `{cmd}`");
        // From the repository root, where the README's paths start.
        let out = bin()
            .args(cmd.split_whitespace())
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
            .output()
            .expect("run");
        assert!(
            out.status.success(),
            "README: `{cmd}`: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        checked += 1;
    }
    assert!(checked >= 5, "README has {checked} dynamics/urdf commands");
}

#[test]
fn run_into_a_compare_directory_names_the_stale_files() {
    // Property (item 11): `run --out` into a directory holding other
    // controllers' CSVs says so instead of leaving them unexplained; a
    // sub-step count that does nothing in continuous mode is pointed out.
    let dir = temp("stale");
    let short = ["--duration", "0.03", "--no-plots", "--out"];
    let out = bin()
        .args(["compare", "planar"])
        .args(short)
        .arg(&dir)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = bin()
        .args([
            "run",
            "planar",
            "--controller",
            "local",
            "--set",
            "substeps=8",
        ])
        .args(short)
        .arg(&dir)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("also holds classical.csv, global.csv"),
        "{err}"
    );
    assert!(
        err.contains("substeps = 8 has no effect in continuous mode"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_panda_writes_csv_json_and_the_figures() {
    // Property (issue 11, item 3): `compare panda` produces the same outputs
    // as the paper's scenarios: a CSV per controller, summary.json, figs 7–8
    // and the conditioning figure.
    let dir = temp("panda");
    let out = bin()
        .args(["compare", "panda", "--duration", "1", "--out"])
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
    assert_eq!(summary["scenario"], "panda");
    for c in ["classical", "local", "global"] {
        assert!(
            summary["controllers"][c]["energy_generated"].is_number(),
            "{c}"
        );
        let csv = std::fs::read_to_string(dir.join(format!("{c}.csv"))).expect("csv");
        assert!(csv
            .lines()
            .next()
            .expect("header")
            .contains("task_error_1[m]"));
    }
    for f in ["fig7_energies", "fig8_deviations", "fig_conditioning"] {
        assert!(dir.join(format!("{f}.png")).exists(), "{f}");
    }
    // Continuous mode books nothing: no figure of unpaid debits.
    assert!(!dir.join("fig_unpaid.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_observed_run_plots_what_the_observer_booked() {
    // Property: a sampled run whose firmware books a momentum observer's
    // estimate draws what it booked against the energy balance and what the
    // balance took back (`fig_external`); a run told the torque does not.
    for (observed, sets) in [
        (
            true,
            &[
                "external_torque_known=false",
                "observer_gain=100",
                "gravity=\"sampled\"",
            ][..],
        ),
        (false, &[][..]),
    ] {
        let dir = sampled_planar_run("external", sets, "0.05", true);
        for f in ["fig_external.png", "fig_external.svg"] {
            assert_eq!(dir.join(f).exists(), observed, "{f} with {sets:?}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn sampled_compare_reports_and_plots_the_unpaid_debits() {
    // Property: in sampled mode the debits no tank could pay are in the
    // summary (per level and global), printed when non-zero, and plotted.
    // The Justin-like last level at 250 Hz has an empty tank after the
    // 5.5 s step and leaves debits unpaid; level 1 (no tank) reports what
    // its held spring gained after the steps; the global tank pays all the
    // rest: the total rises by no more than level 1's report.
    let dir = temp("unpaid");
    let out = bin()
        .args(["compare", "justin", "--mode", "sampled", "--rate", "250"])
        .args(["--duration", "6", "--out"])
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
    let local = &summary["controllers"]["local"]["unpaid_booked"];
    let level3 = local[2].as_f64().expect("unpaid_booked[2]");
    assert!(level3 > 1e-5, "level 3 unpaid {level3}");
    // Level 1 (no tank) leaves nothing unpaid: its spring softens by what
    // it would gain (docs/tanks.md §9, "Level 1"); it did, and the summary
    // says how far.
    let level1 = local[0].as_f64().expect("unpaid_booked[0]");
    assert!(level1 == 0.0, "level 1 unpaid {level1}");
    let sigma = summary["controllers"]["local"]["min_spring_scale"][0]
        .as_f64()
        .expect("min_spring_scale[0]");
    assert!(sigma > 0.0 && sigma < 1.0, "level 1 min σ {sigma}");
    let g = &summary["controllers"]["global"];
    let unpaid = g["unpaid_booked_global"].as_f64().expect("global unpaid");
    assert!((0.0..1e-9).contains(&unpaid), "{g}");
    let level1 = g["unpaid_booked"][0].as_f64().expect("level 1 unpaid");
    let rise = g["energy_generated"].as_f64().expect("global rise");
    assert!(rise <= level1 + unpaid + 1e-9, "{g}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("unpaid (generated, no tank paid)"),
        "{stdout}"
    );
    for f in ["fig_unpaid.png", "fig_unpaid.svg"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn repo(path: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(path)
}

#[test]
fn compare_robot_writes_csv_json_and_the_figures() {
    // Property (issue 11, item 4): `compare --robot FILE.urdf --config
    // hierarchy.toml` gives the outputs of the built-in scenarios, with the
    // template's levels and units.
    let dir = temp("robot");
    let out = bin()
        .args(["compare", "--robot"])
        .arg(repo("urdf/data/panda.urdf"))
        .arg("--config")
        .arg(repo(
            "sim-host/robots/panda-position_orientation_posture.toml",
        ))
        .args(["--duration", "1", "--out"])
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
    assert_eq!(summary["scenario"], "robot");
    for c in ["classical", "local", "global"] {
        assert!(
            summary["controllers"][c]["energy_generated"].is_number(),
            "{c}"
        );
        let csv = std::fs::read_to_string(dir.join(format!("{c}.csv"))).expect("csv");
        let header = csv.lines().next().expect("header").to_string();
        assert!(header.contains("task_error_1[m]"), "{header}");
        assert!(header.contains("task_error_2[rad]"), "{header}");
        assert!(header.contains("task_error_3[rad]"), "{header}");
        assert!(!header.contains("task_error_4"), "{header}");
    }
    for f in ["fig7_energies", "fig8_deviations", "fig_conditioning"] {
        assert!(dir.join(format!("{f}.png")).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);

    // `run` with one controller, a two-level template.
    let dir = temp("robot-run");
    let out = bin()
        .args(["run", "--controller", "local", "--robot"])
        .arg(repo("urdf/data/panda.urdf"))
        .arg("--config")
        .arg(repo("sim-host/robots/panda-pose_posture.toml"))
        .args(["--duration", "0.6", "--no-plots", "--out"])
        .arg(&dir)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(dir.join("local.csv")).expect("csv");
    assert!(csv
        .lines()
        .next()
        .expect("header")
        .contains("task_error_2[rad]"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dynamics_and_urdf_of_a_robot() {
    // Property: `dynamics --robot` prints M, C, g, the frames and the levels
    // of the user's robot (7×7 M symmetric, level 1 the 3-D hand position
    // equal to the frame position); `urdf --robot` summarises the loaded
    // tree (7 joints after locking, the URDF's limits).
    let out = bin()
        .args(["dynamics", "--robot"])
        .arg(repo("urdf/data/panda.urdf"))
        .arg("--config")
        .arg(repo("sim-host/robots/panda-position_joint_posture.toml"))
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let m = v["M"].as_array().expect("M");
    assert_eq!(m.len(), 7);
    assert_eq!(m[1][4], m[4][1]);
    assert_eq!(v["g"].as_array().expect("g").len(), 7);
    assert_eq!(v["frames"][0]["link"], "panda_hand");
    assert_eq!(v["levels"][0]["x"], v["frames"][0]["position"]);
    assert_eq!(v["levels"][1]["J"][0][3], 1.0);
    assert_eq!(v["levels"].as_array().expect("levels").len(), 3);

    let out = bin()
        .args(["urdf", "--robot"])
        .arg(repo("urdf/data/panda.urdf"))
        .args([
            "--lock",
            "panda_finger_joint1=0.02",
            "--lock",
            "panda_finger_joint2=0.02",
        ])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["robot"], "panda");
    assert_eq!(v["joints"], 7);
    assert_eq!(v["bodies"][3]["joint"], "panda_joint4");
    assert_eq!(v["bodies"][3]["limits"]["upper"], -0.0698);
    assert_eq!(v["bodies"][0]["limits"]["effort"], 87.0);

    // Without locking the mimic finger joint the error says what to do.
    let out = bin()
        .args(["urdf", "--robot"])
        .arg(repo("urdf/data/panda.urdf"))
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("mimic joints are not supported (lock it)")
    );
}

#[test]
fn codegen_writes_the_firmware_panda() {
    // Property: `phic-sim codegen` with the Panda's options writes exactly
    // the committed firmware model (the command in firmware/README.md).
    let out = bin()
        .arg("codegen")
        .arg(repo("urdf/data/panda.urdf"))
        .args([
            "--lock",
            "panda_finger_joint1=0.02",
            "--lock",
            "panda_finger_joint2=0.02",
            "--frame",
            "panda_hand",
            "--frame",
            "panda_link4",
            "--name",
            "PANDA",
        ])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let committed =
        std::fs::read_to_string(repo("firmware/src/panda_model.rs")).expect("firmware model");
    assert_eq!(String::from_utf8_lossy(&out.stdout), committed);
    let out = bin()
        .arg("codegen")
        .arg(repo("urdf/data/panda.urdf"))
        .args(["--lock", "panda_finger_joint1", "--name", "panda"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--lock expects joint=value"));
}

#[test]
fn robot_arguments_are_checked() {
    // Property: --robot needs --config; a scenario and --robot exclude each
    // other; a bad entry fails cleanly (exit 2, no output left).
    fails_clean(
        &["compare", "--robot", "arm.urdf"],
        &["--robot arm.urdf needs --config hierarchy.toml"],
    );
    fails_clean(
        &[
            "compare", "panda", "--robot", "arm.urdf", "--config", "x.toml",
        ],
        &["give a scenario (panda) or --robot arm.urdf, not both"],
    );
    let urdf = repo("urdf/data/panda.urdf").display().to_string();
    let config = repo("sim-host/robots/panda-pose_joint_posture.toml")
        .display()
        .to_string();
    fails_clean(
        &[
            "compare",
            "--robot",
            &urdf,
            "--config",
            &config,
            "--set",
            "robot.joint=\"elbow\"",
        ],
        &["robot.joint = \"elbow\": no movable joint of that name"],
    );
}

/// The planar fade scenario in sampled mode, where the classical law diverges
/// at t ≈ 4.03 s while both tank controllers pass the singular passages.
const CLASSICAL_DIVERGES: [&str; 9] = [
    "compare",
    "planar",
    "--mode",
    "sampled",
    "--duration",
    "5",
    "--set",
    "planar.q2_goal=-1",
    "--set=planar.fade=[0.05,0.2]",
];

fn last_time(csv: &std::path::Path) -> f64 {
    let text = std::fs::read_to_string(csv).expect("csv");
    let row = text.lines().last().expect("rows");
    row.split(',').next().expect("t").parse().expect("number")
}

#[test]
fn compare_records_a_controller_that_diverges_and_runs_the_others() {
    // Property: in `compare`, one controller's divergence is a result of the
    // comparison, not a failure of the command: the diverged run's CSV, figures
    // and plots cover it up to the divergence, summary.json says when and why
    // it ended (`ended_early`), a warning says so, and the other controllers
    // run to the end.
    let dir = temp("classical-diverges");
    let out = bin()
        .args(CLASSICAL_DIVERGES)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: planar classical: the simulation diverged"),
        "{err}"
    );
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("json");
    let c = &summary["controllers"];
    let ended = &c["classical"]["ended_early"];
    let t = ended["t"].as_f64().expect("classical ended_early.t");
    assert!((4.0..4.1).contains(&t), "classical ended at {t}");
    let reason = ended["reason"].as_str().expect("reason");
    assert!(reason.contains("diverged"), "{reason}");
    for kind in ["local", "global"] {
        assert!(c[kind]["ended_early"].is_null(), "{kind}: {}", c[kind]);
        let end = last_time(&dir.join(format!("{kind}.csv")));
        assert!((end - 5.0).abs() < 1e-9, "{kind} ends at {end}");
    }
    let end = last_time(&dir.join("classical.csv"));
    assert!(
        (end - t).abs() < 1e-9,
        "classical.csv ends at {end}, summary {t}"
    );
    for f in ["fig4_total_energy.png", "fig6_level_storages.svg"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_fails_clean_when_nothing_is_left_to_compare() {
    // Property: tanks cannot be derived from a classical run that diverged,
    // so `--derive-tanks` on such a run is an error that leaves nothing
    // behind (the case where every controller diverges is
    // `a_diverging_simulation_is_reported_as_such`).
    let mut args = CLASSICAL_DIVERGES.to_vec();
    args.extend(["--derive-tanks", "--no-plots"]);
    fails_clean(
        &args,
        &[
            "cannot derive the tanks",
            "planar classical: the simulation diverged",
        ],
    );
}

#[test]
fn a_goal_out_of_reach_is_a_kinematic_singularity_of_level_1() {
    // Property (honest errors): level 1 has no level above it, so when it
    // stops near a singularity the cause is its own task Jacobian (here a
    // hand goal 2 m away, beyond the Panda's reach), not the hierarchy.
    let urdf = repo("urdf/data/panda.urdf");
    let config = repo("sim-host/robots/panda-pose_posture.toml");
    let (urdf, config) = (urdf.to_str().expect("path"), config.to_str().expect("path"));
    let err = fails_clean(
        &[
            "run",
            "--controller",
            "global",
            "--robot",
            urdf,
            "--config",
            config,
            "--duration",
            "0.5",
            "--no-plots",
            "--set",
            "steps=[{time=0.1, hand=[2,0,0], rotation=[0,0,0]}]",
        ],
        &["level 1 is near a singularity", "kinematic singularity"],
    );
    assert!(!err.contains("levels above"), "{err}");
}

#[test]
fn a_joint_leaving_its_urdf_range_is_warned() {
    // Property (the user's robot): the simulated plant has no joint limits,
    // so a run that carries a joint beyond its URDF range says which joint,
    // the range and how far it went (here a 10⁶ N/m hand spring flips the
    // Panda's wrist, joint 6, by a full turn); summary.json keeps each
    // controller's joint ranges. A run inside the ranges warns nothing.
    let (urdf, config) = (
        repo("urdf/data/panda.urdf"),
        repo("sim-host/robots/panda-pose_posture.toml"),
    );
    let (urdf, config) = (urdf.to_str().expect("path"), config.to_str().expect("path"));
    let run = |sets: &[&str], name: &str| {
        let mut args = vec!["compare", "--robot", urdf, "--config", config];
        args.extend(["--duration", "1", "--no-plots"]);
        args.extend(sets);
        compare_summary(&args, name)
    };
    let (err, summary) = run(&["--set", "robot.position_stiffness=1e6"], "urdf-range");
    for c in ["classical", "local", "global"] {
        assert!(
            err.contains(&format!(
                "warning: {c}: joint `panda_joint6` left its URDF range [-0.0175, 3.7525] rad"
            )),
            "{err}"
        );
        let max6 = summary["controllers"][c]["joint_range"][5][1]
            .as_f64()
            .expect("joint range");
        assert!(max6 > 3.7525, "{c}: {max6}");
    }
    assert!(
        err.contains("[joint_limits] adds a passive barrier"),
        "{err}"
    );
    let (err, _) = run(&[], "urdf-range-inside");
    assert!(!err.contains("left its URDF range"), "{err}");
}

#[test]
fn torque_limits_below_the_gravity_load_are_warned() {
    // Property (the saturated loop, docs/tanks.md §9): where the limits clamp
    // the gravity compensation and the decoupling torque themselves, no
    // controller is passive and that work shows as generated; the run says
    // so per controller, and summary.json counts the samples. Limits on
    // τ − g (gravity carried elsewhere) clamp nothing of the kind.
    let run = |sets: &[&str], name: &str| {
        let mut args = vec![
            "compare",
            "planar",
            "--mode",
            "sampled",
            "--duration",
            "0.2",
        ];
        args.extend(["--no-plots", "--set", "torque_limits=[1,1,1,1,1,1]"]);
        args.extend(sets);
        compare_summary(&args, name)
    };
    let (err, summary) = run(&[], "clamped");
    for c in ["classical", "local", "global"] {
        assert!(
            err.contains(&format!(
                "warning: {c}: the torque limits clamped g + τ_μ (the gravity load and the \
                 decoupling) alone in"
            )),
            "{err}"
        );
        let n = summary["controllers"][c]["clamped_samples"]
            .as_u64()
            .expect("count");
        assert!(n > 0, "{c}: {n}");
    }
    let (err, summary) = run(
        &["--set", "limits_exclude_gravity=true"],
        "clamped-excluded",
    );
    assert!(!err.contains("clamped g + τ_μ"), "{err}");
    assert_eq!(summary["controllers"]["local"]["clamped_samples"], 0);
}

/// Runs a `compare` that must succeed into a fresh directory `name`; returns
/// its stderr and its summary.json (the directory is removed).
fn compare_summary(args: &[&str], name: &str) -> (String, serde_json::Value) {
    let dir = temp(name);
    let out = bin()
        .args(args)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{args:?}: {err}");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("json");
    let _ = std::fs::remove_dir_all(&dir);
    (err, summary)
}
