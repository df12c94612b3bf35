//! Smoke and closed-loop tests of the controller on the paper's set-ups.

use crate::paper::{self, Kind};
use nalgebra::SVector;
use std::vec;
use std::vec::Vec;

/// RK4 of plant + controller state in continuous mode with exact gravity
/// compensation in the plant (τ − g is applied); returns per step
/// (time, total storage, level storages).
fn simulate_planar(kind: Kind, duration: f64, h: f64) -> Vec<(f64, f64, Vec<f64>)> {
    let model = crate::model::planar_arm::<f64>().expect("model");
    let mut ctl = paper::planar_controller::<f64>(&paper::PlanarParams::default(), kind, h)
        .expect("controller");
    let q0 = paper::planar_q0::<f64>();
    ctl.reset(&model, &q0).expect("reset");
    let ns = ctl.state_len();
    let mut s = vec![0.0; ns];
    ctl.state(&mut s).expect("state");
    let mut q = q0;
    let mut qd = SVector::<f64, 6>::zeros();
    let mut out = Vec::new();
    let zero = SVector::<f64, 6>::zeros();
    let deriv = |ctl: &mut paper::PlanarController<f64>,
                 q: &SVector<f64, 6>,
                 qd: &SVector<f64, 6>,
                 s: &[f64]| {
        ctl.set_state(s).expect("set state");
        let o = *ctl.evaluate(&model, q, qd).expect("evaluate");
        let tau = o.torque - o.gravity;
        let diag = o.diagnostics;
        let mut ds = vec![0.0; s.len()];
        ctl.rates(&mut ds).expect("rates");
        // Plant with gravity removed (exact compensation).
        let mut qdd = SVector::zeros();
        model
            .forward_dynamics(q, qd, &(tau + o.gravity), &zero, &mut qdd)
            .expect("fd");
        (qdd, ds, diag)
    };
    let steps = (duration / h).round() as usize;
    for k in 0..=steps {
        let (a1, s1, diag) = deriv(&mut ctl, &q, &qd, &s);
        out.push((
            k as f64 * h,
            diag.storage,
            diag.levels().iter().map(|l| l.storage).collect(),
        ));
        if k == steps {
            break;
        }
        let add = |s: &[f64], d: &[f64], f: f64| -> Vec<f64> {
            s.iter().zip(d).map(|(a, b)| a + f * b).collect()
        };
        let (q2, v2, st2) = (
            q + qd * (h / 2.0),
            qd + a1 * (h / 2.0),
            add(&s, &s1, h / 2.0),
        );
        let (a2, s2, _) = deriv(&mut ctl, &q2, &v2, &st2);
        let (q3, v3, st3) = (
            q + v2 * (h / 2.0),
            qd + a2 * (h / 2.0),
            add(&s, &s2, h / 2.0),
        );
        let (a3, s3, _) = deriv(&mut ctl, &q3, &v3, &st3);
        let (q4, v4, st4) = (q + v3 * h, qd + a3 * h, add(&s, &s3, h));
        let (a4, s4, _) = deriv(&mut ctl, &q4, &v4, &st4);
        q += (qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
        qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        for i in 0..s.len() {
            s[i] += (s1[i] + 2.0 * s2[i] + 2.0 * s3[i] + s4[i]) * (h / 6.0);
        }
        ctl.project_state(&mut s).expect("project");
    }
    out
}

fn max_rise(series: &[f64]) -> f64 {
    let mut min_so_far = f64::INFINITY;
    let mut rise: f64 = 0.0;
    for &v in series {
        min_so_far = min_so_far.min(v);
        rise = rise.max(v - min_so_far);
    }
    rise
}

/// docs/experiments.md §1 reference figures (continuous mode, RK4 at 1 kHz, first 4 s): the classical
/// controller raises the total storage by 0.055 J and the level storages by
/// 0.418, 0.270, 0.040, 0.007 J; with local tanks no level rises by more than
/// 1.3e-5 J; the global tank never lets the total rise.
#[test]
fn planar_energy_reference_figures() {
    let rises = |kind| {
        let run = simulate_planar(kind, 4.0, 1e-3);
        let total: Vec<f64> = run.iter().map(|r| r.1).collect();
        let levels: Vec<f64> = (0..5)
            .map(|i| max_rise(&run.iter().map(|r| r.2[i]).collect::<Vec<_>>()))
            .collect();
        (max_rise(&total), levels)
    };
    let (total, levels) = rises(Kind::Classical);
    assert!((total - 0.055).abs() < 1e-3, "classical total rise {total}");
    for (got, want) in levels[1..].iter().zip([0.418, 0.270, 0.040, 0.007]) {
        assert!(
            (got - want).abs() < 1e-3,
            "classical level rise {got} vs {want}"
        );
    }
    let (total, levels) = rises(Kind::LocalTanks);
    assert!(total < 1e-9, "local tanks: total rise {total}");
    assert!(
        levels.iter().all(|&r| r < 1.3e-5),
        "local tanks: level rises {levels:?}"
    );
    let (total, _) = rises(Kind::GlobalTank);
    assert!(total < 1e-9, "global tank: total rise {total}");
}

// ---------------------------------------------------------------------------
// Property tests of the law (docs/hierarchy.md, docs/tasks.md, docs/tanks.md): passivity (24), decoupling,
// parameter validation, loop robustness, discrete tanks, f32 against f64.
// ---------------------------------------------------------------------------

use super::{fallback_torque, Controller, Policy, TaskLevel};
use crate::error::{Field, Quantity, Site};
use crate::model::{RobotModel, TCP};
use crate::tank::TankParams;
use crate::task::{
    Damping, FramePose, FramePosition, JointTask, LinearSpring, Manipulability, PoseSpring, Spring,
    Task, TaskEval, UnilateralSpring,
};
use crate::Error;
use nalgebra::SMatrix;
use proptest::prelude::*;

const H: f64 = 1e-3;
const KINDS: [Kind; 3] = [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank];

/// SplitMix64 numbers, driven by a proptest seed.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in `[-a, a)`.
    fn sym(&mut self, a: f64) -> f64 {
        a * (2.0 * self.unit() - 1.0)
    }
    fn index(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n - 1)
    }
    /// A tank energy that is often on a switch: empty, at / just around
    /// `E^min`, full, just below full, or anywhere.
    fn energy(&mut self, p: &TankParams<f64>) -> f64 {
        let (lo, hi) = (p.e_min(), p.e_max());
        match self.index(8) {
            0 => 0.0,
            1 => lo,
            2 => lo * (1.0 - 1e-9),
            3 => lo * (1.0 + 1e-9) + 1e-12,
            4 => hi,
            5 => hi * (1.0 - 1e-12),
            // inside the smooth clutch's ramp (at E^min without one)
            6 => lo + p.ramp() * self.unit(),
            _ => hi * self.unit(),
        }
    }
}

/// Where a level's entries sit in the flat state / rate vector: `x̂_i` offset
/// and the local tank offset; plus the global tank offset.
type Layout = (Vec<Option<(usize, Option<usize>)>>, Option<usize>);

fn layout(dims: &[usize], kind: Kind) -> Layout {
    let mut at = 0;
    let mut v = vec![None];
    for &m in &dims[1..] {
        match kind {
            Kind::Classical => v.push(None),
            Kind::LocalTanks => {
                v.push(Some((at, Some(at + m))));
                at += m + 1;
            }
            Kind::GlobalTank => {
                v.push(Some((at, None)));
                at += m;
            }
        }
    }
    (v, (kind == Kind::GlobalTank).then_some(at))
}

const PLANAR_DIMS: [usize; 5] = [2, 1, 1, 1, 1];
const JUSTIN_DIMS: [usize; 3] = [12, 3, 17];

/// `(V̇_i, q̇ᵀ τ_i^p)` of one level, `V̇_i` by a central finite difference that
/// does not use the controller's gradient: along `x̂_i ± ε x̂̇_i` on a tank level
/// (`x̂̇_i` from `rates()`), along `x_i(q ± ε q̇)` otherwise. The port power is
/// `(J̄_i q̇)ᵀ F_i`.
fn level_terms<Mdl, const N: usize, const M: usize, Tk, Sp>(
    lvl: &TaskLevel<f64, N, M, Tk, Sp>,
    model: &Mdl,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    xhat_rate: Option<&[f64]>,
) -> (f64, f64)
where
    Mdl: ?Sized,
    Tk: Task<f64, Mdl, N, M>,
    Sp: Spring<f64, M>,
{
    let eps = 1e-6;
    let xd = lvl.reference();
    let vdot = match xhat_rate {
        Some(r) => {
            let r = SVector::<f64, M>::from_fn(|k, _| r[k]);
            let xh = lvl.xhat();
            let vp = lvl.spring().potential(&(xh + r * eps), xd).0;
            let vm = lvl.spring().potential(&(xh - r * eps), xd).0;
            (vp - vm) / (2.0 * eps)
        }
        None => {
            let mut e = TaskEval::default();
            lvl.task()
                .evaluate(model, &(q + qd * eps), qd, &mut e)
                .expect("task +");
            let vp = lvl.spring().potential(&e.x, xd).0;
            lvl.task()
                .evaluate(model, &(q - qd * eps), qd, &mut e)
                .expect("task -");
            let vm = lvl.spring().potential(&e.x, xd).0;
            (vp - vm) / (2.0 * eps)
        }
    };
    let port = (lvl.hierarchy().jbar() * qd).dot(lvl.force());
    (vdot, port)
}

