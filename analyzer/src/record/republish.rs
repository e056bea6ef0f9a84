//! `replay FILE --publish`: a consumer that republishes recorded frames and
//! thermo records over iceoryx2, on the same services a simulator creates
//! (`grainflow_schemas::publisher`), so that a live analyzer, a recorder or
//! another tool can consume a recording as if it were a run.
//!
//! Pacing: as fast as the (lossless) subscribers take the frames, or with
//! `--realtime` at `seconds_per_time_unit` wall seconds per unit of
//! simulation time between frames (recordings carry simulation time, not the
//! original wall time). The end of the recording is published as an
//! end-of-run marker: `completed` for a complete file, `failed` for a
//! truncated one.

use super::error::RepublishError;
use crate::source::{Consumer, End, Flow, Frame, RunInfo, SourceStats};
use grainflow_schemas::publisher::{FramePorts, Sizing};
use grainflow_schemas::records::{end_reason, message, run_id_bytes};
use grainflow_schemas::service::FrameServiceInfo;
use grainflow_schemas::{Delivery, FrameHeader, RunId, ThermoRecord};
use std::time::{Duration, Instant};

/// Options of the republisher.
#[derive(Clone, Debug)]
pub struct RepublishOptions {
    /// Run id of the republished stream.
    pub run_id: RunId,
    /// Subscribers to wait for before the first frame.
    pub subscribers: usize,
    /// How long to wait for them.
    pub wait_subscribers: Duration,
    /// Pace frames by their simulation time.
    pub realtime: bool,
    /// Wall seconds per unit of simulation time with `realtime`.
    pub seconds_per_time_unit: f64,
}

/// The republishing consumer.
pub struct Republisher {
    opts: RepublishOptions,
    info: RunInfo,
    ports: Option<FramePorts>,
    clock: Option<(f64, Instant)>,
    last: FrameHeader,
    frames: u64,
    pending_thermo: Vec<ThermoRecord>,
}

impl Republisher {
    /// A republisher (the services are created with the first frame, which
    /// fixes the frame size).
    pub fn new(opts: RepublishOptions) -> Self {
        Republisher {
            opts,
            info: RunInfo::default(),
            ports: None,
            clock: None,
            last: FrameHeader::default(),
            frames: 0,
            pending_thermo: Vec::new(),
        }
    }

    fn open(&mut self, f: &Frame<'_>) -> Result<FramePorts, RepublishError> {
        let grains = f.header.grain_count;
        let info = FrameServiceInfo {
            schema_version: f.header.schema_version,
            dim: f.header.dim,
            delivery: Delivery::Lossless,
            grain_capacity: grains,
            contact_capacity: grainflow_schemas::service::default_contact_capacity(
                f.header.dim as usize,
                grains as usize,
                f.header.contact_count,
            ),
            scene: self.info.scene.clone(),
            pid: std::process::id(),
        };
        let ports = FramePorts::create(
            &self.opts.run_id,
            "grainflow-replay",
            &info,
            Sizing {
                max_subscribers: 2,
                buffer: 4,
                send_timeout: Duration::from_secs(30),
            },
        )?;
        tracing::info!(
            "republishing as run {} (analyze with: grainflow-analyze live --run-id {})",
            self.opts.run_id,
            self.opts.run_id
        );
        let t0 = Instant::now();
        while ports.subscribers() < self.opts.subscribers {
            if t0.elapsed() > self.opts.wait_subscribers
                || crate::source::live::termination_requested()
            {
                return Err(RepublishError::NoSubscribers {
                    run: self.opts.run_id.to_string(),
                    seconds: t0.elapsed().as_secs_f64(),
                    wanted: self.opts.subscribers,
                    connected: ports.subscribers(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(ports)
    }

    fn header(&self, h: &FrameHeader) -> FrameHeader {
        let mut out = *h;
        out.run_id = run_id_bytes(self.opts.run_id.as_str());
        out.frame_index = self.frames;
        out.checksum = 0;
        out
    }
}

impl Consumer for Republisher {
    type Error = RepublishError;

    fn begin(&mut self, info: &RunInfo) -> Result<(), RepublishError> {
        self.info = info.clone();
        Ok(())
    }

    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow, RepublishError> {
        if self.ports.is_none() {
            let opened = self.open(f)?;
            let ports = &*self.ports.insert(opened);
            // Thermo records recorded before the first frame go out first.
            for t in self.pending_thermo.drain(..) {
                ports.send_thermo(t)?;
            }
        }
        if self.opts.realtime {
            let (t_sim0, t_wall0) = *self.clock.get_or_insert((f.header.time, Instant::now()));
            let due = (f.header.time - t_sim0) * self.opts.seconds_per_time_unit;
            if due.is_finite() && due > 0.0 {
                let el = t_wall0.elapsed().as_secs_f64();
                if due > el {
                    let Ok(wait) = Duration::try_from_secs_f64(due - el) else {
                        return Err(RepublishError::Pacing {
                            frame: f.header.frame_index,
                            time: f.header.time,
                            due: due - el,
                            seconds_per_time_unit: self.opts.seconds_per_time_unit,
                        });
                    };
                    std::thread::sleep(wait);
                }
            }
        }
        let h = self.header(f.header);
        let Some(ports) = self.ports.as_ref() else {
            unreachable!("opened above");
        };
        ports.send_frame(&h, true, |w| {
            for g in f.grains {
                w.grain(*g);
            }
            for c in f.contacts {
                w.contact(*c);
            }
        })?;
        self.last = h;
        self.frames += 1;
        Ok(Flow::Continue)
    }

    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow, RepublishError> {
        match &self.ports {
            Some(p) => p.send_thermo(*t)?,
            None => self.pending_thermo.push(*t),
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, end: &End, _stats: &SourceStats) -> Result<(), RepublishError> {
        let Some(ports) = &self.ports else {
            return Ok(());
        };
        let mut h = self.last;
        h.message = message::END_OF_RUN;
        h.end_reason = match end {
            End::EndOfFile { complete: true } => end_reason::COMPLETED,
            End::Stopped => end_reason::INTERRUPTED,
            _ => end_reason::FAILED,
        };
        h.frame_index = self.frames;
        h.grain_count = 0;
        h.contact_count = 0;
        ports.send_marker(&h)?;
        Ok(())
    }
}
