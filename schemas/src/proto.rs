//! The protobuf schemas of a recording (`schemas/proto/*.proto`) and their
//! conversions to and from the [`crate::records`].
//!
//! The `.proto` files are compiled at build time by protox (pure Rust) into
//! one binary FileDescriptorSet, [`FILE_DESCRIPTOR_SET`], which a recording
//! embeds as the schema data of every channel (MCAP schema encoding
//! `protobuf`), so any MCAP tool decodes the messages with no generated code.
//!
//! The Rust message types below are hand-written `prost::Message` mirrors of
//! the `.proto` messages (no `prost-build`); the unit tests decode their
//! encoded bytes through `prost_reflect::DynamicMessage` built from the
//! embedded descriptor and compare every field by name, so the mirror cannot
//! drift from the `.proto` files.
//!
//! Grain and contact records travel as [`PackedRecords`]: the exact bytes of
//! the `#[repr(C)]` [`GrainRecord`]/[`ContactRecord`] arrays (little-endian:
//! the build refuses a big-endian target) with the stride and a field
//! description ([`grain_fields`], [`contact_fields`]), so a reader decodes a
//! frame's records with one `numpy.frombuffer`. Headers and thermo records are
//! ordinary messages; their scalar doubles have explicit presence so that every
//! value (also `-0.0`) round-trips bit for bit.

use crate::records::{self, ContactRecord, GrainRecord, ThermoRecord, RUN_ID_LEN};
use std::mem::{offset_of, size_of};

// The packed arrays are the in-memory bytes of the records, which are the
// little-endian bytes the schema promises only on a little-endian machine.
const _: () = assert!(
    cfg!(target_endian = "little"),
    "grainflow recordings store records as little-endian bytes; big-endian targets are not supported"
);

/// The binary `FileDescriptorSet` of `schemas/proto` (all files, imports
/// included), as embedded in every recording's channel schemas.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/grainflow.fds"));

/// Fully qualified message names (the MCAP schema names).
pub mod names {
    /// [`super::FrameHeader`].
    pub const FRAME_HEADER: &str = "grainflow.FrameHeader";
    /// [`super::PackedRecords`].
    pub const PACKED_RECORDS: &str = "grainflow.PackedRecords";
    /// [`super::Thermo`].
    pub const THERMO: &str = "grainflow.Thermo";
    /// [`super::Report`].
    pub const REPORT: &str = "grainflow.Report";
    /// [`super::foxglove::PointCloud`].
    pub const POINT_CLOUD: &str = "foxglove.PointCloud";
    /// `record_type` of grain [`super::PackedRecords`].
    pub const GRAIN_RECORD: &str = "grainflow.GrainRecord";
    /// `record_type` of contact [`super::PackedRecords`].
    pub const CONTACT_RECORD: &str = "grainflow.ContactRecord";
}

/// Numeric type of a [`PackedField`] (foxglove's `NumericType` values plus the
/// 64-bit integers).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum NumericType {
    /// Unknown.
    Unknown = 0,
    /// `u8`.
    Uint8 = 1,
    /// `i8`.
    Int8 = 2,
    /// `u16`.
    Uint16 = 3,
    /// `i16`.
    Int16 = 4,
    /// `u32`.
    Uint32 = 5,
    /// `i32`.
    Int32 = 6,
    /// `f32`.
    Float32 = 7,
    /// `f64`.
    Float64 = 8,
    /// `u64`.
    Uint64 = 9,
    /// `i64`.
    Int64 = 10,
}

/// One field of a packed record: `count` values of `type` from byte `offset`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct PackedField {
    /// Field name (the record's Rust field name).
    #[prost(string, tag = "1")]
    pub name: String,
    /// Byte offset in the record.
    #[prost(uint32, tag = "2")]
    pub offset: u32,
    /// [`NumericType`] code.
    #[prost(enumeration = "NumericType", tag = "3")]
    pub r#type: i32,
    /// Number of consecutive values (3 for a vector).
    #[prost(uint32, tag = "4")]
    pub count: u32,
}

/// A frame header (`grainflow.FrameHeader`), see [`records::FrameHeader`].
#[allow(missing_docs)] // field for field the documented records::FrameHeader
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameHeader {
    #[prost(uint32, tag = "1")]
    pub schema_version: u32,
    #[prost(uint32, tag = "2")]
    pub dim: u32,
    #[prost(uint32, tag = "3")]
    pub message: u32,
    #[prost(uint32, tag = "4")]
    pub end_reason: u32,
    #[prost(string, tag = "5")]
    pub run_id: String,
    #[prost(uint64, tag = "6")]
    pub frame_index: u64,
    #[prost(uint64, tag = "7")]
    pub step: u64,
    #[prost(double, optional, tag = "8")]
    pub time: Option<f64>,
    #[prost(double, optional, tag = "9")]
    pub dt: Option<f64>,
    #[prost(double, repeated, tag = "10")]
    pub box_lengths: Vec<f64>,
    #[prost(double, repeated, tag = "11")]
    pub bottom_displacement: Vec<f64>,
    #[prost(double, repeated, tag = "12")]
    pub top_displacement: Vec<f64>,
    #[prost(double, repeated, tag = "13")]
    pub bottom_velocity: Vec<f64>,
    #[prost(double, repeated, tag = "14")]
    pub top_velocity: Vec<f64>,
    #[prost(double, repeated, tag = "15")]
    pub bottom_force: Vec<f64>,
    #[prost(double, repeated, tag = "16")]
    pub top_force: Vec<f64>,
    #[prost(double, optional, tag = "17")]
    pub plate_gap: Option<f64>,
    #[prost(double, optional, tag = "18")]
    pub pressure: Option<f64>,
    #[prost(double, repeated, tag = "19")]
    pub gravity: Vec<f64>,
    #[prost(uint64, tag = "20")]
    pub grain_count: u64,
    #[prost(uint64, tag = "21")]
    pub contact_count: u64,
    #[prost(uint64, tag = "22")]
    pub checksum: u64,
}

