//! The user's robot through `--robot FILE.urdf --config hierarchy.toml`
//! (phic_sim::robot): the Panda URDF under every hierarchy template, a
//! 6-joint robot, the built-in panda scenario reproduced through the robot
//! path, and the errors that name the TOML entry.

use phic::paper::Kind;
use phic_sim::campaign::tolerance;
use phic_sim::output::figures;
use phic_sim::run::{self, Run};
use phic_sim::scenario::Scenario;

const TEMPLATES: [&str; 5] = [
    "pose_posture",
    "position_orientation_posture",
    "pose_joint_posture",
    "pose_point_posture",
    "position_joint_posture",
];

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn config(template: &str) -> std::path::PathBuf {
    root().join(format!("sim-host/robots/panda-{template}.toml"))
}

fn urdf_set() -> String {
    format!(
        "robot.urdf=\"{}\"",
        root().join("urdf/data/panda.urdf").display()
    )
}

fn load(template: &str, sets: &[&str]) -> anyhow::Result<Scenario> {
    let mut all = vec![urdf_set()];
    all.extend(sets.iter().map(|s| s.to_string()));
    Scenario::load("robot", Some(&config(template)), &all)
}

/// Runs the three controllers and checks that the tank controllers
/// generate no energy (total storage, and per level for local tanks, within
/// the campaign's tolerance) while the classical law does (so the steps
/// excite what the tanks guard), and that level 1 reaches its goal.
fn no_energy_generated(sc: &Scenario, what: &str) {
    let runs: Vec<_> = Kind::ALL
        .iter()
        .map(|&k| run::run(sc, k, false).unwrap_or_else(|e| panic!("{what} {k:?}: {e:#}")))
        .collect();
    let f: Vec<_> = runs.iter().map(figures).collect();
    assert_eq!(runs[0].kind, Kind::Classical);
    assert!(
        f[0].energy_generated > 1e-3,
        "{what}: classical rise {} (the steps should excite the lower levels)",
        f[0].energy_generated
    );
    for (r, x) in runs.iter().zip(&f).skip(1) {
        let largest = r.samples.iter().map(|s| s.storage).fold(0.0, f64::max);
        let tol = tolerance(largest);
        assert!(
            x.energy_generated <= tol,
            "{what} {:?}: total rise {} > {tol}",
            r.kind,
            x.energy_generated
        );
        if r.kind == Kind::LocalTanks {
            assert!(
                x.level_energy_generated.iter().all(|v| *v <= tol),
                "{what}: local level rises {:?}",
                x.level_energy_generated
            );
        }
        assert!(
            x.final_task_error[0] < 1e-2,
            "{what} {:?}: level 1 error {:?}",
            r.kind,
            x.final_task_error
        );
    }
}

#[test]
fn every_template_on_the_panda_generates_no_energy() {
    for t in TEMPLATES {
        let sc = load(t, &[]).unwrap_or_else(|e| panic!("{t}: {e:#}"));
        assert_eq!(sc.q0.len(), 7);
        no_energy_generated(&sc, t);
    }
}

#[test]
fn a_six_joint_robot_runs_too() {
    // Property: with panda_joint7 locked the Panda is a 6-joint arm; the
    // position + orientation template (posture left with no direction)
    // runs and its tank controllers generate no energy.
    let sc = load(
        "position_orientation_posture",
        &[
            "duration=3.0",
            "robot.lock={panda_finger_joint1=0.02,panda_finger_joint2=0.02,panda_joint7=0.7853981633974483}",
            "q0=[0.0,-0.7853981633974483,0.0,-2.356194490192345,0.0,1.5707963267948966]",
        ],
    )
    .expect("6-joint scenario");
    assert_eq!(sc.q0.len(), 6);
    no_energy_generated(&sc, "6 joints");
}

