//! The contact scenarios on MuJoCo (docs/contact.md).
//!
//! # The loop (the firmware path)
//!
//! At every control instant `t_k = k h` the controller samples MuJoCo's
//! `(q_k, q̇_k)`, runs
//! [`phic::controller::Controller::step_with_external`] once, told the
//! environment's mean joint torque over the period that just ended (as a
//! firmware with joint torque sensing is; with the scenario's
//! `external_torque_known = false`, [`phic::controller::Controller::step`],
//! and with `observer_gain` as well, `step` with a
//! [`phic::observer::MomentumObserver`] set, whose estimate it books),
//! and its torque `τ_k = g(q_k) + τ_μ + Σ τ_i^p` is held over the period while
//! MuJoCo integrates `substeps` steps of `dt = h / substeps` with gravity
//! (the controller compensates it with its own `g(q_k)`, as firmware does).
//! On a failed cycle the controller's safe fallback torque is held instead
//! (counted in the summary).
//!
//! # Energies (J)
//!
//! - `S(t)`: the controller's storage (robot kinetic energy, spring
//!   potentials, tanks; gravity excluded), `Output::diagnostics`;
//! - `W_env(t) = ∫₀ᵗ q̇ᵀ τ_ext dt`: the energy the environment put into the
//!   robot (contact and friction forces `qfrc_constraint`, and the applied
//!   force `F` at a body's centre of mass, `J_cᵀ F`), per MuJoCo step
//!   ([`super::engine`]); `−W_env` is what robot and controller gave the
//!   environment;
//! - `generated(t) = S(t) − S(0) − W_env(t)`: energy the closed loop
//!   produced. Passivity at the contact port is `generated(t) ≤ 0` for all
//!   `t`, i.e. `−W_env(t) ≤ S(0) − S(t) ≤ S(0)`;
//! - `H(t) = T + U_g` (MuJoCo's `energy`) and the engine's balance error
//!   `H(t) − H(0) − W_motor(t) − W_env(t)` (it shrinks with `dt`).

use std::path::Path;

use anyhow::{anyhow, bail, Result};
use nalgebra::{SMatrix, SVector};
use phic::controller::ControlLevels;
use phic::model::{FrameKinematics, RobotModel, TreeDesc};
use phic::paper::Kind;
use serde_json::{json, Value};

use super::engine::{Engine, Work};
use super::mjcf::{self, Contact, Integrator, Obstacle, Sphere};
use crate::run;
use crate::scenario::{ExternalTorque, Scenario};
use crate::sim::{Ctl, Tree};

/// The MuJoCo version the `mujoco-rs` 7.0.0 bindings are for.
pub const MUJOCO_VERSION: &str = "3.17.0";

/// The MuJoCo integrator of the co-simulation (semi-implicit; see
/// [`super::engine`] for why the work accounting is then exact per step).
pub const INTEGRATOR: Integrator = Integrator::ImplicitFast;

/// Which robot a contact scenario uses.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Robot {
    /// The Franka Panda of `phic_urdf::panda` with `paper::panda_controller`
    /// (scenario `panda`: 3 levels).
    Panda,
    /// The planar 6-DOF arm of Table I in its vertical `x–y` plane (gravity
    /// `−y`), scenario `planar` (5 levels).
    Planar,
}

/// A rigid wall: a box whose face is `face` (m) from the start position of
/// the hand (or TCP) along world axis `axis`, on the side of positive
/// `sign`, normal to that axis.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Wall {
    /// World axis the wall is normal to (0: x, 1: y, 2: z).
    pub axis: usize,
    /// `+1` or `−1`: on which side of the hand the wall stands.
    pub sign: f64,
    /// Distance of the face from the hand's start position (m).
    pub face: f64,
    /// Time the wall is taken away (s), if any: release from contact.
    pub removed_at: Option<f64>,
}

/// A person's push: a force at the centre of mass of a body.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Push {
    /// The body (phic's name, e.g. `panda_link4`).
    pub body: &'static str,
    /// Force (N), world axes.
    pub force: [f64; 3],
    /// On during `[on, off)` (s).
    pub on: f64,
    /// See `on`.
    pub off: f64,
}

/// A contact scenario.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ContactScenario {
    /// Name (`panda-wall`, …).
    pub name: &'static str,
    /// What it shows.
    pub about: &'static str,
    /// The robot and its paper scenario (parameters, start, rate).
    pub robot: Robot,
    /// Simulated time (s).
    pub duration: f64,
    /// Panda: offset of the hand reference (level 1) from the start (m),
    /// set at `t = 0`. The planar arm keeps Table I's goals.
    pub hand_offset: [f64; 3],
    /// The wall, if any.
    pub wall: Option<Wall>,
    /// The push, if any.
    pub push: Option<Push>,
    /// Overrides of the paper scenario (`--set` syntax), e.g. charged tanks.
    pub sets: &'static [&'static str],
}

