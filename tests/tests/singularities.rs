//! Algorithmic singularities passed by fading a level out
//! (docs/singularities.md): planar campaign cases that stop at a singular
//! level without a fade band run through with one.

use phic::paper::Kind;
use phic_sim::campaign::{self, Case, Status};
use phic_sim::run;
use phic_sim::scenario::Mode;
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
                // Each level's storage rises at most by the kinetic energy
                // handed to it that its tank could not pay (reported).
                let last = s.last().expect("samples");
                for (i, rise) in o.level_rises.iter().enumerate() {
                    let unpaid = last.levels[i].unpaid_transfer;
                    assert!(
                        *rise <= unpaid + tol,
                        "seed {seed} level {}: rise {rise} > unpaid {unpaid}",
                        i + 1
                    );
                }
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
        // The singular configurations are reached in 0.28–0.49 s. (Seed 10
        // held at 1 kHz later loses stability on its own — its last
        // level's kinetic energy grows from 10 J to 7 kJ in 0.15 s with all
        // levels active — which is the sampled loop's energy, not the fade.)
        c.scenario.duration = 1.0;
        let (s, r) = samples(&c);
        assert!(r.is_ok(), "seed {seed}: {r:?}");
        assert!(s.iter().all(|x| x.storage.is_finite()));
        let faded = (0..s[0].levels.len()).any(|i| s.iter().any(|x| !x.levels[i].active));
        assert!(faded, "seed {seed}: no level faded in sampled mode");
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
