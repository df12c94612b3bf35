//! Scenario runs: building the controllers, reference steps, derived tanks.

use anyhow::{anyhow, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nalgebra::SVector;
use phic::controller::ControlLevels;
use phic::model::TreeDesc;
use phic::model::{JUSTIN, PLANAR_ARM};
use phic::paper::{self, JustinController, Kind, PandaController, PlanarController};

use crate::scenario::{Scenario, Tank};
use crate::sim::{simulate, Ctl, Hooks, Plant, Sample, SimOptions, Tree};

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
        external_torque: sc.external_torque(),
        rtol: sc.rtol,
        atol: sc.atol,
        max_steps: sc.max_steps,
        min_step: sc.min_step,
    }
}

/// The scenario's actuator limits for `N` joints (none if not given).
pub fn torque_limits<const N: usize>(
    sc: &Scenario,
) -> Result<Option<phic::controller::TorqueLimits<f64, N>>> {
    if sc.torque_limits.is_empty() {
        return Ok(None);
    }
    let vec = |v: &[f64]| -> Result<SVector<f64, N>> {
        if v.len() != N {
            return Err(anyhow!("{} limits for {N} joints", v.len()));
        }
        Ok(SVector::from_column_slice(v))
    };
    let slew = if sc.slew_limits.is_empty() {
        None
    } else {
        Some(vec(&sc.slew_limits)?)
    };
    phic::controller::TorqueLimits::new(vec(&sc.torque_limits)?, slew)
        .map(|l| Some(l.with_gravity_excluded(sc.limits_exclude_gravity)))
        .map_err(|e| anyhow!("torque limits: {e}"))
}

/// The scenario's joint-limit barrier for `N` joints (none if not given).
pub fn joint_limits<const N: usize>(
    sc: &Scenario,
) -> Result<Option<phic::barrier::JointLimitBarrier<f64, N>>> {
    let Some(jl) = &sc.joint_limits else {
        return Ok(None);
    };
    if jl.lower.len() != N || jl.upper.len() != N {
        return Err(anyhow!("joint_limits: bounds for {N} joints expected"));
    }
    phic::barrier::JointLimitBarrier::uniform(
        &SVector::from_column_slice(&jl.lower),
        &SVector::from_column_slice(&jl.upper),
        jl.zone,
        jl.stiffness,
        jl.damping,
    )
    .map(Some)
    .map_err(|e| anyhow!("joint_limits: {e}"))
}

/// The scenario-wide settings of the real loop, the same for every scenario
/// (built-in or the user's robot): the tank booking (`accounting`), the
/// torque and slew limits and the joint-limit barrier.
pub fn apply_loop_settings<Mdl, L, const N: usize>(
    ctl: &mut phic::controller::Controller<f64, Mdl, L, N>,
    sc: &Scenario,
) -> Result<()>
where
    Mdl: phic::model::RobotModel<f64, N> + ?Sized,
    L: phic::controller::ControlLevels<f64, Mdl, N>,
{
    ctl.set_accounting(sc.accounting.into());
    ctl.set_torque_limits(torque_limits(sc)?);
    ctl.set_joint_limits(joint_limits(sc)?);
    Ok(())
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
    let mut ctl = paper::planar_controller::<f64>(&sec.params(), kind, sc.period())
        .map_err(|e| anyhow!("planar controller: {e}"))?;
    apply_loop_settings(&mut ctl, sc)?;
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
    let mut ctl =
        paper::justin_controller::<f64>(&sec.params(), kind, &plant.model, &q0, sc.period())
            .map_err(|e| anyhow!("justin controller: {e}"))?;
    apply_loop_settings(&mut ctl, sc)?;
    Ok((plant, ctl, q0))
}

/// The Franka Panda's description (`phic_urdf::panda::load`, parsed once).
pub fn panda_desc() -> Result<&'static TreeDesc<7, 2>> {
    static DESC: std::sync::OnceLock<Result<TreeDesc<7, 2>, String>> = std::sync::OnceLock::new();
    DESC.get_or_init(|| {
        phic_urdf::panda::load()
            .map(|r| r.desc)
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| anyhow!("panda URDF: {e}"))
}

/// The Panda's elbow joint (`panda_joint4`), level 2 of the panda scenario.
pub const PANDA_ELBOW: usize = 3;

/// The Panda controller type of the panda scenario.
pub type PandaCtl = PandaController<f64, 2>;

