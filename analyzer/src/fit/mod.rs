//! Fits of the transport coefficients against packing fraction and the exponent r (analyzer/README.md, Fits and the exponent r).
//!
//! - [`odr`]: orthogonal-distance straight-line fits `y = a + b x` (the
//!   axis scaling and the uncertainty formula are documented there);
//! - [`exponent`]: the linearisation slopes `m_f = −bφ₀/(a + bφ₀)` and the
//!   exponent r as the positive root of `W(r)`;
//! - [`coefficients`]: the whole pipeline from coarse-grained points (filters,
//!   `μ₀`, `φ₀`, the fits, the α cut-off errors) to a
//!   [`coefficients::CoefficientReport`];
//! - [`points`]: the points a run feeds to the fits as profiles.json
//!   carries them, and their reading back;
//! - [`table`]: the fits across runs (`grainflow-analyze fit`): the steady
//!   runs' points aggregated, table.json, table.md and points.csv;
//! - [`paper`]: the paper's Table of fits, embedded.
//!
//! Everything here is a pure function of plain data: no I/O, no logging.

pub mod coefficients;
pub mod exponent;
pub mod odr;
pub mod paper;
pub mod points;
pub mod table;
