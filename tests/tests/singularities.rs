//! Algorithmic singularities passed by fading a level out
//! (docs/singularities.md): planar campaign cases that stop at a singular
//! level without a fade band run through with one; so do Panda campaign
//! cases and Justin-like reaches that cross a torso (level 2) singularity.

use phic::paper::Kind;
use phic_sim::campaign::{self, Case, Status};
use phic_sim::run;
use phic_sim::scenario::{Mode, Step};
use phic_sim::sim::Sample;

/// Planar campaign seeds whose hierarchy reaches an algorithmic
/// singularity (levels 3 or 4) within 0.5 s, found by
/// `phic-sim campaign --cases 12 --seed 3 --duration 3`.
const SINGULAR_SEEDS: [u64; 3] = [5, 9, 10];
const BAND: [f64; 2] = [1e-2, 5e-2];

fn case(seed: u64, kind: Kind, fade: Option<[f64; 2]>) -> Case {
    let mut case = campaign::planar_case(seed, 3.0).expect("case");
    case.kind = kind;
    case.scenario.planar.as_mut().expect("planar").fade = fade;
    case
}

fn samples(case: &Case) -> (Vec<Sample>, anyhow::Result<()>) {
    let mut out = Vec::new();
    let r = run::run_streaming(&case.scenario, case.kind, false, &mut |x: &Sample| {
        out.push(x.clone());
        Ok(())
    })
    .map(|_| ());
    (out, r)
}

/// Local tanks: what a fade switch handed a level that neither its tank
/// nor its spring could pay, the level owes, so its storage net of its
/// debt, `S_i − D_i`, never rises (`Outcome::level_rises`,
/// docs/singularities.md §3); and it owes nothing else: its debt never
/// exceeds the unpaid transfers summed up to then.
fn owes_only_its_unpaid_transfers(s: &[Sample], o: &campaign::Outcome, tol: f64) {
    let seed = o.seed;
    for (i, rise) in o.level_rises.iter().enumerate() {
        assert!(
            *rise <= tol,
            "seed {seed} level {}: S_i − D_i rose by {rise} (debt up to {:?})",
            i + 1,
            o.debts.get(i)
        );
    }
    for x in s {
        for (i, l) in x.levels.iter().enumerate() {
            assert!(
                l.debt <= l.unpaid_transfer + tol,
                "seed {seed} level {} at {}: debt {} > unpaid {}",
                i + 1,
                x.t,
                l.debt,
                l.unpaid_transfer
            );
        }
    }
}

fn peak_torque(s: &[Sample]) -> f64 {
    s.iter()
        .flat_map(|x| x.tau.iter())
        .fold(0.0, |m: f64, t| m.max(t.abs()))
}

#[test]
fn without_a_fade_band_these_cases_stop_at_a_singular_level() {
    for seed in SINGULAR_SEEDS {
        let o = campaign::run_case(&case(seed, Kind::LocalTanks, None));
        assert!(
            matches!(&o.status, Status::Singular(m) if m.contains("singular")),
            "seed {seed}: {:?}",
            o.status
        );
    }
}

#[test]
fn fading_passes_the_singularity_and_generates_no_energy() {
    for seed in SINGULAR_SEEDS {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let c = case(seed, kind, Some(BAND));
            let (s, r) = samples(&c);
            assert!(r.is_ok(), "seed {seed} {kind:?}: {r:?}");
            let o = campaign::run_case(&c);
            assert_eq!(o.status, Status::Completed);
            let tol = campaign::tolerance(o.largest_storage);
            // The total storage never rises: a mode switch moves kinetic
            // energy between levels, it creates none.
            assert!(
                o.total_rise <= tol,
                "seed {seed} {kind:?}: total rise {}",
                o.total_rise
            );
            let faded = (0..s[0].levels.len())
                .filter(|&i| s.iter().any(|x| !x.levels[i].active))
                .count();
            assert!(faded > 0, "seed {seed} {kind:?}: no level faded");
            if kind == Kind::LocalTanks {
                owes_only_its_unpaid_transfers(&s, &o, tol);
            }
            // Torques stay bounded: no more than 25× the peak of the first
            // 0.1 s (the start transient, far from any singularity). Near
            // the band the decoupling grows like 1/c: c_off = 1e-2 against
            // c ≈ 0.3–1 at the start gave at most 17.7× (measured).
            let start: Vec<Sample> = s.iter().take_while(|x| x.t <= 0.1).cloned().collect();
            let ratio = peak_torque(&s) / peak_torque(&start);
            println!(
                "seed {seed} {kind:?}: torque peak / start peak = {ratio:.1}, rises {:?}, unpaid {:?}",
                o.level_rises, o.unpaid
            );
            assert!(ratio < 25.0, "seed {seed} {kind:?}: torque ratio {ratio}");
        }
    }
}

