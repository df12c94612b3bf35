//! The hold compensation of `τ_μ` (`controller/hold.rs`, docs/tanks.md §9).

use super::*;
use crate::controller::{Accounting, Output};
use crate::model::Dynamics;

/// Checks one step's compensation `τ_h` against an independent
/// computation: it is `−(γ/h) M q̇` with `γ ∈ [0, 1]`, `decoupling_hold` is
/// `½ h² τ_μᵀ M⁻¹ τ_μ` (nalgebra's Cholesky), and the velocity
/// `q̇ + h M⁻¹ (τ_μ + τ_h)` predicted for the end of the period has the
/// kinetic energy `q̇` had (where `w < T`); `step` with `Accounting::Euler`
/// does not compensate.
fn check<const N: usize>(
    with: &Output<f64, N>,
    tau_h: SVector<f64, N>,
    without: &Output<f64, N>,
    dynamics: &Dynamics<f64, N>,
    qd: &SVector<f64, N>,
) -> Result<(), TestCaseError> {
    let m = dynamics.mass;
    let chol = m.cholesky().expect("SPD");
    let tau_mu = with.tau_mu;
    prop_assert_eq!(tau_mu, without.tau_mu);
    let w = 0.5 * H * H * tau_mu.dot(&chol.solve(&tau_mu));
    let hold = with.diagnostics.decoupling_hold;
    prop_assert!(
        (hold - w).abs() <= 1e-9 * w.abs() + 1e-300,
        "w {hold} vs {w}"
    );
    prop_assert_eq!(without.diagnostics.decoupling_hold, 0.0);
    let momentum = m * qd;
    let kinetic = 0.5 * qd.dot(&momentum);
    // τ_h = −(γ/h) M q̇: γ from the component along M q̇, and nothing else.
    let gamma = -H * tau_h.dot(&momentum) / momentum.norm_squared();
    let scale = with.torque.amax().max(1.0);
    prop_assert!(
        (tau_h + momentum * (gamma / H)).amax() <= 1e-9 * scale,
        "τ_h not along M q̇"
    );
    prop_assert!((-1e-12..=1.0 + 1e-12).contains(&gamma), "γ = {gamma}");
    if w < 0.9 * kinetic && w > 1e-12 * kinetic {
        let v = qd + chol.solve(&(tau_mu + tau_h)) * H;
        let end = 0.5 * v.dot(&(m * v));
        prop_assert!(
            (end - kinetic).abs() <= 1e-8 * kinetic + 1e-6 * w,
            "T {kinetic} -> {end} (w {w}, γ {gamma})"
        );
        prop_assert!(gamma > 0.0);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The compensation on random planar and Justin-like states, both tank
    /// policies; the classical law does not compensate.
    #[test]
    fn hold_compensation_keeps_the_predicted_kinetic_energy(seed in any::<u64>(), fast in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let qd_scale = if fast { 3.0 } else { 0.5 };
        let model = planar_model();
        for kind in KINDS {
            let mut c = planar(kind);
            let (q, qd) = planar_random(&mut rng, &model, &mut c, kind, qd_scale);
            let mut e = c.clone();
            e.set_accounting(Accounting::Euler);
            let with = *c.step(&model, &q, &qd).expect("step");
            let without = *e.step(&model, &q, &qd).expect("step");
            prop_assert_eq!(e.hold_damping, SVector::<f64, 6>::zeros());
            if kind == Kind::Classical {
                prop_assert_eq!(with.torque, without.torque);
                prop_assert_eq!(with.diagnostics.decoupling_hold, 0.0);
            } else {
                check(&with, c.hold_damping, &without, c.dynamics(), &qd)?;
            }
        }
        let model = justin_model();
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            let mut c = justin(kind, &model);
            let (q, qd) = justin_random(&mut rng, &model, &mut c, kind, qd_scale);
            let mut e = c.clone();
            e.set_accounting(Accounting::Euler);
            let with = *c.step(&model, &q, &qd).expect("step");
            let without = *e.step(&model, &q, &qd).expect("step");
            prop_assert_eq!(e.hold_damping, SVector::<f64, 17>::zeros());
            check(&with, c.hold_damping, &without, c.dynamics(), &qd)?;
        }
    }
}

/// At rest nothing is held that could lengthen `q̇`: no compensation.
#[test]
fn no_compensation_at_rest() {
    let model = planar_model();
    let q = paper::planar_q0::<f64>();
    let mut c = planar(Kind::LocalTanks);
    c.reset(&model, &q).expect("reset");
    let o = *c.step(&model, &q, &SVector::zeros()).expect("step");
    assert_eq!(o.diagnostics.decoupling_hold, 0.0);
    assert_eq!(o.tau_mu, SVector::<f64, 6>::zeros());
}