/// Radius of the contact sphere at the hand (Panda) or TCP (planar) (m).
pub const HAND_RADIUS: f64 = 0.03;

/// The contact scenarios: (a) wall, (b) impact, (c) elbow push, (d) release
/// (also with charged tanks), on the Panda and on the planar arm.
pub const SCENARIOS: [ContactScenario; 9] = [
    ContactScenario {
        name: "panda-wall",
        about: "(a) the hand 2 mm from a rigid wall, its reference 0.10 m beyond: push and hold",
        robot: Robot::Panda,
        duration: 3.0,
        hand_offset: [0.10, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: HAND_RADIUS + 0.002, removed_at: None }),
        push: None,
        sets: &[],
    },
    ContactScenario {
        name: "panda-impact",
        about: "(b) the hand reference 0.40 m ahead, an obstacle 0.12 m in front of the hand: hit it at speed",
        robot: Robot::Panda,
        duration: 2.0,
        hand_offset: [0.40, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: 0.12, removed_at: None }),
        push: None,
        sets: &[],
    },
    ContactScenario {
        name: "panda-elbow",
        about: "(c) a person pushes the elbow (30 N sideways on panda_link4 for 1 s) while the hand holds its position",
        robot: Robot::Panda,
        duration: 3.0,
        hand_offset: [0.0, 0.0, 0.0],
        wall: None,
        push: Some(Push { body: "panda_link4", force: [0.0, 30.0, 0.0], on: 0.5, off: 1.5 }),
        sets: &[],
    },
    ContactScenario {
        name: "panda-release",
        about: "(d) as panda-wall, the wall taken away at t = 1.5 s: the spring energy stored in contact comes back",
        robot: Robot::Panda,
        duration: 3.0,
        hand_offset: [0.10, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: HAND_RADIUS + 0.002, removed_at: Some(1.5) }),
        push: None,
        sets: &[],
    },
    ContactScenario {
        name: "planar-wall",
        about: "(a) Table I's run with a wall across the TCP's way to its goal (0.13 m ahead in x; the TCP pushes on it)",
        robot: Robot::Planar,
        duration: 4.0,
        hand_offset: [0.0, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: 0.13, removed_at: None }),
        push: None,
        sets: &[],
    },
    ContactScenario {
        name: "planar-impact",
        about: "(b) Table I's run with a 4× stiffer TCP level, an obstacle 0.08 m ahead in x: the TCP hits it at speed",
        robot: Robot::Planar,
        duration: 3.0,
        hand_offset: [0.0, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: 0.08, removed_at: None }),
        push: None,
        sets: &["planar.stiffness=[80.0, 10.0, 40.0, 50.0, 100.0]", "planar.damping=[16.0, 0.7, 0.8, 3.0, 2.0]"],
    },
    ContactScenario {
        name: "planar-release",
        about: "(d) as planar-wall, the wall taken away at t = 2 s",
        robot: Robot::Planar,
        duration: 4.0,
        hand_offset: [0.0, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: 0.13, removed_at: Some(2.0) }),
        push: None,
        sets: &[],
    },
    ContactScenario {
        name: "planar-elbow",
        about: "(c) Table I's run, a 10 N push on link 4 (in the plane, −x) during [1 s, 2 s)",
        robot: Robot::Planar,
        duration: 4.0,
        hand_offset: [0.0, 0.0, 0.0],
        wall: None,
        push: Some(Push { body: "link4", force: [-10.0, 0.0, 0.0], on: 1.0, off: 2.0 }),
        sets: &[],
    },
    ContactScenario {
        name: "panda-release-charged",
        about: "(d) as panda-release, the tanks charged at the start (E^init = E^max: 2 J, 5 J; global 7 J)",
        robot: Robot::Panda,
        duration: 3.0,
        hand_offset: [0.10, 0.0, 0.0],
        wall: Some(Wall { axis: 0, sign: 1.0, face: HAND_RADIUS + 0.002, removed_at: Some(1.5) }),
        push: None,
        sets: &[
            "panda.tanks=[{init=2.0,min=0.5,max=2.0},{init=5.0,min=0.5,max=5.0}]",
            "panda.global_tank={init=7.0,min=1.0,max=7.0}",
        ],
    },
];

