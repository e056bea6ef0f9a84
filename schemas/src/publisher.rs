//! The publishing side of the transport contract: the run's iceoryx2
//! services and ports, created with the settings the subscribers rely on,
//! and a safe in-place frame writer.
//!
//! Used by the simulator (`grainflow_sim::publish`) and by the replay's
//! republisher (`grainflow-analyze replay --publish`), so that both publish
//! exactly the same services. The one `unsafe` step, declaring a loaned
//! sample initialised, happens here and only after the writer has counted
//! every record slot written.

use crate::records::{
    message, payload_checksum, payload_words, split_payload_uninit, ContactRecord, FrameHeader,
    GrainRecord, ThermoRecord,
};
use crate::service::{self, event, Delivery, FrameServiceInfo, RunId};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use std::mem::MaybeUninit;
use std::time::Duration;

/// How the services are sized.
#[derive(Clone, Copy, Debug)]
pub struct Sizing {
    /// Most subscribers at once.
    pub max_subscribers: usize,
    /// Frames a subscriber can queue.
    pub buffer: usize,
    /// Lossless: how long a send may wait for a full subscriber.
    pub send_timeout: Duration,
}

/// A failure of the publishing ports.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    /// The run id is in use by a live process.
    #[error(
        "run id {0} is already publishing (another simulator is alive); choose another --run-id"
    )]
    RunIdInUse(String),
    /// A lossless subscriber did not take a sample within the send timeout.
    #[error("run {run}: lossless delivery of {what} failed: a subscriber did not read for {secs:.1} s ({limit}); giving up")]
    Stalled {
        /// Run id.
        run: String,
        /// What was being sent (`frame 12 (step 1200)`, …).
        what: String,
        /// How long the send waited, in seconds.
        secs: f64,
        /// Which limit that was (`--send-timeout`, or the grace after a
        /// stop request).
        limit: &'static str,
    },
    /// The records written do not match the header's counts.
    #[error("run {run}: a frame announced {want_grains} grains and {want_contacts} contacts but {grains} and {contacts} were written")]
    Incomplete {
        /// Run id.
        run: String,
        /// Announced grains.
        want_grains: u64,
        /// Announced contacts.
        want_contacts: u64,
        /// Written grains.
        grains: u64,
        /// Written contacts.
        contacts: u64,
    },
    /// A frame over the service's capacities (fixed when it was created).
    #[error("run {run}: a frame of {grains} grains and {contacts} contacts exceeds the frame service's capacity of {grain_capacity} grains and {contact_capacity} contacts")]
    FrameTooLarge {
        /// Run id.
        run: String,
        /// Grains of the frame.
        grains: u64,
        /// Contacts of the frame.
        contacts: u64,
        /// Grain capacity.
        grain_capacity: u64,
        /// Contact capacity.
        contact_capacity: u64,
    },
    /// Another iceoryx2 failure.
    #[error("run {run}: {what}: {detail}")]
    Transport {
        /// Run id.
        run: String,
        /// What was attempted.
        what: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
}

fn transport(run: &RunId, what: &'static str, e: impl std::fmt::Debug) -> PortError {
    PortError::Transport {
        run: run.to_string(),
        what,
        detail: format!("{e:?}"),
    }
}

/// True once SIGINT or SIGTERM was received, where iceoryx2's signal
/// handler replaces the default action (a publishing process, or one that
/// installed it by a first call). Latched: iceoryx2 forgets a signal once it
/// has been asked about it, and both the publisher's wait for a stalled
/// subscriber and the simulator's step loop ask.
pub fn termination_requested() -> bool {
    use std::sync::atomic::{AtomicBool, Ordering};
    static REQUESTED: AtomicBool = AtomicBool::new(false);
    if REQUESTED.load(Ordering::Relaxed) {
        return true;
    }
    let now = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
    if now {
        REQUESTED.store(true, Ordering::Relaxed);
    }
    now
}

/// After a stop request, how long a lossless send still waits for a full
/// subscriber (at most `--send-timeout`): long enough for one that is
/// reading, only behind, to make room (the frame in flight and the
/// end-of-run marker reach it), short enough that a stalled one holds the
/// stopping run up for seconds, not the whole send timeout.
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// How long a lossless send waits for a full subscriber now: `timeout`, or
/// [`STOP_GRACE`] once a stop was requested, whichever is shorter.
fn wait_limit(timeout: Duration) -> Duration {
    if termination_requested() {
        timeout.min(STOP_GRACE)
    } else {
        timeout
    }
}

/// Waits for a lossless subscriber to make room, up to [`wait_limit`] (the
/// send then fails with [`PortError::Stalled`]).
fn backpressure(timeout: Duration) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send {
    move |info: &BackpressureInfo| {
        if info.elapsed_time < wait_limit(timeout) {
            // Sleep instead of spinning hot while a subscriber catches up.
            std::thread::sleep(Duration::from_micros(50));
            BackpressureAction::Retry
        } else {
            BackpressureAction::DiscardDataAndFail
        }
    }
}

type FramePub = iceoryx2::port::publisher::Publisher<ipc::Service, [u64], FrameHeader>;
type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [u64],
    FrameHeader,
