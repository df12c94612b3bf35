//! `phic-refgen`: writes the reference data the firmware checks itself against.
//!
//! For each scenario (planar Table I, Justin-like Sect. V-B, the Franka Panda
//! of `firmware/src/panda_model.rs` — generated from its URDF by `phic-sim
//! codegen` — with `paper::panda_controller`; all with local tanks at
//! h = 1 ms) it
//! 1. simulates the sampled closed loop in f64 (controller `step` once per
//!    period, torque held, plant integrated with RK4 over the period through
//!    `forward_dynamics`; gravity is in the plant and compensated by the
//!    controller's `g(q_k)`);
//! 2. cuts two segments of `STEPS` consecutive cycles out of it: the start
//!    transient and a window in which a local tank drains (`Ė_i < 0`);
//! 3. rounds each segment's inputs to f32 — the controller state `(x̂, E)` at
//!    the segment start, the references and every `(q, q̇)` — so that host and
//!    firmware are fed bit-identical inputs;
//! 4. replays each segment through an f32 and an f64 controller on the host
//!    and stores both torque sequences (and the total tank energy).
//!
//! File format (little endian), `data/<scenario>.bin`:
//! `b"PHIC"`, u32 version (1), u32 dof `n`, u32 state_len `s`, u32 ref_len `r`,
//! u32 segments; per segment: u32 steps, f32 ref[r], f32 state[s], then per
//! step f32 q[n], f32 qd[n], f32 tau32[n], f64 tau64[n], f32 tanks32, f64 tanks64.
//!
//! Usage: `phic-refgen [OUT_DIR]` (default `data` relative to the working directory).

use std::{
    fs,
    io::Write,
    path::{Path, PathBuf},
};

use nalgebra::SVector;
use phic::controller::{ControlLevels, Controller};
use phic::model::{justin, planar_arm, KinematicTree};
use phic::paper::{
    hand_poses, hand_position, justin_controller, justin_q0, panda_controller, planar_controller,
    planar_q0, JustinController, JustinParams, Kind, PandaController, PandaParams,
    PlanarController, PlanarParams,
};

/// The Panda as generated code (the firmware's own file).
// Generated: not formatted (a freshness test compares it with the generator).
#[rustfmt::skip]
#[allow(dead_code, clippy::approx_constant)]
#[path = "../../src/panda_model.rs"]
mod panda_model;

/// Control period [s].
const H: f64 = 1e-3;
/// Cycles per segment.
const STEPS: usize = 100;

/// The Justin-like step command: the configuration whose hand poses and torso
/// angles become the level-1 and level-2 references (feasible and consistent
/// by construction); level 3 keeps holding `justin_q0` (inconsistent).
const JUSTIN_STEP: [f64; 17] = [
    0.3, 0.15, -0.1, // torso
    0.2, 0.15, -0.1, 0.2, 0.1, -0.1, 0.1, // left arm
    -0.2, 0.1, 0.1, -0.2, -0.1, 0.1, 0.1, // right arm
];

fn rk4<const N: usize, const F: usize>(
    m: &KinematicTree<f64, N, F>,
    q: &mut SVector<f64, N>,
    qd: &mut SVector<f64, N>,
    tau: &SVector<f64, N>,
    h: f64,
) {
    let z = SVector::<f64, N>::zeros();
    phic::model::rk4_step(q, qd, h, |_, q, v| {
        let mut a = SVector::<f64, N>::zeros();
        m.forward_dynamics(q, v, tau, &z, &mut a).map(|()| a)
    })
    .expect("forward dynamics");
}

/// One recorded cycle of the f64 closed loop: the state before the cycle.
struct Cycle<const N: usize> {
    q: SVector<f64, N>,
    qd: SVector<f64, N>,
    ctrl_state: Vec<f64>,
    /// Sum of the local tanks' rates in this cycle [W].
    tank_rate: f64,
    /// The levels' modes after this cycle's step (bit `i`: level `i + 1`
    /// active).
    modes: u8,
}

