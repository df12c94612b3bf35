//! Where the time and the stack of one control step go (informational: the
//! figures are printed, not checked). Each piece is timed with SysTick (see
//! `main.rs`) and its stack use measured by painting, on a state of the
//! recorded sequences.

use core::hint::black_box;

use nalgebra::{ComplexField, SMatrix, SVector};
use phic::model::{Dynamics, FrameKinematics, RobotModel, LEFT_HAND, TCP};
use phic::task::{Damping, FramePose, FramePosition, Manipulability, Stack, Task, TaskEval};

use crate::{now, stack, ticks_since, INSTR_PER_TICK};

/// Instructions and stack bytes (beyond the caller's) of `f`.
fn measure(f: impl FnOnce()) -> (u32, usize) {
    stack::paint();
    let before = stack::high_water();
    let t = now();
    f();
    let instr = ticks_since(t) * INSTR_PER_TICK;
    (instr, stack::high_water().saturating_sub(before))
}

fn line(what: &str, (i, s): (u32, usize)) {
    say!("profile: {:<58} {:>8} instr {:>7} B stack", what, i, s);
}

/// libm's f32 functions as nalgebra (simba) calls them.
#[inline(never)]
pub fn libm() {
    let x = black_box(0.7f32);
    line(
        "100 x sin_cos (f32, libm via simba)",
        measure(|| {
            for k in 0..100 {
                black_box(black_box(x + k as f32 * 1e-3).sin_cos());
            }
        }),
    );
    line(
        "100 x sqrt (f32, libm via simba)",
        measure(|| {
            for k in 0..100 {
                black_box(ComplexField::sqrt(black_box(x + k as f32 * 1e-3)));
            }
        }),
    );
    line(
        "100 x multiply-add (f32, FPU; loop overhead included)",
        measure(|| {
            let mut a = black_box(x);
            for _ in 0..100 {
                a = black_box(a * 1.0001 + 1e-4);
            }
            black_box(a);
        }),
    );
}

#[inline(never)]
pub fn planar(q: &SVector<f32, 6>, qd: &SVector<f32, 6>) {
    let model = phic::model::planar_arm::<f32>().expect("model");
    let mut d = Dynamics::<f32, 6>::default();
    line(
        "planar: model.dynamics (M, C, g)",
        measure(|| {
            model.dynamics(q, qd, &mut d).expect("dynamics");
            black_box(&d);
        }),
    );
    let ev = d.mass.symmetric_eigenvalues();
    say!(
        "profile: planar: condition number of M at this state: {:.1}",
        ev.max() / ev.min()
    );
    let (mut j, mut jd) = (SMatrix::<f32, 6, 6>::zeros(), SMatrix::<f32, 6, 6>::zeros());
    line(
        "planar: frame_jacobian (TCP, J and Jdot)",
        measure(|| {
            model
                .frame_jacobian(TCP, q, qd, &mut j, &mut jd)
                .expect("jacobian");
            black_box((&j, &jd));
        }),
    );
    let mut e1 = TaskEval::<f32, 6, 2>::default();
    line(
        "planar: level 1 task (TCP x, y) evaluate",
        measure(|| {
            FramePosition::<2>::new(TCP, [0, 1])
                .expect("task")
                .evaluate(&model, q, qd, &mut e1)
                .expect("eval");
            black_box(&e1);
        }),
    );
    let mut e5 = TaskEval::<f32, 6, 1>::default();
    line(
        "planar: level 5 task (manipulability) evaluate",
        measure(|| {
            Manipulability::<2>::new(TCP, [0, 1])
                .expect("task")
                .evaluate(&model, q, qd, &mut e5)
                .expect("eval");
            black_box(&e5);
        }),
    );
    let mut c = phic::paper::planar_controller::<f32>(
        &phic::paper::PlanarParams::default(),
        phic::paper::Kind::LocalTanks,
        1e-3,
    )
    .expect("controller");
    c.reset(&model, q).expect("reset");
    line(
        "planar: controller.step (whole)",
        measure(|| {
            black_box(c.step(&model, q, qd).expect("step"));
        }),
    );
    line(
        "planar: controller.evaluate (continuous law, same work)",
        measure(|| {
            black_box(c.evaluate(&model, q, qd).expect("evaluate"));
        }),
    );
}

