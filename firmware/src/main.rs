//! phic on a Cortex-M4F: runs the planar (Table I, 5 levels), the
//! Justin-like (Sect. V-B, 3 levels) and the Franka Panda (3 levels, model
//! generated from its URDF by `phic-sim codegen` into `src/panda_model.rs`)
//! local-tank controllers in f32 on recorded
//! closed-loop state sequences, compares the torques with the host's f32 and
//! f64 results (`data/*.bin`, written by `refgen`), measures instructions,
//! stack and exits through semihosting: status 0 only if every check passed.
//!
//! Logging: plain semihosting prints (`hprintln!`), see README.
//!
//! Instruction counting: QEMU runs with `-icount shift=0`, so the virtual clock
//! advances exactly 1 ns per executed instruction. SysTick on the processor
//! clock (25 MHz on MPS2, one tick per 40 ns) then counts one tick per
//! [`INSTR_PER_TICK`] instructions; [`calibrate`] checks that factor against a
//! loop of known length at start-up (a failed check fails the run).
#![no_std]
#![no_main]

/// Text output: semihosting stdout, or stderr when the defmt log (feature
/// `defmt`) owns stdout — defmt frames and text must not share a stream.
macro_rules! say {
    ($($t:tt)*) => {{
        #[cfg(not(feature = "defmt"))]
        cortex_m_semihosting::hprintln!($($t)*);
        #[cfg(feature = "defmt")]
        cortex_m_semihosting::heprintln!($($t)*);
    }};
}

#[cfg(feature = "defmt")]
use defmt_semihosting as _;

/// The Franka Panda, generated from `urdf/data/panda.urdf` (fingers locked
/// at 0.02 m; frames `panda_hand`, `panda_link4`) by `phic-sim codegen`.
// Generated: not formatted (a freshness test compares it with the generator).
#[rustfmt::skip]
#[allow(dead_code, clippy::approx_constant)]
mod panda_model;
mod profile;
mod stack;

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use nalgebra::SVector;
use panic_semihosting as _;
use phic::controller::Output;
use phic::model::{justin, planar_arm};
use phic::paper::{
    justin_controller, justin_q0, planar_controller, JustinParams, Kind, PlanarParams,
};

static PLANAR: &[u8] = include_bytes!("../data/planar.bin");
/// The planar fade scenario (issue 16 item 5; `planar_fade_params`).
static PLANAR_FADE: &[u8] = include_bytes!("../data/planar_fade.bin");
static JUSTIN: &[u8] = include_bytes!("../data/justin.bin");
static PANDA: &[u8] = include_bytes!("../data/panda.bin");

/// Instructions per SysTick tick under `-icount shift=0` (1 ns each) with the
/// 25 MHz MPS2 system clock.
const INSTR_PER_TICK: u32 = 40;
/// Torque tolerance against the host f32 run: `‖Δτ‖∞ ≤ TOL_F32 · max(1, ‖τ‖∞)`.
const TOL_F32: f32 = 1e-4;
/// Torque tolerance against the host f64 run (see README for the derivation).
const TOL_F64: f32 = 1e-3;
/// Torque tolerance against the host f64 run in the planar fade scenario:
/// next to an algorithmic singularity the level inertias are ill-conditioned
/// by up to `1/c_i` (relative conditioning down to `c_off = 0.05` on the
/// fading level, 0.1 on the others), so the f32 forward error is up to
/// ~20 × that of the regular scenarios (measured on the host: 5.2e-3).
const TOL_F64_FADE: f32 = 1e-2;