/// The Panda plant, controller and start of a scenario (references at `q0`).
pub fn panda_setup(sc: &Scenario, kind: Kind) -> Result<(Plant<7, 2>, PandaCtl, SVector<f64, 7>)> {
    let sec = sc
        .panda
        .as_ref()
        .ok_or_else(|| anyhow!("scenario has no [panda] table"))?;
    let plant = Plant::new(panda_desc()?)?;
    let q0 = SVector::from_column_slice(&sc.q0);
    let mut ctl = paper::panda_controller::<f64, 2>(
        &sec.params(),
        kind,
        &plant.model,
        phic_urdf::panda::HAND,
        PANDA_ELBOW,
        &q0,
        sc.period(),
    )
    .map_err(|e| anyhow!("panda controller: {e}"))?;
    apply_loop_settings(&mut ctl, sc)?;
    Ok((plant, ctl, q0))
}

/// The Panda reference-step event function: at each step time, sets the
/// hand position (level 1) and elbow (level 2) references to the step's
/// offsets from the initial posture.
pub fn panda_events(
    sc: &Scenario,
    plant: &Plant<7, 2>,
    q0: &SVector<f64, 7>,
) -> Result<impl FnMut(f64, &mut PandaCtl) -> Result<bool>> {
    let hand0 = paper::hand_position(&plant.model, phic_urdf::panda::HAND, q0)
        .map_err(|e| anyhow!("{e}"))?;
    let mut steps = sc.steps.clone();
    steps.sort_by(|a, b| a.time.total_cmp(&b.time));
    let elbow0 = q0[PANDA_ELBOW];
    let h = sc.period();
    let mut next = 0;
    Ok(move |t: f64, ctl: &mut PandaCtl| -> Result<bool> {
        let mut changed = false;
        while next < steps.len() && steps[next].time <= t + 0.5 * h {
            let s = steps[next];
            let x1 = hand0 + SVector::<f64, 3>::from(s.hand);
            let x2 = SVector::<f64, 1>::new(elbow0 + s.elbow);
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
    })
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
    if let Ok(style) = ProgressStyle::with_template(
        "{msg:>20} [{bar:40}] {percent:>3}% ({elapsed} elapsed, {eta} left)",
    ) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(label);
    Some(pb)
}

/// Runs one controller on a scenario (progress bar on stderr when `progress`),
/// keeping every sample.
pub fn run(sc: &Scenario, kind: Kind, progress: bool) -> Result<Run> {
    let mut samples = Vec::new();
    let step_times = run_streaming(sc, kind, progress, &mut |x: &Sample| {
        samples.push(x.clone());
        Ok(())
    })?;
    Ok(Run {
        kind,
        samples,
        step_times,
    })
}

/// What a failed run had reached: for the error message.
#[derive(Clone, Debug, Default)]
struct Watch {
    samples: u64,
    t: f64,
    kinetic: f64,
    start_storage: f64,
    tau: f64,
    finite: bool,
}

impl Watch {
    fn see(&mut self, x: &Sample) {
        if self.samples == 0 {
            self.start_storage = x.storage;
        }
        self.samples += 1;
        self.t = x.t;
        self.kinetic = x.kinetic;
        self.tau = x.tau.iter().fold(0.0, |m, v| m.max(v.abs()));
        self.finite =
            x.q.iter().chain(&x.qd).chain(&x.tau).all(|v| v.is_finite()) && x.storage.is_finite();
    }

    /// The state blew up: non-finite, a kinetic energy far beyond the energy
    /// the run started with (1000×, at least 1 kJ), or torques no robot has.
    fn blew_up(&self) -> bool {
        !self.finite
            || self.kinetic > 1e3 * self.start_storage.abs().max(1.0)
            || self.tau > MAX_TORQUE
    }
}

/// Torques beyond this \[N·m\] mean the run has left physics.
const MAX_TORQUE: f64 = 1e6;

/// A run that started and ended before its duration: it diverged, stopped
/// at a singular level, or its integration failed. [`run_streaming`] returns
/// it as the error; `compare` keeps it as that controller's result.
#[derive(Debug)]
pub struct EndedEarly {
    /// Time of the last sample the run produced \[s\].
    pub t: f64,
    /// Times of the reference steps before the end \[s\].
    pub step_times: Vec<f64>,
    /// What happened, when, and what to try.
    pub reason: String,
}

impl std::fmt::Display for EndedEarly {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

impl std::error::Error for EndedEarly {}

/// Why a run failed, for a robot-control engineer: which controller, when,
/// and what to try. A run that produced samples ends as [`EndedEarly`].
fn explain(
    sc: &Scenario,
    kind: Kind,
    w: &Watch,
    e: anyhow::Error,
    step_times: Vec<f64>,
) -> anyhow::Error {
    let who = format!("{} {}", sc.scenario, kind.name());
    if w.samples == 0 {
        return e.context(format!("{who}: the simulation could not start"));
    }
    let ended = |reason: String| {
        anyhow::Error::new(EndedEarly {
            t: w.t,
            step_times,
            reason,
        })
    };
    let h = sc.period();
    let when = format!(
        "in control step {} (between t = {:.6} s and t = {:.6} s)",
        w.samples,
        w.t,
        w.t + h
    );
    let advice = format!(
        "Try a higher control rate (--rate, now {} Hz: the period must resolve the \
         fastest closed-loop mode, sqrt(stiffness / inertia)), smaller stiffness or \
         damping gains, or less distant goals",
        sc.rate
    );
    // A valid model has a positive definite M(q) for every finite q: when the
    // integration produced a q where it fails, or a non-finite one, the state ran away.
    let text = format!("{e:#}");
    // A level at (or stalled near) a singularity is not a divergence: the
    // integrator stops it on purpose and says which level and why.
    if text.contains("singular") {
        return ended(format!("{who}: the simulation stopped {when}: {text}"));
    }
    let numeric = text.contains("positive definite") || text.contains("finite");
    if w.blew_up() || numeric {
        let state = if w.finite {
            format!(
                "at t = {:.6} s the largest torque was {:.3e} N·m, the kinetic energy \
                 {:.3e} J (storage at the start {:.3e} J)",
                w.t, w.tau, w.kinetic, w.start_storage
            )
        } else {
            format!("at t = {:.6} s the state was no longer finite", w.t)
        };
        ended(format!("{who}: the simulation diverged {when}: {state}. {advice} (the integration then stopped with: {text})"))
    } else if text.contains("E_min: with the paper's switching clutch") {
        // A stall along a sliding clutch already names its remedies.
        ended(format!("{who}: the simulation failed {when}: {text}"))
    } else {
        ended(format!("{who}: the simulation failed {when}: {text}. If the motion was becoming violent: {advice}"))
    }
}

/// One closed-loop run: `events` may change references at each control
/// instant (the times of the changes are appended to `step_times`), every
/// sample goes to `sink`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn drive<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    events: &mut dyn FnMut(f64, &mut Ctl<L, N, F>) -> Result<bool>,
    step_times: &mut Vec<f64>,
    progress: &dyn Fn(u64),
    sink: &mut dyn FnMut(&Sample) -> Result<()>,
) -> Result<Vec<Sample>>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    let mut recorded = |t: f64, c: &mut Ctl<L, N, F>| -> Result<bool> {
        let changed = events(t, c)?;
        if changed {
            step_times.push(t);
        }
        Ok(changed)
    };
    simulate(
        plant,
        ctl,
        q0,
        opts,
        Hooks {
            events: &mut recorded,
            observer: None,
            progress: Some(progress),
            sink: Some(sink),
        },
    )
}