struct Segment<const N: usize> {
    refs: Vec<f32>,
    state: Vec<f32>,
    q: Vec<[f32; N]>,
    qd: Vec<[f32; N]>,
}

fn to32<const N: usize>(v: &SVector<f64, N>) -> [f32; N] {
    core::array::from_fn(|i| v[i] as f32)
}

/// Start of the segment cut around the first cycle (after the start segment)
/// in which the tanks drain, or around the strongest drain if none exceeds the threshold.
fn drain_window<const N: usize>(cycles: &[Cycle<N>]) -> usize {
    let after = STEPS;
    let first = cycles[after..]
        .iter()
        .position(|c| c.tank_rate < -1e-3)
        .map(|i| i + after);
    let k = first.unwrap_or_else(|| {
        (after..cycles.len())
            .min_by(|&a, &b| cycles[a].tank_rate.total_cmp(&cycles[b].tank_rate))
            .unwrap_or(after)
    });
    k.saturating_sub(STEPS / 5)
        .clamp(after, cycles.len() - STEPS)
}

struct Writer(Vec<u8>);
impl Writer {
    fn u32(&mut self, v: usize) {
        self.0
            .extend_from_slice(&u32::try_from(v).expect("u32").to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        v.iter()
            .for_each(|x| self.0.extend_from_slice(&x.to_le_bytes()));
    }
    fn f64s(&mut self, v: &[f64]) {
        v.iter()
            .for_each(|x| self.0.extend_from_slice(&x.to_le_bytes()));
    }
}

/// The per-scenario operations the replay needs, for f32 and f64 alike.
trait Replay<const N: usize> {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &[f32; N]);
    /// One cycle: torque and total tank energy after the output.
    fn cycle(&mut self, q: &[f32; N], qd: &[f32; N]) -> (Vec<f64>, f64);
}

fn write_scenario<const N: usize>(
    name: &str,
    segs: &[Segment<N>],
    state_len: usize,
    ref_len: usize,
    r32: &mut dyn Replay<N>,
    r64: &mut dyn Replay<N>,
    out: &Path,
) {
    let mut w = Writer(Vec::new());
    w.0.extend_from_slice(b"PHIC");
    w.u32(1);
    w.u32(N);
    w.u32(state_len);
    w.u32(ref_len);
    w.u32(segs.len());
    let mut worst = 0.0f64;
    for s in segs {
        w.u32(s.q.len());
        w.f32s(&s.refs);
        w.f32s(&s.state);
        r32.start(&s.refs, &s.state, &s.q[0]);
        r64.start(&s.refs, &s.state, &s.q[0]);
        for (q, qd) in s.q.iter().zip(&s.qd) {
            let (t32, e32) = r32.cycle(q, qd);
            let (t64, e64) = r64.cycle(q, qd);
            w.f32s(q);
            w.f32s(qd);
            w.f32s(&t32.iter().map(|&x| x as f32).collect::<Vec<_>>());
            w.f64s(&t64);
            w.f32s(&[e32 as f32]);
            w.f64s(&[e64]);
            let scale = t64.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            let d = t32
                .iter()
                .zip(&t64)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            worst = worst.max(d / scale);
        }
    }
    let path = out.join(format!("{name}.bin"));
    fs::File::create(&path)
        .and_then(|mut f| f.write_all(&w.0))
        .expect("write reference data");
    println!(
        "refgen: {name}: {} segments x {} cycles, {} bytes -> {}; host f32 vs f64: max |dtau|/max(1,|tau|inf) = {worst:.3e}",
        segs.len(),
        STEPS,
        w.0.len(),
        path.display()
    );
}

// ---------------------------------------------------------------- planar

struct PlanarReplay<T: phic::Real> {
    model: KinematicTree<T, 6, 1>,
    ctrl: PlanarController<T>,
}