/// The panda scenario's reference steps as the robot path's `steps`.
const PANDA_STEPS: &str = "steps=[{time=0.5,hand=[0.10,0.0,0.0],joint=0.2},\
                           {time=2.5,hand=[0.10,0.10,0.05],joint=0.4}]";

/// `a` (the built-in panda scenario) and `b` (the robot path) give the same
/// samples: step times, torques and storage to 1e-9 relative, and a barrier
/// in both or neither.
fn same_samples(a: &Run, b: &Run, kind: Kind) {
    assert_eq!(a.step_times, b.step_times, "{kind:?}");
    assert_eq!(a.samples.len(), b.samples.len(), "{kind:?}");
    for (x, y) in a.samples.iter().zip(&b.samples) {
        assert_eq!(
            x.barrier.is_some(),
            y.barrier.is_some(),
            "{kind:?} t = {}",
            x.t
        );
        for (u, v) in x.tau.iter().zip(&y.tau) {
            assert!(
                (u - v).abs() <= 1e-9 * (1.0 + u.abs()),
                "{kind:?} t = {}: {u} vs {v}",
                x.t
            );
        }
        assert!(
            (x.storage - y.storage).abs() <= 1e-9 * (1.0 + x.storage.abs()),
            "{kind:?} t = {}: storage {} vs {}",
            x.t,
            x.storage,
            y.storage
        );
    }
}

#[test]
fn the_robot_path_reproduces_the_panda_scenario() {
    // Property: the Panda URDF through --robot with template
    // position_joint_posture, the panda scenario's gains, tanks and steps is
    // the built-in panda scenario: one closed-loop path, the same samples.
    let builtin = Scenario::load("panda", None, &["duration=3.0".into()]).expect("panda");
    let sc = load("position_joint_posture", &["duration=3.0", PANDA_STEPS]).expect("robot");
    for kind in Kind::ALL {
        let a = run::run(&builtin, kind, false).expect("panda run");
        let b = run::run(&sc, kind, false).expect("robot run");
        same_samples(&a, &b, kind);
    }
}

#[test]
fn the_robot_path_takes_the_loop_settings_of_the_scenario() {
    // Property: the scenario-wide settings of the real loop (sampled mode,
    // the tank booking `accounting`, torque limits without gravity, and a
    // joint-limit barrier that the elbow step drives `panda_joint4` into)
    // act on the user's robot as on the built-in panda scenario: the same
    // samples. The settings matter: without them the built-in run differs.
    let inf = "inf";
    let real_loop = [
        "duration=3.0".to_string(),
        "mode=\"sampled\"".into(),
        "accounting=\"port\"".into(),
        "torque_limits=[40.0, 40.0, 40.0, 40.0, 6.0, 6.0, 6.0]".into(),
        "limits_exclude_gravity=true".into(),
        format!("joint_limits.lower=[-{inf}, -{inf}, -{inf}, -{inf}, -{inf}, -{inf}, -{inf}]"),
        format!("joint_limits.upper=[{inf}, {inf}, {inf}, -2.05, {inf}, {inf}, {inf}]"),
        "joint_limits.zone=0.1".into(),
        "joint_limits.stiffness=50.0".into(),
        "joint_limits.damping=5.0".into(),
    ];
    let builtin = Scenario::load("panda", None, &real_loop).expect("panda");
    let plain = Scenario::load("panda", None, &real_loop[..2]).expect("panda, sampled");
    let mut sets: Vec<&str> = real_loop.iter().map(String::as_str).collect();
    sets.push(PANDA_STEPS);
    let sc = load("position_joint_posture", &sets).expect("robot");
    for kind in Kind::ALL {
        let a = run::run(&builtin, kind, false).expect("panda run");
        let p = run::run(&plain, kind, false).expect("plain panda run");
        let b = run::run(&sc, kind, false).expect("robot run");
        assert!(
            a.samples
                .iter()
                .any(|s| s.barrier.is_some_and(|v| v.0 > 0.0)),
            "{kind:?}: the barrier never acted"
        );
        assert!(
            a.samples
                .iter()
                .zip(&p.samples)
                .any(|(x, y)| x.tau != y.tau),
            "{kind:?}: the settings change nothing"
        );
        same_samples(&a, &b, kind);
    }
}

