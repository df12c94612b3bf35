//! Compact spatial algebra for the tree algorithms (world coordinates,
//! Plücker coordinates at the world origin, see [`super::tree`]).
//!
//! - [`Sv`]: a spatial vector as its two 3-vectors, motion `v = (ω, v_O)` or
//!   force `f = (n_O, f)` (angular part `a`, linear part `l`);
//! - [`Sym3`]: a symmetric 3×3 matrix by its upper triangle (6 numbers);
//! - [`Inertia`]: a spatial inertia at the world origin by its 10 independent
//!   numbers, `I = [[J, [h]×], [[h]×ᵀ, m 1]]` with mass `m`, first moment
//!   `h = m c` and rotational inertia `J` about the origin. Sums of body
//!   inertias (composite inertias) keep this form, so no 6×6 matrix is ever
//!   formed.

use core::ops::AddAssign;

use nalgebra::{Matrix3, Vector3};

use crate::Real;

/// A spatial vector: angular part `a` (`ω` or `n_O`), linear part `l` (`v_O` or `f`).
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Sv<T: Real> {
    /// Angular part (rad/s, or N·m about the world origin).
    pub a: Vector3<T>,
    /// Linear part (m/s of the body point at the world origin, or N).
    pub l: Vector3<T>,
}

impl<T: Real> Sv<T> {
    /// The zero vector.
    pub fn zero() -> Self {
        Self {
            a: Vector3::zeros(),
            l: Vector3::zeros(),
        }
    }

    /// `uᵀ v = u_a · v_a + u_l · v_l` (a motion paired with a force, or two
    /// motion subspace columns in the mass-matrix sums).
    pub fn dot(&self, o: &Self) -> T {
        self.a.dot(&o.a) + self.l.dot(&o.l)
    }

    /// `self + o · k`.
    pub fn add_scaled(&self, o: &Self, k: T) -> Self {
        Self {
            a: self.a + o.a * k,
            l: self.l + o.l * k,
        }
    }

    /// Motion cross product `v ×ₘ u = (ω × u_a, v_O × u_a + ω × u_l)`.
    pub fn cross_motion(&self, u: &Self) -> Self {
        Self {
            a: self.a.cross(&u.a),
            l: self.l.cross(&u.a) + self.a.cross(&u.l),
        }
    }

    /// Force cross product `v ×* f = (ω × n + v_O × f, ω × f)`.
    pub fn cross_force(&self, f: &Self) -> Self {
        Self {
            a: self.a.cross(&f.a) + self.l.cross(&f.l),
            l: self.a.cross(&f.l),
        }
    }
}

impl<T: Real> AddAssign<&Self> for Sv<T> {
    fn add_assign(&mut self, o: &Self) {
        self.a += o.a;
        self.l += o.l;
    }
}

/// A symmetric 3×3 matrix by its upper triangle.
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Sym3<T: Real> {
    pub xx: T,
    pub yy: T,
    pub zz: T,
    pub xy: T,
    pub xz: T,
    pub yz: T,
}

impl<T: Real> Sym3<T> {
    /// The zero matrix.
    pub fn zero() -> Self {
        let z = T::zero();
        Self {
            xx: z,
            yy: z,
            zz: z,
            xy: z,
            xz: z,
            yz: z,
        }
    }

    /// The upper triangle of `m` (the lower one is not read).
    pub fn from_upper(m: &Matrix3<T>) -> Self {
        Self {
            xx: m.m11,
            yy: m.m22,
            zz: m.m33,
            xy: m.m12,
            xz: m.m13,
            yz: m.m23,
        }
    }

    /// `S + Sᵀ` of a general matrix `m`.
    pub fn sym_part2(m: &Matrix3<T>) -> Self {
        Self {
            xx: m.m11 + m.m11,
            yy: m.m22 + m.m22,
            zz: m.m33 + m.m33,
            xy: m.m12 + m.m21,
            xz: m.m13 + m.m31,
            yz: m.m23 + m.m32,
        }
    }

    /// The full matrix.
    #[cfg(test)]
    pub fn full(&self) -> Matrix3<T> {
        Matrix3::new(
            self.xx, self.xy, self.xz, self.xy, self.yy, self.yz, self.xz, self.yz, self.zz,
        )
    }

    /// `S v`.
    pub fn mul(&self, v: &Vector3<T>) -> Vector3<T> {
        Vector3::new(
            self.xx * v.x + self.xy * v.y + self.xz * v.z,
            self.xy * v.x + self.yy * v.y + self.yz * v.z,
            self.xz * v.x + self.yz * v.y + self.zz * v.z,
        )
    }

    /// `R S Rᵀ` (45 multiply-adds: `a_j = S r_j` for the rows `r_j` of `R`,
    /// then `(R S Rᵀ)_ij = r_i · a_j` on the upper triangle).
    pub fn rotated(&self, r: &Matrix3<T>) -> Self {
        let r0 = Vector3::new(r.m11, r.m12, r.m13);
        let r1 = Vector3::new(r.m21, r.m22, r.m23);
        let r2 = Vector3::new(r.m31, r.m32, r.m33);
        let (a0, a1, a2) = (self.mul(&r0), self.mul(&r1), self.mul(&r2));
        Self {
            xx: r0.dot(&a0),
            yy: r1.dot(&a1),
            zz: r2.dot(&a2),
            xy: r0.dot(&a1),
            xz: r0.dot(&a2),
            yz: r1.dot(&a2),
        }
    }

