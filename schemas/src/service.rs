//! The transport contract: service names, service attributes, event ids and
//! the iceoryx2 configuration both processes use.
//!
//! A run publishes on three iceoryx2 services, all scoped by its run id:
//! * `grainflow/<run>/frames` (publish–subscribe, payload `[u64]`, user header
//!   [`FrameHeader`]): one sample per frame, then the end-of-run marker;
//! * `grainflow/<run>/thermo` (publish–subscribe, payload [`ThermoRecord`]);
//! * `grainflow/<run>/frames` (event): the publisher notifies [`event::FRAME`],
//!   [`event::THERMO`] and [`event::END`] after each send, so subscribers sleep
//!   on a listener instead of polling.
//!
//! The frame service carries attributes ([`attr`]) that a subscriber checks
//! before it opens the service, so that a schema mismatch is reported with
//! both versions instead of iceoryx2's generic type error.
//!
//! [`FrameHeader`]: crate::FrameHeader
//! [`ThermoRecord`]: crate::ThermoRecord

use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeSet, AttributeValue};

/// Prefix of every grainflow service name.
pub const PREFIX: &str = "grainflow";

/// Event ids on the run's event service.
pub mod event {
    /// A frame was sent.
    pub const FRAME: usize = 1;
    /// A thermo record was sent.
    pub const THERMO: usize = 2;
    /// The end-of-run marker was sent.
    pub const END: usize = 3;
    /// A notifier (the simulator) was dropped.
    pub const NOTIFIER_DROPPED: usize = 4;
    /// A notifier's process died (emitted by whoever cleans up after it).
    pub const NOTIFIER_DEAD: usize = 5;
    /// Largest id.
    pub const MAX: usize = 7;
}

/// Attribute keys of the frame service.
pub mod attr {
    /// [`crate::SCHEMA_VERSION`] of the publisher.
    pub const SCHEMA_VERSION: &str = "grainflow.schema_version";
    /// 2 or 3.
    pub const DIM: &str = "grainflow.dim";
    /// `lossless` or `lossy`.
    pub const DELIVERY: &str = "grainflow.delivery";
    /// Grain records per frame (fixed over a run).
    pub const GRAIN_CAPACITY: &str = "grainflow.grain_capacity";
    /// Largest contact count a frame can hold.
    pub const CONTACT_CAPACITY: &str = "grainflow.contact_capacity";
    /// Scene name.
    pub const SCENE: &str = "grainflow.scene";
    /// Process id of the simulator.
    pub const PID: &str = "grainflow.pid";
}

/// Delivery mode of a run's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delivery {
    /// The simulator waits for slow subscribers (up to a timeout).
    Lossless,
    /// The simulator never waits; slow subscribers lose the oldest frames.
    Lossy,
}

impl Delivery {
    /// Name used on the command line and in the attributes.
    pub fn name(self) -> &'static str {
        match self {
            Delivery::Lossless => "lossless",
            Delivery::Lossy => "lossy",
        }
    }
    /// Parses a name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "lossless" => Some(Delivery::Lossless),
            "lossy" => Some(Delivery::Lossy),
            _ => None,
        }
    }
}

/// A run id that failed validation.
#[derive(Debug, Clone, thiserror::Error)]
#[error("run id {0:?}: use 1 to 32 characters from A-Z a-z 0-9 - _")]
pub struct RunIdError(pub String);

/// A validated run id: 1–32 characters of `[A-Za-z0-9_-]`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct RunId(String);

