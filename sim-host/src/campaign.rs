//! The passivity campaign: the paper's guarantee checked on random valid
//! inputs, not only on its own parameter sets.
//!
//! A case is drawn from a seed: the model (the planar arm of Table I, the
//! Justin-like body of Sect. V-B, or the Franka Panda of `phic-urdf`), the controller (classical, local tanks,
//! global tank), gains, damping (ratios), drift gains, tank limits, the
//! clutch ramp, the start, the references (Justin, Panda: random step commands)
//! and an optional external joint-torque pulse. It runs in continuous mode
//! (the paper's system, integrated with error control) or, with
//! [`Mode::Sampled`], as firmware runs it (`step` once per period, torques
//! held), and is judged by what the paper promises:
//!
//! - **global**: the total storage `S = Σ (T_i + V_i + E_i) + E_g`, net
//!   of what the tanks owe (`Σ_i D_i + D_g`: what a sampled booking or a
//!   fade switch could not pay, owed until the damping pays it back,
//!   docs/tanks.md §9), never rises by more than the energy the pulse
//!   injected, `S(t) − S(s) ≤ W_ext(s, t) + tol` for all `s ≤ t`
//!   (restarting at reference steps, whose potential jumps are the user's
//!   command); sampled, the firmware booking is told the pulse's torque
//!   (`Controller::step_with_external`), so a pulse that brakes the robot
//!   no longer masks a hold error (docs/tanks.md §9, "External work");
//! - **local tanks**: the same for the total, and no level's storage
//!   net of its debt, `S_i − D_i = T_i + V_i + E_i − D_i`, rises: in
//!   continuous time outside the pulse (the pulse's work reaches the levels
//!   through ports this check cannot split), sampled across it, net of the
//!   pulse's work on the level as the booking splits it (`W_ext,i`); `D_i`
//!   is the kinetic energy a fade switch handed the level that neither its
//!   tank nor its spring could pay, owed until its damping pays it back,
//!   docs/singularities.md §3;
//! - **classical**: nothing is promised; the campaign records how much
//!   energy it generated (the law is not passive: some cases must show it);
//! - always: no panic, no non-finite value, and a run that stops does so
//!   with an error that says why (for example a level that reaches an
//!   algorithmic singularity), which the campaign counts apart.
//!
//! `tol` is [`tolerance`], an energy in J, for the integrator
//! tolerances the campaign runs with ([`RTOL`], [`ATOL`]; the energies the
//! tank controllers appear to generate at these settings are about 1e-9 J,
//! and shrink with the tolerances).
//!
//! A case whose rise exceeds `tol` is run again with the integration
//! refined (100× tighter tolerances; in sampled mode 4× as many plant
//! sub-steps) and judged on that run ([`judge`]): integration error shrinks
//! with the refinement, generated energy does not.
//!
//! A run that stops (a level reaching an algorithmic singularity, a closed
//! loop too stiff to integrate) is judged up to its stop, and counted apart
//! by its reason.
//!
//! Invalid parameter sets are drawn too ([`invalid_case`], [`invalid_justin_case`],
//! [`invalid_panda_case`]): each must be
//! refused at construction with the typed error that names its level (or
//! the global tank) and field.

use anyhow::{anyhow, Result};
use phic::error::{Field, Site};
use phic::paper::{self, JustinParams, Kind, PandaParams, PlanarParams};

use crate::output::max_rise;
use crate::run;
use crate::scenario::{Mode, Pulse, Scenario, Step, Tank};
use crate::sim::Sample;

/// Energy a tank controller may appear to generate through integration
/// error alone at [`RTOL`], [`ATOL`] (see the module docs): `1e-7 J` plus
/// `1e-8` of the largest storage of the run (the integrator's error is
/// relative to the state's size; the Justin-like runs store tens of J).
pub fn tolerance(largest_storage: f64) -> f64 {
    1e-7 + 1e-8 * largest_storage.abs()
}

/// Relative tolerance of the integrator in the campaign.
pub const RTOL: f64 = 1e-9;

/// Absolute tolerance of the integrator in the campaign.
pub const ATOL: f64 = 1e-11;

/// The models a case can use.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Model {
    /// The planar 6-DOF arm, five levels (Table I).
    Planar,
    /// The Justin-like 17-DOF body, three levels (Sect. V-B).
    Justin,
    /// The Franka Panda (`phic-urdf`), three levels
    /// ([`phic::paper::panda_controller`]).
    Panda,
}

/// One drawn case.
#[derive(Clone, Debug)]
pub struct Case {
    /// The seed it was drawn from.
    pub seed: u64,
    /// The model.
    pub model: Model,
    /// The controller.
    pub kind: Kind,
    /// The scenario (valid by construction).
    pub scenario: Scenario,
}

