//! One full controller `step` (model terms `M`, `C`, `g`, task Jacobians,
//! hierarchy with `τ_μ`, damping design, tanks, diagnostics, state commit)
//! for the paper's two set-ups: planar 5 levels (n = 6) and Justin-like
//! 3 levels (n = 17), every policy, f64 and f32.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::SVector;
use phic::model::{justin, planar_arm};
use phic::paper::{self, Kind};
use phic::Real;
use std::hint::black_box;

const KINDS: [(Kind, &str); 3] = [
    (Kind::Classical, "classical"),
    (Kind::LocalTanks, "local tanks"),
    (Kind::GlobalTank, "global tank"),
];

fn c<T: Real>(v: f64) -> T {
    nalgebra::convert(v)
}

fn bench_scalar<T: Real>(cr: &mut Criterion, name: &str) {
    let Ok(model) = planar_arm::<T>() else {
        return;
    };
    let q = paper::planar_q0::<T>();
    let qd = SVector::<T, 6>::from_fn(|i, _| c(0.1 * (i as f64 + 1.0)));
    for (kind, label) in KINDS {
        let Ok(mut ctl) =
            paper::planar_controller::<T>(&paper::PlanarParams::default(), kind, c(1e-3))
        else {
            return;
        };
        assert!(ctl.reset(&model, &q).is_ok());
        assert!(ctl.step(&model, &q, &qd).is_ok());
        cr.bench_function(&format!("step planar 5 levels {label} {name}"), |b| {
            b.iter(|| {
                let o = ctl.step(black_box(&model), black_box(&q), black_box(&qd));
                black_box(o.map(|o| o.torque).ok());
            })
        });
    }

    let Ok(model) = justin::<T>() else {
        return;
    };
    let q = paper::justin_q0::<T>();
    let qd = SVector::<T, 17>::from_fn(|i, _| c(0.05 * ((i % 5) as f64 - 2.0)));
    for (kind, label) in KINDS {
        let Ok(mut ctl) = paper::justin_controller::<T>(
            &paper::JustinParams::default(),
            kind,
            &model,
            &q,
            c(1e-3),
        ) else {
            return;
        };
        assert!(ctl.reset(&model, &q).is_ok());
        assert!(ctl.step(&model, &q, &qd).is_ok());
        cr.bench_function(&format!("step justin 3 levels {label} {name}"), |b| {
            b.iter(|| {
                let o = ctl.step(black_box(&model), black_box(&q), black_box(&qd));
                black_box(o.map(|o| o.torque).ok());
            })
        });
    }
}

fn benches(c: &mut Criterion) {
    bench_scalar::<f64>(c, "f64");
    bench_scalar::<f32>(c, "f32");
}

criterion_group!(controller, benches);
criterion_main!(controller);
