//! Statistics: exact streaming ensemble averages, block-averaged error bars,
//! stationarity (drift) of a series, steady state.

pub mod block;
pub mod drift;
pub mod ensemble;
pub mod isa;
pub mod steady;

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

/// A Neumaier-compensated sum.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Neumaier {
    sum: f64,
    c: f64,
}

impl Neumaier {
    /// Adds `x`.
    ///
    /// Both candidate error terms are formed and one is selected, so the
    /// compiler emits a blend instead of a branch on the magnitudes (which
    /// the processor cannot predict for fluctuating signs); the arithmetic,
    /// hence every bit of the result, is the textbook Neumaier sum's.
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        let big_sum = (self.sum - t) + x;
        let big_x = (x - t) + self.sum;
        self.c += if self.sum.abs() >= x.abs() {
            big_sum
        } else {
            big_x
        };
        self.sum = t;
    }
    /// The sum.
    #[inline]
    pub fn value(&self) -> f64 {
        self.sum + self.c
    }
}
