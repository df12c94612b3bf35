#![allow(missing_docs)]
//! Cost of the modal damping design `Damping::matrix` (runs every control cycle).

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::SMatrix;
use phic::task::Damping;
use std::hint::black_box;

/// A deterministic dense SPD matrix `A Aᵀ + s I`.
fn spd<const M: usize>(seed: u64, s: f64) -> SMatrix<f64, M, M> {
    let mut x = seed;
    let a = SMatrix::<f64, M, M>::from_fn(|_, _| {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    });
    a * a.transpose() + SMatrix::identity() * s
}

fn bench_size<const M: usize>(c: &mut Criterion) {
    let lam = spd::<M>(1, 0.1);
    let k = spd::<M>(2, 0.5) * 100.0;
    let design = Damping::<f64, M>::modal(0.7).unwrap_or(Damping::Modal { zeta: 0.7 });
    let mut out = SMatrix::<f64, M, M>::zeros();
    c.bench_function(&format!("modal_damping_dense_{M}x{M}_f64"), |b| {
        b.iter(|| design.matrix(black_box(&lam), black_box(&k), &mut out))
    });
    let kd = SMatrix::<f64, M, M>::identity() * 50.0;
    c.bench_function(&format!("modal_damping_diagK_{M}x{M}_f64"), |b| {
        b.iter(|| design.matrix(black_box(&lam), black_box(&kd), &mut out))
    });
    let lam32: SMatrix<f32, M, M> = lam.cast();
    let k32: SMatrix<f32, M, M> = k.cast();
    let d32 = Damping::<f32, M>::Modal { zeta: 0.7 };
    let mut o32 = SMatrix::<f32, M, M>::zeros();
    c.bench_function(&format!("modal_damping_dense_{M}x{M}_f32"), |b| {
        b.iter(|| d32.matrix(black_box(&lam32), black_box(&k32), &mut o32))
    });
}

fn benches(c: &mut Criterion) {
    bench_size::<3>(c);
    bench_size::<12>(c);
    bench_size::<17>(c);
}

criterion_group!(damping, benches);
criterion_main!(damping);
