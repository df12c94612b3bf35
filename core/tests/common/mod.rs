//! Helpers shared by the core's integration tests.

/// A small deterministic generator (a 64-bit LCG): reproducible draws
/// without a dependency.
pub struct Lcg(pub u64);

impl Lcg {
    /// A draw uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}
