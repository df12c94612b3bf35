//! `f32` against `f64`.

use super::*;

fn max_rel<const N: usize>(a: &SVector<f32, N>, b: &SVector<f64, N>) -> f64 {
    let scale = 1.0 + b.amax();
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (f64::from(*x) - y).abs())
        .fold(0.0, f64::max)
        / scale
}

/// Runs both controllers over `steps` samples of `traj`; with `sync` the f64
/// state is copied into the f32 controller before every step (one-step
/// agreement), else each runs from its own reset. Returns the largest torque
/// error relative to `1 + ‖τ‖∞`.
fn compare_f32<M64, M32, L64, L32, const N: usize>(
    (c64, m64): (&mut Controller<f64, M64, L64, N>, &M64),
    (c32, m32): (&mut Controller<f32, M32, L32, N>, &M32),
    traj: impl Fn(f64) -> (SVector<f64, N>, SVector<f64, N>),
    sync: bool,
) -> f64
where
    M64: RobotModel<f64, N>,
    M32: RobotModel<f32, N>,
    L64: crate::controller::ControlLevels<f64, M64, N>,
    L32: crate::controller::ControlLevels<f32, M32, N>,
{
    let (q0, _) = traj(0.0);
    c64.reset(m64, &q0).expect("reset");
    c32.reset(m32, &q0.cast()).expect("reset");
    let mut worst: f64 = 0.0;
    for k in 0..300 {
        let (q, qd) = traj(k as f64 * H);
        if sync {
            // Both from the same state; set_state on both, so that neither
            // books a measured period (docs/tanks.md §8) and the two laws
            // see the same tank energies.
            let s64 = snapshot(c64);
            c64.set_state(&s64).expect("sync");
            let s: Vec<f32> = s64.iter().map(|&v| v as f32).collect();
            c32.set_state(&s).expect("sync");
        }
        let a = c64.step(m64, &q, &qd).expect("f64").torque;
        let b = c32.step(m32, &q.cast(), &qd.cast()).expect("f32").torque;
        worst = worst.max(max_rel(&b, &a));
    }
    worst
}

/// The f32 controller agrees with the f64 one along a smooth motion (same
/// measurements): torque error relative to `1 + ‖τ‖∞` below 1e-4 (measured
/// about 1.5e-5 on both set-ups), per step from the same state and
/// free-running from their own resets, with the smooth clutch (δ > 0) and,
/// on the planar set-up, with the paper's switch (δ = 0). With the switch
/// the torque jumps with `E` at `E^min`; before the sampled plan slid on
/// `E^min` (docs/tanks.md §8 step 3) the discrete tank chattered there with
/// period 2 (β alternating between 0 and the scaled value), one rounding
/// step of `E` flipped β and the two differed by 6.6e-2 (now 1.7e-5).
#[test]
fn f32_step_agrees_with_f64() {
    const PLANAR_TOL: f64 = 1e-4;
    const JUSTIN_TOL: f64 = 1e-4;
    // The law per step and free-running with the Euler tank (tolerance 1×);
    // free-running with the measured booking the f32 tanks also carry the
    // rounding of the booked energy differences (ε·S per step, rectified
    // by max(0, leak) on this non-physical sample path), which moves the
    // smooth clutch (tolerance 10×; measured 2.5e-4 planar).
    const CASES: [(f64, bool, crate::controller::Accounting, f64); 5] = [
        (0.0, true, crate::controller::Accounting::Storage, 1.0),
        (0.0, false, crate::controller::Accounting::Storage, 10.0),
        (5e-4, true, crate::controller::Accounting::Storage, 1.0),
        (5e-4, false, crate::controller::Accounting::Euler, 1.0),
        (5e-4, false, crate::controller::Accounting::Storage, 10.0),
    ];
    let m64 = planar_model();
    let m32 = crate::model::planar_arm::<f32>().expect("model");
    let q0 = paper::planar_q0::<f64>();
    let traj = |t: f64| {
        let qd = SVector::<f64, 6>::from_fn(|i, _| 0.5 * (3.0 * t + i as f64).sin());
        let q = q0
            + SVector::from_fn(|i, _| 0.5 * (i as f64).cos() - 0.5 * (3.0 * t + i as f64).cos())
                / 3.0;
        (q, qd)
    };
    for (ramp, sync, acc, tol) in CASES {
        let p = paper::PlanarParams {
            clutch_ramp: ramp,
            ..paper::PlanarParams::default()
        };
        for kind in KINDS {
            let mut c64 = paper::planar_controller::<f64>(&p, kind, H).expect("f64");
            let mut c32 = paper::planar_controller::<f32>(&p, kind, 1e-3).expect("f32");
            c64.set_accounting(acc);
            c32.set_accounting(acc);
            let worst = compare_f32((&mut c64, &m64), (&mut c32, &m32), traj, sync);
            std::println!("planar {kind:?} δ={ramp} sync={sync} {acc:?}: f32 vs f64 {worst:.2e}");
            assert!(
                worst < tol * PLANAR_TOL,
                "planar {kind:?} δ={ramp}: {worst}"
            );
        }
    }
    let m64 = justin_model();
    let m32 = crate::model::justin::<f32>().expect("model");
    let q0 = paper::justin_q0::<f64>();
    let traj = |t: f64| {
        let qd = SVector::<f64, 17>::from_fn(|i, _| 0.3 * (2.0 * t + i as f64).sin());
        let q = q0
            + SVector::from_fn(|i, _| 0.5 * (i as f64).cos() - 0.5 * (2.0 * t + i as f64).cos())
                * 0.3;
        (q, qd)
    };
    for (_, sync, acc, tol) in CASES {
        let ramp = 0.2;
        let p = paper::JustinParams {
            clutch_ramp: ramp,
            ..paper::JustinParams::default()
        };
        for kind in KINDS {
            let mut c64 = paper::justin_controller::<f64>(&p, kind, &m64, &q0, H).expect("f64");
            let mut c32 =
                paper::justin_controller::<f32>(&p, kind, &m32, &q0.cast(), 1e-3).expect("f32");
            // A step command on level 2 so that every level is loaded.
            let r2 = SVector::<f64, 3>::new(q0[0] + 0.2, q0[1] - 0.1, q0[2] + 0.1);
            c64.levels_mut().1.set_reference(r2).expect("ref");
            c32.levels_mut().1.set_reference(r2.cast()).expect("ref");
            c64.set_accounting(acc);
            c32.set_accounting(acc);
            let worst = compare_f32((&mut c64, &m64), (&mut c32, &m32), traj, sync);
            std::println!("justin {kind:?} δ={ramp} sync={sync} {acc:?}: f32 vs f64 {worst:.2e}");
            assert!(
                worst < tol * JUSTIN_TOL,
                "justin {kind:?} δ={ramp}: {worst}"
            );
        }
    }
}
