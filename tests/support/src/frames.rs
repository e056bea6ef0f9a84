//! Synthetic frames of grain and contact records, the same bytes on every
//! run (values from the deterministic generator of [`crate::rng`]):
//! * [`SynthFrame`]: random records (the transport benchmark's payload);
//! * [`sheared_lattice`]: a sheared jittered lattice with plates and
//!   contacts (the analysis benchmark's frames).

use crate::rng::{seeded, Draw, SplitMix64};
use grainflow_schemas::records::{contact_flags, kind};
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, SCHEMA_VERSION};

/// Contacts per grain of a [`SynthFrame`] (a dense 3D packing has a mean
/// coordination of about 6, i.e. about 3 contacts per grain).
pub const CONTACTS_PER_GRAIN: usize = 3;

/// One synthetic frame's records.
#[derive(Clone, Debug)]
pub struct SynthFrame {
    /// Grain records.
    pub grains: Vec<GrainRecord>,
    /// Contact records.
    pub contacts: Vec<ContactRecord>,
}

impl SynthFrame {
    /// A frame of `grains` grains and `CONTACTS_PER_GRAIN × grains` contacts.
    pub fn new(grains: usize, seed: u64) -> Self {
        let mut rng = seeded(seed);
        let n = grains as u32;
        let side = (grains as f64).cbrt().max(1.0);
        let grains: Vec<GrainRecord> = (0..n)
            .map(|id| {
                let radius = rng.range(0.425, 0.575);
                GrainRecord {
                    id,
                    kind: match rng.below(20) {
                        0 => kind::BOTTOM_PLATE,
                        1 => kind::TOP_PLATE,
                        _ => kind::FREE,
                    },
                    radius,
                    mass: 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3),
                    position: [
                        rng.range(0.0, side),
                        rng.range(0.0, side),
                        rng.range(0.0, side),
                    ],
                    velocity: rng.vec3(1e-3),
                    angular_velocity: rng.vec3(1e-3),
                }
            })
            .collect();
        let contacts: Vec<ContactRecord> = (0..grains.len() * CONTACTS_PER_GRAIN)
            .map(|_| {
                let i = rng.below(n);
                let j = (i + 1 + rng.below(n.saturating_sub(1).max(1))) % n.max(1);
                let dashpot = rng.range(0.0, 1e-9);
                let slip = rng.range(0.0, 1e-9);
                let stiffness = rng.range(-1e-11, 1e-11);
                ContactRecord {
                    i,
                    j,
                    flags: if rng.below(4) == 0 {
                        contact_flags::SLIDING
                    } else {
                        0
                    },
                    reserved: 0,
                    force: rng.vec3(1e-5),
                    branch_i: rng.vec3(0.5),
                    branch_j: rng.vec3(0.5),
                    overlap: rng.range(0.0, 1e-3),
                    dissipation: dashpot + slip + stiffness,
                    dissipation_dashpot: dashpot,
                    dissipation_slip: slip,
                    dissipation_stiffness: stiffness,
                }
            })
            .collect();
        SynthFrame { grains, contacts }
    }

    /// Payload bytes (grain and contact records; the header not counted).
    pub fn payload_bytes(&self) -> usize {
        std::mem::size_of_val(self.grains.as_slice())
            + std::mem::size_of_val(self.contacts.as_slice())
    }
}

/// A sheared lattice frame ([`sheared_lattice`]).
#[derive(Clone, Debug)]
pub struct ShearedLattice {
    /// Its header (3D, box `L × H × L`, counts set, `dt` 0.2; the caller
    /// sets the index, step and time).
    pub header: FrameHeader,
    /// Grain records, in spatial order, ids a permutation of the indices.
    pub grains: Vec<GrainRecord>,
    /// Contact records (each grain to its +x, +y, +z neighbours).
    pub contacts: Vec<ContactRecord>,
}

