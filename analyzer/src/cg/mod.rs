//! Coarse-graining of frames into y-profiles (analyzer/README.md, Coarse-graining).
//!
//! Responsibilities, one file each:
//! * [`streamlines`]: the geometry — streamline planes every `h = 0.2 d̄`,
//!   grain–plane overlap sizes `S_g`, bins of 11 planes with triangular
//!   weights, the hat basis on the bin centres;
//! * [`grains`]: per-grain contact terms from the contact records — the
//!   force moment `Σ_c F_c ⊗ ℓ_c` (the contact stress
//!   `σ_g^con = (1/V_g) Σ_c F_c ⊗ ℓ_c` times `V_g`) and the dissipation
//!   `χ_g = ½ Σ_c χ_c`;
//! * `moments`: the moment layout of a (bin, interval) row and a grain's
//!   unit moments;
//! * `frame`: one frame's coarse-graining, its records into moment rows
//!   and bin sums (the hot passes, built for the CPU's instruction set,
//!   [`isa`]);
//! * [`derivatives`]: `d/dy` on the bin grid;
//! * [`fields`]: the primary bin fields and everything derived from them
//!   (`γ̇`, `P`, `D`, `R`, `α`, `κ`, `μ`, `I`, `Θ`, `g d̄/√T`, `𝒳`, `𝒦`).
//!
//! The accumulation over frames (and the contraction of the moments into
//! fluctuation sums) lives in [`crate::stats::ensemble`]; this module only
//! has per-frame kernels and the algebra that turns averaged primary fields
//! into the derived ones.

pub(crate) mod band;
pub mod derivatives;
pub mod fields;
pub(crate) mod frame;
pub mod grains;
pub mod isa;
pub(crate) mod moments;
pub mod streamlines;

pub use fields::{derive_profile, BinProfile, Primary, Value};
pub use grains::GrainTerms;
pub use streamlines::{Grid, GridError};
