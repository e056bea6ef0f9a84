//! Dev-only fixtures shared by grainflow's tests and benchmarks: never a
//! dependency of a product crate.
//!
//! - [`rng`]: the one deterministic generator (SplitMix64, from
//!   `rand_xoshiro`) with the uniforms and normals tests draw;
//! - [`sim`]: simulator scenes (sheared cells, tiled packings, the settling
//!   drift study);
//! - [`frames`]: synthetic frames of grain and contact records;
//! - [`recordings`]: small MCAP recordings built in-process;
//! - [`bench`](mod@bench): the benchmarks' dated result files;
//! - [`lammps`]: LAMMPS runs of an export and their figures beside
//!   grainflow's.
#![warn(missing_docs)]

pub mod bench;
pub mod frames;
pub mod lammps;
pub mod recordings;
pub mod rng;
pub mod sim;