#[inline(never)]
pub fn justin(q: &SVector<f32, 17>, qd: &SVector<f32, 17>) {
    let model = phic::model::justin::<f32>().expect("model");
    let mut d = Dynamics::<f32, 17>::default();
    line(
        "justin: model.dynamics (M, C, g)",
        measure(|| {
            model.dynamics(q, qd, &mut d).expect("dynamics");
            black_box(&d);
        }),
    );
    let (mut j, mut jd) = (
        SMatrix::<f32, 6, 17>::zeros(),
        SMatrix::<f32, 6, 17>::zeros(),
    );
    line(
        "justin: frame_jacobian (one hand, J and Jdot)",
        measure(|| {
            model
                .frame_jacobian(LEFT_HAND, q, qd, &mut j, &mut jd)
                .expect("jacobian");
            black_box((&j, &jd));
        }),
    );
    let mut e1 = TaskEval::<f32, 17, 12>::default();
    line(
        "justin: level 1 task (both hand poses) evaluate",
        measure(|| {
            Stack::new(
                FramePose::new(LEFT_HAND),
                FramePose::new(phic::model::RIGHT_HAND),
            )
            .evaluate(&model, q, qd, &mut e1)
            .expect("eval");
            black_box(&e1);
        }),
    );
    line(
        "justin: Cholesky of M (17x17, nalgebra)",
        measure(|| {
            black_box(d.mass.cholesky());
        }),
    );
    line(
        "justin: symmetric eigen of M (17x17, nalgebra)",
        measure(|| {
            black_box(d.mass.symmetric_eigen());
        }),
    );
    let ev = d.mass.symmetric_eigenvalues();
    say!(
        "profile: justin: condition number of M at this state: {:.1}",
        ev.max() / ev.min()
    );
    let q0 = phic::paper::justin_q0::<f32>();
    let mut c = phic::paper::justin_controller::<f32>(
        &phic::paper::JustinParams::default(),
        phic::paper::Kind::LocalTanks,
        &model,
        &q0,
        1e-3,
    )
    .expect("controller");
    c.reset(&model, q).expect("reset");
    line(
        "justin: controller.step, modal damping (Sect. V-B)",
        measure(|| {
            black_box(c.step(&model, q, qd).expect("step"));
        }),
    );
    // The same law with constant damping on every level: the difference is
    // the per-cycle modal damping design (eigen decompositions).
    let l = c.levels_mut();
    l.0.set_damping(Damping::isotropic(20.0).expect("damping"));
    l.1.set_damping(Damping::isotropic(10.0).expect("damping"));
    l.2.set_damping(Damping::isotropic(5.0).expect("damping"));
    line(
        "justin: controller.step, constant damping instead",
        measure(|| {
            black_box(c.step(&model, q, qd).expect("step"));
        }),
    );
}

/// Sizes of the objects that make up the static RAM figure.
#[inline(never)]
pub fn sizes() {
    use core::mem::size_of;
    use phic::paper::*;
    say!(
        "profile: sizes [B]: planar model {}, controller {} (levels {}, hierarchy {}, dynamics {}, output {})",
        size_of::<PlanarModel<f32>>(),
        size_of::<PlanarController<f32>>(),
        size_of::<PlanarLevels<f32>>(),
        size_of::<phic::hierarchy::Hierarchy<f32, 6>>(),
        size_of::<Dynamics<f32, 6>>(),
        size_of::<phic::controller::Output<f32, 6>>()
    );
    say!(
        "profile: sizes [B]: Justin model {}, controller {} (levels {}, hierarchy {}, dynamics {}, output {})",
        size_of::<JustinModel<f32>>(),
        size_of::<JustinController<f32>>(),
        size_of::<JustinLevels<f32>>(),
        size_of::<phic::hierarchy::Hierarchy<f32, 17>>(),
        size_of::<Dynamics<f32, 17>>(),
        size_of::<phic::controller::Output<f32, 17>>()
    );
}
