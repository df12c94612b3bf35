//! Smoke and closed-loop tests of the controller on the paper's set-ups.

use crate::model::Pass;
use crate::paper::{self, Kind};
use nalgebra::SVector;
use std::vec;
use std::vec::Vec;

use super::{fallback_torque, Controller, Policy, TaskLevel};
use crate::error::{Field, Quantity, Site};
use crate::model::{RobotModel, TCP};
use crate::tank::{Tank, TankParams};
use crate::task::{
    Damping, FramePose, FramePosition, JointTask, LinearSpring, Manipulability, PoseSpring, Spring,
    Task, TaskEval, UnilateralSpring,
};
use crate::testing::Rng;
use crate::Error;
use nalgebra::SMatrix;
use proptest::prelude::*;

const H: f64 = 1e-3;
const KINDS: [Kind; 3] = [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank];

/// The tests' draws: [`crate::testing::Rng`] plus tank energies on switches.
trait Draws {
    fn energy(&mut self, p: &TankParams<f64>) -> f64;
}

impl Draws for Rng {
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
                .evaluate(model, &Pass::new(&(q + qd * eps), qd), &mut e)
                .expect("task +");
            let vp = lvl.spring().potential(&e.x, xd).0;
            lvl.task()
                .evaluate(model, &Pass::new(&(q - qd * eps), qd), &mut e)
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
    let mut rng = Rng::new(seed);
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
    let mut rng = Rng::new(seed);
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

fn snapshot<Mdl, L, const N: usize>(ctl: &Controller<f64, Mdl, L, N>) -> Vec<f64>
where
    Mdl: RobotModel<f64, N> + ?Sized,
    L: crate::controller::ControlLevels<f64, Mdl, N>,
{
    let mut s = vec![0.0; ctl.state_len()];
    ctl.state(&mut s).expect("state");
    s
}

/// The tanks of a controller: local tanks in level order, then the global one.
fn tanks_of<Mdl, L, const N: usize>(ctl: &Controller<f64, Mdl, L, N>) -> Vec<Tank<f64>>
where
    Mdl: RobotModel<f64, N>,
    L: crate::controller::ControlLevels<f64, Mdl, N>,
{
    ctl.tanks().iter().map(|(_, t)| *t).collect()
}

mod booking;
mod decoupling;
mod discrete_tanks;
mod hold;
mod limits;
mod passivity;
mod precision;
mod robustness;
mod switching;
mod validation;
