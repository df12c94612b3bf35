//! Where the time and the stack of one control step go (informational: the
//! figures are printed, not checked). Each piece is timed with SysTick (see
//! `main.rs`) and its stack use measured by painting, on a state of the
//! recorded sequences.

use core::hint::black_box;

use nalgebra::{ComplexField, SMatrix, SVector};
use phic::model::{Dynamics, FrameKinematics, Pass, RobotModel, LEFT_HAND, TCP};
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
                .evaluate(&model, &Pass::new(q, qd), &mut e1)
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
                .evaluate(&model, &Pass::new(q, qd), &mut e5)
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
            .evaluate(&model, &Pass::new(q, qd), &mut e1)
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
    say!(
        "profile: sizes [B]: Panda model {}, controller {} (levels {}, hierarchy {}, dynamics {}, output {})",
        size_of::<phic::model::KinematicTree<f32, 7, 2>>(),
        size_of::<PandaController<f32, 2>>(),
        size_of::<PandaLevels<f32>>(),
        size_of::<phic::hierarchy::Hierarchy<f32, 7>>(),
        size_of::<Dynamics<f32, 7>>(),
        size_of::<phic::controller::Output<f32, 7>>()
    );
}

/// Dense kernels at the Justin sizes (temporary exploration).
#[inline(never)]
pub fn kernels(q: &SVector<f32, 17>) {
    use phic::model::RobotModel;
    let mut mm = SMatrix::<f32, 17, 17>::zeros();
    phic::model::justin::<f32>()
        .expect("m")
        .mass_matrix(q, &mut mm)
        .expect("m");
    let m = &mm;
    let a = SMatrix::<f32, 17, 12>::from_fn(|i, j| (i as f32 * 0.3 + j as f32 * 0.7).sin());
    let b = SMatrix::<f32, 12, 17>::from_fn(|i, j| (i as f32 * 0.5 - j as f32 * 0.2).cos());
    let (a, b) = (black_box(a), black_box(b));
    line(
        "kern: 17x12 * 12x17 (3468 FMA)",
        measure(|| {
            black_box(a * b);
        }),
    );
    line(
        "kern: 12x17 * 17x12 (2448 FMA)",
        measure(|| {
            black_box(b * a);
        }),
    );
    let chol = black_box(m).cholesky().expect("spd");
    line(
        "kern: chol.solve 17x17, 12 rhs (3468 FMA)",
        measure(|| {
            black_box(chol.solve(&a));
        }),
    );
    line(
        "kern: cholesky 17 (819 FMA)",
        measure(|| {
            black_box(black_box(m).cholesky());
        }),
    );
    let pc = phic::linalg::Cholesky::new(m).expect("spd");
    line(
        "kern: phic chol.solve 17x17, 12 rhs",
        measure(|| {
            black_box(pc.solve(&a));
        }),
    );
    let v1 = black_box(SVector::<f32, 17>::from_fn(|i, _| i as f32));
    line(
        "kern: phic chol.solve 1 rhs",
        measure(|| {
            black_box(pc.solve(&v1));
        }),
    );
    let mut a2 = a;
    line(
        "kern: phic chol.solve_lower_mut 12 rhs",
        measure(|| {
            pc.solve_lower_mut(&mut a2);
            black_box(&a2);
        }),
    );
    line(
        "kern: phic cholesky 17",
        measure(|| {
            black_box(phic::linalg::Cholesky::new(black_box(m)));
        }),
    );
    let s12 = black_box(b * a);
    line(
        "kern: phic eigen 17",
        measure(|| {
            black_box(phic::linalg::symmetric_eigen(black_box(m)));
        }),
    );
    line(
        "kern: phic eigen 12",
        measure(|| {
            black_box(phic::linalg::symmetric_eigen(&s12));
        }),
    );
    line(
        "kern: phic min_eigenvalue 12",
        measure(|| {
            black_box(phic::linalg::min_eigenvalue(&s12));
        }),
    );
    line(
        "kern: phic eigenvalues 12",
        measure(|| {
            black_box(phic::linalg::symmetric_eigenvalues(&s12));
        }),
    );
    let k = SMatrix::<f32, 17, 17>::from_diagonal_element(500.0);
    let dm = Damping::<f32, 17>::modal(0.7).expect("d");
    let mut out = SMatrix::<f32, 17, 17>::zeros();
    line(
        "kern: modal damping 17 (diag K)",
        measure(|| {
            dm.matrix(black_box(m), &k, &mut out).expect("x");
            black_box(&out);
        }),
    );
}

