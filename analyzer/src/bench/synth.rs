//! Synthetic frames: grain and contact records with pseudo-random values from
//! a deterministic generator (SplitMix64), so that every run benchmarks the
//! same bytes.

use grainflow_schemas::records::{contact_flags, kind};
use grainflow_schemas::{payload_checksum, ContactRecord, GrainRecord};

/// Contacts per grain of a benchmark frame (a dense 3D packing has a mean
/// coordination of about 6, i.e. about 3 contacts per grain).
pub const CONTACTS_PER_GRAIN: usize = 3;

/// SplitMix64: a tiny, fast, well-mixed deterministic generator.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn vec3(&mut self, scale: f64) -> [f64; 3] {
        [
            self.range(-scale, scale),
            self.range(-scale, scale),
            self.range(-scale, scale),
        ]
    }
    /// A number in `0..n` (`0` for `n = 0`; the modulo bias is below
    /// `n/2⁶⁴`).
    pub fn below(&mut self, n: u32) -> u32 {
        (self.next_u64() % u64::from(n.max(1))) as u32
    }
}

/// One synthetic frame's records.
#[derive(Clone, Debug)]
pub struct SynthFrame {
    /// Grain records.
    pub grains: Vec<GrainRecord>,
    /// Contact records.
    pub contacts: Vec<ContactRecord>,
    /// [`payload_checksum`] of the payload words.
    pub checksum: u64,
}

impl SynthFrame {
    /// A frame of `grains` grains and `CONTACTS_PER_GRAIN × grains` contacts.
    pub fn new(grains: usize, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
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
        let checksum = checksum_of(&grains, &contacts);
        SynthFrame {
            grains,
            contacts,
            checksum,
        }
    }

    /// Payload bytes (grain and contact records; the header not counted).
    pub fn payload_bytes(&self) -> usize {
        std::mem::size_of_val(self.grains.as_slice())
            + std::mem::size_of_val(self.contacts.as_slice())
    }
}

/// [`payload_checksum`] of the payload these records make (grains, then
/// contacts), as a receiver computes it over the shared-memory words.
pub fn checksum_of(grains: &[GrainRecord], contacts: &[ContactRecord]) -> u64 {
    let mut words: Vec<u64> = Vec::with_capacity(grainflow_schemas::payload_words(
        grains.len(),
        contacts.len(),
    ));
    words.extend_from_slice(bytemuck::cast_slice(grains));
    words.extend_from_slice(bytemuck::cast_slice(contacts));
    payload_checksum(&words)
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
        assert_ne!(SynthFrame::new(100, 8).checksum, a.checksum);
    }
}