#[test]
fn the_robot_path_fades_level_2_like_the_panda_scenario() {
    // Property: `robot.fade` gives level 2 of a three-level template the
    // fade band of docs/singularities.md, as `panda.fade` does on the
    // built-in panda scenario: the same samples. The band acts: the elbow's
    // conditioning stays in 0.52–0.81 on this run, so with [0.55, 0.9] it is
    // partly faded throughout and the torques differ from a run without it.
    let plain = Scenario::load("panda", None, &["duration=3.0".into()]).expect("panda");
    let builtin = Scenario::load(
        "panda",
        None,
        &["duration=3.0".into(), "panda.fade=[0.55, 0.9]".into()],
    )
    .expect("panda with a band");
    let sc = load(
        "position_joint_posture",
        &["duration=3.0", PANDA_STEPS, "robot.fade=[0.55, 0.9]"],
    )
    .expect("robot with a band");
    for kind in Kind::ALL {
        let a = run::run(&builtin, kind, false).expect("panda run");
        let p = run::run(&plain, kind, false).expect("plain panda run");
        let b = run::run(&sc, kind, false).expect("robot run");
        assert!(
            a.samples
                .iter()
                .zip(&p.samples)
                .any(|(x, y)| x.tau != y.tau),
            "{kind:?}: the band changes nothing"
        );
        same_samples(&a, &b, kind);
    }
    // A band where level 2 is the posture level is refused by name.
    refused(
        "pose_posture",
        &["robot.fade=[0.05, 0.2]"],
        "robot.fade is not used",
    );
    refused(
        "pose_joint_posture",
        &["robot.fade=[0.2, 0.1]"],
        "robot.fade = [0.2, 0.1]",
    );
    // Level 1 fades only as a position (a fading level needs a tank, and a
    // pose's orientation can have none), with a valid band and tank.
    let first = |band: &str, tank: &str| {
        format!("robot.fade_first={{band={band},drift_gain=5.0,tank={tank}}}")
    };
    let tank = "{init=0.5,min=0.1,max=5.0}";
    refused(
        "pose_joint_posture",
        &[&first("[0.01,0.05]", tank)],
        "robot.fade_first is not used by template pose_joint_posture",
    );
    refused(
        "position_joint_posture",
        &[&first("[0.05,0.01]", tank)],
        "robot.fade_first.band = [0.05, 0.01]",
    );
    refused(
        "position_joint_posture",
        &[&first("[0.01,0.05]", "{init=0.5,min=6.0,max=5.0}")],
        "robot.fade_first.tank",
    );
}

#[test]
fn joint_limits_default_to_the_urdf() {
    // Property: a [joint_limits] table with only the barrier's design (zone,
    // stiffness, damping) takes its bounds from the URDF, on the user's robot
    // and on the built-in panda scenario alike (panda_joint4: [-3.0718,
    // -0.0698] rad in the Panda URDF); the controller's barrier has those
    // bounds; a scenario without a URDF asks for them.
    let design = [
        "joint_limits.zone=0.1",
        "joint_limits.stiffness=50.0",
        "joint_limits.damping=5.0",
    ];
    let sc = load("position_joint_posture", &design).expect("robot");
    let jl = sc.joint_limits.as_ref().expect("joint limits");
    assert_eq!((jl.lower[3], jl.upper[3]), (-3.0718, -0.0698));
    assert_eq!((jl.lower[0], jl.upper[0]), (-2.8973, 2.8973));
    let b = run::joint_limits::<7>(&sc)
        .expect("barrier")
        .expect("a barrier");
    let j4 = b.joint(3).expect("joint 4 limited");
    assert_eq!((j4.q_min(), j4.q_max()), (-3.0718, -0.0698));
    let sets: Vec<String> = design.iter().map(|s| s.to_string()).collect();
    let panda = Scenario::load("panda", None, &sets).expect("panda");
    let pj = panda.joint_limits.as_ref().expect("panda joint limits");
    assert_eq!((&pj.lower, &pj.upper), (&jl.lower, &jl.upper));
    let e = Scenario::load("planar", None, &sets).expect_err("planar has no URDF");
    assert!(format!("{e:#}").contains("no URDF"), "{e:#}");
}

