//! Gravity torque `g(q) = ∂U/∂q = −Σ_b J_{com,b}ᵀ m_b g_vec`, and the
//! potential energy `U(q) = −Σ_b m_b g_vecᵀ c_b = −g_vecᵀ Σ_b h_b` \[J\] (zero
//! with every centre of mass at the world origin's height).
//!
//! The gravity force on body `b` is, as a spatial force at the world origin,
//! `W_b = (c_b × m_b g_vec, m_b g_vec) = (h_b × g_vec, m_b g_vec)` (`c_b` the
//! world centre of mass, `h_b = m_b c_b` the first moment), and joint `i`
//! moves `c_b` with velocity `v_O + ω × c_b` per unit rate, so
//!
//! ```text
//! g_i = −S_iᵀ W^C_i = −( ω_i · (h^C_i × g_vec) + m^C_i (v_{O,i} · g_vec) ),
//! ```
//!
//! with the subtree mass `m^C_i` and first moment `h^C_i` read off the
//! composite inertia that the mass matrix uses anyway (see [`super::crba`]).
//!
//! Units: N·m (revolute), N (prismatic).

use nalgebra::SVector;

use super::spatial::{Inertia, Sv};
use super::tree::{KinematicTree, Link};
use crate::{Error, Real};

impl<T: Real, const N: usize, const F: usize> KinematicTree<T, N, F> {
    /// `g_i = −(ω_i · (h^C_i × g_vec) + m^C_i (v_{O,i} · g_vec))` for the joint
    /// motion `s = S_i` and the composite inertia `ic = I^C_i`.
    pub(crate) fn gravity_entry(&self, ic: &Inertia<T>, s: &Sv<T>) -> T {
        -(s.a.dot(&ic.h.cross(&self.gravity)) + s.l.dot(&self.gravity) * ic.m)
    }

    /// Gravity torque `g(q)` (N·m / N).
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn gravity_torque(&self, q: &SVector<T, N>, out: &mut SVector<T, N>) -> Result<(), Error> {
        let mut links = [Link::zero(); N];
        self.links(q, None, &mut links)?;
        self.joint_space(&links, None, None, Some(out));
        Ok(())
    }

    /// Potential energy of gravity `U(q) = −g_vecᵀ Σ_b m_b c_b` \[J\]
    /// (`∂U/∂q = g(q)`).
    ///
    /// Errors: `Error::NonFinite(Quantity::Position)` for a non-finite `q`.
    pub fn gravity_potential(&self, q: &SVector<T, N>) -> Result<T, Error> {
        let mut links = [Link::zero(); N];
        self.links(q, None, &mut links)?;
        Ok(self.joint_space(&links, None, None, None))
    }
}
