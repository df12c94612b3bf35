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
use crate::run::{self, kind_name, Run, KINDS};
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
    /// Simulated time [s] (planar default 10 s).
    #[arg(long, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// TOML file overriding fields of the embedded scenario.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Integration: `continuous` (the paper's system, RK4 with the law in
    /// every stage) or `sampled` (firmware `step` at the control rate,
    /// torques held, plant in RK4 sub-steps).
    #[arg(long)]
    pub mode: Option<Mode>,
    /// Control rate [Hz] (default 1000).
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
    /// or `--set substeps=8` (TOML values; repeatable).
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

/// A controller name.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum ControllerName {
    /// The classical law (5)–(6).
    Classical,
    /// Local energy tanks (Sect. III).
    Local,
    /// One global energy tank (Sect. IV).
    Global,
}

impl From<ControllerName> for Kind {
    fn from(c: ControllerName) -> Self {
        match c {
            ControllerName::Classical => Kind::Classical,
            ControllerName::Local => Kind::LocalTanks,
            ControllerName::Global => Kind::GlobalTank,
        }
    }
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run all three controllers on a scenario and compare them
    /// (CSV per controller, summary.json, plots).
    Compare {
        /// Scenario: `planar` or `justin`.
        scenario: String,
        /// Output directory (default `out/<scenario>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Scenario overrides.
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Run one controller on a scenario.
    Run {
        /// Scenario: `planar` or `justin`.
        scenario: String,
        /// The controller.
        #[arg(long, value_enum)]
        controller: ControllerName,
        /// Output directory (default `out/<scenario>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Scenario overrides.
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Print M(q), C(q, q̇), g(q) and the scenario levels' task coordinates
    /// and Jacobians as JSON.
    Dynamics {
        /// The model.
        #[arg(value_enum)]
        model: ModelName,
        /// Joint positions, comma separated (default: the scenario's q0).
        #[arg(long, value_name = "V,V,…", allow_hyphen_values = true)]
        q: Option<String>,
        /// Joint velocities, comma separated (default: zero).
        #[arg(long, value_name = "V,V,…", allow_hyphen_values = true)]
        qd: Option<String>,
    },
    /// Write the model as URDF to stdout.
    Urdf {
        /// The model.
        #[arg(value_enum)]
        model: ModelName,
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
            out,
            overrides,
        }) => compare(&scenario, out, &overrides),
        Some(Command::Run {
            scenario,
            controller,
            out,
            overrides,
        }) => run_one(&scenario, controller.into(), out, &overrides),
        Some(Command::Dynamics { model, q, qd }) => dynamics(model, q.as_deref(), qd.as_deref()),
        Some(Command::Urdf { model }) => urdf(model),
    }
}

fn load(name: &str, o: &Overrides) -> Result<Scenario> {
    let mut sc = Scenario::load(name, o.config.as_deref(), &o.set)?;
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
    Ok(sc)
}

fn current_tanks(sc: &Scenario) -> (Vec<Tank>, Tank) {
    if let Some(p) = &sc.planar {
        (p.tanks.to_vec(), p.global_tank)
    } else if let Some(j) = &sc.justin {
        (j.tanks.to_vec(), j.global_tank)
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

fn out_dir(out: Option<PathBuf>, sc: &Scenario) -> Result<PathBuf> {
    let dir = out.unwrap_or_else(|| Path::new("out").join(&sc.scenario));
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create output directory `{}`", dir.display()))?;
    Ok(dir)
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

fn report(runs: &[Run]) {
    for r in runs {
        let f = output::figures(r);
        println!(
            "{:>9}: energy generated {:.3e} J; level rises {}; final task errors {}",
            kind_name(r.kind),
            f.energy_generated,
            fmt_list(&f.level_energy_generated),
            fmt_list(&f.final_task_error)
        );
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

/// `compare`: all three controllers.
pub fn compare(name: &str, out: Option<PathBuf>, o: &Overrides) -> Result<()> {
    let start = Instant::now();
    let mut sc = load(name, o)?;
    let dir = out_dir(out, &sc)?;
    header(&sc);
    let classical = run::run(&sc, Kind::Classical, progress())?;
    let (local, global) = run::derive_tanks(&classical);
    let derived = tanks_json(&local, &global);
    if sc.derive_tanks {
        run::apply_tanks(&mut sc, &local, global)?;
    }
    let mut runs = vec![classical];
    for kind in &KINDS[1..] {
        runs.push(run::run(&sc, *kind, progress())?);
    }
    finish(&sc, &runs, &dir, Some(derived), o.no_plots)?;
    eprintln!("phic-sim: done in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}

fn finish(
    sc: &Scenario,
    runs: &[Run],
    dir: &Path,
    derived: Option<Value>,
    no_plots: bool,
) -> Result<()> {
    let n = every(sc);
    for r in runs {
        output::write_csv(&dir.join(format!("{}.csv", kind_name(r.kind))), r, n)?;
    }
    let (lt, gt) = current_tanks(sc);
    let summary = output::summary(sc, runs, derived, tanks_json(&lt, &gt));
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write `{}`", path.display()))?;
    report(runs);
    if !no_plots {
        match plot::plots(sc, runs, dir) {
            Ok(files) => {
                for f in files {
                    eprintln!("phic-sim: wrote {f}");
                }
            }
            Err(e) => eprintln!("phic-sim: warning: plots skipped: {e:#}"),
        }
    }
    eprintln!("phic-sim: results in {}", dir.display());
    Ok(())
}

/// `run`: one controller.
pub fn run_one(name: &str, kind: Kind, out: Option<PathBuf>, o: &Overrides) -> Result<()> {
    let mut sc = load(name, o)?;
    let dir = out_dir(out, &sc)?;
    header(&sc);
    let mut derived = None;
    if sc.derive_tanks && kind != Kind::Classical {
        let classical = run::run(&sc, Kind::Classical, progress())?;
        let (local, global) = run::derive_tanks(&classical);
        derived = Some(tanks_json(&local, &global));
        run::apply_tanks(&mut sc, &local, global)?;
    }
    let r = run::run(&sc, kind, progress())?;
    if kind == Kind::Classical {
        let (local, global) = run::derive_tanks(&r);
        derived = Some(tanks_json(&local, &global));
    }
    finish(&sc, &[r], &dir, derived, o.no_plots)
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