#[test]
fn the_firmware_path_passes_it_too() {
    for seed in SINGULAR_SEEDS {
        let mut c = case(seed, Kind::LocalTanks, Some(BAND));
        c.scenario.mode = Mode::Sampled;
        // The singular configurations are reached in 0.28–0.49 s (the
        // whole 3 s, and what the energy does, in
        // `the_sampled_loop_near_a_singularity_stays_bounded`).
        c.scenario.duration = 1.0;
        let (s, r) = samples(&c);
        assert!(r.is_ok(), "seed {seed}: {r:?}");
        assert!(s.iter().all(|x| x.storage.is_finite()));
        let faded = (0..s[0].levels.len()).any(|i| s.iter().any(|x| !x.levels[i].active));
        assert!(faded, "seed {seed}: no level faded in sampled mode");
    }
}

/// The held decoupling torque near a singularity (docs/tanks.md §9, "The
/// held decoupling torque"): `τ_μ` grows like `|q̇|²/c` there, and held over
/// a period it lengthens `q̇` by `½ h² τ_μᵀ M⁻¹ τ_μ`, which feeds on itself.
/// Without `step`'s hold compensation (`controller/hold.rs`) the planar fade scenario (level 3
/// driven towards its singularity, `q_2^d = −1`, band `[0.05, 0.2]`) ran
/// away at 1 kHz under the global tank (7 MN·m at 2.45 s) and generated
/// 5.8 J with local tanks, and the campaign seeds above, held at 1 kHz,
/// lost stability after the crossing (seed 10: 10 J to 7 kJ in 0.15 s). With
/// it: every run completes, the torque stays bounded, and the storage rises
/// only by what the tanks and level 1 (no tank: its own sampled error)
/// report unpaid.
#[test]
fn the_sampled_loop_near_a_singularity_stays_bounded() {
    let fade_scenario = || {
        let sets = [
            "mode=\"sampled\"".to_string(),
            "planar.q2_goal=-1".to_string(),
            "planar.fade=[0.05, 0.2]".to_string(),
        ];
        phic_sim::scenario::Scenario::load("planar", None, &sets).expect("scenario")
    };
    let mut cases: Vec<(String, Case)> = Vec::new();
    for kind in [Kind::GlobalTank, Kind::LocalTanks] {
        cases.push((
            format!("fade scenario {kind:?}"),
            Case {
                scenario: fade_scenario(),
                kind,
                ..case(0, kind, None)
            },
        ));
        for seed in SINGULAR_SEEDS {
            let mut c = case(seed, kind, Some(BAND));
            c.scenario.mode = Mode::Sampled;
            cases.push((format!("seed {seed} {kind:?}"), c));
        }
    }
    for (name, c) in &cases {
        let (s, r) = samples(c);
        let mut acc = phic_sim::output::Accumulator::default();
        s.iter().for_each(|x| acc.push(x));
        let f = acc.figures();
        let unpaid: f64 = s
            .iter()
            .map(|x| x.global_unpaid + x.levels.iter().map(|l| l.unpaid).sum::<f64>())
            .sum();
        let s1 = f.level_energy_generated[0];
        let start: Vec<Sample> = s.iter().take_while(|x| x.t <= 0.1).cloned().collect();
        let ratio = peak_torque(&s) / peak_torque(&start);
        println!(
            "{name}: peak torque {:.3e} ({ratio:.1} × the first 0.1 s), total rise {:.3e}, \
             unpaid {unpaid:.3e}, level-1 rise {s1:.3e}",
            peak_torque(&s),
            f.energy_generated
        );
        assert!(r.is_ok(), "{name}: {r:?}");
        // Measured: the campaign seeds at most 4.5 × (seed 10, global; 3.2 ×
        // before the global tank's levels damped its debt); the fade
        // scenario, whose start transient is gentle (28 N·m) and whose
        // level 1, which cannot fade, reaches c₁ ≈ 0.03 with a period that
        // resolves the decoupling only to h·ω_μ ≈ 1.4, 87 × (global; 83 ×
        // before level 1 damped its own debt there, 101 × before its levels
        // damped the global debt, 129 × before level 1 owed) and 5.0 ×
        // (local; 43 × before a level in debt damped itself).
        let bound = if name.starts_with("seed") { 5.0 } else { 150.0 };
        assert!(
            ratio < bound,
            "{name}: peak torque {ratio} × the start transient"
        );
        // The total rises by what the tanks and level 1 (no tank: what it
        // gained) report unpaid, at most.
        assert!(
            f.energy_generated <= unpaid + 1e-9,
            "{name}: total rise {} > {unpaid} (level 1 rose by {s1})",
            f.energy_generated
        );
        // Beyond level 1 (no tank) it rises by at most 1e-5 J under the
        // global tank (measured ≤ 6.4e-6 J) and by at most 1e-6 J with local
        // tanks (measured ≤ 1.1e-8 J). It was 0.029 J on the fade scenario
        // (kinetic leak into levels whose tanks are empty), 5.7e-3 J once
        // the springs paid what empty tanks cannot, and fell to 0 J
        // when a level in debt began paying it back with its damping
        // (docs/tanks.md §9, "A debt"). Without the compensation seeds 9
        // and 10 rose by 0.15 and 0.10 J with local tanks and 0.29 and
        // 1.6 J with the global one.
        let allowed = if c.kind == Kind::GlobalTank {
            1e-5
        } else {
            1e-6
        };
        assert!(
            f.energy_generated <= s1 + allowed,
            "{name}: total rise {} beyond level 1's {s1}",
            f.energy_generated
        );
    }
}

