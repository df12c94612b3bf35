//! An external joint-torque pulse from the scenario: with local tanks the
//! total storage rises at most by the work the pulse does (Ṡ ≤ q̇ᵀ τ_ext).

use phic::paper::{Kind, PlanarController};
use phic_sim::output::max_rise;
use phic_sim::run;
use phic_sim::scenario::Scenario;
use phic_sim::sim::{external, simulate, Hooks, Observation};

#[test]
fn pulse_work_bounds_the_storage() {
    let sets = [
        "duration=3.0".to_string(),
        "pulses=[{joint=2, start=1.5, length=0.2, torque=3.0}]".to_string(),
    ];
    let sc = Scenario::load("planar", None, &sets).expect("scenario");
    assert_eq!(sc.pulses.len(), 1);
    for kind in [Kind::LocalTanks, Kind::GlobalTank] {
        let (plant, mut ctl, q0) = run::planar_setup(&sc, kind).expect("setup");
        // Port power of the external torque at each control instant.
        let mut power = Vec::new();
        let mut q = Vec::new();
        let mut obs = |o: &Observation<6>, _c: &PlanarController<f64>| {
            power.push(o.qd.dot(&o.tau_ext));
            q.push(o.q);
        };
        let mut none = |_t: f64, _c: &mut PlanarController<f64>| Ok(false);
        let samples = simulate(
            &plant,
            &mut ctl,
            q0,
            &run::options(&sc),
            Hooks {
                events: &mut none,
                observer: Some(&mut obs),
                progress: None,
                sink: None,
            },
        )
        .expect("simulation");
        let h = sc.period();
        let mut work = 0.0;
        let mut injected = false;
        let mut series = vec![(0, samples[0].storage)];
        for k in 1..samples.len() {
            // The pulse is constant on [t_{k-1}, t_k] (its edges lie on the
            // control grid), so its work there is exactly τ_ext · Δq.
            let mid = (k as f64 - 0.5) * h;
            let tau = external::<6>(&sc.pulses, mid);
            work += tau.dot(&(q[k] - q[k - 1]));
            injected |= power[k].abs() > 1e-6;
            series.push((0, samples[k].storage - work));
        }
        // Largest rise of S − W_ext over any interval [s, t].
        let worst = max_rise(series);
        println!("{kind:?}: largest rise of S - W_ext: {worst:e} J (work {work:e} J)");
        assert!(injected, "the pulse did work");
        // Tolerance: the work is exact for the piecewise-constant pulse, so
        // what is left is integration error (measured: 0 J, the storage never
        // rises above the work).
        assert!(
            worst < 1e-3,
            "{kind:?}: storage exceeds the work by {worst}"
        );
    }
}

/// Sampled, the firmware booking learns what its held torques did from the
/// kinetic energy the levels gain beyond their own ports (docs/tanks.md §9,
/// "External work"). Told the external torque of the period
/// (`Controller::step_with_external`; here the scenario's pulse, which the
/// simulator knows), it takes the external work out of that, so a pulse
/// that brakes the robot no longer masks a hold error the booking would
/// have charged. Campaign case 100326 (planar, global tank, sampled at
/// 1 kHz, band `[0.01, 0.05]`): joint 6 turns at 13 rad/s against a
/// −0.83 N·m pulse, and judged across the pulse the total storage net of
/// the debts and of the pulse's work rose by 0.23 J. Claim: it never
/// rises (1e-9 J), as in continuous time.
#[test]
fn sampled_a_pulse_hides_no_hold_error() {
    let mut c = phic_sim::campaign::planar_case(100_326, 3.0).expect("case");
    phic_sim::campaign::set_fade(&mut c.scenario, Some([1e-2, 5e-2]));
    c.scenario.mode = phic_sim::scenario::Mode::Sampled;
    assert_eq!(c.kind, Kind::GlobalTank);
    assert!(!c.scenario.pulses.is_empty(), "case without a pulse");
    let (rise, work) = rise_net_of_pulses(&c);
    println!("largest rise of S − Σ D − W_ext: {rise:.3e} J (pulse work {work:.3e} J)");
    assert!(rise <= 1e-9, "S − Σ D − W_ext rose by {rise} J");
}

