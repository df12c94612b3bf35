//! Cartesian tasks on model frames, and the stacking of two tasks into one level.

use nalgebra::{SMatrix, SVector};

use super::{Structure, Task, TaskEval};
use crate::error::{Field, Quantity, Site};
use crate::linalg::all_finite;
use crate::model::{FrameId, FrameKinematics, Pass};
use crate::{Error, Real};

/// Position of a frame's origin along selected world axes.
///
/// `x_k = p_{axes[k]}(q)` (m) (axes 0, 1, 2 = world x, y, z), `J` = the selected
/// rows of the linear part (rows 0–2) of the world-aligned frame Jacobian,
/// `J̇` likewise.
///
/// Planar TCP of Table I level 1: `FramePosition::<2>::new(tcp, [0, 1])`.
/// A full 3-D position: `FramePosition::<3>::new(frame, [0, 1, 2])`.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FramePosition<const M: usize> {
    frame: FrameId,
    axes: [usize; M],
}

impl<const M: usize> FramePosition<M> {
    /// The position of `frame` along world `axes` (each `< 3`).
    ///
    /// Errors: an axis `≥ 3` gives
    /// `Error::InvalidParameter { site: Site::Part, field: Field::Task }`
    /// (an unknown frame is reported by the model at evaluation:
    /// [`Error::UnknownFrame`]).
    pub fn new(frame: FrameId, axes: [usize; M]) -> Result<Self, Error> {
        if axes.iter().any(|&a| a >= 3) {
            return Err(Error::InvalidParameter {
                site: Site::Part,
                field: Field::Task,
            });
        }
        Ok(Self { frame, axes })
    }

    /// The frame.
    pub fn frame(&self) -> FrameId {
        self.frame
    }
}

impl<T, Mdl, const N: usize, const M: usize> Task<T, Mdl, N, M> for FramePosition<M>
where
    T: Real,
    Mdl: FrameKinematics<T, N> + ?Sized,
{
    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, M>,
    ) -> Result<(), Error> {
        let mut j = SMatrix::<T, 6, N>::zeros();
        let mut jd = SMatrix::<T, 6, N>::zeros();
        let pose = model.frame_pose_jacobian(self.frame, at, &mut j, &mut jd)?;
        for (k, &a) in self.axes.iter().enumerate() {
            if let (Some(x), Some(p)) = (out.x.get_mut(k), pose.translation.vector.get(a)) {
                *x = *p;
            }
            out.j.row_mut(k).copy_from(&j.row(a));
            out.jdot.row_mut(k).copy_from(&jd.row(a));
        }
        check_finite(out)
    }
}

/// Full pose of a frame: `x = [p (3, m); φ (3, rad)]` with `φ = log(R)` the
/// rotation vector (axis · angle, angle in `[0, π]`) of the frame orientation
/// `R` in the world frame.
///
/// `φ` jumps where the angle passes `π` (the axis flips); springs must
/// therefore use `φ` only through `R = exp(φ)`, as [`crate::task::PoseSpring`]
/// does, so the jump is invisible to them.
///
/// `J` is the full 6×N world-aligned frame Jacobian: rows 0–2 give the linear
/// velocity `ṗ`, rows 3–5 the world angular velocity `ω` with `Ṙ = [ω]× R`.
/// So `ẋ = J q̇` is the twist `(ṗ, ω)`, **not** `d/dt (p, φ)`: the rotational
/// coordinates live on SO(3) ([`Task::EUCLIDEAN`] is `false`), and a spring on
/// them must be a potential on SO(3) whose gradient is a co-vector of `ω`
/// (see [`crate::task::PoseSpring`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FramePose {
    frame: FrameId,
}

impl FramePose {
    /// The pose of `frame` (an unknown frame is reported by the model at
    /// evaluation: [`Error::UnknownFrame`]).
    pub fn new(frame: FrameId) -> Self {
        Self { frame }
    }

    /// The frame.
    pub fn frame(&self) -> FrameId {
        self.frame
    }
}

