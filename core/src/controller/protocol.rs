//! How [`Controller`] walks a tuple of levels of different dimensions.

use super::{LevelBooking, LevelFade, LevelLaw, LevelState};
use crate::hierarchy::{AsLevel, LevelSet};
use crate::Real;

/// The object-safe per-level interface through which [`Controller`] walks a
/// tuple of [`TaskLevel`]s of different dimensions.
pub trait ControlLevel<T: Real, Mdl: ?Sized, const N: usize>:
    LevelLaw<T, Mdl, N> + LevelBooking<T, N> + LevelState<T, N> + LevelFade<T, N>
{
}

impl<T: Real, Mdl: ?Sized, const N: usize, X> ControlLevel<T, Mdl, N> for X where
    X: LevelLaw<T, Mdl, N> + LevelBooking<T, N> + LevelState<T, N> + LevelFade<T, N> + ?Sized
{
}

/// A tuple `(L1, L2, …)` of up to [`MAX_LEVELS`](super::MAX_LEVELS)
/// [`TaskLevel`](super::TaskLevel)s, highest priority first: the levels of a
/// [`Controller`](super::Controller).
///
/// Sealed: it is implemented for such tuples and cannot be implemented
/// elsewhere; name it in bounds (`L: ControlLevels<f64, Model, N>`).
pub trait ControlLevels<T: Real, Mdl: ?Sized, const N: usize>: Walk<T, Mdl, N> {}

impl<T: Real, Mdl: ?Sized, const N: usize, X> ControlLevels<T, Mdl, N> for X where X: Walk<T, Mdl, N>
{}

/// The one walk over the levels of a tuple (crate-internal: this module is
/// private, so the trait cannot be named or implemented outside the crate).
pub trait Walk<T: Real, Mdl: ?Sized, const N: usize>: LevelSet<T, N> {
    /// Level `i` (0-based).
    fn control(&mut self, i: usize) -> Option<&mut dyn ControlLevel<T, Mdl, N>>;
    /// Level `i` (0-based), shared.
    fn control_ref(&self, i: usize) -> Option<&dyn ControlLevel<T, Mdl, N>>;

    /// `f(i, level)` for every level `i` (0-based), highest priority first,
    /// up to the first error, which is returned.
    #[inline(always)]
    fn try_each<E>(
        &mut self,
        mut f: impl FnMut(usize, &mut dyn ControlLevel<T, Mdl, N>) -> Result<(), E>,
    ) -> Result<(), E> {
        for i in 0..Self::COUNT {
            if let Some(l) = self.control(i) {
                f(i, l)?;
            }
        }
        Ok(())
    }

    /// `f(i, level)` for every level, highest priority first.
    #[inline(always)]
    fn each(&mut self, mut f: impl FnMut(usize, &mut dyn ControlLevel<T, Mdl, N>)) {
        for i in 0..Self::COUNT {
            if let Some(l) = self.control(i) {
                f(i, l);
            }
        }
    }

    /// `f(i, level)` for every level, shared, highest priority first.
    #[inline(always)]
    fn each_ref(&self, mut f: impl FnMut(usize, &dyn ControlLevel<T, Mdl, N>)) {
        for i in 0..Self::COUNT {
            if let Some(l) = self.control_ref(i) {
                f(i, l);
            }
        }
    }

    /// Whether `f` holds for some level.
    #[inline(always)]
    fn any(&self, mut f: impl FnMut(&dyn ControlLevel<T, Mdl, N>) -> bool) -> bool {
        (0..Self::COUNT).any(|i| self.control_ref(i).is_some_and(&mut f))
    }
}

macro_rules! control_levels_tuple {
    ($($name:ident $idx:tt),+) => {
        impl<T: Real, Mdl: ?Sized, const N: usize, $($name),+> Walk<T, Mdl, N> for ($($name,)+)
        where
            $($name: ControlLevel<T, Mdl, N> + AsLevel<T, N>),+
        {
            fn control(&mut self, i: usize) -> Option<&mut dyn ControlLevel<T, Mdl, N>> {
                match i {
                    $($idx => Some(&mut self.$idx),)+
                    _ => None,
                }
            }
            fn control_ref(&self, i: usize) -> Option<&dyn ControlLevel<T, Mdl, N>> {
                match i {
                    $($idx => Some(&self.$idx),)+
                    _ => None,
                }
            }
        }
    };
}

control_levels_tuple!(A 0);
control_levels_tuple!(A 0, B 1);
control_levels_tuple!(A 0, B 1, C 2);
control_levels_tuple!(A 0, B 1, C 2, D 3);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6);
control_levels_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6, H 7);
