//! The frame records of schemas/README.md, Frame records, exactly as they lie in shared memory.
//!
//! One frame is one iceoryx2 sample: a [`FrameHeader`] (the sample's user
//! header) and a payload of `u64` words holding `grain_count` [`GrainRecord`]s
//! followed by `contact_count` [`ContactRecord`]s. All records are
//! `#[repr(C)]`, 8-byte aligned, made of `u32`/`u64`/`f64` fields only, and have
//! no implicit padding (proved at compile time below and by `bytemuck::Pod`).
//! Everything is in the simulator's units (simulator/README.md, Units and default material: mean `d = 1`, `ρ = 6/π`,
//! `E* = 1`) and in native byte order (both processes run on one machine).
//!
//! 2D frames use the same layout: `z` components are zero and the angular
//! velocity is its `z` component (`angular_velocity[2]`).
//!
//! Sign conventions: a contact's `force` is the force **on grain `i`** by `j`;
//! `branch_i`/`branch_j` go from each grain's centre to the contact point (the
//! middle of the overlap). Plate forces are the forces of the grains on the
//! plate. Dissipation rates are energy per unit time over the step that
//! produced the frame (energy dissipated in that step divided by `Δt`).
//!
//! # Safety
//! The types here are read by another process straight out of shared memory,
//! so their layout is the contract. It holds when:
//! * every field is a plain number or an array of plain numbers (no pointers,
//!   references, heap data or `bool`: every bit pattern is a valid value, so a
//!   reader can never observe an invalid value, only a wrong one);
//! * both processes were built from the same [`SCHEMA_VERSION`] (checked on
//!   connect from the service attributes and again in every header);
//! * the type names passed to iceoryx2 (`#[type_name]`) are pinned, so that
//!   iceoryx2's own size/alignment check compares the same types;
//! * any change of a field, its order or its meaning bumps [`SCHEMA_VERSION`].

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use std::mem::{align_of, size_of, MaybeUninit};

/// Version of the record layout. Bump on any change of the records below.
pub const SCHEMA_VERSION: u32 = 1;

/// Grain kind codes of [`GrainRecord::kind`].
pub mod kind {
    /// A free grain.
    pub const FREE: u32 = 0;
    /// A grain glued to the bottom plate.
    pub const BOTTOM_PLATE: u32 = 1;
    /// A grain glued to the top plate.
    pub const TOP_PLATE: u32 = 2;
}

/// What a sample on the frame service is ([`FrameHeader::message`]).
pub mod message {
    /// A frame: header, grains, contacts.
    pub const FRAME: u32 = 0;
    /// The end-of-run marker: no records; `step` is the final step and
    /// [`super::FrameHeader::end_reason`] says why the run ended.
    pub const END_OF_RUN: u32 = 1;
    /// A checkpoint marker: no records; the simulator wrote a checkpoint at
    /// `step`, after every frame and thermo record up to that step and
    /// before any later one. `frame_index` is the next frame's (a marker
    /// takes no index). Subscribers that keep no state ignore it.
    pub const CHECKPOINT: u32 = 2;
}

/// Why a run ended ([`FrameHeader::end_reason`]).
pub mod end_reason {
    /// Not an end-of-run marker.
    pub const NONE: u32 = 0;
    /// All requested steps were run.
    pub const COMPLETED: u32 = 1;
    /// Stopped by SIGINT/SIGTERM.
    pub const INTERRUPTED: u32 = 2;
    /// Stopped by an error (numerical failure, a frame that does not fit, a
    /// subscriber that stopped reading in lossless mode).
    pub const FAILED: u32 = 3;

    /// A name for a reason code.
    pub fn name(code: u32) -> &'static str {
        match code {
            NONE => "none",
            COMPLETED => "completed",
            INTERRUPTED => "interrupted",
            FAILED => "failed",
            _ => "unknown",
        }
    }
}

/// Bit flags of [`ContactRecord::flags`].
pub mod contact_flags {
    /// The contact slides (Coulomb limit reached this step).
    pub const SLIDING: u32 = 1;
}

/// Length of the run id field.
pub const RUN_ID_LEN: usize = 32;