impl<T, Mdl, const N: usize> Task<T, Mdl, N, 6> for FramePose
where
    T: Real,
    Mdl: FrameKinematics<T, N> + ?Sized,
{
    const EUCLIDEAN: bool = false;

    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, 6>,
    ) -> Result<(), Error> {
        let pose = model.frame_pose_jacobian(self.frame, at, &mut out.j, &mut out.jdot)?;
        let phi = pose.rotation.scaled_axis();
        out.x
            .fixed_rows_mut::<3>(0)
            .copy_from(&pose.translation.vector);
        out.x.fixed_rows_mut::<3>(3).copy_from(&phi);
        check_finite(out)
    }
}

/// Rows `0 .. K` of `src` into rows `at .. at + K` of `dst` (rows past the
/// end of `dst` are dropped).
fn copy_rows<T: Real, const N: usize, const K: usize, const M: usize>(
    src: &TaskEval<T, N, K>,
    dst: &mut TaskEval<T, N, M>,
    at: usize,
) {
    for (d, s) in dst
        .x
        .as_mut_slice()
        .iter_mut()
        .skip(at)
        .zip(src.x.as_slice())
    {
        *d = *s;
    }
    if K == 0 || M == 0 {
        return; // (`chunks_exact` needs nonzero lengths.)
    }
    // Column-major storage: column c of a K-row matrix is src[c K .. (c + 1) K].
    let pairs = [(&src.j, &mut dst.j), (&src.jdot, &mut dst.jdot)];
    for (s, d) in pairs {
        for (sc, dc) in s
            .as_slice()
            .chunks_exact(K)
            .zip(d.as_mut_slice().chunks_exact_mut(M))
        {
            for (dv, sv) in dc.iter_mut().skip(at).zip(sc) {
                *dv = *sv;
            }
        }
    }
}

fn check_finite<T: Real, const N: usize, const M: usize>(
    out: &TaskEval<T, N, M>,
) -> Result<(), Error> {
    if !all_finite(out.x.as_slice().iter()) {
        return Err(Error::NonFinite(Quantity::TaskCoordinates));
    }
    if !all_finite(out.j.as_slice().iter().chain(out.jdot.as_slice().iter())) {
        return Err(Error::NonFinite(Quantity::Jacobian));
    }
    Ok(())
}

/// Two tasks stacked into one level: `x = [x_A; x_B]`, `J = [J_A; J_B]`,
/// `J̇ = [J̇_A; J̇_B]`, of dimension `M = MA + MB`.
///
/// Justin level 1 (both hands' poses, `M = 12`):
/// `Stack::<_, _, 6, 6>::new(FramePose::new(left), FramePose::new(right))`
/// used as a `Task<T, Mdl, N, 12>`, with a
/// [`StackSpring`](crate::task::StackSpring) of two
/// [`PoseSpring`](crate::task::PoseSpring)s.
///
/// `MA + MB == M` is checked at compile time (stable Rust cannot write
/// `M = MA + MB` in a type, so `M` is a parameter of the impl and an inline
/// `const` assertion rejects a mismatch when the task is used):
///
/// ```
/// use nalgebra::SVector;
/// use phic::model::Pass;
/// use phic::task::{JointTask, Stack, Task, TaskEval};
/// let a = JointTask::<f64, 3, 1>::select([0]).unwrap();
/// let b = JointTask::<f64, 3, 1>::select([2]).unwrap();
/// let s = Stack::<_, _, 1, 1>::new(a, b);
/// let mut out = TaskEval::<f64, 3, 2>::default();
/// let q = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
/// Task::<f64, (), 3, 2>::evaluate(&s, &(), &Pass::new(&q, &q), &mut out).unwrap();
/// assert_eq!(out.x, SVector::<f64, 2>::new(1.0, 3.0));
/// ```
///
/// A wrong `M` does not compile:
///
/// ```compile_fail
/// use nalgebra::SVector;
/// use phic::model::Pass;
/// use phic::task::{JointTask, Stack, Task, TaskEval};
/// let a = JointTask::<f64, 3, 1>::select([0]).unwrap();
/// let b = JointTask::<f64, 3, 1>::select([2]).unwrap();
/// let s = Stack::<_, _, 1, 1>::new(a, b);
/// let mut out = TaskEval::<f64, 3, 3>::default();
/// let q = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
/// Task::<f64, (), 3, 3>::evaluate(&s, &(), &Pass::new(&q, &q), &mut out).unwrap();
/// ```
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Stack<A, B, const MA: usize, const MB: usize> {
    /// The upper block (rows `0 .. MA`).
    pub a: A,
    /// The lower block (rows `MA .. MA + MB`).
    pub b: B,
}

