//! The passive joint-limit barrier (docs/joint_limits.md, issue 12 item 3).
//!
//! The planar arm of Table I (start `q_2 = −0.40 rad`, level-3 reference
//! `q_2^d = −0.55 rad`) behind a lower bound `q_2 ≥ −0.5 rad` (zone
//! 0.05 rad, k = 100 N·m/rad, d = 1 N·m·s/rad): level 3 drives joint 2 into
//! its limit.

use phic::paper::Kind;
use phic_sim::output::{figures, max_rise};
use phic_sim::run::{self, Run};
use phic_sim::scenario::{Mode, Scenario};

const Q2_MIN: f64 = -0.5;
/// Joint 2 of the planar arm (0-based index 1).
const J: usize = 1;

fn scenario(barrier: bool, mode: Mode, rate: f64) -> Scenario {
    scenario_with(barrier, mode, rate, &[])
}

fn scenario_with(barrier: bool, mode: Mode, rate: f64, extra: &[&str]) -> Scenario {
    let mut sets: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
    if barrier {
        sets.extend([
            format!("joint_limits.lower=[-inf, {Q2_MIN}, -inf, -inf, -inf, -inf]"),
            "joint_limits.upper=[inf, inf, inf, inf, inf, inf]".into(),
            "joint_limits.zone=0.05".into(),
            "joint_limits.stiffness=100.0".into(),
            "joint_limits.damping=10.0".into(),
        ]);
    }
    let mut sc = Scenario::load("planar", None, &sets).expect("scenario");
    sc.mode = mode;
    sc.rate = rate;
    sc.duration = 4.0;
    sc
}

fn run(barrier: bool, kind: Kind, mode: Mode, rate: f64) -> Run {
    run::run(&scenario(barrier, mode, rate), kind, false).expect("run")
}

fn min_q2(r: &Run) -> f64 {
    r.samples
        .iter()
        .map(|s| s.q[J])
        .fold(f64::INFINITY, f64::min)
}

fn max_barrier(r: &Run) -> f64 {
    r.samples
        .iter()
        .filter_map(|s| s.barrier.map(|b| b.0))
        .fold(0.0, f64::max)
}

/// Without the barrier the reference takes joint 2 well past −0.5 rad (so
/// the tests below can fail), for every controller.
#[test]
fn without_the_barrier_the_joint_crosses_its_limit() {
    for kind in [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank] {
        let r = run(false, kind, Mode::Continuous, 1000.0);
        let q = min_q2(&r);
        println!("{kind:?} without barrier: min q_2 = {q:.4} rad");
        assert!(q < Q2_MIN - 0.03, "{kind:?}: min q_2 = {q}");
        assert!(r.samples.iter().all(|s| s.barrier.is_none()));
    }
}

/// Continuous time (the law of `evaluate`): with the barrier joint 2 stays
/// inside `[−0.5, ∞)` throughout, the barrier works (its potential is
/// nonzero), and the total storage including `V_b` does not rise beyond the
/// 1e-9 J the planar continuous tests allow (local and global tanks). The
/// closest approach is inside the bound the storage guarantees.
#[test]
fn continuous_stays_inside_and_generates_nothing() {
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        // With the global tank the arm meets a singularity of level 4 at
        // t ≈ 1.1 s on its way along the limit: it passes with the fade band
        // (docs/singularities.md).
        let fade: &[&str] = match kind {
            Kind::GlobalTank => &["planar.fade=[0.01, 0.05]"],
            _ => &[],
        };
        let sc = scenario_with(true, Mode::Continuous, 1000.0, fade);
        let r = run::run(&sc, kind, false).expect("run");
        let f = figures(&r);
        let q = min_q2(&r);
        let vb = max_barrier(&r);
        println!(
            "{kind:?} continuous with barrier: min q_2 = {q:.4} rad, max V_b = {vb:.4e} J, \
             total rise {:e} J, final errors {:?}",
            f.energy_generated, f.final_task_error
        );
        assert!(q > Q2_MIN, "{kind:?}: joint 2 at {q} crossed {Q2_MIN}");
        assert!(vb > 1e-3, "{kind:?}: the barrier never acted ({vb})");
        assert!(
            f.energy_generated < 1e-9,
            "{kind:?}: total storage rise {}",
            f.energy_generated
        );
    }
}

