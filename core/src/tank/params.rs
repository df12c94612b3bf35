//! The validated parameters of a tank.

use crate::error::{Field, Site};
use crate::{Error, Real};

/// Validated tank parameters: `0 ≤ E_min < E_max`, `0 ≤ E_init ≤ E_max`,
/// `0 ≤ δ ≤ E_max − E_min`, all finite (energies in J).
///
/// The parameters do not know which level (or the global tank) they belong
/// to: the controller does, and names it in its errors.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TankParams<T> {
    pub(super) e_init: T,
    pub(super) e_min: T,
    pub(super) e_max: T,
    pub(super) ramp: T,
}

impl<T: Real> TankParams<T> {
    /// Validates the parameters of a tank.
    ///
    /// - `e_init` `E^init` \[J\]: initial energy, `0 ≤ E^init ≤ E^max`, else
    ///   [`Field::TankInit`];
    /// - `e_min` `E^min` \[J\]: clutch threshold of (15), `0 ≤ E^min < E^max`,
    ///   else [`Field::TankMin`];
    /// - `e_max` `E^max` \[J\]: valve limit of (21), finite and `> 0`, else
    ///   [`Field::TankMax`];
    /// - `ramp` `δ` \[J\]: width of the smooth clutch,
    ///   `0 ≤ δ ≤ E^max − E^min`, else [`Field::ClutchWidth`]. The clutch
    ///   reaches `β = 1` at `E^min + δ`; a wider ramp would keep `β < 1` even
    ///   with a full tank, so the level could never track the higher levels
    ///   fully (with `δ = 5 J` on the planar tanks of 0.01–0.5 J, `β` stays
    ///   below 4·10⁻⁴: levels 4 and 5 are switched off and the arm drifts into
    ///   an algorithmic singularity).
    ///
    /// Checked in the order `E^max`, `E^min`, `E^init`, `δ`; NaN and ±∞ fail
    /// the check of their own field. Errors are
    /// [`Error::InvalidParameter`] with [`Site::Part`]: the controller (or
    /// [`Error::at`]) names the level or the global tank.
    pub fn new(e_init: T, e_min: T, e_max: T, ramp: T) -> Result<Self, Error> {
        let zero = T::zero();
        let bad = |field| {
            Err(Error::InvalidParameter {
                site: Site::Part,
                field,
            })
        };
        if !(e_max.is_finite() && e_max > zero) {
            return bad(Field::TankMax);
        }
        if !(e_min.is_finite() && e_min >= zero && e_min < e_max) {
            return bad(Field::TankMin);
        }
        if !(e_init.is_finite() && e_init >= zero && e_init <= e_max) {
            return bad(Field::TankInit);
        }
        if !(ramp.is_finite() && ramp >= zero && ramp <= e_max - e_min) {
            return bad(Field::ClutchWidth);
        }
        Ok(Self {
            e_init,
            e_min,
            e_max,
            ramp,
        })
    }

    /// Initial energy `E^init` \[J\].
    pub fn e_init(&self) -> T {
        self.e_init
    }

    /// Clutch threshold `E^min` \[J\] of (15).
    pub fn e_min(&self) -> T {
        self.e_min
    }

    /// Valve limit `E^max` \[J\] of (21).
    pub fn e_max(&self) -> T {
        self.e_max
    }

    /// Width `δ` \[J\] of the smooth clutch ramp (0: the paper's switch).
    pub fn ramp(&self) -> T {
        self.ramp
    }
}