/// Limits of one scenario: instructions per step and RAM (static + stack).
struct Budget {
    instructions: u32,
    ram: usize,
}
/// The budgets the project set (issue "Prove it runs on an MCU"), always
/// enforced.
const PLANAR_BUDGET: Budget = Budget {
    instructions: 60_000,
    ram: 16 * 1024,
};
const JUSTIN_BUDGET: Budget = Budget {
    instructions: 500_000,
    ram: 64 * 1024,
};
/// The Panda budget (issue "Bring your own robot").
const PANDA_BUDGET: Budget = Budget {
    instructions: 250_000,
    ram: 40 * 1024,
};
/// Regression ceilings, always enforced: the measured figures plus about
/// 10 %, capped at the budgets (planar 32.7 k instructions / 10.5 KiB with the
/// hold compensation and the midpoint spring of `step`, controller/hold.rs;
/// 30.9 k with the sampled-data booking alone, 29.7 k / 9.0 KB before it;
/// Justin-like 0.42 M / 59.2 KiB with the hold compensation, 0.40 M since
/// the closed-form rank-2 damping design and Laguerre's `λ_min`, 0.42 M /
/// 63.5 KiB before them; 0.39 M / 59.3 KiB since the row formula of `Ṗ₂`
/// and the pivot-column factor of level 3, docs/performance.md). A change
/// that makes a step slower or bigger than this fails. Planar RAM raised
/// from 11 KiB to 11.5 KiB with the levels' debt (docs/tanks.md §9, "A
/// debt"): measured 11 216 B before it (48 B under the old ceiling),
/// 11 316 B after (+100 B: `debt` in each level's state, booking and
/// diagnostics, and in the 8 diagnostics slots), far inside the 16 KiB budget.
/// Raised to 12 KiB (the fade scenario's to 13 KiB) with the controller's
/// momentum observer slot (`Controller::set_observer`, docs/observer.md):
/// measured 11 488 / 12 672 B before it, 11 612 / 12 796 B after (+116 B
/// static: the unset observer and the torque held; +8 B stack), 4 B under
/// the fade scenario's old ceiling, which the `defmt` build of `run.sh`
/// then failed. Instructions lowered from 36 k to 32 k when the tasks began
/// reading the model's forward pass (`model::Pass`, docs/performance.md
/// piece 15): measured 32 920 before it, 29 040 after.
const PLANAR_CEILING: Budget = Budget {
    instructions: 32_000,
    ram: 12 * 1024,
};
/// The planar fade scenario (measured 49.8 k instructions at a mode-switch
/// step, 33.2 k mean; 11.6 KiB) plus about 10 %, capped at the budget;
/// instructions lowered from 55 k to 53 k with the shared pass (51 800 →
/// 47 920).
const PLANAR_FADE_CEILING: Budget = Budget {
    instructions: 53_000,
    ram: 13 * 1024,
};
/// Lowered from 430 k to 420 k with the shared pass (388 400 → 378 960).
const JUSTIN_CEILING: Budget = Budget {
    instructions: 420_000,
    ram: 64 * 1024,
};
/// The Panda's measured figures (48.8 k instructions, 15.2 KiB) plus about
/// 10 %, capped at the budget. RAM raised from 17 KiB to 18 KiB with the
/// joint-limit barrier as a port of the sampled booking (docs/tanks.md §9):
/// measured 16.9 KiB before it (112 B under the old ceiling), 17.3 KiB after
/// (+160 B static: the levels' `Q_iᵀ τ_b`, `LevelDiagnostics::barrier_work`;
/// +256 B stack: the larger diagnostics), far inside the 40 KiB budget.
const PANDA_CEILING: Budget = Budget {
    instructions: 54_000,
    ram: 18 * 1024,
};

/// The modes as a bit mask (bit `i`: level `i + 1` active).
fn modes(active: &[bool; phic::controller::MAX_LEVELS]) -> u8 {
    active
        .iter()
        .enumerate()
        .fold(0u8, |m, (i, &a)| m | (u8::from(a) << i))
}

/// Little-endian reader over the reference data (format: see refgen).
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn bytes<const K: usize>(&mut self) -> [u8; K] {
        let mut out = [0u8; K];
        if let Some(s) = self.b.get(self.at..self.at + K) {
            out.copy_from_slice(s);
        } else {
            panic!("reference data truncated at byte {}", self.at);
        }
        self.at += K;
        out
    }
    fn u32(&mut self) -> usize {
        u32::from_le_bytes(self.bytes()) as usize
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.bytes())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.bytes())
    }
    fn vec<const N: usize>(&mut self) -> SVector<f32, N> {
        SVector::from_fn(|_, _| self.f32())
    }
}

