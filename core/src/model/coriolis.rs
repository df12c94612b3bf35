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
//! ## Compact form of `B`
//!
//! With `I = [[J, [h]×], [[h]×ᵀ, m 1]]` (see [`super::crba`]),
//! `v = (ω, u)` (`u = v_O`), `X = (v×*) I` and the momentum
//! `I v = (n, f) = (J ω + h × u, m u + ω × h)`, the blocks of `X + Xᵀ` are
//!
//! ```text
//! upper left:   P = Y + Yᵀ − h uᵀ − u hᵀ + 2 (u · h) 1,     Y = [ω]× J
//! off-diagonal: X₁₂ + X₂₁ᵀ = [ω]×[h]× − [h]×[ω]× + m [u]× = [ω × h + m u]× = [f]×
//! lower right:  m ([ω]× + [ω]×ᵀ) = 0
//! ```
//!
//! and `(n, f)×̄ = [[−[n]×, −[f]×], [−[f]×, 0]]`, so the off-diagonal `[f]×`
//! cancels in the upper right block:
//!
//! ```text
//! B = [[ ½ (P − [n]×),  0 ],
//!      [ −[f]×,         0 ]].
//! ```
//!
//! `B` is linear in the pair `(P, I v)`, so the composite `B^C_i` is the same
//! expression in the subtree sums `P^C_i` (symmetric, 6 numbers) and
//! `(n, f)^C_i` (the subtree momentum, 6 numbers). For joint `i` with
//! `S_i = (ω_s, u_s)`:
//!
//! ```text
//! B^C_i S_i   = ( ½ (P ω_s − n × ω_s),  ω_s × f ),
//! B^Cᵀ_i S_i  = ( ½ (P ω_s + n × ω_s) + f × u_s,  0 ),
//! C_ij = a_i · Ṡ_j + b_i · ω_j,    a_i = I^C_i S_i,   b_i = ½ (P ω_s + n × ω_s) + f × u_s,
//! C_ji = S_j · (I^C_i Ṡ_i + B^C_i S_i).
//! ```
//!
//! Units: those of `M` per second.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::spatial::{Inertia, Sv, Sym3};
use super::tree::{KinematicTree, Link};
use crate::{Error, Real};

/// The per-body (after the subtree sums: per-subtree) terms of `M`, `C` and
/// `g`: the spatial inertia, the momentum `(n, f) = I v` and the symmetric
/// block `P` of `X + Xᵀ` (see the module documentation): 22 numbers.
#[derive(Copy, Clone, Debug)]
pub(crate) struct BodyTerms<T: Real> {
    pub inertia: Inertia<T>,
    pub momentum: Sv<T>,
    pub p: Sym3<T>,
}

impl<T: Real> BodyTerms<T> {
    /// Zero terms.
    pub fn zero() -> Self {
        Self {
            inertia: Inertia::zero(),
            momentum: Sv::zero(),
            p: Sym3::zero(),
        }
    }

    /// The terms (into `out`) of a body of inertia `inertia` moving with velocity `v`:
    /// `(n, f) = I v`, `P = Y + Yᵀ − h uᵀ − u hᵀ + 2 (u · h) 1`, `Y = [ω]× J`.
    pub fn moving(inertia: Inertia<T>, v: &Sv<T>, out: &mut Self) {
        let momentum = inertia.apply(v);
        let (w, u, h, j) = (&v.a, &v.l, &inertia.h, &inertia.j);
        let y = Matrix3::from_columns(&[
            w.cross(&Vector3::new(j.xx, j.xy, j.xz)),
            w.cross(&Vector3::new(j.xy, j.yy, j.yz)),
            w.cross(&Vector3::new(j.xz, j.yz, j.zz)),
        ]);
        let uh = u.dot(h);
        let d = uh + uh;
        let s = Sym3::sym_part2(&y);
        let p = Sym3 {
            xx: s.xx + d - (h.x * u.x + u.x * h.x),
            yy: s.yy + d - (h.y * u.y + u.y * h.y),
            zz: s.zz + d - (h.z * u.z + u.z * h.z),
            xy: s.xy - (h.x * u.y + u.x * h.y),
            xz: s.xz - (h.x * u.z + u.x * h.z),
            yz: s.yz - (h.y * u.z + u.y * h.z),
        };
        *out = Self {
            inertia,
            momentum,
            p,
        };
    }

    /// For joint motion `s = S_i` and `sdot = Ṡ_i` of the subtree these
    /// (composite) terms belong to: `b_i` (the angular part of `B^Cᵀ_i S_i`,
    /// whose linear part vanishes) and `I^C_i Ṡ_i + B^C_i S_i`.
    pub fn coriolis_vectors(&self, s: &Sv<T>, sdot: &Sv<T>) -> (Vector3<T>, Sv<T>) {
        let half = nalgebra::convert::<f64, T>(0.5);
        let (n, f) = (&self.momentum.a, &self.momentum.l);
        let pw = self.p.mul(&s.a);
        let nw = n.cross(&s.a);
        let b = (pw + nw) * half + f.cross(&s.l);
        let ia = self.inertia.apply(sdot);
        let fi = Sv {
            a: ia.a + (pw - nw) * half,
            l: ia.l + s.a.cross(f),
        };
        (b, fi)
    }
}

impl<T: Real> core::ops::AddAssign<&Self> for BodyTerms<T> {
    fn add_assign(&mut self, o: &Self) {
        self.inertia += &o.inertia;
        self.momentum += &o.momentum;
        self.p += &o.p;
    }
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Christoffel-consistent Coriolis matrix `C(q, q̇)` (`Ṁ = C + Cᵀ`).
    ///
    /// Errors: `Error::NonFinite` for non-finite `q` or `q̇`.
    pub fn coriolis_matrix_of(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.links(q, Some(qd), &mut links)?;
        self.joint_space(&links, None, Some(out), None);
        Ok(())
    }
}