#[test]
fn torque_limits_from_the_urdf() {
    // Property: `torque_limits = "urdf"` takes each movable joint's URDF
    // `effort` (Panda: 87 N·m on joints 1–4, 12 N·m on 5–7), on the user's
    // robot and on the built-in panda scenario alike, and a sampled run
    // takes them (its |τ_j| within them); a scenario without a URDF refuses
    // it, and so does another word than "urdf".
    let sets = ["mode=\"sampled\"", "duration=1.0", "torque_limits=\"urdf\""];
    let sc = load("position_joint_posture", &sets).expect("robot");
    let effort = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
    assert_eq!(sc.torque_limits, effort);
    let owned: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let panda = Scenario::load("panda", None, &owned).expect("panda");
    assert_eq!(panda.torque_limits, effort);
    let r = run::run(&sc, Kind::LocalTanks, false).expect("robot run");
    for s in &r.samples {
        for (t, m) in s.tau.iter().zip(effort) {
            assert!(t.abs() <= m, "t = {}: |τ| = {t} > {m}", s.t);
        }
    }
    let e = Scenario::load("planar", None, &owned).expect_err("planar has no URDF");
    assert!(format!("{e:#}").contains("no URDF"), "{e:#}");
    let e = load("position_joint_posture", &["torque_limits=\"effort\""]).expect_err("typo");
    assert!(format!("{e:#}").contains("or \"urdf\""), "{e:#}");
}

fn refused(template: &str, sets: &[&str], needle: &str) {
    let e = load(template, sets).expect_err(needle);
    let msg = format!("{e:#}");
    assert!(
        msg.contains(needle),
        "{sets:?}:\n{msg}\nshould contain\n{needle}"
    );
}