/// The header of every sample on the frame service (schemas/README.md, Frame records).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("grainflow::FrameHeader")]
pub struct FrameHeader {
    /// [`SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// 2 or 3.
    pub dim: u32,
    /// [`message`] code.
    pub message: u32,
    /// [`end_reason`] code (end-of-run marker only).
    pub end_reason: u32,
    /// Run id, UTF-8, zero padded.
    pub run_id: [u8; RUN_ID_LEN],
    /// Frame index: 0, 1, 2, … in publishing order (the end-of-run marker
    /// takes the next index). Gaps mean frames were lost.
    pub frame_index: u64,
    /// Simulation step of the frame.
    pub step: u64,
    /// Simulated time.
    pub time: f64,
    /// Time step.
    pub dt: f64,
    /// Box lengths (the y length is the initial cell height).
    pub box_lengths: [f64; 3],
    /// Cumulative rigid displacement of the bottom plate.
    pub bottom_displacement: [f64; 3],
    /// Cumulative rigid displacement of the top plate.
    pub top_displacement: [f64; 3],
    /// Velocity of the bottom plate.
    pub bottom_velocity: [f64; 3],
    /// Velocity of the top plate.
    pub top_velocity: [f64; 3],
    /// Force of the grains on the bottom plate.
    pub bottom_force: [f64; 3],
    /// Force of the grains on the top plate.
    pub top_force: [f64; 3],
    /// Gap between the plates' inner faces (0 without plates).
    pub plate_gap: f64,
    /// Imposed pressure on the top plate.
    pub pressure: f64,
    /// Gravity vector.
    pub gravity: [f64; 3],
    /// Number of grain records.
    pub grain_count: u64,
    /// Number of contact records.
    pub contact_count: u64,
    /// [`payload_checksum`] of the payload, or 0 when the writer did not
    /// compute one.
    pub checksum: u64,
}

impl Default for FrameHeader {
    fn default() -> Self {
        Zeroable::zeroed()
    }
}

impl FrameHeader {
    /// The run id as a string (up to the first zero byte).
    pub fn run_id_str(&self) -> &str {
        let n = self
            .run_id
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(RUN_ID_LEN);
        std::str::from_utf8(&self.run_id[..n]).unwrap_or("<invalid utf-8>")
    }
    /// Payload words this header announces.
    pub fn payload_words(&self) -> usize {
        payload_words(self.grain_count as usize, self.contact_count as usize)
    }
}

/// One grain (schemas/README.md, Frame records).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("grainflow::GrainRecord")]
pub struct GrainRecord {
    /// Grain id (stable over the run).
    pub id: u32,
    /// [`kind`] code.
    pub kind: u32,
    /// Radius.
    pub radius: f64,
    /// Mass.
    pub mass: f64,
    /// Position, wrapped into the box on periodic axes.
    pub position: [f64; 3],
    /// Velocity.
    pub velocity: [f64; 3],
    /// Angular velocity (2D: `[0, 0, ω]`).
    pub angular_velocity: [f64; 3],
}

/// One contact (schemas/README.md, Frame records): every contact with positive overlap, and the
/// contacts that opened during the frame's step (overlap ≤ 0, zero force)
/// whose dissipation in that step is non-zero, so that the contacts'
/// dissipation adds up to the simulator's dissipation rate.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("grainflow::ContactRecord")]
pub struct ContactRecord {
    /// Id of the first grain.
    pub i: u32,
    /// Id of the second grain.
    pub j: u32,
    /// [`contact_flags`] bits.
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
    /// Force on grain `i`.
    pub force: [f64; 3],
    /// Centre of `i` to the contact point.
    pub branch_i: [f64; 3],
    /// Centre of `j` to the contact point.
    pub branch_j: [f64; 3],
    /// Overlap `δ`.
    pub overlap: f64,
    /// Dissipation rate `χ_c` (sum of the three parts).
    pub dissipation: f64,
    /// Of which the normal dashpot.
    pub dissipation_dashpot: f64,
    /// Of which Coulomb slip.
    pub dissipation_slip: f64,
    /// Of which the change of tangential stiffness.
    pub dissipation_stiffness: f64,
}

impl ContactRecord {
    /// The stuck/sliding flag.
    pub fn sliding(&self) -> bool {
        self.flags & contact_flags::SLIDING != 0
    }
}