/// The scenario called `name`.
pub fn scenario(name: &str) -> Result<ContactScenario> {
    SCENARIOS
        .iter()
        .find(|s| s.name == name)
        .copied()
        .ok_or_else(|| {
            let names: Vec<_> = SCENARIOS.iter().map(|s| s.name).collect();
            anyhow!("unknown contact scenario `{name}` ({})", names.join(", "))
        })
}

/// How to run a contact scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct CosimOptions {
    /// MuJoCo steps per control period (`dt = h / substeps`).
    pub substeps: usize,
    /// Simulated time (s); `None`: the scenario's.
    pub duration: Option<f64>,
    /// Control rate (Hz); `None`: the paper scenario's (1 kHz).
    pub rate: Option<f64>,
    /// Overrides of the paper scenario (`--set` syntax), applied after the
    /// contact scenario's own, e.g. `external_torque_known=false` (a
    /// firmware without torque sensing) or other tanks.
    pub sets: Vec<String>,
}

impl Default for CosimOptions {
    /// 4 MuJoCo steps per 1 ms control period (`dt = 0.25 ms`).
    fn default() -> Self {
        Self {
            substeps: 4,
            duration: None,
            rate: None,
            sets: Vec::new(),
        }
    }
}

/// One control instant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContactSample {
    /// Time (s).
    pub t: f64,
    /// Robot kinetic energy `T` (J).
    pub kinetic: f64,
    /// Spring potentials `Σ V_i` (J).
    pub potential: f64,
    /// Tank energies (J).
    pub tanks: f64,
    /// Storage `S` (J).
    pub storage: f64,
    /// Per level: `V_i` (J).
    pub level_potential: Vec<f64>,
    /// Per level: local tank `E_i` (J; NaN without).
    pub level_tank: Vec<f64>,
    /// Per level: what it owes, `D_i` (J; docs/tanks.md §9, "A debt").
    pub level_debt: Vec<f64>,
    /// Level 1's spring share `σ_1 ∈ [0, 1]` (docs/tanks.md §9, "Level 1").
    pub spring_scale_1: f64,
    /// What the global tank owes, `D_g` (J; NaN without).
    pub global_debt: f64,
    /// Global tank (J; NaN without).
    pub global_tank: f64,
    /// Work of the environment on the robot so far (J).
    pub work: Work,
    /// `S(t) − S(0) − W_env(t)` (J).
    pub generated: f64,
    /// MuJoCo's `T + U_g` (J).
    pub mechanical: f64,
    /// `H(t) − H(0) − W_motor(t) − W_env(t)` (J).
    pub balance_error: f64,
    /// With a momentum observer: the external work its energy balance (of
    /// phic's model) showed so far, `Σ_k W_bal,k` (J; 0 without).
    pub observer_balance: f64,
    /// With a momentum observer: what its estimate claimed beyond the
    /// balance so far, `Σ_k e_k` (J; 0 without).
    pub observer_unconfirmed: f64,
    /// Sum of contact normal forces (N).
    pub contact_force: f64,
    /// Number of contacts.
    pub contacts: usize,
    /// Magnitude of the applied force during the next period (N).
    pub applied_force: f64,
    /// Hand (TCP) position (m).
    pub hand: [f64; 3],
    /// Joint positions.
    pub q: Vec<f64>,
    /// Joint velocities.
    pub qd: Vec<f64>,
    /// Held torque of the next period.
    pub tau: Vec<f64>,
    /// The controller failed this cycle (fallback torque held).
    pub fallback: bool,
}

/// One controller's run of a contact scenario.
#[derive(Clone, Debug)]
pub struct ContactRun {
    /// The controller.
    pub kind: Kind,
    /// One sample per control instant.
    pub samples: Vec<ContactSample>,
    /// MuJoCo time step (s).
    pub timestep: f64,
    /// Control period (s).
    pub period: f64,
    /// What the controller was told of the environment's joint torque: the
    /// period's mean (`step_with_external`), a momentum observer's estimate,
    /// or nothing (`step`).
    pub external_torque: ExternalTorque,
}

