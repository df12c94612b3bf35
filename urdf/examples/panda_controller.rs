//! The Franka Panda from its URDF under the local-tank controller of
//! `phic::paper::panda_controller`: a 0.1 m hand step, 2 s at 1 kHz, the
//! plant integrated by semi-implicit Euler on `forward_dynamics`.
//!
//! `cargo run --release -p phic-urdf --example panda_controller`

use nalgebra::SVector;
use phic::paper::{panda_controller, Kind, PandaParams};
use phic_urdf::panda;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The model: 7 joints, frames HAND (panda_hand) and ELBOW (panda_link4).
    let model = panda::load()?.model::<f64>()?;
    let q_home = SVector::<f64, 7>::from(panda::Q_HOME);
    let h = 1e-3; // control period [s]

    // Level 1 hand position, level 2 elbow joint (panda_joint4), level 3 posture.
    let params = PandaParams::default();
    let mut ctl = panda_controller(
        &params,
        Kind::LocalTanks,
        &model,
        panda::HAND,
        3,
        &q_home,
        h,
    )?;

    // Command the hand 0.1 m forward (x), keeping the rest of the references.
    let mut goal = phic::paper::hand_position(&model, panda::HAND, &q_home)?;
    goal[0] += 0.1;
    ctl.levels_mut().0.set_reference(goal)?;

    // The sampled loop: torque held over each period, semi-implicit Euler.
    let (mut q, mut qd) = (q_home, SVector::<f64, 7>::zeros());
    let (mut qdd, no_ext) = (SVector::<f64, 7>::zeros(), SVector::<f64, 7>::zeros());
    for _ in 0..2000 {
        let tau = ctl.step(&model, &q, &qd)?.torque;
        model.forward_dynamics(&q, &qd, &tau, &no_ext, &mut qdd)?;
        qd += qdd * h;
        q += qd * h;
    }

    let hand = phic::paper::hand_position(&model, panda::HAND, &q)?;
    println!("hand error after 2 s: {:.2} mm", (hand - goal).norm() * 1e3);
    let levels = ctl.levels();
    for (i, tank) in [(2, levels.1.tank()), (3, levels.2.tank())] {
        if let Some(t) = tank {
            println!("level {i} tank: {:.4} J", t.energy());
        }
    }
    Ok(())
}
