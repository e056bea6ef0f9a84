//! Fits of the transport coefficients against packing fraction and the exponent r (SPEC §8).
