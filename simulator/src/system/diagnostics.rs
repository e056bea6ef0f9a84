//! Diagnosis of a blown-up step: which grain first holds a non-finite
//! position, velocity, force or angular velocity (or an overflowing kinetic
//! energy), with its contacts, as the run's error.

use super::System;
use crate::math::{Dim, Vect};
use crate::setup::Kind;
use thiserror::Error;

/// A numerical failure during a run.
#[derive(Debug, Error)]
pub enum StepError {
    /// A non-finite value appeared.
    #[error("non-finite state at step {step}: grain id {grain} ({kind:?}) has {what}; its contacts: {contacts}")]
    NotFinite {
        /// Step at which it was detected.
        step: u64,
        /// Grain id.
        grain: u32,
        /// Grain kind.
        kind: Kind,
        /// What is non-finite.
        what: String,
        /// The grain's contacts (ids and overlaps).
        contacts: String,
    },
    /// A grain moved farther since the last neighbour-list build than the
    /// list can follow (more than the skin: the list is rebuilt at half of
    /// it, so one step moved it more than half the skin).
    #[error("blow-up at step {step}: grain id {grain} moved {moved:.3e} since the last neighbour-list build, more than the skin {skin:.3e} the list follows (dt too large for the velocities? {velocity})")]
    TooFast {
        /// Step.
        step: u64,
        /// Grain id.
        grain: u32,
        /// Its displacement since the build.
        moved: f64,
        /// The skin.
        skin: f64,
        /// Its speed, in words.
        velocity: String,
    },
    /// The neighbour list would need more pairs than the run's memory allows
    /// (a grain far larger than the others, whose cut-off spans the cell,
    /// or a collapse).
    #[error("step {step}: the neighbour list needs more than {max} pairs (about {gib:.1} GiB at {bytes} bytes a pair, more than {limit}); the cut-off 2 r_max + skin = {cutoff:.4e} against a mean diameter of {diameter:.4e}")]
    TooManyPairs {
        /// Step.
        step: u64,
        /// The pair budget.
        max: usize,
        /// The memory those pairs need, GiB.
        gib: f64,
        /// Bytes a pair.
        bytes: usize,
        /// What set the budget (`the machine's memory`, `--max-memory`).
        limit: String,
        /// The list's cut-off.
        cutoff: f64,
        /// The free grains' mean diameter.
        diameter: f64,
    },
    /// A grain's centre left the box along an axis that is not periodic
    /// (LAMMPS: "lost atoms").
    #[error("grain id {grain} left the box at step {step}: {axis} = {x:.6e} outside [0, {length}] on a non-periodic axis")]
    LeftBox {
        /// Step (detected at the next neighbour-list build).
        step: u64,
        /// Grain id.
        grain: u32,
        /// The axis (`x`, `y`, `z`).
        axis: char,
        /// Its coordinate.
        x: f64,
        /// The box length.
        length: f64,
    },
    /// Two grains overlap by more than [`MAX_OVERLAP_FRACTION`] of the
    /// smaller diameter.
    #[error("blow-up at step {step}: grains {a} and {b} overlap by {overlap:.3e}, {fraction:.2} of the smaller diameter (more than {MAX_OVERLAP_FRACTION}; dt too large?)")]
    Overlap {
        /// Step.
        step: u64,
        /// The grains' ids.
        a: u32,
        /// The other grain.
        b: u32,
        /// The overlap.
        overlap: f64,
        /// Over the smaller diameter.
        fraction: f64,
    },
    /// The energy ledger drifted past the limit.
    #[error("blow-up at step {step}: the energy ledger drifted by {drift:.3e} of its scale (limit {limit:e}; --max-drift): stored {stored:.6e} + dissipated {dissipated:.6e} - external work {work:.6e} against {initial:.6e} at the start")]
    Drift {
        /// Step.
        step: u64,
        /// `(ledger − initial)/scale`.
        drift: f64,
        /// The limit.
        limit: f64,
        /// Stored energy now.
        stored: f64,
        /// Dissipated since the start.
        dissipated: f64,
        /// External work since the start.
        work: f64,
        /// Stored energy at the start.
        initial: f64,
    },
}

/// Largest overlap, as a fraction of the smaller diameter, that a run
/// accepts ([`System::check_overlaps`]).
pub const MAX_OVERLAP_FRACTION: f64 = 0.25;