/// How a case ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// Ran to its end.
    Completed,
    /// Stopped at or near an algorithmic singularity (the message says
    /// which level and when); judged up to the stop.
    Singular(String),
    /// Stopped for another reason (too stiff for the integrator, diverged);
    /// judged up to the stop.
    Stopped(String),
}

/// What a case showed.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The case's seed, model and controller.
    pub seed: u64,
    /// The model.
    pub model: Model,
    /// The controller.
    pub kind: Kind,
    /// How it ended.
    pub status: Status,
    /// Largest rise of `S − Σ D − W_ext` \[J\] (restarting at reference steps).
    pub total_rise: f64,
    /// Per level, the largest rise of `S_i − D_i` (storage net of the
    /// level's debt) \[J\]: continuous, outside the pulse; sampled, also
    /// net of the pulse's work on the level (`Σ W_ext,i`).
    pub level_rises: Vec<f64>,
    /// Per level, the largest debt `D_i` of the run \[J\].
    pub debts: Vec<f64>,
    /// The largest debt `D_g` of the global tank over the run \[J\]
    /// (sampled mode only; continuous time creates none).
    pub global_debt: f64,
    /// What the tanks still owed at the end of the run, `Σ_i D_i + D_g`
    /// \[J\] (energy generated that their damping has not paid back yet).
    pub owed_at_end: f64,
    /// Work of the external pulse \[J\] (0 without one).
    pub external_work: f64,
    /// A non-finite storage was recorded.
    pub non_finite: bool,
    /// Largest total storage of the run \[J\] (scales [`tolerance`]).
    pub largest_storage: f64,
    /// The figures are those of a rerun with the integration refined
    /// ([`judge`]: 100× tighter tolerances, 4× the plant sub-steps in
    /// sampled mode): at first the rise exceeded [`tolerance`].
    pub refined: bool,
    /// Smallest relative conditioning `c_i` seen on any level above the
    /// last ([`phic::hierarchy::Level::relative_conditioning`]); below
    /// [`phic::hierarchy::NEAR_SINGULAR`] the run passed near an
    /// algorithmic singularity.
    pub min_conditioning: f64,
    /// A level faded out at some point (docs/singularities.md).
    pub faded: bool,
    /// Level 1 faded out at some point (`CampaignOptions::fade_first`).
    pub faded_first: bool,
    /// Per level, the kinetic energy handed to it by fade switches that its
    /// local tank could not pay, at the end of the run \[J\]
    /// ([`phic::controller::LevelDiagnostics::unpaid_transfer`]).
    pub unpaid: Vec<f64>,
}

impl Outcome {
    /// The paper's promise for this controller is broken (beyond
    /// [`tolerance`]), or a value was not finite. The classical law
    /// promises nothing.
    pub fn violates(&self) -> bool {
        if self.non_finite {
            return true;
        }
        let tol = tolerance(self.largest_storage);
        match self.kind {
            Kind::Classical => false,
            Kind::GlobalTank => self.total_rise > tol,
            // What a fade switch handed a level unpaid, it owes: the level's
            // storage net of its debt does not rise.
            Kind::LocalTanks => self.total_rise > tol || self.level_rises.iter().any(|r| *r > tol),
        }
    }
}

/// The campaigns' generator: the one the tests draw with, so a seed names
/// the same draws everywhere.
pub use phic::testing::Rng;

/// A random tank: `E^max` in `[lo, hi)` J, `E^min` 2–30 % of it, `E^init`
/// between them.
fn tank(rng: &mut Rng, lo: f64, hi: f64) -> Tank {
    let max = rng.uniform(lo, hi);
    let min = max * rng.uniform(0.02, 0.3);
    Tank {
        init: rng.uniform(min, max),
        min,
        max,
    }
}

/// The global tank holding the sums of the local ones (as the presets do).
fn sum(tanks: &[Tank]) -> Tank {
    Tank {
        init: tanks.iter().map(|t| t.init).sum(),
        min: tanks.iter().map(|t| t.min).sum(),
        max: tanks.iter().map(|t| t.max).sum(),
    }
}

/// A clutch ramp valid for every tank (half the cases: the paper's switch).
fn ramp(rng: &mut Rng, tanks: &[Tank]) -> f64 {
    if rng.chance(0.5) {
        return 0.0;
    }
    let width = tanks
        .iter()
        .map(|t| t.max - t.min)
        .fold(f64::INFINITY, f64::min);
    rng.uniform(0.0, 1.0) * width
}