/// What one scenario measured.
#[derive(Default)]
struct Figures {
    steps: usize,
    max_instr: u32,
    sum_instr: u64,
    err32: f32,
    err64: f32,
    tank_err32: f32,
    failures: usize,
    /// Stack high-water of the step [B], measured from the stack top.
    stack: usize,
    /// Stack depth at the entry of `replay` (main and the scenario's frames) [B].
    entry_depth: usize,
    /// The tolerance against the host f64 run.
    tol64: f32,
    /// Mode switches (a level fading out or back in) seen during the replay.
    switches: usize,
}

/// Reads SysTick (counts down, 24 bit).
fn now() -> u32 {
    SYST::get_current()
}

fn ticks_since(start: u32) -> u32 {
    start.wrapping_sub(now()) & 0x00FF_FFFF
}

/// The control-law interface the replay needs, for both scenarios.
trait Scenario<const N: usize> {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &SVector<f32, N>);
    /// One `step`; returns the torque and the total tank energy.
    fn step(
        &mut self,
        q: &SVector<f32, N>,
        qd: &SVector<f32, N>,
    ) -> (SVector<f32, N>, f32, [f32; 4]);
    fn state_len(&self) -> usize;
    /// The levels' modes (bit `i`: level `i + 1` active).
    fn modes(&self) -> u8;
    /// Logs the last output's diagnostics as a defmt frame (feature `defmt`).
    fn log(&self, seg: usize, k: usize);
}

fn rel_err<const N: usize>(a: &SVector<f32, N>, b: &SVector<f32, N>) -> f32 {
    let scale = b.iter().fold(1.0f32, |m, x| m.max(x.abs()));
    (a - b).amax() / scale
}

/// Replays every segment of `data` through `s`, checking and timing each step.
#[inline(never)]
fn replay<const N: usize>(name: &str, data: &[u8], tol64: f32, s: &mut dyn Scenario<N>) -> Figures {
    let mut r = Reader { b: data, at: 0 };
    assert!(&r.bytes::<4>() == b"PHIC", "{name}: bad magic");
    assert!(r.u32() == 1, "{name}: version");
    assert!(r.u32() == N, "{name}: dof");
    let state_len = r.u32();
    assert!(
        state_len == s.state_len() && state_len <= 64,
        "{name}: state length"
    );
    let ref_len = r.u32();
    assert!(ref_len <= 16, "{name}: reference length");
    let segments = r.u32();
    let mut f = Figures {
        entry_depth: stack::top() - cortex_m::register::msp::read() as usize,
        tol64,
        ..Figures::default()
    };
    for seg in 0..segments {
        let steps = r.u32();
        let mut refs = [0f32; 16];
        refs.iter_mut().take(ref_len).for_each(|x| *x = r.f32());
        let mut state = [0f32; 64];
        state.iter_mut().take(state_len).for_each(|x| *x = r.f32());
        let mut started = false;
        let mut modes = 0u8;
        for k in 0..steps {
            let q = r.vec::<N>();
            let qd = r.vec::<N>();
            let t32 = r.vec::<N>();
            let t64 = SVector::<f32, N>::from_fn(|_, _| r.f64() as f32);
            let e32 = r.f32();
            let _e64 = r.f64();
            if !started {
                s.start(&refs[..ref_len], &state[..state_len], &q);
                started = true;
            }
            // Stack: paint before the step, scan right after it (depth from
            // the stack top: main, the scenario's frame holding model and
            // controller, the replay loop and the step; printing excluded).
            let probe = k % 10 == 0;
            if probe {
                stack::paint();
            }
            let t0 = now();
            let (tau, tanks, diag) = s.step(&q, &qd);
            let ticks = ticks_since(t0);
            if probe {
                f.stack = f.stack.max(stack::high_water());
            }
            let now_modes = s.modes();
            if k > 0 && now_modes != modes {
                f.switches += 1;
            }
            modes = now_modes;
            let instr = ticks * INSTR_PER_TICK;
            f.max_instr = f.max_instr.max(instr);
            f.sum_instr += u64::from(instr);
            f.steps += 1;
            let (d32, d64) = (rel_err(&tau, &t32), rel_err(&tau, &t64));
            let de = (tanks - e32).abs() / e32.abs().max(1.0);
            f.err32 = f.err32.max(d32);
            f.err64 = f.err64.max(d64);
            f.tank_err32 = f.tank_err32.max(de);
            let bad = !(d32 <= TOL_F32 && d64 <= tol64 && de <= TOL_F32);
            if bad {
                f.failures += 1;
            }
            if k % 25 == 0 || k + 1 == steps || bad {
                s.log(seg, k);
                print_step(name, seg, k, &tau, tanks, &diag, d32, d64, instr, bad);
            }
        }
    }
    f
}