/// Per level `(V̇_i, q̇ᵀτ_i^p, Ė_i local)` for a tuple of levels.
macro_rules! all_terms {
    ($ctl:expr, $model:expr, $q:expr, $qd:expr, $rates:expr, $lay:expr; $($i:tt),+) => {
        vec![$({
            let slot = $lay.0[$i];
            let r = slot.map(|(o, _)| &$rates[o..]);
            let (v, p) = level_terms(&$ctl.levels().$i, $model, $q, $qd, r);
            let e = slot.and_then(|(_, e)| e).map_or(0.0, |e| $rates[e]);
            (v, p, e)
        }),+]
    };
}

type PlanarModelF = paper::PlanarModel<f64>;
type PlanarCtl = paper::PlanarController<f64>;
type JustinModelF = paper::JustinModel<f64>;
type JustinCtl = paper::JustinController<f64>;

fn planar_model() -> PlanarModelF {
    crate::model::planar_arm::<f64>().expect("planar model")
}

fn justin_model() -> JustinModelF {
    crate::model::justin::<f64>().expect("justin model")
}

fn planar(kind: Kind) -> PlanarCtl {
    planar_ramp(kind, 0.0)
}

/// The Table I controller with a smooth clutch of width `ramp` \[J\]
/// (at most 0.012 J: level 5's `E^max − E^min`).
fn planar_ramp(kind: Kind, ramp: f64) -> PlanarCtl {
    let p = paper::PlanarParams {
        clutch_ramp: ramp,
        ..Default::default()
    };
    paper::planar_controller::<f64>(&p, kind, H).expect("planar")
}

fn justin(kind: Kind, model: &JustinModelF) -> JustinCtl {
    justin_ramp(kind, model, 0.0)
}

/// The Sect. V-B controller with a smooth clutch of width `ramp` \[J\] (at
/// most 3 J: level 2's `E^max − E^min`).
fn justin_ramp(kind: Kind, model: &JustinModelF, ramp: f64) -> JustinCtl {
    paper::justin_controller::<f64>(
        &paper::JustinParams {
            clutch_ramp: ramp,
            ..Default::default()
        },
        kind,
        model,
        &paper::justin_q0(),
        H,
    )
    .expect("justin")
}

/// Random references, state `(q, q̇)` near the §6 start, `x̂` near `x(q)` and
/// tank energies on and around their switches. Returns `(q, q̇)`.
fn planar_random(
    rng: &mut Rng,
    model: &PlanarModelF,
    ctl: &mut PlanarCtl,
    kind: Kind,
    qd_scale: f64,
) -> (SVector<f64, 6>, SVector<f64, 6>) {
    let q = paper::planar_q0::<f64>() + SVector::from_fn(|_, _| rng.sym(0.4));
    let qd = SVector::<f64, 6>::from_fn(|_, _| rng.sym(qd_scale));
    let l = ctl.levels_mut();
    l.0.set_reference(SVector::from([1.6 + rng.sym(0.5), 1.8 + rng.sym(0.5)]))
        .expect("ref");
    l.1.set_reference(SVector::from([1.2 + rng.sym(1.0)]))
        .expect("ref");
    l.2.set_reference(SVector::from([-0.55 + rng.sym(1.0)]))
        .expect("ref");
    l.3.set_reference(SVector::from([0.5 + rng.sym(0.5)]))
        .expect("ref");
    l.4.set_reference(SVector::from([0.2 + rng.sym(0.2)]))
        .expect("ref");
    ctl.reset(model, &q).expect("reset");
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let lay = layout(&PLANAR_DIMS, kind);
    let params: Vec<TankParams<f64>> = [
        ctl.levels().1.tank(),
        ctl.levels().2.tank(),
        ctl.levels().3.tank(),
        ctl.levels().4.tank(),
    ]
    .iter()
    .filter_map(|t| t.map(|t| *t.params()))
    .collect();
    let mut k = 0;
    for (i, slot) in lay.0.iter().enumerate() {
        if let Some((o, e)) = slot {
            let scale = if i == 4 { 0.05 } else { 0.3 };
            for j in 0..PLANAR_DIMS[i] {
                s[o + j] += rng.sym(scale);
            }
            if let Some(e) = e {
                s[*e] = rng.energy(&params[k]);
                k += 1;
            }
        }
    }
    if let (Some(g), Some(t)) = (lay.1, ctl.global_tank()) {
        s[g] = rng.energy(&t.params().clone());
    }
    ctl.set_state(&s).expect("set state");
    (q, qd)
}

fn justin_random(
    rng: &mut Rng,
    model: &JustinModelF,
    ctl: &mut JustinCtl,
    kind: Kind,
    qd_scale: f64,
) -> (SVector<f64, 17>, SVector<f64, 17>) {
    let q0 = paper::justin_q0::<f64>();
    let q = q0 + SVector::from_fn(|_, _| rng.sym(0.3));
    let qd = SVector::<f64, 17>::from_fn(|_, _| rng.sym(qd_scale));
    let hands =
        paper::hand_poses(model, &(q0 + SVector::from_fn(|_, _| rng.sym(0.2)))).expect("hands");
    let l = ctl.levels_mut();
    l.0.set_reference(hands).expect("ref");
    l.1.set_reference(SVector::from_fn(|i, _| q0[i] + rng.sym(0.3)))
        .expect("ref");
    l.2.set_reference(SVector::from_fn(|i, _| q0[i] + rng.sym(0.3)))
        .expect("ref");
    ctl.reset(model, &q).expect("reset");
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let lay = layout(&JUSTIN_DIMS, kind);
    let params: Vec<TankParams<f64>> = [ctl.levels().1.tank(), ctl.levels().2.tank()]
        .iter()
        .filter_map(|t| t.map(|t| *t.params()))
        .collect();
    let mut k = 0;
    for (i, slot) in lay.0.iter().enumerate() {
        if let Some((o, e)) = slot {
            for j in 0..JUSTIN_DIMS[i] {
                s[o + j] += rng.sym(0.2);
            }
            if let Some(e) = e {
                s[*e] = rng.energy(&params[k]);
                k += 1;
            }
        }
    }
    if let (Some(g), Some(t)) = (lay.1, ctl.global_tank()) {
        s[g] = rng.energy(&t.params().clone());
    }
    ctl.set_state(&s).expect("set state");
    (q, qd)
}

/// Rounding allowance of a power balance with terms `terms`.
fn tol(terms: &[f64]) -> f64 {
    1e-6 * (1.0 + terms.iter().map(|t| t.abs()).sum::<f64>())
}

/// Per level `(V̇_i, q̇ᵀτ_i^p, Ė_i local)`, and `Ė_g`.
type Balance = (Vec<(f64, f64, f64)>, f64);

/// Evaluates at a random state; returns per level `(V̇, port, Ė_local)` and `Ė_g`.
/// One seed in three uses the paper's switch, the others a smooth clutch, so
/// that `β` takes values inside `(0, 1)` too (the law is passive for every
/// `β ∈ [0, 1]`).
fn planar_balance(seed: u64, kind: Kind) -> Option<Balance> {
    let model = planar_model();
    let ramp = [0.0, 0.004, 0.012][(seed % 3) as usize];
    let mut ctl = planar_ramp(kind, ramp);
    let mut rng = Rng(seed);
    let (q, qd) = planar_random(&mut rng, &model, &mut ctl, kind, 1.5);
    ctl.evaluate(&model, &q, &qd).ok()?;
    let mut rates = vec![0.0; ctl.state_len()];
    ctl.rates(&mut rates).expect("rates");
    let lay = layout(&PLANAR_DIMS, kind);
    let terms = all_terms!(ctl, &model, &q, &qd, rates, lay; 0, 1, 2, 3, 4);
    Some((terms, lay.1.map_or(0.0, |g| rates[g])))
}

