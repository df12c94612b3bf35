//! A fixed number of f64 controller steps, for counting cycles and
//! instructions with `perf stat` (robust on a shared machine, where wall
//! times are noisy): `steploop <planar|justin> <classical|local|global> <steps> [observed]`
//! (`observed`: with a momentum observer set, `Controller::set_observer`,
//! the firmware without torque sensing).
//!
//! ```text
//! cargo bench -p phic --bench steploop --no-run
//! perf stat -e cycles:u,instructions:u target/release/deps/steploop-* justin local 100000
//! ```
//! (cycles per step = cycles / steps, minus the set-up, measured with 0 steps).
#![allow(missing_docs)]

use nalgebra::SVector;
use phic::model::{justin, planar_arm};
use phic::observer::MomentumObserver;
use phic::paper::{self, Kind};
use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(shape), Some(kind), Some(steps)) = (args.get(1), args.get(2), args.get(3)) else {
        // `cargo bench` runs every bench target without these arguments.
        return;
    };
    let kind = match kind.as_str() {
        "classical" => Kind::Classical,
        "global" => Kind::GlobalTank,
        _ => Kind::LocalTanks,
    };
    let steps: usize = steps.parse().unwrap_or(0);
    let observed = args.get(4).is_some_and(|a| a == "observed");
    if shape == "planar" {
        let model = planar_arm::<f64>().expect("arm");
        let q = paper::planar_q0::<f64>();
        let qd = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 + 1.0));
        let mut ctl = paper::planar_controller::<f64>(&paper::PlanarParams::default(), kind, 1e-3)
            .expect("controller");
        ctl.reset(&model, &q).expect("reset");
        if observed {
            let o = MomentumObserver::new(100.0, 0.01, 1e-3).expect("observer");
            ctl.set_observer(Some(o)).expect("observer");
        }
        for _ in 0..steps {
            let o = ctl.step(black_box(&model), black_box(&q), black_box(&qd));
            black_box(o.map(|o| o.torque).ok());
        }
    } else {
        let model = justin::<f64>().expect("justin");
        let q = paper::justin_q0::<f64>();
        let qd = SVector::<f64, 17>::from_fn(|i, _| 0.05 * ((i % 5) as f64 - 2.0));
        let mut ctl = paper::justin_controller::<f64>(
            &paper::JustinParams::default(),
            kind,
            &model,
            &q,
            1e-3,
        )
        .expect("controller");
        ctl.reset(&model, &q).expect("reset");
        if observed {
            let o = MomentumObserver::new(100.0, 0.01, 1e-3).expect("observer");
            ctl.set_observer(Some(o)).expect("observer");
        }
        for _ in 0..steps {
            let o = ctl.step(black_box(&model), black_box(&q), black_box(&qd));
            black_box(o.map(|o| o.torque).ok());
        }
    }
}
