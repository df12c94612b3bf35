//! The command line of `phic-sim`.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use nalgebra::SVector;
use phic::model::{Dynamics, RobotModel};
use phic::paper::Kind;
use serde_json::{json, Value};

use crate::output::{self, tanks_json};
use crate::plot;
use crate::run;
use crate::scenario::{Gravity, Mode, Scenario, Tank};

/// Host-side simulator of phic (passive hierarchical impedance control,
/// Dietrich et al., RA-L 2017): runs the paper's experiments and writes CSV
/// time series, a JSON summary and the paper's figures (PNG and SVG).
///
/// Without a command: `phic-sim compare planar --out out/planar`.
#[derive(Parser, Debug)]
#[command(name = "phic-sim", version, about, long_about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Scenario overrides shared by `compare` and `run`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct Overrides {
    /// Simulated time in seconds (default 10 s; at most 1e9 control steps).
    #[arg(long, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// TOML file overriding fields of the embedded scenario.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Integration: `continuous` (the paper's system: plant and controller
    /// state by an error-controlled Dormand–Prince 5(4) method with the law
    /// in every stage and its switches located as events; samples at the
    /// control rate) or `sampled` (firmware `step` at the control rate,
    /// torques held, plant in RK4 sub-steps).
    #[arg(long)]
    pub mode: Option<Mode>,
    /// Control rate in Hz (default 1000, at most 1 MHz).
    #[arg(long, value_name = "HZ", allow_hyphen_values = true)]
    pub rate: Option<f64>,
    /// Gravity compensation: `exact` (inside the plant; the paper's energies
    /// exclude gravity) or `sampled` (sampled mode holds the full τ_k with
    /// g(q_k), adding its own order-h energy error).
    #[arg(long)]
    pub gravity: Option<Gravity>,
    /// Derive the tanks from a classical run (25 % of each level's largest
    /// T_i + V_i as E^init = E^max, E^min = 10 % of E^init; global tank = the sums).
    #[arg(long)]
    pub derive_tanks: bool,
    /// Override any scenario field, e.g. `--set planar.q2_goal=-0.5`
    /// or `--set substeps=8` (TOML values; repeatable; applied after
    /// `--config`; the flags `--duration`, `--mode`, `--rate`, `--gravity`,
    /// `--derive-tanks` win over `--set`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// A model name.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModelName {
    /// The planar 6-DOF arm of Sect. V-A.
    Planar,
    /// The Justin-like 17-DOF upper body of Sect. V-B.
    Justin,
}

/// A physics engine for the contact scenarios.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum EngineName {
    /// MuJoCo 3.17.0 through `mujoco-rs` (feature `mujoco`).
    Mujoco,
}

/// `--controller`: a [`Kind`] by its name, with the names in the error.
fn controller_name(s: &str) -> Result<Kind, String> {
    s.parse::<Kind>()
        .map_err(|_| format!("`{s}` is none of {}", Kind::NAMES.join(", ")))
}

