//! The passivity campaign (issue: every accepted input keeps the guarantee):
//! seeded random valid parameter sets on the three models and all three
//! controllers, run in continuous mode (and once sampled). The tank controllers never generate
//! energy beyond the stated tolerance (`phic_sim::campaign::tolerance`), the
//! classical law does on some, and every invalid set is refused with its
//! typed error. See `phic_sim::campaign` for what is drawn and judged; the
//! long run is `cargo run --release -p phic-sim -- campaign --cases 10000`.

use phic_sim::campaign::{self, CampaignOptions};
use phic_sim::scenario::Mode;

#[test]
fn passivity_campaign() {
    // Fixed seeds: a failure reproduces with `phic-sim campaign --seed S --cases 1`.
    let opts = CampaignOptions {
        cases: 56,
        seed: 0,
        duration: 3.0,
        invalid: 200,
        fade: None,
        fade_first: false,
        mode: Mode::Continuous,
        observer: None,
    };
    let tally = campaign::run_campaign(&opts, |o| println!("{o:?}")).expect("campaign");
    println!("{tally:#?}");
    assert!(
        tally.violations.is_empty(),
        "tank controllers generated energy: {:#?}",
        tally.violations
    );
    assert!(
        tally.classical_generating > 0,
        "the classical law should generate energy on some case"
    );
    assert_eq!(tally.invalid_refused, 200);
    // Runs that stop do so at a singularity (another issue's work: they are
    // judged up to the stop); other stops must stay rare, and enough cases
    // must run to their end for the campaign to show something.
    let run: usize = tally.cases.iter().sum();
    let singular: usize = tally.singular.iter().sum();
    let stopped: usize = tally.stopped.iter().sum();
    assert!(
        stopped * 10 <= run,
        "{stopped} of {run} cases stopped without a singularity"
    );
    assert!(
        (run - singular - stopped) * 3 >= run,
        "only {} of {run} cases completed",
        run - singular - stopped
    );
}

/// The same cases with a fade band on every fadeable level
/// (docs/singularities.md): no case stops at a singularity any more, and
/// the tank controllers still generate nothing — the total never rises, and
/// no local-tank level's storage net of its debt rises: what a fade switch
/// handed a level unpaid, it owes (`Outcome::violates`).
/// The 56 cases of seeds 0–55 with the fade band `[1e-2, 5e-2]`, run in
/// `mode` (with `observer`: `CampaignOptions::observer`); their tally.
fn faded_cases(mode: Mode, observer: Option<f64>) -> campaign::Tally {
    let opts = CampaignOptions {
        cases: 56,
        seed: 0,
        duration: 3.0,
        invalid: 0,
        fade: Some([1e-2, 5e-2]),
        fade_first: false,
        mode,
        observer,
    };
    let tally = campaign::run_campaign(&opts, |o| println!("{o:?}")).expect("campaign");
    println!("{tally:#?}");
    tally
}

/// [`faded_cases`] without an observer: no tank controller generated energy, and some tank case faded
/// a level (else the tests below show nothing). Returns the tally.
fn faded_campaign(mode: Mode) -> campaign::Tally {
    let tally = faded_cases(mode, None);
    assert!(
        tally.violations.is_empty(),
        "tank controllers generated energy: {:#?}",
        tally.violations
    );
    assert!(
        tally.faded[1] + tally.faded[2] > 0,
        "no tank case faded a level: the test shows nothing"
    );
    tally
}

#[test]
fn passivity_campaign_with_fading() {
    let tally = faded_campaign(Mode::Continuous);
    assert_eq!(
        tally.singular,
        [0, 0, 0],
        "cases still stop at singularities"
    );
}

/// The same cases sampled, as firmware runs them (`step` once per period,
/// torques held; `--mode sampled`): every tank case runs to its end, and
/// net of what the tanks owe (`Σ D_i + D_g`: what a booking could not pay,
/// paid back by the damping, docs/tanks.md §9) neither the total storage
/// nor, with local tanks, any level's storage rises (measured over 200
/// cases, seeds 0–199: ≤ 2.8e-14 J).
#[test]
fn passivity_campaign_sampled() {
    let tally = faded_campaign(Mode::Sampled);
    assert_eq!(
        tally.singular[1..],
        [0, 0],
        "tank cases stop at singularities"
    );
    assert_eq!(tally.stopped[1..], [0, 0], "tank cases stopped");
}