impl<T: phic::Real + From<f32> + Into<f64>> PlanarReplay<T> {
    fn new() -> Self {
        Self::with(&PlanarParams::default())
    }
    fn with(params: &PlanarParams) -> Self {
        Self {
            model: planar_arm().expect("model"),
            ctrl: planar_controller(params, Kind::LocalTanks, nalgebra::convert(H))
                .expect("controller"),
        }
    }
}

/// The planar fade scenario (issue 16 item 5): Table I with the level-3
/// reference `q_2^d = −1.0 rad`, which drives level 3 towards an algorithmic
/// singularity (continuous time, without a fade band: singular at
/// t ≈ 0.67 s), and the fade band `[c_off, c_on] = [0.05, 0.2]` on the
/// fadeable levels 2–4. In the sampled f64 loop level 3 fades out at cycle 93
/// and back in at cycle 143 (and again out at 505, in at 618). Must equal the
/// firmware's `planar_fade_params`.
fn planar_fade_params() -> PlanarParams {
    PlanarParams {
        q2_goal: -1.0,
        fade: Some([0.05, 0.2]),
        ..PlanarParams::default()
    }
}

/// `planar_fade.bin`: one segment of the sampled f64 closed loop of
/// [`planar_fade_params`], starting with every level active (so that
/// `reset` + `set_state` restore the controller) `STEPS/5` cycles before the
/// first mode switch of the run: level 3 fades out (cycle 93) and back in
/// (cycle 143) inside it. (The next window, around cycle 504, has level 1
/// at a relative conditioning of 0.027, where f32 and f64 differ by 7 %:
/// level 1 cannot fade, and that is not what this scenario checks.)
fn planar_fade(out: &Path) {
    let params = planar_fade_params();
    let model = planar_arm::<f64>().expect("model");
    let mut ctrl = planar_controller::<f64>(&params, Kind::LocalTanks, H).expect("controller");
    let cycles = closed_loop(&model, &mut ctrl, planar_q0::<f64>(), 3000);
    let n = ctrl.state_len();
    let all = cycles[0].modes;
    let mut starts = Vec::new();
    let mut from = 1;
    while starts.is_empty() {
        // The first cycle at or after `from` whose step changed the modes.
        let Some(k) = (from..cycles.len()).find(|&k| cycles[k].modes != cycles[k - 1].modes) else {
            break;
        };
        // Start STEPS/5 cycles before, at a cycle entered with every level
        // active (the modes after the previous cycle's step).
        let mut s = k.saturating_sub(STEPS / 5).max(from);
        while s > 1 && s < k && cycles[s - 1].modes != all {
            s += 1;
        }
        let s = s.min(cycles.len() - STEPS);
        if cycles[s.saturating_sub(1)].modes == all || s == 0 {
            let switches = (s + 1..s + STEPS)
                .filter(|&j| cycles[j].modes != cycles[j - 1].modes)
                .count();
            println!(
                "refgen: planar_fade: segment at cycle {s} (t = {:.3} s): {switches} mode switches, modes {:05b} -> {:05b}",
                s as f64 * H,
                cycles[s].modes,
                cycles[s + STEPS - 1].modes
            );
            starts.push(s);
        }
        from = s + STEPS;
        // Skip to the next cycle entered with every level active.
        while from < cycles.len() && cycles[from - 1].modes != all {
            from += 1;
        }
        if from + STEPS > cycles.len() {
            break;
        }
    }
    assert!(!starts.is_empty(), "planar_fade: no mode switch in the run");
    let segs: Vec<Segment<6>> = starts.iter().map(|&k| cut(&cycles, k, vec![])).collect();
    write_scenario(
        "planar_fade",
        &segs,
        n,
        0,
        &mut PlanarReplay::<f32>::with(&params),
        &mut PlanarReplay::<f64>::with(&params),
        out,
    );
}