impl<A, B, const MA: usize, const MB: usize> Stack<A, B, MA, MB> {
    /// Stacks `a` (first `MA` rows) over `b` (last `MB` rows).
    pub fn new(a: A, b: B) -> Self {
        Self { a, b }
    }
}

impl<T, Mdl, A, B, const N: usize, const M: usize, const MA: usize, const MB: usize>
    Task<T, Mdl, N, M> for Stack<A, B, MA, MB>
where
    T: Real,
    Mdl: ?Sized,
    A: Task<T, Mdl, N, MA>,
    B: Task<T, Mdl, N, MB>,
{
    const PROVIDES_JDOT: bool = A::PROVIDES_JDOT && B::PROVIDES_JDOT;
    const EUCLIDEAN: bool = A::EUCLIDEAN && B::EUCLIDEAN;

    /// A selection if both blocks are selections, otherwise dense.
    fn structure(&self) -> Structure<M> {
        const { assert!(MA + MB == M, "Stack: MA + MB must equal M") };
        match (self.a.structure(), self.b.structure()) {
            (Structure::Selection(ia), Structure::Selection(ib)) => {
                let mut idx = [0usize; M];
                for (k, slot) in idx.iter_mut().enumerate() {
                    let from = if k < MA { ia.get(k) } else { ib.get(k - MA) };
                    *slot = from.copied().unwrap_or(usize::MAX);
                }
                Structure::Selection(idx)
            }
            _ => Structure::Dense,
        }
    }

    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, M>,
    ) -> Result<(), Error> {
        const { assert!(MA + MB == M, "Stack: MA + MB must equal M") };
        // One block at a time, so that only one temporary is alive.
        {
            let mut ea = TaskEval::<T, N, MA>::default();
            self.a.evaluate(model, at, &mut ea)?;
            copy_rows(&ea, out, 0);
        }
        {
            let mut eb = TaskEval::<T, N, MB>::default();
            self.b.evaluate(model, at, &mut eb)?;
            copy_rows(&eb, out, MA);
        }
        Ok(())
    }
}

/// Orientation of a frame in roll-pitch-yaw coordinates about a fixed
/// centre orientation `R_c`: a Euclidean chart of SO(3) around `R_c`.
///
/// ```text
/// R_cᵀ R(q) = Rz(x₂) Ry(x₁) Rx(x₀)        x = (roll, pitch, yaw) (rad)
/// ω = R_c E(x) ẋ,   E = [[c₂c₁, −s₂, 0], [s₂c₁, c₂, 0], [−s₁, 0, 1]]
/// J = E⁻¹ R_cᵀ J_ω,  J̇ = (d/dt E⁻¹) R_cᵀ J_ω + E⁻¹ R_cᵀ J̇_ω
/// ```
///
/// (`R` the frame orientation in the world, `J_ω`, `J̇_ω` the angular rows
/// of the world-aligned frame Jacobian, `cₖ = cos xₖ`, `sₖ = sin xₖ`). `x`
/// are true coordinates (`ẋ = J q̇`), so, unlike the rotation vector of
/// [`FramePose`], a [`LinearSpring`](crate::task::LinearSpring) on them is a
/// potential and a local tank may integrate `x̂`: the orientation level of
/// a hierarchy *below* the top one. The chart is valid for a relative pitch
/// `|x₁| < π/2` (90° from the centre about its `y` axis); near it `E` is
/// singular (`det E = cos x₁`), `J` grows like `1/cos x₁` and at
/// `cos x₁ = 0` evaluation fails with `Error::NonFinite(Jacobian)`. Choose
/// `R_c` near the orientations the task will see, e.g. the frame's
/// orientation at the start ([`FrameOrientation::at`]), so that `x ≈ 0`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameOrientation<T: Real> {
    frame: FrameId,
    /// `R_cᵀ`: world → centre frame.
    centre_t: nalgebra::Matrix3<T>,
}

