//! The hold compensation of `τ_μ` (`controller/hold.rs`, docs/tanks.md §9).

use super::*;
use crate::controller::{Accounting, Output};
use crate::model::Dynamics;

/// Checks one step's compensation against an independent computation
/// from the uncompensated step (`Accounting::Euler`, which holds all of
/// `τ_μ⁰` and compensates nothing): the held decoupling is `s τ_μ⁰` with
/// `s = min(1, √(T / 4 w⁰))`, `w⁰ = ½ h² τ_μ⁰ᵀ M⁻¹ τ_μ⁰` (nalgebra's
/// Cholesky); `decoupling_hold` is `s² w⁰ ≤ ¼ T`; `τ_h` is `−(γ/h) M q̇`
/// with `γ ∈ [0, 1]`; and the velocity `q̇ + h M⁻¹ (s τ_μ⁰ + τ_h)`
/// predicted for the end of the period has the kinetic energy `q̇` had.
/// Returns whether the decoupling was limited (`s < 1`).
fn check<const N: usize>(
    with: &Output<f64, N>,
    tau_h: SVector<f64, N>,
    without: &Output<f64, N>,
    dynamics: &Dynamics<f64, N>,
    qd: &SVector<f64, N>,
) -> Result<bool, TestCaseError> {
    let m = dynamics.mass;
    let chol = m.cholesky().expect("SPD");
    let momentum = m * qd;
    let kinetic = 0.5 * qd.dot(&momentum);
    let full = without.tau_mu;
    let w0 = 0.5 * H * H * full.dot(&chol.solve(&full));
    prop_assert_eq!(without.diagnostics.decoupling_hold, 0.0);
    prop_assert_eq!(without.diagnostics.decoupling_scale, 1.0);
    let s = if w0 <= 0.25 * kinetic {
        1.0
    } else {
        (0.25 * kinetic / w0).sqrt()
    };
    let scale = with.diagnostics.decoupling_scale;
    prop_assert!((scale - s).abs() <= 1e-9, "s {scale} vs {s}");
    let tau_mu = with.tau_mu;
    if s == 1.0 {
        prop_assert_eq!(tau_mu, full);
    } else {
        prop_assert!((tau_mu - full * s).amax() <= 1e-12 * full.amax() * s);
    }
    let w = s * s * w0;
    let hold = with.diagnostics.decoupling_hold;
    prop_assert!(
        (hold - w).abs() <= 1e-9 * w.abs() + 1e-300,
        "w {hold} vs {w}"
    );
    prop_assert!(
        hold <= 0.25 * kinetic * (1.0 + 1e-12),
        "w {hold} > T/4 ({kinetic})"
    );
    // τ_h = −(γ/h) M q̇: γ from the component along M q̇, and nothing else.
    let gamma = -H * tau_h.dot(&momentum) / momentum.norm_squared();
    let torque = with.torque.amax().max(1.0);
    prop_assert!(
        (tau_h + momentum * (gamma / H)).amax() <= 1e-9 * torque,
        "τ_h not along M q̇"
    );
    prop_assert!((-1e-12..=1.0 + 1e-12).contains(&gamma), "γ = {gamma}");
    if w > 1e-12 * kinetic {
        let v = qd + chol.solve(&(tau_mu + tau_h)) * H;
        let end = 0.5 * v.dot(&(m * v));
        prop_assert!(
            (end - kinetic).abs() <= 1e-8 * kinetic + 1e-6 * w,
            "T {kinetic} -> {end} (w {w}, γ {gamma})"
        );
        prop_assert!(gamma > 0.0);
    }
    Ok(s < 1.0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The compensation on random planar and Justin-like states, both tank
    /// policies; the classical law does not compensate.
    #[test]
    fn hold_compensation_keeps_the_predicted_kinetic_energy(seed in any::<u64>(), speed in 0..3usize) {
        let mut rng = Rng::new(seed);
        let qd_scale = [0.5, 3.0, 200.0][speed];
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

/// Where the period cannot follow the turn of the held decoupling
/// (`h ω_μ > ½`), it is limited, and the checks above hold there too. Near
/// an algorithmic singularity that happens at ordinary speeds (planar
/// campaign seed 19 at 1 kHz, `T` ≈ 10 J); on random planar states it takes
/// joint speeds up to 200 rad/s: 17 of these 128 draws are limited (none of
/// the Justin-like ones, whose random states are far from singular).
#[test]
fn the_decoupling_is_limited_where_the_period_cannot_follow() {
    let mut rng = Rng::new(17);
    let (mut limited, mut draws) = (0, 0);
    let model = planar_model();
    for _ in 0..64 {
        for kind in [Kind::LocalTanks, Kind::GlobalTank] {
            draws += 1;
            let mut c = planar(kind);
            let (q, qd) = planar_random(&mut rng, &model, &mut c, kind, 200.0);
            let mut e = c.clone();
            e.set_accounting(Accounting::Euler);
            let with = *c.step(&model, &q, &qd).expect("step");
            let without = *e.step(&model, &q, &qd).expect("step");
            let s = with.diagnostics.decoupling_scale;
            if check(&with, c.hold_damping, &without, c.dynamics(), &qd).expect("check") {
                limited += 1;
                assert!(s < 1.0 && s > 0.0, "s = {s}");
            } else {
                assert_eq!(s, 1.0);
            }
        }
    }
    std::println!("limited: {limited} / {draws}");
    assert!(limited > 0, "the limit is never exercised in {draws} draws");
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