/// The grain or contact records of one frame (`grainflow.PackedRecords`).
#[derive(Clone, PartialEq, prost::Message)]
pub struct PackedRecords {
    /// Frame index (joins the message to its header).
    #[prost(uint64, tag = "1")]
    pub frame_index: u64,
    /// Step of the frame.
    #[prost(uint64, tag = "2")]
    pub step: u64,
    /// [`names::GRAIN_RECORD`] or [`names::CONTACT_RECORD`].
    #[prost(string, tag = "3")]
    pub record_type: String,
    /// Bytes per record.
    #[prost(uint32, tag = "4")]
    pub stride: u32,
    /// Number of records.
    #[prost(uint64, tag = "5")]
    pub count: u64,
    /// Layout of one record.
    #[prost(message, repeated, tag = "6")]
    pub fields: Vec<PackedField>,
    /// `count × stride` bytes of little-endian records.
    #[prost(bytes = "vec", tag = "7")]
    pub data: Vec<u8>,
}

/// A thermo record (`grainflow.Thermo`), see [`records::ThermoRecord`].
#[allow(missing_docs)] // field for field the documented records::ThermoRecord
#[derive(Clone, PartialEq, prost::Message)]
pub struct Thermo {
    #[prost(uint32, tag = "1")]
    pub schema_version: u32,
    #[prost(uint32, tag = "2")]
    pub dim: u32,
    #[prost(uint64, tag = "3")]
    pub step: u64,
    #[prost(double, optional, tag = "4")]
    pub time: Option<f64>,
    #[prost(double, optional, tag = "5")]
    pub kinetic: Option<f64>,
    #[prost(double, optional, tag = "6")]
    pub rotational: Option<f64>,
    #[prost(double, optional, tag = "7")]
    pub gravitational: Option<f64>,
    #[prost(double, optional, tag = "8")]
    pub normal_elastic: Option<f64>,
    #[prost(double, optional, tag = "9")]
    pub tangential_elastic: Option<f64>,
    #[prost(double, optional, tag = "10")]
    pub stored: Option<f64>,
    #[prost(double, optional, tag = "11")]
    pub dissipated_dashpot: Option<f64>,
    #[prost(double, optional, tag = "12")]
    pub dissipated_friction: Option<f64>,
    #[prost(double, optional, tag = "13")]
    pub dissipated_slip: Option<f64>,
    #[prost(double, optional, tag = "14")]
    pub dissipated_stiffness: Option<f64>,
    #[prost(double, optional, tag = "15")]
    pub work_bottom: Option<f64>,
    #[prost(double, optional, tag = "16")]
    pub work_top: Option<f64>,
    #[prost(double, optional, tag = "17")]
    pub ledger: Option<f64>,
    #[prost(double, optional, tag = "18")]
    pub wall_power: Option<f64>,
    #[prost(double, optional, tag = "19")]
    pub dissipation_rate: Option<f64>,
    #[prost(double, optional, tag = "20")]
    pub plate_gap: Option<f64>,
    #[prost(double, repeated, tag = "21")]
    pub bottom_force: Vec<f64>,
    #[prost(double, repeated, tag = "22")]
    pub top_force: Vec<f64>,
    #[prost(double, optional, tag = "23")]
    pub top_velocity: Option<f64>,
    #[prost(uint64, tag = "24")]
    pub contacts: u64,
}

/// An analyzer report (`grainflow.Report`): its name and JSON text.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Report {
    /// Report name (`profiles`, `summary`).
    #[prost(string, tag = "1")]
    pub name: String,
    /// The report as JSON.
    #[prost(string, tag = "2")]
    pub json: String,
}