/// A sheared frame of about `n` grains: a jittered cubic lattice of spacing 1
/// in a periodic `L × H × L` box, the bottom and top layers being plate
/// grains, with three contacts per grain (to its +x, +y, +z neighbours,
/// compressive along the branch with a small tangential part) and a linear
/// shear profile plus noise, values drawn from `rng`. Like the simulator's
/// frames, the records are in spatial order and the grain ids are not:
/// the ids are a random permutation of the record indices (from their own
/// stream), so a contact loop maps ids to records as on real frames.
pub fn sheared_lattice(n: usize, rng: &mut SplitMix64) -> ShearedLattice {
    // L × L cross-section, H layers: n ≈ L² H.
    let h = ((n as f64).cbrt() * 1.5).round().max(4.0) as usize;
    let l = ((n as f64 / h as f64).sqrt().round() as usize).max(2);
    let idx = |x: usize, y: usize, z: usize| (y * l + z) * l + x;
    // Grain id of the record at lattice index k: a Fisher–Yates shuffle,
    // from its own stream (the frame's other values are those of `rng`).
    let mut ids: Vec<u32> = (0..(l * l * h) as u32).collect();
    let mut shuffle = seeded(0x1d5);
    for k in (1..ids.len()).rev() {
        let j = shuffle.below(k as u32 + 1) as usize;
        ids.swap(k, j);
    }
    let mut grains = Vec::with_capacity(l * l * h);
    for y in 0..h {
        for z in 0..l {
            for x in 0..l {
                let k = if y == 0 {
                    kind::BOTTOM_PLATE
                } else if y == h - 1 {
                    kind::TOP_PLATE
                } else {
                    kind::FREE
                };
                let r = 0.5 * rng.range(0.9, 1.0);
                let ux = -1e-4 * (1.0 - y as f64 / (h - 1) as f64);
                grains.push(GrainRecord {
                    id: ids[idx(x, y, z)],
                    kind: k,
                    radius: r,
                    mass: 1.909859317 * 4.0 / 3.0 * std::f64::consts::PI * r * r * r,
                    position: [
                        x as f64 + 0.5 + rng.range(-0.02, 0.02),
                        y as f64 + 0.5,
                        z as f64 + 0.5 + rng.range(-0.02, 0.02),
                    ],
                    velocity: [
                        ux + rng.range(-1e-5, 1e-5),
                        rng.range(-1e-5, 1e-5),
                        rng.range(-1e-5, 1e-5),
                    ],
                    angular_velocity: [0.0; 3],
                });
            }
        }
    }
    let mut contacts = Vec::with_capacity(3 * grains.len());
    for y in 0..h {
        for z in 0..l {
            for x in 0..l {
                let i = idx(x, y, z);
                for (dir, j) in [
                    (0usize, idx((x + 1) % l, y, z)),
                    (
                        1,
                        if y + 1 < h {
                            idx(x, y + 1, z)
                        } else {
                            usize::MAX
                        },
                    ),
                    (2, idx(x, y, (z + 1) % l)),
                ] {
                    if j == usize::MAX {
                        continue;
                    }
                    let mut branch_i = [0.0; 3];
                    branch_i[dir] = 0.5;
                    let mut branch_j = [0.0; 3];
                    branch_j[dir] = -0.5;
                    let mut force = [rng.range(-1e-7, 1e-7), 0.0, rng.range(-1e-7, 1e-7)];
                    force[dir] = -1e-5 * rng.range(0.5, 1.5);
                    let d = 1e-12 * rng.unit();
                    contacts.push(ContactRecord {
                        i: ids[i],
                        j: ids[j],
                        force,
                        branch_i,
                        branch_j,
                        overlap: 1e-4,
                        dissipation: d,
                        dissipation_dashpot: d,
                        ..Default::default()
                    });
                }
            }
        }
    }
    let header = FrameHeader {
        schema_version: SCHEMA_VERSION,
        dim: 3,
        box_lengths: [l as f64, h as f64, l as f64],
        plate_gap: (h - 2) as f64,
        grain_count: grains.len() as u64,
        contact_count: contacts.len() as u64,
        dt: 0.2,
        ..Default::default()
    };
    ShearedLattice {
        header,
        grains,
        contacts,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_sized() {
        let a = SynthFrame::new(100, 7);
        let b = SynthFrame::new(100, 7);
        assert_eq!(a.grains, b.grains);
        assert_eq!(a.contacts, b.contacts);
        assert_eq!(a.contacts.len(), 300);
        assert_eq!(a.payload_bytes(), 100 * 96 + 300 * 128);
        assert!(a
            .contacts
            .iter()
            .all(|c| c.i != c.j && c.i < 100 && c.j < 100));
        assert_ne!(SynthFrame::new(100, 8).grains, a.grains);
    }

    #[test]
    fn sheared_lattice_is_consistent() {
        let mut rng = seeded(1);
        let f = sheared_lattice(2000, &mut rng);
        assert_eq!(f.header.grain_count as usize, f.grains.len());
        assert_eq!(f.header.contact_count as usize, f.contacts.len());
        let n = f.grains.len();
        assert!(f
            .contacts
            .iter()
            .all(|c| (c.i as usize) < n && (c.j as usize) < n));
        // The ids are a permutation of the record indices, not the identity.
        let mut ids: Vec<u32> = f.grains.iter().map(|g| g.id).collect();
        assert!(ids.iter().enumerate().any(|(k, &id)| id as usize != k));
        ids.sort_unstable();
        assert!(ids.iter().enumerate().all(|(k, &id)| id as usize == k));
        assert!(f.grains.iter().any(|g| g.kind == kind::FREE));
        assert!(f.contacts.len() > 2 * n);
    }
}
