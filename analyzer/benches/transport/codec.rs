//! The baseline's serialisation: what a serialising transport does to a
//! frame. Every field of the header and of every record is written one by one
//! as little-endian bytes into a `Vec<u8>` (the bincode/CDR pattern), and read
//! back one by one into a fresh `FrameHeader`, `Vec<GrainRecord>` and
//! `Vec<ContactRecord>`. The encoding has no padding, so an encoded frame has
//! exactly the bytes of the shared-memory frame (header + payload).

use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, RUN_ID_LEN};
use std::mem::size_of;

/// A byte string that is not an encoded frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the fields need.
    #[error("encoded frame truncated: {need} bytes needed at offset {at}, {len} present")]
    Truncated {
        /// Offset of the field.
        at: usize,
        /// Bytes the field needs.
        need: usize,
        /// Bytes present in all.
        len: usize,
    },
    /// Bytes left over after the announced records.
    #[error("encoded frame has {0} trailing bytes")]
    Trailing(usize),
    /// Counts that cannot be in memory.
    #[error("encoded frame announces {grains} grains and {contacts} contacts, more than its {len} bytes hold")]
    Counts {
        /// Grains announced.
        grains: u64,
        /// Contacts announced.
        contacts: u64,
        /// Bytes present.
        len: usize,
    },
}

/// Bytes of an encoded frame.
pub fn encoded_len(grains: usize, contacts: usize) -> usize {
    size_of::<FrameHeader>()
        + grains * size_of::<GrainRecord>()
        + contacts * size_of::<ContactRecord>()
}

struct Writer<'a>(&'a mut Vec<u8>);

impl Writer<'_> {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn v3(&mut self, v: &[f64; 3]) {
        for &x in v {
            self.f64(x);
        }
    }
}

/// Appends the encoding of a frame to `out`.
pub fn encode_frame(
    out: &mut Vec<u8>,
    h: &FrameHeader,
    grains: &[GrainRecord],
    contacts: &[ContactRecord],
) {
    out.reserve(encoded_len(grains.len(), contacts.len()));
    let mut w = Writer(out);
    w.u32(h.schema_version);
    w.u32(h.dim);
    w.u32(h.message);
    w.u32(h.end_reason);
    w.0.extend_from_slice(&h.run_id);
    w.u64(h.frame_index);
    w.u64(h.step);
    w.f64(h.time);
    w.f64(h.dt);
    for v in [
        &h.box_lengths,
        &h.bottom_displacement,
        &h.top_displacement,
        &h.bottom_velocity,
        &h.top_velocity,
        &h.bottom_force,
        &h.top_force,
    ] {
        w.v3(v);
    }
    w.f64(h.plate_gap);
    w.f64(h.pressure);
    w.v3(&h.gravity);
    w.u64(grains.len() as u64);
    w.u64(contacts.len() as u64);
    w.u64(h.checksum);
    for g in grains {
        w.u32(g.id);
        w.u32(g.kind);
        w.f64(g.radius);
        w.f64(g.mass);
        w.v3(&g.position);
        w.v3(&g.velocity);
        w.v3(&g.angular_velocity);
    }
    for c in contacts {
        w.u32(c.i);
        w.u32(c.j);
        w.u32(c.flags);
        w.u32(c.reserved);
        w.v3(&c.force);
        w.v3(&c.branch_i);
        w.v3(&c.branch_j);
        w.f64(c.overlap);
        w.f64(c.dissipation);
        w.f64(c.dissipation_dashpot);
        w.f64(c.dissipation_slip);
        w.f64(c.dissipation_stiffness);
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let end = self.at + N;
        let b = self.bytes.get(self.at..end).ok_or(DecodeError::Truncated {
            at: self.at,
            need: N,
            len: self.bytes.len(),
        })?;
        self.at = end;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        Ok(a)
    }
    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn u64(&mut self) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.take()?))
    }
    fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.take()?))
    }
    fn v3(&mut self) -> Result<[f64; 3], DecodeError> {
        Ok([self.f64()?, self.f64()?, self.f64()?])
    }
}

