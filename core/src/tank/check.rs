//! The tank's promises across one step, checked: a test oracle and a
//! runtime monitor.

use super::Tank;
use crate::Real;

impl<T: Real> Tank<T> {
    /// Checks the promises of the discrete-time tank across one step, from
    /// the energy `before` \[J\] the tank held at the start of it: the energy
    /// is finite and in `[0, E^max]`, and a tank that was at or above
    /// `E^min` still is. The last holds for [`Tank::plan`] followed by
    /// [`Tank::commit`] (the paper's booking); a measured booking
    /// ([`Tank::settle`]) may take a tank below `E^min`, so check it with
    /// `threshold = false`. A runtime monitor for firmware as much as a test
    /// oracle (the unit tests and the fuzz targets use it).
    pub fn check_step(&self, before: T, threshold: bool) -> Result<(), TankViolation<T>> {
        let (e, p) = (self.energy, &self.params);
        if !e.is_finite() {
            return Err(TankViolation::NonFinite);
        }
        if !(e >= T::zero() && e <= p.e_max) {
            return Err(TankViolation::OutOfRange {
                energy: e,
                e_max: p.e_max,
            });
        }
        if threshold && before >= p.e_min && e < p.e_min {
            return Err(TankViolation::BelowThreshold {
                before,
                energy: e,
                e_min: p.e_min,
            });
        }
        Ok(())
    }
}

/// A broken promise of a tank across one step ([`Tank::check_step`]); energies in J.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum TankViolation<T> {
    /// The energy is NaN or infinite.
    NonFinite,
    /// The energy is outside `[0, E^max]`.
    OutOfRange {
        /// `E` after the step.
        energy: T,
        /// `E^max`.
        e_max: T,
    },
    /// A tank at or above `E^min` fell below it.
    BelowThreshold {
        /// `E` before the step.
        before: T,
        /// `E` after the step.
        energy: T,
        /// `E^min`.
        e_min: T,
    },
}
