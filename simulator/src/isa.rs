//! Runtime choice of the instruction set of the pair pass
//! (`crate::system`'s batched contact kernel, [`crate::contact::batch`]).
//!
//! The pair pass is generic over its lanes ([`crate::math::lanes`]); it runs
//! inside a copy compiled with `#[target_feature(enable = "avx512f")]`, over
//! the explicit AVX-512 lanes (`F512`: one instruction per lane operation,
//! mask registers for the conditions), or with `"avx2"`, over the portable
//! lanes that the compiler turns into four-double instructions, when the CPU
//! has the feature. The arithmetic is the same IEEE
//! operations in the same order (Rust never contracts `a * b + c` into a
//! fused multiply-add), so every set gives bit-identical trajectories; the
//! system's tests check it. The baseline evaluates the touching pairs one
//! by one through the scalar law instead (lanes on two-double registers
//! cost more than they save), with the same results. `GRAINFLOW_NO_SIMD=1`
//! forces the baseline.

/// An instruction set of the pair pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// The target's baseline (SSE2 on x86-64).
    Baseline,
    /// AVX2 (x86-64, detected at run time).
    Avx2,
    /// AVX-512F (x86-64, detected at run time).
    Avx512,
}

impl Isa {
    /// Every set, baseline first.
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    /// The widest set this CPU runs, unless `GRAINFLOW_NO_SIMD` is set.
    pub fn detect() -> Self {
        if std::env::var_os("GRAINFLOW_NO_SIMD").is_some_and(|v| !v.is_empty() && v != "0") {
            return Isa::Baseline;
        }
        [Isa::Avx512, Isa::Avx2]
            .into_iter()
            .find(|isa| isa.supported())
            .unwrap_or(Isa::Baseline)
    }

    /// Whether this CPU runs `self`.
    pub fn supported(self) -> bool {
        match self {
            Isa::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => false,
        }
    }

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}
