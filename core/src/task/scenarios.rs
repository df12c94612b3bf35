//! The paper's level definitions (Table I, Sect. V-B) written with this module's
//! types, evaluated on the synthetic test models: shows they are expressible and
//! fit together (task dimension = spring dimension = damping dimension).

use nalgebra::{Cholesky, Isometry3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

use super::test_model::{planar_arm, Chain, Frame, Kind};
use super::*;
use crate::model::FrameId;

fn q0() -> SVector<f64, 6> {
    SVector::from([0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355])
}

/// Evaluates one level: returns `(x, V, ‖x − x_d‖)` and checks `V(x_d) = 0`.
fn level<Tk, S, Mdl, const N: usize, const M: usize>(
    task: &Tk,
    spring: &S,
    model: &Mdl,
    q: &SVector<f64, N>,
    xd: &SVector<f64, M>,
) -> (SVector<f64, M>, f64, f64)
where
    Tk: Task<f64, Mdl, N, M>,
    S: Spring<f64, M>,
{
    let mut e = TaskEval::default();
    task.evaluate(model, &Pass::new(q, &SVector::zeros()), &mut e)
        .unwrap();
    let (v, _) = spring.potential(&e.x, xd);
    assert_eq!(spring.potential(xd, xd).0, 0.0);
    (e.x, v, spring.error(&e.x, xd))
}

#[test]
fn table_one_levels() {
    let m = planar_arm();
    let q = q0();
    let tcp = FrameId(0);
    // Level 1: TCP x, y; K = 20 N/m, D = 8 N·s/m; goal (1.60, 1.80) m.
    let t1 = FramePosition::<2>::new(tcp, [0, 1]).unwrap();
    let s1 = LinearSpring::<f64, 2>::isotropic(20.0).unwrap();
    let _d1 = Damping::<f64, 2>::isotropic(8.0).unwrap();
    let (x1, v1, e1) = level(&t1, &s1, &m, &q, &SVector::from([1.60, 1.80]));
    let want = 0.5 * 20.0 * ((x1[0] - 1.6).powi(2) + (x1[1] - 1.8).powi(2));
    assert!((v1 - want).abs() < 1e-12 && e1 > 0.2);
    // Level 2: Σ_{i=2..6} q_i; 10 N·m/rad, 0.7 N·m·s/rad; goal 1.20 rad.
    let t2 =
        JointTask::<f64, 6, 1>::linear(SMatrix::from_row_slice(&[0., 1., 1., 1., 1., 1.])).unwrap();
    let s2 = LinearSpring::<f64, 1>::isotropic(10.0).unwrap();
    let _d2 = Damping::<f64, 1>::isotropic(0.7).unwrap();
    let (x2, v2, _) = level(&t2, &s2, &m, &q, &SVector::from([1.20]));
    assert!((x2[0] - 0.65).abs() < 1e-12 && (v2 - 5.0 * 0.55f64.powi(2)).abs() < 1e-12);
    // Level 3: q_2; 40, 0.8; goal −0.55 rad.
    let t3 = JointTask::<f64, 6, 1>::select([1]).unwrap();
    let s3 = LinearSpring::<f64, 1>::isotropic(40.0).unwrap();
    let _d3 = Damping::<f64, 1>::isotropic(0.8).unwrap();
    let (_, v3, _) = level(&t3, &s3, &m, &q, &SVector::from([-0.55]));
    assert!((v3 - 20.0 * 0.15f64.powi(2)).abs() < 1e-12);
    // Level 4: q_1; 50 N/m, 3.0 N·s/m; goal 0.50 m.
    let t4 = JointTask::<f64, 6, 1>::select([0]).unwrap();
    let s4 = LinearSpring::<f64, 1>::isotropic(50.0).unwrap();
    let _d4 = Damping::<f64, 1>::isotropic(3.0).unwrap();
    let (_, v4, _) = level(&t4, &s4, &m, &q, &SVector::from([0.50]));
    assert!((v4 - 25.0 * 0.1f64.powi(2)).abs() < 1e-12);
    // Level 5: m_kin > 0.2; unilateral K = 100; D = 2.0. Last level: no J̇ needed.
    let t5 = Manipulability::<2>::new(tcp, [0, 1]).unwrap();
    let s5 = UnilateralSpring::<f64>::new(100.0).unwrap();
    let _d5 = Damping::<f64, 1>::isotropic(2.0).unwrap();
    let (x5, v5, e5) = level(&t5, &s5, &m, &q, &SVector::from([0.2]));
    assert!((x5[0] - 1.89).abs() < 5e-3 && v5 == 0.0 && e5 == 0.0);
}

/// A 17-joint stand-in for the Justin-like model (a serial chain: frame 0, the
/// "left hand", after joint 10; frame 1, the "right hand", after joint 17).
/// Only the types and dimensions matter here.
fn chain17() -> Chain<17, 2> {
    let axes = [Vector3::z(), Vector3::y(), Vector3::x()];
    let off = |i: usize| {
        Isometry3::from_parts(
            Translation3::new(0.05 * (i % 3) as f64, 0.1, 0.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.1 * i as f64, -0.2, 0.05)),
        )
    };
    Chain {
        kind: [Kind::Revolute; 17],
        axis: core::array::from_fn(|i| axes[i % 3]),
        offset: core::array::from_fn(off),
        frames: [
            Frame {
                after: 10,
                placement: off(1),
            },
            Frame {
                after: 17,
                placement: off(2),
            },
        ],
    }
}

