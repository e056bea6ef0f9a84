//! [`info()`]: what a recording holds, from one linear pass (so it works on a
//! truncated file too, and reports the truncation).

use super::error::RecordingError;
use super::read::{corrupted, read_recording, Item, ReadEnd};
use super::{topics, META_END, META_RUN};
use crate::source::Flow;
use grainflow_schemas::proto::{self, PackedRecords};
use grainflow_schemas::SCHEMA_VERSION;
use prost::Message;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Messages on one channel.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Messages.
    pub messages: u64,
    /// Message bytes (encoded, uncompressed).
    pub bytes: u64,
}

/// What a recording holds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct InfoReport {
    /// The file.
    pub path: PathBuf,
    /// File size in bytes.
    pub file_bytes: u64,
    /// Whether the file was finalised (summary and end magic present).
    pub complete: bool,
    /// Why it is not, for a truncated file.
    pub truncation: Option<String>,
    /// grainflow version of the recorder.
    pub software_version: Option<String>,
    /// Schema version of the records (metadata, else the first header).
    pub schema_version: Option<u32>,
    /// Run id.
    pub run_id: String,
    /// Scene name.
    pub scene: String,
    /// Bytes of the embedded scene file text (0: none).
    pub scene_text_bytes: usize,
    /// Dimension.
    pub dim: u32,
    /// How the recorder received the run (`lossless`, `lossy`, …).
    pub delivery: String,
    /// Channels in order of appearance.
    pub channels: Vec<ChannelInfo>,
    /// Complete frames (header, grains and contacts all present).
    pub frames: u64,
    /// What is missing from a finalised file (frames whose header, grain or
    /// contact message is absent, or another frame count than its end
    /// record's); replay drops those frames and exits with status 5.
    pub incomplete: Option<String>,
    /// First and last frame index.
    pub frame_range: Option<(u64, u64)>,
    /// First and last step.
    pub step_range: Option<(u64, u64)>,
    /// First and last simulation time of the frames.
    pub time_range: Option<(f64, f64)>,
    /// First and last MCAP log time of the messages, ns.
    pub log_time_range: Option<(u64, u64)>,
    /// Grains in the last frame.
    pub grains: u64,
    /// Thermo records.
    pub thermo: u64,
    /// Report names present (`profiles`, `summary`).
    pub reports: Vec<String>,
    /// The end-of-stream metadata, if the recorder wrote it.
    pub end: BTreeMap<String, String>,
}

fn range<T: Copy>(r: &mut Option<(T, T)>, v: T) {
    *r = Some(match *r {
        None => (v, v),
        Some((a, _)) => (a, v),
    });
}

/// Reads `path` once and describes it. A truncated file is described up to
/// the cut; a non-MCAP or corrupted file, and an MCAP file that is not a
/// grainflow recording (no grainflow run metadata and no frame header, or a
/// grainflow topic carrying other messages), is an error naming the file.
pub fn info(path: &Path) -> Result<InfoReport, RecordingError> {
    let mut r = InfoReport {
        path: path.to_path_buf(),
        file_bytes: std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
        ..Default::default()
    };
    let mut channels: Vec<ChannelInfo> = Vec::new();
    let mut parts: Option<(u64, u8)> = None;
    let mut grainflow = false;
    let mut dropped = 0u64;
    let mut orphan: Option<u64> = None;
    let end = read_recording(path, |item| {
        match item {
            Item::Metadata(m) if m.name == META_RUN => {
                grainflow = true;
                let g = |k: &str| m.metadata.get(k).cloned().unwrap_or_default();
                r.software_version = m.metadata.get("software_version").cloned();
                r.schema_version = g("schema_version").parse().ok();
                r.run_id = g("run_id");
                r.scene = g("scene");
                r.dim = g("dim").parse().unwrap_or(0);
                r.delivery = g("delivery");
                r.scene_text_bytes = m.metadata.get("scene_text").map_or(0, |t| t.len());
            }
            Item::Metadata(m) if m.name == META_END => r.end = m.metadata,
            Item::Metadata(_) => {}
            Item::Message {
                topic,
                data,
                log_time,
            } => {
                range(&mut r.log_time_range, log_time);
                match channels.iter_mut().find(|c| c.topic == topic) {
                    Some(c) => {
                        c.messages += 1;
                        c.bytes += data.len() as u64;
                    }
                    None => channels.push(ChannelInfo {
                        topic: topic.to_string(),
                        messages: 1,
                        bytes: data.len() as u64,
                    }),
                }
                match topic {
                    topics::HEADER => {
                        let h = proto::FrameHeader::decode(data)
                            .map_err(|e| corrupted(path, topic, e))?;
                        grainflow = true;
                        if parts.is_some() {
                            dropped += 1;
                        }
                        if r.schema_version.is_none() {
                            r.schema_version = Some(h.schema_version);
                        }
                        if r.run_id.is_empty() {
                            r.run_id = h.run_id.clone();
                        }
                        parts = Some((h.frame_index, 0));
                        range(&mut r.frame_range, h.frame_index);
                        range(&mut r.step_range, h.step);
                        range(&mut r.time_range, h.time.unwrap_or(0.0));
                        r.grains = h.grain_count;
                    }
                    topics::GRAINS | topics::CONTACTS => {
                        let (p, _) = PackedRecords::decode_borrowed(data)
                            .map_err(|e| corrupted(path, topic, e))?;
                        match parts.as_mut() {
                            Some((idx, bits)) if *idx == p.frame_index => {
                                *bits |= if topic == topics::GRAINS { 1 } else { 2 };
                                if *bits == 3 {
                                    r.frames += 1;
                                    parts = None;
                                }
                            }
                            _ => {
                                if orphan != Some(p.frame_index) {
                                    dropped += 1;
                                    orphan = Some(p.frame_index);
                                }
                            }
                        }
                    }
                    topics::THERMO => r.thermo += 1,
                    t => {
                        if let Some(name) = t.strip_prefix(topics::REPORT_PREFIX) {
                            if !topics::FRAME_CHANNELS.contains(&t)
                                && !r.reports.iter().any(|n| n == name)
                            {
                                r.reports.push(name.to_string());
                            }
                        }
                    }
                }
            }
        }
        Ok(Flow::Continue)
    })?;
    if !grainflow {
        if let ReadEnd::Truncated { reason } = &end {
            return Err(RecordingError::CutBeforeRun {
                path: path.to_path_buf(),
                reason: format!(
                    "truncated before its run metadata or first frame header ({reason}): nothing to report"
                ),
            });
        }
        return Err(super::read::invalid(
            path,
            "not a grainflow recording: an MCAP file without grainflow run metadata or frame headers"
                .to_string(),
        ));
    }
    r.channels = channels;
    match end {
        ReadEnd::Complete => {
            r.complete = true;
            if parts.is_some() {
                dropped += 1;
            }
            let mut missing = Vec::new();
            if dropped > 0 {
                missing.push(format!(
                    "{dropped} incomplete frame(s) (a header, grain or contact message missing)"
                ));
            }
            match r.end.get("frames").map(|n| n.parse::<u64>()) {
                Some(Ok(n)) if n != r.frames => missing.push(format!(
                    "its end record counts {n} frames, {} are complete",
                    r.frames
                )),
                Some(Err(_)) => missing.push(format!(
                    "its end record's frame count {:?} is not a number",
                    r.end["frames"]
                )),
                _ => {}
            }
            if !missing.is_empty() {
                r.incomplete = Some(missing.join("; "));
            }
        }
        ReadEnd::Truncated { reason } => r.truncation = Some(reason),
        ReadEnd::Stopped => {}
    }
    Ok(r)
}

