//! Runtime choice of the instruction set for the hot grain loops, and the
//! cache hint they share (`prefetch`).
//!
//! The grain passes of a frame's coarse-graining (`crate::cg::frame`,
//! [`crate::cg::grains`]) are plain Rust; `dispatched!` runs them inside a
//! function compiled for AVX-512 or AVX2 when the CPU has it (detected once
//! per run), so the compiler vectorises the bin weights and the register-blocked moment
//! accumulation eight or four doubles wide instead of two. The arithmetic
//! is the same element-wise IEEE operations in the same order (Rust never
//! contracts `a * b + c` into a fused multiply-add, and no float reduction
//! is reordered), so both paths give bit-identical results; a unit test of
//! the ensemble checks it. `GRAINFLOW_NO_SIMD=1` forces the baseline path.

use std::sync::atomic::{AtomicU8, Ordering};

const UNSET: u8 = u8::MAX;
static PROCESS_ISA: AtomicU8 = AtomicU8::new(UNSET);

/// The instruction set of the hot loops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Isa {
    /// The target's baseline (SSE2 on x86-64).
    Baseline = 0,
    /// AVX2 (x86-64 only, detected at run time).
    Avx2 = 1,
    /// AVX-512F with AVX2 (x86-64 only, detected at run time).
    Avx512 = 2,
}

impl Isa {
    /// The best supported set, unless `GRAINFLOW_NO_SIMD` is set.
    pub fn detect() -> Self {
        if std::env::var_os("GRAINFLOW_NO_SIMD").is_some() {
            return Isa::Baseline;
        }
        [Isa::Avx512, Isa::Avx2]
            .into_iter()
            .find(|isa| isa.supported())
            .unwrap_or(Isa::Baseline)
    }

    /// The process-wide choice: [`Isa::detect`] on first use, or what
    /// `Isa::set_process_default` (the `timing` feature) chose since.
    pub fn detect_cached() -> Self {
        match PROCESS_ISA.load(Ordering::Relaxed) {
            UNSET => {
                let isa = Isa::detect();
                PROCESS_ISA.store(isa as u8, Ordering::Relaxed);
                isa
            }
            x if x == Isa::Avx2 as u8 => Isa::Avx2,
            x if x == Isa::Avx512 as u8 => Isa::Avx512,
            _ => Isa::Baseline,
        }
    }

    /// Sets the process-wide choice used by analyses created afterwards
    /// (the benchmark compares both; only with the `timing` feature);
    /// `false` and no change when this CPU cannot run `isa`.
    #[cfg(feature = "timing")]
    pub fn set_process_default(isa: Isa) -> bool {
        let ok = isa.supported();
        if ok {
            PROCESS_ISA.store(isa as u8, Ordering::Relaxed);
        }
        ok
    }

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run `self`.
    pub fn supported(self) -> bool {
        match self {
            Isa::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx2")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => false,
        }
    }
}

/// Hints the CPU to fetch the cache lines of `record` (no effect on
/// results; a no-op off x86-64).
#[inline(always)]
pub(crate) fn prefetch<T>(record: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let p = (record as *const T).cast::<i8>();
        for line in (0..std::mem::size_of::<T>()).step_by(64) {
            #[allow(unsafe_code)]
            // SAFETY: `_mm_prefetch` needs SSE, which every x86-64 CPU has
            // (it is in the target's baseline); a prefetch never faults and
            // reads nothing the program sees.
            unsafe {
                _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(line))
            };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = record;
}

/// Defines the `#[inline(always)]` function `$inner(args…) body` and
/// `$name(isa, args…)`, which runs it compiled for `isa`: `$inner` is
/// inlined into copies built with `#[target_feature(enable = "avx2")]` and
/// `#[target_feature(enable = "avx512f,avx2")]`, and into the baseline
/// path.
macro_rules! dispatched {
    ($(#[$m:meta])* $vis:vis fn $inner:ident / $name:ident ($($arg:ident : $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$m])*
        #[inline(always)]
        fn $inner($($arg: $ty),*) -> $ret $body

        #[doc = concat!("[`", stringify!($inner), "`] for the chosen instruction set.")]
        $vis fn $name(isa: $crate::cg::isa::Isa, $($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $inner($($arg),*)
                }
                #[target_feature(enable = "avx512f,avx2")]
                fn avx512($($arg: $ty),*) -> $ret {
                    $inner($($arg),*)
                }
                match isa {
                    $crate::cg::isa::Isa::Avx512 if isa.supported() => {
                        #[allow(unsafe_code)]
                        // SAFETY: calling a `#[target_feature(enable =
                        // "avx512f,avx2")]` function is sound when the CPU
                        // supports both, which `Isa::supported` checked just
                        // above (cached atomic loads).
                        return unsafe { avx512($($arg),*) };
                    }
                    $crate::cg::isa::Isa::Avx2 if isa.supported() => {
                        #[allow(unsafe_code)]
                        // SAFETY: as above, for AVX2.
                        return unsafe { avx2($($arg),*) };
                    }
                    _ => {}
                }
            }
            let _ = isa;
            $inner($($arg),*)
        }
    };
}
pub(crate) use dispatched;
