//! Torque limits in priority order.

use super::*;

/// Torque limits in `step`: the returned torque is inside the limits, the
/// levels are scaled in priority order (once one is scaled, every lower one
/// gets 0), the booking uses the applied `s_i τ_i^p`, and bad limits are
/// refused with the field named.
#[test]
fn torque_limits_scale_levels_in_priority_order() {
    use crate::controller::TorqueLimits;
    let bad = |f| {
        Err::<TorqueLimits<f64, 6>, _>(Error::InvalidParameter {
            site: Site::Controller,
            field: f,
        })
    };
    let ones = SVector::<f64, 6>::from_element(1.0);
    let mut neg = ones;
    neg[2] = -1.0;
    assert_eq!(TorqueLimits::new(neg, None), bad(Field::TorqueLimit));
    let mut nan = ones;
    nan[0] = f64::NAN;
    assert_eq!(TorqueLimits::new(ones, Some(nan)), bad(Field::SlewLimit));

    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::from_fn(|i, _| 0.3 * (i as f64 - 2.5));
    let mut free = planar(Kind::LocalTanks);
    free.reset(&model, &q0).expect("reset");
    let o = *free.step(&model, &q0, &qd).expect("step");
    let control = o.torque - o.gravity;
    // Limits on τ − g at 30 % of this cycle's control torque (and at least
    // 1e-3 so that every joint can move).
    let max = control.map(|t| (0.3 * t.abs()).max(1e-3));
    let lim = TorqueLimits::new(max, Some(SVector::from_element(50.0)))
        .expect("limits")
        .with_gravity_excluded(true);
    let mut ctl = planar(Kind::LocalTanks);
    ctl.set_torque_limits(Some(lim));
    ctl.reset(&model, &q0).expect("reset");
    let mut q = q0;
    let mut prev: Option<SVector<f64, 6>> = None;
    for k in 0..50 {
        let o = *ctl.step(&model, &q, &qd).expect("step");
        let c = o.torque - o.gravity;
        for j in 0..6 {
            assert!(
                c[j].abs() <= max[j] * (1.0 + 1e-12),
                "cycle {k} joint {j}: {}",
                c[j]
            );
            if let Some(p) = prev {
                assert!(
                    (c[j] - p[j]).abs() <= 50.0 * H * (1.0 + 1e-9) + 1e-12,
                    "slew"
                );
            }
        }
        let s: Vec<f64> = o
            .diagnostics
            .levels()
            .iter()
            .map(|l| l.torque_scale)
            .collect();
        assert!(s.iter().all(|x| (0.0..=1.0).contains(x)));
        if let Some(i) = s.iter().position(|&x| x < 1.0) {
            assert!(s[i + 1..].iter().all(|&x| x == 0.0), "cycle {k}: {s:?}");
        }
        if k == 0 {
            assert!(
                s[0] < 1.0 || s.iter().any(|&x| x < 1.0),
                "limits not reached: {s:?}"
            );
        }
        // Next sample: delivered W_i = s_i τ_i^pᵀ Δq.
        let tau2 = *ctl.levels().1.projected_torque() * s[1];
        let q1 = q + qd * H;
        let o1 = *ctl.step(&model, &q1, &qd).expect("step");
        let w = o1.diagnostics.levels[1].delivered;
        assert!((w - tau2.dot(&(qd * H))).abs() <= 1e-12 * (1.0 + w.abs()));
        let c1 = o1.torque - o1.gravity;
        for j in 0..6 {
            assert!(
                (c1[j] - c[j]).abs() <= 50.0 * H * (1.0 + 1e-9) + 1e-12,
                "slew"
            );
            assert!(c1[j].abs() <= max[j] * (1.0 + 1e-12));
        }
        prev = Some(c1);
        q = q1 + qd * H;
    }
    // evaluate is the unlimited law (same controller state).
    free.set_state(&snapshot(&ctl)).expect("state");
    let e = *ctl.evaluate(&model, &q0, &qd).expect("evaluate");
    let f = *free.evaluate(&model, &q0, &qd).expect("evaluate");
    assert_eq!(e.torque, f.torque);
}

/// `Diagnostics::clamped_joints` counts the joints where the base
/// (`g + τ_μ + …`) alone is outside the limits: limits below the gravity
/// load clamp exactly the joints whose `|g_j|` exceeds them, limits on
/// `τ − g` or ample limits clamp none, and a step without limits reports 0.
#[test]
fn clamped_joints_count_where_the_base_alone_is_outside() {
    use crate::controller::TorqueLimits;
    let model = planar_model();
    let q0 = paper::planar_q0::<f64>();
    let qd = SVector::<f64, 6>::zeros();
    let mut free = planar(Kind::LocalTanks);
    free.reset(&model, &q0).expect("reset");
    let o = *free.step(&model, &q0, &qd).expect("step");
    assert_eq!(o.diagnostics.clamped_joints, 0);
    // From rest τ_μ = 0 (no velocity), so the base is g: limits at half of
    // the largest |g_j| clamp the joints above that.
    let g = o.gravity;
    let half = 0.5 * g.amax();
    let expected = g.iter().filter(|x| x.abs() > half).count();
    assert!(expected > 0 && expected < 6, "{g}");
    let run = |max: f64, excluded: bool| {
        let lim = TorqueLimits::new(SVector::from_element(max), None)
            .expect("limits")
            .with_gravity_excluded(excluded);
        let mut ctl = planar(Kind::LocalTanks);
        ctl.set_torque_limits(Some(lim));
        ctl.reset(&model, &q0).expect("reset");
        ctl.step(&model, &q0, &qd)
            .expect("step")
            .diagnostics
            .clamped_joints
    };
    assert_eq!(run(half, false), expected);
    assert_eq!(run(half, true), 0);
    assert_eq!(run(2.0 * g.amax(), false), 0);
}
