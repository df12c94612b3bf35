//! Manipulability of a frame's translation Jacobian (Table I level 5).

use nalgebra::{Cholesky, SMatrix, SVector};

use super::{Task, TaskEval};
use crate::error::{Field, Quantity, Site};
use crate::linalg::all_finite;
use crate::model::{FrameId, FrameKinematics, Pass};
use crate::{Error, Real};

/// Kinematic manipulability `m_kin(q) = sqrt(det(J_t J_tᵀ))` (`M = 1`,
/// units m^R per unit of joint motion), with `J_t` the rows `rows` (`R` of the
/// 3 linear rows, world axes) of the frame Jacobian.
///
/// Its Jacobian is the gradient
///
/// ```text
/// ∂m/∂q_k = m · tr((J_t J_tᵀ)⁻¹ J_t (∂J_t/∂q_k)ᵀ),
/// ```
///
/// contracted through [`FrameKinematics::frame_jacobian_gradient`] with the
/// weight `W = (J_t J_tᵀ)⁻¹ J_t` (on the kinematic tree one walk along the
/// frame's chain and `O(N)` work; by default through the `N` partials
/// `∂J/∂q_k` of [`FrameKinematics::frame_jacobian_partials`]).
///
/// `J̇` of this task would need second derivatives of the kinematics, so
/// [`Task::PROVIDES_JDOT`] is `false` and `jdot` is set to zero: the task can
/// only be the last level, which needs no `J̇` (docs/hierarchy.md §3).
///
/// **Singular configurations.** Where `J_t J_tᵀ` is numerically singular
/// (Cholesky fails, or a pivot `l_jj² ≤ ε · tr(J_t J_tᵀ)`), the task returns
/// `x = 0` (the limit of `m`) and a zero gradient instead of NaN; `m` is not
/// differentiable there.
///
/// Table I level 5 (planar TCP rows x, y): `Manipulability::<2>::new(tcp, [0, 1])`
/// with a [`UnilateralSpring`](crate::task::UnilateralSpring) `K = 100`,
/// reference `x_d = 0.2`.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Manipulability<const R: usize> {
    frame: FrameId,
    rows: [usize; R],
}