impl<T: phic::Real + From<f32> + Into<f64>> Replay<6> for PlanarReplay<T> {
    fn start(&mut self, _refs: &[f32], state: &[f32], q: &[f32; 6]) {
        let q = SVector::<T, 6>::from_fn(|i, _| q[i].into());
        self.ctrl.reset(&self.model, &q).expect("reset");
        let s: Vec<T> = state.iter().map(|&x| x.into()).collect();
        self.ctrl.set_state(&s).expect("set_state");
    }
    fn cycle(&mut self, q: &[f32; 6], qd: &[f32; 6]) -> (Vec<f64>, f64) {
        let q = SVector::<T, 6>::from_fn(|i, _| q[i].into());
        let qd = SVector::<T, 6>::from_fn(|i, _| qd[i].into());
        let o = self.ctrl.step(&self.model, &q, &qd).expect("step");
        (
            o.torque.iter().map(|&x| x.into()).collect(),
            o.diagnostics.tanks.into(),
        )
    }
}

fn tank_rate(d: &phic::controller::Diagnostics<f64>) -> f64 {
    d.levels().iter().map(|l| l.tank_rate).sum()
}

/// The sampled closed loop from `q0` at rest: `Controller::step` once per
/// `H`, torque held, plant integrated with RK4 over `H`; records every cycle.
fn closed_loop<L, const N: usize, const F: usize>(
    model: &KinematicTree<f64, N, F>,
    ctrl: &mut Controller<f64, KinematicTree<f64, N, F>, L, N>,
    q0: SVector<f64, N>,
    count: usize,
) -> Vec<Cycle<N>>
where
    L: ControlLevels<f64, KinematicTree<f64, N, F>, N>,
{
    let (mut q, mut qd) = (q0, SVector::<f64, N>::zeros());
    ctrl.reset(model, &q).expect("reset");
    let n = ctrl.state_len();
    let mut cycles = Vec::new();
    for _ in 0..count {
        let mut s = vec![0.0; n];
        ctrl.state(&mut s).expect("state");
        let o = ctrl.step(model, &q, &qd).expect("step");
        let tau = o.torque;
        let tank_rate = tank_rate(&o.diagnostics);
        let modes = ctrl
            .active_levels()
            .iter()
            .enumerate()
            .fold(0u8, |m, (i, &a)| m | (u8::from(a) << i));
        cycles.push(Cycle {
            q,
            qd,
            ctrl_state: s,
            tank_rate,
            modes,
        });
        rk4(model, &mut q, &mut qd, &tau, H);
    }
    cycles
}

fn planar(out: &Path) {
    let model = planar_arm::<f64>().expect("model");
    let mut ctrl = planar_controller::<f64>(&PlanarParams::default(), Kind::LocalTanks, H)
        .expect("controller");
    let cycles = closed_loop(&model, &mut ctrl, planar_q0::<f64>(), 3000);
    let n = ctrl.state_len();
    let drain = drain_window(&cycles);
    println!(
        "refgen: planar: drain segment starts at cycle {drain} (t = {:.3} s)",
        drain as f64 * H
    );
    let segs: Vec<Segment<6>> = [0, drain]
        .iter()
        .map(|&k| cut(&cycles, k, vec![]))
        .collect();
    write_scenario(
        "planar",
        &segs,
        n,
        0,
        &mut PlanarReplay::<f32>::new(),
        &mut PlanarReplay::<f64>::new(),
        out,
    );
}

fn cut<const N: usize>(cycles: &[Cycle<N>], k: usize, refs: Vec<f32>) -> Segment<N> {
    Segment {
        refs,
        state: cycles[k].ctrl_state.iter().map(|&x| x as f32).collect(),
        q: cycles[k..k + STEPS].iter().map(|c| to32(&c.q)).collect(),
        qd: cycles[k..k + STEPS].iter().map(|c| to32(&c.qd)).collect(),
    }
}

// ---------------------------------------------------------------- Justin

struct JustinReplay<T: phic::Real> {
    model: KinematicTree<T, 17, 2>,
    ctrl: JustinController<T>,
}

impl<T: phic::Real + From<f32> + Into<f64>> JustinReplay<T> {
    fn new() -> Self {
        let model = justin().expect("model");
        let ctrl = justin_controller(
            &JustinParams::default(),
            Kind::LocalTanks,
            &model,
            &justin_q0(),
            nalgebra::convert(H),
        )
        .expect("controller");
        Self { model, ctrl }
    }
}