/// Planar campaign sets whose arm, sampled at 1 kHz under the global tank,
/// sweeps through singular configurations of levels 3 and 4 within a few
/// periods (seed 19: `c₄` 0.73 → 0.015 in 4 ms at a kinetic energy of
/// 10 J). There the held decoupling torque turns `q̇` by more than the
/// period can follow: its work `w = ½ h² τ_μᵀ M⁻¹ τ_μ` exceeded the kinetic
/// energy `T` itself, which no damping along `M q̇` can remove, and seeds
/// 19 and 23 ran away (storage 6e35 J and 2.4e3 J) while 20 and 24
/// generated 11 J and 1.6 J (all of it reported unpaid). Local tanks passed
/// them. Claim: under the global tank they complete, the total storage
/// rises by no more than level 1 (no tank) reports it gained plus 1e-5 J,
/// and the torque stays within 30 × its start transient.
const FAST_CROSSING_SEEDS: [u64; 4] = [19, 20, 23, 24];

#[test]
fn the_global_tank_sampled_passes_fast_crossings() {
    for seed in FAST_CROSSING_SEEDS {
        let mut c = case(seed, Kind::GlobalTank, Some(BAND));
        c.scenario.mode = Mode::Sampled;
        let (s, r) = samples(&c);
        let mut acc = phic_sim::output::Accumulator::default();
        s.iter().for_each(|x| acc.push(x));
        let f = acc.figures();
        let s1 = f.level_energy_generated[0];
        let start: Vec<Sample> = s.iter().take_while(|x| x.t <= 0.1).cloned().collect();
        let ratio = peak_torque(&s) / peak_torque(&start);
        println!(
            "seed {seed}: total rise {:.3e} J, level-1 rise {s1:.3e} J, torque peak {ratio:.1} × the start",
            f.energy_generated
        );
        assert!(r.is_ok(), "seed {seed}: {r:?}");
        assert!(
            f.energy_generated <= s1 + 1e-5,
            "seed {seed}: total rise {} J beyond level 1's {s1} J",
            f.energy_generated
        );
        assert!(ratio < 30.0, "seed {seed}: torque peak {ratio} × the start");
    }
}

/// Panda campaign seeds whose random reference drives level 2 (the elbow
/// joint) into an algorithmic singularity (found by
/// `phic-sim campaign --cases 90 --seed 100 --duration 3`).
const PANDA_SEEDS: [u64; 2] = [131, 147];

#[test]
fn panda_references_through_an_elbow_singularity() {
    for seed in PANDA_SEEDS {
        let stopped = campaign::panda_case(seed, 1.5).expect("case");
        let o = campaign::run_case(&stopped);
        assert!(
            matches!(o.status, Status::Singular(_)),
            "seed {seed}: {:?}",
            o.status
        );
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut c = stopped.clone();
            c.kind = kind;
            campaign::set_fade(&mut c.scenario, Some(BAND));
            let o = campaign::run_case(&c);
            assert_eq!(o.status, Status::Completed, "seed {seed} {kind:?}");
            assert!(!o.violates(), "seed {seed} {kind:?}: {o:?}");
            println!(
                "Panda seed {seed} {kind:?}: faded {} unpaid {:?} rises {:?}",
                o.faded, o.unpaid, o.level_rises
            );
        }
    }
}

/// Justin-like cases: the campaign draw of `seed` (gains, damping ratio,
/// drift gains, tanks, start, pulse; `campaign::justin_case(seed, 3.0)`)
/// with its first reference step replaced by a reach at t = 0 — hand
/// offsets `left`, `right` (0.40–0.43 m), far beyond the campaign's
/// ±0.08 m — and a return to the drawn offsets at 1.5 s. Stretching an arm
/// takes the torso motion the hand task needs, and level 2 (the torso) loses
/// rank in `J̄_2 = J_2 P_2`: without a band the runs stop with "level 2 is
/// near a singularity" at 0.41–0.80 s (seed 6 under the global tank: 1.59 s,
/// after the return), `c_2` fallen from 0.041–0.049 at the start to
/// 6e-8…2e-5. Random campaign references (±0.08 m, ±0.2 rad) do not get
/// there: seeds 1000–1039 at 1.5 s all completed with every c_i above
/// 7.8e-4 (as did the 30 of an earlier search).
type Reach = (u64, [f64; 3], [f64; 3]);
const JUSTIN_REACHES: [Reach; 3] = [
    // Left hand forward and to the left.
    (0, [0.3, 0.3, 0.0], [0.0, 0.0, 0.0]),
    // Both hands up and out, with a drawn torque pulse.
    (6, [0.0, 0.3, 0.3], [0.0, -0.3, 0.3]),
    // Right hand out to the right.
    (7, [0.0, 0.0, 0.0], [0.0, -0.4, 0.0]),
];