impl<D: Dim> System<D> {
    /// The error of a grain that moved more than the skin since the last
    /// build (the largest such displacement), or `None`.
    pub(super) fn check_displacements(&self) -> Option<StepError> {
        let (mut worst, mut at) = (0.0, usize::MAX);
        for i in 0..self.len() {
            if self.kind[i] != Kind::Free {
                continue;
            }
            let d2 = (self.pos[i] - self.pos_at_build[i]).norm2();
            if d2 > worst {
                (worst, at) = (d2, i);
            }
        }
        (worst > self.skin * self.skin && at != usize::MAX).then(|| StepError::TooFast {
            step: self.step + 1,
            grain: self.id[at],
            moved: worst.sqrt(),
            skin: self.skin,
            velocity: format!(
                "speed {:.3e}, {:.3e} per step",
                self.vel[at].norm2().sqrt(),
                self.vel[at].norm2().sqrt() * self.law.dt
            ),
        })
    }

    /// The first free grain (storage order) whose centre is outside the box
    /// along a non-periodic axis, in a box without plates (a cell's plates
    /// bound it along y), or `None`.
    pub(super) fn check_bounds(&self) -> Option<StepError> {
        if self.plates.present {
            return None;
        }
        for i in 0..self.len() {
            for k in 0..D::DIM {
                if self.periodic[k] {
                    continue;
                }
                let (x, l) = (self.pos[i].get(k), self.box_lengths.get(k));
                if !(0.0..=l).contains(&x) {
                    return Some(StepError::LeftBox {
                        step: self.step,
                        grain: self.id[i],
                        axis: ['x', 'y', 'z'][k],
                        x,
                        length: l,
                    });
                }
            }
        }
        None
    }

    /// The largest overlap of the listed pairs if it is more than
    /// [`MAX_OVERLAP_FRACTION`] of the smaller diameter.
    pub fn check_overlaps(&self) -> Result<(), StepError> {
        let (mut worst, mut pair) = (0.0, None);
        for i in 0..self.len() {
            for k in self.nl.start[i] as usize..self.nl.start[i + 1] as usize {
                let overlap = self.hist[k].overlap;
                if overlap <= 0.0 {
                    continue;
                }
                let j = self.nl.entries[k].j as usize;
                let d = 2.0 * self.radius[i].min(self.radius[j]);
                let f = overlap / d;
                if f > worst {
                    (worst, pair) = (f, Some((i, j, overlap)));
                }
            }
        }
        match pair {
            Some((i, j, overlap)) if worst > MAX_OVERLAP_FRACTION => Err(StepError::Overlap {
                step: self.step,
                a: self.id[i],
                b: self.id[j],
                overlap,
                fraction: worst,
            }),
            _ => Ok(()),
        }
    }

    /// The error of a step whose sums came out non-finite: the first grain
    /// (storage order) with a non-finite state, or the energies themselves.
    pub(super) fn diagnose(&self) -> StepError {
        // The initial force evaluation runs with Δt = 0 (see `new`): step 0.
        let step = if self.law.dt == 0.0 { 0 } else { self.step + 1 };
        for i in 0..self.len() {
            let what = if !self.pos[i].is_finite() {
                "a non-finite position"
            } else if !self.vel[i].is_finite() {
                "a non-finite velocity"
            } else if !self.force[i].is_finite() {
                "a non-finite force"
            } else if !self.omega[i].is_finite() {
                "a non-finite angular velocity"
            } else if !(self.mass[i] * self.vel[i].norm2()).is_finite() {
                "a kinetic energy that overflows"
            } else {
                continue;
            };
            return StepError::NotFinite {
                step,
                grain: self.id[i],
                kind: self.kind[i],
                what: what.to_string(),
                contacts: self.contacts_of(i),
            };
        }
        StepError::NotFinite {
            step,
            grain: u32::MAX,
            kind: Kind::Free,
            what: "a non-finite energy or dissipation".into(),
            contacts: String::new(),
        }
    }

    fn contacts_of(&self, i: usize) -> String {
        let mut s = Vec::new();
        for k in self.nl.start[i] as usize..self.nl.start[i + 1] as usize {
            if self.hist[k].overlap != 0.0 || !self.pair_force[k].is_finite() {
                let j = self.nl.entries[k].j as usize;
                s.push(format!(
                    "{}(overlap {:e})",
                    self.id[j], self.hist[k].overlap
                ));
            }
        }
        for &k in
            &self.nl.rev_pair[self.nl.rev_start[i] as usize..self.nl.rev_start[i + 1] as usize]
        {
            let k = k as usize;
            if self.hist[k].overlap != 0.0 || !self.pair_force[k].is_finite() {
                let owner = self.nl.start.partition_point(|&st| st as usize <= k) - 1;
                s.push(format!(
                    "{}(overlap {:e})",
                    self.id[owner], self.hist[k].overlap
                ));
            }
        }
        if s.is_empty() {
            "none".into()
        } else {
            s.join(", ")
        }
    }
}