/// A firmware without torque sensing that runs a momentum observer
/// (`Controller::set_observer`, docs/observer.md; `step` books its estimate,
/// confirmed by the energy balance) books the pulse of
/// [`sampled_a_pulse_hides_no_hold_error`] as a sensing one does. Firmware
/// compensates gravity with `g(q_k)` (`gravity = "sampled"`: the plant the
/// observer watches has gravity). Judged net of the pulse's true work, the
/// total storage net of the debts does not rise, whatever the observer's
/// gain and dead band: the balance takes back what the estimate claims
/// beyond the work done. Before the balance, the lag of a slow observer
/// (`K_O` = 20/s) was booked as the pulse's work: the storage rose by
/// 3.1e-2 J at 1 kHz and 2.2e-2 J at 2 kHz, and by 1.9e-5 J unfiltered
/// without a dead band. Without the observer (nothing told) the braking
/// pulse masks the hold error: 0.20 J.
#[test]
fn sampled_a_momentum_observer_stands_in_for_torque_sensing() {
    let rise = |gain: Option<f64>, threshold: f64, rate: f64| {
        let mut c = phic_sim::campaign::planar_case(100_326, 3.0).expect("case");
        phic_sim::campaign::set_fade(&mut c.scenario, Some([1e-2, 5e-2]));
        c.scenario.mode = phic_sim::scenario::Mode::Sampled;
        c.scenario.gravity = phic_sim::scenario::Gravity::Sampled;
        c.scenario.external_torque_known = false;
        c.scenario.observer_gain = gain;
        c.scenario.observer_threshold = threshold;
        c.scenario.rate = rate;
        c.scenario.validate().expect("valid");
        rise_net_of_pulses(&c).0
    };
    let blind = rise(None, 0.0, 1000.0);
    assert!(blind > 0.1, "without an observer: {blind} J");
    for gain in [f64::INFINITY, 100.0, 20.0] {
        for threshold in [0.0, 0.01] {
            for rate in [1000.0, 2000.0] {
                let r = rise(Some(gain), threshold, rate);
                println!(
                    "K_O = {gain}, dead band {threshold} N·m, {rate} Hz: S − Σ D − W_ext rose by {r:.3e} J"
                );
                assert!(
                    r <= 1e-9,
                    "K_O = {gain}, dead band {threshold}, {rate} Hz: S − Σ D − W_ext rose by {r} J"
                );
            }
        }
    }
}

/// Runs a campaign case and returns its samples, one per control period.
fn samples(c: &phic_sim::campaign::Case) -> Vec<phic_sim::sim::Sample> {
    let mut s = Vec::new();
    run::run_streaming(
        &c.scenario,
        c.kind,
        false,
        &mut |x: &phic_sim::sim::Sample| {
            s.push(x.clone());
            Ok(())
        },
    )
    .expect("run");
    s
}

/// Runs a campaign case and returns the largest rise of its total storage
/// net of the debts and of the pulses' true work (judged across the
/// pulses, by segment) \[J\], and that work \[J\].
fn rise_net_of_pulses(c: &phic_sim::campaign::Case) -> (f64, f64) {
    let s = samples(c);
    let work = phic_sim::campaign::pulse_work(&s, &c.scenario.pulses);
    let rise = max_rise(
        s.iter()
            .zip(&work)
            .map(|(x, w)| (x.segment, x.net_storage() - w)),
    );
    (rise, work.last().copied().unwrap_or(0.0))
}