fn justin_reach((seed, left, right): Reach, kind: Kind, fade: Option<[f64; 2]>) -> Case {
    let mut c = campaign::justin_case(seed, 3.0).expect("case");
    let drawn = c.scenario.steps[0];
    c.scenario.steps = vec![
        Step {
            time: 0.0,
            left_hand: left,
            right_hand: right,
            ..drawn
        },
        Step { time: 1.5, ..drawn },
    ];
    c.kind = kind;
    campaign::set_fade(&mut c.scenario, fade);
    c.scenario.validate().expect("valid");
    c
}

#[test]
fn justin_reaches_stop_at_a_singular_torso_level_without_a_band() {
    for reach in JUSTIN_REACHES {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let o = campaign::run_case(&justin_reach(reach, kind, None));
            println!("Justin seed {} {kind:?}: {:?}", reach.0, o.status);
            assert!(
                matches!(&o.status, Status::Singular(m) if m.contains("level 2")),
                "seed {} {kind:?}: {:?}",
                reach.0,
                o.status
            );
        }
    }
}

#[test]
fn justin_reaches_pass_the_torso_singularity_with_a_band() {
    for reach in JUSTIN_REACHES {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            passes_with_a_band(&justin_reach(reach, kind, Some(BAND)));
        }
    }
}

/// Reaches that stalled right after the return step at 1.5 s while level 2
/// was faded out (the drawn clutch is the paper's switch, `δ = 0`). The
/// stall is not the faded level, which commands nothing: a tank (level 3's,
/// or the global one) slides on `E^min`, and its equivalent clutch
/// `β = −p0/p1` swings from 1e-3 to 1 within microseconds, which the
/// integrator follows in steps of 1e-8 s (measured: seed 5, left hand
/// `[0, 0.4, 0]`, local tanks, `β₃` 2e-3 → 0.5 in 3 µs at t = 1.50142 s).
const JUSTIN_STALLING_REACHES: [Reach; 4] = [
    (5, [0.0, 0.4, 0.0], [0.0, 0.0, 0.0]),
    (5, [0.0, 0.3, -0.3], [0.0, 0.0, 0.0]),
    (5, [0.0, 0.3, 0.3], [0.0, -0.3, 0.3]),
    (6, [0.0, 0.4, 0.0], [0.0, 0.0, 0.0]),
];

#[test]
fn a_stall_at_a_sliding_clutch_is_not_blamed_on_a_faded_level() {
    let mut stalled = 0;
    for reach in JUSTIN_STALLING_REACHES {
        let seed = reach.0;
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let c = justin_reach(reach, kind, Some(BAND));
            assert_eq!(c.scenario.justin.as_ref().map(|j| j.clutch_ramp), Some(0.0));
            let o = campaign::run_case(&c);
            println!("Justin seed {seed} {kind:?}: {:?}", o.status);
            assert!(!o.violates(), "seed {seed} {kind:?}: {o:?}");
            match &o.status {
                Status::Completed => {}
                // The stop says what it is, a tank at its threshold, and
                // the remedies; never "level 2 is near a singularity".
                Status::Stopped(m) => {
                    stalled += 1;
                    assert!(
                        m.contains("max_steps")
                            && m.contains("clutch_ramp")
                            && !m.contains("motion was becoming violent"),
                        "seed {seed} {kind:?}: {m}"
                    );
                }
                Status::Singular(m) => panic!("seed {seed} {kind:?}: blamed on a level: {m}"),
            }
        }
    }
    // The stall is there to be named (measured: 6 of the 8 runs), else
    // this test would not see the message.
    assert!(stalled >= 3, "only {stalled} runs stalled");
}

#[test]
fn with_a_clutch_ramp_the_stalling_reaches_pass() {
    for reach in JUSTIN_STALLING_REACHES {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut c = justin_reach(reach, kind, Some(BAND));
            if let Some(j) = c.scenario.justin.as_mut() {
                j.clutch_ramp = 0.01;
            }
            passes_with_a_band(&c);
        }
    }
}

