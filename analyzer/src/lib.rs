//! grainflow's streaming analyzer.
//!
//! Layers: [`source`] (frame sources and the consumer trait they push into),
//! [`cg`] (coarse-graining kernels, analyzer/README.md, Coarse-graining), [`stats`] (streaming ensemble
//! averages, error bars, steady state), [`fit`] (coefficient fits and the
//! exponent r, analyzer/README.md, Fits and the exponent r), [`analysis`] (the consumer that ties them together)
//! and [`report`] (profiles.json and the dashboard).
#![warn(missing_docs)]

pub mod analysis;
pub mod cg;
pub mod checkpoint;
pub mod cli;
pub mod fit;
pub mod framelog;
pub mod record;
pub mod report;
pub mod source;
pub mod stats;
#[cfg(test)]
mod test_dir;
#[cfg(test)]
mod test_rng;