/// Summary figures of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactFigures {
    /// `max_t generated(t)` (J): positive = energy produced by the loop.
    pub max_generated: f64,
    /// Time of that maximum (s).
    pub max_generated_time: f64,
    /// Largest energy given to the environment, `max_t −W_env(t)` (J).
    pub max_given: f64,
    /// Initial storage `S(0)` (J).
    pub initial_storage: f64,
    /// Largest storage (J).
    pub max_storage: f64,
    /// Largest and final kinetic energy (J).
    pub max_kinetic: f64,
    /// See `max_kinetic`.
    pub final_kinetic: f64,
    /// Largest contact normal force (N).
    pub max_contact_force: f64,
    /// Final `W_env` (J).
    pub final_env_work: f64,
    /// Largest `|balance error|` (J).
    pub max_balance_error: f64,
    /// With a momentum observer: the largest `|Σ W_bal − W_env|`, how far
    /// the energy balance of phic's model strays from the environment's
    /// work in MuJoCo (J; 0 without an observer).
    pub max_observer_balance_error: f64,
    /// With a momentum observer: the final `Σ e` (J; 0 without).
    pub observer_unconfirmed: f64,
    /// Cycles in which the controller failed.
    pub fallback_cycles: usize,
    /// Finite throughout.
    pub finite: bool,
}

impl ContactRun {
    /// The summary figures.
    pub fn figures(&self) -> ContactFigures {
        let s = &self.samples;
        let fold =
            |f: &dyn Fn(&ContactSample) -> f64| s.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let (mut gmax, mut gt) = (f64::NEG_INFINITY, 0.0);
        for x in s {
            if x.generated > gmax {
                gmax = x.generated;
                gt = x.t;
            }
        }
        ContactFigures {
            max_generated: gmax,
            max_generated_time: gt,
            max_given: fold(&|x| -x.work.env()),
            initial_storage: s.first().map_or(f64::NAN, |x| x.storage),
            max_storage: fold(&|x| x.storage),
            max_kinetic: fold(&|x| x.kinetic),
            final_kinetic: s.last().map_or(f64::NAN, |x| x.kinetic),
            max_contact_force: fold(&|x| x.contact_force),
            final_env_work: s.last().map_or(f64::NAN, |x| x.work.env()),
            max_balance_error: fold(&|x| x.balance_error.abs()),
            max_observer_balance_error: match self.external_torque {
                ExternalTorque::Observed { .. } => {
                    fold(&|x| (x.observer_balance - x.work.env()).abs())
                }
                _ => 0.0,
            },
            observer_unconfirmed: s.last().map_or(0.0, |x| x.observer_unconfirmed),
            fallback_cycles: s.iter().filter(|x| x.fallback).count(),
            finite: s.iter().all(|x| {
                x.storage.is_finite()
                    && x.q.iter().chain(&x.qd).chain(&x.tau).all(|v| v.is_finite())
            }),
        }
    }
}

impl ContactFigures {
    /// As JSON.
    pub fn to_json(&self) -> Value {
        json!({
            "max_generated_J": self.max_generated,
            "max_generated_time_s": self.max_generated_time,
            "max_energy_given_to_environment_J": self.max_given,
            "initial_storage_J": self.initial_storage,
            "max_storage_J": self.max_storage,
            "max_kinetic_J": self.max_kinetic,
            "final_kinetic_J": self.final_kinetic,
            "max_contact_force_N": self.max_contact_force,
            "final_environment_work_J": self.final_env_work,
            "max_engine_balance_error_J": self.max_balance_error,
            "max_observer_balance_error_J": self.max_observer_balance_error,
            "observer_unconfirmed_J": self.observer_unconfirmed,
            "fallback_cycles": self.fallback_cycles,
            "finite": self.finite,
        })
    }
}

/// The base paper scenario of a robot (parameters, start, control rate)
/// with the overrides `extra`, at control rate `rate` (Hz) if given.
pub fn base_scenario(robot: Robot, rate: Option<f64>, extra: &[&str]) -> Result<Scenario> {
    let name = match robot {
        Robot::Panda => "panda",
        Robot::Planar => "planar",
    };
    let mut sets: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
    sets.extend(rate.map(|r| format!("rate={r:?}")));
    Scenario::load(name, None, &sets)
}

/// The contact geometry of a scenario: the sphere at the hand (frame 0 of
/// the description) and the wall (a mocap box 0.1 m thick, 1 m wide).
pub fn geometry<const N: usize, const F: usize>(
    desc: &TreeDesc<N, F>,
    cs: &ContactScenario,
    hand0: &[f64; 3],
) -> Result<Contact> {
    let frame = desc
        .frames
        .first()
        .ok_or_else(|| anyhow!("the model has no hand frame"))?;
    let mut contact = Contact {
        spheres: vec![Sphere {
            name: "hand".into(),
            body: frame.body,
            pos: frame.origin.xyz,
            radius: HAND_RADIUS,
        }],
        ..Contact::default()
    };
    if let Some(w) = cs.wall {
        let thick = 0.05;
        let mut pos = *hand0;
        let mut half = [0.5; 3];
        let a = w.axis.min(2);
        pos[a] = hand0[a] + w.sign * (w.face + thick);
        half[a] = thick;
        contact.obstacles.push(Obstacle {
            name: "wall".into(),
            pos,
            half,
            mocap: true,
        });
    }
    Ok(contact)
}