/// An optional external pulse on a random joint (one case in three), on the
/// control grid.
fn pulse(rng: &mut Rng, joints: usize, rate: f64, duration: f64, size: f64) -> Vec<Pulse> {
    if !rng.chance(1.0 / 3.0) {
        return vec![];
    }
    let grid = |t: f64| (t * rate).round() / rate;
    let start = grid(rng.uniform(0.2, 0.5) * duration);
    let length = grid(rng.uniform(0.02, 0.1) * duration).max(1.0 / rate);
    let magnitude = rng.uniform(0.1, 1.0) * size;
    vec![Pulse {
        joint: rng.index(joints),
        start,
        length,
        torque: if rng.chance(0.5) {
            magnitude
        } else {
            -magnitude
        },
    }]
}

fn kind_of(rng: &mut Rng) -> Kind {
    [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank][rng.index(3)]
}

/// The common start of a drawn case: scenario `name` for `duration` s,
/// starting within ±0.1 of `q0` (rad or m per joint).
fn draw_start(rng: &mut Rng, name: &str, duration: f64, q0: &[f64]) -> Result<Scenario> {
    let mut sc = Scenario::load(name, None, &[])?;
    sc.duration = duration;
    sc.record_every = sc.record_every.min(duration);
    sc.q0 = q0.iter().map(|q| q + rng.sym(0.1)).collect();
    Ok(sc)
}

/// The common end of a drawn case: an optional pulse (up to `size` N·m or
/// N), the campaign's tolerances, the controller; validated.
fn draw_finish(mut rng: Rng, mut sc: Scenario, seed: u64, model: Model, size: f64) -> Result<Case> {
    let joints = sc.q0.len();
    sc.pulses = pulse(&mut rng, joints, sc.rate, sc.duration, size);
    sc.rtol = RTOL;
    sc.atol = ATOL;
    let kind = kind_of(&mut rng);
    sc.validate()?;
    Ok(Case {
        seed,
        model,
        kind,
        scenario: sc,
    })
}

/// The time of step `k` (of one or two), spread over the run, on the control grid.
fn step_time(rng: &mut Rng, k: usize, duration: f64, rate: f64) -> f64 {
    let time = (0.15 + 0.4 * k as f64 + rng.uniform(0.0, 0.2)) * duration;
    (time * rate).round() / rate
}

/// Draws a valid planar case (Table I's ranges widened as a user would).
pub fn planar_case(seed: u64, duration: f64) -> Result<Case> {
    let mut rng = Rng::new(seed);
    let mut sc = draw_start(&mut rng, "planar", duration, &phic::model::planar::Q0)?;
    let p = sc
        .planar
        .as_mut()
        .ok_or_else(|| anyhow!("planar scenario without [planar]"))?;
    p.tcp_goal = [1.6 + rng.sym(0.15), 1.8 + rng.sym(0.15)];
    p.orientation_goal = 1.2 + rng.sym(0.3);
    p.q2_goal = -0.55 + rng.sym(0.3);
    p.q1_goal = 0.5 + rng.sym(0.2);
    p.manipulability_min = rng.uniform(0.1, 0.4);
    p.stiffness = [(); 5].map(|_| rng.uniform(5.0, 200.0));
    p.damping = [(); 5].map(|_| rng.uniform(0.2, 12.0));
    p.drift_gain = [(); 4].map(|_| rng.uniform(1.0, 20.0));
    p.tanks = [(); 4].map(|_| tank(&mut rng, 0.01, 0.6));
    p.global_tank = sum(&p.tanks);
    let mut all = p.tanks.to_vec();
    all.push(p.global_tank);
    p.clutch_ramp = ramp(&mut rng, &all);
    draw_finish(rng, sc, seed, Model::Planar, 3.0)
}

/// Draws a valid Justin-like case: the Sect. V-B gains scaled by 0.5–2,
/// damping ratios 0.3–1, one or two random step commands.
pub fn justin_case(seed: u64, duration: f64) -> Result<Case> {
    let mut rng = Rng::new(seed);
    let mut sc = draw_start(&mut rng, "justin", duration, &phic::model::JUSTIN_Q0)?;
    let j = sc
        .justin
        .as_mut()
        .ok_or_else(|| anyhow!("justin scenario without [justin]"))?;
    let mut scale = |v: f64| v * rng.uniform(0.5, 2.0);
    j.hand_translation_stiffness = scale(j.hand_translation_stiffness);
    j.hand_rotation_stiffness = scale(j.hand_rotation_stiffness);
    j.torso_stiffness = j.torso_stiffness.map(&mut scale);
    j.arm_stiffness = scale(j.arm_stiffness);
    j.damping_ratio = rng.uniform(0.3, 1.0);
    j.drift_gain = [(); 2].map(|_| rng.uniform(1.0, 10.0));
    j.tanks = [tank(&mut rng, 1.0, 8.0), tank(&mut rng, 2.0, 15.0)];
    // Sect. V-B starts the tanks empty, below E^min; so do some cases.
    if rng.chance(0.5) {
        for t in j.tanks.iter_mut() {
            t.init = 0.0;
        }
    }
    j.global_tank = sum(&j.tanks);
    let mut all = j.tanks.to_vec();
    all.push(j.global_tank);
    j.clutch_ramp = ramp(&mut rng, &all);
    let steps = 1 + rng.index(2);
    sc.steps = (0..steps)
        .map(|k| {
            let time = step_time(&mut rng, k, duration, sc.rate);
            let hand = |rng: &mut Rng| [rng.sym(0.08), rng.sym(0.08), rng.sym(0.08)];
            Step {
                time,
                left_hand: hand(&mut rng),
                right_hand: hand(&mut rng),
                torso: [rng.sym(0.2), rng.sym(0.2), rng.sym(0.2)],
                ..Step::default()
            }
        })
        .collect();
    draw_finish(rng, sc, seed, Model::Justin, 5.0)
}

