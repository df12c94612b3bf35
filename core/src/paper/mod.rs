//! The paper's two set-ups as ready-made controllers (docs/experiments.md): the planar
//! 5-level simulation of Table I and the Justin-like 3-level experiment of
//! Sect. V-B, and a preset of the same kind for any 7-joint arm
//! ([`panda_controller`], the Franka Panda of `phic-urdf`). Every number
//! lives in the `Default` of the parameter structs;
//! the simulator overrides them from its scenario files, firmware uses them
//! as they are.

mod justin;
mod panda;
mod planar_arm;

pub use justin::*;
pub use panda::*;
pub use planar_arm::*;

use crate::controller::Policy;
use crate::error::Site;
use crate::tank::TankParams;
use crate::{Error, Real};

/// Which of the three controllers to build.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kind {
    /// Classical law (5)–(6).
    Classical,
    /// Local tanks on levels 2..r.
    LocalTanks,
    /// One global tank.
    GlobalTank,
}

impl Kind {
    /// The three controllers, in the order the simulator reports them.
    pub const ALL: [Kind; 3] = [Kind::Classical, Kind::LocalTanks, Kind::GlobalTank];
    /// Their names, in the same order (what [`Kind::name`] returns and
    /// [`str::parse`] accepts).
    pub const NAMES: [&'static str; 3] = ["classical", "local", "global"];

    /// The short name: `classical`, `local` or `global`.
    pub const fn name(self) -> &'static str {
        match self {
            Kind::Classical => "classical",
            Kind::LocalTanks => "local",
            Kind::GlobalTank => "global",
        }
    }
}

impl core::fmt::Display for Kind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A controller name that is none of [`Kind::NAMES`].
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnknownKind;

impl core::fmt::Display for UnknownKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("unknown controller (classical, local, global)")
    }
}

impl core::error::Error for UnknownKind {}

impl core::str::FromStr for Kind {
    type Err = UnknownKind;

    /// Parses [`Kind::name`]'s output.
    fn from_str(s: &str) -> Result<Self, UnknownKind> {
        Kind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or(UnknownKind)
    }
}

/// Tank parameters as plain numbers \[J\].
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TankSpec {
    /// `E^init`.
    pub init: f64,
    /// `E^min`.
    pub min: f64,
    /// `E^max`.
    pub max: f64,
}

impl TankSpec {
    /// The validated parameters with clutch ramp `ramp` \[J\] (errors:
    /// [`TankParams::new`], not yet placed on a level).
    pub fn params<T: Real>(&self, ramp: f64) -> Result<TankParams<T>, Error> {
        TankParams::new(c(self.init), c(self.min), c(self.max), c(ramp))
    }
}

/// A fade band for level 1 (docs/singularities.md §2, "Level 1"). Level 1
/// has no tank in the paper; one that may fade needs, as every fadeable
/// level, an anchor `x̂_1` that stays put while it is out, held by its drift
/// gain, and a tank that pays the kinetic energy it receives when it comes
/// back (its own under local tanks, the global one under the global tank).
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FirstLevelFade {
    /// `[c_off, c_on]` (relative conditioning, `0 < c_off < c_on ≤ 1`).
    pub band: [f64; 2],
    /// `K_P,1` \[1/s\] (per task coordinate).
    pub drift_gain: f64,
    /// Level 1's local tank (used under local tanks only).
    pub tank: TankSpec,
}

pub(super) fn c<T: Real>(v: f64) -> T {
    nalgebra::convert(v)
}

/// The fade band of the parameter sets as the level takes it.
pub(super) fn band<T: Real>(band: Option<[f64; 2]>) -> Option<(T, T)> {
    band.map(|[off, on]| (c(off), c(on)))
}

pub(super) fn policy<T: Real>(
    kind: Kind,
    global: &TankSpec,
    ramp: f64,
) -> Result<Policy<T>, Error> {
    Ok(match kind {
        Kind::Classical => Policy::Classical,
        Kind::LocalTanks => Policy::LocalTanks,
        Kind::GlobalTank => {
            Policy::GlobalTank(global.params(ramp).map_err(|e| e.at(Site::GlobalTank))?)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::{Kind, UnknownKind};

    #[test]
    fn kind_names_round_trip_and_unknown_names_are_refused() {
        for (k, name) in Kind::ALL.iter().zip(Kind::NAMES) {
            assert_eq!(k.name(), name);
            assert_eq!(name.parse::<Kind>(), Ok(*k));
            let mut buf = heapless::String::<16>::new();
            core::fmt::write(&mut buf, format_args!("{k}")).ok();
            assert_eq!(buf.as_str(), name);
        }
        for bad in ["", "Local", "local ", "tanks"] {
            assert_eq!(bad.parse::<Kind>(), Err(UnknownKind));
        }
    }
}