/// One line per printed cycle (kept out of `replay` so that the formatting
/// machinery's stack frame is not part of the step's stack figure).
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn print_step<const N: usize>(
    name: &str,
    seg: usize,
    k: usize,
    tau: &SVector<f32, N>,
    tanks: f32,
    diag: &[f32; 4],
    d32: f32,
    d64: f32,
    instr: u32,
    bad: bool,
) {
    say!(
        "{} seg {} step {:3}: tau[0..3] = {:9.4} {:9.4} {:9.4}  |tau|inf = {:8.3}  E = {:.4} J  beta2,3 = {:.2} {:.2}  V = {:.4} J  err32 {:.1e} err64 {:.1e}  {} instr{}",
        name, seg, k, tau[0], tau[1], tau[2], tau.amax(), tanks, diag[0], diag[1], diag[2],
        d32, d64, instr, if bad { "  <-- FAIL" } else { "" }
    );
}

/// What the replay records of one step: torque, total tank energy, and
/// `[β_2, β_3, V, 0]`.
fn summary<const N: usize>(o: &Output<f32, N>) -> (SVector<f32, N>, f32, [f32; 4]) {
    let l = o.diagnostics.levels();
    let beta = |i: usize| l.get(i).map_or(0.0, |d| d.beta);
    (
        o.torque,
        o.diagnostics.tanks,
        [beta(1), beta(2), o.diagnostics.potential, 0.0],
    )
}

/// The controller output as a defmt frame (feature `defmt`; nothing otherwise).
fn log_output<const N: usize>(_name: &str, _seg: usize, _k: usize, _o: &Output<f32, N>) {
    #[cfg(feature = "defmt")]
    defmt::info!(
        "{=str} seg {} step {}: tau = {}, diagnostics = {}",
        _name,
        _seg,
        _k,
        _o.torque.as_slice(),
        _o.diagnostics
    );
}

// ------------------------------------------------------------------ planar

struct Planar {
    model: phic::paper::PlanarModel<f32>,
    ctrl: phic::paper::PlanarController<f32>,
}

impl Scenario<6> for Planar {
    fn start(&mut self, _refs: &[f32], state: &[f32], q: &SVector<f32, 6>) {
        self.ctrl.reset(&self.model, q).expect("reset");
        self.ctrl.set_state(state).expect("set_state");
    }
    fn step(
        &mut self,
        q: &SVector<f32, 6>,
        qd: &SVector<f32, 6>,
    ) -> (SVector<f32, 6>, f32, [f32; 4]) {
        summary(self.ctrl.step(&self.model, q, qd).expect("step"))
    }
    fn state_len(&self) -> usize {
        self.ctrl.state_len()
    }
    fn modes(&self) -> u8 {
        modes(&self.ctrl.active_levels())
    }
    fn log(&self, _seg: usize, _k: usize) {
        log_output("planar", _seg, _k, self.ctrl.output());
    }
}

// ------------------------------------------------------------------ Justin