#[test]
fn justin_levels() {
    let m = chain17();
    let q = SVector::<f64, 17>::from_fn(|i, _| 0.3 * ((i as f64) * 1.7).sin());
    let zeta = 0.7;
    // Level 1: both hands' poses, M = 12; 400 N/m, 20 N·m/rad per hand; ζ = 0.7.
    let t1 = Stack::<_, _, 6, 6>::new(FramePose::new(FrameId(0)), FramePose::new(FrameId(1)));
    let hand = PoseSpring::<f64>::isotropic(400.0, 20.0).unwrap();
    let s1 = StackSpring::<_, _, 6, 6>::new(hand, hand);
    let d1 = Damping::<f64, 12>::modal(zeta).unwrap();
    let mut e1 = TaskEval::<f64, 17, 12>::default();
    t1.evaluate(&m, &Pass::new(&q, &SVector::zeros()), &mut e1)
        .unwrap();
    let (v1, g1) = s1.potential(&e1.x, &e1.x);
    assert!(v1 < 1e-24 && g1.norm() < 1e-12);
    const { assert!(!<Stack<FramePose, FramePose, 6, 6> as Task<f64, Chain<17, 2>, 17, 12>>::EUCLIDEAN) };
    // Level 2: torso joints, 150 / 400 / 400 N·m/rad; ζ = 0.7.
    let t2 = JointTask::<f64, 17, 3>::select([0, 1, 2]).unwrap();
    let s2 = LinearSpring::diagonal(SVector::from([150.0, 400.0, 400.0])).unwrap();
    let d2 = Damping::<f64, 3>::modal(zeta).unwrap();
    let mut e2 = TaskEval::<f64, 17, 3>::default();
    t2.evaluate(&m, &Pass::new(&q, &SVector::zeros()), &mut e2)
        .unwrap();
    // Level 3: all 17 joints, torso as level 2, 50 N·m/rad per arm joint; ζ = 0.7.
    let t3 = JointTask::<f64, 17, 17>::identity();
    let mut k3 = SVector::<f64, 17>::repeat(50.0);
    k3[0] = 150.0;
    k3[1] = 400.0;
    k3[2] = 400.0;
    let s3 = LinearSpring::diagonal(k3).unwrap();
    let d3 = Damping::<f64, 17>::modal(zeta).unwrap();
    let mut e3 = TaskEval::<f64, 17, 17>::default();
    t3.evaluate(&m, &Pass::new(&q, &SVector::zeros()), &mut e3)
        .unwrap();
    assert_eq!(s3.potential(&e3.x, &e3.x).0, 0.0);
    // Damping designs with M = I: Λ_1 = (J_1 J_1ᵀ)⁻¹; level 2 on what level 1
    // leaves free; level 3 (over-full, 2 joints left) with Λ_3 = P_3ᵀ P_3 (PSD).
    let lam1 = Cholesky::new(e1.j * e1.j.transpose()).unwrap().inverse();
    let mut d = SMatrix::zeros();
    d1.matrix(&lam1, &s1.stiffness(), &mut d).unwrap();
    let p2 = SMatrix::<f64, 17, 17>::identity() - e1.j.transpose() * lam1 * e1.j;
    let jb2 = e2.j * p2;
    let lam2 = Cholesky::new(jb2 * jb2.transpose()).unwrap().inverse();
    let mut d = SMatrix::zeros();
    d2.matrix(&lam2, &s2.stiffness(), &mut d).unwrap();
    let p3 = p2 - jb2.transpose() * lam2 * jb2;
    let lam3 = p3.transpose() * p3;
    let mut d = SMatrix::zeros();
    d3.matrix(&lam3, &s3.stiffness(), &mut d).unwrap();
    let (ev, _) = crate::linalg::symmetric_eigen(&d).unwrap();
    let positive = ev.iter().filter(|&&e| e > 1e-6 * ev.amax()).count();
    assert_eq!(positive, 2, "damping only where joints are left: {ev:?}");
}
