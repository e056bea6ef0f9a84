//! Statistics: exact streaming ensemble averages, block-averaged error bars, steady state.

pub mod block;
pub mod ensemble;
pub mod isa;
pub mod steady;
