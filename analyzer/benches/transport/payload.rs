//! The frame the transport benchmark sends: the testkit's synthetic records
//! ([`grainflow_testkit::frames::SynthFrame`]) and their payload checksum,
//! which the peer verifies on the warm-up frames.

use grainflow_schemas::{payload_checksum, ContactRecord, GrainRecord};
use grainflow_testkit::frames::SynthFrame;

/// One synthetic frame's records and their checksum.
#[derive(Clone, Debug)]
pub struct Payload {
    /// Grain records.
    pub grains: Vec<GrainRecord>,
    /// Contact records.
    pub contacts: Vec<ContactRecord>,
    /// [`payload_checksum`] of the payload words.
    pub checksum: u64,
}

impl Payload {
    /// [`SynthFrame::new`]`(grains, seed)` and its checksum.
    pub fn new(grains: usize, seed: u64) -> Self {
        let SynthFrame { grains, contacts } = SynthFrame::new(grains, seed);
        let checksum = checksum_of(&grains, &contacts);
        Payload {
            grains,
            contacts,
            checksum,
        }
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
    fn the_checksum_is_deterministic_and_tells_seeds_apart() {
        let a = Payload::new(100, 7);
        assert_eq!(a.checksum, Payload::new(100, 7).checksum);
        assert_eq!(a.checksum, checksum_of(&a.grains, &a.contacts));
        assert_ne!(Payload::new(100, 8).checksum, a.checksum);
    }
}