/// A Justin-like reach with a fade band: level 2 fades out, the run
/// completes, neither the total storage nor level 1's rises, a local
/// level's storage net of its debt does not rise, the torques stay bounded.
fn passes_with_a_band(c: &Case) {
    let (seed, kind) = (c.seed, c.kind);
    let (s, r) = samples(c);
    assert!(r.is_ok(), "seed {seed} {kind:?}: {r:?}");
    let o = campaign::run_case(c);
    assert_eq!(o.status, Status::Completed, "seed {seed} {kind:?}");
    assert!(!o.violates(), "seed {seed} {kind:?}: {o:?}");
    let tol = campaign::tolerance(o.largest_storage);
    // The total storage never rises beyond the pulse's work.
    assert!(
        o.total_rise <= tol,
        "seed {seed} {kind:?}: total rise {}",
        o.total_rise
    );
    // Level 2 faded out: it went below c_off on the way.
    let min2 = s
        .iter()
        .filter_map(|x| x.levels[1].conditioning)
        .fold(f64::INFINITY, f64::min);
    assert!(
        s.iter().any(|x| !x.levels[1].active),
        "seed {seed} {kind:?}: level 2 never faded (c_2 ≥ {min2:.1e})"
    );
    // The level above is not affected by the fade: the hand level's
    // storage T_1 + V_1 (no tank) never rises outside the pulse,
    // under either policy (a fade switch hands the torso's kinetic
    // energy to level 3 only), so its error stays bounded by its
    // storage at each step.
    assert!(
        o.level_rises[0] <= tol,
        "seed {seed} {kind:?}: level-1 rise {}",
        o.level_rises[0]
    );
    if kind == Kind::LocalTanks {
        owes_only_its_unpaid_transfers(&s, &o, tol);
    }
    // Torques stay bounded: no more than 25× the peak of the first
    // 0.1 s (the reach transient, c_2 ≈ 0.05, far from the
    // singularity); measured at most 3.3×.
    let start: Vec<Sample> = s.iter().take_while(|x| x.t <= 0.1).cloned().collect();
    let ratio = peak_torque(&s) / peak_torque(&start);
    println!(
        "Justin seed {seed} {kind:?}: min c_2 {min2:.1e}, torque peak / start peak = \
         {ratio:.2}, total rise {:.1e} J, rises {:?}, unpaid {:?}",
        o.total_rise, o.level_rises, o.unpaid
    );
    assert!(ratio < 25.0, "seed {seed} {kind:?}: torque ratio {ratio}");
}

/// Level 1 has no tank: in sampled mode its spring softens by what its
/// storage gains (docs/tanks.md §9, "Level 1"), and on planar campaign
/// seeds 4 and 13 (band `[1e-2, 5e-2]`, local tanks, 1 kHz) the spring had
/// softened to `σ_1 = 0` and level 1 then rose by 0.34 and 0.51 J. What
/// it cannot pay it now owes, and damps itself harder until it has paid it
/// back: its storage rises by at most 1e-2 J, and its storage net of the
/// debt not at all. Seed 13's debt is its torque pulse's work, which a
/// firmware without torque sensing cannot tell from a hold error (told the
/// torque, its spring keeps 98 %): both run as such a firmware.
#[test]
fn level_1_pays_back_what_its_spring_cannot() {
    for seed in [4, 13] {
        let mut c = case(seed, Kind::LocalTanks, Some(BAND));
        c.scenario.mode = Mode::Sampled;
        c.scenario.external_torque_known = false;
        let (s, r) = samples(&c);
        assert!(r.is_ok(), "seed {seed}: {r:?}");
        // Net of the pulse's work on level 1 (told to `step`).
        let l1 = |x: &Sample| x.levels[0].storage - x.levels[0].external_work;
        let rise = phic_sim::output::max_rise(s.iter().map(|x| (x.segment, l1(x))));
        let net =
            phic_sim::output::max_rise(s.iter().map(|x| (x.segment, l1(x) - x.levels[0].debt)));
        let owed = s.iter().map(|x| x.levels[0].debt).fold(0.0, f64::max);
        let sigma = s
            .iter()
            .map(|x| x.levels[0].spring_scale)
            .fold(1.0, f64::min);
        println!("seed {seed}: level 1 rise {rise:.3e} J, net {net:.3e} J, largest debt {owed:.3e} J, min σ₁ {sigma}");
        assert_eq!(
            sigma, 0.0,
            "seed {seed}: level 1's spring never ran out: the test shows nothing"
        );
        assert!(rise <= 1e-2, "seed {seed}: level 1 rose by {rise} J");
        assert!(net <= 1e-12, "seed {seed}: S_1 − D_1 rose by {net} J");
    }
}