/// Relative differences of MuJoCo's `M` (`mj_fullM`) and bias force
/// (`qfrc_bias`) from phic's `M` and `C q̇ + g` at `states` random states
/// (`q` uniform in ±π (±0.5 m for a prismatic joint), `q̇` in ±2): the
/// largest `‖ΔM‖_F / ‖M‖_F` and `‖Δb‖ / max(‖b‖, 1)`.
pub fn cross_check<const N: usize, const F: usize>(
    desc: &TreeDesc<N, F>,
    states: usize,
    seed: u64,
) -> Result<(f64, f64)> {
    let model = Tree::<N, F>::new(desc).map_err(|e| anyhow!("{e}"))?;
    let xml = mjcf::mjcf(desc, "check", &Contact::default(), 1e-4, INTEGRATOR);
    let mut engine = Engine::<N>::new(&xml, desc.bodies.map(|b| b.name))?;
    let mut rng = crate::campaign::Rng::new(seed);
    let (mut em, mut eb) = (0.0f64, 0.0f64);
    let mut dynamics = phic::model::Dynamics::default();
    for _ in 0..states {
        let q = SVector::<f64, N>::from_fn(|i, _| match desc.bodies[i].joint {
            phic::model::JointKind::Revolute => rng.sym(std::f64::consts::PI),
            phic::model::JointKind::Prismatic => rng.sym(0.5),
        });
        let qd = SVector::<f64, N>::from_fn(|_, _| rng.sym(2.0));
        engine.set_state(&q, &qd);
        model
            .dynamics(&q, &qd, &mut dynamics)
            .map_err(|e| anyhow!("{e}"))?;
        let m: SMatrix<f64, N, N> = engine.mass_matrix()?;
        let b = dynamics.coriolis * qd + dynamics.gravity;
        em = em.max((m - dynamics.mass).norm() / dynamics.mass.norm());
        eb = eb.max((engine.bias() - b).norm() / b.norm().max(1.0));
    }
    Ok((em, eb))
}

/// What changes in the environment at `t`.
struct Events {
    wall_body: Option<usize>,
    wall_removed_at: Option<f64>,
    wall_removed: bool,
    push: Option<(usize, Push)>,
}

impl Events {
    fn apply<const N: usize>(&mut self, t: f64, h: f64, engine: &mut Engine<N>) -> Result<f64> {
        if let (Some(b), Some(tr), false) =
            (self.wall_body, self.wall_removed_at, self.wall_removed)
        {
            if t + 0.5 * h >= tr {
                engine.set_mocap(b, [100.0, 100.0, 100.0])?;
                self.wall_removed = true;
            }
        }
        let mut mag = 0.0;
        let applied = self.push.and_then(|(b, p)| {
            (t + 0.5 * h >= p.on && t + 0.5 * h < p.off).then(|| {
                mag = p.force.iter().map(|f| f * f).sum::<f64>().sqrt();
                (b, p.force)
            })
        });
        engine.set_applied(applied);
        Ok(mag)
    }
}

