//! The one deterministic generator of grainflow's tests and benchmarks:
//! SplitMix64 (`rand_xoshiro`'s, the reference algorithm of
//! <https://prng.di.unimi.it/splitmix64.c>), seeded with its state
//! (`seed_from_u64(s)` starts from the state `s`), and the uniform and
//! normal numbers drawn from it.
//!
//! Two uniform conventions are in use, and each test keeps the one its
//! expectations were computed with:
//! * [`Draw::unit`]: `k · 2⁻⁵³` in `[0, 1)` with `k` the top 53 bits
//!   ([`Rng`], the synthetic frames);
//! * [`Draw::midpoint`]: `(k + ½) · 2⁻⁵³` in `(0, 1)` ([`MidpointRng`]),
//!   whose logarithm is always finite.

pub use rand_core::{RngCore, SeedableRng};
pub use rand_xoshiro::SplitMix64;

/// The generator whose state is `seed`.
pub fn seeded(seed: u64) -> SplitMix64 {
    SplitMix64::seed_from_u64(seed)
}

/// Uniform and normal numbers from any 64-bit generator.
pub trait Draw: RngCore {
    /// Uniform in `[0, 1)`: the top 53 bits times `2⁻⁵³`.
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in `(0, 1)`: the top 53 bits plus ½, times `2⁻⁵³`.
    fn midpoint(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Uniform in `[lo, hi)` ([`Draw::unit`] scaled).
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Three of [`Draw::range`] in `[-scale, scale)`.
    fn vec3(&mut self, scale: f64) -> [f64; 3] {
        [
            self.range(-scale, scale),
            self.range(-scale, scale),
            self.range(-scale, scale),
        ]
    }
    /// A number in `0..n` (`0` for `n = 0`; the modulo bias is below
    /// `n/2⁶⁴`).
    fn below(&mut self, n: u32) -> u32 {
        (self.next_u64() % u64::from(n.max(1))) as u32
    }
}

impl<R: RngCore + ?Sized> Draw for R {}

/// Uniform and standard normal numbers, for builders that take either
/// generator.
pub trait Random {
    /// Uniform in the generator's interval.
    fn uniform(&mut self) -> f64;
    /// Standard normal.
    fn normal(&mut self) -> f64;
}

/// SplitMix64 with uniforms [`Draw::unit`] in `[0, 1)` and Box–Muller
/// normals from `1 − u` and `v`.
#[derive(Clone, Debug)]
pub struct Rng(pub SplitMix64);

impl Rng {
    /// The generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(seeded(seed))
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

impl Random for Rng {
    /// Uniform in `[0, 1)`.
    fn uniform(&mut self) -> f64 {
        self.0.unit()
    }
    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let u = 1.0 - self.uniform();
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// SplitMix64 with midpoint uniforms [`Draw::midpoint`] in `(0, 1)` and
/// Box–Muller normals from `u` and `v` directly: not the same numbers as
/// [`Rng`] from the same state.
#[derive(Clone, Debug)]
pub struct MidpointRng(pub SplitMix64);

impl MidpointRng {
    /// The generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        MidpointRng(seeded(seed))
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

impl Random for MidpointRng {
    /// Uniform in `(0, 1)`.
    fn uniform(&mut self) -> f64 {
        self.0.midpoint()
    }
    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hand-written SplitMix64 this generator replaced, kept as the
    /// reference: same state after seeding, same sequence.
    fn reference(state: &mut u64) -> u64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    #[test]
    fn the_sequence_is_the_reference_splitmix64_from_the_seed_as_state() {
        for seed in [0, 1, 7, 11, 0x6752_6169_6E66_6C6F, u64::MAX] {
            let (mut g, mut s) = (seeded(seed), seed);
            for _ in 0..1000 {
                assert_eq!(g.next_u64(), reference(&mut s), "seed {seed}");
            }
        }
    }

    #[test]
    fn uniforms_are_in_their_intervals() {
        let mut g = seeded(3);
        for _ in 0..10_000 {
            let (u, m) = (g.unit(), g.midpoint());
            assert!((0.0..1.0).contains(&u) && m > 0.0 && m < 1.0);
            assert!(g.below(5) < 5);
        }
        assert_eq!(g.below(0), 0);
        let (mut a, mut b) = (Rng::new(9), MidpointRng::new(9));
        assert!(a.normal().is_finite() && b.normal().is_finite());
    }
}