/// Draws a valid Panda case: the scenario's gains scaled by 0.5–2, damping
/// ratio 0.3–1, drift gains 1–10/s, random tanks (some starting empty), a
/// start near `Q_HOME`, one or two random steps (hand ±0.1 m per axis,
/// elbow ±0.3 rad), and a torque pulse on a third of the cases.
pub fn panda_case(seed: u64, duration: f64) -> Result<Case> {
    let mut rng = Rng::new(seed);
    let mut sc = draw_start(&mut rng, "panda", duration, &phic_urdf::panda::Q_HOME)?;
    let p = sc
        .panda
        .as_mut()
        .ok_or_else(|| anyhow!("panda scenario without [panda]"))?;
    let mut scale = |v: f64| v * rng.uniform(0.5, 2.0);
    p.hand_stiffness = scale(p.hand_stiffness);
    p.elbow_stiffness = scale(p.elbow_stiffness);
    p.posture_stiffness = scale(p.posture_stiffness);
    p.damping_ratio = rng.uniform(0.3, 1.0);
    p.drift_gain = [(); 2].map(|_| rng.uniform(1.0, 10.0));
    p.tanks = [tank(&mut rng, 0.5, 4.0), tank(&mut rng, 1.0, 8.0)];
    if rng.chance(0.5) {
        for t in p.tanks.iter_mut() {
            t.init = 0.0;
        }
    }
    p.global_tank = sum(&p.tanks);
    let mut all = p.tanks.to_vec();
    all.push(p.global_tank);
    p.clutch_ramp = ramp(&mut rng, &all);
    let steps = 1 + rng.index(2);
    sc.steps = (0..steps)
        .map(|k| {
            let time = step_time(&mut rng, k, duration, sc.rate);
            Step {
                time,
                hand: [rng.sym(0.1), rng.sym(0.1), rng.sym(0.1)],
                elbow: rng.sym(0.3),
                ..Step::default()
            }
        })
        .collect();
    draw_finish(rng, sc, seed, Model::Panda, 3.0)
}

/// Work of the pulses up to each sample: `W(t) = Σ τ_p (q_j(min(t, t₁)) −
/// q_j(t₀))` for a pulse of torque `τ_p` on joint `j` over `[t₀, t₁)`
/// (exact for a constant torque; the pulse edges lie on the sample grid).
pub fn pulse_work(samples: &[Sample], pulses: &[Pulse]) -> Vec<f64> {
    let at = |t: f64, j: usize| -> f64 {
        // The sample at or just before t (the grid contains the edges).
        let k = samples
            .partition_point(|s| s.t <= t + 1e-9)
            .saturating_sub(1);
        samples
            .get(k)
            .and_then(|s| s.q.get(j))
            .copied()
            .unwrap_or(0.0)
    };
    samples
        .iter()
        .map(|s| {
            pulses
                .iter()
                .filter(|p| s.t >= p.start)
                .map(|p| {
                    let end = s.t.min(p.start + p.length);
                    p.torque * (at(end, p.joint) - at(p.start, p.joint))
                })
                .sum()
        })
        .collect()
}

