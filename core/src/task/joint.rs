//! Joint-space tasks: selections and constant linear combinations of joints.

use nalgebra::SMatrix;

use super::{Structure, Task, TaskEval};
use crate::error::{Field, Site};
use crate::model::Pass;
use crate::{Error, Real};

/// A joint-space task `x = A q` with a constant `A ∈ R^{M×N}`:
/// `J = A`, `J̇ = 0`.
///
/// Units of `x`: those of the selected joints (rad for revolute, m for
/// prismatic) times the units of `A`'s entries.
///
/// Examples (docs/experiments.md):
/// - planar level 2, TCP orientation `Σ_{i=2}^{6} q_i`:
///   `JointTask::<f64, 6, 1>::linear(SMatrix::from_row_slice(&[0., 1., 1., 1., 1., 1.]))`;
/// - planar levels 3 and 4: `JointTask::<f64, 6, 1>::select([1])` (`q_2`) and
///   `select([0])` (`q_1`);
/// - Justin level 2, torso: `JointTask::<f64, 17, 3>::select([0, 1, 2])`;
/// - Justin level 3, all joints: `JointTask::<f64, 17, 17>::identity()`.
///
/// It works with any model type (the model is not consulted).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointTask<T: Real, const N: usize, const M: usize> {
    a: SMatrix<T, M, N>,
    selection: Option<[usize; M]>,
}

impl<T: Real, const N: usize, const M: usize> JointTask<T, N, M> {
    /// Selects joints: row `k` of `A` is the unit row `e_{idx[k]}ᵀ`,
    /// `x_k = q_{idx[k]}` (0-based joint indices).
    ///
    /// Errors: an index `≥ N` gives
    /// `Error::InvalidParameter { site: Site::Part, field: Field::Task }`.
    pub fn select(idx: [usize; M]) -> Result<Self, Error> {
        let mut a = SMatrix::<T, M, N>::zeros();
        for (k, &i) in idx.iter().enumerate() {
            match a.get_mut((k, i)) {
                Some(v) => *v = T::one(),
                None => return Err(invalid()),
            }
        }
        Ok(Self {
            a,
            selection: Some(idx),
        })
    }

    /// All joints in order, `x = q` (`A = I`; requires `M = N`, checked at compile time).
    pub fn identity() -> Self {
        const { assert!(M == N, "JointTask::identity needs M == N") };
        let mut idx = [0usize; M];
        for (k, i) in idx.iter_mut().enumerate() {
            *i = k;
        }
        let a = SMatrix::<T, M, N>::identity();
        Self {
            a,
            selection: Some(idx),
        }
    }

    /// A general linear combination `x = A q`.
    ///
    /// If every row of `A` is a unit row, the task reports
    /// [`Structure::Selection`] (so the hierarchy may skip work).
    ///
    /// Errors: a non-finite entry, or a zero row (no coordinate), gives
    /// `Error::InvalidParameter { site: Site::Part, field: Field::Task }`.
    pub fn linear(a: SMatrix<T, M, N>) -> Result<Self, Error> {
        if !a.iter().all(|v| v.is_finite()) {
            return Err(invalid());
        }
        let mut idx = [0usize; M];
        let mut is_selection = true;
        for (k, slot) in idx.iter_mut().enumerate() {
            let row = a.row(k);
            if row.iter().all(|v| *v == T::zero()) {
                return Err(invalid());
            }
            let ones = row.iter().filter(|v| **v == T::one()).count();
            let zeros = row.iter().filter(|v| **v == T::zero()).count();
            if ones == 1 && ones + zeros == N {
                *slot = row.iter().position(|v| *v == T::one()).unwrap_or(0);
            } else {
                is_selection = false;
            }
        }
        Ok(Self {
            a,
            selection: if is_selection { Some(idx) } else { None },
        })
    }

    /// The constant matrix `A` (`= J`).
    pub fn matrix(&self) -> &SMatrix<T, M, N> {
        &self.a
    }
}

fn invalid() -> Error {
    Error::InvalidParameter {
        site: Site::Part,
        field: Field::Task,
    }
}