#[test]
fn bad_names_and_dimensions_name_the_entry() {
    // Property: each wrong entry of the [robot] table or the steps is
    // refused with a message naming it (and the URDF element when there is one).
    let t = "pose_joint_posture";
    refused(
        t,
        &["robot.frame=\"panda_nose\""],
        "robot.frame = \"panda_nose\": URDF",
    );
    refused(t, &["robot.frame=\"panda_nose\""], "panda_nose");
    refused(
        t,
        &["robot.joint=\"panda_joint9\""],
        "robot.joint = \"panda_joint9\": no movable joint of that name in the URDF (movable \
         after locking: panda_joint1, panda_joint2",
    );
    refused(
        "pose_point_posture",
        &["robot.point=\"elbow\""],
        "robot.point = \"elbow\"",
    );
    refused(
        t,
        &["robot.lock={panda_finger_joint1=0.02,panda_finger_joint3=0.02}"],
        "robot.lock.panda_finger_joint3",
    );
    refused(
        t,
        &["robot.lock={panda_finger_joint1=0.02}"],
        "panda_finger_joint2",
    );
    refused(
        t,
        &["robot.tanks=[{init=0,min=0.5,max=2}]"],
        "robot.tanks has 1 entries: template pose_joint_posture has 3 levels, so it needs 2 \
         (levels 2 and 3)",
    );
    refused(
        "pose_posture",
        &["robot.drift_gain=[5,5]"],
        "robot.drift_gain has 2 entries: template pose_posture has 2 levels, so it needs 1 (level 2)",
    );
    refused(
        t,
        &["robot.tanks=[{init=0,min=3,max=2},{init=0,min=0.5,max=5}]"],
        "robot.tanks[0].min = 3: must satisfy 0 <= min < max = 2 (local tank of level 2)",
    );
    refused(
        t,
        &["robot.joint_stiffness=-1"],
        "robot.joint_stiffness = -1: must be positive",
    );
    refused(
        "position_joint_posture",
        &["robot.rotation_stiffness=20"],
        "robot.rotation_stiffness is not used by template position_joint_posture: remove it",
    );
    refused(
        "pose_point_posture",
        &["robot.point_axis=\"w\""],
        "robot.point_axis = \"w\": must be \"x\", \"y\" or \"z\"",
    );
    refused(
        "position_joint_posture",
        &["steps=[{time=0.5,rotation=[0,0,0.1]}]"],
        "steps[0].rotation: template position_joint_posture has no orientation level",
    );
    refused(
        t,
        &["steps=[{time=0.5,torso=[0.1,0,0]}]"],
        "steps[0]: left_hand, right_hand, torso and elbow are entries of the justin and panda",
    );
    refused(t, &["robot.template=\"pose\""], "invalid scenario");
    refused(
        t,
        &["q0=[0,0,0]"],
        "q0 has 3 entries, the robot model has 7 joints",
    );
    // Dimensions: 6 joints cannot hold a pose and a joint above the posture.
    refused(
        t,
        &[
            "robot.lock={panda_finger_joint1=0.02,panda_finger_joint2=0.02,panda_joint7=0}",
            "q0=[0,0,0,-2,0,1.5]",
        ],
        "template pose_joint_posture puts 7 task dimensions above the posture level (6 + 1), \
         more than the robot's 6 joints",
    );
    // Joint count: 5 after locking.
    refused(
        t,
        &["robot.lock={panda_finger_joint1=0.02,panda_finger_joint2=0.02,panda_joint7=0,panda_joint6=1}"],
        "the robot has 5 movable joints after locking (panda_joint1",
    );
    // A missing URDF file names the path.
    let e = Scenario::load(
        "robot",
        Some(&config(t)),
        &["robot.urdf=\"/nonexistent/arm.urdf\"".to_string()],
    )
    .expect_err("missing file");
    assert!(
        format!("{e:#}").contains("cannot read URDF `/nonexistent/arm.urdf`"),
        "{e:#}"
    );
}

/// The six-joint UR5-like arm (`urdf/data/ur5_like.urdf`, a robot the
/// library was not written for) with its example hierarchy: tool position,
/// tool orientation, posture (no direction left while both are active). The
/// start has the wrist 0.3 rad from its singularity (`q5 = 0`), and the
/// first step turns the tool towards it.
fn ur5_like(sets: &[&str]) -> Scenario {
    let cfg = root().join("sim-host/robots/ur5_like-position_orientation_posture.toml");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Scenario::load("robot", Some(&cfg), &sets).expect("ur5_like scenario")
}

#[test]
fn without_a_band_the_six_joint_arm_stops_at_its_wrist_singularity() {
    // Property: the run stops at the wrist singularity and says that level 2
    // (the orientation below the position) is near a singularity; a stall
    // there is never reported as a loop that is merely too stiff. At any
    // control rate: the stall (t = 0.5237 s) lies up to a period past the
    // last control instant, where c_2 is still 3.6e-5 at 250 Hz, so the
    // diagnosis reads the integrator's last accepted state.
    for rate in [1000.0, 250.0] {
        let sc = ur5_like(&[&format!("rate={rate}")]);
        for kind in Kind::ALL {
            let e = run::run(&sc, kind, false).expect_err("the wrist singularity stops the run");
            let msg = format!("{e:#}");
            assert!(
                msg.contains("level 2 is near a singularity") || msg.contains("level 2 singular"),
                "{rate} Hz {kind:?}: {msg}"
            );
        }
    }
}