fn justin_balance(seed: u64, kind: Kind) -> Option<Balance> {
    let model = justin_model();
    let ramp = [0.0, 0.5, 3.0][(seed % 3) as usize];
    let mut ctl = justin_ramp(kind, &model, ramp);
    let mut rng = Rng(seed);
    let (q, qd) = justin_random(&mut rng, &model, &mut ctl, kind, 1.0);
    ctl.evaluate(&model, &q, &qd).ok()?;
    let mut rates = vec![0.0; ctl.state_len()];
    ctl.rates(&mut rates).expect("rates");
    let lay = layout(&JUSTIN_DIMS, kind);
    let terms = all_terms!(ctl, &model, &q, &qd, rates, lay; 0, 1, 2);
    Some((terms, lay.1.map_or(0.0, |g| rates[g])))
}

/// (24) per level: `V̇_i + Ė_i + q̇ᵀτ_i^p ≤ 0` up to rounding.
fn check_local(terms: &[(f64, f64, f64)]) -> Result<(), TestCaseError> {
    for (i, &(v, p, e)) in terms.iter().enumerate() {
        prop_assert!(
            v + e + p <= tol(&[v, e, p]),
            "level {}: V̇ {v} + Ė {e} > −q̇ᵀτ^p = {}",
            i + 1,
            -p
        );
    }
    Ok(())
}

/// Global tank: level 1 alone, and `Σ_{i≥2} (V̇_i + q̇ᵀτ_i^p) + Ė_g ≤ 0`.
fn check_global(terms: &[(f64, f64, f64)], eg: f64) -> Result<(), TestCaseError> {
    check_local(&terms[..1])?;
    let lower: Vec<f64> = terms[1..].iter().flat_map(|&(v, p, _)| [v, p]).collect();
    let sum: f64 = lower.iter().sum::<f64>() + eg;
    let mut all = lower.clone();
    all.push(eg);
    prop_assert!(sum <= tol(&all), "Σ V̇ + Ė_g + Σ q̇ᵀτ^p = {sum} > 0");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// (24) with local tanks, every level, planar set-up.
    #[test]
    fn passivity_local_tanks_planar(seed in any::<u64>()) {
        let r = planar_balance(seed, Kind::LocalTanks);
        prop_assume!(r.is_some());
        let (terms, _) = r.expect("some");
        check_local(&terms)?;
    }

    /// (24) with local tanks, every level, Justin-like set-up.
    #[test]
    fn passivity_local_tanks_justin(seed in any::<u64>()) {
        let r = justin_balance(seed, Kind::LocalTanks);
        prop_assume!(r.is_some());
        let (terms, _) = r.expect("some");
        check_local(&terms)?;
    }

    /// The global-tank counterpart on the levels `i ≥ 2` together.
    #[test]
    fn passivity_global_tank(seed in any::<u64>()) {
        let r = planar_balance(seed, Kind::GlobalTank);
        prop_assume!(r.is_some());
        let (terms, eg) = r.expect("some");
        check_global(&terms, eg)?;
        let r = justin_balance(seed, Kind::GlobalTank);
        prop_assume!(r.is_some());
        let (terms, eg) = r.expect("some");
        check_global(&terms, eg)?;
    }
}

/// The check above can fail: the classical law violates (24) on some level
/// at some states of a fixed random set (planar and Justin).
#[test]
fn classical_law_violates_level_passivity() {
    let violated = |terms: &[(f64, f64, f64)]| {
        terms
            .iter()
            .any(|&(v, p, e)| v + e + p > 1e-3 + tol(&[v, e, p]))
    };
    let planar_hits = (0..100u64)
        .filter_map(|s| planar_balance(s, Kind::Classical))
        .filter(|(t, _)| violated(t))
        .count();
    let justin_hits = (0..40u64)
        .filter_map(|s| justin_balance(s, Kind::Classical))
        .filter(|(t, _)| violated(t))
        .count();
    assert!(planar_hits > 0, "no classical violation found (planar)");
    assert!(justin_hits > 0, "no classical violation found (Justin)");
    // And the tank controllers are passive at exactly those states.
    for s in 0..100u64 {
        if let Some((t, _)) = planar_balance(s, Kind::LocalTanks) {
            assert!(!violated(&t), "local tanks violate (24) at seed {s}");
        }
    }
}

// --- Decoupling in closed loop ----------------------------------------------

/// For a level above the last, with `q̈` from the rigid-body model under the
/// controller's torque: `(‖Λ_i v̇_i + μ_ii v_i − F_i‖, scale, v̇_i)`, where
/// `v̇_i = J̄_i q̈ + J̄̇_i q̇` and `μ_ii = Z_i C Z_iᵀ − Λ_i J̄̇_i Z_iᵀ`.
fn decoupling<const N: usize, const M: usize, Tk, Sp>(
    lvl: &TaskLevel<f64, N, M, Tk, Sp>,
    c: &SMatrix<f64, N, N>,
    qd: &SVector<f64, N>,
    qdd: &SVector<f64, N>,
) -> (f64, f64, Vec<f64>)
where
    Sp: Spring<f64, M>,
{
    let h = lvl.hierarchy();
    let lambda = h.lambda().expect("level above the last");
    let zt = h.zt().expect("level above the last");
    let vdot = h.jbar() * qdd + h.jbar_dot() * qd;
    let mu = zt.transpose() * c * zt - lambda * h.jbar_dot() * zt;
    let a = lambda * vdot;
    let b = mu * h.kappa();
    let res = (a + b - lvl.force()).norm();
    let scale = a.norm() + b.norm() + lvl.force().norm();
    (res, scale, vdot.iter().copied().collect())
}

macro_rules! above_last {
    ($ctl:expr, $qd:expr, $qdd:expr; $($i:tt),+) => {
        vec![$(decoupling(&$ctl.levels().$i, &$ctl.dynamics().coriolis, $qd, $qdd)),+]
    };
}

/// Changes reference, stiffness and damping of planar level `k` (1-based, ≥ 2).
fn planar_perturb(ctl: &mut PlanarCtl, k: usize, rng: &mut Rng) {
    let l = ctl.levels_mut();
    let dr = SVector::from([rng.sym(0.5)]);
    let s = 0.5 + 3.0 * rng.unit();
    match k {
        2 => {
            l.1.set_reference(l.1.reference() + dr).expect("ref");
            l.1.set_spring(LinearSpring::isotropic(10.0 * s).expect("k"));
            l.1.set_damping(Damping::isotropic(0.7 * s).expect("d"));
        }
        3 => {
            l.2.set_reference(l.2.reference() + dr).expect("ref");
            l.2.set_spring(LinearSpring::isotropic(40.0 * s).expect("k"));
            l.2.set_damping(Damping::isotropic(0.8 * s).expect("d"));
        }
        4 => {
            l.3.set_reference(l.3.reference() + dr).expect("ref");
            l.3.set_spring(LinearSpring::isotropic(50.0 * s).expect("k"));
            l.3.set_damping(Damping::isotropic(3.0 * s).expect("d"));
        }
        _ => {
            l.4.set_reference(l.4.reference() + dr * 0.2).expect("ref");
            l.4.set_spring(UnilateralSpring::new(100.0 * s).expect("k"));
            l.4.set_damping(Damping::isotropic(2.0 * s).expect("d"));
        }
    }
}

fn justin_perturb(ctl: &mut JustinCtl, k: usize, rng: &mut Rng) {
    let l = ctl.levels_mut();
    let zeta = 0.2 + rng.unit();
    if k == 2 {
        let dr = SVector::<f64, 3>::from_fn(|_, _| rng.sym(0.3));
        let kk = SVector::<f64, 3>::from_fn(|_, _| 50.0 + 500.0 * rng.unit());
        l.1.set_reference(l.1.reference() + dr).expect("ref");
        l.1.set_spring(LinearSpring::diagonal(kk).expect("k"));
        l.1.set_damping(Damping::modal(zeta).expect("zeta"));
    } else {
        let dr = SVector::<f64, 17>::from_fn(|_, _| rng.sym(0.3));
        let kk = SVector::<f64, 17>::from_fn(|_, _| 10.0 + 300.0 * rng.unit());
        l.2.set_reference(l.2.reference() + dr).expect("ref");
        l.2.set_spring(LinearSpring::diagonal(kk).expect("k"));
        l.2.set_damping(Damping::modal(zeta).expect("zeta"));
    }
}

fn check_decoupled(d: &[(f64, f64, Vec<f64>)]) -> Result<(), TestCaseError> {
    for (i, (res, scale, _)) in d.iter().enumerate() {
        prop_assert!(
            *res <= 1e-8 * (1.0 + scale),
            "level {}: Λv̇ + μ_ii v − F = {res} (scale {scale})",
            i + 1
        );
    }
    Ok(())
}