impl<T: Real, Mdl: ?Sized, const N: usize, const M: usize> Task<T, Mdl, N, M>
    for JointTask<T, N, M>
{
    fn structure(&self) -> Structure<M> {
        match self.selection {
            Some(idx) => Structure::Selection(idx),
            None => Structure::Dense,
        }
    }

    /// `x = A q`, `J = A`, `J̇ = 0`. Never fails.
    fn evaluate(
        &self,
        _model: &Mdl,
        at: &Pass<'_, T, N>,
        out: &mut TaskEval<T, N, M>,
    ) -> Result<(), Error> {
        let q = at.q();
        match &self.selection {
            Some(idx) => {
                for (x, &i) in out.x.iter_mut().zip(idx.iter()) {
                    *x = q.get(i).copied().unwrap_or_else(T::zero);
                }
            }
            None => out.x.gemv(T::one(), &self.a, q, T::zero()),
        }
        // Whole matrices: nalgebra's element-wise `copy_from` cost ≈ 10
        // instructions per entry (17 × 17 on the Justin-like level 3).
        for (d, s) in out.j.as_mut_slice().iter_mut().zip(self.a.as_slice()) {
            *d = *s;
        }
        out.jdot.as_mut_slice().fill(T::zero());
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::SVector;

    #[test]
    fn planar_orientation_sum() {
        let t = JointTask::<f64, 6, 1>::linear(SMatrix::from_row_slice(&[0., 1., 1., 1., 1., 1.]))
            .unwrap();
        assert_eq!(Task::<f64, (), 6, 1>::structure(&t), Structure::Dense);
        let q = SVector::from([0.40, -0.40, 1.7, 0.2611, 0.1244, -1.0355]);
        let mut out = TaskEval::default();
        t.evaluate(&(), &Pass::new(&q, &q), &mut out).unwrap();
        assert!((out.x[0] - 0.65).abs() < 1e-12);
        // J against finite differences (exact for a linear map).
        for k in 0..6 {
            let mut qp = q;
            qp[k] += 1e-3;
            let mut o2 = TaskEval::default();
            t.evaluate(&(), &Pass::new(&qp, &q), &mut o2).unwrap();
            assert!(((o2.x[0] - out.x[0]) / 1e-3 - out.j[(0, k)]).abs() < 1e-9);
        }
        assert_eq!(out.jdot, SMatrix::<f64, 1, 6>::zeros());
    }

    #[test]
    fn selection_and_structure() {
        let t = JointTask::<f64, 17, 3>::select([0, 1, 2]).unwrap();
        assert_eq!(
            Task::<f64, (), 17, 3>::structure(&t),
            Structure::Selection([0, 1, 2])
        );
        let all = JointTask::<f64, 17, 17>::identity();
        let q = SVector::<f64, 17>::from_fn(|i, _| i as f64 * 0.1);
        let mut out = TaskEval::default();
        all.evaluate(&(), &Pass::new(&q, &q), &mut out).unwrap();
        assert_eq!(out.x, q);
        assert_eq!(out.j, SMatrix::<f64, 17, 17>::identity());
        // `linear` with unit rows is recognised as a selection.
        let mut a = SMatrix::<f32, 2, 4>::zeros();
        a[(0, 3)] = 1.0;
        a[(1, 1)] = 1.0;
        let t = JointTask::<f32, 4, 2>::linear(a).unwrap();
        assert_eq!(
            Task::<f32, (), 4, 2>::structure(&t),
            Structure::Selection([3, 1])
        );
        let q = SVector::<f32, 4>::new(1., 2., 3., 4.);
        let mut out = TaskEval::default();
        t.evaluate(&(), &Pass::new(&q, &q), &mut out).unwrap();
        assert_eq!(out.x, SVector::<f32, 2>::new(4., 2.));
    }

    #[test]
    fn constructor_errors() {
        let e = Error::InvalidParameter {
            site: Site::Part,
            field: Field::Task,
        };
        assert_eq!(JointTask::<f64, 6, 2>::select([1, 6]).unwrap_err(), e);
        let mut a = SMatrix::<f64, 1, 3>::zeros();
        assert_eq!(JointTask::linear(a).unwrap_err(), e);
        a[(0, 1)] = f64::NAN;
        assert_eq!(JointTask::linear(a).unwrap_err(), e);
    }
}