impl RunId {
    /// Validates `s`.
    pub fn new(s: &str) -> Result<Self, RunIdError> {
        let ok = !s.is_empty()
            && s.len() <= crate::RUN_ID_LEN
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if ok {
            Ok(RunId(s.to_string()))
        } else {
            Err(RunIdError(s.to_string()))
        }
    }
    /// A fresh id, unique per run on this machine: `run-<pid>-<time>` with the
    /// time in microseconds since the epoch, base 36.
    pub fn generate() -> Self {
        let us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        RunId(format!("run-{}-{}", std::process::id(), base36(us)))
    }
    /// The id.
    pub fn as_str(&self) -> &str {
        &self.0
    }
    /// Name of the frame (and event) service.
    pub fn frames_service(&self) -> String {
        format!("{PREFIX}/{}/frames", self.0)
    }
    /// Name of the thermo service.
    pub fn thermo_service(&self) -> String {
        format!("{PREFIX}/{}/thermo", self.0)
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn base36(mut v: u64) -> String {
    const D: &[u8] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    let mut s = Vec::new();
    loop {
        s.push(D[(v % 36) as usize]);
        v /= 36;
        if v == 0 {
            break;
        }
    }
    s.reverse();
    String::from_utf8(s).unwrap_or_default()
}

/// The iceoryx2 configuration of grainflow processes: the library defaults,
/// built explicitly (no config file is looked for, nothing is logged).
pub fn config() -> Config {
    Config::default()
}

/// Builds an attribute key or value from a string (keys and values here are
/// short literals or numbers; a too long string is cut).
fn key(s: &str) -> AttributeKey {
    AttributeKey::try_from(s)
        .unwrap_or_else(|_| AttributeKey::try_from("grainflow.invalid").unwrap())
}

fn value(s: &str) -> AttributeValue {
    let s = if s.is_empty() { "-" } else { s };
    let mut end = s.len().min(200);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    AttributeValue::try_from(&s[..end]).unwrap_or_else(|_| AttributeValue::try_from("-").unwrap())
}

/// Default contact capacity of a frame service: at least twice the
/// contacts of the first state and at least `4 N` in 3D (`3 N` in 2D), i.e. a
/// mean coordination of 8 (6), above that of any dense frictional packing.
pub fn default_contact_capacity(dim: usize, grains: usize, contacts_now: u64) -> u64 {
    let per = if dim == 3 { 4 } else { 3 };
    (per * grains as u64).max(2 * contacts_now).max(16)
}

/// What the publisher states about its frame service.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameServiceInfo {
    /// Schema version of the publisher.
    pub schema_version: u32,
    /// Dimension.
    pub dim: u32,
    /// Delivery mode.
    pub delivery: Delivery,
    /// Grain records per frame.
    pub grain_capacity: u64,
    /// Contact capacity.
    pub contact_capacity: u64,
    /// Scene name.
    pub scene: String,
    /// Simulator process id.
    pub pid: u32,
}

impl FrameServiceInfo {
    /// As service attributes.
    pub fn attributes(&self) -> AttributeSpecifier {
        let pairs = [
            (attr::SCHEMA_VERSION, self.schema_version.to_string()),
            (attr::DIM, self.dim.to_string()),
            (attr::DELIVERY, self.delivery.name().to_string()),
            (attr::GRAIN_CAPACITY, self.grain_capacity.to_string()),
            (attr::CONTACT_CAPACITY, self.contact_capacity.to_string()),
            (attr::SCENE, self.scene.clone()),
            (attr::PID, self.pid.to_string()),
        ];
        let mut a = AttributeSpecifier::new();
        for (k, v) in pairs {
            // Seven attributes are within iceoryx2's limit; `define` fails only
            // beyond it.
            a = a
                .define(&key(k), &value(&v))
                .unwrap_or_else(|_| AttributeSpecifier::new());
        }
        a
    }

    /// Reads the attributes of a frame service; the error names the first
    /// missing or malformed key.
    pub fn from_attributes(a: &AttributeSet) -> Result<Self, String> {
        let get = |k: &str| -> Result<String, String> {
            a.key_value(&key(k), 0)
                .map(|v| v.to_string())
                .ok_or_else(|| format!("attribute {k} missing"))
        };
        let num = |k: &str| -> Result<u64, String> {
            get(k)?
                .parse::<u64>()
                .map_err(|e| format!("attribute {k}: {e}"))
        };
        let delivery = get(attr::DELIVERY)?;
        Ok(FrameServiceInfo {
            schema_version: num(attr::SCHEMA_VERSION)? as u32,
            dim: num(attr::DIM)? as u32,
            delivery: Delivery::parse(&delivery)
                .ok_or_else(|| format!("attribute {}: {delivery:?}", attr::DELIVERY))?,
            grain_capacity: num(attr::GRAIN_CAPACITY)?,
            contact_capacity: num(attr::CONTACT_CAPACITY)?,
            scene: get(attr::SCENE)?,
            pid: num(attr::PID)? as u32,
        })
    }
}

/// A run currently visible in shared memory.
#[derive(Clone, Debug)]
pub struct RunListing {
    /// Run id.
    pub run_id: String,
    /// What the publisher states (or why it could not be read).
    pub info: Result<FrameServiceInfo, String>,
    /// Processes (iceoryx2 nodes) attached to the frame service now: the
    /// simulator and its subscribers.
    pub nodes: usize,
}

/// Lists the grainflow runs whose frame service exists. Stale services of
/// dead processes are removed first.
pub fn list_runs(cfg: &Config) -> Result<Vec<RunListing>, String> {
    cleanup_dead_nodes(cfg);
    let mut out = Vec::new();
    ipc::Service::list(cfg, |s| {
        let name = s.static_details.name().as_str().to_string();
        let is_frames = matches!(
            s.static_details.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) && name.starts_with(&format!("{PREFIX}/"))
            && name.ends_with("/frames");
        if is_frames {
            let run_id = name[PREFIX.len() + 1..name.len() - "/frames".len()].to_string();
            let nodes = s
                .dynamic_details
                .as_ref()
                .map(|d| {
                    d.nodes
                        .iter()
                        .filter(|n| matches!(n, NodeState::Alive(_)))
                        .count()
                })
                .unwrap_or(0);
            out.push(RunListing {
                run_id,
                info: FrameServiceInfo::from_attributes(s.static_details.attributes()),
                nodes,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| format!("listing iceoryx2 services: {e:?}"))?;
    out.sort_by(|a, b| a.run_id.cmp(&b.run_id));
    Ok(out)
}

/// Removes the resources of dead nodes (processes killed without cleaning
/// up). Returns how many dead nodes were cleaned.
pub fn cleanup_dead_nodes(cfg: &Config) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(cfg, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .map(|v| v.try_remove_stale_resources().is_ok() as usize)
        .sum()
}