impl fmt::Display for InfoReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "file:           {} ({} bytes)",
            self.path.display(),
            self.file_bytes
        )?;
        match &self.truncation {
            None => match &self.incomplete {
                None => writeln!(f, "state:          complete (summary and indexes present)")?,
                Some(m) => writeln!(
                    f,
                    "state:          INCOMPLETE ({m}); replay drops the incomplete frames"
                )?,
            },
            Some(t) => writeln!(
                f,
                "state:          TRUNCATED ({t}); replay recovers the frames counted below"
            )?,
        }
        writeln!(f, "run id:         {}", self.run_id)?;
        writeln!(
            f,
            "scene:          {}{}",
            self.scene,
            if self.scene_text_bytes > 0 {
                format!(
                    " (scene file text embedded, {} bytes)",
                    self.scene_text_bytes
                )
            } else {
                String::new()
            }
        )?;
        writeln!(f, "dimension:      {}", self.dim)?;
        match self.schema_version {
            Some(v) if v > SCHEMA_VERSION => writeln!(
                f,
                "schema version: {v} (newer than this build's {SCHEMA_VERSION}: replay refuses it)"
            )?,
            Some(v) if v < SCHEMA_VERSION => writeln!(
                f,
                "schema version: {v} (older than this build's {SCHEMA_VERSION}: replay refuses it)"
            )?,
            Some(v) => writeln!(f, "schema version: {v}")?,
            None => writeln!(f, "schema version: unknown")?,
        }
        if let Some(s) = &self.software_version {
            writeln!(
                f,
                "recorded by:    grainflow {s} ({} delivery)",
                self.delivery
            )?;
        }
        write!(f, "frames:         {}", self.frames)?;
        if let (Some((f0, f1)), Some((s0, s1))) = (self.frame_range, self.step_range) {
            write!(
                f,
                " (index {f0}..={f1}, steps {s0}..={s1}, {} grains in the last)",
                self.grains
            )?;
        }
        writeln!(f)?;
        if let Some((t0, t1)) = self.time_range {
            writeln!(f, "time range:     {t0} .. {t1} (simulation units)")?;
        }
        if let Some((l0, l1)) = self.log_time_range {
            writeln!(
                f,
                "log time:       {l0} .. {l1} ns (= simulation time x 1e9)"
            )?;
        }
        writeln!(f, "thermo records: {}", self.thermo)?;
        if !self.reports.is_empty() {
            writeln!(f, "reports:        {}", self.reports.join(", "))?;
        }
        if !self.end.is_empty() {
            let e: Vec<String> = self.end.iter().map(|(k, v)| format!("{k}={v}")).collect();
            writeln!(f, "stream end:     {}", e.join(" "))?;
        }
        writeln!(f, "channels:")?;
        for c in &self.channels {
            writeln!(
                f,
                "  {:<32} {:>8} messages {:>14} bytes",
                c.topic, c.messages, c.bytes
            )?;
        }
        Ok(())
    }
}