#[test]
fn the_six_joint_arm_passes_its_wrist_singularity_by_fading_its_orientation() {
    // Property: with the fade band [1e-4, 5e-4] on level 2 the arm passes
    // its wrist singularity in continuous time and on the firmware path
    // (sampled at 1 kHz): every run completes; level 2 fades out; the tank
    // controllers generate no energy (net of what the tanks owe, within the
    // campaign's tolerance; local tanks per level); the tool position
    // (level 1) holds while the orientation is out; torques stay bounded.
    for mode in ["continuous", "sampled"] {
        let sc = ur5_like(&["robot.fade=[1e-4, 5e-4]", &format!("mode=\"{mode}\"")]);
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let r = run::run(&sc, kind, false).unwrap_or_else(|e| panic!("{mode} {kind:?}: {e:#}"));
            let s = &r.samples;
            let f = figures(&r);
            let end = s.last().map_or(0.0, |x| x.t);
            assert!(
                (end - sc.duration).abs() < 1e-9,
                "{mode} {kind:?}: ended at {end}"
            );
            let faded: Vec<_> = s.iter().filter(|x| !x.levels[1].active).collect();
            assert!(!faded.is_empty(), "{mode} {kind:?}: level 2 never faded");
            let largest = s.iter().map(|x| x.storage).fold(0.0, f64::max);
            let tol = tolerance(largest);
            assert!(
                f.net_rise <= tol,
                "{mode} {kind:?}: net rise {}",
                f.net_rise
            );
            if kind == Kind::LocalTanks {
                assert!(
                    f.level_net_rise.iter().all(|v| *v <= tol),
                    "{mode}: level net rises {:?}",
                    f.level_net_rise
                );
            }
            let worst_position = faded
                .iter()
                .map(|x| x.levels[0].task_error)
                .fold(0.0, f64::max);
            println!(
                "{mode} {kind:?}: {} of {} samples faded, tool position error while faded ≤ {worst_position:.2e} m, net rise {:.2e} J",
                faded.len(),
                s.len(),
                f.net_rise
            );
            assert!(
                worst_position < 1e-3,
                "{mode} {kind:?}: the tool moved {worst_position} m while the orientation was out"
            );
            let peak = |xs: &[phic_sim::sim::Sample]| {
                xs.iter()
                    .flat_map(|x| x.tau.iter())
                    .fold(0.0, |m: f64, t| m.max(t.abs()))
            };
            let start: Vec<_> = s.iter().take_while(|x| x.t <= 0.6).cloned().collect();
            let ratio = peak(s) / peak(&start);
            println!(
                "{mode} {kind:?}: torque peak {:.3e} N·m, {ratio:.2} × the first 0.6 s",
                peak(s)
            );
            assert!(
                ratio < 5.0,
                "{mode} {kind:?}: torque peak {ratio} × the start"
            );
        }
    }
}

/// The six-joint arm told to reach 1.2 m out (beyond its reach) at 0.5 s
/// and back at 2.5 s, its orientation with the fade band [1e-4, 5e-4].
const OUT_OF_REACH: &str = "steps=[{time=0.5,hand=[1.2,0.0,0.3],rotation=[0.0,0.0,0.0]},\
                            {time=2.5,hand=[0.0,0.0,0.0],rotation=[0.0,0.0,0.0]}]";