/// The co-simulation of one controller (see the module docs).
#[allow(clippy::too_many_arguments)]
fn cosim<L, const N: usize, const F: usize>(
    desc: &TreeDesc<N, F>,
    model: &Tree<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    cs: &ContactScenario,
    hand0: &[f64; 3],
    duration: f64,
    substeps: usize,
    known: ExternalTorque,
) -> Result<(Vec<ContactSample>, f64)>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    if substeps == 0 {
        bail!("substeps must be at least 1");
    }
    let h = ctl.period();
    let dt = h / substeps as f64;
    let contact = geometry(desc, cs, hand0)?;
    let xml = mjcf::mjcf(desc, cs.name, &contact, dt, INTEGRATOR);
    let mut engine = Engine::<N>::new(&xml, desc.bodies.map(|b| b.name))?;
    let mut events = Events {
        wall_body: match cs.wall {
            Some(_) => Some(engine.body_id("wall_body")?),
            None => None,
        },
        wall_removed_at: cs.wall.and_then(|w| w.removed_at),
        wall_removed: false,
        push: match cs.push {
            Some(p) => Some((engine.body_id(p.body)?, p)),
            None => None,
        },
    };
    engine.set_state(&q0, &SVector::zeros());
    let steps = (duration / h).round() as usize;
    let mut samples = Vec::with_capacity(steps + 1);
    let mut work = Work::default();
    // The environment's mean joint torque over the period that just ended.
    let mut external = SVector::<f64, N>::zeros();
    // A firmware without torque sensing may estimate it instead: `step`
    // then books its observer's estimate.
    if let ExternalTorque::Observed { gain, threshold } = known {
        let observer = phic::observer::MomentumObserver::<f64, N>::new(gain, threshold, h)
            .map_err(|e| anyhow!("observer: {e}"))?;
        ctl.set_observer(Some(observer))
            .map_err(|e| anyhow!("observer_gain: {e}"))?;
    }
    let (mut s0, mut h0) = (f64::NAN, f64::NAN);
    let (mut balance, mut unconfirmed) = (0.0, 0.0);
    for k in 0..=steps {
        let t = k as f64 * h;
        let applied = events.apply(t, h, &mut engine)?;
        engine.forward();
        let (q, qd) = (engine.q(), engine.qd());
        let stepped = if known == ExternalTorque::Sensed {
            ctl.step_with_external(model, &q, &qd, &external)
        } else {
            ctl.step(model, &q, &qd)
        };
        let (tau, fallback) = match stepped {
            Ok(out) => (out.torque, false),
            Err(_) => (ctl.fallback_torque(&qd, 1.0), true),
        };
        let d = ctl.output().diagnostics;
        if let (Some(o), false) = (ctl.observer(), fallback) {
            balance += o.balance();
            unconfirmed += o.unconfirmed();
        }
        let (u, kin) = engine.mechanical_energy();
        if k == 0 {
            s0 = d.storage;
            h0 = u + kin;
        }
        let (cf, nc) = engine.contact_normal_force();
        let hand = model
            .frame_pose(phic::model::FrameId(0), &q)
            .map(|p| p.translation.vector.into())
            .unwrap_or([f64::NAN; 3]);
        samples.push(ContactSample {
            t,
            kinetic: d.kinetic,
            potential: d.potential,
            tanks: d.tanks,
            storage: d.storage,
            level_potential: d.levels().iter().map(|l| l.potential).collect(),
            level_tank: d
                .levels()
                .iter()
                .map(|l| l.tank.unwrap_or(f64::NAN))
                .collect(),
            level_debt: d.levels().iter().map(|l| l.debt).collect(),
            spring_scale_1: d.levels().first().map_or(f64::NAN, |l| l.spring_scale),
            global_tank: d.global.map_or(f64::NAN, |g| g.energy),
            global_debt: d.global.map_or(f64::NAN, |g| g.debt),
            work,
            generated: d.storage - s0 - work.env(),
            mechanical: u + kin,
            balance_error: (u + kin) - h0 - work.motor - work.env(),
            observer_balance: balance,
            observer_unconfirmed: unconfirmed,
            contact_force: cf,
            contacts: nc,
            applied_force: applied,
            hand,
            q: q.iter().copied().collect(),
            qd: qd.iter().copied().collect(),
            tau: tau.iter().copied().collect(),
            fallback,
        });
        if k == steps {
            break;
        }
        let period = engine
            .step(&tau, substeps)
            .map_err(|e| anyhow!("{} at t = {t:.4} s: {e}", cs.name))?;
        external = period.external_torque;
        let w = period.work;
        work.motor += w.motor;
        work.contact += w.contact;
        work.applied += w.applied;
        let last = engine.qd();
        if !last.iter().all(|v| v.is_finite()) {
            break;
        }
    }
    Ok((samples, dt))
}