/// Runs one case and judges it (module docs).
pub fn run_case(case: &Case) -> Outcome {
    let mut outcome = Outcome {
        seed: case.seed,
        model: case.model,
        kind: case.kind,
        status: Status::Completed,
        total_rise: 0.0,
        level_rises: vec![],
        external_work: 0.0,
        non_finite: false,
        largest_storage: 0.0,
        min_conditioning: f64::INFINITY,
        refined: false,
        faded: false,
        faded_first: false,
        unpaid: vec![],
        debts: vec![],
        global_debt: 0.0,
        owed_at_end: 0.0,
    };
    let mut samples = Vec::new();
    let result = run::run_streaming(&case.scenario, case.kind, false, &mut |x: &Sample| {
        samples.push(x.clone());
        Ok(())
    });
    if let Err(e) = result {
        let text = format!("{e:#}");
        outcome.status = if text.contains("singular") {
            Status::Singular(text)
        } else {
            Status::Stopped(text)
        };
    }
    let pulses = &case.scenario.pulses;
    let work = pulse_work(&samples, pulses);
    outcome.external_work = work.last().copied().unwrap_or(0.0);
    outcome.non_finite = samples.iter().any(|s| !s.storage.is_finite());
    outcome.largest_storage = samples.iter().map(|s| s.storage).fold(0.0, f64::max);
    outcome.faded = samples.iter().any(|s| s.levels.iter().any(|l| !l.active));
    outcome.faded_first = samples
        .iter()
        .any(|s| s.levels.first().is_some_and(|l| !l.active));
    outcome.unpaid = samples
        .last()
        .map(|s| s.levels.iter().map(|l| l.unpaid_transfer).collect())
        .unwrap_or_default();
    outcome.min_conditioning = samples
        .iter()
        .flat_map(|s| s.levels.iter().filter_map(|l| l.conditioning))
        .fold(f64::INFINITY, f64::min);
    // Per level (and sampled, the total): windows between pulses (and
    // reference steps) only.
    let inside = |t: f64| {
        pulses
            .iter()
            .any(|p| t >= p.start && t <= p.start + p.length)
    };
    let window = |s: &Sample| {
        let passed = pulses.iter().filter(|p| s.t > p.start).count();
        s.segment * (pulses.len() + 1) + passed
    };
    // Net of what the tanks owe (sampled mode; in continuous time a fade
    // switch's debt leaves the total unchanged and only lowers this) and of
    // the pulse's work.
    let net = Sample::net_storage;
    outcome.total_rise = max_rise(
        samples
            .iter()
            .zip(&work)
            .map(|(s, w)| (s.segment, net(s) - w)),
    );
    let r = samples.first().map_or(0, |s| s.levels.len());
    outcome.level_rises = (0..r)
        .map(|i| {
            let level = |s: &Sample| {
                s.levels
                    .get(i)
                    .map(|l| (l.storage - l.debt, l.external_work))
            };
            match case.scenario.mode {
                // The pulse's work reaches the levels through ports this
                // check cannot split: judged between pulses.
                Mode::Continuous => max_rise(
                    samples
                        .iter()
                        .filter(|s| !inside(s.t))
                        .filter_map(|s| level(s).map(|(v, _)| (window(s), v))),
                ),
                // The booking splits it (`W_ext,i`, told the pulse's
                // torque): judged across pulses, net of its share.
                Mode::Sampled => max_rise(
                    samples
                        .iter()
                        .filter_map(|s| level(s).map(|(v, w)| (s.segment, v - w))),
                ),
            }
        })
        .collect();
    outcome.debts = (0..r)
        .map(|i| {
            samples
                .iter()
                .filter_map(|s| s.levels.get(i).map(|l| l.debt))
                .fold(0.0, f64::max)
        })
        .collect();
    outcome.global_debt = samples.iter().map(|s| s.global_debt).fold(0.0, f64::max);
    outcome.owed_at_end = samples.last().map_or(0.0, Sample::owed);
    outcome
}

/// Runs a case and, if a tank controller seems to generate energy, runs it
/// again with the integration refined: 100× tighter integrator tolerances
/// (continuous mode), 4× as many RK4 sub-steps of the plant (sampled mode;
/// the control period is the case's). A figure is trusted only when
/// refining the integration does not change it. A rise that is integration
/// error shrinks (in the long campaign by 10–1000×); the rerun's figures
/// are returned, marked [`Outcome::refined`]. A rise that stays is a
/// violation either way.
pub fn judge(case: &Case) -> Outcome {
    let first = run_case(case);
    if !first.violates() {
        return first;
    }
    let mut fine = case.clone();
    fine.scenario.rtol = RTOL / 100.0;
    fine.scenario.atol = ATOL / 100.0;
    fine.scenario.substeps *= 4;
    let mut o = run_case(&fine);
    o.refined = true;
    o
}

