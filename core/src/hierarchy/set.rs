//! The levels of a hierarchy as a tuple.

use super::{Level, LevelOps};
use crate::Real;

/// Something that holds a hierarchy [`Level`] (a level itself, or a
/// controller level wrapping one).
pub trait AsLevel<T: Real, const N: usize> {
    /// Task dimension `m_i`, known at compile time.
    const DIM: usize;
    /// The level as the recursion sees it.
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N>;
}

impl<T: Real, const N: usize, const M: usize> AsLevel<T, N> for Level<T, N, M> {
    const DIM: usize = M;
    fn as_level(&mut self) -> &mut dyn LevelOps<T, N> {
        self
    }
}

/// An ordered set of levels, highest priority first: a tuple `(L1, L2, …)` of
/// up to eight [`Level`]s, or of controller levels
/// ([`TaskLevel`](crate::controller::TaskLevel)), which hold one each.
///
/// Sealed: implemented for those tuples only (its method returns a
/// crate-internal per-level view), so it can be named in bounds but not
/// implemented outside the crate.
pub trait LevelSet<T: Real, const N: usize> {
    /// Number of levels `r`.
    const COUNT: usize;
    /// Sum of the task dimensions `Σ m_i`.
    const DIM: usize;
    /// Level `i` (0-based), `None` past the end.
    fn level(&mut self, i: usize) -> Option<&mut dyn LevelOps<T, N>>;
}

macro_rules! level_set_tuple {
    ($count:expr; $($name:ident $idx:tt),+) => {
        impl<T: Real, const N: usize, $($name: AsLevel<T, N>),+> LevelSet<T, N> for ($($name,)+) {
            const COUNT: usize = $count;
            const DIM: usize = 0 $(+ $name::DIM)+;
            fn level(&mut self, i: usize) -> Option<&mut dyn LevelOps<T, N>> {
                match i {
                    $($idx => Some(self.$idx.as_level()),)+
                    _ => None,
                }
            }
        }
    };
}

level_set_tuple!(1; A 0);
level_set_tuple!(2; A 0, B 1);
level_set_tuple!(3; A 0, B 1, C 2);
level_set_tuple!(4; A 0, B 1, C 2, D 3);
level_set_tuple!(5; A 0, B 1, C 2, D 3, E 4);
level_set_tuple!(6; A 0, B 1, C 2, D 3, E 4, F 5);
level_set_tuple!(7; A 0, B 1, C 2, D 3, E 4, F 5, G 6);
level_set_tuple!(8; A 0, B 1, C 2, D 3, E 4, F 5, G 6, H 7);
