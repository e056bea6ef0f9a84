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
}

impl<D: Dim> System<D> {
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
