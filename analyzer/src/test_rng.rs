//! The unit tests' deterministic generator: SplitMix64 with Box–Muller
//! normals (one copy for the fit and statistics tests).

use crate::bench::synth::SplitMix64;

/// SplitMix64 (the library's, [`SplitMix64`]) with midpoint uniforms and
/// Box–Muller normals.
pub(crate) struct Rng(SplitMix64);

impl Rng {
    /// A generator from a seed.
    pub(crate) fn new(seed: u64) -> Self {
        Rng(SplitMix64::new(seed))
    }
    /// The next 64 random bits.
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in (0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal.
    pub(crate) fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