/// Levels `1 … k−1` must not see a change of level `k` — except, when the
/// global tank sits exactly on `E^min` (`shared_switch`), the tank levels
/// `2 … k−1`: there the continuous law is the Filippov sliding solution, whose
/// one clutch `β_eq = −Σp0/Σp1` for all levels `i ≥ 2` depends on every
/// level's flow (crate::tank), so only level 1 is checked.
fn check_unchanged(
    a: &[(f64, f64, Vec<f64>)],
    b: &[(f64, f64, Vec<f64>)],
    k: usize,
    shared_switch: bool,
) -> Result<(), TestCaseError> {
    let upto = if shared_switch { 1 } else { k - 1 };
    for i in 0..upto.min(k - 1).min(a.len()) {
        let (va, vb) = (&a[i].2, &b[i].2);
        let norm = va.iter().map(|x| x * x).sum::<f64>().sqrt();
        let diff = va
            .iter()
            .zip(vb)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt();
        prop_assert!(
            diff <= 1e-8 * (1.0 + norm),
            "changing level {k} changed v̇ of level {} by {diff} (‖v̇‖ {norm})",
            i + 1
        );
    }
    Ok(())
}

/// The global tank holds exactly `E^min` (the Filippov sliding set).
fn on_global_switch<Mdl, L, const N: usize>(ctl: &Controller<f64, Mdl, L, N>) -> bool
where
    Mdl: crate::model::RobotModel<f64, N> + ?Sized,
    L: crate::controller::ControlLevels<f64, Mdl, N>,
{
    ctl.global_tank()
        .is_some_and(|g| g.energy() == g.params().e_min())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, .. ProptestConfig::default() })]

    /// Closed loop with the planar rigid-body model, all policies: every level
    /// above the last obeys `Λ_i v̇_i + μ_ii v_i = F_i`, and changing a lower
    /// level's reference and gains leaves every higher level's `v̇_i` unchanged
    /// (level 1 only where the global tank slides on `E^min`: [`check_unchanged`]).
    #[test]
    fn decoupling_planar(seed in any::<u64>()) {
        let model = planar_model();
        let zero = SVector::<f64, 6>::zeros();
        for kind in KINDS {
            let mut rng = Rng(seed);
            let mut ctl = planar(kind);
            let (q, qd) = planar_random(&mut rng, &model, &mut ctl, kind, 1.5);
            let Ok(o) = ctl.evaluate(&model, &q, &qd) else { continue };
            let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &o.torque, &zero, &mut qdd).expect("fd");
            let base = above_last!(ctl, &qd, &qdd; 0, 1, 2, 3);
            check_decoupled(&base)?;
            for k in 2..=5 {
                let mut other = ctl.clone();
                planar_perturb(&mut other, k, &mut rng);
                let tau = other.evaluate(&model, &q, &qd).expect("evaluate").torque;
                let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &tau, &zero, &mut qdd).expect("fd");
                let d = above_last!(other, &qd, &qdd; 0, 1, 2, 3);
                check_decoupled(&d)?;
                check_unchanged(&base, &d, k, on_global_switch(&ctl))?;
            }
        }
    }

    /// The same on the Justin-like model (17 joints, over-full last level).
    #[test]
    fn decoupling_justin(seed in any::<u64>()) {
        let model = justin_model();
        let zero = SVector::<f64, 17>::zeros();
        for kind in KINDS {
            let mut rng = Rng(seed);
            let mut ctl = justin(kind, &model);
            let (q, qd) = justin_random(&mut rng, &model, &mut ctl, kind, 1.0);
            let Ok(o) = ctl.evaluate(&model, &q, &qd) else { continue };
            let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &o.torque, &zero, &mut qdd).expect("fd");
            let base = above_last!(ctl, &qd, &qdd; 0, 1);
            check_decoupled(&base)?;
            for k in 2..=3 {
                let mut other = ctl.clone();
                justin_perturb(&mut other, k, &mut rng);
                let tau = other.evaluate(&model, &q, &qd).expect("evaluate").torque;
                let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &tau, &zero, &mut qdd).expect("fd");
                let d = above_last!(other, &qd, &qdd; 0, 1);
                check_decoupled(&d)?;
                check_unchanged(&base, &d, k, on_global_switch(&ctl))?;
            }
        }
    }
}

// --- Parameter validation ---------------------------------------------------

type Tcp = TaskLevel<f64, 6, 2, FramePosition<2>, LinearSpring<f64, 2>>;
type J1 = TaskLevel<f64, 6, 1, JointTask<f64, 6, 1>, LinearSpring<f64, 1>>;
type J6 = TaskLevel<f64, 6, 6, JointTask<f64, 6, 6>, LinearSpring<f64, 6>>;

fn tank() -> TankParams<f64> {
    TankParams::new(0.3, 0.03, 0.3, 0.0).expect("tank")
}

/// `level` with a local tank under [`Policy::LocalTanks`] (the only policy
/// that accepts one).
fn tanked<const M: usize, Tk, Sp: crate::task::Spring<f64, M>>(
    level: TaskLevel<f64, 6, M, Tk, Sp>,
    policy: &Policy<f64>,
) -> TaskLevel<f64, 6, M, Tk, Sp> {
    if matches!(policy, Policy::LocalTanks) {
        level.with_tank(tank())
    } else {
        level
    }
}

fn tcp() -> Tcp {
    TaskLevel::new(
        FramePosition::<2>::new(TCP, [0, 1]).expect("task"),
        LinearSpring::isotropic(20.0).expect("k"),
        Damping::isotropic(8.0).expect("d"),
        SVector::from([1.6, 1.8]),
    )
}

/// A `q_2` level without drift gain or tank.
fn j1_bare() -> J1 {
    TaskLevel::new(
        JointTask::select([1]).expect("task"),
        LinearSpring::isotropic(40.0).expect("k"),
        Damping::isotropic(0.8).expect("d"),
        SVector::from([-0.55]),
    )
}

fn j1(policy: &Policy<f64>) -> J1 {
    tanked(j1_bare().with_drift_gain(SMatrix::from([[10.0]])), policy)
}

fn j6_bare() -> J6 {
    TaskLevel::new(
        JointTask::identity(),
        LinearSpring::isotropic(5.0).expect("k"),
        Damping::isotropic(1.0).expect("d"),
        paper::planar_q0(),
    )
}

fn j6(policy: &Policy<f64>) -> J6 {
    tanked(
        j6_bare().with_drift_gain(SMatrix::identity() * 10.0),
        policy,
    )
}

fn build<L>(levels: L, policy: Policy<f64>) -> Result<(), Error>
where
    L: super::ControlLevels<f64, PlanarModelF, 6>,
{
    Controller::<f64, PlanarModelF, L, 6>::new(levels, policy, H).map(|_| ())
}

fn invalid(level: u8, field: Field) -> Result<(), Error> {
    Err(Error::InvalidParameter {
        site: Site::Level(level),
        field,
    })
}

