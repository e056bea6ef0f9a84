//! grainflow's discrete element simulator.
//!
//! Dry, frictional, polydisperse spheres (3D) and disks (2D) with the
//! Hertz–Mindlin contact law, Tsuji damping and Coulomb friction of
//! simulator/README.md (Contact law), integrated by velocity Verlet with rotation (Integration), in periodic
//! shear cells between rough plates with a sliding bottom plate, a
//! servo-controlled top plate and gravity at any angle (Scenes).
//!
//! Layers: [`math`] (dimension-generic vectors), [`material`] and [`contact`]
//! (the pure contact law), [`integrate`] (velocity Verlet with rotation),
//! [`ledger`] (the energy ledger), [`dt_study`] (speed against error over time steps),
//! [`export`] (LAMMPS input for the same run), [`neighbor`] (cell and Verlet lists),
//! [`system`] (state and the order of one step; its pair pass's instruction
//! set in [`isa`]), [`setup`] (the physics-level description of a run),
//! [`packing`] (generated shear cells), [`scene`] (the TOML input layer),
//! [`run`] (the run loop, thermo and summary), [`publish`] (frames over
//! iceoryx2 shared memory) and [`cli`] (the command line). The throughput
//! benchmark lives apart, in `benches/throughput.rs`.
//!
//! Units are arbitrary and consistent (simulator/README.md, Units and default material). Sign conventions: `n` points
//! from grain j to grain i, forces are forces on i; the bottom plate moves to
//! −x; gravity is `g (sin ψ, −cos ψ, 0)`.
#![warn(missing_docs)]

pub mod check;
pub mod checkpoint;
pub mod cli;
pub mod contact;
pub mod dt_study;
pub mod export;
pub mod integrate;
pub mod isa;
pub mod ledger;
pub mod material;
pub mod math;
pub mod neighbor;
pub mod packing;
pub mod publish;
pub mod run;
pub mod scenarios;
pub mod scene;
pub mod setup;
pub mod system;
pub mod team;