/// `--fade C_OFF,C_ON`: two numbers (their range is checked where the
/// controller is built).
fn fade_band(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{x}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    <[f64; 2]>::try_from(v).map_err(|_| format!("`{s}`: give two numbers, C_OFF,C_ON"))
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run all three controllers on a scenario and compare them
    /// (CSV per controller, summary.json, plots).
    Compare {
        /// Scenario: `planar`, `justin` or `panda` (none with `--robot`).
        scenario: Option<String>,
        /// Your robot: a URDF file with 6 or 7 joints after locking; the
        /// hierarchy comes from `--config` (docs/robots.md).
        #[arg(long, value_name = "FILE.urdf")]
        robot: Option<PathBuf>,
        /// Output directory (default `out/<scenario>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Scenario overrides.
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Run one controller on a scenario.
    Run {
        /// Scenario: `planar`, `justin` or `panda` (none with `--robot`).
        scenario: Option<String>,
        /// Your robot: a URDF file (see `compare --robot`).
        #[arg(long, value_name = "FILE.urdf")]
        robot: Option<PathBuf>,
        /// The controller: `classical` (the law (5)–(6)), `local` (local
        /// energy tanks, Sect. III) or `global` (one global tank, Sect. IV).
        #[arg(long, value_parser = controller_name)]
        controller: Kind,
        /// Output directory (default `out/<scenario>-<controller>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Scenario overrides.
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Print M(q), C(q, q̇), g(q) and the scenario levels' task coordinates
    /// and Jacobians as JSON.
    Dynamics {
        /// The model (none with `--robot`).
        #[arg(value_enum)]
        model: Option<ModelName>,
        /// Your robot: a URDF file, with the hierarchy of `--config`.
        #[arg(long, value_name = "FILE.urdf", requires = "config")]
        robot: Option<PathBuf>,
        /// The hierarchy TOML of `--robot`.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Joint positions, comma separated (default: the scenario's q0).
        #[arg(long, value_name = "V,V,…", allow_hyphen_values = true)]
        q: Option<String>,
        /// Joint velocities, comma separated (default: zero).
        #[arg(long, value_name = "V,V,…", allow_hyphen_values = true)]
        qd: Option<String>,
    },
    /// A contact scenario on a physics engine (docs/contact.md): the three
    /// controllers' firmware `step` in the loop with MuJoCo 3.17.0 (needs
    /// the `mujoco` feature, see sim-host/mujoco/setup.sh). Writes a CSV per
    /// controller, summary.json and the figures.
    Contact {
        /// Scenario: `panda-wall`, `panda-impact`, `panda-elbow`,
        /// `panda-release`, `panda-release-charged`, `planar-wall`, `planar-impact`,
        /// `planar-release`, `planar-elbow`, or `all`.
        scenario: String,
        /// The physics engine.
        #[arg(long, value_enum, default_value_t = EngineName::Mujoco)]
        engine: EngineName,
        /// Output directory (default `out/<scenario>`; `all`: `out/contact`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Simulated time in seconds (default: the scenario's).
        #[arg(long)]
        duration: Option<f64>,
        /// MuJoCo steps per 1 ms control period (default 4: dt = 0.25 ms).
        #[arg(long, default_value_t = 4)]
        substeps: usize,
        /// Override a field of the robot's paper scenario, after the contact
        /// scenario's own, e.g. `--set external_torque_known=false` (a
        /// firmware without torque sensing: `step`) or
        /// `--set 'panda.global_tank={init=7.0,min=1.0,max=7.0}'` (TOML
        /// values; repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Skip the plots.
        #[arg(long)]
        no_plots: bool,
    },
    /// Write the model as URDF to stdout; with `--robot`, a JSON summary
    /// of the tree loaded from that URDF (joints, limits, masses, frames).
    Urdf {
        /// The model (none with `--robot`).
        #[arg(value_enum)]
        model: Option<ModelName>,
        /// A URDF file to load and summarise.
        #[arg(long, value_name = "FILE.urdf")]
        robot: Option<PathBuf>,
        /// Take locks, frames and gravity from this hierarchy TOML's `[robot]` table.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Lock a joint (repeatable; added to the config's locks).
        #[arg(long, value_name = "JOINT=VALUE", allow_hyphen_values = true)]
        lock: Vec<String>,
    },
    /// Write a URDF robot as Rust source for firmware: a `const`
    /// `phic::model::TreeDesc`, the frame ids and the joint limits
    /// (no_std; see docs/robots.md).
    Codegen {
        /// The URDF file.
        urdf: PathBuf,
        /// Lock a joint at a position (rad or m), e.g. `--lock finger=0.02`
        /// (repeatable).
        #[arg(long, value_name = "JOINT=VALUE", allow_hyphen_values = true)]
        lock: Vec<String>,
        /// A link that becomes a frame (repeatable; frame k is FrameId(k)).
        #[arg(long, value_name = "LINK")]
        frame: Vec<String>,
        /// Gravity in the world frame [m/s²] (default 0,0,-9.81).
        #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
        gravity: Option<String>,
        /// Name of the constant (upper case).
        #[arg(long, default_value = "ROBOT")]
        name: String,
        /// Output file (default: stdout).
        #[arg(short = 'o', long = "out", value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// The passivity campaign: random valid parameter sets on the three
    /// models and all three controllers (continuous mode, or `--mode
    /// sampled`), judged by the paper's promises; prints one line per case
    /// that stops or breaks a promise and a JSON summary. Fails (exit
    /// status 2) if a tank controller generated energy.
    Campaign {
        /// Number of valid cases (one in eight on the Justin-like body).
        #[arg(long, default_value_t = 1000)]
        cases: u64,
        /// First seed (case k uses seed + k; a case reproduces alone with
        /// `--seed S --cases 1`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Simulated time of a planar case in seconds (Justin-like: half of it).
        #[arg(long, default_value_t = 3.0)]
        duration: f64,
        /// Invalid parameter sets to check (each refused with its typed error).
        #[arg(long, default_value_t = 1000)]
        invalid: u64,
        /// Fade band `C_OFF,C_ON` for every fadeable level
        /// (docs/singularities.md); default: singular levels stop a case.
        #[arg(long, value_name = "C_OFF,C_ON", value_parser = fade_band)]
        fade: Option<[f64; 2]>,
        /// With `--fade`: the planar cases' level 1 (the TCP) fades too, as
        /// a tank level with the case's level-2 drift gain and tank
        /// (docs/singularities.md §2, "Level 1").
        #[arg(long, requires = "fade")]
        fade_first: bool,
        /// `continuous` (the paper's system, error-controlled) or `sampled`
        /// (the firmware `step` at each case's rate, torques held; judged
        /// net of what the tanks owe, docs/tanks.md §9).
        #[arg(long, value_enum, default_value_t = Mode::Continuous)]
        mode: Mode,
        /// With `--mode sampled`: run every case as a firmware without
        /// torque sensing whose controller books a momentum observer's
        /// estimate of gain `K_O` \[1/s\] (`inf`: unfiltered), gravity
        /// compensated with `g(q_k)` (docs/observer.md).
        #[arg(long, value_name = "K_O")]
        observer: Option<f64>,
    },
}

/// Entry point of the binary: errors go to stderr with exit code 2.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    match execute(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phic-sim: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Executes a parsed command line.
pub fn execute(cli: Cli) -> Result<()> {
    match cli.command {
        None => compare(
            "planar",
            Some(PathBuf::from("out/planar")),
            &Overrides::default(),
        ),
        Some(Command::Compare {
            scenario,
            robot,
            out,
            overrides,
        }) => {
            let (name, o) = robot_overrides(scenario, robot, overrides)?;
            compare(&name, out, &o)
        }
        Some(Command::Run {
            scenario,
            robot,
            controller,
            out,
            overrides,
        }) => {
            let (name, o) = robot_overrides(scenario, robot, overrides)?;
            run_one(&name, controller, out, &o)
        }
        Some(Command::Dynamics {
            model,
            robot,
            config,
            q,
            qd,
        }) => match (model, robot) {
            (Some(m), None) => dynamics(m, q.as_deref(), qd.as_deref()),
            (None, Some(r)) => robot_dynamics(&r, config, q.as_deref(), qd.as_deref()),
            _ => bail!("dynamics: give a model (planar, justin) or --robot FILE.urdf, not both"),
        },
        Some(Command::Urdf {
            model,
            robot,
            config,
            lock,
        }) => match (model, robot) {
            (Some(m), None) => urdf(m),
            (None, Some(r)) => robot_urdf(&r, config.as_deref(), &lock),
            _ => bail!("urdf: give a model (planar, justin) or --robot FILE.urdf, not both"),
        },
        Some(Command::Codegen {
            urdf,
            lock,
            frame,
            gravity,
            name,
            out,
        }) => {
            let gravity = match gravity {
                Some(g) => parse_vector::<3>(&g, "gravity")?.into(),
                None => [0.0, 0.0, -9.81],
            };
            let options = phic_urdf::Options {
                lock: crate::robot::parse_locks(&lock)?,
                frames: frame,
                gravity,
            };
            crate::robot::codegen(&urdf, &options, &name, out.as_deref())
        }
        Some(Command::Contact {
            scenario,
            engine: EngineName::Mujoco,
            out,
            duration,
            substeps,
            set,
            no_plots,
        }) => contact(&scenario, out, duration, substeps, set, no_plots),
        Some(Command::Campaign {
            cases,
            seed,
            duration,
            invalid,
            fade,
            fade_first,
            mode,
            observer,
        }) => campaign(&crate::campaign::CampaignOptions {
            cases,
            seed,
            duration,
            invalid,
            fade,
            fade_first,
            mode,
            observer,
        }),
    }
}

/// `contact`: see [`crate::mujoco`] (feature `mujoco`).
pub fn contact(
    scenario: &str,
    out: Option<PathBuf>,
    duration: Option<f64>,
    substeps: usize,
    sets: Vec<String>,
    no_plots: bool,
) -> Result<()> {
    #[cfg(feature = "mujoco")]
    {
        crate::mujoco::contact::command(scenario, out, duration, substeps, sets, no_plots)
    }
    #[cfg(not(feature = "mujoco"))]
    {
        let _ = (scenario, out, duration, substeps, sets, no_plots);
        bail!(
            "this phic-sim was built without MuJoCo: run `eval \"$(bash sim-host/mujoco/setup.sh)\"` \
             and build with `--features mujoco` (docs/contact.md)"
        )
    }
}

/// The scenario name and overrides of `compare`/`run`: a shipped scenario,
/// or `robot` with `robot.urdf` set to `--robot`.
fn robot_overrides(
    scenario: Option<String>,
    robot: Option<PathBuf>,
    mut o: Overrides,
) -> Result<(String, Overrides)> {
    match (scenario, robot) {
        (Some(s), None) => Ok((s, o)),
        (None, Some(r)) => {
            if o.config.is_none() {
                bail!(
                    "--robot {} needs --config hierarchy.toml (the template, frames, gains and \
                     q0: docs/robots.md)",
                    r.display()
                );
            }
            let path = toml::Value::String(r.display().to_string());
            o.set.insert(0, format!("robot.urdf={path}"));
            Ok(("robot".into(), o))
        }
        (Some(s), Some(r)) => bail!("give a scenario ({s}) or --robot {}, not both", r.display()),
        (None, None) => bail!(
            "give a scenario (planar, justin, panda) or --robot FILE.urdf --config hierarchy.toml"
        ),
    }
}

fn parse_list(text: Option<&str>, what: &str) -> Result<Vec<f64>> {
    let Some(t) = text else { return Ok(vec![]) };
    t.split(',')
        .map(|s| {
            let s = s.trim();
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(_) => Err(anyhow!("--{what}: `{s}` is not finite")),
                Err(_) => Err(anyhow!("--{what}: `{s}` is not a number")),
            }
        })
        .collect()
}

/// `dynamics --robot`: see [`crate::robot::dynamics`].
fn robot_dynamics(
    robot: &Path,
    config: Option<PathBuf>,
    q: Option<&str>,
    qd: Option<&str>,
) -> Result<()> {
    let (name, o) = robot_overrides(
        None,
        Some(robot.to_path_buf()),
        Overrides {
            config,
            ..Overrides::default()
        },
    )?;
    let sc = Scenario::load(&name, o.config.as_deref(), &o.set)?;
    let v = crate::robot::dynamics(&sc, &parse_list(q, "q")?, &parse_list(qd, "qd")?)?;
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

/// `urdf --robot`: see [`crate::robot::summary`].
fn robot_urdf(robot: &Path, config: Option<&Path>, lock: &[String]) -> Result<()> {
    let mut options = phic_urdf::Options::default();
    if let Some(c) = config {
        let text = std::fs::read_to_string(c)
            .with_context(|| format!("cannot read config `{}`", c.display()))?;
        let table: toml::Table = text
            .parse()
            .with_context(|| format!("config `{}` is not valid TOML", c.display()))?;
        if let Some(r) = table.get("robot") {
            let sec: crate::robot::RobotSection = r
                .clone()
                .try_into()
                .context("invalid [robot] table (check field names and types)")?;
            options = sec.options();
            options.frames.dedup();
        }
    }
    options.lock.extend(crate::robot::parse_locks(lock)?);
    let parts = crate::robot::load_parts(robot, &options)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&crate::robot::summary(&parts))?
    );
    Ok(())
}

/// `campaign`: see [`crate::campaign`].
pub fn campaign(opts: &crate::campaign::CampaignOptions) -> Result<()> {
    use crate::campaign::Status;
    if !(opts.duration.is_finite() && opts.duration > 0.0) {
        bail!("--duration must be a positive number of seconds");
    }
    let start = Instant::now();
    let pb = indicatif::ProgressBar::new(opts.cases);
    if !progress() {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let tally = crate::campaign::run_campaign(opts, |o| {
        pb.inc(1);
        let line = match &o.status {
            Status::Completed if !o.violates() => None,
            Status::Completed => Some("VIOLATION".to_string()),
            Status::Singular(m) | Status::Stopped(m) => {
                Some(format!("stopped: {}", m.lines().next().unwrap_or("")))
            }
        };
        if let Some(l) = line {
            pb.suspend(|| {
                eprintln!(
                    "seed {} {:?} {}: {l} (total rise {:.2e} J)",
                    o.seed,
                    o.model,
                    o.kind.name(),
                    o.total_rise
                )
            });
        }
    })?;
    pb.finish_and_clear();
    let summary = json!({
        "cases": { "classical": tally.cases[0], "local": tally.cases[1], "global": tally.cases[2] },
        "stopped_at_singularity": { "classical": tally.singular[0], "local": tally.singular[1], "global": tally.singular[2] },
        "stopped_otherwise": { "classical": tally.stopped[0], "local": tally.stopped[1], "global": tally.stopped[2] },
        "violations": tally.violations.iter().map(|(s, k, m)| json!({"seed": s, "controller": k.name(), "what": m})).collect::<Vec<_>>(),
        "classical_generating_over_1mJ": tally.classical_generating,
        "worst_rise_local_J": tally.worst_tank_rise[0],
        "worst_rise_global_J": tally.worst_tank_rise[1],
        "invalid_sets_refused": tally.invalid_refused,
        "judged_after_refining_the_tolerances": tally.refined,
        "fade_band": opts.fade,
        "fade_first": opts.fade_first,
        "mode": opts.mode,
        "observer_gain": opts.observer.map(|k| if k.is_finite() { json!(k) } else { json!("inf") }),
        "cases_with_a_faded_level": { "classical": tally.faded[0], "local": tally.faded[1], "global": tally.faded[2] },
        "cases_with_level_1_faded": { "classical": tally.faded_first[0], "local": tally.faded_first[1], "global": tally.faded_first[2] },
        "worst_unpaid_transfer_local_J": tally.worst_unpaid,
        "worst_debt_local_J": tally.worst_debt,
        "worst_debt_global_J": tally.worst_global_debt,
        "worst_owed_at_end_J": { "local": tally.worst_owed_at_end[0], "global": tally.worst_owed_at_end[1] },
        "seconds": start.elapsed().as_secs_f64(),
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if tally.violations.is_empty() {
        Ok(())
    } else {
        bail!(
            "{} tank-controller cases generated energy",
            tally.violations.len()
        )
    }
}

fn load(name: &str, o: &Overrides) -> Result<Scenario> {
    let mut sc = Scenario::load_unchecked(name, o.config.as_deref(), &o.set)?;
    // Flags win over `--config` and `--set`.
    if let Some(d) = o.duration {
        sc.duration = d;
    }
    if let Some(m) = o.mode {
        sc.mode = m;
    }
    if let Some(r) = o.rate {
        sc.rate = r;
    }
    if let Some(g) = o.gravity {
        sc.gravity = g;
    }
    if o.derive_tanks {
        sc.derive_tanks = true;
    }
    sc.validate()?;
    for w in sc.warnings() {
        eprintln!("phic-sim: note: {w}");
    }
    let asked_substeps = o
        .set
        .iter()
        .any(|a| a.split('=').next().is_some_and(|k| k.trim() == "substeps"));
    if asked_substeps && sc.mode == Mode::Continuous {
        eprintln!(
            "phic-sim: note: substeps = {} has no effect in continuous mode (it sets the \
             plant sub-steps of --mode sampled)",
            sc.substeps
        );
    }
    Ok(sc)
}

fn current_tanks(sc: &Scenario) -> (Vec<Tank>, Tank) {
    if let Some(p) = &sc.planar {
        (p.tanks.to_vec(), p.global_tank)
    } else if let Some(j) = &sc.justin {
        (j.tanks.to_vec(), j.global_tank)
    } else if let Some(p) = &sc.panda {
        (p.tanks.to_vec(), p.global_tank)
    } else if let Some(r) = &sc.robot {
        (r.tanks.clone(), r.global_tank)
    } else {
        (
            vec![],
            Tank {
                init: 0.0,
                min: 0.0,
                max: 0.0,
            },
        )
    }
}

fn every(sc: &Scenario) -> usize {
    ((sc.record_every / sc.period()).round() as usize).max(1)
}

/// The output directory of one command: created only when there is
/// something to write; files are written as `*.part` and renamed when the
/// command succeeds, so a failed command leaves neither a half-written file
/// nor a directory it created.
struct Output {
    dir: PathBuf,
    /// Directories this command created, outermost first.
    created: Vec<PathBuf>,
    /// Files in progress (`.part`) and their final names.
    parts: Vec<(PathBuf, PathBuf)>,
    done: bool,
}

impl Output {
    fn new(dir: PathBuf) -> Self {
        Self {
            dir,
            created: Vec::new(),
            parts: Vec::new(),
            done: false,
        }
    }

    fn ensure_dir(&mut self) -> Result<()> {
        if self.dir.is_dir() {
            return Ok(());
        }
        let missing: Vec<PathBuf> = self
            .dir
            .ancestors()
            .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
            .map(Path::to_path_buf)
            .collect();
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create output directory `{}`", self.dir.display()))?;
        self.created = missing.into_iter().rev().collect();
        Ok(())
    }

    /// A new file `name` (written as `name.part` until [`Output::commit`]).
    fn file(&mut self, name: &str) -> Result<PathBuf> {
        self.ensure_dir()?;
        let target = self.dir.join(name);
        let part = self.dir.join(format!("{name}.part"));
        self.parts.push((part.clone(), target));
        Ok(part)
    }

    /// Renames every `.part` file to its name.
    fn commit(&mut self) -> Result<()> {
        for (part, target) in std::mem::take(&mut self.parts) {
            std::fs::rename(&part, &target)
                .with_context(|| format!("cannot write `{}`", target.display()))?;
        }
        self.done = true;
        Ok(())
    }
}

impl Drop for Output {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        for (part, _) in &self.parts {
            let _ = std::fs::remove_file(part);
        }
        for d in self.created.iter().rev() {
            // Only empty directories: never anything that was not ours.
            let _ = std::fs::remove_dir(d);
        }
    }
}

fn progress() -> bool {
    std::io::stderr().is_terminal()
}

fn header(sc: &Scenario) {
    eprintln!(
        "phic-sim: {} — {} mode, {} s at {} Hz, q0 = {:?}",
        sc.scenario,
        match sc.mode {
            Mode::Continuous => "continuous",
            Mode::Sampled => "sampled",
        },
        sc.duration,
        sc.rate,
        sc.q0
    );
    eprintln!("phic-sim: gravity {}", output::gravity_text(sc));
}

fn report(runs: &[Done]) {
    for r in runs {
        let f = &r.figures;
        println!(
            "{:>9}: energy generated {:.3e} J; level rises {}; final task errors {}",
            r.kind.name(),
            f.energy_generated,
            fmt_list(&f.level_energy_generated),
            fmt_list(&f.final_task_error)
        );
        // What the levels owe: net of it their storages do not rise.
        if f.max_debt.iter().any(|&d| d > 0.0) {
            println!(
                "{:>9}  level rises net of what they owe {} J (largest debts {} J)",
                "",
                fmt_list(&f.level_net_rise),
                fmt_list(&f.max_debt)
            );
        }
        if f.max_global_debt > 0.0 {
            println!(
                "{:>9}  net of every debt the storage rose by {:.3e} J (the global tank owed up to {:.3e} J)",
                "", f.net_rise, f.max_global_debt
            );
        }
        // Sampled mode: where the period could not follow the decoupling.
        if f.decoupling_limited.0 > 0 {
            println!(
                "{:>9}  decoupling held in part in {} samples (down to {:.3} of τ_μ)",
                "", f.decoupling_limited.0, f.decoupling_limited.1
            );
        }
        // Sampled mode: what the measured booking could not charge to a tank.
        if f.unpaid_booked.iter().any(|&u| u > 0.0) || f.unpaid_booked_global > 0.0 {
            println!(
                "{:>9}  unpaid (generated, no tank paid) {} J, global {:.3e} J",
                "",
                fmt_list(&f.unpaid_booked),
                f.unpaid_booked_global
            );
        }
    }
}

fn fmt_list(v: &[f64]) -> String {
    let mut s = String::from("[");
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        let _ = write!(s, "{x:.3e}");
    }
    s.push(']');
    s
}

/// One finished controller run: its figures and what the plots need.
struct Done {
    kind: Kind,
    figures: output::Figures,
    plot: plot::PlotRun,
    /// Set when the run ended before its duration and that was kept as its
    /// result (`compare`); the figures and plots then cover it up to the end.
    ended: Option<run::EndedEarly>,
}

/// What [`stream`] does with a run that ends early ([`run::EndedEarly`]).
#[derive(Clone, Copy, PartialEq, Eq)]
enum EarlyEnd {
    /// An error (`run`: the one run asked for did not complete).
    Fails,
    /// A result of that controller (`compare`: the others still run).
    Kept,
}

/// Runs one controller, streaming its samples to the CSV (when `csv` is
/// given), the summary figures and the bounded plot trace.
fn stream(
    sc: &Scenario,
    kind: Kind,
    csv: Option<&Path>,
    plots: bool,
    early: EarlyEnd,
) -> Result<Done> {
    let mut writer = match csv {
        Some(p) => Some(output::CsvStream::create(p, every(sc), output::units(sc))?),
        None => None,
    };
    let mut acc = output::Accumulator::default();
    let mut trace = plots.then(plot::Trace::default);
    let result = run::run_streaming(sc, kind, progress(), &mut |x| {
        if let Some(w) = writer.as_mut() {
            w.push(x)?;
        }
        acc.push(x);
        if let Some(t) = trace.as_mut() {
            t.push(x);
        }
        Ok(())
    });
    let (step_times, ended) = match result {
        Ok(step_times) => (step_times, None),
        Err(e) if early == EarlyEnd::Kept => match e.downcast::<run::EndedEarly>() {
            Ok(end) => (end.step_times.clone(), Some(end)),
            Err(e) => return Err(e),
        },
        Err(e) => return Err(e),
    };
    if let Some(w) = writer {
        w.finish()?;
    }
    let mut plot = match &trace {
        Some(t) => plot::PlotRun::from_trace(kind, t, step_times),
        None => plot::PlotRun::from_trace(kind, &plot::Trace::with_buckets(2), step_times),
    };
    plot.ended = ended.as_ref().map(|e| e.t);
    Ok(Done {
        kind,
        figures: acc.figures(),
        plot,
        ended,
    })
}

/// Derived tanks (docs/experiments.md §1, "Deriving the tanks") from a classical run's figures, checked.
fn derive(sc: &Scenario, classical: &Done) -> Result<(Vec<Tank>, Tank)> {
    let (local, global) = run::derive_tanks_from(&classical.figures.max_level_energy);
    if sc.derive_tanks {
        let ramp = sc
            .planar
            .as_ref()
            .map(|p| p.clutch_ramp)
            .or(sc.justin.as_ref().map(|j| j.clutch_ramp))
            .or(sc.panda.as_ref().map(|p| p.clutch_ramp))
            .or(sc.robot.as_ref().map(|r| r.clutch_ramp))
            .unwrap_or(0.0);
        for (i, t) in local.iter().enumerate() {
            crate::scenario::validate_tank(
                &format!("derived tanks[{i}]"),
                t,
                ramp,
                &format!(
                    "local tank of level {}, 25 % of the classical run's largest T_{0} + V_{0}; \
                     set the tanks by hand instead of --derive-tanks",
                    i + 2
                ),
            )?;
        }
        crate::scenario::validate_tank(
            "derived global_tank",
            &global,
            ramp,
            "the sums of the derived local tanks",
        )?;
    }
    Ok((local, global))
}

/// `compare`: all three controllers.
pub fn compare(name: &str, out: Option<PathBuf>, o: &Overrides) -> Result<()> {
    let start = Instant::now();
    let mut sc = load(name, o)?;
    let mut dir = Output::new(out.unwrap_or_else(|| Path::new("out").join(&sc.scenario)));
    header(&sc);
    let plots = !o.no_plots;
    let path = dir.file("classical.csv")?;
    let classical = stream(&sc, Kind::Classical, Some(&path), plots, EarlyEnd::Kept)?;
    // Tanks are derived from a classical run that completed; one that
    // diverged has no meaningful peak energies.
    let derived = match (&classical.ended, sc.derive_tanks) {
        (Some(end), true) => bail!(
            "cannot derive the tanks (--derive-tanks) from a classical run that ended \
             early: {end}"
        ),
        (Some(_), false) => None,
        (None, _) => {
            let (local, global) = derive(&sc, &classical)?;
            if sc.derive_tanks {
                run::apply_tanks(&mut sc, &local, global)?;
            }
            Some(tanks_json(&local, &global))
        }
    };
    let mut runs = vec![classical];
    for kind in &Kind::ALL[1..] {
        let path = dir.file(&format!("{}.csv", kind.name()))?;
        runs.push(stream(&sc, *kind, Some(&path), plots, EarlyEnd::Kept)?);
    }
    if runs.iter().all(|r| r.ended.is_some()) {
        let mut text = String::from("every controller's simulation ended early:");
        for end in runs.iter().filter_map(|r| r.ended.as_ref()) {
            let _ = write!(text, "\n  {end}");
        }
        bail!(text);
    }
    finish(&sc, &runs, &mut dir, derived, o.no_plots)?;
    eprintln!("phic-sim: done in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}

fn finish(
    sc: &Scenario,
    runs: &[Done],
    dir: &mut Output,
    derived: Option<Value>,
    no_plots: bool,
) -> Result<()> {
    let (lt, gt) = current_tanks(sc);
    let figures: Vec<(Kind, &output::Figures, Option<&run::EndedEarly>)> = runs
        .iter()
        .map(|r| (r.kind, &r.figures, r.ended.as_ref()))
        .collect();
    let step_times = runs
        .first()
        .map(|r| r.plot.step_times.clone())
        .unwrap_or_default();
    let summary = output::summary(sc, &figures, &step_times, derived, tanks_json(&lt, &gt));
    let path = dir.file("summary.json")?;
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write `{}`", path.display()))?;
    dir.commit()?;
    report(runs);
    for r in runs {
        if let (n @ 1.., Some(t)) = r.figures.clamped {
            eprintln!(
                "phic-sim: warning: {}: the torque limits clamped g + τ_μ (the gravity \
                 load and the decoupling) alone in {n} samples from t = {t:.4} s; no \
                 controller is passive there, and that work shows as generated \
                 (docs/tanks.md §9)",
                r.kind.name()
            );
        }
    }
    if let Some(robot) = sc.robot.as_ref() {
        let mut any = false;
        for r in runs {
            for line in robot.outside_limits(&r.figures.joint_range)? {
                eprintln!("phic-sim: warning: {}: {line}", r.kind.name());
                any = true;
            }
        }
        if any {
            eprintln!(
                "phic-sim: the simulated robot has no joint limits of its own; \
                 [joint_limits] adds a passive barrier (docs/joint_limits.md)"
            );
        }
    }
    for end in runs.iter().filter_map(|r| r.ended.as_ref()) {
        eprintln!(
            "phic-sim: warning: {end} (its CSV, figures and plots cover t ≤ {:.6} s; \
             summary.json: ended_early)",
            end.t
        );
    }
    if !no_plots {
        let plot_runs: Vec<plot::PlotRun> = runs.iter().map(|r| r.plot.clone()).collect();
        match plot::plots(sc, &plot_runs, &dir.dir) {
            Ok(files) => {
                for f in files {
                    eprintln!("phic-sim: wrote {f}");
                }
            }
            Err(e) => eprintln!("phic-sim: warning: plots skipped: {e:#}"),
        }
    }
    eprintln!("phic-sim: results in {}", dir.dir.display());
    Ok(())
}

/// `run`: one controller (default directory `out/<scenario>-<controller>`).
pub fn run_one(name: &str, kind: Kind, out: Option<PathBuf>, o: &Overrides) -> Result<()> {
    let mut sc = load(name, o)?;
    let explicit = out.is_some();
    let mut dir = Output::new(
        out.unwrap_or_else(|| Path::new("out").join(format!("{}-{}", sc.scenario, kind.name()))),
    );
    header(&sc);
    let mut derived = None;
    if sc.derive_tanks && kind != Kind::Classical {
        let classical = stream(&sc, Kind::Classical, None, false, EarlyEnd::Fails)?;
        let (local, global) = derive(&sc, &classical)?;
        derived = Some(tanks_json(&local, &global));
        run::apply_tanks(&mut sc, &local, global)?;
    }
    let path = dir.file(&format!("{}.csv", kind.name()))?;
    let r = stream(&sc, kind, Some(&path), !o.no_plots, EarlyEnd::Fails)?;
    if kind == Kind::Classical {
        let (local, global) = derive(&sc, &r)?;
        derived = Some(tanks_json(&local, &global));
    }
    if explicit {
        let stale: Vec<String> = Kind::ALL
            .iter()
            .filter(|k| **k != kind)
            .map(|k| format!("{}.csv", k.name()))
            .filter(|f| dir.dir.join(f).exists())
            .collect();
        if !stale.is_empty() {
            eprintln!(
                "phic-sim: note: `{}` also holds {} from an earlier command; summary.json \
                 and the plots now describe the {} controller only",
                dir.dir.display(),
                stale.join(", "),
                kind.name()
            );
        }
    }
    finish(&sc, &[r], &mut dir, derived, o.no_plots)
}

/// Parses a comma-separated vector of exactly `n` numbers.
pub fn parse_vector<const N: usize>(text: &str, what: &str) -> Result<SVector<f64, N>> {
    let vals: Vec<f64> = text
        .split(',')
        .map(|s| {
            let s = s.trim();
            s.parse::<f64>()
                .map_err(|_| anyhow!("--{what}: `{s}` is not a number"))
                .and_then(|v| {
                    if v.is_finite() {
                        Ok(v)
                    } else {
                        Err(anyhow!("--{what}: `{s}` is not finite"))
                    }
                })
        })
        .collect::<Result<_>>()?;
    if vals.len() != N {
        bail!("--{what} needs {N} values, got {}", vals.len());
    }
    Ok(SVector::from_column_slice(&vals))
}

fn matrix<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Value {
    json!((0..R)
        .map(|r| (0..C).map(|c| m[(r, c)]).collect::<Vec<_>>())
        .collect::<Vec<_>>())
}

fn vector<const R: usize>(v: &SVector<f64, R>) -> Value {
    json!(v.iter().copied().collect::<Vec<_>>())
}

macro_rules! level_json {
    ($ctl:expr, $($idx:tt),+) => {{
        let l = $ctl.levels();
        vec![$({
            let e = &l.$idx.hierarchy().task;
            json!({"level": $idx + 1, "x": vector(&e.x), "J": matrix(&e.j)})
        }),+]
    }};
}

/// `dynamics`: JSON with `M`, `C`, `g` and the levels' task coordinates and Jacobians.
pub fn dynamics(model: ModelName, q: Option<&str>, qd: Option<&str>) -> Result<()> {
    let value = match model {
        ModelName::Planar => {
            let sc = Scenario::load("planar", None, &[])?;
            let q: SVector<f64, 6> = match q {
                Some(t) => parse_vector(t, "q")?,
                None => SVector::from_column_slice(&sc.q0),
            };
            let qd: SVector<f64, 6> = match qd {
                Some(t) => parse_vector(t, "qd")?,
                None => SVector::zeros(),
            };
            let (plant, mut ctl, _) = run::planar_setup(&sc, Kind::Classical)?;
            let mut d = Dynamics::default();
            plant
                .model
                .dynamics(&q, &qd, &mut d)
                .map_err(|e| anyhow!("{e}"))?;
            ctl.reset(&plant.model, &q).map_err(|e| anyhow!("{e}"))?;
            ctl.evaluate(&plant.model, &q, &qd)
                .map_err(|e| anyhow!("{e}"))?;
            json!({"model": "planar", "q": vector(&q), "qd": vector(&qd),
                   "M": matrix(&d.mass), "C": matrix(&d.coriolis), "g": vector(&d.gravity),
                   "levels": level_json!(ctl, 0, 1, 2, 3, 4)})
        }
        ModelName::Justin => {
            let sc = Scenario::load("justin", None, &[])?;
            let q: SVector<f64, 17> = match q {
                Some(t) => parse_vector(t, "q")?,
                None => SVector::from_column_slice(&sc.q0),
            };
            let qd: SVector<f64, 17> = match qd {
                Some(t) => parse_vector(t, "qd")?,
                None => SVector::zeros(),
            };
            let (plant, mut ctl, _) = run::justin_setup(&sc, Kind::Classical)?;
            let mut d = Dynamics::default();
            plant
                .model
                .dynamics(&q, &qd, &mut d)
                .map_err(|e| anyhow!("{e}"))?;
            ctl.reset(&plant.model, &q).map_err(|e| anyhow!("{e}"))?;
            ctl.evaluate(&plant.model, &q, &qd)
                .map_err(|e| anyhow!("{e}"))?;
            json!({"model": "justin", "q": vector(&q), "qd": vector(&qd),
                   "M": matrix(&d.mass), "C": matrix(&d.coriolis), "g": vector(&d.gravity),
                   "levels": level_json!(ctl, 0, 1, 2)})
        }
    };
    println!("{}", serde_json::to_string_pretty(&value)?);
    Ok(())
}

/// `urdf`: the model description as URDF on stdout.
pub fn urdf(model: ModelName) -> Result<()> {
    let mut s = String::new();
    match model {
        ModelName::Planar => phic::model::PLANAR_ARM.write_urdf("phic_planar_arm", &mut s),
        ModelName::Justin => phic::model::JUSTIN.write_urdf("phic_justin", &mut s),
    }
    .map_err(|_| anyhow!("URDF formatting failed"))?;
    print!("{s}");
    Ok(())
}
