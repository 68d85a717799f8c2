//! Deterministic, seedable pseudo-random numbers (SplitMix64), so that the eigensolver's start
//! vectors — and therefore its result — are the same for the same input on every machine.

/// SplitMix64 (Steele, Lea & Flood 2014): a counter-based generator; `at(i)` is a pure
/// function of `(seed, i)`.
#[derive(Clone, Copy, Debug)]
pub struct SplitMix64 {
    seed: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { seed }
    }

    /// The `i`-th 64-bit output.
    pub fn at(&self, i: u64) -> u64 {
        let mut z = self
            .seed
            .wrapping_add(i.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// The `i`-th output as a uniform number in [-1, 1).
    pub fn uniform_pm1(&self, i: u64) -> f64 {
        ((self.at(i) >> 11) as f64) * (2.0 / (1u64 << 53) as f64) - 1.0
    }
}
