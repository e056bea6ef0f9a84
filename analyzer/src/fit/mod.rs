//! Fits of the transport coefficients against packing fraction and the exponent r (analyzer/README.md, Fits and the exponent r).
//!
//! - [`odr`]: orthogonal-distance straight-line fits `y = a + b x` (the
//!   axis scaling and the uncertainty formula are documented there);
//! - [`exponent`]: the linearisation slopes `m_f = −bφ₀/(a + bφ₀)`, the
//!   exponent r as the positive root of `W(r)`, and the whole analyzer/README.md, Fits and the exponent r
//!   pipeline from coarse-grained points to a [`exponent::CoefficientReport`].
//!
//! Everything here is a pure function of plain data: no I/O, no logging.

pub mod exponent;
pub mod odr;