/// An invalid planar parameter set and the error it must give: one valid
/// set with one entry made invalid.
pub fn invalid_case(seed: u64) -> (PlanarParams, Kind, phic::Error) {
    let mut rng = Rng::new(seed);
    let mut p = PlanarParams::default();
    let level = 1 + rng.index(5);
    let bad = [f64::NAN, -1.0, 0.0, f64::INFINITY][rng.index(4)];
    let at = |site, field| phic::Error::InvalidParameter { site, field };
    let lv = Site::Level(u8::try_from(level).unwrap_or(0));
    match rng.index(6) {
        0 => {
            p.stiffness[level - 1] = bad;
            (p, kind_of(&mut rng), at(lv, Field::Stiffness))
        }
        1 => {
            p.damping[level - 1] = bad;
            (p, kind_of(&mut rng), at(lv, Field::Damping))
        }
        2 => {
            // Drift gains exist on levels 2..5 and are checked under the tank policies.
            let level = level.max(2);
            p.drift_gain[level - 2] = bad;
            let lv = Site::Level(u8::try_from(level).unwrap_or(0));
            let kind = [Kind::LocalTanks, Kind::GlobalTank][rng.index(2)];
            (p, kind, at(lv, Field::DriftGain))
        }
        3 => {
            // E^min at or above E^max.
            let level = level.max(2);
            let t = &mut p.tanks[level - 2];
            t.min = t.max * rng.uniform(1.0, 2.0);
            let lv = Site::Level(u8::try_from(level).unwrap_or(0));
            (p, Kind::LocalTanks, at(lv, Field::TankMin))
        }
        4 => {
            // A clutch ramp wider than some tank's E^max − E^min: the first
            // such level (in priority order) is named.
            p.clutch_ramp = 0.013 + rng.uniform(0.0, 0.5);
            let first = p
                .tanks
                .iter()
                .position(|t| p.clutch_ramp > t.max - t.min)
                .map_or(0, |i| i + 2);
            let lv = Site::Level(u8::try_from(first).unwrap_or(0));
            (p, Kind::LocalTanks, at(lv, Field::ClutchWidth))
        }
        _ => {
            p.global_tank.init = p.global_tank.max * rng.uniform(1.01, 2.0);
            (p, Kind::GlobalTank, at(Site::GlobalTank, Field::TankInit))
        }
    }
}

/// An invalid Justin-like parameter set and the error it must give.
pub fn invalid_justin_case(seed: u64) -> (JustinParams, Kind, phic::Error) {
    let mut rng = Rng::new(seed);
    let mut p = JustinParams::default();
    let bad = [f64::NAN, -1.0, 0.0, f64::NEG_INFINITY][rng.index(4)];
    let at = |level, field| phic::Error::InvalidParameter {
        site: Site::Level(level),
        field,
    };
    match rng.index(5) {
        // The damping ratio of every level: the first level names it.
        0 => {
            p.damping_ratio = bad;
            (p, kind_of(&mut rng), at(1, Field::Damping))
        }
        1 => {
            p.hand_translation_stiffness = bad;
            (p, kind_of(&mut rng), at(1, Field::Stiffness))
        }
        2 => {
            p.arm_stiffness = bad;
            (p, kind_of(&mut rng), at(3, Field::Stiffness))
        }
        3 => {
            let k = rng.index(2);
            p.drift_gain[k] = bad;
            let kind = [Kind::LocalTanks, Kind::GlobalTank][rng.index(2)];
            (p, kind, at(2 + k as u8, Field::DriftGain))
        }
        _ => {
            let k = rng.index(2);
            p.tanks[k].max = -rng.uniform(0.0, 1.0);
            (p, Kind::LocalTanks, at(2 + k as u8, Field::TankMax))
        }
    }
}

/// An invalid Franka Panda parameter set ([`paper::panda_controller`]),
/// the elbow joint index it uses, and the error it must give.
pub fn invalid_panda_case(seed: u64) -> (PandaParams, usize, Kind, phic::Error) {
    let mut rng = Rng::new(seed);
    let mut p = PandaParams::default();
    let bad = [f64::NAN, -1.0, 0.0, f64::INFINITY][rng.index(4)];
    let at = |level, field| phic::Error::InvalidParameter {
        site: Site::Level(level),
        field,
    };
    let elbow = run::PANDA_ELBOW;
    match rng.index(8) {
        0 => {
            p.hand_stiffness = bad;
            (p, elbow, kind_of(&mut rng), at(1, Field::Stiffness))
        }
        1 => {
            p.elbow_stiffness = bad;
            (p, elbow, kind_of(&mut rng), at(2, Field::Stiffness))
        }
        2 => {
            p.posture_stiffness = bad;
            (p, elbow, kind_of(&mut rng), at(3, Field::Stiffness))
        }
        // The damping ratio of every level: the first level names it.
        3 => {
            p.damping_ratio = bad;
            (p, elbow, kind_of(&mut rng), at(1, Field::Damping))
        }
        4 => {
            let k = rng.index(2);
            p.drift_gain[k] = bad;
            let kind = [Kind::LocalTanks, Kind::GlobalTank][rng.index(2)];
            (p, elbow, kind, at(2 + k as u8, Field::DriftGain))
        }
        5 => {
            let k = rng.index(2);
            p.tanks[k].max = -rng.uniform(0.0, 1.0);
            (p, elbow, Kind::LocalTanks, at(2 + k as u8, Field::TankMax))
        }
        // An elbow joint that the 7-joint arm does not have.
        6 => (p, 7 + rng.index(10), kind_of(&mut rng), at(2, Field::Task)),
        _ => {
            p.global_tank.init = p.global_tank.max * rng.uniform(1.01, 2.0);
            (
                p,
                elbow,
                Kind::GlobalTank,
                phic::Error::InvalidParameter {
                    site: Site::GlobalTank,
                    field: Field::TankInit,
                },
            )
        }
    }
}