/// Sampled mode (`step`, measured booking) with local tanks at 1 kHz and
/// 250 Hz: the joint stays inside; every tank level's storage
/// `S_i − Σ W_{b,i}` (the barrier's work on the level is an external port)
/// rises by no more than its tank's unpaid debits + 1e-9 J; the total
/// storage with `V_b` rises by no more than the levels' unpaid debits plus
/// the barrier's reported unpaid hold error (`BarrierDiagnostics::unpaid`)
/// plus `TOTAL_SLACK` (rounding; level 1, which has no tank, reports its
/// gains as its unpaid debits); and what the held barrier generated beyond
/// what it had dissipated, its unpaid hold error, is below 1e-6 J (1 kHz) and
/// 5e-5 J (250 Hz) (docs/joint_limits.md §6: measured 7.7e-8 / 1.2e-5 J; with
/// its gradient at the sample and no reserve it was 5.5e-4 J and 8.4e-2 J).
#[test]
fn sampled_local_tanks_book_the_barrier() {
    for rate in [1000.0, 250.0] {
        let kind = Kind::LocalTanks;
        let r = run(true, kind, Mode::Sampled, rate);
        let f = figures(&r);
        let q = min_q2(&r);
        let n = r.samples[0].levels.len();
        let mut level_beyond = vec![0.0; n];
        let mut unpaid = vec![0.0; n];
        for (i, (beyond, u)) in level_beyond.iter_mut().zip(unpaid.iter_mut()).enumerate() {
            let (mut acc, mut work) = (0.0, 0.0);
            *beyond = max_rise(r.samples.iter().map(|s| {
                acc += s.levels[i].unpaid;
                work += s.levels[i].barrier_work;
                (s.segment, s.levels[i].storage - work - acc)
            }));
            *u = acc;
        }
        let barrier_unpaid = r.samples.last().map_or(0.0, |s| s.barrier_unpaid);
        let total_beyond = {
            let mut u = 0.0;
            max_rise(r.samples.iter().map(|s| {
                u += s.levels.iter().map(|l| l.unpaid).sum::<f64>();
                (s.segment, s.storage - u - s.barrier_unpaid)
            }))
        };
        println!(
            "{kind:?} sampled {rate} Hz with barrier: min q_2 = {q:.4} rad, max V_b = {:.4e} J, \
             total rise {:e} J, level rises {:?}, level rises beyond W_b,i + unpaid {:?}, \
             unpaid {:?}, barrier unpaid {barrier_unpaid:e} J, total rise beyond unpaid \
             {total_beyond:e} J",
            max_barrier(&r),
            f.energy_generated,
            f.level_energy_generated,
            level_beyond,
            unpaid
        );
        assert!(q > Q2_MIN, "{kind:?} {rate} Hz: joint 2 at {q}");
        for (i, b) in level_beyond.iter().enumerate().skip(1) {
            assert!(*b <= 1e-9, "{rate} Hz level {}: rise {b:e} J", i + 1);
        }
        assert!(
            total_beyond <= TOTAL_SLACK,
            "{rate} Hz: total storage rose {total_beyond:e} J beyond the unpaid"
        );
        let bound = if rate >= 1000.0 { 1e-6 } else { 5e-5 };
        assert!(
            barrier_unpaid <= bound,
            "{rate} Hz: the barrier generated {barrier_unpaid:e} J that nothing paid (> {bound:e} J)"
        );
    }
}

/// The slack of the total-storage bounds \[J\]: rounding (before level 1
/// reported its gains, 1e-6 J held level 1's own sampled error).
const TOTAL_SLACK: f64 = 1e-9;