/// Runs one controller on a scenario, handing every sample to `sink` as it is
/// produced (memory independent of the duration); returns the times of the
/// reference steps. A failure names the controller and the time; a diverging
/// simulation is reported as such, as an [`EndedEarly`] error.
pub fn run_streaming(
    sc: &Scenario,
    kind: Kind,
    progress: bool,
    sink: &mut dyn FnMut(&Sample) -> Result<()>,
) -> Result<Vec<f64>> {
    let opts = options(sc);
    let steps = (sc.duration / sc.period()).round() as u64 + 1;
    let pb = bar(steps, format!("{} {}", sc.scenario, kind.name()), progress);
    let started = std::time::Instant::now();
    let shown = std::cell::Cell::new(false);
    let tick = |k: u64| {
        if let Some(pb) = pb.as_ref() {
            if k % 100 == 0 || k + 1 >= steps {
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
    let mut watch = Watch::default();
    let mut sink_failed = false;
    let mut forward = |x: &Sample| -> Result<()> {
        watch.see(x);
        sink(x).inspect_err(|_| sink_failed = true)
    };
    let result = match sc.scenario.as_str() {
        "planar" => (|| {
            let (plant, mut ctl, q0) = planar_setup(sc, kind)?;
            let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
            drive(
                &plant,
                &mut ctl,
                q0,
                &opts,
                &mut none,
                &mut step_times,
                tick_ref,
                &mut forward,
            )
        })(),
        "justin" => (|| {
            let (plant, mut ctl, q0) = justin_setup(sc, kind)?;
            let mut ev = justin_events(sc, &plant, &q0)?;
            drive(
                &plant,
                &mut ctl,
                q0,
                &opts,
                &mut ev,
                &mut step_times,
                tick_ref,
                &mut forward,
            )
        })(),
        "panda" => (|| {
            let (plant, mut ctl, q0) = panda_setup(sc, kind)?;
            let mut ev = panda_events(sc, &plant, &q0)?;
            drive(
                &plant,
                &mut ctl,
                q0,
                &opts,
                &mut ev,
                &mut step_times,
                tick_ref,
                &mut forward,
            )
        })(),
        "robot" => crate::robot::run(sc, kind, &opts, &mut step_times, tick_ref, &mut forward),
        other => Err(anyhow!("unknown scenario `{other}`")),
    };
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    match result {
        Ok(_) => Ok(step_times),
        Err(e) if sink_failed => Err(e),
        Err(e) => Err(explain(sc, kind, &watch, e, step_times)),
    }
}

/// Tanks derived from a classical run (docs/experiments.md §1, "Deriving the tanks"): per level `i ≥ 2`,
/// `E^init = E^max = 25 %` of `max_t (T_i + V_i)`, `E^min = 10 %` of `E^init`;
/// the global tank holds the sums. Returns (local tanks of levels 2..r, global).
pub fn derive_tanks(classical: &Run) -> (Vec<Tank>, Tank) {
    derive_tanks_from(&crate::output::figures(classical).max_level_energy)
}

/// [`derive_tanks`] from the classical run's `max_t (T_i + V_i)` per level
/// ([`crate::output::Figures::max_level_energy`]).
pub fn derive_tanks_from(max_level_energy: &[f64]) -> (Vec<Tank>, Tank) {
    let mut local = Vec::new();
    for &peak in max_level_energy.iter().skip(1) {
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
    } else if let Some(p) = sc.panda.as_mut() {
        for (dst, src) in p.tanks.iter_mut().zip(local) {
            *dst = *src;
        }
        p.global_tank = global;
    } else if let Some(r) = sc.robot.as_mut() {
        for (dst, src) in r.tanks.iter_mut().zip(local) {
            *dst = *src;
        }
        r.global_tank = global;
    } else {
        return Err(anyhow!("scenario has no parameter table"));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn a_sink_receives_every_sample_and_simulate_keeps_none() {
        // Property: with a sink, `simulate` hands over every sample (in both
        // modes) and returns an empty Vec, so memory does not grow with the
        // duration; the streamed samples equal the recorded ones.
        for mode in ["continuous", "sampled"] {
            let sets = ["duration=0.05".to_string(), format!("mode=\"{mode}\"")];
            let sc = Scenario::load("planar", None, &sets).expect("scenario");
            let (plant, mut ctl, q0) = planar_setup(&sc, Kind::LocalTanks).expect("setup");
            let mut got = Vec::new();
            let mut sink = |x: &Sample| -> Result<()> {
                got.push(x.clone());
                Ok(())
            };
            let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
            let kept = simulate(
                &plant,
                &mut ctl,
                q0,
                &options(&sc),
                Hooks {
                    events: &mut none,
                    observer: None,
                    progress: None,
                    sink: Some(&mut sink),
                },
            )
            .expect("simulate");
            assert!(
                kept.is_empty(),
                "{mode}: simulate kept {} samples",
                kept.len()
            );
            assert_eq!(got.len(), 51, "{mode}");
            assert_eq!(got[50].qd.len(), 6);
            assert!(got[50].tau.iter().any(|v| *v != 0.0));
            let recorded = run(&sc, Kind::LocalTanks, false).expect("run");
            assert_eq!(recorded.samples, got, "{mode}");
        }
    }

    #[test]
    fn a_diverging_run_says_so_with_time_and_advice() {
        // Property: a run that blows up is reported as diverged, with the
        // controller, the time and what to try — not as a bare core error.
        let sets = [
            "rate=10".to_string(),
            "planar.stiffness=[1e12,10,40,50,100]".to_string(),
            "planar.tcp_goal=[10,10]".to_string(),
        ];
        let sc = Scenario::load("planar", None, &sets).expect("scenario");
        let e = run(&sc, Kind::LocalTanks, false).expect_err("diverges");
        let msg = format!("{e:#}");
        assert!(
            msg.contains(
                "planar local: the simulation diverged in control step 1 \
                 (between t = 0.000000 s and t = 0.100000 s)"
            ),
            "{msg}"
        );
        assert!(msg.contains("--rate, now 10 Hz"), "{msg}");
    }
}