impl<T: Real> FrameOrientation<T> {
    /// The orientation of `frame` about the centre orientation `centre`
    /// (world frame).
    pub fn new(frame: FrameId, centre: &nalgebra::UnitQuaternion<T>) -> Self {
        Self {
            frame,
            centre_t: centre.to_rotation_matrix().matrix().transpose(),
        }
    }

    /// The orientation of `frame` about its own orientation at `q`, so that
    /// `x(q) = 0`. Errors: those of [`FrameKinematics::frame_pose`].
    pub fn at<Mdl, const N: usize>(
        model: &Mdl,
        frame: FrameId,
        q: &SVector<T, N>,
    ) -> Result<Self, Error>
    where
        Mdl: FrameKinematics<T, N> + ?Sized,
    {
        Ok(Self::new(frame, &model.frame_pose(frame, q)?.rotation))
    }

    /// The frame.
    pub fn frame(&self) -> FrameId {
        self.frame
    }

    /// Roll, pitch, yaw of `R_cᵀ R` for the world orientation `r` (rad).
    pub fn coordinates(&self, r: &nalgebra::Matrix3<T>) -> SVector<T, 3> {
        let m = self.centre_t * r;
        let pitch = (-m.m31).atan2(m.m11.hypot(m.m21));
        let yaw = m.m21.atan2(m.m11);
        let roll = m.m32.atan2(m.m33);
        SVector::<T, 3>::new(roll, pitch, yaw)
    }
}

