//! The Franka Panda from its URDF: one cycle's model terms (`M`, `C`, `g`
//! and the hand's `J`, `J̇` in one pass) and one full local-tank controller
//! `step` of `phic::paper::panda_controller`, f64.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{SMatrix, SVector};
use phic::model::Dynamics;
use phic::paper::{panda_controller, Kind, PandaParams};
use phic_urdf::panda;
use std::hint::black_box;

fn bench(cr: &mut Criterion) {
    let Ok(model) = panda::load().and_then(|r| r.model::<f64>()) else {
        return;
    };
    let q = SVector::<f64, 7>::from(panda::Q_HOME);
    let qd = SVector::<f64, 7>::from_fn(|i, _| 0.05 * (i as f64 - 3.0));
    let mut d = Dynamics::<f64, 7>::default();
    let mut j = [SMatrix::<f64, 6, 7>::zeros()];
    let mut jd = [SMatrix::<f64, 6, 7>::zeros()];
    cr.bench_function("panda M C g + hand J Jdot (f64)", |b| {
        b.iter(|| {
            let r = model.dynamics_and_jacobians(
                black_box(&q),
                black_box(&qd),
                &mut d,
                &[panda::HAND],
                &mut j,
                &mut jd,
            );
            black_box(r.is_ok());
        })
    });
    let Ok(mut ctl) = panda_controller(
        &PandaParams::default(),
        Kind::LocalTanks,
        &model,
        panda::HAND,
        3,
        &q,
        1e-3,
    ) else {
        return;
    };
    assert!(ctl.step(&model, &q, &qd).is_ok());
    cr.bench_function("panda step 3 levels local tanks (f64)", |b| {
        b.iter(|| {
            let o = ctl.step(black_box(&model), black_box(&q), black_box(&qd));
            black_box(o.map(|o| o.torque).ok());
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