/// The subset of Foxglove's schemas used for the optional point-cloud
/// channel (`schemas/proto/foxglove/PointCloud.proto`).
pub mod foxglove {
    /// `google.protobuf.Timestamp`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Timestamp {
        /// Seconds.
        #[prost(int64, tag = "1")]
        pub seconds: i64,
        /// Nanoseconds, `0..1e9`.
        #[prost(int32, tag = "2")]
        pub nanos: i32,
    }
    /// `foxglove.Vector3`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Vector3 {
        /// x.
        #[prost(double, tag = "1")]
        pub x: f64,
        /// y.
        #[prost(double, tag = "2")]
        pub y: f64,
        /// z.
        #[prost(double, tag = "3")]
        pub z: f64,
    }
    /// `foxglove.Quaternion`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Quaternion {
        /// x.
        #[prost(double, tag = "1")]
        pub x: f64,
        /// y.
        #[prost(double, tag = "2")]
        pub y: f64,
        /// z.
        #[prost(double, tag = "3")]
        pub z: f64,
        /// w.
        #[prost(double, tag = "4")]
        pub w: f64,
    }
    /// `foxglove.Pose`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Pose {
        /// Position.
        #[prost(message, optional, tag = "1")]
        pub position: Option<Vector3>,
        /// Orientation.
        #[prost(message, optional, tag = "2")]
        pub orientation: Option<Quaternion>,
    }
    /// `foxglove.PackedElementField` (type codes as [`super::NumericType`]).
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct PackedElementField {
        /// Name.
        #[prost(string, tag = "1")]
        pub name: String,
        /// Byte offset in a point.
        #[prost(fixed32, tag = "2")]
        pub offset: u32,
        /// Numeric type code (1..=8 only).
        #[prost(int32, tag = "3")]
        pub r#type: i32,
    }
    /// `foxglove.PointCloud`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct PointCloud {
        /// Time of the cloud.
        #[prost(message, optional, tag = "1")]
        pub timestamp: Option<Timestamp>,
        /// Frame of reference.
        #[prost(string, tag = "2")]
        pub frame_id: String,
        /// Origin of the cloud in that frame.
        #[prost(message, optional, tag = "3")]
        pub pose: Option<Pose>,
        /// Bytes per point.
        #[prost(fixed32, tag = "4")]
        pub point_stride: u32,
        /// Fields of a point.
        #[prost(message, repeated, tag = "5")]
        pub fields: Vec<PackedElementField>,
        /// Points.
        #[prost(bytes = "vec", tag = "6")]
        pub data: Vec<u8>,
    }
}

/// A message that does not convert back to a record.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    /// A vector field without exactly 3 components.
    #[error("{message}.{field}: expected 3 components, found {found}")]
    VectorLength {
        /// Message name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Components found.
        found: usize,
    },
    /// A run id longer than [`RUN_ID_LEN`] bytes.
    #[error("run id {0:?} is longer than {RUN_ID_LEN} bytes")]
    RunIdTooLong(String),
    /// Packed records of another type or layout than this build's.
    #[error("frame {frame}: {what}: the recorded layout ({found}) differs from this build's ({expected})")]
    Layout {
        /// Frame index.
        frame: u64,
        /// Record type.
        what: &'static str,
        /// This build's layout.
        expected: String,
        /// The message's.
        found: String,
    },
    /// A message that is not valid protobuf.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// `data` is not `count × stride` bytes.
    #[error("frame {frame}: {what}: {count} records of {stride} bytes announced, {actual} bytes present")]
    DataLength {
        /// Frame index.
        frame: u64,
        /// Record type.
        what: &'static str,
        /// Announced records.
        count: u64,
        /// Bytes per record.
        stride: u32,
        /// Bytes present.
        actual: usize,
    },
}

fn v3(v: &[f64; 3]) -> Vec<f64> {
    v.to_vec()
}

fn arr3(message: &'static str, field: &'static str, v: &[f64]) -> Result<[f64; 3], ProtoError> {
    v.try_into().map_err(|_| ProtoError::VectorLength {
        message,
        field,
        found: v.len(),
    })
}

impl From<&records::FrameHeader> for FrameHeader {
    fn from(h: &records::FrameHeader) -> Self {
        FrameHeader {
            schema_version: h.schema_version,
            dim: h.dim,
            message: h.message,
            end_reason: h.end_reason,
            run_id: h.run_id_str().to_string(),
            frame_index: h.frame_index,
            step: h.step,
            time: Some(h.time),
            dt: Some(h.dt),
            box_lengths: v3(&h.box_lengths),
            bottom_displacement: v3(&h.bottom_displacement),
            top_displacement: v3(&h.top_displacement),
            bottom_velocity: v3(&h.bottom_velocity),
            top_velocity: v3(&h.top_velocity),
            bottom_force: v3(&h.bottom_force),
            top_force: v3(&h.top_force),
            plate_gap: Some(h.plate_gap),
            pressure: Some(h.pressure),
            gravity: v3(&h.gravity),
            grain_count: h.grain_count,
            contact_count: h.contact_count,
            checksum: h.checksum,
        }
    }
}

impl FrameHeader {
    /// Back to the record (an absent double is 0).
    pub fn to_record(&self) -> Result<records::FrameHeader, ProtoError> {
        const M: &str = "FrameHeader";
        if self.run_id.len() > RUN_ID_LEN {
            return Err(ProtoError::RunIdTooLong(self.run_id.clone()));
        }
        Ok(records::FrameHeader {
            schema_version: self.schema_version,
            dim: self.dim,
            message: self.message,
            end_reason: self.end_reason,
            run_id: records::run_id_bytes(&self.run_id),
            frame_index: self.frame_index,
            step: self.step,
            time: self.time.unwrap_or(0.0),
            dt: self.dt.unwrap_or(0.0),
            box_lengths: arr3(M, "box_lengths", &self.box_lengths)?,
            bottom_displacement: arr3(M, "bottom_displacement", &self.bottom_displacement)?,
            top_displacement: arr3(M, "top_displacement", &self.top_displacement)?,
            bottom_velocity: arr3(M, "bottom_velocity", &self.bottom_velocity)?,
            top_velocity: arr3(M, "top_velocity", &self.top_velocity)?,
            bottom_force: arr3(M, "bottom_force", &self.bottom_force)?,
            top_force: arr3(M, "top_force", &self.top_force)?,
            plate_gap: self.plate_gap.unwrap_or(0.0),
            pressure: self.pressure.unwrap_or(0.0),
            gravity: arr3(M, "gravity", &self.gravity)?,
            grain_count: self.grain_count,
            contact_count: self.contact_count,
            checksum: self.checksum,
        })
    }
}