/// Sampled at 1 kHz (the firmware path), random planar sets of the
/// campaign (seeds 0–59, band `[1e-2, 5e-2]`; most of them fade a level,
/// some reach the limit of the held decoupling). Under both policies every
/// run completes and the total storage net of what is owed, `S − Σ D`,
/// never rises: what the measured booking could not charge to a tank is
/// owed and paid back (docs/tanks.md §9 "A debt"). With local tanks no
/// level's `S_i − D_i` rises either (measured ≤ 2.2e-14 J on seeds 30–329).
/// Under the global tank the total rose by up to 7.1 J (seed 51), all of it
/// reported unpaid but owed by nobody; now the global tank owes it
/// (`GlobalDiagnostics::debt`, up to 5.9 J there, paid back by the end of
/// every run).
#[test]
fn sampled_random_sets_owe_what_they_generate() {
    let (mut worst_local, mut worst_net) = (0.0_f64, 0.0_f64);
    for seed in 0..60 {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut c = case(seed, kind, Some(BAND));
            c.scenario.mode = Mode::Sampled;
            let (s, r) = samples(&c);
            assert!(r.is_ok(), "seed {seed} {kind:?}: {r:?}");
            let mut acc = phic_sim::output::Accumulator::default();
            s.iter().for_each(|x| acc.push(x));
            let f = acc.figures();
            // Net of the pulses' work, told to `step` (docs/tanks.md §9).
            let net = phic_sim::output::max_rise(
                s.iter()
                    .map(|x| (x.segment, x.net_storage() - x.external_work())),
            );
            assert!(
                net <= 1e-9,
                "seed {seed} {kind:?}: S − Σ D − W_ext rose by {net} J (S − W_ext by {} J)",
                f.energy_generated
            );
            worst_net = worst_net.max(net);
            if kind == Kind::GlobalTank {
                let end = s.last().map_or(0.0, |x| x.global_debt);
                assert!(
                    end <= 1e-9,
                    "seed {seed}: the global tank still owes {end} J at the end"
                );
            }
            if kind == Kind::LocalTanks {
                for (i, rise) in f.level_net_rise.iter().enumerate() {
                    assert!(
                        *rise <= 1e-9,
                        "seed {seed}: level {} S_i − D_i rose by {rise} J",
                        i + 1
                    );
                    worst_local = worst_local.max(*rise);
                }
            }
        }
    }
    println!(
        "worst S − Σ D rise {worst_net:.3e} J; local: worst S_i − D_i rise {worst_local:.3e} J"
    );
}

/// The samples of planar campaign case `seed` as the sampled campaign runs
/// it (`campaign --mode sampled --fade 1e-2,5e-2`); the case draws `kind`.
fn sampled_campaign_case(seed: u64, kind: Kind) -> (Vec<Sample>, anyhow::Result<()>) {
    let mut c = campaign::planar_case(seed, 3.0).expect("case");
    campaign::set_fade(&mut c.scenario, Some(BAND));
    c.scenario.mode = Mode::Sampled;
    assert_eq!(c.kind, kind, "seed {seed}");
    samples(&c)
}

/// What a local level's damping dissipates pays its debt before it refills
/// the level's tank (docs/tanks.md §9, "A debt"). Campaign case 101885
/// (planar, local tanks, sampled at 1 kHz, band): level 3 fades out at
/// t = 0.442 s carrying 11.3 J, and level 4 receives 7.3 J of it, which
/// its tank (`E^max` = 0.047 J) cannot pay: it owes 7.4 J. Its damping
/// then dissipated 1.3, 1.1, 0.9 J per period, but that went into the
/// tank first, capped at `E^max`, so the debt fell by 0.047 J per period
/// only; once the level was at rest 6.26 J were owed for the rest of the
/// run — energy generated, by the books, that nothing would pay back.
#[test]
fn a_local_level_pays_its_debt_with_what_its_damping_dissipates() {
    let (s, r) = sampled_campaign_case(101_885, Kind::LocalTanks);
    assert!(r.is_ok(), "{r:?}");
    let most = s.iter().map(|x| x.levels[3].debt).fold(0.0, f64::max);
    let end = s.last().map_or(f64::NAN, Sample::owed);
    println!("level 4: largest debt {most:.3e} J; owed at the end {end:.3e} J");
    assert!(
        most > 1.0,
        "level 4 never owed much: the test shows nothing"
    );
    assert!(end <= 0.1, "{end} J still owed at the end");
    let net = phic_sim::output::max_rise(
        s.iter()
            .map(|x| (x.segment, x.net_storage() - x.external_work())),
    );
    assert!(net <= 1e-9, "S − Σ D rose by {net} J");
}