impl<const R: usize> Manipulability<R> {
    /// Manipulability of `frame`'s translation Jacobian restricted to the world
    /// axes `rows` (each `< 3`, pairwise distinct).
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Task }`.
    pub fn new(frame: FrameId, rows: [usize; R]) -> Result<Self, Error> {
        let bad = Error::InvalidParameter {
            site: Site::Part,
            field: Field::Task,
        };
        if R == 0 || rows.iter().any(|&r| r >= 3) {
            return Err(bad);
        }
        for (i, a) in rows.iter().enumerate() {
            for b in rows.iter().take(i) {
                if a == b {
                    return Err(bad);
                }
            }
        }
        Ok(Self { frame, rows })
    }
}

impl<T, Mdl, const N: usize, const R: usize> Task<T, Mdl, N, 1> for Manipulability<R>
where
    T: Real,
    Mdl: FrameKinematics<T, N> + ?Sized,
{
    const PROVIDES_JDOT: bool = false;

    fn evaluate(
        &self,
        model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, 1>,
    ) -> Result<(), Error> {
        out.x.fill(T::zero());
        out.j.as_mut_slice().fill(T::zero());
        out.jdot.as_mut_slice().fill(T::zero());
        let rows = &self.rows;
        let mut non_finite = false;
        let mut m = T::zero();
        // W = (J_t J_tᵀ)⁻¹ J_t, placed in the rows `rows` of a 6×N weight, so
        // that ∂m/∂q_k = m Σ_ij W_ij (∂J_t/∂q_k)_ij = m ⟨W, ∂J/∂q_k⟩.
        let mut weights = |j6: &SMatrix<T, 6, N>| -> Option<SMatrix<T, 6, N>> {
            let mut jt = SMatrix::<T, R, N>::zeros();
            for (mut dst, &r) in jt.row_iter_mut().zip(rows.iter()) {
                if let Some(src) = j6.row_iter().nth(r) {
                    dst.copy_from(&src);
                }
            }
            if !all_finite(jt.as_slice().iter()) {
                non_finite = true;
                return None;
            }
            let a = jt * jt.transpose();
            let chol = Cholesky::new(a)?;
            let tol = T::default_epsilon() * a.trace();
            let mut det_root = T::one();
            for &lii in chol.l_dirty().diagonal().iter() {
                if lii * lii <= tol {
                    return None;
                }
                det_root *= lii;
            }
            m = det_root;
            let w = chol.solve(&jt);
            let mut w6 = SMatrix::<T, 6, N>::zeros();
            for (src, &r) in w.row_iter().zip(rows.iter()) {
                if let Some(mut dst) = w6.row_iter_mut().nth(r) {
                    dst.copy_from(&src);
                }
            }
            Some(w6)
        };
        let mut grad = SVector::<T, N>::zeros();
        let regular = model.frame_jacobian_gradient(self.frame, at, &mut weights, &mut grad)?;
        if non_finite {
            return Err(Error::NonFinite(Quantity::Jacobian));
        }
        if !regular {
            return Ok(());
        }
        for (o, g) in out.j.as_mut_slice().iter_mut().zip(grad.as_slice().iter()) {
            *o = m * *g;
        }
        out.x.fill(m);
        if !(m.is_finite() && all_finite(out.j.as_slice().iter())) {
            return Err(Error::NonFinite(Quantity::Jacobian));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::task::cartesian::tests::check_euclidean;
    use crate::task::test_model::{planar_arm, spatial_chain};
    use proptest::prelude::*;

    #[test]
    fn planar_start_value() {
        let m = planar_arm();
        let t = Manipulability::<2>::new(FrameId(0), [0, 1]).unwrap();
        let q0 = SVector::from([0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355]);
        let mut e = TaskEval::default();
        t.evaluate(&m, &Pass::new(&q0, &q0), &mut e).unwrap();
        assert!((e.x[0] - 1.89).abs() < 5e-3, "m_kin(q0) = {}", e.x[0]);
        assert_eq!(e.jdot, SMatrix::<f64, 1, 6>::zeros());
        const {
            assert!(
                !<Manipulability<2> as Task<f64, crate::task::test_model::Chain<6, 1>, 6, 1>>::PROVIDES_JDOT
            )
        };
        check_euclidean(&t, &m, &q0, &q0, 1e-6);
    }

    #[test]
    fn singular_gives_zero_not_nan() {
        // Fully stretched planar arm: J_t has rank 2 still (prismatic x + revolute),
        // but the 1-row manipulability along z is identically zero (planar motion).
        let m = planar_arm();
        let t = Manipulability::<1>::new(FrameId(0), [2]).unwrap();
        let q = SVector::<f64, 6>::zeros();
        let mut e = TaskEval::default();
        t.evaluate(&m, &Pass::new(&q, &q), &mut e).unwrap();
        assert_eq!(e.x[0], 0.0);
        assert_eq!(e.j, SMatrix::<f64, 1, 6>::zeros());
        // 3 rows of a planar arm: det(J_t J_tᵀ) = 0.
        let t = Manipulability::<3>::new(FrameId(0), [0, 1, 2]).unwrap();
        t.evaluate(&m, &Pass::new(&q, &q), &mut e).unwrap();
        assert_eq!(e.x[0], 0.0);
        assert!(e.j.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn constructor_errors() {
        let bad = Error::InvalidParameter {
            site: Site::Part,
            field: Field::Task,
        };
        assert_eq!(
            Manipulability::<2>::new(FrameId(0), [0, 3]).unwrap_err(),
            bad
        );
        assert_eq!(
            Manipulability::<2>::new(FrameId(0), [1, 1]).unwrap_err(),
            bad
        );
        assert_eq!(Manipulability::<0>::new(FrameId(0), []).unwrap_err(), bad);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Gradient against central differences of `m_kin(q)`.
        #[test]
        fn gradient_matches_differences(q in proptest::array::uniform7(-2.0..2.0f64)) {
            let m = spatial_chain();
            let q = SVector::from(q);
            let t3 = Manipulability::<3>::new(FrameId(1), [0, 1, 2]).unwrap();
            check_euclidean(&t3, &m, &q, &q, 1e-5);
            let t2 = Manipulability::<2>::new(FrameId(1), [2, 0]).unwrap();
            check_euclidean(&t2, &m, &q, &q, 1e-5);
        }

        #[test]
        fn planar_gradient(q in proptest::array::uniform6(-2.0..2.0f64)) {
            let m = planar_arm();
            let t = Manipulability::<2>::new(FrameId(0), [0, 1]).unwrap();
            check_euclidean(&t, &m, &SVector::from(q), &SVector::zeros(), 1e-5);
        }
    }
}