/// Runs one controller on a contact scenario.
pub fn run(cs: &ContactScenario, kind: Kind, opts: &CosimOptions) -> Result<ContactRun> {
    let mut sets: Vec<&str> = cs.sets.to_vec();
    sets.extend(opts.sets.iter().map(String::as_str));
    let sc = base_scenario(cs.robot, opts.rate, &sets)?;
    let duration = opts.duration.unwrap_or(cs.duration);
    if !(duration.is_finite() && duration > 0.0) {
        bail!("the duration must be a positive number of seconds");
    }
    let period = sc.period();
    let (samples, timestep) = match cs.robot {
        Robot::Panda => {
            let (plant, mut ctl, q0) = run::panda_setup(&sc, kind)?;
            let hand0 = phic::paper::hand_position(&plant.model, phic_urdf::panda::HAND, &q0)
                .map_err(|e| anyhow!("{e}"))?;
            let reference = hand0 + SVector::<f64, 3>::from(cs.hand_offset);
            ctl.levels_mut()
                .0
                .set_reference(reference)
                .map_err(|e| anyhow!("{e}"))?;
            ctl.reset(&plant.model, &q0).map_err(|e| anyhow!("{e}"))?;
            cosim(
                run::panda_desc()?,
                &plant.model,
                &mut ctl,
                q0,
                cs,
                &hand0.into(),
                duration,
                opts.substeps,
                sc.external_torque(),
            )?
        }
        Robot::Planar => {
            let (plant, mut ctl, q0) = run::planar_setup(&sc, kind)?;
            ctl.reset(&plant.model, &q0).map_err(|e| anyhow!("{e}"))?;
            let hand0: [f64; 3] = plant
                .model
                .frame_pose(phic::model::TCP, &q0)
                .map_err(|e| anyhow!("{e}"))?
                .translation
                .vector
                .into();
            cosim(
                &phic::model::PLANAR_ARM,
                &plant.model,
                &mut ctl,
                q0,
                cs,
                &hand0,
                duration,
                opts.substeps,
                sc.external_torque(),
            )?
        }
    };
    Ok(ContactRun {
        kind,
        samples,
        timestep,
        period,
        external_torque: sc.external_torque(),
    })
}

/// Runs the three controllers (classical, local, global).
pub fn compare(cs: &ContactScenario, opts: &CosimOptions) -> Result<Vec<ContactRun>> {
    Kind::ALL.iter().map(|&k| run(cs, k, opts)).collect()
}

/// The CSV header of a run with `levels` levels and `joints` joints.
pub fn csv_header(levels: usize, joints: usize) -> Vec<String> {
    let mut h: Vec<String> = [
        "t[s]",
        "T[J]",
        "V[J]",
        "E[J]",
        "E_global[J]",
        "S[J]",
        "W_env[J]",
        "W_contact[J]",
        "W_applied[J]",
        "W_motor[J]",
        "generated[J]",
        "H_mujoco[J]",
        "balance_error[J]",
        "W_bal[J]",
        "unconfirmed[J]",
        "F_contact[N]",
        "contacts[-]",
        "F_applied[N]",
        "hand_x[m]",
        "hand_y[m]",
        "hand_z[m]",
        "fallback[-]",
        "sigma_1[-]",
        "D_global[J]",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for i in 1..=levels {
        h.push(format!("V_{i}[J]"));
        h.push(format!("E_{i}[J]"));
        h.push(format!("D_{i}[J]"));
    }
    for p in ["q", "qd", "tau"] {
        for j in 1..=joints {
            h.push(format!("{p}_{j}"));
        }
    }
    h
}

/// Writes every `every`-th sample of `run` as CSV (empty field: no such tank).
pub fn write_csv(path: &Path, run: &ContactRun, every: usize) -> Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    let first = run.samples.first();
    let levels = first.map_or(0, |x| x.level_potential.len());
    let joints = first.map_or(0, |x| x.q.len());
    w.write_record(csv_header(levels, joints))?;
    let num = |v: f64| {
        if v.is_nan() {
            String::new()
        } else {
            format!("{v:e}")
        }
    };
    for x in run.samples.iter().step_by(every.max(1)) {
        let mut r = vec![
            num(x.t),
            num(x.kinetic),
            num(x.potential),
            num(x.tanks),
            num(x.global_tank),
            num(x.storage),
            num(x.work.env()),
            num(x.work.contact),
            num(x.work.applied),
            num(x.work.motor),
            num(x.generated),
            num(x.mechanical),
            num(x.balance_error),
            num(x.observer_balance),
            num(x.observer_unconfirmed),
            num(x.contact_force),
            x.contacts.to_string(),
            num(x.applied_force),
            num(x.hand[0]),
            num(x.hand[1]),
            num(x.hand[2]),
            u8::from(x.fallback).to_string(),
            num(x.spring_scale_1),
            num(x.global_debt),
        ];
        for ((v, e), d) in x
            .level_potential
            .iter()
            .zip(&x.level_tank)
            .zip(&x.level_debt)
        {
            r.push(num(*v));
            r.push(num(*e));
            r.push(num(*d));
        }
        for v in x.q.iter().chain(&x.qd).chain(&x.tau) {
            r.push(num(*v));
        }
        w.write_record(r)?;
    }
    w.flush()?;
    Ok(())
}