#[test]
fn parameter_errors_name_level_and_field() {
    let global = Policy::GlobalTank(tank());
    let local = Policy::LocalTanks;
    // A well-formed three-level controller builds under every policy.
    for p in [Policy::Classical, local, global] {
        assert_eq!(build((tcp(), j1(&p), j6(&p)), p), Ok(()));
    }
    // Period.
    for h in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        for kind in KINDS {
            let r = paper::planar_controller::<f64>(&paper::PlanarParams::default(), kind, h);
            let period = Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Period,
            });
            assert_eq!(r.map(|_| ()), period, "h = {h}");
        }
    }
    // Missing drift gain on a tank level, named by level.
    let no_drift = j6_bare().with_tank(tank());
    assert_eq!(
        build((tcp(), j1(&local), no_drift), local),
        invalid(3, Field::DriftGain)
    );
    assert_eq!(
        build((tcp(), j1_bare(), j6(&global)), global),
        invalid(2, Field::DriftGain)
    );
    // ... not needed by the classical law.
    assert_eq!(
        build((tcp(), j1_bare(), j6_bare()), Policy::Classical),
        Ok(())
    );
    // Missing local tank.
    let no_tank = j1_bare().with_drift_gain(SMatrix::from([[10.0]]));
    assert_eq!(
        build((tcp(), no_tank.clone(), j6(&local)), local),
        invalid(2, Field::LocalTank)
    );
    assert_eq!(build((tcp(), no_tank, j6(&global)), global), Ok(()));
    // A tank on level 1, under any policy.
    for p in [Policy::Classical, local, global] {
        assert_eq!(
            build((tcp().with_tank(tank()), j1(&p), j6(&p)), p),
            invalid(1, Field::LocalTank)
        );
    }
    // A local tank under a policy that would not use it is refused, not
    // silently dropped (issue: API traps).
    for p in [Policy::Classical, global] {
        assert_eq!(
            build((tcp(), j1(&local), j6(&p)), p),
            invalid(2, Field::LocalTank)
        );
    }
    // Drift gain not SPD: negative, asymmetric, NaN.
    let mut asym = SMatrix::<f64, 6, 6>::identity() * 10.0;
    asym[(0, 1)] = 3.0;
    for kp in [
        SMatrix::<f64, 6, 6>::identity() * -1.0,
        asym,
        SMatrix::<f64, 6, 6>::identity() * f64::NAN,
        SMatrix::<f64, 6, 6>::zeros(),
    ] {
        let l3 = j6_bare().with_drift_gain(kp);
        assert_eq!(
            build((tcp(), j1(&local), tanked(l3.clone(), &local)), local),
            invalid(3, Field::DriftGain)
        );
        assert_eq!(
            build((tcp(), j1(&global), l3), global),
            invalid(3, Field::DriftGain)
        );
    }
    // Non-finite reference.
    let mut bad = j1(&Policy::Classical);
    bad.reference = SVector::from([f64::NAN]);
    assert_eq!(
        build((tcp(), bad, j6(&Policy::Classical)), Policy::Classical),
        invalid(2, Field::Reference)
    );
    let l1 = TaskLevel::new(
        FramePosition::<2>::new(TCP, [0, 1]).expect("task"),
        LinearSpring::isotropic(20.0).expect("k"),
        Damping::isotropic(8.0).expect("d"),
        SVector::from([1.6, f64::INFINITY]),
    );
    assert_eq!(
        build((l1, j1(&local), j6(&local)), local),
        invalid(1, Field::Reference)
    );
    // A pose task (SO(3), not Euclidean) on a tank level.
    let pose = |p: &Policy<f64>| {
        tanked(
            TaskLevel::new(
                FramePose::new(TCP),
                PoseSpring::isotropic(100.0, 10.0).expect("k"),
                Damping::isotropic(1.0).expect("d"),
                SVector::<f64, 6>::zeros(),
            )
            .with_drift_gain(SMatrix::identity() * 10.0),
            p,
        )
    };
    assert_eq!(
        build((tcp(), pose(&local), j6(&local)), local),
        Err(Error::TankOnManifold { level: 2 })
    );
    assert_eq!(
        build((tcp(), pose(&global), j6(&global)), global),
        Err(Error::TankOnManifold { level: 2 })
    );
    let classical = Policy::Classical;
    assert_eq!(
        build((tcp(), pose(&classical), j6(&classical)), classical),
        Ok(())
    );
    // Manipulability (no J̇) above the last level, and as the last level.
    let manip = |p: &Policy<f64>| {
        tanked(
            TaskLevel::new(
                Manipulability::<2>::new(TCP, [0, 1]).expect("task"),
                UnilateralSpring::new(100.0).expect("k"),
                Damping::isotropic(2.0).expect("d"),
                SVector::from([0.2]),
            )
            .with_drift_gain(SMatrix::from([[10.0]])),
            p,
        )
    };
    for p in [Policy::Classical, local, global] {
        assert_eq!(
            build((tcp(), manip(&p), j6(&p)), p),
            Err(Error::MissingJacobianDerivative { level: 2 })
        );
        assert_eq!(
            build((tcp(), j1(&p), manip(&p), j6(&p)), p),
            Err(Error::MissingJacobianDerivative { level: 3 })
        );
    }
    // Last level: fine (the Table I set-up itself).
    for p in [Policy::Classical, local, global] {
        assert_eq!(build((tcp(), j1(&p), j6(&p), manip(&p)), p), Ok(()));
    }
}

/// `set_reference` rejects non-finite values, names the level, keeps the old one.
#[test]
fn set_reference_rejects_non_finite() {
    let mut ctl = planar(Kind::LocalTanks);
    let old = *ctl.levels().2.reference();
    assert_eq!(
        ctl.levels_mut().2.set_reference(SVector::from([f64::NAN])),
        invalid(3, Field::Reference)
    );
    assert_eq!(*ctl.levels().2.reference(), old);
}

// --- Loop robustness --------------------------------------------------------

fn snapshot<Mdl, L, const N: usize>(ctl: &Controller<f64, Mdl, L, N>) -> Vec<f64>
where
    Mdl: RobotModel<f64, N> + ?Sized,
    L: super::ControlLevels<f64, Mdl, N>,
{
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    s
}

/// NaN/∞ measurements and a singular level 1 give typed errors, leave state
/// and output untouched, and the next good sample works again.
#[test]
fn bad_samples_leave_the_controller_untouched() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd0 = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    for kind in KINDS {
        let mut ctl = planar(kind);
        ctl.reset(&model, &q0).expect("reset");
        for _ in 0..5 {
            ctl.step(&model, &q0, &qd0).expect("step");
        }
        let (s0, o0) = (snapshot(&ctl), *ctl.output());
        let mut cases: Vec<(SVector<f64, 6>, SVector<f64, 6>, Error)> = Vec::new();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for j in [0, 3, 5] {
                let mut q = q0;
                q[j] = bad;
                cases.push((q, qd0, Error::NonFinite(Quantity::Position)));
                let mut qd = qd0;
                qd[j] = bad;
                cases.push((q0, qd, Error::NonFinite(Quantity::Velocity)));
            }
        }
        // Arm stretched straight up (perpendicular to the slider): all TCP
        // Jacobian columns are parallel to x, rank 1, level 1 singular.
        let straight = SVector::from([0.4, core::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]);
        cases.push((straight, qd0, Error::SingularLevel { level: 1 }));
        // Bent at joint 3 but links 3–6 aligned: the TCP, Σq and q_2 levels
        // leave no way to move the slider, so level 4 (q_1) is singular.
        let mut aligned = straight;
        aligned[2] = 0.3;
        cases.push((aligned, qd0, Error::SingularLevel { level: 4 }));
        for (q, qd, want) in cases {
            assert_eq!(ctl.step(&model, &q, &qd).map(|_| ()), Err(want));
            assert_eq!(snapshot(&ctl), s0, "{kind:?}: state changed by {want:?}");
            assert_eq!(*ctl.output(), o0, "{kind:?}: output changed by {want:?}");
            assert_eq!(ctl.evaluate(&model, &q, &qd).map(|_| ()), Err(want));
            assert_eq!(snapshot(&ctl), s0);
        }
        // Near (not at) those poses the levels are merely ill-conditioned.
        let mut near = aligned;
        near[4] = 0.2;
        assert!(ctl.step(&model, &near, &qd0).is_ok());
        if kind != Kind::Classical {
            assert_ne!(snapshot(&ctl), s0);
        }
        // And a good sample resumes.
        let o = *ctl.step(&model, &q0, &qd0).expect("resume");
        assert!(o.torque.iter().all(|t| t.is_finite()));
    }
    // Justin-like: non-finite input.
    let model = justin_model();
    let mut ctl = justin(Kind::LocalTanks, &model);
    let q0 = paper::justin_q0::<f64>();
    ctl.reset(&model, &q0).expect("reset");
    let qd = SVector::<f64, 17>::from_element(0.1);
    ctl.step(&model, &q0, &qd).expect("step");
    let (s0, o0) = (snapshot(&ctl), *ctl.output());
    let mut q = q0;
    q[10] = f64::NAN;
    assert_eq!(
        ctl.step(&model, &q, &qd).map(|_| ()),
        Err(Error::NonFinite(Quantity::Position))
    );
    assert_eq!((snapshot(&ctl), *ctl.output()), (s0, o0));
    ctl.step(&model, &q0, &qd).expect("resume");
}

#[test]
fn fallback_torque_is_gravity_plus_joint_damping() {
    let g = SVector::<f64, 3>::new(1.0, -2.0, 3.0);
    let qd = SVector::<f64, 3>::new(0.5, 1.0, -4.0);
    let tau = fallback_torque(&g, &qd, 2.0);
    assert_eq!(tau, SVector::<f64, 3>::new(0.0, -4.0, 11.0));
    // It never generates energy: q̇ᵀ (τ − g) = −d ‖q̇‖² ≤ 0.
    assert!((qd.dot(&(tau - g)) + 2.0 * qd.norm_squared()).abs() < 1e-12);
    assert_eq!(fallback_torque(&g, &qd, 0.0), g);
}

// --- Discrete tanks over adversarial sequences ------------------------------

/// One step's checks of the tank invariants; `prev` are the tank energies
/// before the step (level tanks, then the global tank).
fn tank_checks(
    energies: &[(f64, TankParams<f64>)],
    prev: &[f64],
    diag: &super::Diagnostics<f64>,
) -> Result<(), TestCaseError> {
    for (k, ((e, p), e0)) in energies.iter().zip(prev).enumerate() {
        prop_assert!(e.is_finite(), "tank {k}: E = {e}");
        prop_assert!(
            *e >= 0.0 && *e <= p.e_max(),
            "tank {k}: E = {e} ∉ [0, {}]",
            p.e_max()
        );
        if *e0 >= p.e_min() {
            prop_assert!(
                *e >= p.e_min(),
                "tank {k}: E fell from {e0} to {e} < E_min {}",
                p.e_min()
            );
        }
    }
    for l in diag.levels() {
        prop_assert!((0.0..=1.0).contains(&l.beta), "β = {}", l.beta);
        prop_assert!((0.0..=1.0).contains(&l.alpha), "α = {}", l.alpha);
    }
    if let Some(g) = diag.global {
        prop_assert!((0.0..=1.0).contains(&g.beta) && (0.0..=1.0).contains(&g.alpha));
    }
    Ok(())
}