impl<T: phic::Real + From<f32> + Into<f64>> Replay<17> for JustinReplay<T> {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &[f32; 17]) {
        let l = self.ctrl.levels_mut();
        l.0.set_reference(SVector::from_fn(|i, _| refs[i].into()))
            .expect("ref 1");
        l.1.set_reference(SVector::from_fn(|i, _| refs[12 + i].into()))
            .expect("ref 2");
        let q = SVector::<T, 17>::from_fn(|i, _| q[i].into());
        self.ctrl.reset(&self.model, &q).expect("reset");
        let s: Vec<T> = state.iter().map(|&x| x.into()).collect();
        self.ctrl.set_state(&s).expect("set_state");
    }
    fn cycle(&mut self, q: &[f32; 17], qd: &[f32; 17]) -> (Vec<f64>, f64) {
        let q = SVector::<T, 17>::from_fn(|i, _| q[i].into());
        let qd = SVector::<T, 17>::from_fn(|i, _| qd[i].into());
        let o = self.ctrl.step(&self.model, &q, &qd).expect("step");
        (
            o.torque.iter().map(|&x| x.into()).collect(),
            o.diagnostics.tanks.into(),
        )
    }
}

fn justin_scenario(out: &Path) {
    let model = justin::<f64>().expect("model");
    let q0 = justin_q0::<f64>();
    let mut ctrl = justin_controller(&JustinParams::default(), Kind::LocalTanks, &model, &q0, H)
        .expect("controller");
    let target = q0 + SVector::<f64, 17>::from(JUSTIN_STEP);
    let hands = hand_poses(&model, &target).expect("hand poses");
    // Rounded to f32 once: the closed loop, the host replays and the firmware use these values.
    let refs: Vec<f32> = hands
        .iter()
        .chain(target.iter().take(3))
        .map(|&x| x as f32)
        .collect();
    let r64: Vec<f64> = refs.iter().map(|&x| f64::from(x)).collect();
    ctrl.levels_mut()
        .0
        .set_reference(SVector::from_fn(|i, _| r64[i]))
        .expect("ref 1");
    ctrl.levels_mut()
        .1
        .set_reference(SVector::from_fn(|i, _| r64[12 + i]))
        .expect("ref 2");
    let cycles = closed_loop(&model, &mut ctrl, q0, 2000);
    let n = ctrl.state_len();
    let drain = drain_window(&cycles);
    println!(
        "refgen: justin: drain segment starts at cycle {drain} (t = {:.3} s)",
        drain as f64 * H
    );
    let segs: Vec<Segment<17>> = [0, drain]
        .iter()
        .map(|&k| cut(&cycles, k, refs.clone()))
        .collect();
    write_scenario(
        "justin",
        &segs,
        n,
        15,
        &mut JustinReplay::<f32>::new(),
        &mut JustinReplay::<f64>::new(),
        out,
    );
}

// ---------------------------------------------------------------- Panda

/// Franka's home posture `(0, −π/4, 0, −3π/4, 0, π/2, π/4)` (rad), as
/// `phic_urdf::panda::Q_HOME`; the firmware has the same constant.
const PANDA_Q0: [f64; 7] = [
    0.0,
    -core::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * core::f64::consts::FRAC_PI_4,
    0.0,
    core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_4,
];
/// The elbow joint `panda_joint4` (level 2).
const PANDA_ELBOW: usize = 3;
/// The Panda step command: hand position offset [m] (level 1) and elbow
/// offset [rad] (level 2), as the first step of `sim-host/scenarios/panda.toml`
/// but applied at t = 0; level 3 keeps the home posture (inconsistent).
const PANDA_HAND_STEP: [f64; 3] = [0.10, 0.0, 0.0];
const PANDA_ELBOW_STEP: f64 = 0.2;

