//! Justin-like scenario in sampled mode (1 kHz and 250 Hz, four reference
//! steps), docs/tanks.md §9: with the measured booking a tank level's
//! storage rises only by what its tank could not pay. The paper's tanks
//! (29)–(31) start empty, so early in each transient the kinetic leak of the
//! held torques can exceed what the level's damping has put in; that unpaid
//! energy is reported, and it is far below what the Euler tank generates.

use phic::paper::Kind;
use phic_sim::output::figures;
use phic_sim::run;
use phic_sim::scenario::Scenario;

#[test]
fn justin_sampled_generates_only_what_it_reports() {
    for rate in [1000.0, 250.0] {
        let load = |acc: &str| {
            let sets = [
                "mode=\"sampled\"".to_string(),
                format!("rate={rate}"),
                format!("accounting=\"{acc}\""),
            ];
            Scenario::load("justin", None, &sets).expect("scenario")
        };
        let euler = figures(&run::run(&load("euler"), Kind::LocalTanks, false).expect("run"));
        let r = run::run(&load("storage"), Kind::LocalTanks, false).expect("run");
        let f = figures(&r);
        let mut unpaid = [0.0; 3];
        for s in &r.samples {
            for (u, l) in unpaid.iter_mut().zip(&s.levels) {
                *u += l.unpaid;
            }
        }
        println!(
            "justin {rate} Hz local: rises euler {:?} storage {:?} unpaid {unpaid:?}; \
             final errors euler {:?} storage {:?}",
            euler.level_energy_generated,
            f.level_energy_generated,
            euler.final_task_error,
            f.final_task_error
        );
        // Every level, level 1 included: level 1 has no tank, so what its
        // storage gains over a period is reported as unpaid (generated).
        for (i, (rise, unpaid)) in f.level_energy_generated.iter().zip(&unpaid).enumerate() {
            assert!(
                *rise <= unpaid + 1e-9,
                "{rate} Hz level {}: rise {rise} > unpaid {unpaid}",
                i + 1
            );
        }
        // Level 2 generates nothing beyond 1e-6 J (the Euler tank: 0.095 J at
        // 1 kHz, 0.85 J at 250 Hz). What was left, 3.8e-6 and 9.6e-4 J, all
        // fell in the first period after the 0.5 s reference step, where the
        // level starts from rest with an empty tank: the hold error of the
        // spring, which `step` now evaluates half-way along the motion its
        // force causes (controller/hold.rs; measured 1.3e-8 and 1.8e-15 J).
        assert!(
            f.level_energy_generated[1] <= 1e-6,
            "{rate} Hz: level 2 rose by {} J",
            f.level_energy_generated[1]
        );
        // Level 3, the last level, whose tank is empty after the 3.0 s and
        // 5.5 s steps (E₃ = 0 < E₃^min, β₃ = 0): its x̂ follows only its own
        // measured motion J̄₃Δq. Taken through the projector of the sample
        // alone, that motion contains a first-order share of the higher
        // levels' fast motion (P₃ turns while they move): x̂₃ drifted from
        // its reference, V₃ grew, and the level rose by 1.46e-5 J at 1 kHz
        // and 2.5e-4 J at 250 Hz, all of it unpaid. The last level's motion
        // is now measured through the period's mean projector (docs/tanks.md
        // §9): 4.0e-6 and 6.8e-5 J were left, the kinetic leak of the held
        // torques into a level at rest with an empty tank and no potential.
        // The goal is 1e-6 J at both rates.
        assert!(
            f.level_energy_generated[2] <= 1e-6,
            "{rate} Hz: level 3 rose by {} J",
            f.level_energy_generated[2]
        );
        // Level 1 has no tank: what its storage would gain, its spring gives
        // up (σ₁ V₁, docs/tanks.md §9, "Level 1"), and gets back from what
        // it loses. It rose by 2.7e-7 J (1 kHz) and 7.0e-5 J (250 Hz), all
        // reported, before its spring paid; it rises by rounding now
        // (8.2e-48 / 3.4e-48 J), and still tracks.
        assert!(
            f.level_energy_generated[0] <= 1e-12,
            "{rate} Hz: level 1 rose by {} J",
            f.level_energy_generated[0]
        );
        assert!(f.final_task_error[0] < 1e-3);

        let g = run::run(&load("storage"), Kind::GlobalTank, false).expect("run");
        let gf = figures(&g);
        let gu: f64 = g.samples.iter().map(|s| s.global_unpaid).sum();
        let s1 = gf.level_energy_generated[0];
        println!(
            "justin {rate} Hz global: total rise {:e}, unpaid {gu:e}, level-1 rise {s1:e}",
            gf.energy_generated
        );
        // The total rises by at most the unpaid debits: the global tank's
        // and level 1's (no tank; its spring pays, down to σ₁ = 0).
        let u1: f64 = g.samples.iter().map(|s| s.levels[0].unpaid).sum();
        assert!(
            s1 <= u1 + 1e-12,
            "{rate} Hz global: level 1 rose {s1}, reported {u1}"
        );
        assert!(
            gf.energy_generated <= gu + u1 + 1e-9,
            "{rate} Hz global: total rise {} > unpaid {gu} + level 1's {u1}",
            gf.energy_generated
        );
        // Beyond level 1 the total rises by at most 1e-6 J (measured 0 J at
        // both rates; it was 3.8e-6 J at 1 kHz, the level-2 hold error).
        assert!(
            gf.energy_generated <= s1 + 1e-6,
            "{rate} Hz global: total rise {} beyond level 1's {s1}",
            gf.energy_generated
        );
    }
}

