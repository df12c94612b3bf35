//! Loop robustness: bad samples leave the controller untouched.

use super::*;

/// NaN/∞ measurements and a singular level 1 give typed errors, leave state
/// and output untouched, and the next good sample works again.
#[test]
fn bad_samples_leave_the_controller_untouched() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd0 = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    for kind in KINDS {
        let mut ctl = planar(kind);
        ctl.reset(&model, &q0).expect("reset");
        for _ in 0..5 {
            ctl.step(&model, &q0, &qd0).expect("step");
        }
        let (s0, o0) = (snapshot(&ctl), *ctl.output());
        let mut cases: Vec<(SVector<f64, 6>, SVector<f64, 6>, Error)> = Vec::new();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for j in [0, 3, 5] {
                let mut q = q0;
                q[j] = bad;
                cases.push((q, qd0, Error::NonFinite(Quantity::Position)));
                let mut qd = qd0;
                qd[j] = bad;
                cases.push((q0, qd, Error::NonFinite(Quantity::Velocity)));
            }
        }
        // Arm stretched straight up (perpendicular to the slider): all TCP
        // Jacobian columns are parallel to x, rank 1, level 1 singular.
        let straight = SVector::from([0.4, core::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]);
        cases.push((straight, qd0, Error::SingularLevel { level: 1 }));
        // Bent at joint 3 but links 3–6 aligned: the TCP, Σq and q_2 levels
        // leave no way to move the slider, so level 4 (q_1) is singular.
        let mut aligned = straight;
        aligned[2] = 0.3;
        cases.push((aligned, qd0, Error::SingularLevel { level: 4 }));
        for (q, qd, want) in cases {
            assert_eq!(ctl.step(&model, &q, &qd).map(|_| ()), Err(want));
            assert_eq!(snapshot(&ctl), s0, "{kind:?}: state changed by {want:?}");
            assert_eq!(*ctl.output(), o0, "{kind:?}: output changed by {want:?}");
            assert_eq!(ctl.evaluate(&model, &q, &qd).map(|_| ()), Err(want));
            assert_eq!(snapshot(&ctl), s0);
        }
        // Near (not at) those poses the levels are merely ill-conditioned.
        let mut near = aligned;
        near[4] = 0.2;
        assert!(ctl.step(&model, &near, &qd0).is_ok());
        if kind != Kind::Classical {
            assert_ne!(snapshot(&ctl), s0);
        }
        // And a good sample resumes.
        let o = *ctl.step(&model, &q0, &qd0).expect("resume");
        assert!(o.torque.iter().all(|t| t.is_finite()));
    }
    // Justin-like: non-finite input.
    let model = justin_model();
    let mut ctl = justin(Kind::LocalTanks, &model);
    let q0 = paper::justin_q0::<f64>();
    ctl.reset(&model, &q0).expect("reset");
    let qd = SVector::<f64, 17>::from_element(0.1);
    ctl.step(&model, &q0, &qd).expect("step");
    let (s0, o0) = (snapshot(&ctl), *ctl.output());
    let mut q = q0;
    q[10] = f64::NAN;
    assert_eq!(
        ctl.step(&model, &q, &qd).map(|_| ()),
        Err(Error::NonFinite(Quantity::Position))
    );
    assert_eq!((snapshot(&ctl), *ctl.output()), (s0, o0));
    ctl.step(&model, &q0, &qd).expect("resume");
}