/// Checks one invalid case (planar for seeds `≡ 0 mod 3`, Justin-like for
/// `≡ 1`, the Panda for `≡ 2`): the controller is refused with exactly the
/// expected error.
pub fn check_invalid(seed: u64) -> Result<()> {
    let (got, expected) = if seed % 3 == 2 {
        let (p, elbow, kind, expected) = invalid_panda_case(seed);
        let model = phic::model::KinematicTree::<f64, 7, 2>::new(run::panda_desc()?)
            .map_err(|e| anyhow!("model: {e}"))?;
        let q = nalgebra::SVector::<f64, 7>::from(phic_urdf::panda::Q_HOME);
        let c = paper::panda_controller::<f64, 2>(
            &p,
            kind,
            &model,
            phic_urdf::panda::HAND,
            elbow,
            &q,
            1e-3,
        );
        (c.map(|_| ()), expected)
    } else if seed % 3 == 0 {
        let (p, kind, expected) = invalid_case(seed);
        (
            paper::planar_controller::<f64>(&p, kind, 1e-3).map(|_| ()),
            expected,
        )
    } else {
        let (p, kind, expected) = invalid_justin_case(seed);
        let model = phic::model::justin::<f64>().map_err(|e| anyhow!("model: {e}"))?;
        let q = paper::justin_q0::<f64>();
        let c = paper::justin_controller::<f64>(&p, kind, &model, &q, 1e-3);
        (c.map(|_| ()), expected)
    };
    match got {
        Ok(()) => Err(anyhow!("seed {seed}: accepted, expected {expected:?}")),
        Err(e) if e == expected => Ok(()),
        Err(e) => Err(anyhow!("seed {seed}: {e:?}, expected {expected:?}")),
    }
}

/// Counts of a campaign.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tally {
    /// Cases run, per controller: classical, local, global.
    pub cases: [usize; 3],
    /// Cases that stopped at or near a singularity, per controller.
    pub singular: [usize; 3],
    /// Cases that stopped for another reason, per controller.
    pub stopped: [usize; 3],
    /// Tank cases that broke the promise (must be 0), with their seeds.
    pub violations: Vec<(u64, Kind, String)>,
    /// Classical cases that generated more than 1 mJ.
    pub classical_generating: usize,
    /// Largest rise seen under local tanks and under the global tank \[J\].
    pub worst_tank_rise: [f64; 2],
    /// Invalid sets checked (all refused with their error).
    pub invalid_refused: usize,
    /// Tank cases whose rise at first exceeded the tolerance and that were
    /// judged on a rerun with the integration refined ([`judge`]), by seed.
    pub refined: Vec<u64>,
    /// Cases in which a level faded out, per controller.
    pub faded: [usize; 3],
    /// Cases in which level 1 faded out, per controller.
    pub faded_first: [usize; 3],
    /// Largest unpaid kinetic energy a local-tank level received in fade
    /// switches, over the campaign \[J\] (summed over a run).
    pub worst_unpaid: f64,
    /// Largest debt a local-tank level owed at once, over the campaign \[J\].
    pub worst_debt: f64,
    /// Largest debt the global tank owed at once, over the campaign \[J\].
    pub worst_global_debt: f64,
    /// Largest `Σ_i D_i + D_g` left owed at the end of a run, under local
    /// tanks and under the global tank \[J\].
    pub worst_owed_at_end: [f64; 2],
}

fn slot(kind: Kind) -> usize {
    match kind {
        Kind::Classical => 0,
        Kind::LocalTanks => 1,
        Kind::GlobalTank => 2,
    }
}

impl Tally {
    /// Adds an outcome.
    pub fn add(&mut self, o: &Outcome) {
        let k = slot(o.kind);
        self.cases[k] += 1;
        if o.refined {
            self.refined.push(o.seed);
        }
        if o.faded_first {
            self.faded_first[k] += 1;
        }
        if o.faded {
            self.faded[k] += 1;
        }
        if o.kind == Kind::LocalTanks {
            self.worst_unpaid = o.unpaid.iter().copied().fold(self.worst_unpaid, f64::max);
            self.worst_debt = o.debts.iter().copied().fold(self.worst_debt, f64::max);
        }
        match o.status {
            Status::Completed => {}
            Status::Singular(_) => self.singular[k] += 1,
            Status::Stopped(_) => self.stopped[k] += 1,
        }
        if o.violates() {
            self.violations.push((
                o.seed,
                o.kind,
                format!(
                    "{:?}: total rise {:.3e} J, level rises {:?}",
                    o.model, o.total_rise, o.level_rises
                ),
            ));
        }
        let worst = o.level_rises.iter().copied().fold(o.total_rise, f64::max);
        match o.kind {
            Kind::Classical => {
                if o.total_rise > 1e-3 || o.level_rises.iter().any(|r| *r > 1e-3) {
                    self.classical_generating += 1;
                }
            }
            Kind::LocalTanks => {
                self.worst_tank_rise[0] = self.worst_tank_rise[0].max(worst);
                self.worst_owed_at_end[0] = self.worst_owed_at_end[0].max(o.owed_at_end);
            }
            Kind::GlobalTank => {
                self.worst_tank_rise[1] = self.worst_tank_rise[1].max(o.total_rise);
                self.worst_global_debt = self.worst_global_debt.max(o.global_debt);
                self.worst_owed_at_end[1] = self.worst_owed_at_end[1].max(o.owed_at_end);
            }
        }
    }
}

