//! Publishing frames and thermo records over iceoryx2 shared memory.
//!
//! Responsibilities: create the run's services (sized from the scene, never
//! from library defaults), wait for the expected subscribers, write every
//! frame straight into a loaned shared-memory sample (no intermediate copy,
//! no allocation per frame), notify the event service after every send, and
//! publish the end-of-run marker. The record layout and the service contract
//! come from `grainflow-schemas`; this is the only simulator module that
//! knows iceoryx2.
//!
//! Delivery: `lossless` disables iceoryx2's safe overflow and retries a send
//! to a full subscriber until it has room or `send_timeout` has passed (then
//! the run fails with a message naming the frame); `lossy` keeps safe overflow
//! (a slow subscriber loses its oldest frames, which it detects from the frame
//! index) and never waits.

use crate::math::{Dim, Vect};
use crate::run::Thermo;
use crate::setup::Kind;
use crate::system::System;
use grainflow_schemas::publisher::{FramePorts, PortError, Sizing};
use grainflow_schemas::records::{contact_flags, end_reason, kind, message};
use grainflow_schemas::service::{default_contact_capacity, FrameServiceInfo};
use grainflow_schemas::{ContactRecord, Delivery, FrameHeader, GrainRecord, RunId, SCHEMA_VERSION};
use std::time::{Duration, Instant};

/// Publishing options (`grainflow-sim run --publish ...`).
#[derive(Clone, Debug)]
pub struct PublishOptions {
    /// Run id (scopes the service names).
    pub run_id: RunId,
    /// A frame every this many steps.
    pub frames_every: u64,
    /// Delivery mode.
    pub delivery: Delivery,
    /// Subscribers to wait for before the first frame.
    pub subscribers: usize,
    /// How long to wait for them.
    pub wait_subscribers: Duration,
    /// Lossless: how long a send may wait for a full subscriber.
    pub send_timeout: Duration,
    /// Most subscribers the service accepts (sizes shared memory).
    pub max_subscribers: usize,
    /// Frames a subscriber can queue.
    pub buffer: usize,
    /// Contact capacity per frame (default: from the grain count, see
    /// [`default_contact_capacity`]).
    pub contact_capacity: Option<u64>,
    /// Compute a checksum of every payload (into the header).
    pub checksum: bool,
}

impl PublishOptions {
    /// Defaults for a run id and delivery mode.
    pub fn new(run_id: RunId, delivery: Delivery) -> Self {
        PublishOptions {
            run_id,
            frames_every: 100,
            delivery,
            subscribers: usize::from(delivery == Delivery::Lossless),
            wait_subscribers: Duration::from_secs(60),
            send_timeout: Duration::from_secs(30),
            max_subscribers: 2,
            buffer: 4,
            contact_capacity: None,
            checksum: false,
        }
    }
}

/// A publishing failure.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The services or ports failed (run id in use, a stalled lossless
    /// subscriber, an iceoryx2 error).
    #[error(transparent)]
    Port(#[from] PortError),
    /// Not enough subscribers arrived in time.
    #[error("run {run}: waited {secs:.1} s for {want} subscriber(s), {have} connected; start `grainflow-analyze live --run-id {run}` or pass --subscribers 0")]
    NoSubscribers {
        /// Run id.
        run: String,
        /// Seconds waited.
        secs: f64,
        /// Wanted.
        want: usize,
        /// Connected.
        have: usize,
    },
    /// A frame has more contacts than the shared memory holds.
    #[error("run {run}: frame {frame} at step {step} has {contacts} contacts but the shared memory holds {capacity} per frame; rerun with --contact-capacity {suggest}")]
    FrameTooLarge {
        /// Run id.
        run: String,
        /// Frame index.
        frame: u64,
        /// Step.
        step: u64,
        /// Contacts.
        contacts: u64,
        /// Capacity.
        capacity: u64,
        /// Suggested capacity.
        suggest: u64,
    },
}

/// Counters of what was published.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct PublishStats {
    /// Frames sent.
    pub frames: u64,
    /// Thermo records sent.
    pub thermo: u64,
    /// Payload bytes of the frames.
    pub bytes: u64,
    /// Wall seconds spent writing and sending frames and thermo records
    /// (includes waiting for lossless subscribers).
    pub seconds: f64,
    /// Largest contact count of a frame.
    pub max_contacts: u64,
}

/// The publishing side of a run.
pub struct FramePublisher {
    run: RunId,
    opts: PublishOptions,
    ports: FramePorts,
    header: FrameHeader,
    next_frame: u64,
    stats: PublishStats,
    ended: bool,
}