/// One thermo record (schemas/README.md, Frame records), on the thermo service.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("grainflow::ThermoRecord")]
pub struct ThermoRecord {
    /// [`SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// 2 or 3.
    pub dim: u32,
    /// Step.
    pub step: u64,
    /// Simulated time.
    pub time: f64,
    /// Translational kinetic energy of the free grains.
    pub kinetic: f64,
    /// Rotational kinetic energy of the free grains.
    pub rotational: f64,
    /// Gravitational potential energy.
    pub gravitational: f64,
    /// Normal elastic energy.
    pub normal_elastic: f64,
    /// Tangential elastic energy.
    pub tangential_elastic: f64,
    /// Sum of the stored energies.
    pub stored: f64,
    /// Cumulative dashpot dissipation.
    pub dissipated_dashpot: f64,
    /// Cumulative friction dissipation (slip plus stiffness change).
    pub dissipated_friction: f64,
    /// Of which slip.
    pub dissipated_slip: f64,
    /// Of which stiffness change.
    pub dissipated_stiffness: f64,
    /// Cumulative work of the bottom plate.
    pub work_bottom: f64,
    /// Cumulative work of the top plate.
    pub work_top: f64,
    /// `stored + dissipated − external work`.
    pub ledger: f64,
    /// Instantaneous power of the plates on the grains.
    pub wall_power: f64,
    /// Dissipation rate over the last step.
    pub dissipation_rate: f64,
    /// Gap between the plates' inner faces.
    pub plate_gap: f64,
    /// Force of the grains on the bottom plate.
    pub bottom_force: [f64; 3],
    /// Force of the grains on the top plate.
    pub top_force: [f64; 3],
    /// Top plate y velocity.
    pub top_velocity: f64,
    /// Contacts with positive overlap.
    pub contacts: u64,
}

/// Words of one grain record.
pub const GRAIN_WORDS: usize = size_of::<GrainRecord>() / 8;
/// Words of one contact record.
pub const CONTACT_WORDS: usize = size_of::<ContactRecord>() / 8;

// Compile-time proof of the documented sizes and of the 8-byte granularity
// the payload relies on (`bytemuck::Pod` proves the absence of padding).
const _: () = {
    assert!(size_of::<FrameHeader>() == 312);
    assert!(size_of::<GrainRecord>() == 96);
    assert!(size_of::<ContactRecord>() == 128);
    assert!(size_of::<ThermoRecord>() == 216);
    assert!(align_of::<FrameHeader>() == 8);
    assert!(align_of::<GrainRecord>() == 8);
    assert!(align_of::<ContactRecord>() == 8);
    assert!(align_of::<ThermoRecord>() == 8);
    assert!(size_of::<GrainRecord>().is_multiple_of(8));
    assert!(size_of::<ContactRecord>().is_multiple_of(8));
};

/// Payload words of a frame with `grains` grains and `contacts` contacts.
pub const fn payload_words(grains: usize, contacts: usize) -> usize {
    grains * GRAIN_WORDS + contacts * CONTACT_WORDS
}

/// A payload that does not match its header.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "frame {frame}: header announces {grains} grains and {contacts} contacts ({expected} words) but the payload has {actual} words"
)]
pub struct PayloadSizeError {
    /// Frame index.
    pub frame: u64,
    /// Announced grains.
    pub grains: u64,
    /// Announced contacts.
    pub contacts: u64,
    /// Words expected.
    pub expected: usize,
    /// Words present.
    pub actual: usize,
}

/// The grain and contact records of a frame, borrowed from its payload.
pub fn split_payload<'a>(
    header: &FrameHeader,
    words: &'a [u64],
) -> Result<(&'a [GrainRecord], &'a [ContactRecord]), PayloadSizeError> {
    let expected = header.payload_words();
    if words.len() != expected {
        return Err(PayloadSizeError {
            frame: header.frame_index,
            grains: header.grain_count,
            contacts: header.contact_count,
            expected,
            actual: words.len(),
        });
    }
    let (g, c) = words.split_at(header.grain_count as usize * GRAIN_WORDS);
    Ok((bytemuck::cast_slice(g), bytemuck::cast_slice(c)))
}

