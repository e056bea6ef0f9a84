//! `grainflow-schemas`: the only code the simulator and the analyzer share.
//!
//! * [`records`]: the `#[repr(C)]` frame, grain, contact and thermo records
//!   (schemas/README.md, Frame records) as they lie in shared memory, with their safety contract;
//! * [`proto`]: the protobuf schemas of a recording (MCAP) and their
//!   conversions to and from the records;
//! * [`service`]: service names, attributes and event ids of a run, and the
//!   iceoryx2 configuration both sides use;
//! * [`logging`]: the processes' log on stderr (`tracing`, `RUST_LOG`), one
//!   setup for the simulator, the analyzer and the launcher.
//!
//! Nothing outside this crate knows the record layout; nothing outside this
//! crate and the two transport modules (`grainflow_sim::publish`,
//! `grainflow_analyzer::source::live`) knows iceoryx2.

pub mod container;
pub mod logging;
pub mod proto;
pub mod publisher;
pub mod records;
pub mod service;

pub use records::{
    payload_checksum, payload_words, split_payload, split_payload_uninit, ContactRecord,
    FrameHeader, GrainRecord, PayloadSizeError, ThermoRecord, RUN_ID_LEN, SCHEMA_VERSION,
};
pub use service::{Delivery, FrameServiceInfo, RunId};