/// Options of a campaign run.
#[derive(Clone, Debug, PartialEq)]
pub struct CampaignOptions {
    /// Number of valid cases (about one in eight on the Justin-like body, one
    /// in eight on the Panda).
    pub cases: u64,
    /// First seed (cases use `seed, seed + 1, …`).
    pub seed: u64,
    /// Simulated time of a planar case \[s\] (Justin-like and Panda: half of it).
    pub duration: f64,
    /// Invalid parameter sets to check.
    pub invalid: u64,
    /// Fade band `[c_off, c_on]` given to every fadeable level of every
    /// case (docs/singularities.md); `None`: singular levels stop the case.
    pub fade: Option<[f64; 2]>,
    /// With `fade`: the planar cases' level 1 (the TCP) fades too, as a tank
    /// level with the case's level-2 drift gain and tank
    /// ([`set_fade_first`], docs/singularities.md §2, "Level 1").
    pub fade_first: bool,
    /// How every case runs: [`Mode::Continuous`] (the paper's system) or
    /// [`Mode::Sampled`] (the firmware `step`, module docs).
    pub mode: Mode,
    /// Sampled mode: every case runs as a firmware without torque sensing
    /// whose controller books a momentum observer's estimate of this gain
    /// `K_O` \[1/s\] (`Controller::set_observer`, docs/observer.md), and
    /// compensates gravity with `g(q_k)`; the cases are still judged against
    /// the pulses' true work. `None`: the sensed firmware.
    pub observer: Option<f64>,
}

/// Gives the fadeable levels of a case's scenario the band `fade`.
pub fn set_fade(sc: &mut Scenario, fade: Option<[f64; 2]>) {
    if let Some(p) = sc.planar.as_mut() {
        p.fade = fade;
    }
    if let Some(j) = sc.justin.as_mut() {
        j.fade = fade;
    }
    if let Some(p) = sc.panda.as_mut() {
        p.fade = fade;
    }
}

/// Gives level 1 of a planar case's scenario the band `fade`, with the
/// drift gain and local tank of its level 2 (random valid sets, drawn for
/// level 2), which a fading level 1 needs.
pub fn set_fade_first(sc: &mut Scenario, fade: Option<[f64; 2]>) {
    if let (Some(p), Some(band)) = (sc.planar.as_mut(), fade) {
        p.fade_first = Some(crate::scenario::FirstFade {
            band,
            drift_gain: p.drift_gain[0],
            tank: p.tanks[0],
        });
    }
}

/// Runs a campaign; `each` sees every outcome as it comes (for progress and
/// logs).
pub fn run_campaign(opts: &CampaignOptions, mut each: impl FnMut(&Outcome)) -> Result<Tally> {
    let mut tally = Tally::default();
    for k in 0..opts.cases {
        let seed = opts.seed.wrapping_add(k);
        let mut case = if seed % 8 == 7 {
            justin_case(seed, 0.5 * opts.duration)?
        } else if seed % 8 == 3 {
            panda_case(seed, 0.5 * opts.duration)?
        } else {
            planar_case(seed, opts.duration)?
        };
        set_fade(&mut case.scenario, opts.fade);
        if opts.fade_first {
            set_fade_first(&mut case.scenario, opts.fade);
        }
        case.scenario.mode = opts.mode;
        if let Some(gain) = opts.observer {
            if opts.mode != Mode::Sampled {
                anyhow::bail!("an observer needs the sampled mode (the continuous law books no external work)");
            }
            case.scenario.external_torque_known = false;
            case.scenario.observer_gain = Some(gain);
            case.scenario.gravity = crate::scenario::Gravity::Sampled;
        }
        case.scenario.validate()?;
        let o = judge(&case);
        each(&o);
        tally.add(&o);
    }
    for k in 0..opts.invalid {
        check_invalid(opts.seed.wrapping_add(k))?;
        tally.invalid_refused += 1;
    }
    Ok(tally)
}