struct PandaReplay<T: phic::Real> {
    model: KinematicTree<T, 7, 2>,
    ctrl: PandaController<T, 2>,
}

fn panda_setup<T: phic::Real>() -> (KinematicTree<T, 7, 2>, PandaController<T, 2>) {
    let model = KinematicTree::new(&panda_model::PANDA).expect("model");
    let q0 = SVector::<T, 7>::from_fn(|i, _| nalgebra::convert(PANDA_Q0[i]));
    let ctrl = panda_controller(
        &PandaParams::default(),
        Kind::LocalTanks,
        &model,
        panda_model::PANDA_PANDA_HAND,
        PANDA_ELBOW,
        &q0,
        nalgebra::convert(H),
    )
    .expect("controller");
    (model, ctrl)
}

impl<T: phic::Real + From<f32> + Into<f64>> Replay<7> for PandaReplay<T> {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &[f32; 7]) {
        let l = self.ctrl.levels_mut();
        l.0.set_reference(SVector::from_fn(|i, _| refs[i].into()))
            .expect("ref 1");
        l.1.set_reference(SVector::from_fn(|_, _| refs[3].into()))
            .expect("ref 2");
        let q = SVector::<T, 7>::from_fn(|i, _| q[i].into());
        self.ctrl.reset(&self.model, &q).expect("reset");
        let s: Vec<T> = state.iter().map(|&x| x.into()).collect();
        self.ctrl.set_state(&s).expect("set_state");
    }
    fn cycle(&mut self, q: &[f32; 7], qd: &[f32; 7]) -> (Vec<f64>, f64) {
        let q = SVector::<T, 7>::from_fn(|i, _| q[i].into());
        let qd = SVector::<T, 7>::from_fn(|i, _| qd[i].into());
        let o = self.ctrl.step(&self.model, &q, &qd).expect("step");
        (
            o.torque.iter().map(|&x| x.into()).collect(),
            o.diagnostics.tanks.into(),
        )
    }
}

fn panda_replay<T: phic::Real>() -> PandaReplay<T> {
    let (model, ctrl) = panda_setup();
    PandaReplay { model, ctrl }
}

fn panda_scenario(out: &Path) {
    let (model, mut ctrl) = panda_setup::<f64>();
    let q0 = SVector::<f64, 7>::from(PANDA_Q0);
    let hand = hand_position(&model, panda_model::PANDA_PANDA_HAND, &q0).expect("hand")
        + SVector::<f64, 3>::from(PANDA_HAND_STEP);
    // Rounded to f32 once: the closed loop, the host replays and the firmware use these values.
    let refs: Vec<f32> = hand
        .iter()
        .copied()
        .chain([q0[PANDA_ELBOW] + PANDA_ELBOW_STEP])
        .map(|x| x as f32)
        .collect();
    let r64: Vec<f64> = refs.iter().map(|&x| f64::from(x)).collect();
    ctrl.levels_mut()
        .0
        .set_reference(SVector::from_fn(|i, _| r64[i]))
        .expect("ref 1");
    ctrl.levels_mut()
        .1
        .set_reference(SVector::from_fn(|_, _| r64[3]))
        .expect("ref 2");
    let cycles = closed_loop(&model, &mut ctrl, q0, 2000);
    let n = ctrl.state_len();
    let drain = drain_window(&cycles);
    println!(
        "refgen: panda: drain segment starts at cycle {drain} (t = {:.3} s)",
        drain as f64 * H
    );
    let segs: Vec<Segment<7>> = [0, drain]
        .iter()
        .map(|&k| cut(&cycles, k, refs.clone()))
        .collect();
    write_scenario(
        "panda",
        &segs,
        n,
        4,
        &mut panda_replay::<f32>(),
        &mut panda_replay::<f64>(),
        out,
    );
}

fn main() {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "data".into()));
    fs::create_dir_all(&out).expect("create output directory");
    planar(&out);
    planar_fade(&out);
    justin_scenario(&out);
    panda_scenario(&out);
}