/// The hierarchy alone at the Justin sizes (temporary exploration).
#[inline(never)]
pub fn hierarchy(q: &SVector<f32, 17>, qd: &SVector<f32, 17>) {
    use phic::hierarchy::{Hierarchy, Level};
    use phic::task::{JointTask, Structure};
    let model = phic::model::justin::<f32>().expect("model");
    let mut d = Dynamics::<f32, 17>::default();
    model.dynamics(q, qd, &mut d).expect("dynamics");
    let mut l1 = Level::<f32, 17, 12>::new(Structure::Dense);
    Stack::new(
        FramePose::new(LEFT_HAND),
        FramePose::new(phic::model::RIGHT_HAND),
    )
    .evaluate(&model, &Pass::new(q, qd), &mut l1.task)
    .expect("eval");
    let t2 = JointTask::<f32, 17, 3>::select([0, 1, 2]).expect("t");
    let mut l2 =
        Level::<f32, 17, 3>::new(Task::<f32, phic::paper::JustinModel<f32>, 17, 3>::structure(&t2));
    Task::<f32, phic::paper::JustinModel<f32>, 17, 3>::evaluate(
        &t2,
        &model,
        &Pass::new(q, qd),
        &mut l2.task,
    )
    .expect("e");
    let t3 = JointTask::<f32, 17, 17>::identity();
    let mut l3 = Level::<f32, 17, 17>::new(
        Task::<f32, phic::paper::JustinModel<f32>, 17, 17>::structure(&t3),
    );
    Task::<f32, phic::paper::JustinModel<f32>, 17, 17>::evaluate(
        &t3,
        &model,
        &Pass::new(q, qd),
        &mut l3.task,
    )
    .expect("e");
    let _ = Structure::<1>::Dense;
    let mut h = Hierarchy::<f32, 17>::new();
    let mut levels = (l1, l2, l3);
    line(
        "justin: hierarchy decompose (12, 3, 17)",
        measure(|| {
            h.decompose(&mut levels, &d, qd).expect("decompose");
            black_box(&h);
        }),
    );
}

/// The Panda preset (hand position, elbow, posture; local tanks) at the
/// home posture: where its step goes.
#[inline(never)]
pub fn panda(q: &SVector<f32, 7>, qd: &SVector<f32, 7>) {
    let model = phic::model::KinematicTree::new(&crate::panda_model::PANDA).expect("panda model");
    let mut d = Dynamics::<f32, 7>::default();
    line(
        "panda: model.dynamics (M, C, g)",
        measure(|| {
            model.dynamics(q, qd, &mut d).expect("dynamics");
            black_box(&d);
        }),
    );
    let mut c = phic::paper::panda_controller(
        &phic::paper::PandaParams::default(),
        phic::paper::Kind::LocalTanks,
        &model,
        crate::panda_model::PANDA_PANDA_HAND,
        crate::PANDA_ELBOW,
        q,
        1e-3,
    )
    .expect("controller");
    c.reset(&model, q).expect("reset");
    line(
        "panda: controller.evaluate (continuous law)",
        measure(|| {
            black_box(c.evaluate(&model, q, qd).expect("evaluate"));
        }),
    );
    line(
        "panda: controller.step, modal damping",
        measure(|| {
            black_box(c.step(&model, q, qd).expect("step"));
        }),
    );
    let l = c.levels_mut();
    l.0.set_damping(Damping::isotropic(20.0).expect("damping"));
    l.1.set_damping(Damping::isotropic(10.0).expect("damping"));
    l.2.set_damping(Damping::isotropic(5.0).expect("damping"));
    line(
        "panda: controller.step, constant damping instead",
        measure(|| {
            black_box(c.step(&model, q, qd).expect("step"));
        }),
    );
}