>;
type ThermoService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, ThermoRecord, ()>;
type ThermoPub = iceoryx2::port::publisher::Publisher<ipc::Service, ThermoRecord, ()>;

/// The run's services and publishing ports.
pub struct FramePorts {
    run: RunId,
    sizing: Sizing,
    grain_capacity: u64,
    contact_capacity: u64,
    // Field order = drop order: ports before services before the node.
    frames_pub: FramePub,
    thermo_pub: ThermoPub,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    frames: FrameService,
    _thermo: ThermoService,
    _events: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    _node: Node<ipc::Service>,
}

/// Writes one frame's records in place; see [`FramePorts::send_frame`].
pub struct RecordWriter<'a> {
    grains: &'a mut [MaybeUninit<GrainRecord>],
    contacts: &'a mut [MaybeUninit<ContactRecord>],
    ng: usize,
    nc: usize,
}

impl RecordWriter<'_> {
    /// Writes the next grain record (ignored beyond the announced count,
    /// which then fails the send).
    #[inline]
    pub fn grain(&mut self, g: GrainRecord) {
        if let Some(slot) = self.grains.get_mut(self.ng) {
            slot.write(g);
        }
        self.ng += 1;
    }
    /// Writes the next contact record (likewise).
    #[inline]
    pub fn contact(&mut self, c: ContactRecord) {
        if let Some(slot) = self.contacts.get_mut(self.nc) {
            slot.write(c);
        }
        self.nc += 1;
    }
}

impl FramePorts {
    /// Creates the run's frame, thermo and event services and their ports.
    /// `node_name` names the iceoryx2 node (`<node_name>/<run>`). Stale
    /// resources of dead processes are removed first; a run id in use by a
    /// live process is refused.
    pub fn create(
        run: &RunId,
        node_name: &str,
        info: &FrameServiceInfo,
        sizing: Sizing,
    ) -> Result<Self, PortError> {
        let cfg = service::config();
        service::cleanup_dead_nodes(&cfg);
        let name = NodeName::new(&format!("{node_name}/{run}"))
            .map_err(|e| transport(run, "node name", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(|e| transport(run, "creating the iceoryx2 node", e))?;
        let frames_name = ServiceName::new(&run.frames_service())
            .map_err(|e| transport(run, "service name", e))?;
        let thermo_name = ServiceName::new(&run.thermo_service())
            .map_err(|e| transport(run, "service name", e))?;
        if ipc::Service::does_exist(
            &frames_name,
            node.config(),
            MessagingPattern::PublishSubscribe,
        )
        .unwrap_or(false)
        {
            return Err(PortError::RunIdInUse(run.to_string()));
        }
        let lossy = info.delivery == Delivery::Lossy;
        let subs = sizing.max_subscribers.max(1);
        let frames = node
            .service_builder(&frames_name)
            .publish_subscribe::<[u64]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(lossy)
            .subscriber_max_buffer_size(sizing.buffer.max(1))
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(subs)
            .max_nodes(subs + 2)
            .create_with_attributes(&info.attributes())
            .map_err(|e| match e {
                iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError::AlreadyExists => {
                    PortError::RunIdInUse(run.to_string())
                }
                e => transport(run, "creating the frame service", e),
            })?;
        let thermo = node
            .service_builder(&thermo_name)
            .publish_subscribe::<ThermoRecord>()
            .enable_safe_overflow(lossy)
            .subscriber_max_buffer_size(256)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(subs)
            .max_nodes(subs + 2)
            .create()
            .map_err(|e| transport(run, "creating the thermo service", e))?;
        let events = node
            .service_builder(&frames_name)
            .event()
            .max_notifiers(1)
            .max_listeners(subs + 2)
            .max_nodes(subs + 2)
            .event_id_max_value(event::MAX)
            .notifier_dropped_event(EventId::new(event::NOTIFIER_DROPPED))
            .notifier_dead_event(EventId::new(event::NOTIFIER_DEAD))
            .open_or_create()
            .map_err(|e| transport(run, "creating the event service", e))?;
        let max_words = payload_words(info.grain_capacity as usize, info.contact_capacity as usize);
        let mut fb = frames
            .publisher_builder()
            .initial_max_slice_len(max_words)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1);
        let mut tb = thermo.publisher_builder().max_loaned_samples(1);
        if !lossy {
            fb = fb
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(backpressure(sizing.send_timeout));
            tb = tb
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(backpressure(sizing.send_timeout));
        }
        let frames_pub = fb
            .create()
            .map_err(|e| transport(run, "creating the frame publisher", e))?;
        let thermo_pub = tb
            .create()
            .map_err(|e| transport(run, "creating the thermo publisher", e))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| transport(run, "creating the notifier", e))?;
        Ok(FramePorts {
            run: run.clone(),
            sizing,
            grain_capacity: info.grain_capacity,
            contact_capacity: info.contact_capacity,
            frames_pub,
            thermo_pub,
            notifier,
            frames,
            _thermo: thermo,
            _events: events,
            _node: node,
        })
    }

