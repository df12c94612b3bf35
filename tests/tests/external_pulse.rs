//! An external joint-torque pulse from the scenario: with local tanks the
//! total storage rises at most by the work the pulse does (Ṡ ≤ q̇ᵀ τ_ext).

use phic::paper::{Kind, PlanarController};
use phic_sim::output::max_rise;
use phic_sim::run;
use phic_sim::scenario::Scenario;
use phic_sim::sim::{simulate, Hooks, Observation};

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
        let mut obs = |o: &Observation<6>, _c: &PlanarController<f64>| {
            power.push(o.qd.dot(&o.tau_ext));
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
            // Trapezoidal work of τ_ext over [t_{k-1}, t_k].
            work += 0.5 * h * (power[k - 1] + power[k]);
            injected |= power[k].abs() > 1e-6;
            series.push((0, samples[k].storage - work));
        }
        // Largest rise of S − W_ext over any interval [s, t].
        let worst = max_rise(series);
        println!("{kind:?}: largest rise of S - W_ext: {worst:e} J (work {work:e} J)");
        assert!(injected, "the pulse did work");
        // Tolerance: the quadrature of the work across the pulse edges (the
        // power jumps there; the sampled power misses up to one step).
        assert!(
            worst < 1e-3,
            "{kind:?}: storage exceeds the work by {worst}"
        );
    }
}
