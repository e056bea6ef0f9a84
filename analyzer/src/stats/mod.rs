//! Statistics: exact streaming ensemble averages, block-averaged error bars,
//! stationarity (drift) of a series, steady state.

pub mod block;
pub mod drift;
pub mod ensemble;
pub mod isa;
pub mod steady;

/// A Neumaier-compensated sum.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Neumaier {
    sum: f64,
    c: f64,
}

impl Neumaier {
    /// Adds `x`.
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.c += (self.sum - t) + x;
        } else {
            self.c += (x - t) + self.sum;
        }
        self.sum = t;
    }
    /// The sum.
    #[inline]
    pub fn value(&self) -> f64 {
        self.sum + self.c
    }
}