impl From<&ThermoRecord> for Thermo {
    fn from(t: &ThermoRecord) -> Self {
        Thermo {
            schema_version: t.schema_version,
            dim: t.dim,
            step: t.step,
            time: Some(t.time),
            kinetic: Some(t.kinetic),
            rotational: Some(t.rotational),
            gravitational: Some(t.gravitational),
            normal_elastic: Some(t.normal_elastic),
            tangential_elastic: Some(t.tangential_elastic),
            stored: Some(t.stored),
            dissipated_dashpot: Some(t.dissipated_dashpot),
            dissipated_friction: Some(t.dissipated_friction),
            dissipated_slip: Some(t.dissipated_slip),
            dissipated_stiffness: Some(t.dissipated_stiffness),
            work_bottom: Some(t.work_bottom),
            work_top: Some(t.work_top),
            ledger: Some(t.ledger),
            wall_power: Some(t.wall_power),
            dissipation_rate: Some(t.dissipation_rate),
            plate_gap: Some(t.plate_gap),
            bottom_force: v3(&t.bottom_force),
            top_force: v3(&t.top_force),
            top_velocity: Some(t.top_velocity),
            contacts: t.contacts,
        }
    }
}

impl Thermo {
    /// Back to the record (an absent double is 0).
    pub fn to_record(&self) -> Result<ThermoRecord, ProtoError> {
        const M: &str = "Thermo";
        let d = |v: Option<f64>| v.unwrap_or(0.0);
        Ok(ThermoRecord {
            schema_version: self.schema_version,
            dim: self.dim,
            step: self.step,
            time: d(self.time),
            kinetic: d(self.kinetic),
            rotational: d(self.rotational),
            gravitational: d(self.gravitational),
            normal_elastic: d(self.normal_elastic),
            tangential_elastic: d(self.tangential_elastic),
            stored: d(self.stored),
            dissipated_dashpot: d(self.dissipated_dashpot),
            dissipated_friction: d(self.dissipated_friction),
            dissipated_slip: d(self.dissipated_slip),
            dissipated_stiffness: d(self.dissipated_stiffness),
            work_bottom: d(self.work_bottom),
            work_top: d(self.work_top),
            ledger: d(self.ledger),
            wall_power: d(self.wall_power),
            dissipation_rate: d(self.dissipation_rate),
            plate_gap: d(self.plate_gap),
            bottom_force: arr3(M, "bottom_force", &self.bottom_force)?,
            top_force: arr3(M, "top_force", &self.top_force)?,
            top_velocity: d(self.top_velocity),
            contacts: self.contacts,
        })
    }
}

fn field(name: &str, offset: usize, t: NumericType, count: u32) -> PackedField {
    PackedField {
        name: name.to_string(),
        offset: offset as u32,
        r#type: t as i32,
        count,
    }
}

/// The layout of a [`GrainRecord`] (stride `size_of::<GrainRecord>()` = 96).
pub fn grain_fields() -> Vec<PackedField> {
    use NumericType::{Float64, Uint32};
    vec![
        field("id", offset_of!(GrainRecord, id), Uint32, 1),
        field("kind", offset_of!(GrainRecord, kind), Uint32, 1),
        field("radius", offset_of!(GrainRecord, radius), Float64, 1),
        field("mass", offset_of!(GrainRecord, mass), Float64, 1),
        field("position", offset_of!(GrainRecord, position), Float64, 3),
        field("velocity", offset_of!(GrainRecord, velocity), Float64, 3),
        field(
            "angular_velocity",
            offset_of!(GrainRecord, angular_velocity),
            Float64,
            3,
        ),
    ]
}

/// The layout of a [`ContactRecord`] (stride `size_of::<ContactRecord>()` = 128).
pub fn contact_fields() -> Vec<PackedField> {
    use NumericType::{Float64, Uint32};
    vec![
        field("i", offset_of!(ContactRecord, i), Uint32, 1),
        field("j", offset_of!(ContactRecord, j), Uint32, 1),
        field("flags", offset_of!(ContactRecord, flags), Uint32, 1),
        field("reserved", offset_of!(ContactRecord, reserved), Uint32, 1),
        field("force", offset_of!(ContactRecord, force), Float64, 3),
        field("branch_i", offset_of!(ContactRecord, branch_i), Float64, 3),
        field("branch_j", offset_of!(ContactRecord, branch_j), Float64, 3),
        field("overlap", offset_of!(ContactRecord, overlap), Float64, 1),
        field(
            "dissipation",
            offset_of!(ContactRecord, dissipation),
            Float64,
            1,
        ),
        field(
            "dissipation_dashpot",
            offset_of!(ContactRecord, dissipation_dashpot),
            Float64,
            1,
        ),
        field(
            "dissipation_slip",
            offset_of!(ContactRecord, dissipation_slip),
            Float64,
            1,
        ),
        field(
            "dissipation_stiffness",
            offset_of!(ContactRecord, dissipation_stiffness),
            Float64,
            1,
        ),
    ]
}