/// Outside its zone the barrier changes nothing: with the bound at −0.9 rad
/// (zone edge −0.85 rad, never reached: the unlimited run stays above
/// −0.68 rad) every sample equals the unlimited run's, bit for bit, in
/// both modes.
#[test]
fn outside_its_zone_the_barrier_changes_nothing() {
    for mode in [Mode::Continuous, Mode::Sampled] {
        let free = run::run(&scenario(false, mode, 1000.0), Kind::LocalTanks, false).expect("run");
        let mut sc = scenario(true, mode, 1000.0);
        if let Some(jl) = sc.joint_limits.as_mut() {
            jl.lower[J] = -0.9;
        }
        let far = run::run(&sc, Kind::LocalTanks, false).expect("run");
        assert_eq!(free.samples.len(), far.samples.len());
        for (a, b) in free.samples.iter().zip(&far.samples) {
            assert_eq!(b.barrier, Some((0.0, 0.0)), "t = {}", b.t);
            assert_eq!(
                (&a.q, &a.qd, &a.tau, a.storage),
                (&b.q, &b.qd, &b.tau, b.storage),
                "t = {}",
                a.t
            );
        }
    }
}

/// `max_t (x(t) − min_{s≤t} x(s))` of `S − U`, `S` the total storage
/// (with `V_b`) and `U` the running sum of `unpaid(sample)` \[J\]: how much the
/// total storage rose beyond what was reported unpaid.
fn rise_beyond(r: &Run, unpaid: impl Fn(&phic_sim::sim::Sample) -> f64) -> f64 {
    let mut u = 0.0;
    max_rise(r.samples.iter().map(|s| {
        u += unpaid(s);
        (s.segment, s.storage - u)
    }))
}

/// Sampled mode with the global tank (fade band as in the continuous test)
/// at 1 kHz and 250 Hz: the joint stays inside, and
///
/// - what the global tank books, `Σ_{i≥2} S_i + E_g + V_b` plus the
///   barrier's work on level 1 summed (`Σ W_{b,1}`, energy that left through
///   the barrier's port to level 1), rises by no more than the global tank's
///   reported unpaid debits + 1e-9 J (rounding; measured ≤ 2e-15 J);
/// - the total storage `S = Σ S_i + E_g + V_b` rises by no more than the
///   global tank's unpaid debits and level 1's (no tank: what it gained,
///   its own sampled-impedance error, docs/tanks.md §9; the total rose by
///   7.8e-10 J and 2.0e-7 J) + `TOTAL_SLACK`.
///
/// Before the barrier was booked as a port its rebounds were charged to the
/// tank as kinetic leak and the total rose by 0.013 J (1 kHz) and 0.046 J
/// (250 Hz) with nothing unpaid (docs/joint_limits.md §6).
#[test]
fn sampled_global_tank_books_the_barrier() {
    for rate in [1000.0, 250.0] {
        let sc = scenario_with(true, Mode::Sampled, rate, &["planar.fade=[0.01, 0.05]"]);
        let r = run::run(&sc, Kind::GlobalTank, false).expect("run");
        let f = figures(&r);
        let q = min_q2(&r);
        let unpaid: f64 = r.samples.iter().map(|s| s.global_unpaid).sum();
        let beyond = rise_beyond(&r, |s| s.global_unpaid + s.levels[0].unpaid);
        let (mut u, mut w1) = (0.0, 0.0);
        let without_level_1 = max_rise(r.samples.iter().map(|s| {
            u += s.global_unpaid;
            w1 += s.levels[0].barrier_work;
            (s.segment, s.storage - s.levels[0].storage + w1 - u)
        }));
        println!(
            "GlobalTank sampled {rate} Hz with barrier: min q_2 = {q:.4} rad, max V_b = {:.4e} J, \
             total rise {:e} J, unpaid {unpaid:e} J, rise beyond unpaid {beyond:e} J \
             (booked part: {without_level_1:e} J), faded samples {:?}",
            max_barrier(&r),
            f.energy_generated,
            f.faded_samples
        );
        assert!(q > Q2_MIN, "{rate} Hz: joint 2 at {q}");
        assert!(max_barrier(&r) > 1e-3, "{rate} Hz: the barrier never acted");
        assert!(
            without_level_1 <= 1e-9,
            "{rate} Hz: the booked storage rose {without_level_1:e} J beyond the unpaid \
             {unpaid:e} J"
        );
        assert!(
            beyond <= TOTAL_SLACK,
            "{rate} Hz: total storage rose {beyond:e} J beyond the unpaid {unpaid:e} J"
        );
    }
}