/// Views `grains + contacts` records' worth of uninitialised payload words as
/// uninitialised grain and contact records, so that the writer can build them
/// in place. Panics if `words` has not exactly [`payload_words`] words.
pub fn split_payload_uninit(
    words: &mut [MaybeUninit<u64>],
    grains: usize,
    contacts: usize,
) -> (
    &mut [MaybeUninit<GrainRecord>],
    &mut [MaybeUninit<ContactRecord>],
) {
    assert_eq!(words.len(), payload_words(grains, contacts));
    let (g, c) = words.split_at_mut(grains * GRAIN_WORDS);
    // SAFETY: `MaybeUninit<T>` has no validity invariant, so any memory of the
    // right size and alignment is a valid `[MaybeUninit<T>]`. Both record types
    // have alignment 8 = align_of::<u64>() and sizes GRAIN_WORDS·8 and
    // CONTACT_WORDS·8 (asserted at compile time above), so `g` (grains ·
    // GRAIN_WORDS words) and `c` (contacts · CONTACT_WORDS words) are exactly
    // `grains` and `contacts` records. The returned slices borrow `words`
    // mutably for their lifetime, so no alias exists.
    unsafe {
        (
            std::slice::from_raw_parts_mut(
                g.as_mut_ptr().cast::<MaybeUninit<GrainRecord>>(),
                grains,
            ),
            std::slice::from_raw_parts_mut(
                c.as_mut_ptr().cast::<MaybeUninit<ContactRecord>>(),
                contacts,
            ),
        )
    }
}

/// Checksum of a payload: a 64-bit multiply–xorshift hash over the words,
/// position dependent (a swapped pair of records changes it). Never 0.
pub fn payload_checksum(words: &[u64]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15 ^ words.len() as u64;
    for &w in words {
        h = (h ^ w).wrapping_mul(0xFF51_AFD7_ED55_8CCD);
        h ^= h >> 29;
    }
    h.max(1)
}

/// The run id as header bytes (truncated to [`RUN_ID_LEN`]).
pub fn run_id_bytes(id: &str) -> [u8; RUN_ID_LEN] {
    let mut b = [0u8; RUN_ID_LEN];
    let n = id.len().min(RUN_ID_LEN);
    b[..n].copy_from_slice(&id.as_bytes()[..n]);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_round_trip() {
        let g = GrainRecord {
            id: 7,
            kind: kind::TOP_PLATE,
            radius: 0.5,
            mass: 0.52,
            position: [1.0, 2.0, 3.0],
            velocity: [4.0, 5.0, 6.0],
            angular_velocity: [7.0, 8.0, 9.0],
        };
        let c = ContactRecord {
            i: 7,
            j: 9,
            flags: contact_flags::SLIDING,
            overlap: 1e-3,
            dissipation: 2.0,
            ..Default::default()
        };
        let mut words = vec![MaybeUninit::<u64>::uninit(); payload_words(2, 1)];
        let (gs, cs) = split_payload_uninit(&mut words, 2, 1);
        gs[0].write(g);
        gs[1].write(GrainRecord { id: 8, ..g });
        cs[0].write(c);
        let words: Vec<u64> = words
            .iter()
            .map(|w| {
                // SAFETY: every word was written through the three records above.
                unsafe { w.assume_init() }
            })
            .collect();
        let h = FrameHeader {
            grain_count: 2,
            contact_count: 1,
            ..Default::default()
        };
        let (rg, rc) = split_payload(&h, &words).unwrap();
        assert_eq!(rg, &[g, GrainRecord { id: 8, ..g }]);
        assert_eq!(rc, &[c]);
        assert!(rc[0].sliding());
        let bad = FrameHeader {
            grain_count: 3,
            ..h
        };
        let e = split_payload(&bad, &words).unwrap_err().to_string();
        assert!(e.contains("3 grains") && e.contains("40 words"), "{e}");
    }

    #[test]
    fn checksum_sees_order_and_content() {
        let a = [1u64, 2, 3, 4];
        let b = [1u64, 3, 2, 4];
        let c = [1u64, 2, 3, 5];
        assert_ne!(payload_checksum(&a), payload_checksum(&b));
        assert_ne!(payload_checksum(&a), payload_checksum(&c));
        assert_eq!(payload_checksum(&a), payload_checksum(&[1, 2, 3, 4]));
    }

    #[test]
    fn run_id_round_trip() {
        let h = FrameHeader {
            run_id: run_id_bytes("abc-12"),
            ..Default::default()
        };
        assert_eq!(h.run_id_str(), "abc-12");
    }
}
