//! [`RobotModel`] for the kinematic tree, and forward dynamics.
//!
//! [`RobotModel::dynamics`] shares one kinematic pass and one set of subtree
//! sums between `M` ([`super::crba`]), `C` ([`super::coriolis`]) and `g`
//! ([`super::gravity`]):
//!
//! 1. forward recursion: pose, `S_i`, `v_i`, `Ṡ_i` of every body
//!    (`KinematicTree::links`);
//! 2. per body the compact terms `BodyTerms` (spatial inertia `m, h, J`,
//!    momentum `(n, f)`, the symmetric block `P`: 22 numbers), summed in place
//!    over the subtrees;
//! 3. per body `i` the vectors `a_i = I^C_i S_i`, `b_i`, `I^C_i Ṡ_i + B^C_i S_i`
//!    and `g_i`, then for each ancestor `j ⪯ i` the entries `M_ij = M_ji`,
//!    `C_ij`, `C_ji` (6-dot products).
//!
//! Work arrays: one `Link` (30 numbers) and one `BodyTerms` per body, no
//! 6×6 matrices (about 3.5 KB for `N = 17` in `f32`). Forward dynamics solves
//!
//! ```text
//! q̈ = M(q)⁻¹ ( τ + τ_ext − C(q, q̇) q̇ − g(q) )
//! ```
//!
//! by a Cholesky factorisation of `M`.

use nalgebra::{SMatrix, SVector};

use super::coriolis::BodyTerms;
use super::tree::{KinematicTree, Link};
use super::{Dynamics, FrameId, Pass, RobotModel};
use crate::error::Quantity;
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> RobotModel<T, N> for KinematicTree<T, N, F> {
    fn mass_matrix(&self, q: &SVector<T, N>, out: &mut SMatrix<T, N, N>) -> Result<(), Error> {
        self.crba_mass_matrix(q, out)?;
        finite(out.as_slice().iter(), Quantity::MassMatrix)
    }

    fn coriolis_matrix(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut SMatrix<T, N, N>,
    ) -> Result<(), Error> {
        self.coriolis_matrix_of(q, qd, out)?;
        finite(out.as_slice().iter(), Quantity::Coriolis)
    }

    fn gravity(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error> {
        self.gravity_torque(q, out)?;
        finite(out.as_slice().iter(), Quantity::Gravity)
    }

    fn potential_energy(&self, q: &SVector<T, N>) -> Result<T, Error> {
        let u = self.gravity_potential(q)?;
        finite(core::iter::once(&u), Quantity::Gravity)?;
        Ok(u)
    }

    fn dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
    ) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.dynamics_from_links(q, qd, out, &mut links)
    }

    /// Hands `then` the links of the pass that gave `M`, `C`, `g`, `U`. Out
    /// of line, so that the links leave the stack with it and do not stay
    /// in the caller's frame for the rest of the cycle.
    #[inline(never)]
    fn dynamics_with(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
        then: &mut dyn FnMut(&Pass<'_, T, N>) -> Result<(), Error>,
    ) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.dynamics_from_links(q, qd, out, &mut links)?;
        then(&Pass::with_links(q, qd, &links, self.address()))
    }
}

/// `m[(r, c)] = v` (nothing out of range).
fn set<T: Real, const N: usize>(m: &mut SMatrix<T, N, N>, r: usize, c: usize, v: T) {
    if let Some(x) = m.get_mut((r, c)) {
        *x = v;
    }
}

