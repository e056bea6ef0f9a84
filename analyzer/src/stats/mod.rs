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

/// Serde for an optional plain-old-data record (a [`bytemuck::Pod`] type
/// such as `ThermoRecord`, which has no serde of its own): its bytes.
pub(crate) mod pod_option {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub(crate) fn serialize<T: bytemuck::Pod, S: Serializer>(
        v: &Option<T>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        v.as_ref().map(|t| bytemuck::bytes_of(t)).serialize(s)
    }

    pub(crate) fn deserialize<'de, T: bytemuck::Pod, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<T>, D::Error> {
        let bytes: Option<Vec<u8>> = Option::deserialize(d)?;
        bytes
            .map(|b| {
                if b.len() == std::mem::size_of::<T>() {
                    Ok(bytemuck::pod_read_unaligned(&b))
                } else {
                    Err(serde::de::Error::invalid_length(
                        b.len(),
                        &"the record's size",
                    ))
                }
            })
            .transpose()
    }
}

/// Serde for `[f64; K]` of any `K` (serde's own stops at 32 and needs a
/// concrete length): a sequence, of exactly `K` values when read.
pub(crate) mod array {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<const K: usize, S: Serializer>(
        v: &[f64; K],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter())
    }

    pub(crate) fn deserialize<'de, const K: usize, D: Deserializer<'de>>(
        d: D,
    ) -> Result<[f64; K], D::Error> {
        let v: Vec<f64> = Vec::deserialize(d)?;
        let n = v.len();
        v.try_into()
            .map_err(|_| serde::de::Error::invalid_length(n, &"the array's length"))
    }

    /// The same for `Option<[f64; K]>`.
    pub(crate) mod option {
        use serde::{Deserialize, Deserializer, Serialize, Serializer};

        pub(crate) fn serialize<const K: usize, S: Serializer>(
            v: &Option<[f64; K]>,
            s: S,
        ) -> Result<S::Ok, S::Error> {
            v.as_ref().map(|a| a.as_slice()).serialize(s)
        }

        pub(crate) fn deserialize<'de, const K: usize, D: Deserializer<'de>>(
            d: D,
        ) -> Result<Option<[f64; K]>, D::Error> {
            let v: Option<Vec<f64>> = Option::deserialize(d)?;
            v.map(|v| {
                let n = v.len();
                v.try_into()
                    .map_err(|_| serde::de::Error::invalid_length(n, &"the array's length"))
            })
            .transpose()
        }
    }
}
