//! Scenario runs: building the controllers, reference steps, derived tanks.

use anyhow::{anyhow, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nalgebra::SVector;
use phic::model::{JUSTIN, PLANAR_ARM};
use phic::paper::{self, JustinController, Kind, PlanarController};

use crate::scenario::{Scenario, Tank};
use crate::sim::{simulate, Hooks, Plant, Sample, SimOptions};

/// The three controllers in output order.
pub const KINDS: [Kind; 3] = [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank];

/// The short name of a controller (`classical`, `local`, `global`).
pub fn kind_name(kind: Kind) -> &'static str {
    match kind {
        Kind::Classical => "classical",
        Kind::LocalTanks => "local",
        Kind::GlobalTank => "global",
    }
}

/// Parses a controller name.
pub fn parse_kind(s: &str) -> Result<Kind> {
    match s {
        "classical" => Ok(Kind::Classical),
        "local" => Ok(Kind::LocalTanks),
        "global" => Ok(Kind::GlobalTank),
        other => Err(anyhow!(
            "unknown controller `{other}` (classical, local, global)"
        )),
    }
}

/// One controller's run.
#[derive(Clone, Debug)]
pub struct Run {
    /// The controller.
    pub kind: Kind,
    /// One sample per control instant.
    pub samples: Vec<Sample>,
    /// Times of reference steps \[s\].
    pub step_times: Vec<f64>,
}

/// Integration options of a scenario.
pub fn options(sc: &Scenario) -> SimOptions {
    SimOptions {
        mode: sc.mode,
        period: sc.period(),
        substeps: sc.substeps,
        duration: sc.duration,
        gravity: sc.gravity,
        pulses: sc.pulses.clone(),
        rtol: sc.rtol,
        atol: sc.atol,
        max_steps: sc.max_steps,
        min_step: sc.min_step,
    }
}

/// The planar plant, controller and start of a scenario.
pub fn planar_setup(
    sc: &Scenario,
    kind: Kind,
) -> Result<(Plant<6, 1>, PlanarController<f64>, SVector<f64, 6>)> {
    let sec = sc
        .planar
        .as_ref()
        .ok_or_else(|| anyhow!("scenario has no [planar] table"))?;
    let plant = Plant::new(&PLANAR_ARM)?;
    let ctl = paper::planar_controller::<f64>(&sec.params(), kind, sc.period())
        .map_err(|e| anyhow!("planar controller: {e}"))?;
    Ok((plant, ctl, SVector::from_column_slice(&sc.q0)))
}

/// The Justin plant, controller and start of a scenario (references at `q0`).
pub fn justin_setup(
    sc: &Scenario,
    kind: Kind,
) -> Result<(Plant<17, 2>, JustinController<f64>, SVector<f64, 17>)> {
    let sec = sc
        .justin
        .as_ref()
        .ok_or_else(|| anyhow!("scenario has no [justin] table"))?;
    let plant = Plant::new(&JUSTIN)?;
    let q0 = SVector::from_column_slice(&sc.q0);
    let ctl = paper::justin_controller::<f64>(&sec.params(), kind, &plant.model, &q0, sc.period())
        .map_err(|e| anyhow!("justin controller: {e}"))?;
    Ok((plant, ctl, q0))
}

/// The Justin reference-step event function: at each step time, sets the
/// level 1 and 2 references to the step's offsets from the initial posture.
pub fn justin_events(
    sc: &Scenario,
    plant: &Plant<17, 2>,
    q0: &SVector<f64, 17>,
) -> Result<impl FnMut(f64, &mut JustinController<f64>) -> Result<bool>> {
    let hands0 = paper::hand_poses(&plant.model, q0).map_err(|e| anyhow!("{e}"))?;
    let mut steps = sc.steps.clone();
    steps.sort_by(|a, b| a.time.total_cmp(&b.time));
    let q0 = *q0;
    let h = sc.period();
    let mut next = 0;
    Ok(
        move |t: f64, ctl: &mut JustinController<f64>| -> Result<bool> {
            let mut changed = false;
            while next < steps.len() && steps[next].time <= t + 0.5 * h {
                let s = steps[next];
                let mut x1 = hands0;
                for i in 0..3 {
                    x1[i] += s.left_hand[i];
                    x1[6 + i] += s.right_hand[i];
                }
                let x2 = SVector::<f64, 3>::from_fn(|i, _| q0[i] + s.torso[i]);
                let levels = ctl.levels_mut();
                levels
                    .0
                    .set_reference(x1)
                    .map_err(|e| anyhow!("step: {e}"))?;
                levels
                    .1
                    .set_reference(x2)
                    .map_err(|e| anyhow!("step: {e}"))?;
                next += 1;
                changed = true;
            }
            Ok(changed)
        },
    )
}