/// The JSON summary of a comparison.
pub fn summary(cs: &ContactScenario, runs: &[ContactRun], check: Option<(f64, f64)>) -> Value {
    let mut controllers = serde_json::Map::new();
    for r in runs {
        controllers.insert(r.kind.name().into(), r.figures().to_json());
    }
    let first = runs.first();
    json!({
        "scenario": cs.name,
        "about": cs.about,
        "engine": format!("MuJoCo {MUJOCO_VERSION} (mujoco-rs 7.0.0)"),
        "integrator": "implicitfast (semi-implicit Euler: no velocity-dependent forces in the model)",
        "control_period_s": first.map(|r| r.period),
        "mujoco_timestep_s": first.map(|r| r.timestep),
        "controller_path": first.map(|r| format!(
            "{} once per period, torque held (gravity compensated with g(q_k))",
            r.external_torque.describe()
        )),
        "duration_s": first.and_then(|r| r.samples.last()).map(|x| x.t),
        "wall": cs.wall.map(|w| json!({"axis": w.axis, "sign": w.sign, "face_m": w.face, "removed_at_s": w.removed_at})),
        "push": cs.push.map(|p| json!({"body": p.body, "force_N": p.force, "on_s": p.on, "off_s": p.off})),
        "hand_offset_m": cs.hand_offset,
        "generated_definition": "max over t of S(t) - S(0) - W_env(t), W_env = energy the environment put into the robot (contact + applied forces); > 0: the loop produced energy",
        "dynamics_cross_check": check.map(|(m, b)| json!({"mass_matrix_rel": m, "bias_rel": b})),
        "controllers": controllers,
    })
}

/// `phic-sim contact <scenario>`: runs the three controllers, writes
/// `<controller>.csv` (every 10th sample, 10 ms), `summary.json` and the
/// figures into `out` (default `out/<scenario>`), prints one line per
/// controller. `all` runs every scenario into `out/contact/<scenario>`.
pub fn command(
    name: &str,
    out: Option<std::path::PathBuf>,
    duration: Option<f64>,
    substeps: usize,
    sets: Vec<String>,
    no_plots: bool,
) -> Result<()> {
    let list: Vec<ContactScenario> = if name == "all" {
        SCENARIOS.to_vec()
    } else {
        vec![scenario(name)?]
    };
    let opts = CosimOptions {
        substeps,
        duration,
        rate: None,
        sets,
    };
    let (mcheck, pcheck) = (
        cross_check(run::panda_desc()?, 20, 1)?,
        cross_check(&phic::model::PLANAR_ARM, 20, 1)?,
    );
    eprintln!(
        "MuJoCo {MUJOCO_VERSION} vs phic at 20 random states: panda |dM|/|M| = {:.1e}, |db|/|b| = {:.1e}; planar {:.1e}, {:.1e}",
        mcheck.0, mcheck.1, pcheck.0, pcheck.1
    );
    for cs in &list {
        let dir = match (&out, name == "all") {
            (Some(o), true) => o.join(cs.name),
            (Some(o), false) => o.clone(),
            (None, true) => Path::new("out/contact").join(cs.name),
            (None, false) => Path::new("out").join(cs.name),
        };
        std::fs::create_dir_all(&dir)?;
        let runs = compare(cs, &opts)?;
        for r in &runs {
            write_csv(&dir.join(format!("{}.csv", r.kind.name())), r, 10)?;
            let f = r.figures();
            println!(
                "{:<15} {:<9} generated max {:+.3e} J at {:.3} s, given to env max {:.3e} J, S(0) {:.3e} J, \
                 F_contact max {:.1} N, T max {:.3e} J final {:.1e} J, balance err {:.1e} J{}",
                cs.name,
                r.kind.name(),
                f.max_generated,
                f.max_generated_time,
                f.max_given,
                f.initial_storage,
                f.max_contact_force,
                f.max_kinetic,
                f.final_kinetic,
                f.max_balance_error,
                if f.fallback_cycles > 0 {
                    format!(", {} fallback cycles", f.fallback_cycles)
                } else {
                    String::new()
                }
            );
        }
        let check = match cs.robot {
            Robot::Panda => mcheck,
            Robot::Planar => pcheck,
        };
        let summary = summary(cs, &runs, Some(check));
        std::fs::write(
            dir.join("summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
        if !no_plots {
            match super::plot::plots(cs, &runs, &dir) {
                Ok(files) => eprintln!("{}: {}", cs.name, files.join(", ")),
                Err(e) => eprintln!("phic-sim: warning: no plots for {}: {e:#}", cs.name),
            }
        }
    }
    Ok(())
}
