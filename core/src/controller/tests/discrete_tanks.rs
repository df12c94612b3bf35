//! Discrete tanks over adversarial sequences.

use super::*;

/// One step's checks of the tank invariants; `prev` are the tank energies
/// before the step (level tanks, then the global tank).
fn tank_checks(
    tanks: &[Tank<f64>],
    prev: &[f64],
    diag: &crate::controller::Diagnostics<f64>,
) -> Result<(), TestCaseError> {
    for (k, (t, e0)) in tanks.iter().zip(prev).enumerate() {
        let check = t.check_step(*e0, true);
        prop_assert!(check.is_ok(), "tank {k}: {check:?}");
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
            let mut rng = Rng::new(seed);
            let mut ctl = planar(kind);
            // The E_min promise is the Euler tank's (docs/tanks.md §8).
            ctl.set_accounting(crate::controller::Accounting::Euler);
            let (mut q, mut qd) = planar_random(&mut rng, &model, &mut ctl, kind, 2.0);
            for _ in 0..300 {
                adversarial(&mut rng, &mut q, &mut qd, &q0);
                if rng.index(30) == 0 {
                    let l = ctl.levels_mut();
                    l.1.set_reference(SVector::from([rng.sym(3.0)])).expect("ref");
                    l.3.set_reference(SVector::from([rng.sym(2.0)])).expect("ref");
                }
                let prev: Vec<f64> = tanks_of(&ctl).iter().map(Tank::energy).collect();
                let s0 = snapshot(&ctl);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                        let d = o.diagnostics;
                        tank_checks(&tanks_of(&ctl), &prev, &d)?;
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
            let mut rng = Rng::new(seed);
            let mut ctl = justin(kind, &model);
            ctl.set_accounting(crate::controller::Accounting::Euler);
            let (mut q, mut qd) = justin_random(&mut rng, &model, &mut ctl, kind, 2.0);
            for _ in 0..60 {
                adversarial(&mut rng, &mut q, &mut qd, &q0);
                let prev: Vec<f64> = tanks_of(&ctl).iter().map(Tank::energy).collect();
                let s0 = snapshot(&ctl);
                match ctl.step(&model, &q, &qd) {
                    Ok(o) => {
                        prop_assert!(o.torque.iter().all(|t| t.is_finite()));
                        let d = o.diagnostics;
                        tank_checks(&tanks_of(&ctl), &prev, &d)?;
                    }
                    Err(_) => prop_assert_eq!(snapshot(&ctl), s0),
                }
            }
        }
    }
}

/// `Controller::tanks` lists every tank where it sits: the planar local
/// tanks of levels 2–5 in order, the global tank alone, none for the
/// classical law.
#[test]
fn tanks_are_listed_with_their_site() {
    use crate::error::Site;
    let sites = |kind| -> Vec<Site> { planar(kind).tanks().iter().map(|(s, _)| *s).collect() };
    assert_eq!(
        sites(Kind::LocalTanks),
        [2, 3, 4, 5].map(Site::Level).to_vec()
    );
    assert_eq!(sites(Kind::GlobalTank), vec![Site::GlobalTank]);
    assert!(sites(Kind::Classical).is_empty());
    let ctl = planar(Kind::LocalTanks);
    let energies: Vec<f64> = ctl.tanks().iter().map(|(_, t)| t.energy()).collect();
    let direct = [
        ctl.levels().1.tank(),
        ctl.levels().2.tank(),
        ctl.levels().3.tank(),
        ctl.levels().4.tank(),
    ]
    .map(|t| t.expect("local tank").energy());
    assert_eq!(energies, direct.to_vec());
}