struct Justin {
    model: phic::paper::JustinModel<f32>,
    ctrl: phic::paper::JustinController<f32>,
}

impl Scenario<17> for Justin {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &SVector<f32, 17>) {
        let l = self.ctrl.levels_mut();
        l.0.set_reference(SVector::from_fn(|i, _| refs[i]))
            .expect("reference 1");
        l.1.set_reference(SVector::from_fn(|i, _| refs[12 + i]))
            .expect("reference 2");
        self.ctrl.reset(&self.model, q).expect("reset");
        self.ctrl.set_state(state).expect("set_state");
    }
    fn step(
        &mut self,
        q: &SVector<f32, 17>,
        qd: &SVector<f32, 17>,
    ) -> (SVector<f32, 17>, f32, [f32; 4]) {
        summary(self.ctrl.step(&self.model, q, qd).expect("step"))
    }
    fn state_len(&self) -> usize {
        self.ctrl.state_len()
    }
    fn modes(&self) -> u8 {
        modes(&self.ctrl.active_levels())
    }
    fn log(&self, _seg: usize, _k: usize) {
        log_output("justin", _seg, _k, self.ctrl.output());
    }
}

// ------------------------------------------------------------------ Panda

/// Franka's home posture `(0, −π/4, 0, −3π/4, 0, π/2, π/4)` (rad), as in
/// refgen and `phic_urdf::panda::Q_HOME`.
const PANDA_Q0: [f32; 7] = [
    0.0,
    -core::f32::consts::FRAC_PI_4,
    0.0,
    -3.0 * core::f32::consts::FRAC_PI_4,
    0.0,
    core::f32::consts::FRAC_PI_2,
    core::f32::consts::FRAC_PI_4,
];
/// The elbow joint `panda_joint4` (level 2).
const PANDA_ELBOW: usize = 3;

struct Panda {
    model: phic::model::KinematicTree<f32, 7, 2>,
    ctrl: phic::paper::PandaController<f32, 2>,
}

impl Scenario<7> for Panda {
    fn start(&mut self, refs: &[f32], state: &[f32], q: &SVector<f32, 7>) {
        let l = self.ctrl.levels_mut();
        l.0.set_reference(SVector::from_fn(|i, _| refs[i]))
            .expect("reference 1");
        l.1.set_reference(SVector::from_fn(|_, _| refs[3]))
            .expect("reference 2");
        self.ctrl.reset(&self.model, q).expect("reset");
        self.ctrl.set_state(state).expect("set_state");
    }
    fn step(
        &mut self,
        q: &SVector<f32, 7>,
        qd: &SVector<f32, 7>,
    ) -> (SVector<f32, 7>, f32, [f32; 4]) {
        summary(self.ctrl.step(&self.model, q, qd).expect("step"))
    }
    fn state_len(&self) -> usize {
        self.ctrl.state_len()
    }
    fn modes(&self) -> u8 {
        modes(&self.ctrl.active_levels())
    }
    fn log(&self, _seg: usize, _k: usize) {
        log_output("panda", _seg, _k, self.ctrl.output());
    }
}

/// Builds and replays one scenario. Model and controller are placed in
/// `.bss` with `cortex_m::singleton!` (constructed on the stack once, then
/// moved), so they count in the static RAM figure and not in the stack
/// high-water of the step; returns their size.
#[inline(never)]
fn init_planar() -> &'static mut Planar {
    cortex_m::singleton!(: Planar = Planar {
        model: planar_arm().expect("planar model"),
        ctrl: planar_controller(&PlanarParams::default(), Kind::LocalTanks, 1e-3)
            .expect("planar controller"),
    })
    .expect("run once")
}

#[inline(never)]
fn init_justin() -> &'static mut Justin {
    cortex_m::singleton!(: Justin = {
        let model = justin().expect("justin model");
        let ctrl = justin_controller(&JustinParams::default(), Kind::LocalTanks, &model, &justin_q0(), 1e-3)
            .expect("justin controller");
        Justin { model, ctrl }
    })
    .expect("run once")
}