impl FramePublisher {
    /// Creates the run's services for `sys` (its grain count fixes the frame
    /// size) and the publishers. Cleans up stale resources of dead processes
    /// first.
    pub fn create<D: Dim>(
        sys: &System<D>,
        scene: &str,
        opts: PublishOptions,
    ) -> Result<Self, PublishError> {
        let run = opts.run_id.clone();
        let grains = sys.len() as u64;
        let contacts_now = sys.pair_contact_count();
        let contact_capacity = opts
            .contact_capacity
            .unwrap_or_else(|| default_contact_capacity(D::DIM, sys.len(), contacts_now));
        let info = FrameServiceInfo {
            schema_version: SCHEMA_VERSION,
            dim: D::DIM as u32,
            delivery: opts.delivery,
            grain_capacity: grains,
            contact_capacity,
            scene: scene.to_string(),
            pid: std::process::id(),
        };
        let ports = FramePorts::create(
            &run,
            "grainflow-sim",
            &info,
            Sizing {
                max_subscribers: opts.max_subscribers,
                buffer: opts.buffer,
                send_timeout: opts.send_timeout,
            },
        )?;
        let mut header = FrameHeader {
            schema_version: SCHEMA_VERSION,
            dim: D::DIM as u32,
            run_id: grainflow_schemas::records::run_id_bytes(run.as_str()),
            dt: sys.dt(),
            pressure: sys.drive.pressure,
            ..Default::default()
        };
        header.gravity = sys.drive.gravity.to_array3();
        Ok(FramePublisher {
            run,
            opts,
            ports,
            header,
            next_frame: 0,
            stats: PublishStats::default(),
            ended: false,
        })
    }

    /// Run id.
    pub fn run_id(&self) -> &RunId {
        &self.run
    }

    /// Frame cadence.
    pub fn frames_every(&self) -> u64 {
        self.opts.frames_every.max(1)
    }

    /// Counters so far.
    pub fn stats(&self) -> PublishStats {
        self.stats
    }

    /// Contact capacity of a frame.
    pub fn contact_capacity(&self) -> u64 {
        self.ports.contact_capacity()
    }

    /// Shared memory of the frame service: bytes of one sample slot and the
    /// number of slots iceoryx2 reserves for this publisher.
    pub fn shared_memory(&self) -> (u64, u64) {
        self.ports.shared_memory()
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.ports.subscribers()
    }