/// A record type that travels packed: its name and layout.
pub trait Packed: bytemuck::Pod {
    /// [`PackedRecords::record_type`].
    const RECORD_TYPE: &'static str;
    /// The field description (built once per process).
    fn fields() -> &'static [PackedField];
}

impl Packed for GrainRecord {
    const RECORD_TYPE: &'static str = names::GRAIN_RECORD;
    fn fields() -> &'static [PackedField] {
        static FIELDS: std::sync::OnceLock<Vec<PackedField>> = std::sync::OnceLock::new();
        FIELDS.get_or_init(grain_fields)
    }
}

impl Packed for ContactRecord {
    const RECORD_TYPE: &'static str = names::CONTACT_RECORD;
    fn fields() -> &'static [PackedField] {
        static FIELDS: std::sync::OnceLock<Vec<PackedField>> = std::sync::OnceLock::new();
        FIELDS.get_or_init(contact_fields)
    }
}

fn describe(record_type: &str, stride: u32, fields: &[PackedField]) -> String {
    let f: Vec<String> = fields
        .iter()
        .map(|f| format!("{}@{}:{}x{}", f.name, f.offset, f.r#type, f.count))
        .collect();
    format!("{record_type}, stride {stride}, [{}]", f.join(" "))
}

/// The tag of [`PackedRecords::data`].
const DATA_TAG: u32 = 7;

impl PackedRecords {
    /// Packs `records` (their in-memory little-endian bytes).
    pub fn pack<T: Packed>(frame_index: u64, step: u64, records: &[T]) -> Self {
        PackedRecords {
            frame_index,
            step,
            record_type: T::RECORD_TYPE.to_string(),
            stride: size_of::<T>() as u32,
            count: records.len() as u64,
            fields: T::fields().to_vec(),
            data: bytemuck::cast_slice(records).to_vec(),
        }
    }

    /// Appends the encoding of [`PackedRecords::pack`]`(frame_index, step,
    /// records)` to `buf` without copying the records into a message first:
    /// the message is encoded without its `data` (field 7, the last one, so
    /// prost would write it last too), then field 7 is appended straight from
    /// the records' bytes. The bytes are the same as prost's (unit test).
    pub fn encode_packed<T: Packed>(frame_index: u64, step: u64, records: &[T], buf: &mut Vec<u8>) {
        use prost::Message;
        let head = PackedRecords {
            count: records.len() as u64,
            ..Self::pack::<T>(frame_index, step, &[])
        };
        head.encode(buf).expect("a Vec<u8> grows as needed");
        let bytes: &[u8] = bytemuck::cast_slice(records);
        if !bytes.is_empty() {
            prost::encoding::encode_key(DATA_TAG, prost::encoding::WireType::LengthDelimited, buf);
            prost::encoding::encode_varint(bytes.len() as u64, buf);
            buf.extend_from_slice(bytes);
        }
    }

    /// Unpacks into `out` (replacing its contents; an aligned buffer the caller reuses
    /// from frame to frame): the bytes are copied into `out`'s storage, so the
    /// records are correctly aligned whatever the alignment of `data`. Fails
    /// when the record type, stride or field layout is not this build's or the
    /// data length does not match.
    pub fn unpack_into<T: Packed>(&self, out: &mut Vec<T>) -> Result<(), ProtoError> {
        self.unpack_data_into(&self.data, out)
    }

    /// [`PackedRecords::unpack_into`] with the records' bytes given apart
    /// (`self.data` is ignored): the second half of
    /// [`PackedRecords::decode_borrowed`].
    pub fn unpack_data_into<T: Packed>(
        &self,
        data: &[u8],
        out: &mut Vec<T>,
    ) -> Result<(), ProtoError> {
        let what = T::RECORD_TYPE;
        let stride = size_of::<T>() as u32;
        let fields = T::fields();
        if self.record_type != what || self.stride != stride || self.fields != fields {
            return Err(ProtoError::Layout {
                frame: self.frame_index,
                what,
                expected: describe(what, stride, fields),
                found: describe(&self.record_type, self.stride, &self.fields),
            });
        }
        let n = usize::try_from(self.count).ok();
        let expected_len = n.and_then(|n| n.checked_mul(stride as usize));
        if expected_len != Some(data.len()) {
            return Err(ProtoError::DataLength {
                frame: self.frame_index,
                what,
                count: self.count,
                stride,
                actual: data.len(),
            });
        }
        // Every record is overwritten below: only records beyond the
        // buffer's current length need initialising.
        let n = n.unwrap_or(0);
        out.resize(n, T::zeroed());
        bytemuck::cast_slice_mut::<T, u8>(out).copy_from_slice(data);
        Ok(())
    }

    /// Decodes an encoded message without copying its records: returns the
    /// message without `data` and the bytes of `data` as a slice of
    /// `encoded` (protobuf's rule for a field given twice holds: the last
    /// one counts). The other fields are decoded by prost.
    /// [`ProtoError::Malformed`] for input that is not valid protobuf.
    pub fn decode_borrowed(encoded: &[u8]) -> Result<(Self, &[u8]), ProtoError> {
        use prost::encoding::{decode_key, decode_varint, skip_field, DecodeContext, WireType};
        use prost::Message;
        let malformed = |e: prost::DecodeError| ProtoError::Malformed(e.to_string());
        let mut message = Self::default();
        let mut data: &[u8] = &[];
        let mut rest = encoded;
        while !rest.is_empty() {
            let start = rest;
            let (tag, wire) = decode_key(&mut rest).map_err(malformed)?;
            let value = rest;
            skip_field(wire, tag, &mut rest, DecodeContext::default()).map_err(malformed)?;
            if tag == DATA_TAG && wire == WireType::LengthDelimited {
                // The length prefix, then exactly the bytes skip_field skipped.
                let mut body = &value[..value.len() - rest.len()];
                decode_varint(&mut body).map_err(malformed)?;
                data = body;
            } else {
                // Protobuf concatenation: merging field by field is decoding
                // the fields together.
                message
                    .merge(&start[..start.len() - rest.len()])
                    .map_err(malformed)?;
            }
        }
        Ok((message, data))
    }
}

#[cfg(test)]
mod encode_tests {
    use super::*;
    use prost::Message;

    #[test]
    fn encode_packed_gives_prost_s_bytes() {
        // Independent reference: prost's own encoding of the packed message.
        let grains: Vec<GrainRecord> = (0..5)
            .map(|i| GrainRecord {
                id: i,
                radius: 0.5 + i as f64,
                position: [1.0, 2.0 * i as f64, 3.0],
                ..Default::default()
            })
            .collect();
        for n in [0, 1, 5] {
            let mut ours = vec![0xAB];
            PackedRecords::encode_packed(7, 700, &grains[..n], &mut ours);
            let mut reference = vec![0xAB];
            PackedRecords::pack(7, 700, &grains[..n])
                .encode(&mut reference)
                .unwrap();
            assert_eq!(ours, reference, "{n} records");
        }
        let contacts = vec![ContactRecord::default(); 3];
        let mut ours = Vec::new();
        PackedRecords::encode_packed(1, 2, &contacts, &mut ours);
        assert_eq!(ours, PackedRecords::pack(1, 2, &contacts).encode_to_vec());
    }

    #[test]
    fn borrowed_decode_equals_prost_s_decode() {
        // Independent reference: prost's decode of the whole message, then
        // unpack_into; the borrowed route must give the same message and
        // records, with `data` pointing into the encoded bytes.
        let grains: Vec<GrainRecord> = (0..7)
            .map(|i| GrainRecord {
                id: i,
                mass: 1.5 * i as f64,
                velocity: [0.25, -(i as f64), 1e-9],
                ..Default::default()
            })
            .collect();
        for n in [0, 1, 7] {
            let bytes = PackedRecords::pack(9, 900, &grains[..n]).encode_to_vec();
            let full = PackedRecords::decode(bytes.as_slice()).unwrap();
            let (head, data) = PackedRecords::decode_borrowed(&bytes).unwrap();
            assert_eq!(
                head,
                PackedRecords {
                    data: Vec::new(),
                    ..full.clone()
                }
            );
            assert_eq!(data, full.data.as_slice());
            if n > 0 {
                let inside = bytes.as_ptr_range();
                assert!(inside.contains(&data.as_ptr()), "{n} records: not borrowed");
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            full.unpack_into::<GrainRecord>(&mut a).unwrap();
            head.unpack_data_into::<GrainRecord>(data, &mut b).unwrap();
            assert_eq!(a, b);
        }
        // A repeated `data` field: the last one counts, as for prost.
        let mut twice = PackedRecords::pack(1, 1, &grains[..1]).encode_to_vec();
        twice.extend(PackedRecords::pack(1, 1, &grains[1..2]).encode_to_vec());
        let full = PackedRecords::decode(twice.as_slice()).unwrap();
        let (_, data) = PackedRecords::decode_borrowed(&twice).unwrap();
        assert_eq!(data, full.data.as_slice());
        // Truncated input is an error, never a panic, at every cut.
        let bytes = PackedRecords::pack(3, 30, &grains).encode_to_vec();
        for cut in 1..bytes.len() {
            let ours = PackedRecords::decode_borrowed(&bytes[..cut]);
            let prost = PackedRecords::decode(&bytes[..cut]);
            assert_eq!(ours.is_err(), prost.is_err(), "cut at {cut}");
            if let Err(e) = ours {
                assert!(matches!(e, ProtoError::Malformed(_)), "cut at {cut}: {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;
    use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value};

    fn pool() -> DescriptorPool {
        DescriptorPool::decode(FILE_DESCRIPTOR_SET).expect("embedded descriptor set decodes")
    }

    /// Decodes `bytes` as `name` through the descriptor and checks that the
    /// message has exactly the fields of `expected`, with those values.
    fn check_fields(name: &str, bytes: &[u8], expected: &[(&str, Value)]) {
        let desc = pool().get_message_by_name(name).expect(name);
        let msg = DynamicMessage::decode(desc.clone(), bytes).unwrap();
        let proto_names: Vec<String> = desc.fields().map(|f| f.name().to_string()).collect();
        let ours: Vec<String> = expected.iter().map(|(n, _)| n.to_string()).collect();
        assert_eq!(
            proto_names, ours,
            "{name}: fields of the .proto vs the Rust mirror"
        );
        for (field, want) in expected {
            let got = msg.get_field_by_name(field).unwrap();
            assert!(same(&got, want), "{name}.{field}: {got:?} != {want:?}");
        }
    }

    /// Value equality where an absent field of a nested message equals its
    /// default (what `get_field` returns).
    fn same(a: &Value, b: &Value) -> bool {
        match (a, b) {
            (Value::List(a), Value::List(b)) => {
                a.len() == b.len() && a.iter().zip(b).all(|(a, b)| same(a, b))
            }
            (Value::Message(a), Value::Message(b)) => {
                a.descriptor().full_name() == b.descriptor().full_name()
                    && a.descriptor()
                        .fields()
                        .all(|f| same(&a.get_field(&f), &b.get_field(&f)))
            }
            (Value::F64(a), Value::F64(b)) => a.to_bits() == b.to_bits(),
            _ => a == b,
        }
    }

    fn list(v: &[f64]) -> Value {
        Value::List(v.iter().map(|&x| Value::F64(x)).collect())
    }

    fn header() -> records::FrameHeader {
        let mut n = 0.0;
        let mut v = || {
            n += 1.25;
            [n, -n, n * 0.5]
        };
        records::FrameHeader {
            schema_version: 1,
            dim: 3,
            message: records::message::FRAME,
            end_reason: 2,
            run_id: records::run_id_bytes("run-7"),
            frame_index: 11,
            step: 12_345,
            time: 0.1 + 0.2,
            dt: -0.0,
            box_lengths: v(),
            bottom_displacement: v(),
            top_displacement: v(),
            bottom_velocity: v(),
            top_velocity: v(),
            bottom_force: v(),
            top_force: v(),
            plate_gap: 9.5,
            pressure: 1e-3,
            gravity: v(),
            grain_count: 3,
            contact_count: 4,
            checksum: u64::MAX - 5,
        }
    }

    #[test]
    fn frame_header_mirror_matches_the_proto() {
        let h = header();
        let bytes = FrameHeader::from(&h).encode_to_vec();
        check_fields(
            names::FRAME_HEADER,
            &bytes,
            &[
                ("schema_version", Value::U32(1)),
                ("dim", Value::U32(3)),
                ("message", Value::U32(0)),
                ("end_reason", Value::U32(2)),
                ("run_id", Value::String("run-7".into())),
                ("frame_index", Value::U64(11)),
                ("step", Value::U64(12_345)),
                ("time", Value::F64(0.1 + 0.2)),
                ("dt", Value::F64(-0.0)),
                ("box_lengths", list(&h.box_lengths)),
                ("bottom_displacement", list(&h.bottom_displacement)),
                ("top_displacement", list(&h.top_displacement)),
                ("bottom_velocity", list(&h.bottom_velocity)),
                ("top_velocity", list(&h.top_velocity)),
                ("bottom_force", list(&h.bottom_force)),
                ("top_force", list(&h.top_force)),
                ("plate_gap", Value::F64(9.5)),
                ("pressure", Value::F64(1e-3)),
                ("gravity", list(&h.gravity)),
                ("grain_count", Value::U64(3)),
                ("contact_count", Value::U64(4)),
                ("checksum", Value::U64(u64::MAX - 5)),
            ],
        );
        let back = FrameHeader::decode(&bytes[..])
            .unwrap()
            .to_record()
            .unwrap();
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&h));
    }

    #[test]
    fn thermo_mirror_matches_the_proto() {
        let mut x = 0.0f64;
        let mut s = || {
            x += 0.75;
            x
        };
        let t = ThermoRecord {
            schema_version: 1,
            dim: 2,
            step: 77,
            time: s(),
            kinetic: s(),
            rotational: s(),
            gravitational: s(),
            normal_elastic: s(),
            tangential_elastic: s(),
            stored: s(),
            dissipated_dashpot: s(),
            dissipated_friction: s(),
            dissipated_slip: s(),
            dissipated_stiffness: s(),
            work_bottom: s(),
            work_top: s(),
            ledger: -0.0,
            wall_power: s(),
            dissipation_rate: s(),
            plate_gap: s(),
            bottom_force: [s(), s(), s()],
            top_force: [s(), s(), s()],
            top_velocity: s(),
            contacts: 99,
        };
        let bytes = Thermo::from(&t).encode_to_vec();
        let f = Value::F64;
        check_fields(
            names::THERMO,
            &bytes,
            &[
                ("schema_version", Value::U32(1)),
                ("dim", Value::U32(2)),
                ("step", Value::U64(77)),
                ("time", f(t.time)),
                ("kinetic", f(t.kinetic)),
                ("rotational", f(t.rotational)),
                ("gravitational", f(t.gravitational)),
                ("normal_elastic", f(t.normal_elastic)),
                ("tangential_elastic", f(t.tangential_elastic)),
                ("stored", f(t.stored)),
                ("dissipated_dashpot", f(t.dissipated_dashpot)),
                ("dissipated_friction", f(t.dissipated_friction)),
                ("dissipated_slip", f(t.dissipated_slip)),
                ("dissipated_stiffness", f(t.dissipated_stiffness)),
                ("work_bottom", f(t.work_bottom)),
                ("work_top", f(t.work_top)),
                ("ledger", f(-0.0)),
                ("wall_power", f(t.wall_power)),
                ("dissipation_rate", f(t.dissipation_rate)),
                ("plate_gap", f(t.plate_gap)),
                ("bottom_force", list(&t.bottom_force)),
                ("top_force", list(&t.top_force)),
                ("top_velocity", f(t.top_velocity)),
                ("contacts", Value::U64(99)),
            ],
        );
        let back = Thermo::decode(&bytes[..]).unwrap().to_record().unwrap();
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&t));
    }

    #[test]
    fn packed_records_and_report_mirror_the_proto() {
        let g = [GrainRecord {
            id: 5,
            kind: records::kind::BOTTOM_PLATE,
            radius: 0.5,
            mass: 0.52,
            position: [1.0, 2.0, 3.0],
            velocity: [-1.0, -2.0, -3.0],
            angular_velocity: [0.0, 0.0, 7.0],
        }];
        let p = PackedRecords::pack(3, 4, &g);
        let bytes = p.encode_to_vec();
        let fields: Vec<Value> = grain_fields()
            .iter()
            .map(|f| {
                let mut m = DynamicMessage::new(
                    pool().get_message_by_name("grainflow.PackedField").unwrap(),
                );
                m.set_field_by_name("name", Value::String(f.name.clone()));
                m.set_field_by_name("offset", Value::U32(f.offset));
                m.set_field_by_name("type", Value::EnumNumber(f.r#type));
                m.set_field_by_name("count", Value::U32(f.count));
                Value::Message(m)
            })
            .collect();
        check_fields(
            names::PACKED_RECORDS,
            &bytes,
            &[
                ("frame_index", Value::U64(3)),
                ("step", Value::U64(4)),
                ("record_type", Value::String(names::GRAIN_RECORD.into())),
                ("stride", Value::U32(96)),
                ("count", Value::U64(1)),
                ("fields", Value::List(fields)),
                (
                    "data",
                    Value::Bytes(bytemuck::cast_slice(&g).to_vec().into()),
                ),
            ],
        );
        // The enum values mean the same on both sides.
        let e = pool().get_enum_by_name("grainflow.NumericType").unwrap();
        for t in [
            NumericType::Uint32,
            NumericType::Float64,
            NumericType::Uint64,
        ] {
            let v = e.get_value(t as i32).unwrap();
            assert_eq!(v.name(), format!("{t:?}").to_uppercase());
        }
        let mut back = Vec::new();
        PackedRecords::decode(&bytes[..])
            .unwrap()
            .unpack_into::<GrainRecord>(&mut back)
            .unwrap();
        assert_eq!(back, g);
        // A contact unpacking of grain data is refused with both layouts named.
        let e = p.unpack_into::<ContactRecord>(&mut Vec::new()).unwrap_err();
        assert!(
            e.to_string().contains("grainflow.GrainRecord, stride 96"),
            "{e}"
        );

        let r = Report {
            name: "summary".into(),
            json: "{\"a\":1}".into(),
        };
        check_fields(
            names::REPORT,
            &r.encode_to_vec(),
            &[
                ("name", Value::String("summary".into())),
                ("json", Value::String("{\"a\":1}".into())),
            ],
        );
    }

    #[test]
    fn point_cloud_mirror_matches_the_proto() {
        let pc = foxglove::PointCloud {
            timestamp: Some(foxglove::Timestamp {
                seconds: 3,
                nanos: 5,
            }),
            frame_id: "box".into(),
            pose: None,
            point_stride: 96,
            fields: vec![foxglove::PackedElementField {
                name: "x".into(),
                offset: 24,
                r#type: NumericType::Float64 as i32,
            }],
            data: vec![1, 2, 3],
        };
        let desc = pool().get_message_by_name(names::POINT_CLOUD).unwrap();
        let msg = DynamicMessage::decode(desc, &pc.encode_to_vec()[..]).unwrap();
        let ts = msg.get_field_by_name("timestamp").unwrap();
        let ts = ts.as_message().unwrap();
        assert_eq!(*ts.get_field_by_name("seconds").unwrap(), Value::I64(3));
        assert_eq!(*ts.get_field_by_name("nanos").unwrap(), Value::I32(5));
        assert_eq!(
            *msg.get_field_by_name("frame_id").unwrap(),
            Value::String("box".into())
        );
        assert_eq!(
            *msg.get_field_by_name("point_stride").unwrap(),
            Value::U32(96)
        );
        let f = msg.get_field_by_name("fields").unwrap();
        let f = f.as_list().unwrap()[0].as_message().unwrap().clone();
        assert_eq!(
            *f.get_field_by_name("name").unwrap(),
            Value::String("x".into())
        );
        assert_eq!(*f.get_field_by_name("offset").unwrap(), Value::U32(24));
        assert_eq!(*f.get_field_by_name("type").unwrap(), Value::EnumNumber(8));
        assert_eq!(
            *msg.get_field_by_name("data").unwrap(),
            Value::Bytes(vec![1u8, 2, 3].into())
        );
    }

    #[test]
    fn field_descriptions_cover_the_records() {
        for (fields, size) in [
            (grain_fields(), size_of::<GrainRecord>()),
            (contact_fields(), size_of::<ContactRecord>()),
        ] {
            let mut end = 0;
            for f in &fields {
                assert_eq!(f.offset as usize, end, "{} follows without a gap", f.name);
                let w = if f.r#type == NumericType::Float64 as i32 {
                    8
                } else {
                    4
                };
                end += w * f.count as usize;
            }
            assert_eq!(end, size);
        }
    }
}
