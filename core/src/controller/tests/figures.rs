//! The paper's planar energy figures in continuous time (RK4).

use super::*;

fn simulate_planar(kind: Kind, duration: f64, h: f64) -> Vec<(f64, f64, Vec<f64>)> {
    let model = crate::model::planar_arm::<f64>().expect("model");
    let mut ctl = paper::planar_controller::<f64>(&paper::PlanarParams::default(), kind, h)
        .expect("controller");
    let q0 = paper::planar_q0::<f64>();
    ctl.reset(&model, &q0).expect("reset");
    let ns = ctl.state_len();
    let mut s = vec![0.0; ns];
    ctl.state(&mut s).expect("state");
    let mut q = q0;
    let mut qd = SVector::<f64, 6>::zeros();
    let mut out = Vec::new();
    let zero = SVector::<f64, 6>::zeros();
    let deriv = |ctl: &mut paper::PlanarController<f64>,
                 q: &SVector<f64, 6>,
                 qd: &SVector<f64, 6>,
                 s: &[f64]| {
        ctl.set_state(s).expect("set state");
        let o = *ctl.evaluate(&model, q, qd).expect("evaluate");
        let tau = o.torque - o.gravity;
        let diag = o.diagnostics;
        let mut ds = vec![0.0; s.len()];
        ctl.rates(&mut ds).expect("rates");
        // Plant with gravity removed (exact compensation).
        let mut qdd = SVector::zeros();
        model
            .forward_dynamics(q, qd, &(tau + o.gravity), &zero, &mut qdd)
            .expect("fd");
        (qdd, ds, diag)
    };
    let steps = (duration / h).round() as usize;
    for k in 0..=steps {
        let (a1, s1, diag) = deriv(&mut ctl, &q, &qd, &s);
        out.push((
            k as f64 * h,
            diag.storage,
            diag.levels().iter().map(|l| l.storage).collect(),
        ));
        if k == steps {
            break;
        }
        let add = |s: &[f64], d: &[f64], f: f64| -> Vec<f64> {
            s.iter().zip(d).map(|(a, b)| a + f * b).collect()
        };
        let (q2, v2, st2) = (
            q + qd * (h / 2.0),
            qd + a1 * (h / 2.0),
            add(&s, &s1, h / 2.0),
        );
        let (a2, s2, _) = deriv(&mut ctl, &q2, &v2, &st2);
        let (q3, v3, st3) = (
            q + v2 * (h / 2.0),
            qd + a2 * (h / 2.0),
            add(&s, &s2, h / 2.0),
        );
        let (a3, s3, _) = deriv(&mut ctl, &q3, &v3, &st3);
        let (q4, v4, st4) = (q + v3 * h, qd + a3 * h, add(&s, &s3, h));
        let (a4, s4, _) = deriv(&mut ctl, &q4, &v4, &st4);
        q += (qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
        qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        for i in 0..s.len() {
            s[i] += (s1[i] + 2.0 * s2[i] + 2.0 * s3[i] + s4[i]) * (h / 6.0);
        }
        ctl.project_state(&mut s).expect("project");
    }
    out
}

fn max_rise(series: &[f64]) -> f64 {
    let mut min_so_far = f64::INFINITY;
    let mut rise: f64 = 0.0;
    for &v in series {
        min_so_far = min_so_far.min(v);
        rise = rise.max(v - min_so_far);
    }
    rise
}

/// docs/experiments.md §1 reference figures (continuous mode, RK4 at 1 kHz, first 4 s): the classical
/// controller raises the total storage by 0.055 J and the level storages by
/// 0.418, 0.270, 0.040, 0.007 J; with local tanks no level rises by more than
/// 1.3e-5 J; the global tank never lets the total rise.
#[test]
fn planar_energy_reference_figures() {
    let rises = |kind| {
        let run = simulate_planar(kind, 4.0, 1e-3);
        let total: Vec<f64> = run.iter().map(|r| r.1).collect();
        let levels: Vec<f64> = (0..5)
            .map(|i| max_rise(&run.iter().map(|r| r.2[i]).collect::<Vec<_>>()))
            .collect();
        (max_rise(&total), levels)
    };
    let (total, levels) = rises(Kind::Classical);
    assert!((total - 0.055).abs() < 1e-3, "classical total rise {total}");
    for (got, want) in levels[1..].iter().zip([0.418, 0.270, 0.040, 0.007]) {
        assert!(
            (got - want).abs() < 1e-3,
            "classical level rise {got} vs {want}"
        );
    }
    let (total, levels) = rises(Kind::LocalTanks);
    assert!(total < 1e-9, "local tanks: total rise {total}");
    assert!(
        levels.iter().all(|&r| r < 1.3e-5),
        "local tanks: level rises {levels:?}"
    );
    let (total, _) = rises(Kind::GlobalTank);
    assert!(total < 1e-9, "global tank: total rise {total}");
}