fn planar_energies(ctl: &PlanarCtl) -> Vec<(f64, TankParams<f64>)> {
    let l = ctl.levels();
    [
        l.1.tank(),
        l.2.tank(),
        l.3.tank(),
        l.4.tank(),
        ctl.global_tank(),
    ]
    .iter()
    .filter_map(|t| t.map(|t| (t.energy(), *t.params())))
    .collect()
}

fn justin_energies(ctl: &JustinCtl) -> Vec<(f64, TankParams<f64>)> {
    let l = ctl.levels();
    [l.1.tank(), l.2.tank(), ctl.global_tank()]
        .iter()
        .filter_map(|t| t.map(|t| (t.energy(), *t.params())))
        .collect()
}

/// An adversarial sample: mostly a random walk, sometimes a jump, a huge
/// velocity or a non-finite entry.
fn adversarial<const N: usize>(
    rng: &mut Rng,
    q: &mut SVector<f64, N>,
    qd: &mut SVector<f64, N>,
    q0: &SVector<f64, N>,
) {
    match rng.index(20) {
        0 => *q = q0 + SVector::from_fn(|_, _| rng.sym(0.6)),
        1 => *qd = SVector::from_fn(|_, _| rng.sym(50.0)),
        2 => qd[rng.index(N)] = f64::NAN,
        3 => q[rng.index(N)] = f64::INFINITY,
        4 => *qd = SVector::zeros(),
        _ => {
            for i in 0..N {
                if !q[i].is_finite() {
                    q[i] = q0[i];
                }
                if !qd[i].is_finite() {
                    qd[i] = 0.0;
                }
                qd[i] = (qd[i] + rng.sym(0.5)).clamp(-5.0, 5.0);
                q[i] += H * 20.0 * qd[i];
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, .. ProptestConfig::default() })]

    /// `step` over random/adversarial sequences with tanks: energies stay in
    /// `[0, E_max]`, finite, never fall below `E_min` once there; β, α ∈ [0, 1];
    /// a failed step changes nothing.
    #[test]
    fn discrete_tanks_keep_their_promises_planar(seed in any::<u64>()) {
        let model = planar_model();
        let q0 = paper::planar_q0::<f64>();
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut rng = Rng(seed);
            let mut ctl = planar(kind);
            // The E_min promise is the Euler tank's (docs/tanks.md §8).
            ctl.set_accounting(super::Accounting::Euler);
            let (mut q, mut qd) = planar_random(&mut rng, &model, &mut ctl, kind, 2.0);
            for _ in 0..300 {
                adversarial(&mut rng, &mut q, &mut qd, &q0);
                if rng.index(30) == 0 {
                    let l = ctl.levels_mut();
                    l.1.set_reference(SVector::from([rng.sym(3.0)])).expect("ref");
                    l.3.set_reference(SVector::from([rng.sym(2.0)])).expect("ref");
                }
                let prev: Vec<f64> = planar_energies(&ctl).iter().map(|e| e.0).collect();
                let s0 = snapshot(&ctl);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                        let d = o.diagnostics;
                        tank_checks(&planar_energies(&ctl), &prev, &d)?;
                    }
                    Err(_) => prop_assert_eq!(snapshot(&ctl), s0),
                }
            }
        }
    }

    #[test]
    fn discrete_tanks_keep_their_promises_justin(seed in any::<u64>()) {
        let model = justin_model();
        let q0 = paper::justin_q0::<f64>();
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut rng = Rng(seed);
            let mut ctl = justin(kind, &model);
            ctl.set_accounting(super::Accounting::Euler);
            let (mut q, mut qd) = justin_random(&mut rng, &model, &mut ctl, kind, 2.0);
            for _ in 0..60 {
                adversarial(&mut rng, &mut q, &mut qd, &q0);
                let prev: Vec<f64> = justin_energies(&ctl).iter().map(|e| e.0).collect();
                let s0 = snapshot(&ctl);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                        let d = o.diagnostics;
                        tank_checks(&justin_energies(&ctl), &prev, &d)?;
                    }
                    Err(_) => prop_assert_eq!(snapshot(&ctl), s0),
                }
            }
        }
    }
}

// --- Measured booking (sampled-data passivity) -------------------------------

/// One step's checks of the measured booking against the previous step's
/// diagnostics (same references): every local-tank level's storage
/// `S_i = T_i + V_i + E_i` (Storage) or controller storage `V_i + E_i`
/// plus the delivered `W_i` (Port) does not rise by more than the unpaid
/// debit; the global tank's `Σ_{i≥2} (T_i + V_i) + E_g` likewise; every tank
/// in `[0, E^max]`; the delivered energy is what the held torque did.
fn booking_checks(
    acc: super::Accounting,
    prev: &super::Diagnostics<f64>,
    now: &super::Diagnostics<f64>,
    energies: &[(f64, TankParams<f64>)],
) -> Result<(), TestCaseError> {
    for (e, p) in energies {
        prop_assert!(e.is_finite() && *e >= 0.0 && *e <= p.e_max(), "E = {e}");
    }
    let tol = |x: f64| 1e-10 * (1.0 + x.abs());
    for (i, (a, b)) in prev.levels().iter().zip(now.levels()).enumerate() {
        prop_assert!(b.unpaid >= 0.0 && b.unpaid.is_finite());
        let (Some(ea), Some(eb)) = (a.tank, b.tank) else {
            prop_assert_eq!(b.unpaid, 0.0);
            continue;
        };
        let scale = a.storage.abs() + b.storage.abs() + b.delivered.abs() + b.kinetic_leak.abs();
        match acc {
            super::Accounting::Storage => prop_assert!(
                b.storage <= a.storage + b.unpaid + tol(scale),
                "level {}: S {} -> {} (unpaid {})",
                i + 1,
                a.storage,
                b.storage,
                b.unpaid
            ),
            _ => prop_assert!(
                b.potential + eb + b.delivered <= a.potential + ea + b.unpaid + tol(scale),
                "level {}: V + E {} -> {} with W {}",
                i + 1,
                a.potential + ea,
                b.potential + eb,
                b.delivered
            ),
        }
        // The kinetic leak is what it says.
        prop_assert!((b.kinetic - a.kinetic - b.delivered - b.kinetic_leak).abs() <= tol(scale));
    }
    if let (Some(ga), Some(gb)) = (prev.global, now.global) {
        let lower = |d: &super::Diagnostics<f64>, kin: bool| -> f64 {
            d.levels()
                .iter()
                .skip(1)
                .map(|l| l.potential + if kin { l.kinetic } else { -l.delivered })
                .sum()
        };
        let kin = acc == super::Accounting::Storage;
        let before = lower(prev, kin) + ga.energy;
        let mut after = lower(now, kin) + gb.energy;
        if !kin {
            // V + E_g + Σ W against V + E_g of the previous sample
            after = now
                .levels()
                .iter()
                .skip(1)
                .map(|l| l.potential + l.delivered)
                .sum::<f64>()
                + gb.energy;
        }
        let before = if kin {
            before
        } else {
            prev.levels()
                .iter()
                .skip(1)
                .map(|l| l.potential)
                .sum::<f64>()
                + ga.energy
        };
        prop_assert!(
            after <= before + gb.unpaid + tol(before.abs() + after.abs()),
            "global: {before} -> {after} (unpaid {})",
            gb.unpaid
        );
    }
    Ok(())
}