#[inline(never)]
fn init_panda() -> &'static mut Panda {
    cortex_m::singleton!(: Panda = {
        let model = phic::model::KinematicTree::new(&panda_model::PANDA).expect("panda model");
        let ctrl = phic::paper::panda_controller(
            &phic::paper::PandaParams::default(),
            Kind::LocalTanks,
            &model,
            panda_model::PANDA_PANDA_HAND,
            PANDA_ELBOW,
            &SVector::from(PANDA_Q0),
            1e-3,
        )
        .expect("panda controller");
        Panda { model, ctrl }
    })
    .expect("run once")
}

/// The construction (in `init_*`, whose frames are gone by then) is kept out
/// of the frames that are live during the steps.
fn run_planar() -> (Figures, Figures, usize) {
    let p = init_planar();
    let f = replay("planar", PLANAR, TOL_F64, p);
    // The fade scenario re-uses the planar singleton (same type, other
    // parameters): no RAM beyond the planar scenario's.
    refit_planar_fade(p);
    let g = replay("planar_fade", PLANAR_FADE, TOL_F64_FADE, p);
    (
        f,
        g,
        core::mem::size_of::<(core::mem::MaybeUninit<Planar>, bool)>(),
    )
}

/// Table I with `q_2^d = −1.0 rad` and the fade band `[0.05, 0.2]` on the
/// fadeable levels; must equal refgen's `planar_fade_params`.
fn planar_fade_params() -> PlanarParams {
    PlanarParams {
        q2_goal: -1.0,
        fade: Some([0.05, 0.2]),
        ..PlanarParams::default()
    }
}

/// Replaces the planar controller by the fade scenario's (constructed in
/// this frame, gone before the first step).
#[inline(never)]
fn refit_planar_fade(p: &mut Planar) {
    p.ctrl = planar_controller(&planar_fade_params(), Kind::LocalTanks, 1e-3)
        .expect("planar fade controller");
}

fn run_justin() -> (Figures, usize) {
    let f = replay("justin", JUSTIN, TOL_F64, init_justin());
    (
        f,
        core::mem::size_of::<(core::mem::MaybeUninit<Justin>, bool)>(),
    )
}

fn run_panda() -> (Figures, usize) {
    let f = replay("panda", PANDA, TOL_F64, init_panda());
    (
        f,
        core::mem::size_of::<(core::mem::MaybeUninit<Panda>, bool)>(),
    )
}

/// Checks [`INSTR_PER_TICK`]: `asm::delay(n)` runs the two-instruction loop
/// `subs r, #1; bne` `n + 1` times (cortex-m 0.7 source), so
/// `delay(2n)` executes exactly `2n` instructions more than `delay(n)`.
/// Returns (measured, expected).
fn calibrate() -> (u32, u32) {
    const N: u32 = 400_000;
    let t = now();
    cortex_m::asm::delay(N);
    let a = ticks_since(t);
    let t = now();
    cortex_m::asm::delay(2 * N);
    let b = ticks_since(t);
    (b.wrapping_sub(a) * INSTR_PER_TICK, 2 * N)
}