/// A global tank that owes is paid back by its levels' damping, as a local
/// tank's debt (docs/tanks.md §9, "The global tank's debt"). Campaign case
/// 101525 (planar, global tank, sampled at 1 kHz, band): level 2 swings
/// the wrist joints at up to 77 rad/s, and every swing's hold error lands
/// in the global tank, which holds nothing. Owed but not damped, the debt
/// grew for the whole run, to 220 J (the total storage with it, 62 → 277
/// J: energy the controller generated). Each level under the tank now
/// damps its share of the debt away, as a local tank level its own: the
/// debt stays below 5 J (measured 0.75 J, 1.8 J once level 1 damps its own
/// debt too) and is paid back by the end.
#[test]
fn a_global_tank_that_owes_is_paid_back() {
    let (s, r) = sampled_campaign_case(101_525, Kind::GlobalTank);
    assert!(r.is_ok(), "{r:?}");
    let most = s.iter().map(|x| x.global_debt).fold(0.0, f64::max);
    let end = s.last().map_or(f64::NAN, |x| x.global_debt);
    let start = s.first().map_or(f64::NAN, |x| x.storage);
    let top = s.iter().map(|x| x.storage).fold(0.0, f64::max);
    println!("largest debt {most:.3e} J, at the end {end:.3e} J; storage {start:.3} J, at most {top:.3} J");
    assert!(most <= 5.0, "the global tank owed up to {most} J");
    assert!(end <= 1e-9, "the global tank still owes {end} J at the end");
    let net = phic_sim::output::max_rise(
        s.iter()
            .map(|x| (x.segment, x.net_storage() - x.external_work())),
    );
    assert!(net <= 1e-9, "S − Σ D rose by {net} J");
}

/// Under the global tank too, level 1 (no tank) damps away what its
/// softened spring could not pay, as under local tanks (docs/tanks.md §9,
/// "Level 1"). Campaign case 101193 (planar, global tank, sampled at
/// 1 kHz, band): level 1 owed up to 4.5 J and, its debt not damped, still
/// 2.2 J at the end of the run — energy generated and not paid back. Damped,
/// it owes at most 0.076 J and nothing at the end. What level 1 owes here
/// is its external torque pulse's work, which a firmware without torque
/// sensing cannot tell from a hold error (told the torque, level 1 owes
/// nothing on this case): run as such a firmware.
#[test]
fn level_1_under_the_global_tank_pays_back_its_debt() {
    let mut c = campaign::planar_case(101_193, 3.0).expect("case");
    campaign::set_fade(&mut c.scenario, Some(BAND));
    c.scenario.mode = Mode::Sampled;
    c.scenario.external_torque_known = false;
    assert_eq!(c.kind, Kind::GlobalTank);
    assert!(!c.scenario.pulses.is_empty());
    let (s, r) = samples(&c);
    assert!(r.is_ok(), "{r:?}");
    let most = s.iter().map(|x| x.levels[0].debt).fold(0.0, f64::max);
    let end = s
        .last()
        .map_or(f64::NAN, |x| x.levels[0].debt + x.global_debt);
    println!("level 1: largest debt {most:.3e} J; owed at the end {end:.3e} J");
    assert!(most > 1e-3, "level 1 never owed: the test shows nothing");
    assert!(end <= 1e-2, "{end} J still owed at the end");
    let net = phic_sim::output::max_rise(
        s.iter()
            .map(|x| (x.segment, x.net_storage() - x.external_work())),
    );
    assert!(net <= 1e-9, "S − Σ D rose by {net} J");
}

/// How long after its largest total debt a run takes to owe less than 5 %
/// of it \[s\] (infinite if it never does), and that debt \[J\].
fn payback_time(s: &[Sample]) -> (f64, f64) {
    let (peak, t_peak) =
        s.iter()
            .map(|x| (x.owed(), x.t))
            .fold((0.0, 0.0), |m, x| if x.0 > m.0 { x } else { m });
    let paid = s
        .iter()
        .find(|x| x.t > t_peak && x.owed() < 0.05 * peak)
        .map_or(f64::INFINITY, |x| x.t - t_peak);
    (paid, peak)
}

/// Continuous time pays a fade's debt back as the firmware loop does: a
/// level in debt damps itself in both, `evaluate` by the limit `h → 0` of
/// `step`'s damping (docs/tanks.md §9, "A debt"). Campaign case 101885
/// (planar, local tanks, band `[0.01, 0.05]`): level 3 fades out carrying
/// about 10 J that levels 4 and 5 cannot pay. Sampled at 1 kHz the debt was
/// paid back within 30 ms; in continuous time, paid at the levels' own
/// damping rate `p0_i` alone, level 4 still owed 2 J 0.3 s after the fade
/// (5 % of the largest debt was reached after 0.5 s). Claim: in both modes
/// the debts fall below 5 % of their largest within 0.1 s, and the storage
/// net of the debts never rises.
#[test]
fn both_modes_pay_a_fades_debt_back_alike() {
    let mut c = campaign::planar_case(101_885, 3.0).expect("case");
    campaign::set_fade(&mut c.scenario, Some(BAND));
    assert_eq!(c.kind, Kind::LocalTanks);
    for mode in [Mode::Continuous, Mode::Sampled] {
        c.scenario.mode = mode;
        let (s, r) = samples(&c);
        assert!(r.is_ok(), "{mode:?}: {r:?}");
        let (paid, peak) = payback_time(&s);
        let top = s.iter().map(|x| x.storage).fold(0.0, f64::max);
        let net = phic_sim::output::max_rise(
            s.iter()
                .map(|x| (x.segment, x.net_storage() - x.external_work())),
        );
        println!("{mode:?}: largest debt {peak:.3} J, below 5 % after {paid:.3} s; S − Σ D rose by {net:.2e} J");
        assert!(peak > 1.0, "{mode:?}: a debt of {peak} J shows nothing");
        assert!(paid <= 0.1, "{mode:?}: {paid} s to pay back {peak} J");
        assert!(
            net <= campaign::tolerance(top),
            "{mode:?}: S − Σ D rose by {net} J"
        );
    }
}

