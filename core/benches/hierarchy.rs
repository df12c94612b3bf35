//! Decomposition of docs/hierarchy.md §2 plus `τ_μ` (§6) for the two shapes of the paper:
//! planar (n = 6: 2,1,1,1,1) and Justin-like (n = 17: 12,3,17), f64 and f32.
//! Joint-space levels use their selection structure as the controller does.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{SMatrix, SVector};
use phic::hierarchy::{Hierarchy, Level};
use phic::model::Dynamics;
use phic::task::Structure;
use phic::Real;
use std::hint::black_box;

/// Deterministic pseudo-random numbers in [−1, 1) (SplitMix64 of `k`).
fn pseudo<T: Real>(k: usize) -> T {
    let mut z = (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    nalgebra::convert((z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0)
}

fn dynamics<T: Real, const N: usize>() -> Dynamics<T, N> {
    let a = SMatrix::<T, N, N>::from_fn(|r, c| pseudo(10_000 + r * 17 + c));
    let c = SMatrix::<T, N, N>::from_fn(|r, c| pseudo(20_000 + r * 17 + c));
    Dynamics {
        mass: a * a.transpose() + SMatrix::identity(),
        coriolis: c - c.transpose(),
        gravity: SVector::zeros(),
        potential: T::zero(),
    }
}

fn dense<T: Real, const N: usize, const M: usize>(seed: usize) -> Level<T, N, M> {
    let mut l = Level::new(Structure::Dense);
    l.task.j = SMatrix::from_fn(|r, c| pseudo(seed * 1000 + r * 17 + c));
    l.task.jdot = SMatrix::from_fn(|r, c| pseudo(seed * 1000 + 500 + r * 17 + c));
    l
}

fn select<T: Real, const N: usize, const M: usize>(idx: [usize; M]) -> Level<T, N, M> {
    let mut l = Level::new(Structure::Selection(idx));
    for (r, &k) in idx.iter().enumerate() {
        l.task.j[(r, k)] = T::one();
    }
    l
}

fn bench_shapes<T: Real>(c: &mut Criterion, name: &str) {
    let d6 = dynamics::<T, 6>();
    let qd6 = SVector::<T, 6>::from_fn(|r, _| pseudo(r + 100));
    let mut planar = (
        dense::<T, 6, 2>(1),
        dense::<T, 6, 1>(2),
        select::<T, 6, 1>([1]),
        select::<T, 6, 1>([0]),
        dense::<T, 6, 1>(3),
    );
    let mut h6 = Hierarchy::<T, 6>::new();
    c.bench_function(&format!("hierarchy planar n=6 (2,1,1,1,1) {name}"), |b| {
        b.iter(|| {
            h6.decompose(black_box(&mut planar), black_box(&d6), black_box(&qd6))
                .ok();
            black_box(h6.tau_mu());
        })
    });

    let d17 = dynamics::<T, 17>();
    let qd17 = SVector::<T, 17>::from_fn(|r, _| pseudo(r + 200));
    let all: [usize; 17] = core::array::from_fn(|k| k);
    let mut justin = (
        dense::<T, 17, 12>(4),
        select::<T, 17, 3>([0, 1, 2]),
        select::<T, 17, 17>(all),
    );
    let mut h17 = Hierarchy::<T, 17>::new();
    assert!(h17.decompose(&mut justin, &d17, &qd17).is_ok());
    c.bench_function(&format!("hierarchy justin n=17 (12,3,17) {name}"), |b| {
        b.iter(|| {
            h17.decompose(black_box(&mut justin), black_box(&d17), black_box(&qd17))
                .ok();
            black_box(h17.tau_mu());
        })
    });
}

fn benches(c: &mut Criterion) {
    bench_shapes::<f64>(c, "f64");
    bench_shapes::<f32>(c, "f32");
}

criterion_group!(hierarchy, benches);
criterion_main!(hierarchy);
