//! Statistics: exact streaming ensemble averages, block-averaged error bars,
//! stationarity (drift) of a series, steady state.

pub mod block;
pub mod drift;
pub mod ensemble;
pub mod steady;

/// The instruction set of the hot grain loops (moved to [`crate::cg::isa`],
/// beside the passes it dispatches; kept here under its old path).
pub use crate::cg::isa;

pub(crate) use crate::cg::isa::prefetch;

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