/// A level that starts at or below its `c_off` (here the planar preset's
/// levels 2–4 with the band `[0.5, 0.9]`: `c₂ = 0.058` and `c₃ = 0.45` at
/// `q0`) is faded from the first sample on, in continuous mode as the
/// firmware's first `step` fades it. The integrator's events only see a
/// switching function change sign, so one that starts beyond its threshold
/// needs the mode update at the start: without it, level 2 stayed active
/// below its band for 0.18 s of the continuous run (until an unrelated
/// event), while the sampled run faded it at once. Property: at no sample
/// of either mode is a fadeable level active with `c_i ≤ c_off` (at a
/// sample the event has been handled), and both modes start with level 2
/// out.
#[test]
fn a_level_that_starts_below_its_band_is_faded_from_the_start() {
    const C_OFF: f64 = 0.5;
    for mode in ["continuous", "sampled"] {
        let sets = [
            format!("mode=\"{mode}\""),
            "duration=0.3".to_string(),
            format!("planar.fade=[{C_OFF}, 0.9]"),
        ];
        let scenario = phic_sim::scenario::Scenario::load("planar", None, &sets).expect("scenario");
        for kind in Kind::ALL {
            let c = Case {
                scenario: scenario.clone(),
                kind,
                ..case(0, kind, None)
            };
            let (s, r) = samples(&c);
            assert!(r.is_ok(), "{mode} {kind:?}: {r:?}");
            let first = &s[0].levels;
            assert!(
                first[1].conditioning.is_some_and(|c| c < C_OFF),
                "{mode}: the scenario no longer starts below the band: {:?}",
                first[1].conditioning
            );
            assert!(!first[1].active, "{mode} {kind:?}: level 2 active at t = 0");
            for x in &s {
                // Levels 2–4 have the band (level 1 and the last cannot fade).
                for (i, l) in x.levels.iter().enumerate().take(4).skip(1) {
                    let c = l.conditioning.unwrap_or(f64::INFINITY);
                    assert!(
                        !(l.active && c <= C_OFF),
                        "{mode} {kind:?} t = {}: level {} active at c = {c}",
                        x.t,
                        i + 1
                    );
                }
            }
        }
    }
}

#[test]
fn a_level_left_lighter_by_a_fade_is_damped_within_the_period() {
    // Property: on the firmware path (sampled at 1 kHz, local tanks), a
    // level whose damping was drawn for its projected inertia stays damped
    // within the period once a level above it fades out and leaves it
    // lighter: no kinetic energy is pumped in by the held damping, so what
    // the levels owe stays small. Planar campaign set 600025 with the band
    // [5e-2, 2e-1] on levels 1–4: the TCP fades out at t = 0.191 s, and
    // level 2 (the joint sum, 11.7 N·m·s/rad) then owns the whole joint
    // space. Before `step` bounded each level's held damping by the period,
    // level 2's velocity flipped sign every sample and the levels owed up
    // to 2.2e4 J (measured 0.76 J with the bound).
    let mut c = campaign::planar_case(600025, 3.0).expect("case");
    campaign::set_fade(&mut c.scenario, Some([5e-2, 2e-1]));
    campaign::set_fade_first(&mut c.scenario, Some([5e-2, 2e-1]));
    c.scenario.mode = Mode::Sampled;
    let r = run::run(&c.scenario, Kind::LocalTanks, false).expect("run");
    assert!(
        r.samples.iter().any(|s| !s.levels[0].active),
        "level 1 never faded: the test shows nothing"
    );
    let debt = r
        .samples
        .iter()
        .map(|s| s.levels.iter().map(|l| l.debt).sum::<f64>())
        .fold(0.0, f64::max);
    let kinetic = r.samples.iter().map(|s| s.kinetic).fold(0.0, f64::max);
    println!("largest debt {debt:.3e} J, largest kinetic energy {kinetic:.3e} J");
    assert!(debt < 2.0, "the levels owed {debt} J");
}