    /// `S + d 1 − sym(u wᵀ)`, where `sym(u wᵀ)` has the entries `u_i w_j` on
    /// the upper triangle (symmetric when `w ∥ u`, as for `h cᵀ = m c cᵀ`).
    pub fn add_diag_sub_outer(&self, d: T, u: &Vector3<T>, w: &Vector3<T>) -> Self {
        Self {
            xx: self.xx + d - u.x * w.x,
            yy: self.yy + d - u.y * w.y,
            zz: self.zz + d - u.z * w.z,
            xy: self.xy - u.x * w.y,
            xz: self.xz - u.x * w.z,
            yz: self.yz - u.y * w.z,
        }
    }
}

impl<T: Real> AddAssign<&Self> for Sym3<T> {
    fn add_assign(&mut self, o: &Self) {
        self.xx += o.xx;
        self.yy += o.yy;
        self.zz += o.zz;
        self.xy += o.xy;
        self.xz += o.xz;
        self.yz += o.yz;
    }
}

/// A spatial inertia at the world origin, `I = [[J, [h]×], [[h]×ᵀ, m 1]]`:
/// mass `m` (kg), first moment `h = m c` (kg·m, `c` the centre of mass) and
/// rotational inertia `J = R I_c Rᵀ + m [c]×[c]×ᵀ` about the origin (kg·m²).
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Inertia<T: Real> {
    pub m: T,
    pub h: Vector3<T>,
    pub j: Sym3<T>,
}

impl<T: Real> Inertia<T> {
    /// The zero inertia.
    pub fn zero() -> Self {
        Self {
            m: T::zero(),
            h: Vector3::zeros(),
            j: Sym3::zero(),
        }
    }

    /// The inertia of a body of mass `m`, centre of mass `c` (world) and
    /// rotational inertia `ic` about `c` (world axes):
    /// `J = I_c + m [c]×[c]×ᵀ = I_c + (h · c) 1 − h cᵀ`.
    pub fn of_body(m: T, c: &Vector3<T>, ic: &Sym3<T>) -> Self {
        let h = c * m;
        Self {
            m,
            h,
            j: ic.add_diag_sub_outer(h.dot(c), &h, c),
        }
    }

    /// `I v = (J ω + h × v_O, m v_O + ω × h)`.
    pub fn apply(&self, v: &Sv<T>) -> Sv<T> {
        Sv {
            a: self.j.mul(&v.a) + self.h.cross(&v.l),
            l: v.l * self.m + v.a.cross(&self.h),
        }
    }
}

impl<T: Real> AddAssign<&Self> for Inertia<T> {
    fn add_assign(&mut self, o: &Self) {
        self.m += o.m;
        self.h += o.h;
        self.j += &o.j;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::{Matrix6, Rotation3, Vector6};

    fn six(v: &Sv<f64>) -> Vector6<f64> {
        Vector6::new(v.a.x, v.a.y, v.a.z, v.l.x, v.l.y, v.l.z)
    }

    fn sv(a: [f64; 3], l: [f64; 3]) -> Sv<f64> {
        Sv {
            a: Vector3::from(a),
            l: Vector3::from(l),
        }
    }

    /// The compact forms against the 6×6 matrices they stand for.
    #[test]
    fn compact_forms_match_matrices() {
        let r = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let ic = Sym3::from_upper(&Matrix3::new(
            0.3, 0.01, -0.02, 0.0, 0.2, 0.03, 0.0, 0.0, 0.25,
        ));
        assert_eq!(ic.full(), ic.full().transpose());
        let ic_w = ic.rotated(&r);
        let full = r * ic.full() * r.transpose();
        assert!((ic_w.full() - full).amax() < 1e-15);
        let c = Vector3::new(0.4, -0.2, 0.7);
        let m = 2.5;
        let i = Inertia::of_body(m, &c, &ic_w);
        let cx = c.cross_matrix();
        let mut i6 = Matrix6::zeros();
        i6.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(full + cx * cx.transpose() * m));
        i6.fixed_view_mut::<3, 3>(0, 3).copy_from(&(cx * m));
        i6.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(cx.transpose() * m));
        i6.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * m));
        let v = sv([0.3, -0.7, 1.1], [0.2, 0.5, -0.4]);
        let u = sv([-0.6, 0.1, 0.8], [1.0, -0.3, 0.2]);
        assert!((six(&i.apply(&v)) - i6 * six(&v)).amax() < 1e-14);
        // v ×ₘ u and v ×* f as the matrices [[W, 0], [V, W]] and [[W, V], [0, W]].
        let (w, vo) = (v.a.cross_matrix(), v.l.cross_matrix());
        let mut xm = Matrix6::zeros();
        xm.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
        xm.fixed_view_mut::<3, 3>(3, 0).copy_from(&vo);
        xm.fixed_view_mut::<3, 3>(3, 3).copy_from(&w);
        let xf = -xm.transpose();
        assert!((six(&v.cross_motion(&u)) - xm * six(&u)).amax() < 1e-15);
        assert!((six(&v.cross_force(&u)) - xf * six(&u)).amax() < 1e-15);
        assert!((v.dot(&u) - six(&v).dot(&six(&u))).abs() < 1e-15);
        let mut s = v;
        s += &u;
        assert_eq!(six(&s), six(&v) + six(&u));
        assert_eq!(six(&v.add_scaled(&u, 2.0)), six(&v) + six(&u) * 2.0);
        let mut sum = Inertia::zero();
        sum += &i;
        sum += &i;
        assert!((six(&sum.apply(&v)) - i6 * six(&v) * 2.0).amax() < 1e-14);
        let y = Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0);
        assert_eq!(Sym3::sym_part2(&y).full(), y + y.transpose());
    }
}