    /// Subscribers connected to the frame service now.
    pub fn subscribers(&self) -> usize {
        self.frames.dynamic_config().number_of_subscribers()
    }

    /// Bytes of one frame slot and the slots iceoryx2 reserves for this
    /// publisher (`max_subscribers × (buffer + borrowed) + history + loaned`).
    pub fn shared_memory(&self) -> (u64, u64) {
        let max_words = payload_words(self.grain_capacity as usize, self.contact_capacity as usize);
        let slot = (max_words * 8 + std::mem::size_of::<FrameHeader>()) as u64;
        let slots =
            (self.sizing.max_subscribers.max(1) * (self.sizing.buffer.max(1) + 1) + 1) as u64;
        (slot, slots)
    }

    fn send_error(&self, e: iceoryx2::port::SendError, what: impl FnOnce() -> String) -> PortError {
        match e {
            iceoryx2::port::SendError::UnableToDeliver => {
                let timeout = self.sizing.send_timeout;
                let limit = wait_limit(timeout);
                PortError::Stalled {
                    run: self.run.to_string(),
                    what: what(),
                    secs: limit.as_secs_f64(),
                    limit: if limit < timeout {
                        "the grace after the stop request"
                    } else {
                        "--send-timeout"
                    },
                }
            }
            e => transport(&self.run, "sending", e),
        }
    }

    /// Loans a sample for `header.grain_count` grains and
    /// `header.contact_count` contacts, lets `fill` write the records in
    /// place, checks that exactly that many were written, stamps the header
    /// (with the payload checksum when `checksum`), sends and notifies.
    /// Returns the payload bytes sent.
    pub fn send_frame(
        &self,
        header: &FrameHeader,
        checksum: bool,
        fill: impl FnOnce(&mut RecordWriter<'_>),
    ) -> Result<u64, PortError> {
        if header.grain_count > self.grain_capacity || header.contact_count > self.contact_capacity
        {
            return Err(PortError::FrameTooLarge {
                run: self.run.to_string(),
                grains: header.grain_count,
                contacts: header.contact_count,
                grain_capacity: self.grain_capacity,
                contact_capacity: self.contact_capacity,
            });
        }
        let (ng, nc) = (header.grain_count as usize, header.contact_count as usize);
        let words = payload_words(ng, nc);
        let mut sample = self
            .frames_pub
            .loan_slice_uninit(words)
            .map_err(|e| transport(&self.run, "loaning a frame sample", e))?;
        let (grains, contacts) = split_payload_uninit(sample.payload_mut(), ng, nc);
        let mut w = RecordWriter {
            grains,
            contacts,
            ng: 0,
            nc: 0,
        };
        fill(&mut w);
        if (w.ng, w.nc) != (ng, nc) {
            // The sample is dropped unsent.
            return Err(PortError::Incomplete {
                run: self.run.to_string(),
                want_grains: ng as u64,
                want_contacts: nc as u64,
                grains: w.ng as u64,
                contacts: w.nc as u64,
            });
        }
        // SAFETY: `split_payload_uninit` covers the whole payload with exactly
        // `ng` grain and `nc` contact slots; the writer wrote slots 0, 1, ...
        // in order and counted them, and the counts equal `ng` and `nc`, so
        // every slot, hence every payload word, is initialised.
        let mut sample = unsafe { sample.assume_init() };
        let sum = if checksum {
            payload_checksum(sample.payload())
        } else {
            0
        };
        let h = sample.user_header_mut();
        *h = *header;
        h.checksum = sum;
        sample.send().map_err(|e| {
            self.send_error(e, || {
                format!("frame {} (step {})", header.frame_index, header.step)
            })
        })?;
        let _ = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::FRAME));
        Ok((words * 8) as u64)
    }

    /// The contact capacity per frame.
    pub fn contact_capacity(&self) -> u64 {
        self.contact_capacity
    }

    /// Sends a sample without records, a marker: the end-of-run marker
    /// (notifies [`event::END`]) or a checkpoint marker
    /// ([`message::CHECKPOINT`], notifies [`event::FRAME`]).
    pub fn send_marker(&self, header: &FrameHeader) -> Result<(), PortError> {
        let (what, id) = if header.message == message::CHECKPOINT {
            ("a checkpoint marker", event::FRAME)
        } else {
            ("the end-of-run marker", event::END)
        };
        let sample = self
            .frames_pub
            .loan_slice_uninit(0)
            .map_err(|e| transport(&self.run, what, e))?;
        let mut sample = sample.write_from_fn(|_| 0u64);
        *sample.user_header_mut() = *header;
        sample
            .send()
            .map_err(|e| self.send_error(e, || what.into()))?;
        let _ = self.notifier.notify_with_custom_event_id(EventId::new(id));
        Ok(())
    }

    /// Sends one thermo record and notifies [`event::THERMO`].
    pub fn send_thermo(&self, rec: ThermoRecord) -> Result<(), PortError> {
        self.thermo_pub.send_copy(rec).map_err(|e| {
            self.send_error(e, || format!("the thermo record of step {}", rec.step))
        })?;
        let _ = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::THERMO));
        Ok(())
    }
}