impl<T, Mdl, const N: usize> Task<T, Mdl, N, 3> for FrameOrientation<T>
where
    T: Real,
    Mdl: FrameKinematics<T, N> + ?Sized,
{
    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, 3>,
    ) -> Result<(), Error> {
        let mut j = SMatrix::<T, 6, N>::zeros();
        let mut jd = SMatrix::<T, 6, N>::zeros();
        let pose = model.frame_pose_jacobian(self.frame, at, &mut j, &mut jd)?;
        let r = pose.rotation.to_rotation_matrix();
        let x = self.coordinates(r.matrix());
        let (s1, c1) = x.y.sin_cos();
        let (s2, c2) = x.z.sin_cos();
        let (t1, sec) = (s1 / c1, T::one() / c1);
        // E⁻¹ = [[c₂/c₁, s₂/c₁, 0], [−s₂, c₂, 0], [c₂ t₁, s₂ t₁, 1]].
        let einv = nalgebra::Matrix3::new(
            c2 * sec,
            s2 * sec,
            T::zero(),
            -s2,
            c2,
            T::zero(),
            c2 * t1,
            s2 * t1,
            T::one(),
        );
        let jw = self.centre_t * j.fixed_rows::<3>(3);
        let jwd = self.centre_t * jd.fixed_rows::<3>(3);
        out.x = x;
        out.j = einv * jw;
        // ẋ₁, ẋ₂ from ẋ = J q̇; d/dt E⁻¹ entry by entry.
        let xd = out.j * at.qd();
        let (p, y) = (xd.y, xd.z);
        let sec2 = sec * sec;
        let deinv = nalgebra::Matrix3::new(
            -s2 * sec * y + c2 * t1 * sec * p,
            c2 * sec * y + s2 * t1 * sec * p,
            T::zero(),
            -c2 * y,
            -s2 * y,
            T::zero(),
            -s2 * t1 * y + c2 * sec2 * p,
            c2 * t1 * y + s2 * sec2 * p,
            T::zero(),
        );
        out.jdot = deinv * jw + einv * jwd;
        check_finite(out)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;
    use crate::task::test_model::{planar_arm, spatial_chain};
    use crate::task::JointTask;
    use nalgebra::{Rotation3, Vector3};
    use proptest::prelude::*;

    /// `J` against central differences of `x(q)` (Euclidean tasks) and `J̇`
    /// against central differences of `J` along `q̇`.
    pub(crate) fn check_euclidean<Tk, Mdl, const N: usize, const M: usize>(
        task: &Tk,
        model: &Mdl,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        tol: f64,
    ) where
        Tk: Task<f64, Mdl, N, M>,
    {
        let h = 1e-6;
        let mut e = TaskEval::default();
        task.evaluate(model, &Pass::new(q, qd), &mut e).unwrap();
        for k in 0..N {
            let mut qp = *q;
            qp[k] += h;
            let mut qm = *q;
            qm[k] -= h;
            let (mut ep, mut em) = (TaskEval::default(), TaskEval::default());
            task.evaluate(model, &Pass::new(&qp, qd), &mut ep).unwrap();
            task.evaluate(model, &Pass::new(&qm, qd), &mut em).unwrap();
            let fd = (ep.x - em.x) / (2.0 * h);
            let err = (fd - e.j.column(k)).abs().max();
            assert!(err < tol, "J column {k}: {err}");
        }
        if Tk::PROVIDES_JDOT {
            check_jdot(task, model, q, qd, &e.jdot, tol);
        }
    }

    pub(crate) fn check_jdot<Tk, Mdl, const N: usize, const M: usize>(
        task: &Tk,
        model: &Mdl,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        jdot: &SMatrix<f64, M, N>,
        tol: f64,
    ) where
        Tk: Task<f64, Mdl, N, M>,
    {
        let h = 1e-6;
        let (mut ep, mut em) = (TaskEval::default(), TaskEval::default());
        task.evaluate(model, &Pass::new(&(q + qd * h), qd), &mut ep)
            .unwrap();
        task.evaluate(model, &Pass::new(&(q - qd * h), qd), &mut em)
            .unwrap();
        let fd = (ep.j - em.j) / (2.0 * h);
        let err = (fd - jdot).abs().max();
        assert!(err < tol, "J̇: {err}");
    }

    fn vec7() -> impl Strategy<Value = SVector<f64, 7>> {
        proptest::array::uniform7(-2.0..2.0f64).prop_map(SVector::from)
    }

    #[test]
    fn planar_tcp_position() {
        let m = planar_arm();
        let t = FramePosition::<2>::new(FrameId(0), [0, 1]).unwrap();
        let q0 = SVector::from([0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355]);
        let qd = SVector::from([0.3, -0.5, 0.2, 0.9, -0.4, 0.1]);
        let mut e = TaskEval::default();
        t.evaluate(&m, &Pass::new(&q0, &qd), &mut e).unwrap();
        assert!((e.x[0] - 1.34).abs() < 1e-3);
        check_euclidean(&t, &m, &q0, &qd, 1e-7);
    }

    #[test]
    fn frame_position_errors() {
        assert_eq!(
            FramePosition::<2>::new(FrameId(0), [0, 3]).unwrap_err(),
            Error::InvalidParameter {
                site: Site::Part,
                field: Field::Task
            }
        );
        let t = FramePosition::<1>::new(FrameId(5), [2]).unwrap();
        let mut e = TaskEval::<f64, 6, 1>::default();
        let q = SVector::zeros();
        assert_eq!(
            t.evaluate(&planar_arm(), &Pass::new(&q, &q), &mut e)
                .unwrap_err(),
            Error::UnknownFrame
        );
    }

    #[test]
    fn stack_flags() {
        type S = Stack<FramePose, FramePosition<3>, 6, 3>;
        type Mdl = crate::task::test_model::Chain<7, 2>;
        const { assert!(!<S as Task<f64, Mdl, 7, 9>>::EUCLIDEAN) };
        const { assert!(<S as Task<f64, Mdl, 7, 9>>::PROVIDES_JDOT) };
        type S2 = Stack<FramePosition<3>, JointTask<f64, 7, 2>, 3, 2>;
        const { assert!(<S2 as Task<f64, Mdl, 7, 5>>::EUCLIDEAN) };
        let s = Stack::<_, _, 2, 1>::new(
            JointTask::<f64, 7, 2>::select([4, 1]).unwrap(),
            JointTask::<f64, 7, 1>::select([6]).unwrap(),
        );
        assert_eq!(
            Task::<f64, (), 7, 3>::structure(&s),
            Structure::Selection([4, 1, 6])
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Orientation chart: `J` = ∂x/∂q and `J̇` against finite
        /// differences (so `ẋ = J q̇`: Euclidean coordinates), `x` reproduces
        /// `R_cᵀ R`, and `x = 0` at the centre's own configuration.
        #[test]
        fn orientation_chart(q in vec7(), qd in vec7(), dq in vec7()) {
            let m = spatial_chain();
            let q_c = q + dq * 0.2;
            let t = FrameOrientation::at(&m, FrameId(1), &q_c).unwrap();
            let mut e = TaskEval::<f64, 7, 3>::default();
            t.evaluate(&m, &Pass::new(&q_c, &qd), &mut e).unwrap();
            prop_assert!(e.x.abs().max() < 1e-12);
            t.evaluate(&m, &Pass::new(&q, &qd), &mut e).unwrap();
            prop_assume!(e.x[1].cos() > 0.2);
            let r = m.frame_pose(FrameId(1), &q).unwrap().rotation.to_rotation_matrix();
            let rel = Rotation3::from_euler_angles(e.x[0], e.x[1], e.x[2]);
            prop_assert!((t.centre_t * r.matrix() - rel.matrix()).abs().max() < 1e-12);
            check_euclidean(&t, &m, &q, &qd, 1e-6);
        }

        #[test]
        fn spatial_position_and_stack(q in vec7(), qd in vec7()) {
            let m = spatial_chain();
            let p = FramePosition::<3>::new(FrameId(1), [0, 1, 2]).unwrap();
            check_euclidean(&p, &m, &q, &qd, 1e-6);
            let s = Stack::<_, _, 2, 2>::new(
                FramePosition::<2>::new(FrameId(0), [2, 0]).unwrap(),
                JointTask::<f64, 7, 2>::select([3, 5]).unwrap(),
            );
            check_euclidean::<_, _, 7, 4>(&s, &m, &q, &qd, 1e-6);
        }

        /// Pose task: translational rows are `∂p/∂q`; angular rows `ω_k`
        /// satisfy `R(q + h e_k) ≈ exp(h ω_k) R(q)`; `x` carries `log R`;
        /// `J̇` against finite differences of `J`; the stack of two poses
        /// (Justin level 1 shape) stacks them.
        #[test]
        fn pose_task(q in vec7(), qd in vec7()) {
            let m = spatial_chain();
            let t = FramePose::new(FrameId(1));
            let mut e = TaskEval::<f64, 7, 6>::default();
            t.evaluate(&m, &Pass::new(&q, &qd), &mut e).unwrap();
            let pose = m.frame_pose(FrameId(1), &q).unwrap();
            let r = Rotation3::new(Vector3::new(e.x[3], e.x[4], e.x[5]));
            prop_assert!((r.matrix() - pose.rotation.to_rotation_matrix().matrix()).abs().max() < 1e-12);
            let h = 1e-6;
            for k in 0..7 {
                let mut qp = q;
                qp[k] += h;
                let mut qm = q;
                qm[k] -= h;
                let tp = m.frame_pose(FrameId(1), &qp).unwrap();
                let tm = m.frame_pose(FrameId(1), &qm).unwrap();
                let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                for i in 0..3 {
                    prop_assert!((v[i] - e.j[(i, k)]).abs() < 1e-6);
                    prop_assert!((w[i] - e.j[(i + 3, k)]).abs() < 1e-6);
                }
            }
            check_jdot(&t, &m, &q, &qd, &e.jdot, 1e-6);
            let both = Stack::<_, _, 6, 6>::new(FramePose::new(FrameId(0)), t);
            let mut e12 = TaskEval::<f64, 7, 12>::default();
            both.evaluate(&m, &Pass::new(&q, &qd), &mut e12).unwrap();
            prop_assert_eq!(e12.j.fixed_rows::<6>(6).into_owned(), e.j);
            prop_assert_eq!(e12.x.fixed_rows::<6>(6).into_owned(), e.x);
            check_jdot::<_, _, 7, 12>(&both, &m, &q, &qd, &e12.jdot, 1e-6);
        }
    }
}