/// A decoded frame.
pub type Decoded = (FrameHeader, Vec<GrainRecord>, Vec<ContactRecord>);

/// Decodes one frame (all of `bytes`).
pub fn decode_frame(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    let mut r = Reader { bytes, at: 0 };
    let mut h = FrameHeader {
        schema_version: r.u32()?,
        dim: r.u32()?,
        message: r.u32()?,
        end_reason: r.u32()?,
        run_id: r.take::<RUN_ID_LEN>()?,
        frame_index: r.u64()?,
        step: r.u64()?,
        time: r.f64()?,
        dt: r.f64()?,
        ..Default::default()
    };
    h.box_lengths = r.v3()?;
    h.bottom_displacement = r.v3()?;
    h.top_displacement = r.v3()?;
    h.bottom_velocity = r.v3()?;
    h.top_velocity = r.v3()?;
    h.bottom_force = r.v3()?;
    h.top_force = r.v3()?;
    h.plate_gap = r.f64()?;
    h.pressure = r.f64()?;
    h.gravity = r.v3()?;
    h.grain_count = r.u64()?;
    h.contact_count = r.u64()?;
    h.checksum = r.u64()?;
    let (ng, nc) = (h.grain_count, h.contact_count);
    let fits = (ng as u128) * size_of::<GrainRecord>() as u128
        + (nc as u128) * size_of::<ContactRecord>() as u128
        <= (bytes.len() - r.at) as u128;
    if !fits {
        return Err(DecodeError::Counts {
            grains: ng,
            contacts: nc,
            len: bytes.len(),
        });
    }
    let mut grains = Vec::with_capacity(ng as usize);
    for _ in 0..ng {
        grains.push(GrainRecord {
            id: r.u32()?,
            kind: r.u32()?,
            radius: r.f64()?,
            mass: r.f64()?,
            position: r.v3()?,
            velocity: r.v3()?,
            angular_velocity: r.v3()?,
        });
    }
    let mut contacts = Vec::with_capacity(nc as usize);
    for _ in 0..nc {
        contacts.push(ContactRecord {
            i: r.u32()?,
            j: r.u32()?,
            flags: r.u32()?,
            reserved: r.u32()?,
            force: r.v3()?,
            branch_i: r.v3()?,
            branch_j: r.v3()?,
            overlap: r.f64()?,
            dissipation: r.f64()?,
            dissipation_dashpot: r.f64()?,
            dissipation_slip: r.f64()?,
            dissipation_stiffness: r.f64()?,
        });
    }
    if r.at != bytes.len() {
        return Err(DecodeError::Trailing(bytes.len() - r.at));
    }
    Ok((h, grains, contacts))
}

#[cfg(test)]
mod tests {
    use super::super::payload::Payload;
    use super::*;

    #[test]
    fn round_trip() {
        let f = Payload::new(50, 3);
        let h = FrameHeader {
            schema_version: 1,
            dim: 3,
            frame_index: 9,
            time: 12.5,
            gravity: [0.0, -1.0, 0.0],
            grain_count: 50,
            contact_count: 150,
            checksum: f.checksum,
            run_id: grainflow_schemas::records::run_id_bytes("bench"),
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode_frame(&mut buf, &h, &f.grains, &f.contacts);
        assert_eq!(buf.len(), encoded_len(50, 150));
        // Little-endian field by field is the in-memory layout on x86/ARM.
        if cfg!(target_endian = "little") {
            assert_eq!(&buf[..size_of::<FrameHeader>()], bytemuck::bytes_of(&h));
        }
        let (h2, g, c) = decode_frame(&buf).unwrap();
        assert_eq!(h2, h);
        assert_eq!(g, f.grains);
        assert_eq!(c, f.contacts);
        assert!(matches!(
            decode_frame(&buf[..buf.len() - 1]),
            Err(DecodeError::Counts { .. })
        ));
        buf.push(0);
        assert_eq!(decode_frame(&buf), Err(DecodeError::Trailing(1)));
    }
}