    /// Waits until `opts.subscribers` subscribers are connected, or fails
    /// after `opts.wait_subscribers`.
    pub fn wait_for_subscribers(&self) -> Result<(), PublishError> {
        let want = self.opts.subscribers;
        let t0 = Instant::now();
        loop {
            let have = self.subscribers();
            if have >= want {
                return Ok(());
            }
            if t0.elapsed() >= self.opts.wait_subscribers || termination_requested() {
                return Err(PublishError::NoSubscribers {
                    run: self.run.to_string(),
                    secs: t0.elapsed().as_secs_f64(),
                    want,
                    have,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Publishes the current state of `sys` as one frame. The per-contact
    /// dissipation is that of the last step, so `sys` should have recorded
    /// it ([`System::set_record`]) for that step.
    pub fn publish_frame<D: Dim>(&mut self, sys: &System<D>) -> Result<(), PublishError> {
        let t0 = Instant::now();
        let grains = sys.len();
        let contacts = sys.pair_contact_count();
        let inv_dt = 1.0 / sys.dt();
        let header = self.frame_header(sys, grains as u64, contacts);
        let sent = self.ports.send_frame(&header, self.opts.checksum, |w| {
            for i in 0..grains {
                let mut x = sys.pos[i];
                for k in 0..D::DIM {
                    if sys.periodic[k] {
                        x.set(k, x.get(k).rem_euclid(sys.box_lengths.get(k)));
                    }
                }
                w.grain(GrainRecord {
                    id: sys.id[i],
                    kind: match sys.kind[i] {
                        Kind::Free => kind::FREE,
                        Kind::BottomPlate => kind::BOTTOM_PLATE,
                        Kind::TopPlate => kind::TOP_PLATE,
                    },
                    radius: sys.radius[i],
                    mass: sys.mass[i],
                    position: x.to_array3(),
                    velocity: sys.vel[i].to_array3(),
                    angular_velocity: sys.omega[i].to_array3(),
                });
            }
            sys.for_each_contact(|v| {
                let d = v.dissipation;
                w.contact(ContactRecord {
                    i: sys.id[v.i],
                    j: sys.id[v.j],
                    flags: if v.sliding { contact_flags::SLIDING } else { 0 },
                    reserved: 0,
                    force: v.force.to_array3(),
                    branch_i: v.branch_i.to_array3(),
                    branch_j: v.branch_j.to_array3(),
                    overlap: v.overlap,
                    dissipation: d.total() * inv_dt,
                    dissipation_dashpot: d.dashpot * inv_dt,
                    dissipation_slip: d.slip * inv_dt,
                    dissipation_stiffness: d.stiffness * inv_dt,
                });
            });
        });
        let bytes = match sent {
            Err(PortError::FrameTooLarge {
                contacts,
                contact_capacity,
                ..
            }) => {
                return Err(PublishError::FrameTooLarge {
                    run: self.run.to_string(),
                    frame: self.next_frame,
                    step: sys.step,
                    contacts,
                    capacity: contact_capacity,
                    suggest: (contacts * 3).div_ceil(2),
                })
            }
            r => r?,
        };
        self.next_frame += 1;
        self.stats.frames += 1;
        self.stats.bytes += bytes;
        self.stats.max_contacts = self.stats.max_contacts.max(contacts);
        self.stats.seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    fn frame_header<D: Dim>(&self, sys: &System<D>, grains: u64, contacts: u64) -> FrameHeader {
        let p = &sys.plates;
        let mut h = self.header;
        h.message = message::FRAME;
        h.end_reason = end_reason::NONE;
        h.frame_index = self.next_frame;
        h.step = sys.step;
        h.time = sys.time;
        h.box_lengths = sys.box_lengths.to_array3();
        h.bottom_displacement = [p.bottom_displacement, 0.0, 0.0];
        h.top_displacement = [0.0, p.top_displacement, 0.0];
        h.bottom_velocity = [-sys.drive.bottom_velocity, 0.0, 0.0];
        h.top_velocity = [0.0, p.top_velocity, 0.0];
        h.bottom_force = p.bottom_force.to_array3();
        h.top_force = p.top_force.to_array3();
        h.plate_gap = if p.present { sys.plate_gap() } else { 0.0 };
        h.grain_count = grains;
        h.contact_count = contacts;
        h.checksum = 0;
        h
    }

    /// Publishes one thermo record.
    pub fn publish_thermo(&mut self, t: &Thermo) -> Result<(), PublishError> {
        let t0 = Instant::now();
        self.ports.send_thermo(*t)?;
        self.stats.thermo += 1;
        self.stats.seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Publishes a checkpoint marker at `step` ([`message::CHECKPOINT`]:
    /// every frame and thermo record up to `step` was sent, none after).
    pub fn checkpoint_marker(&mut self, step: u64, time: f64) -> Result<(), PublishError> {
        let mut h = self.header;
        h.message = message::CHECKPOINT;
        h.end_reason = end_reason::NONE;
        h.frame_index = self.next_frame;
        h.step = step;
        h.time = time;
        self.ports.send_marker(&h)?;
        Ok(())
    }

    /// A resumed run: the next frame's index is `frames` (the frames the
    /// run had published before its checkpoint), so that frame indices run
    /// on as in the uninterrupted run.
    pub fn continue_from(&mut self, frames: u64) {
        self.next_frame = frames;
    }

    /// Publishes the end-of-run marker (once; later calls do nothing).
    pub fn end_of_run(&mut self, step: u64, time: f64, reason: u32) -> Result<(), PublishError> {
        if self.ended {
            return Ok(());
        }
        self.ended = true;
        let mut h = self.header;
        h.message = message::END_OF_RUN;
        h.end_reason = reason;
        h.frame_index = self.next_frame;
        h.step = step;
        h.time = time;
        self.ports.send_marker(&h)?;
        Ok(())
    }
}

/// True once SIGINT or SIGTERM was received (iceoryx2's signal handler,
/// installed by [`install_termination_handler`] or by a publishing run's
/// node, instead of the default that kills the process). Latched, and the
/// same latch as the frame publisher's (a send waiting for a stalled
/// subscriber gives up on it).
pub fn termination_requested() -> bool {
    grainflow_schemas::publisher::termination_requested()
}

/// Replaces the default action of SIGINT and SIGTERM (killing the process)
/// by a flag that [`termination_requested`] reads, so that a run can stop at
/// a step boundary and close its outputs.
pub fn install_termination_handler() {
    termination_requested();
}
