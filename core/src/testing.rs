//! Reproducible random draws for tests and random campaigns (feature
//! `testing`; always compiled for the crate's own unit tests).
//!
//! One generator serves the core's unit and integration tests, the
//! end-to-end tests and the simulator's campaigns, so a seed names the same
//! draws everywhere. The controller never uses it.

/// SplitMix64 (Steele, Lea & Flood 2014): a 64-bit generator without a
/// dependency, good enough for drawing test parameters and states.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed (any `u64`; nearby seeds give unrelated
    /// streams).
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` (53 random bits).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in `[-a, a)`.
    pub fn sym(&mut self, a: f64) -> f64 {
        self.uniform(-a, a)
    }

    /// Uniform in `0..n` (`0` when `n` is `0`).
    pub fn index(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

#[cfg(test)]
mod tests {
    use super::Rng;

    /// The draws stay in their ranges and a seed names one stream.
    #[test]
    fn draws_are_in_range_and_reproducible() {
        let mut a = Rng::new(5);
        let mut b = Rng::new(5);
        for _ in 0..1000 {
            let u = a.unit();
            assert!((0.0..1.0).contains(&u));
            assert_eq!(u.to_bits(), b.unit().to_bits());
            let s = a.sym(2.0);
            assert!((-2.0..2.0).contains(&s));
            assert!(a.index(7) < 7);
            b.sym(2.0);
            b.index(7);
        }
        assert_eq!(a.index(0), 0);
        assert_ne!(Rng::new(5).next_u64(), Rng::new(6).next_u64());
    }
}