/// A smooth sample path with occasional jumps (finite only): `q` integrates
/// `q̇` over `H`, `q̇` is a random walk, sometimes `q` or `q̇` jumps.
fn wander<const N: usize>(rng: &mut Rng, q: &mut SVector<f64, N>, qd: &mut SVector<f64, N>) {
    match rng.index(25) {
        0 => *q += SVector::from_fn(|_, _| rng.sym(0.2)),
        1 => *qd = SVector::from_fn(|_, _| rng.sym(10.0)),
        _ => {
            for i in 0..N {
                qd[i] = (qd[i] + rng.sym(0.3)).clamp(-3.0, 3.0);
                q[i] += H * qd[i];
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Measured booking (Storage and Port) over random states, references,
    /// tank energies and sample paths with jumps: the storages of
    /// `booking_checks` never rise by more than the reported unpaid debit.
    #[test]
    fn measured_booking_never_generates_planar(seed in any::<u64>()) {
        let model = planar_model();
        for acc in [super::Accounting::Storage, super::Accounting::Port] {
            for kind in [Kind::LocalTanks, Kind::GlobalTank] {
                let mut rng = Rng(seed);
                let mut ctl = planar(kind);
                ctl.set_accounting(acc);
                let (mut q, mut qd) = planar_random(&mut rng, &model, &mut ctl, kind, 1.0);
                let mut prev: Option<super::Diagnostics<f64>> = None;
                for _ in 0..200 {
                    wander(&mut rng, &mut q, &mut qd);
                    match ctl.step(&model, &q, &qd) {
                        Ok(o) => {
                            prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                            let d = o.diagnostics;
                            if let Some(p) = prev.as_ref() {
                                booking_checks(acc, p, &d, &planar_energies(&ctl))?;
                            }
                            prev = Some(d);
                        }
                        Err(_) => prev = None,
                    }
                }
            }
        }
    }

    #[test]
    fn measured_booking_never_generates_justin(seed in any::<u64>()) {
        let model = justin_model();
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let acc = super::Accounting::Storage;
            let mut rng = Rng(seed);
            let mut ctl = justin(kind, &model);
            let (mut q, mut qd) = justin_random(&mut rng, &model, &mut ctl, kind, 1.0);
            let mut prev: Option<super::Diagnostics<f64>> = None;
            for _ in 0..40 {
                wander(&mut rng, &mut q, &mut qd);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        let d = o.diagnostics;
                        if let Some(p) = prev.as_ref() {
                            booking_checks(acc, p, &d, &justin_energies(&ctl))?;
                        }
                        prev = Some(d);
                    }
                    Err(_) => prev = None,
                }
            }
        }
    }
}

/// The Euler accounting is the old `step` exactly: the tank energy after a
/// step is `E + h Ė` of the plan; the default books nothing on the first step
/// and then the measured debit.
#[test]
fn euler_accounting_is_the_paper_step_and_storage_books_the_port() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.2 * (i as f64 - 2.5));
    let mut euler = planar(Kind::LocalTanks);
    euler.set_accounting(super::Accounting::Euler);
    let mut storage = planar(Kind::LocalTanks);
    assert_eq!(storage.accounting(), super::Accounting::Storage);
    for c in [&mut euler, &mut storage] {
        c.reset(&model, &q0).expect("reset");
    }
    let e0 = euler
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    let o = *euler.step(&model, &q0, &qd).expect("step");
    let rate = o.diagnostics.levels[1].tank_rate;
    let e1 = euler
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    assert_eq!(e1, (e0 + H * rate).clamp(0.0, f64::INFINITY));
    // First step: nothing to book, the energy stays.
    storage.step(&model, &q0, &qd).expect("step");
    let s1 = storage
        .levels()
        .1
        .tank()
        .map(|t| t.energy())
        .unwrap_or(f64::NAN);
    assert_eq!(s1, e0);
    let tau_prev = *storage.levels().1.projected_torque();
    let v_prev = storage.output().diagnostics.levels[1].potential;
    let t_prev = storage.output().diagnostics.levels[1].kinetic;
    // Second step at q0 + h q̇: delivered W = τ^pᵀ Δq, and the tank pays
    // W + ΔV + max(0, leak).
    let q1 = q0 + qd * H;
    let o = *storage.step(&model, &q1, &qd).expect("step");
    let l = o.diagnostics.levels[1];
    assert!((l.delivered - tau_prev.dot(&(qd * H))).abs() < 1e-15);
    let v_xhat_prev = v_prev; // same reference, spring and x̂_{k−1}
    let debit =
        l.delivered + l.potential - v_xhat_prev + (l.kinetic - t_prev - l.delivered).max(0.0);
    let e2 = l.tank.unwrap_or(f64::NAN);
    assert!(
        (e2 - (s1 - debit).min(
            storage
                .levels()
                .1
                .tank()
                .map_or(0.0, |t| t.params().e_max())
        ))
        .abs()
            < 1e-14
    );
}

/// Torque limits in `step`: the returned torque is inside the limits, the
/// levels are scaled in priority order (once one is scaled, every lower one
/// gets 0), the booking uses the applied `s_i τ_i^p`, and bad limits are
/// refused with the field named.
#[test]
fn torque_limits_scale_levels_in_priority_order() {
    use super::TorqueLimits;
    let bad = |f| {
        Err::<TorqueLimits<f64, 6>, _>(Error::InvalidParameter {
            site: Site::Controller,
            field: f,
        })
    };
    let ones = SVector::<f64, 6>::from_element(1.0);
    let mut neg = ones;
    neg[2] = -1.0;
    assert_eq!(TorqueLimits::new(neg, None), bad(Field::TorqueLimit));
    let mut nan = ones;
    nan[0] = f64::NAN;
    assert_eq!(TorqueLimits::new(ones, Some(nan)), bad(Field::SlewLimit));

    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.3 * (i as f64 - 2.5));
    let mut free = planar(Kind::LocalTanks);
    free.reset(&model, &q0).expect("reset");
    let o = *free.step(&model, &q0, &qd).expect("step");
    let control = o.torque - o.gravity;
    // Limits on τ − g at 30 % of this cycle's control torque (and at least
    // 1e-3 so that every joint can move).
    let max = control.map(|t| (0.3 * t.abs()).max(1e-3));
    let lim = TorqueLimits::new(max, Some(SVector::from_element(50.0)))
        .expect("limits")
        .with_gravity_excluded(true);
    let mut ctl = planar(Kind::LocalTanks);
    ctl.set_torque_limits(Some(lim));
    ctl.reset(&model, &q0).expect("reset");
    let mut q = q0;
    let mut prev: Option<SVector<f64, 6>> = None;
    for k in 0..50 {
        let o = *ctl.step(&model, &q, &qd).expect("step");
        let c = o.torque - o.gravity;
        for j in 0..6 {
            assert!(
                c[j].abs() <= max[j] * (1.0 + 1e-12),
                "cycle {k} joint {j}: {}",
                c[j]
            );
            if let Some(p) = prev {
                assert!(
                    (c[j] - p[j]).abs() <= 50.0 * H * (1.0 + 1e-9) + 1e-12,
                    "slew"
                );
            }
        }
        let s: Vec<f64> = o
            .diagnostics
            .levels()
            .iter()
            .map(|l| l.torque_scale)
            .collect();
        assert!(s.iter().all(|x| (0.0..=1.0).contains(x)));
        if let Some(i) = s.iter().position(|&x| x < 1.0) {
            assert!(s[i + 1..].iter().all(|&x| x == 0.0), "cycle {k}: {s:?}");
        }
        if k == 0 {
            assert!(
                s[0] < 1.0 || s.iter().any(|&x| x < 1.0),
                "limits not reached: {s:?}"
            );
        }
        // Next sample: delivered W_i = s_i τ_i^pᵀ Δq.
        let tau2 = *ctl.levels().1.projected_torque() * s[1];
        let q1 = q + qd * H;
        let o1 = *ctl.step(&model, &q1, &qd).expect("step");
        let w = o1.diagnostics.levels[1].delivered;
        assert!((w - tau2.dot(&(qd * H))).abs() <= 1e-12 * (1.0 + w.abs()));
        let c1 = o1.torque - o1.gravity;
        for j in 0..6 {
            assert!(
                (c1[j] - c[j]).abs() <= 50.0 * H * (1.0 + 1e-9) + 1e-12,
                "slew"
            );
            assert!(c1[j].abs() <= max[j] * (1.0 + 1e-12));
        }
        prev = Some(c1);
        q = q1 + qd * H;
    }
    // evaluate is the unlimited law (same controller state).
    free.set_state(&snapshot(&ctl)).expect("state");
    let e = *ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let f = *free.evaluate(&model, &q0, &qd).expect("evaluate");
    assert_eq!(e.torque, f.torque);
}

// --- f32 against f64 --------------------------------------------------------

fn max_rel<const N: usize>(a: &SVector<f32, N>, b: &SVector<f64, N>) -> f64 {
    let scale = 1.0 + b.amax();
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (f64::from(*x) - y).abs())
        .fold(0.0, f64::max)
        / scale
}

/// Runs both controllers over `steps` samples of `traj`; with `sync` the f64
/// state is copied into the f32 controller before every step (one-step
/// agreement), else each runs from its own reset. Returns the largest torque
/// error relative to `1 + ‖τ‖∞`.
fn compare_f32<M64, M32, L64, L32, const N: usize>(
    (c64, m64): (&mut Controller<f64, M64, L64, N>, &M64),
    (c32, m32): (&mut Controller<f32, M32, L32, N>, &M32),
    traj: impl Fn(f64) -> (SVector<f64, N>, SVector<f64, N>),
    sync: bool,
) -> f64
where
    M64: RobotModel<f64, N>,
    M32: RobotModel<f32, N>,
    L64: super::ControlLevels<f64, M64, N>,
    L32: super::ControlLevels<f32, M32, N>,
{
    let (q0, _) = traj(0.0);
    c64.reset(m64, &q0).expect("reset");
    c32.reset(m32, &q0.cast()).expect("reset");
    let mut worst: f64 = 0.0;
    for k in 0..300 {
        let (q, qd) = traj(k as f64 * H);
        if sync {
            // Both from the same state; set_state on both, so that neither
            // books a measured period (docs/tanks.md §8) and the two laws
            // see the same tank energies.
            let s64 = snapshot(c64);
            c64.set_state(&s64).expect("sync");
            let s: Vec<f32> = s64.iter().map(|&v| v as f32).collect();
            c32.set_state(&s).expect("sync");
        }
        let a = c64.step(m64, &q, &qd).expect("f64").torque;
        let b = c32.step(m32, &q.cast(), &qd.cast()).expect("f32").torque;
        worst = worst.max(max_rel(&b, &a));
    }
    worst
}