/// `Ok` if every value is finite, else `Error::NonFinite(quantity)` (finite but
/// huge inputs can overflow; no NaN or infinity ever leaves the model).
pub(crate) fn finite<'a, T: Real>(
    values: impl Iterator<Item = &'a T>,
    quantity: Quantity,
) -> Result<(), Error> {
    if crate::linalg::all_finite(values) {
        Ok(())
    } else {
        Err(Error::NonFinite(quantity))
    }
}

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// Forward dynamics `q̈ = M⁻¹ (τ + τ_ext − C q̇ − g)` (rad/s², m/s²) into
    /// `qdd`.
    ///
    /// Like every model computation it writes its result into an
    /// out-parameter (the last argument) and returns only success, so a
    /// misplaced `&mut` cannot be taken for an input.
    ///
    /// Errors: `Error::NonFinite` for non-finite `q`, `q̇`;
    /// `Error::NonFinite(Quantity::Torque)` for non-finite `τ`, `τ_ext`;
    /// `Error::MassMatrixNotPositiveDefinite` when the Cholesky factorisation
    /// fails or its solution is not finite. On error `qdd` is unchanged.
    pub fn forward_dynamics(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        tau: &SVector<T, N>,
        tau_ext: &SVector<T, N>,
        qdd: &mut SVector<T, N>,
    ) -> Result<(), Error> {
        if !tau.iter().chain(tau_ext.iter()).all(|x| x.is_finite()) {
            return Err(Error::NonFinite(crate::error::Quantity::Torque));
        }
        let mut d = Dynamics::default();
        self.dynamics(q, qd, &mut d)?;
        let rhs = tau + tau_ext - d.coriolis * qd - d.gravity;
        let chol = d
            .mass
            .cholesky()
            .ok_or(Error::MassMatrixNotPositiveDefinite)?;
        let a = chol.solve(&rhs);
        if a.iter().all(|x| x.is_finite()) {
            *qdd = a;
            Ok(())
        } else {
            Err(Error::MassMatrixNotPositiveDefinite)
        }
    }

    /// One cycle's model terms at once: `M`, `C`, `g` and, for each of the `K`
    /// frames `frames[k]`, the world-aligned Jacobian `jac[k]` and its time
    /// derivative `jac_dot[k]` (see [`crate::model::FrameKinematics`]), sharing a
    /// single kinematic pass.
    ///
    /// Errors: as [`RobotModel::dynamics`] and
    /// [`crate::model::FrameKinematics::frame_jacobian`].
    pub fn dynamics_and_jacobians<const K: usize>(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
        frames: &[FrameId; K],
        jac: &mut [SMatrix<T, 6, N>; K],
        jac_dot: &mut [SMatrix<T, 6, N>; K],
    ) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.dynamics_from_links(q, qd, out, &mut links)?;
        for ((f, j), jd) in frames.iter().zip(jac.iter_mut()).zip(jac_dot.iter_mut()) {
            self.frame_from(&links, *f, j, Some(&mut *jd))?;
            finite(
                j.as_slice().iter().chain(jd.as_slice().iter()),
                Quantity::Jacobian,
            )?;
        }
        Ok(())
    }

    /// Steps 1–3 of the module documentation: the forward pass into `links`,
    /// then `M`, `C`, `g`, `U` from it into `out`, checked finite.
    fn dynamics_from_links(
        &self,
        q: &SVector<T, N>,
        qd: &SVector<T, N>,
        out: &mut Dynamics<T, N>,
        links: &mut [Link<T>; N],
    ) -> Result<(), Error> {
        self.links(q, Some(qd), links)?;
        out.potential = self.joint_space(
            links,
            Some(&mut out.mass),
            Some(&mut out.coriolis),
            Some(&mut out.gravity),
        );
        out.check_finite()
    }

    /// Steps 2 and 3 of the module documentation from the links of step 1
    /// (with velocities if `coriolis` is wanted): writes whichever of `M`,
    /// `C`, `g` is given, and returns the potential energy of gravity
    /// `U = −g_vecᵀ Σ_b h_b` \[J\] (`h_b = m_b c_b`, the bodies' world first
    /// moments; [`super::gravity`]).
    pub(crate) fn joint_space(
        &self,
        links: &[Link<T>; N],
        mut mass: Option<&mut SMatrix<T, N, N>>,
        mut coriolis: Option<&mut SMatrix<T, N, N>>,
        mut gravity: Option<&mut SVector<T, N>>,
    ) -> T {
        let moving = coriolis.is_some();
        let pairs = moving || mass.is_some();
        let mut terms = [BodyTerms::zero(); N];
        for ((t, l), b) in terms.iter_mut().zip(links.iter()).zip(self.bodies.iter()) {
            if !pairs {
                // g alone needs only the mass and the first moment.
                t.inertia.m = b.mass;
                t.inertia.h = (l.pos + l.rot * b.com) * b.mass;
                continue;
            }
            let inertia = Self::body_inertia(b, l);
            if moving {
                BodyTerms::moving(inertia, &l.v, t);
            } else {
                t.inertia = inertia;
            }
        }
        let moment = terms
            .iter()
            .fold(nalgebra::Vector3::zeros(), |h, t| h + t.inertia.h);
        let potential = -moment.dot(&self.gravity);
        self.accumulate(&mut terms);
        if let Some(m) = mass.as_deref_mut() {
            m.as_mut_slice().fill(T::zero());
        }
        if let Some(c) = coriolis.as_deref_mut() {
            c.as_mut_slice().fill(T::zero());
        }
        for (i, (t, l)) in terms.iter().zip(links.iter()).enumerate() {
            if let Some(g) = gravity.as_deref_mut().and_then(|g| g.get_mut(i)) {
                *g = self.gravity_entry(&t.inertia, &l.s);
            }
            if !pairs {
                continue;
            }
            let a = t.inertia.apply(&l.s);
            let cv = moving.then(|| t.coriolis_vectors(&l.s, &l.sdot));
            for j in self.ancestors(i) {
                let Some(lj) = links.get(j) else {
                    continue;
                };
                if let Some(m) = mass.as_deref_mut() {
                    let mij = lj.s.dot(&a);
                    set(m, i, j, mij);
                    set(m, j, i, mij);
                }
                if let (Some(c), Some((b, fi))) = (coriolis.as_deref_mut(), cv.as_ref()) {
                    set(c, i, j, a.dot(&lj.sdot) + b.dot(&lj.s.a));
                    if j != i {
                        set(c, j, i, lj.s.dot(fi));
                    }
                }
            }
        }
        potential
    }
}