/// The sampled plant applies a pulse exactly as the campaign judges it:
/// over every control period the robot's energy `E = ½ q̇ᵀ M q̇ + U`
/// changes by the held torque's work `τ_kᵀ Δq` plus the pulse's
/// `τ_p Δq_j`, to the plant's integration error, in the periods where the
/// pulse starts and ends as in the others (campaign case 100748: joint 1
/// pushed by 2.3 N·m for 0.236 s, gravity sampled as firmware does):
/// measured 6.9e-8 J in the worst period (fast motion), bound 1e-6 J. Was
/// red: the plant's RK4 took the pulse at each stage's time, and a stage on
/// an edge saw the next piece: at the pulse's end the plant did 1.0e-4 J
/// less of the pulse's work than `τ_p Δq` says.
#[test]
fn the_sampled_plant_applies_a_pulse_as_its_work_says() {
    use phic::model::RobotModel;
    let mut c = phic_sim::campaign::planar_case(100_748, 3.0).expect("case");
    c.scenario.mode = phic_sim::scenario::Mode::Sampled;
    c.scenario.gravity = phic_sim::scenario::Gravity::Sampled;
    c.scenario.validate().expect("valid");
    assert_eq!(c.scenario.pulses.len(), 1);
    let s = samples(&c);
    let model = phic::model::planar_arm::<f64>().expect("model");
    let energy = |x: &phic_sim::sim::Sample| {
        let q = nalgebra::SVector::<f64, 6>::from_column_slice(&x.q);
        let qd = nalgebra::SVector::<f64, 6>::from_column_slice(&x.qd);
        let mut d = phic::model::Dynamics::default();
        model.dynamics(&q, &qd, &mut d).expect("dynamics");
        0.5 * qd.dot(&(d.mass * qd)) + d.potential
    };
    let work = phic_sim::campaign::pulse_work(&s, &c.scenario.pulses);
    let mut worst: f64 = 0.0;
    for k in 1..s.len() {
        let (a, b) = (&s[k - 1], &s[k]);
        let held: f64 = (0..6).map(|j| a.tau[j] * (b.q[j] - a.q[j])).sum();
        let external = energy(b) - energy(a) - held;
        worst = worst.max((external - (work[k] - work[k - 1])).abs());
    }
    println!("largest period error of the pulse's work: {worst:.3e} J");
    assert!(
        worst <= 1e-6,
        "the plant's external work differs by {worst} J"
    );
}

/// What the simulator reports of an observer's energy balance
/// (`Sample::external_balance`, `external_unconfirmed`; CSV columns of the
/// same names, summary `external_balance_J`, `external_unconfirmed_J`): on
/// the pulse case of
/// [`sampled_a_momentum_observer_stands_in_for_torque_sensing`] with a slow
/// observer (`K_O` = 20/s, no dead band) the balance summed over the run
/// is the pulse's true work, in every period the booking was told no more
/// than the balance showed, and the estimate's lag claimed work the
/// balance took back.
#[test]
fn the_simulator_reports_the_observers_balance() {
    let mut c = phic_sim::campaign::planar_case(100_326, 3.0).expect("case");
    phic_sim::campaign::set_fade(&mut c.scenario, Some([1e-2, 5e-2]));
    c.scenario.mode = phic_sim::scenario::Mode::Sampled;
    c.scenario.gravity = phic_sim::scenario::Gravity::Sampled;
    c.scenario.external_torque_known = false;
    c.scenario.observer_gain = Some(20.0);
    c.scenario.observer_threshold = 0.0;
    c.scenario.validate().expect("valid");
    let s = samples(&c);
    let work = phic_sim::campaign::pulse_work(&s, &c.scenario.pulses);
    let last = s.last().expect("samples");
    let true_work = work.last().copied().unwrap_or(0.0);
    println!(
        "balance {:.6e} J, pulse {true_work:.6e} J, booked {:.6e} J, taken back {:.3e} J",
        last.external_balance,
        last.external_work(),
        last.external_unconfirmed
    );
    assert!(true_work.abs() > 1e-2, "the pulse did {true_work} J");
    assert!((last.external_balance - true_work).abs() <= 1e-6);
    for w in s.windows(2) {
        let booked = w[1].external_work() - w[0].external_work();
        let balance = w[1].external_balance - w[0].external_balance;
        assert!(
            booked <= balance + 1e-12,
            "t {}: booked {booked}, balance {balance}",
            w[1].t
        );
    }
    assert!(
        last.external_unconfirmed > 1e-3,
        "taken back {}",
        last.external_unconfirmed
    );
}