/// The f32 controller agrees with the f64 one along a smooth motion (same
/// measurements): torque error relative to `1 + ‖τ‖∞` below 1e-4 (measured
/// about 1.5e-5 on both set-ups), per step from the same state and free-running from their
/// own resets, with the smooth clutch (δ > 0). With the paper's switch
/// (δ = 0) the torque jumps with `E` at `E^min`, and the discrete tank
/// chatters there with period 2 (β alternating between 0 and the scaled
/// value), so one rounding step of `E` flips β and the comparison is
/// ill-posed (measured: 6.6e-2 relative on the planar set-up).
#[test]
fn f32_step_agrees_with_f64() {
    const PLANAR_TOL: f64 = 1e-4;
    const JUSTIN_TOL: f64 = 1e-4;
    // The law per step and free-running with the Euler tank (tolerance 1×);
    // free-running with the measured booking the f32 tanks also carry the
    // rounding of the booked energy differences (ε·S per step, rectified
    // by max(0, leak) on this non-physical sample path), which moves the
    // smooth clutch (tolerance 10×; measured 2.5e-4 planar).
    const CASES: [(f64, bool, super::Accounting, f64); 3] = [
        (5e-4, true, super::Accounting::Storage, 1.0),
        (5e-4, false, super::Accounting::Euler, 1.0),
        (5e-4, false, super::Accounting::Storage, 10.0),
    ];
    let m64 = planar_model();
    let m32 = crate::model::planar_arm::<f32>().expect("model");
    let q0 = paper::planar_q0::<f64>();
    let traj = |t: f64| {
        let qd = SVector::<f64, 6>::from_fn(|i, _| 0.5 * (3.0 * t + i as f64).sin());
        let q = q0
            + SVector::from_fn(|i, _| 0.5 * (i as f64).cos() - 0.5 * (3.0 * t + i as f64).cos())
                / 3.0;
        (q, qd)
    };
    for (ramp, sync, acc, tol) in CASES {
        let p = paper::PlanarParams {
            clutch_ramp: ramp,
            ..paper::PlanarParams::default()
        };
        for kind in KINDS {
            let mut c64 = paper::planar_controller::<f64>(&p, kind, H).expect("f64");
            let mut c32 = paper::planar_controller::<f32>(&p, kind, 1e-3).expect("f32");
            c64.set_accounting(acc);
            c32.set_accounting(acc);
            let worst = compare_f32((&mut c64, &m64), (&mut c32, &m32), traj, sync);
            std::println!("planar {kind:?} δ={ramp} sync={sync} {acc:?}: f32 vs f64 {worst:.2e}");
            assert!(
                worst < tol * PLANAR_TOL,
                "planar {kind:?} δ={ramp}: {worst}"
            );
        }
    }
    let m64 = justin_model();
    let m32 = crate::model::justin::<f32>().expect("model");
    let q0 = paper::justin_q0::<f64>();
    let traj = |t: f64| {
        let qd = SVector::<f64, 17>::from_fn(|i, _| 0.3 * (2.0 * t + i as f64).sin());
        let q = q0
            + SVector::from_fn(|i, _| 0.5 * (i as f64).cos() - 0.5 * (2.0 * t + i as f64).cos())
                * 0.3;
        (q, qd)
    };
    for (_, sync, acc, tol) in CASES {
        let ramp = 0.2;
        let p = paper::JustinParams {
            clutch_ramp: ramp,
            ..paper::JustinParams::default()
        };
        for kind in KINDS {
            let mut c64 = paper::justin_controller::<f64>(&p, kind, &m64, &q0, H).expect("f64");
            let mut c32 =
                paper::justin_controller::<f32>(&p, kind, &m32, &q0.cast(), 1e-3).expect("f32");
            // A step command on level 2 so that every level is loaded.
            let r2 = SVector::<f64, 3>::new(q0[0] + 0.2, q0[1] - 0.1, q0[2] + 0.1);
            c64.levels_mut().1.set_reference(r2).expect("ref");
            c32.levels_mut().1.set_reference(r2.cast()).expect("ref");
            c64.set_accounting(acc);
            c32.set_accounting(acc);
            let worst = compare_f32((&mut c64, &m64), (&mut c32, &m32), traj, sync);
            std::println!("justin {kind:?} δ={ramp} sync={sync} {acc:?}: f32 vs f64 {worst:.2e}");
            assert!(
                worst < tol * JUSTIN_TOL,
                "justin {kind:?} δ={ramp}: {worst}"
            );
        }
    }
}

/// The switching functions follow the documented order and values, and
/// `snap_to_switch` puts exactly the named tank onto its threshold.
#[test]
fn switching_functions_and_snap() {
    use crate::controller::MAX_SWITCHES;
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::zeros();
    let p = paper::PlanarParams::default();
    // Local tanks, δ = 0: levels 2–5 report (E − E^min, E − E^max), level 5
    // also its one-sided spring x̂_5 − 0.2.
    let mut ctl = planar(Kind::LocalTanks);
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let mut g = [0.0; MAX_SWITCHES];
    let n = ctl.switching(&mut g);
    assert_eq!(n, 4 * 2 + 1);
    for (i, t) in p.tanks.iter().enumerate() {
        assert_eq!(g[2 * i], t.init - t.min);
        assert_eq!(g[2 * i + 1], t.init - t.max);
    }
    let xhat5 = ctl.levels().4.xhat()[0];
    assert_eq!(g[8], xhat5 - p.manipulability_min);
    assert!(g[8] > 0.0, "the one-sided spring is inactive at the start");
    // A short buffer is filled as far as it goes.
    assert_eq!(ctl.switching(&mut g[..3]), 3);

    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let before = s.clone();
    // Function 2 is level 3's E − E^min: its energy (after x̂_3) goes to E^min.
    assert_eq!(ctl.snap_to_switch(2, &mut s), Ok(true));
    let e3 = 3; // x̂_2, E_2, then x̂_3, E_3
    assert_eq!(s[e3], p.tanks[1].min);
    for (k, (a, b)) in s.iter().zip(&before).enumerate() {
        if k != e3 {
            assert_eq!(a, b, "entry {k} changed");
        }
    }
    // Function 7 is level 5's E − E^max.
    assert_eq!(ctl.snap_to_switch(7, &mut s), Ok(true));
    assert_eq!(s[s.len() - 1], p.tanks[3].max);
    // The spring switch and out-of-range indices snap nothing.
    let kept = s.clone();
    assert_eq!(ctl.snap_to_switch(8, &mut s), Ok(false));
    assert_eq!(ctl.snap_to_switch(99, &mut s), Ok(false));
    assert_eq!(s, kept);
    let mut short = vec![0.0; 2];
    assert!(ctl.snap_to_switch(0, &mut short).is_err());

    // Global tank with a ramp: level 5's spring (at x̂_5), then the global
    // tank's three functions; snap onto E_g^max.
    let pg = paper::PlanarParams {
        clutch_ramp: 0.05,
        ..paper::PlanarParams::default()
    };
    let mut ctl = paper::planar_controller::<f64>(&pg, Kind::GlobalTank, H).expect("global");
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let n = ctl.switching(&mut g);
    assert_eq!(n, 1 + 3);
    let gt = pg.global_tank;
    assert_eq!(
        &g[1..4],
        &[
            gt.init - gt.min,
            gt.init - gt.max,
            gt.init - (gt.min + 0.05)
        ]
    );
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    let last = s.len() - 1;
    s[last] = 0.5;
    assert_eq!(ctl.snap_to_switch(2, &mut s), Ok(true));
    assert_eq!(s[s.len() - 1], gt.max);
    assert_eq!(ctl.snap_to_switch(3, &mut s), Ok(false));

    // Classical: only the spring (at x_5).
    let mut ctl = planar(Kind::Classical);
    ctl.reset(&model, &q0).expect("reset");
    ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    assert_eq!(ctl.switching(&mut g), 1);
    let x5 = ctl.levels().4.hierarchy().task.x[0];
    assert_eq!(g[0], x5 - p.manipulability_min);
}
