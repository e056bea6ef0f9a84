//! Statistics: exact streaming ensemble averages, block-averaged error bars,
//! stationarity (drift) of a series, steady state.

pub mod block;
pub mod drift;
pub mod ensemble;
pub mod isa;
pub mod steady;