fn bar(steps: u64, label: String, show: bool) -> Option<ProgressBar> {
    if !show {
        return None;
    }
    // Hidden at first: shown once the run has taken a second (see `run`).
    let pb = ProgressBar::with_draw_target(Some(steps), ProgressDrawTarget::hidden());
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>28} [{bar:40}] {percent:>3}% ({elapsed})")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(label);
    Some(pb)
}

/// Runs one controller on a scenario (progress bar on stderr when `progress`).
pub fn run(sc: &Scenario, kind: Kind, progress: bool) -> Result<Run> {
    let opts = options(sc);
    let steps = (sc.duration / sc.period()).round() as u64 + 1;
    let pb = bar(
        steps,
        format!("{} {}", sc.scenario, kind_name(kind)),
        progress,
    );
    let started = std::time::Instant::now();
    let shown = std::cell::Cell::new(false);
    let tick = |k: u64| {
        if let Some(pb) = pb.as_ref() {
            if k % 100 == 0 || k == steps {
                if !shown.get() && started.elapsed().as_secs_f64() > 1.0 {
                    pb.set_draw_target(ProgressDrawTarget::stderr());
                    shown.set(true);
                }
                pb.set_position(k);
            }
        }
    };
    let tick_ref: &dyn Fn(u64) = &tick;
    let mut step_times = Vec::new();
    let samples = match sc.scenario.as_str() {
        "planar" => {
            let (plant, mut ctl, q0) = planar_setup(sc, kind)?;
            let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
            simulate(
                &plant,
                &mut ctl,
                q0,
                &opts,
                Hooks {
                    events: &mut none,
                    observer: None,
                    progress: Some(tick_ref),
                    sink: None,
                },
            )?
        }
        "justin" => {
            let (plant, mut ctl, q0) = justin_setup(sc, kind)?;
            let mut ev = justin_events(sc, &plant, &q0)?;
            let mut events = |t: f64, c: &mut JustinController<f64>| -> Result<bool> {
                let changed = ev(t, c)?;
                if changed {
                    step_times.push(t);
                }
                Ok(changed)
            };
            simulate(
                &plant,
                &mut ctl,
                q0,
                &opts,
                Hooks {
                    events: &mut events,
                    observer: None,
                    progress: Some(tick_ref),
                    sink: None,
                },
            )?
        }
        other => return Err(anyhow!("unknown scenario `{other}`")),
    };
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    Ok(Run {
        kind,
        samples,
        step_times,
    })
}

/// Tanks derived from a classical run (SPEC §7): per level `i ≥ 2`,
/// `E^init = E^max = 25 %` of `max_t (T_i + V_i)`, `E^min = 10 %` of `E^init`;
/// the global tank holds the sums. Returns (local tanks of levels 2..r, global).
pub fn derive_tanks(classical: &Run) -> (Vec<Tank>, Tank) {
    let r = classical.samples.first().map_or(0, |s| s.levels.len());
    let mut local = Vec::new();
    for i in 1..r {
        let peak = classical
            .samples
            .iter()
            .map(|s| s.levels[i].kinetic + s.levels[i].potential)
            .fold(0.0, f64::max);
        let init = 0.25 * peak;
        local.push(Tank {
            init,
            min: 0.1 * init,
            max: init,
        });
    }
    let sum = |f: fn(&Tank) -> f64| local.iter().map(f).sum::<f64>();
    let global = Tank {
        init: sum(|t| t.init),
        min: sum(|t| t.min),
        max: sum(|t| t.max),
    };
    (local, global)
}

/// Writes derived tanks into the scenario.
pub fn apply_tanks(sc: &mut Scenario, local: &[Tank], global: Tank) -> Result<()> {
    if let Some(p) = sc.planar.as_mut() {
        for (dst, src) in p.tanks.iter_mut().zip(local) {
            *dst = *src;
        }
        p.global_tank = global;
    } else if let Some(j) = sc.justin.as_mut() {
        for (dst, src) in j.tanks.iter_mut().zip(local) {
            *dst = *src;
        }
        j.global_tank = global;
    } else {
        return Err(anyhow!("scenario has no parameter table"));
    }
    Ok(())
}
