//! Benchmarks of the rigid-body dynamics: `M`, `C`, `g` and the hand Jacobians
//! with `J̇` for the Justin-like model (f64 and f32), and the planar arm.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{SMatrix, SVector};
use phic::model::{
    justin, planar_arm, Dynamics, FrameKinematics, RobotModel, JUSTIN_Q0, LEFT_HAND, RIGHT_HAND,
    TCP,
};
use phic::Real;

fn justin_cycle<T: Real>(c: &mut Criterion, label: &str) {
    let Ok(m) = justin::<T>() else { return };
    let q = SVector::<T, 17>::from_fn(|i, _| nalgebra::convert(JUSTIN_Q0[i]));
    let qd = SVector::<T, 17>::from_fn(|i, _| nalgebra::convert(0.1 * (i as f64) - 0.8));
    let mut d = Dynamics::default();
    let (mut jl, mut jdl) = (SMatrix::<T, 6, 17>::zeros(), SMatrix::<T, 6, 17>::zeros());
    let (mut jr, mut jdr) = (SMatrix::<T, 6, 17>::zeros(), SMatrix::<T, 6, 17>::zeros());
    c.bench_function(&format!("justin_{label}/dynamics (M, C, g)"), |b| {
        b.iter(|| m.dynamics(black_box(&q), black_box(&qd), &mut d))
    });
    c.bench_function(&format!("justin_{label}/hand jacobians + Jdot"), |b| {
        b.iter(|| {
            let a = m.frame_jacobian(LEFT_HAND, black_box(&q), black_box(&qd), &mut jl, &mut jdl);
            let r = m.frame_jacobian(RIGHT_HAND, black_box(&q), black_box(&qd), &mut jr, &mut jdr);
            (a, r)
        })
    });
    c.bench_function(
        &format!("justin_{label}/M + C + g + both hands (J, Jdot)"),
        |b| {
            b.iter(|| {
                let x = m.dynamics(black_box(&q), black_box(&qd), &mut d);
                let a = m.frame_jacobian(LEFT_HAND, &q, &qd, &mut jl, &mut jdl);
                let r = m.frame_jacobian(RIGHT_HAND, &q, &qd, &mut jr, &mut jdr);
                (x, a, r)
            })
        },
    );
    let mut js = [SMatrix::<T, 6, 17>::zeros(); 2];
    let mut jds = [SMatrix::<T, 6, 17>::zeros(); 2];
    c.bench_function(
        &format!("justin_{label}/dynamics_and_jacobians (shared pass)"),
        |b| {
            b.iter(|| {
                m.dynamics_and_jacobians(
                    black_box(&q),
                    black_box(&qd),
                    &mut d,
                    &[LEFT_HAND, RIGHT_HAND],
                    &mut js,
                    &mut jds,
                )
            })
        },
    );
    let mut mm = SMatrix::<T, 17, 17>::zeros();
    c.bench_function(&format!("justin_{label}/mass matrix"), |b| {
        b.iter(|| m.mass_matrix(black_box(&q), &mut mm))
    });
    c.bench_function(&format!("justin_{label}/coriolis matrix"), |b| {
        b.iter(|| m.coriolis_matrix(black_box(&q), black_box(&qd), &mut mm))
    });
    let mut g = SVector::<T, 17>::zeros();
    c.bench_function(&format!("justin_{label}/gravity"), |b| {
        b.iter(|| m.gravity(black_box(&q), &mut g))
    });
}

fn planar<T: Real>(c: &mut Criterion, label: &str) {
    let Ok(m) = planar_arm::<T>() else { return };
    let q = SVector::<T, 6>::from_fn(|i, _| nalgebra::convert(phic::model::planar::Q0[i]));
    let qd = SVector::<T, 6>::from_fn(|i, _| nalgebra::convert(0.2 * (i as f64) - 0.5));
    let mut d = Dynamics::default();
    let (mut j, mut jd) = (SMatrix::<T, 6, 6>::zeros(), SMatrix::<T, 6, 6>::zeros());
    c.bench_function(&format!("planar_{label}/M + C + g + TCP (J, Jdot)"), |b| {
        b.iter(|| {
            let x = m.dynamics(black_box(&q), black_box(&qd), &mut d);
            let t = m.frame_jacobian(TCP, &q, &qd, &mut j, &mut jd);
            (x, t)
        })
    });
}

fn benches(c: &mut Criterion) {
    justin_cycle::<f64>(c, "f64");
    justin_cycle::<f32>(c, "f32");
    planar::<f64>(c, "f64");
    planar::<f32>(c, "f32");
}

criterion_group!(model, benches);
criterion_main!(model);