/// An energy of the balance that overflows while the torque stays finite is
/// an error, not an `Ok` with an infinite storage (found by the controller
/// fuzz target, in f32: a huge `x̂` from `set_state` made a level's `V_i`
/// infinite; the input is in fuzz/corpus/controller). Classical: a joint at
/// 1e160 rad gives `V = ½ k (x − x^d)²` = ∞ with `F = −k (x − x^d)` finite.
/// Tank levels hold their spring at `x̂`: with `x̂₂` = 1e160 from `set_state`,
/// `step` already refuses the tank's overflowing planned powers as a
/// non-finite controller state, while `evaluate` (no period to plan) met the
/// infinite storage. Each error leaves state and output untouched, and a good
/// state resumes.
#[test]
fn an_overflowing_energy_is_an_error_and_leaves_the_controller_untouched() {
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd0 = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    for kind in KINDS {
        let mut ctl = planar(kind);
        ctl.reset(&model, &q0).expect("reset");
        ctl.step(&model, &q0, &qd0).expect("step");
        let good = snapshot(&ctl);
        let mut q = q0;
        if kind == Kind::Classical {
            q[1] = 1e160;
        } else {
            let mut s = good.clone();
            s[0] = 1e160; // x̂ of level 2 (Σq)
            ctl.set_state(&s).expect("finite state");
        }
        let (s0, o0) = (snapshot(&ctl), *ctl.output());
        let want = Err(Error::NonFinite(if kind == Kind::Classical {
            Quantity::Energy
        } else {
            Quantity::ControllerState
        }));
        assert_eq!(ctl.step(&model, &q, &qd0).map(|_| ()), want, "{kind:?}");
        assert_eq!(snapshot(&ctl), s0, "{kind:?}: state changed");
        assert_eq!(*ctl.output(), o0, "{kind:?}: output changed");
        // The continuous-time law plans no period: its storage overflows.
        let energy = Err(Error::NonFinite(Quantity::Energy));
        assert_eq!(ctl.evaluate(&model, &q, &qd0).map(|_| ()), energy);
        assert_eq!(snapshot(&ctl), s0, "{kind:?}: state changed");
        ctl.set_state(&good).expect("state");
        let o = *ctl.step(&model, &q0, &qd0).expect("resume");
        assert!(o.diagnostics.storage.is_finite());
    }
}

#[test]
fn fallback_torque_is_gravity_plus_joint_damping() {
    let g = SVector::<f64, 3>::new(1.0, -2.0, 3.0);
    let qd = SVector::<f64, 3>::new(0.5, 1.0, -4.0);
    let tau = fallback_torque(&g, &qd, 2.0);
    assert_eq!(tau, SVector::<f64, 3>::new(0.0, -4.0, 11.0));
    // It never generates energy: q̇ᵀ (τ − g) = −d ‖q̇‖² ≤ 0.
    assert!((qd.dot(&(tau - g)) + 2.0 * qd.norm_squared()).abs() < 1e-12);
    assert_eq!(fallback_torque(&g, &qd, 0.0), g);
}

/// Found by the fuzz target (`fuzz/corpus/controller/global-spring-rounding`):
/// under the global tank with torque limits that scale every level to 0,
/// a joint sample 1.5e22 rad away moves `x̂_2` so far in one commit that
/// `V_2` reaches 1.2e41 J. The empty global tank's springs then give that
/// up, and what is left (6.6e24 J: the rounding of 1.2e41) was formed as
/// `owed − given`, which rounded to 0: `Σ_{i≥2} (T_i + V_i) + E_g` rose
/// from 3.1 J to 6.6e24 J with nothing reported. What is left must be
/// formed from the potentials after the payment and reported.
#[test]
fn what_the_global_springs_leave_unpaid_is_reported_at_any_scale() {
    let model = planar_model();
    let mut ctl = planar(Kind::GlobalTank);
    ctl.reset(&model, &paper::planar_q0()).expect("reset");
    ctl.set_accounting(crate::controller::Accounting::Storage);
    let max = SVector::<f64, 6>::from([4.14452303e-316, 0.0, 0.0, 1.61895e-319, 0.0, 0.0]);
    let limits = crate::controller::TorqueLimits::new(max, None).expect("limits");
    ctl.set_torque_limits(Some(limits));
    let q = SVector::<f64, 6>::from([
        0.25,
        -1.538e22,
        37.0 / 32.0,
        -87.0 / 32.0,
        -87.0 / 32.0,
        0.0,
    ]);
    let qd = SVector::<f64, 6>::zeros();
    let storage = |d: &crate::controller::Diagnostics<f64>| -> f64 {
        let levels: f64 = d
            .levels()
            .iter()
            .skip(1)
            .map(|l| l.kinetic + l.potential)
            .sum();
        levels + d.global.map_or(0.0, |g| g.energy)
    };
    ctl.step(&model, &q, &qd).expect("step");
    let mut prev = ctl.output().diagnostics;
    for _ in 0..4 {
        ctl.step(&model, &q, &qd).expect("step");
        let now = ctl.output().diagnostics;
        let unpaid = now.global.map_or(0.0, |g| g.unpaid);
        let (a, b) = (storage(&prev), storage(&now));
        assert!(
            b <= a + unpaid + 1e-9 * (1.0 + a.abs() + b.abs()),
            "global: {a} -> {b} J, unpaid {unpaid} J"
        );
        prev = now;
    }
}
