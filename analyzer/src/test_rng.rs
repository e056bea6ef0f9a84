//! The unit tests' deterministic generator: the testkit's SplitMix64 with
//! midpoint uniforms and Box–Muller normals
//! ([`grainflow_testkit::rng::MidpointRng`]), one copy for the fit and
//! statistics tests, its draws as methods.

use grainflow_testkit::rng::{MidpointRng, Random};

/// [`MidpointRng`] with its draws as inherent methods.
pub(crate) struct Rng(MidpointRng);

impl Rng {
    /// A generator from a seed.
    pub(crate) fn new(seed: u64) -> Self {
        Rng(MidpointRng::new(seed))
    }
    /// Uniform in (0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
    /// Standard normal.
    pub(crate) fn normal(&mut self) -> f64 {
        self.0.normal()
    }
}