/// The same cases run as a firmware without torque sensing whose
/// controller books a momentum observer's estimate (`K_O` = 100/s, dead
/// band 0.01 N·m, `Controller::set_observer`, gravity compensated with
/// `g(q_k)`; docs/observer.md), judged against the pulses' true work: no
/// tank controller generates energy, and every tank case runs to its end.
/// Also three cases of the long campaign that did generate energy before
/// the estimate was confirmed by the energy balance (observer.md §1): the
/// booking trusted it, and its errors showed as generated energy: 101525
/// (global tank) 0.090 J, 101825 (local tanks, the filter's lag at a
/// pulse's edges) 1.9e-2 J, 100105 (global, no pulse: the estimate's error
/// in fast motion) 9.2e-3 J.
#[test]
fn passivity_campaign_sampled_with_an_observer() {
    let tally = faded_cases(Mode::Sampled, Some(100.0));
    assert!(
        tally.violations.is_empty(),
        "the observer's booking generated energy: {:#?}",
        tally.violations
    );
    assert_eq!(tally.stopped[1..], [0, 0], "tank cases stopped");
    for seed in [101_525, 101_825, 100_105] {
        let mut case = campaign::planar_case(seed, 3.0).expect("case");
        campaign::set_fade(&mut case.scenario, Some([1e-2, 5e-2]));
        case.scenario.mode = Mode::Sampled;
        case.scenario.external_torque_known = false;
        case.scenario.observer_gain = Some(100.0);
        case.scenario.gravity = phic_sim::scenario::Gravity::Sampled;
        case.scenario.validate().expect("valid");
        let o = campaign::judge(&case);
        println!("{o:?}");
        assert!(!o.violates(), "seed {seed}: {o:?}");
        assert_ne!(o.kind, phic::paper::Kind::Classical);
    }
}

#[test]
fn invalid_panda_sets_are_refused_with_their_level_and_field() {
    // Property: every invalid Panda set (seeds ≡ 2 mod 3 of the campaign) is
    // refused by `panda_controller` with exactly its typed error, and the
    // draws cover every kind of invalid entry (8 kinds: the three
    // stiffnesses, the damping ratio, drift gains, tanks, the elbow index,
    // the global tank).
    let mut kinds = std::collections::BTreeSet::new();
    for seed in (2..600u64).step_by(3) {
        campaign::check_invalid(seed).expect("refused with the expected error");
        let (_, elbow, _, e) = campaign::invalid_panda_case(seed);
        kinds.insert(format!("{e:?} {}", elbow >= 7));
    }
    assert!(kinds.len() >= 8, "{kinds:#?}");
}

/// Level 1 fading on random sets (docs/singularities.md §2, "Level 1"):
/// the 56 cases of seeds 0–55 in continuous time, with the band
/// `[5e-2, 2e-1]` on every fadeable level and on the planar TCP (a tank
/// level then, with its case's level-2 drift gain and tank). Level 1 fades
/// in some tank cases, and the tank controllers generate nothing (the
/// total, and each local level net of its debt).
#[test]
fn a_fading_level_1_generates_nothing_on_random_sets() {
    let opts = CampaignOptions {
        cases: 56,
        seed: 0,
        duration: 3.0,
        invalid: 0,
        fade: Some([5e-2, 2e-1]),
        fade_first: true,
        mode: Mode::Continuous,
        observer: None,
    };
    let tally = campaign::run_campaign(&opts, |o| println!("{o:?}")).expect("campaign");
    println!("{tally:#?}");
    assert!(
        tally.violations.is_empty(),
        "tank controllers generated energy: {:#?}",
        tally.violations
    );
    assert!(
        tally.faded_first[1] + tally.faded_first[2] > 0,
        "level 1 faded in no tank case: the test shows nothing"
    );
}