#[test]
fn held_dampers_of_the_last_level_share_one_period() {
    // Property: on the firmware path (sampled at 1 kHz, global tank) the
    // dampers that act on the last level's motion within one period — the
    // faded orientation's free-motion damping and the posture's payment of
    // the global tank's debt — together never take more than that motion:
    // the run completes and generates nothing net of the debt. Each was
    // bounded alone (no mode damped past rest), and together they reversed
    // the wrist's motion: at t = 2.645 s, with the orientation out, the
    // posture's kinetic energy grew twofold per period (h P / 2T ≈ 1 from
    // each) and the run diverged at t = 2.835 s (1.2e8 J).
    let sc = ur5_like(&[OUT_OF_REACH, "robot.fade=[1e-4, 5e-4]", "mode=\"sampled\""]);
    let r = run::run(&sc, Kind::GlobalTank, false).unwrap_or_else(|e| panic!("{e:#}"));
    let s = &r.samples;
    let end = s.last().map_or(0.0, |x| x.t);
    assert!((end - sc.duration).abs() < 1e-9, "ended at {end}");
    let f = figures(&r);
    let largest = s.iter().map(|x| x.storage).fold(0.0, f64::max);
    assert!(f.net_rise <= tolerance(largest), "net rise {}", f.net_rise);
}

#[test]
fn the_six_joint_arm_reaching_out_of_reach_passes_with_a_fade_band_on_its_position() {
    // Property: with a fade band on level 1 (the tool position; with its
    // drift gain and tank, docs/singularities.md §2 "Level 1"), the arm
    // told to reach 1.2 m out (beyond its reach) at 0.5 s and back at 2.5 s
    // completes on the firmware path (sampled at 1 kHz) under both tank
    // policies, and in continuous time with local tanks; no energy is
    // generated (net of what the tanks owe, within the campaign's
    // tolerance; local tanks per level); under the global tank level 1
    // fades out at its kinematic singularity (and back in); torques stay
    // within 8× the first 0.6 s (measured ≤ 5.3×). With the band the
    // continuous global-tank run stalls at t = 0.816 s (level 2 out, the
    // integrator's steps too small): open, see docs/singularities.md §5.
    let steps = OUT_OF_REACH;
    let first = "robot.fade_first={band=[0.01,0.05],drift_gain=5.0,\
                 tank={init=0.5,min=0.1,max=5.0}}";
    let cases = [
        ("sampled", Kind::LocalTanks),
        ("sampled", Kind::GlobalTank),
        ("continuous", Kind::LocalTanks),
    ];
    for (mode, kind) in cases {
        let sc = ur5_like(&[
            steps,
            first,
            "robot.fade=[1e-4, 5e-4]",
            &format!("mode=\"{mode}\""),
        ]);
        {
            let r = run::run(&sc, kind, false).unwrap_or_else(|e| panic!("{mode} {kind:?}: {e:#}"));
            let s = &r.samples;
            let f = figures(&r);
            let end = s.last().map_or(0.0, |x| x.t);
            assert!(
                (end - sc.duration).abs() < 1e-9,
                "{mode} {kind:?}: ended at {end}"
            );
            let faded = s.iter().filter(|x| !x.levels[0].active).count();
            if kind == Kind::GlobalTank {
                assert!(faded > 0, "{mode}: level 1 never faded");
            }
            let largest = s.iter().map(|x| x.storage).fold(0.0, f64::max);
            let tol = tolerance(largest);
            assert!(
                f.net_rise <= tol,
                "{mode} {kind:?}: net rise {}",
                f.net_rise
            );
            if kind == Kind::LocalTanks {
                assert!(
                    f.level_net_rise.iter().all(|v| *v <= tol),
                    "{mode}: level net rises {:?}",
                    f.level_net_rise
                );
            }
            let peak = |xs: &[phic_sim::sim::Sample]| {
                xs.iter()
                    .flat_map(|x| x.tau.iter())
                    .fold(0.0, |m: f64, t| m.max(t.abs()))
            };
            let start: Vec<_> = s.iter().take_while(|x| x.t <= 0.6).cloned().collect();
            let ratio = peak(s) / peak(&start);
            println!(
                "{mode} {kind:?}: level 1 out in {faded} of {} samples, net rise {:.2e} J, torque peak {ratio:.2} × the first 0.6 s",
                s.len(),
                f.net_rise
            );
            assert!(
                ratio < 8.0,
                "{mode} {kind:?}: torque peak {ratio} × the start"
            );
        }
    }
}