/// Effort limits at 30 % of the classical law's peak control torque
/// `|τ_j − g_j|` per joint (sampled, 1 kHz; the simulator compensates gravity
/// inside the plant, so the limits apply to `τ − g`): the torque stays within
/// them at every cycle, and the tank levels generate nothing beyond what they
/// report unpaid (the booking uses the applied, scaled level torques).
/// What happens to the hierarchy is printed, next to the unlimited run.
///
/// (30 % of the peak of the full `τ` is below the gravity load of 11 of the
/// 17 joints, measured: no controller can hold the arm then, and the clamped
/// gravity compensation, not a gradient, pumps energy; docs/tanks.md §9.)
#[test]
fn justin_effort_limits_keep_the_balance() {
    let base = ["mode=\"sampled\"".to_string()];
    let sc = Scenario::load("justin", None, &base).expect("scenario");
    let classical = run::run(&sc, Kind::Classical, false).expect("classical");
    let n = sc.q0.len();
    // g(q) is not recorded; the control torque of the classical run is
    // τ − g with g from the model at the sample.
    let plant = run::justin_setup(&sc, Kind::Classical).expect("setup").0;
    let mut peak = vec![0.0f64; n];
    for s in &classical.samples {
        let q = nalgebra::SVector::<f64, 17>::from_column_slice(&s.q);
        let mut d = phic::model::Dynamics::default();
        phic::model::RobotModel::dynamics(&plant.model, &q, &nalgebra::SVector::zeros(), &mut d)
            .expect("g");
        for ((p, t), g) in peak.iter_mut().zip(&s.tau).zip(d.gravity.iter()) {
            *p = p.max((t - g).abs());
        }
    }
    let limits: Vec<f64> = peak.iter().map(|p| 0.3 * p).collect();
    let mut limited = sc.clone();
    limited.torque_limits = limits.clone();
    limited.limits_exclude_gravity = true;
    limited.validate().expect("limits valid");
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        let free = figures(&run::run(&sc, kind, false).expect("run"));
        let r = run::run(&limited, kind, false).expect("limited run");
        let f = figures(&r);
        let mut saturated = 0usize;
        for s in &r.samples {
            let q = nalgebra::SVector::<f64, 17>::from_column_slice(&s.q);
            let mut d = phic::model::Dynamics::default();
            phic::model::RobotModel::dynamics(
                &plant.model,
                &q,
                &nalgebra::SVector::zeros(),
                &mut d,
            )
            .expect("g");
            let mut at = false;
            for ((t, l), g) in s.tau.iter().zip(&limits).zip(d.gravity.iter()) {
                let c = (t - g).abs();
                assert!(c <= l * (1.0 + 1e-9) + 1e-12, "{kind:?}: |τ − g| {c} > {l}");
                at |= c >= l * (1.0 - 1e-9) && *l > 0.0;
            }
            saturated += usize::from(at);
        }
        let mut unpaid = [0.0; 3];
        let mut gu = 0.0;
        for s in &r.samples {
            for (u, l) in unpaid.iter_mut().zip(&s.levels) {
                *u += l.unpaid;
            }
            gu += s.global_unpaid;
        }
        println!(
            "justin {kind:?} limits 30 % of classical peak |τ − g|: {saturated} of {} cycles at \
             a limit; level rises {:?} (unlimited {:?}), unpaid {unpaid:?} / global {gu:e}, \
             total rise {:e}; final task errors {:?} (unlimited {:?}), max deviations {:?}",
            r.samples.len(),
            f.level_energy_generated,
            free.level_energy_generated,
            f.energy_generated,
            f.final_task_error,
            free.final_task_error,
            f.max_deviation
        );
        assert!(saturated > 0, "the limits were never reached");
        if kind == Kind::LocalTanks {
            let levels = f.level_energy_generated.iter().zip(&unpaid).enumerate();
            for (i, (rise, u)) in levels.skip(1) {
                assert!(
                    *rise <= u + 1e-9,
                    "level {}: rise {rise} > unpaid {u}",
                    i + 1
                );
            }
        } else {
            // The global tank's storage Σ_{i≥2} (T_i + V_i) + E_g.
            let lower = r.samples.iter().map(|s| {
                let v: f64 = s
                    .levels
                    .iter()
                    .skip(1)
                    .map(|l| l.kinetic + l.potential)
                    .sum();
                (s.segment, v + s.global_tank.unwrap_or(0.0))
            });
            let rise = phic_sim::output::max_rise(lower);
            assert!(
                rise <= gu + 1e-9,
                "global tank storage rise {rise} > unpaid {gu}"
            );
        }
        // Level 1 has no tank: while its own torque does not fit, it is
        // scaled (s_1 < 1), and a scaled spring with its full potential as
        // storage generates (1 − s_1) G_1ᵀ ẋ_1: its storage rose by 107 J,
        // and it stayed saturated in 95 % of the cycles (final errors 3.4,
        // 0.64, 5.5). Its spring now gives up what its storage would gain
        // (σ₁ V₁) and gets it back from what it loses: nothing is generated,
        // and the softer spring asks for torques that fit.
        println!(
            "level-1 storage rise under saturation: {:e} J, min σ₁ {}",
            f.level_energy_generated[0], f.min_spring_scale[0]
        );
        // (Under the global tank σ₁ reached 0: 4.4e-9 J left unpaid.)
        assert!(
            f.level_energy_generated[0] <= unpaid[0] + 1e-12 && unpaid[0] <= 1e-6,
            "{kind:?}: level 1 rose by {} J under saturation (unpaid {})",
            f.level_energy_generated[0],
            unpaid[0]
        );
        assert!(f.min_spring_scale[0] < 0.5, "the spring never softened");
        // ... and its damping gave it back: at the end level 1 is the
        // paper's again.
        let last = r.samples.last().expect("samples").levels[0].spring_scale;
        assert!(last == 1.0, "{kind:?}: σ₁ ends at {last}");
        assert!(
            f.final_task_error[0] < 1e-3,
            "{kind:?}: level 1 ends {} from its goal",
            f.final_task_error[0]
        );
    }
}
