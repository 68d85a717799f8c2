//! The trainer's and sampler's random numbers: SplitMix64 outputs by index, so a run's whole
//! random state is `(seed, counter)` — saved in a checkpoint, a resumed run draws the same numbers.

use crate::util::rng::SplitMix64;

/// A seeded stream of uniform and Gaussian numbers.
#[derive(Clone, Debug)]
pub struct Rng {
    gen: SplitMix64,
    /// How many 64-bit outputs were drawn.
    pub counter: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            gen: SplitMix64::new(seed),
            counter: 0,
        }
    }
    /// Continues a stream at `counter`.
    pub fn resume(seed: u64, counter: u64) -> Self {
        Self {
            gen: SplitMix64::new(seed),
            counter,
        }
    }
    pub fn next_u64(&mut self) -> u64 {
        let v = self.gen.at(self.counter);
        self.counter += 1;
        v
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform integer in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    }
    /// Standard normal (Box–Muller; two draws per number, no cached state).
    pub fn gaussian(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
