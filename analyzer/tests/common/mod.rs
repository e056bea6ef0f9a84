//! Helpers shared by the analyzer's integration tests: deterministic random
//! numbers (the testkit's), owned frames, a synthetic sheared slab, an
//! [`Analysis`] run over frames, and the two-pass reference of the ensemble
//! ([`reference`]). Each test file uses only some of them.
#![allow(dead_code)]

pub mod reference;

use grainflow_analyzer::analysis::{Analysis, Settings, StartPolicy};
use grainflow_analyzer::source::{Consumer, End, Frame, RunInfo, SourceStats};
use grainflow_schemas::records::kind;
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, ThermoRecord};

#[allow(unused_imports)]
pub use grainflow_testkit::rng::{MidpointRng, Random, Rng};

/// A frame that owns its records.
pub struct Owned {
    pub header: FrameHeader,
    pub grains: Vec<GrainRecord>,
    pub contacts: Vec<ContactRecord>,
}

impl Owned {
    /// The frame of `header` with its grain and contact counts set from the
    /// records.
    pub fn new(
        mut header: FrameHeader,
        grains: Vec<GrainRecord>,
        contacts: Vec<ContactRecord>,
    ) -> Owned {
        header.grain_count = grains.len() as u64;
        header.contact_count = contacts.len() as u64;
        Owned {
            header,
            grains,
            contacts,
        }
    }

    pub fn frame(&self) -> Frame<'_> {
        Frame {
            header: &self.header,
            grains: &self.grains,
            contacts: &self.contacts,
        }
    }
}

/// A sheared slab of `n` free grains at random positions between two plate
/// rows (6 × 10 × 6), velocities `(0.1 y, 0, 0)` plus noise 0.05, `3n`
/// compressive contacts between random pairs with the tangential force
/// `−(0.3 + shear_offset) − 0.1 u`, normal `1 + 0.1 ε`; frame `index` at
/// step `100 index` and `time`. `radius(i, rng)` sizes the `i`-th free
/// grain (drawing on `rng` or not) before its other draws, `mass(r)` weighs
/// it.
pub fn sheared_slab<R: Random>(
    index: u64,
    n: usize,
    rng: &mut R,
    radius: impl Fn(usize, &mut R) -> f64,
    mass: impl Fn(f64) -> f64,
    shear_offset: f64,
    time: f64,
) -> Owned {
    let (lx, h) = (6.0, 10.0);
    let mut grains = Vec::new();
    for k in 0..6 {
        for (y, kd) in [(-0.5, kind::BOTTOM_PLATE), (h + 0.5, kind::TOP_PLATE)] {
            grains.push(GrainRecord {
                id: grains.len() as u32,
                kind: kd,
                radius: 0.5,
                mass: 1.0,
                position: [k as f64 + 0.5, y, 3.0],
                ..Default::default()
            });
        }
    }
    let first = grains.len();
    for i in 0..n {
        let r = radius(i, rng);
        let y = r + (h - 2.0 * r) * rng.uniform();
        grains.push(GrainRecord {
            id: grains.len() as u32,
            kind: kind::FREE,
            radius: r,
            mass: mass(r),
            position: [lx * rng.uniform(), y, lx * rng.uniform()],
            velocity: [
                0.1 * y + 0.05 * rng.normal(),
                0.05 * rng.normal(),
                0.05 * rng.normal(),
            ],
            angular_velocity: [0.0; 3],
        });
    }
    let mut contacts = Vec::new();
    for _ in 0..3 * n {
        let a = first + (rng.uniform() * n as f64) as usize % n;
        let b = first + (rng.uniform() * n as f64) as usize % n;
        if a == b {
            continue;
        }
        let (upper, lower) = if grains[a].position[1] > grains[b].position[1] {
            (a, b)
        } else {
            (b, a)
        };
        contacts.push(ContactRecord {
            i: grains[upper].id,
            j: grains[lower].id,
            force: [
                -(0.3 + shear_offset) - 0.1 * rng.uniform(),
                1.0 + 0.1 * rng.normal(),
                0.0,
            ],
            branch_i: [0.0, -grains[upper].radius, 0.0],
            branch_j: [0.0, grains[lower].radius, 0.0],
            dissipation: 0.01 * rng.uniform(),
            ..Default::default()
        });
    }
    let header = FrameHeader {
        dim: 3,
        frame_index: index,
        step: 100 * index,
        time,
        box_lengths: [lx, h + 2.0, lx],
        ..Default::default()
    };
    Owned::new(header, grains, contacts)
}

/// A 3D thermo record with the given wall power and dissipation rate.
pub fn thermo(step: u64, power: f64, dissipation: f64) -> ThermoRecord {
    ThermoRecord {
        dim: 3,
        step,
        wall_power: power,
        dissipation_rate: dissipation,
        ..Default::default()
    }
}

/// The default settings but for the start: the first frame.
pub fn from_frame_zero() -> Settings {
    Settings {
        start: StartPolicy::Frame(0),
        ..Settings::default()
    }
}

/// An analysis begun on a 3D run called `run_id`.
pub fn begun(settings: Settings, run_id: &str) -> Analysis {
    let mut a = Analysis::new(settings);
    a.begin(&RunInfo {
        run_id: run_id.into(),
        dim: 3,
        ..Default::default()
    })
    .unwrap();
    a
}

/// An analysis of `frames` from a default run info to a stopped end.
pub fn analyse(settings: Settings, frames: &[Owned]) -> Analysis {
    let mut a = Analysis::new(settings);
    a.begin(&RunInfo::default()).unwrap();
    for f in frames {
        a.frame(&f.frame()).unwrap();
    }
    a.finish(&End::Stopped, &SourceStats::default()).unwrap();
    a
}
