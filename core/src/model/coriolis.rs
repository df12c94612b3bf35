//! Christoffel-consistent Coriolis matrix `C(q, q̇)` with `Ṁ = C + Cᵀ`.
//!
//! The method is the one of Echeandia & Wensing ("Numerical methods to compute
//! the Coriolis matrix and Christoffel symbols for rigid-body systems", J.
//! Comput. Nonlinear Dynam. 2021), written here in world coordinates. With the
//! body Jacobians `J_b` (columns `S_j` for `j ⪯ b`) and `J̇_b` (columns
//! `Ṡ_j = v_j ×ₘ S_j`),
//!
//! ```text
//! C = Σ_b J_bᵀ ( I_b J̇_b + B_b J_b ),
//! B(I, v) = ½ [ (v×*) I − I (v×ₘ) + (I v)×̄ ],      (f×̄) u := u ×* f.
//! ```
//!
//! `(f×̄)` is skew-symmetric and `(v×*) = −(v×ₘ)ᵀ`, so `B + Bᵀ = v×* I − I v×ₘ = İ`
//! and `C + Cᵀ = Σ_b (J̇_bᵀ I_b J_b + J_bᵀ İ_b J_b + J_bᵀ I_b J̇_b) = Ṁ` exactly;
//! and `B v = v×* I v`, so `C q̇` is the Coriolis/centrifugal torque of
//! Newton–Euler. Summing over the subtrees with composite `I^C_i`, `B^C_i`:
//!
//! ```text
//! C_ij = S_iᵀ (I^C_i Ṡ_j + B^C_i S_j)    for j ⪯ i,
//! C_ji = S_jᵀ (I^C_i Ṡ_i + B^C_i S_i)    for j ≺ i (strict ancestor),
//! C_ij = 0                               otherwise.
//! ```
//!
//! Units: those of `M` per second.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

use super::tree::{Kin, KinematicTree};
use crate::{Error, Real};

/// `B(I, v) = ½ [ X + Xᵀ + (I v)×̄ ]` with `X = (v×*) I` (so that `−I (v×ₘ) = Xᵀ`).
///
/// `I` must be a single-body spatial inertia `[[A, m[c]×], [m[c]×ᵀ, m 1]]`, so
/// that with `v×* = [[W, V], [0, W]]` (`W = [ω]×`, `V = [v_O]×`)
/// `X = [[W A + V Bᵀ, W B + m V], [W Bᵀ, m W]]` (`B = m[c]×`) is formed blockwise,
/// and the lower-right block of `B(I, v)` vanishes (`W + Wᵀ = 0`).
pub(crate) fn coriolis_b<T: Real>(i: &Matrix6<T>, v: &Vector6<T>) -> Matrix6<T> {
    let w = half(v, true).cross_matrix();
    let v0 = half(v, false).cross_matrix();
    let a: Matrix3<T> = i.fixed_view::<3, 3>(0, 0).into_owned();
    let b: Matrix3<T> = i.fixed_view::<3, 3>(0, 3).into_owned();
    let m = i[(5, 5)];
    let bt = b.transpose();
    let x11 = w * a + v0 * bt;
    let x12 = w * b + v0 * m;
    let x21 = w * bt;
    let h = i * v;
    let nx: Matrix3<T> = half(&h, true).cross_matrix();
    let fx: Matrix3<T> = half(&h, false).cross_matrix();
    // (h×̄) = [[−[n]×, −[f]×], [−[f]×, 0]]
    let half_t = nalgebra::convert::<f64, T>(0.5);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&((x11 + x11.transpose() - nx) * half_t));
    out.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&((x12 + x21.transpose() - fx) * half_t));
    out.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&((x21 + x12.transpose() - fx) * half_t));
    out
}

/// The angular (`upper = true`) or linear half of a spatial vector.
fn half<T: Real>(v: &Vector6<T>, upper: bool) -> Vector3<T> {
    if upper {
        Vector3::new(v[0], v[1], v[2])
    } else {
        Vector3::new(v[3], v[4], v[5])
    }
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Coriolis matrix from the kinematic pass (with velocities), the body
    /// inertias and the composite inertias.
    pub(crate) fn coriolis(
        &self,
        k: &Kin<T, N>,
        inertias: &[Matrix6<T>; N],
        ic: &[Matrix6<T>; N],
        out: &mut SMatrix<T, N, N>,
    ) {
        let mut bc: [Matrix6<T>; N] = core::array::from_fn(|i| coriolis_b(&inertias[i], &k.v[i]));
        self.accumulate(&mut bc);
        out.fill(T::zero());
        for i in 0..N {
            let a = ic[i] * k.s[i];
            let b = bc[i].tr_mul(&k.s[i]);
            let fi = ic[i] * k.sdot[i] + bc[i] * k.s[i];
            for j in 0..=i {
                if self.support[i][j] {
                    out[(i, j)] = a.dot(&k.sdot[j]) + b.dot(&k.s[j]);
                    if j != i {
                        out[(j, i)] = k.s[j].dot(&fi);
                    }
                }
            }
        }
    }

    /// Christoffel-consistent Coriolis matrix `C(q, q̇)` (`Ṁ = C + Cᵀ`).
    ///
    /// Errors: `Error::NonFinite` for non-finite `q` or `q̇`.
    pub fn coriolis_matrix_of(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        let k = self.kin(q, Some(qd))?;
        let inertias = self.spatial_inertias(&k);
        let ic = self.composite(&inertias);
        self.coriolis(&k, &inertias, &ic, out);
        Ok(())
    }
}