/// Prints a scenario's figures and checks its budgets. RAM of a scenario =
/// the static RAM of a firmware running only it (`.data` + `.bss` less the
/// other scenario's singleton) + the stack high-water of its step.
fn report(
    name: &str,
    f: &Figures,
    obj: usize,
    statics: usize,
    b: &Budget,
    ceiling: &Budget,
) -> bool {
    let mean = if f.steps > 0 {
        f.sum_instr / f.steps as u64
    } else {
        0
    };
    let ram = f.stack + statics;
    say!(
        "{}: {} steps; instructions/step max {} mean {} (budget {}, ceiling {}); RAM: stack high-water {} B (of which {} B above the replay loop) + static {} B (of which model+controller {} B) = {} B (budget {} B, ceiling {} B); max rel torque diff vs host f32 {:.2e} (tol {:.0e}), vs host f64 {:.2e} (tol {:.0e}); max rel tank-energy diff vs host f32 {:.2e}; {} failed steps",
        name, f.steps, f.max_instr, mean, b.instructions, ceiling.instructions, f.stack, f.entry_depth, statics, obj, ram, b.ram, ceiling.ram,
        f.err32, TOL_F32, f.err64, f.tol64, f.tank_err32, f.failures
    );
    say!(
        "{}: {} mode switches (fade out / back in) during the replay",
        name,
        f.switches
    );
    let checks = f.failures == 0 && f.steps > 0;
    let within = |l: &Budget| (f.max_instr < l.instructions, ram < l.ram);
    let (bi, br) = within(b);
    let (ci, cr) = within(ceiling);
    let verdict = |ok: bool| if ok { "within" } else { "OVER" };
    let ok = checks && ci && cr && bi && br;
    say!(
        "{}: cross-checks {}, instructions {} budget / {} ceiling, RAM {} budget / {} ceiling (both enforced) => {}",
        name,
        if checks { "ok" } else { "FAILED" },
        verdict(bi),
        verdict(ci),
        verdict(br),
        verdict(cr),
        if ok { "PASS" } else { "FAIL" }
    );
    ok
}

#[entry]
fn main() -> ! {
    let mut p = cortex_m::Peripherals::take().expect("peripherals");
    p.SYST.set_clock_source(SystClkSource::Core);
    p.SYST.set_reload(0x00FF_FFFF);
    p.SYST.clear_current();
    p.SYST.enable_counter();

    let statics = stack::static_ram();
    let (measured, expected) = calibrate();
    let cal_ok = measured.abs_diff(expected) <= expected / 100;
    say!(
        "calibration: delay loop of {} instructions measured as {} ({})",
        expected,
        measured,
        if cal_ok { "ok" } else { "MISMATCH" }
    );

    let (fp, ff, op) = run_planar();
    let (fj, oj) = run_justin();
    let (fa, oa) = run_panda();
    say!(
        "static RAM (.data + .bss) {} B: planar singleton {} B, Justin singleton {} B, Panda singleton {} B, rest {} B",
        statics,
        op,
        oj,
        oa,
        statics - op - oj - oa
    );
    let planar_ok = report(
        "planar",
        &fp,
        op,
        statics - oj - oa,
        &PLANAR_BUDGET,
        &PLANAR_CEILING,
    );
    let fade_ok = report(
        "planar_fade",
        &ff,
        op,
        statics - oj - oa,
        &PLANAR_BUDGET,
        &PLANAR_FADE_CEILING,
    ) && ff.switches >= 1;
    let justin_ok = report(
        "justin",
        &fj,
        oj,
        statics - op - oa,
        &JUSTIN_BUDGET,
        &JUSTIN_CEILING,
    );
    let panda_ok = report(
        "panda",
        &fa,
        oa,
        statics - op - oj,
        &PANDA_BUDGET,
        &PANDA_CEILING,
    );

    // Where the time and the stack go (printed, not checked).
    profile::sizes();
    profile::libm();
    let qp = phic::paper::planar_q0::<f32>();
    profile::planar(&qp, &SVector::from_fn(|i, _| 0.1 * (i as f32 + 1.0)));
    let qj = justin_q0::<f32>();
    profile::justin(&qj, &SVector::from_fn(|i, _| 0.05 * (i as f32 - 8.0)));
    profile::kernels(&qj);
    profile::hierarchy(&qj, &SVector::from_fn(|i, _| 0.05 * (i as f32 - 8.0)));
    profile::panda(
        &SVector::from(PANDA_Q0),
        &SVector::from_fn(|i, _| 0.1 * (i as f32 - 3.0)),
    );

    let ok = cal_ok && planar_ok && fade_ok && justin_ok && panda_ok;
    say!(
        "firmware: {}",
        if ok {
            "ALL CHECKS PASSED"
        } else {
            "CHECKS FAILED"
        }
    );
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::nop();
    }
}
