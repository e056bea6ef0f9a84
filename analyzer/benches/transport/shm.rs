//! The iceoryx2 side of the benchmark, configured like the real run
//! (`simulator/src/publish.rs`, `analyzer/src/source/live.rs`): payload
//! `[u64]` with a [`FrameHeader`] user header, safe overflow off,
//! `RetryUntilDelivered` with a give-up handler, static allocation with the
//! exact largest slice, a notification on the event service after each send,
//! and a subscriber that sleeps on the listener (500 ms timeout, then a
//! liveness check of the publisher).
//!
//! The sender writes every frame into the loaned sample record by record
//! (`split_payload_uninit`, as the simulator does), then stamps the header
//! with the monotonic time just before `send()`. The receiver takes the time
//! after `receive()` returned the sample and it has read the last grain and
//! contact records in place.

use super::clock;
use super::payload::Payload;
use super::peer::Recorder;
use anyhow::{anyhow, bail, Context};
use grainflow_schemas::records::message;
use grainflow_schemas::service::{self, event};
use grainflow_schemas::{
    payload_checksum, payload_words, split_payload, split_payload_uninit, FrameHeader,
    SCHEMA_VERSION,
};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// How often an idle subscriber wakes up (as `LiveOptions::liveness_interval`).
pub const LIVENESS: Duration = Duration::from_millis(500);

type FramePort = iceoryx2::port::publisher::Publisher<ipc::Service, [u64], FrameHeader>;
type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [u64],
    FrameHeader,
>;
type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Publisher of benchmark frames on a private service.
pub struct ShmSender {
    // Field order = drop order: ports, then services, then the node.
    publisher: FramePort,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    frames: FrameService,
    _events: EventService,
    _node: Node<ipc::Service>,
}

fn err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow!("iceoryx2: {what}: {e:?}")
}

/// The simulator's lossless backpressure handler: retry (sleeping 50 µs)
/// until `timeout`, then fail the send.
pub fn backpressure(timeout: Duration) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send {
    move |info: &BackpressureInfo| {
        if info.elapsed_time < timeout {
            std::thread::sleep(Duration::from_micros(50));
            BackpressureAction::Retry
        } else {
            BackpressureAction::DiscardDataAndFail
        }
    }
}

impl ShmSender {
    /// Creates the frame and event services `name` for frames of up to
    /// `max_words` payload words, and the publisher and notifier.
    pub fn create(name: &str, max_words: usize, timeout: Duration) -> anyhow::Result<Self> {
        let cfg = service::config();
        service::cleanup_dead_nodes(&cfg);
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(|e| err("creating the node", e))?;
        let sname = ServiceName::new(name).map_err(|e| err("service name", e))?;
        let frames = node
            .service_builder(&sname)
            .publish_subscribe::<[u64]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(4)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(3)
            .create()
            .map_err(|e| err("creating the frame service", e))?;
        let events = node
            .service_builder(&sname)
            .event()
            .max_notifiers(1)
            .max_listeners(2)
            .max_nodes(3)
            .event_id_max_value(event::MAX)
            .notifier_dropped_event(EventId::new(event::NOTIFIER_DROPPED))
            .notifier_dead_event(EventId::new(event::NOTIFIER_DEAD))
            .create()
            .map_err(|e| err("creating the event service", e))?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(max_words)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(backpressure(timeout))
            .create()
            .map_err(|e| err("creating the publisher", e))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| err("creating the notifier", e))?;
        Ok(ShmSender {
            publisher,
            notifier,
            frames,
            _events: events,
            _node: node,
        })
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.frames.dynamic_config().number_of_subscribers()
    }

    /// Waits until a subscriber is connected.
    pub fn wait_for_subscriber(&self, timeout: Duration) -> anyhow::Result<()> {
        let t0 = Instant::now();
        while self.subscribers() == 0 {
            if t0.elapsed() >= timeout {
                bail!("no subscriber after {:.1} s", timeout.as_secs_f64());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Writes `frame` into a loaned sample, stamps it and sends it.
    pub fn send(&mut self, frame: &Payload, index: u64) -> anyhow::Result<()> {
        let (ng, nc) = (frame.grains.len(), frame.contacts.len());
        let mut sample = self
            .publisher
            .loan_slice_uninit(payload_words(ng, nc))
            .map_err(|e| err("loaning a sample", e))?;
        let (g, c) = split_payload_uninit(sample.payload_mut(), ng, nc);
        for (slot, rec) in g.iter_mut().zip(&frame.grains) {
            slot.write(*rec);
        }
        for (slot, rec) in c.iter_mut().zip(&frame.contacts) {
            slot.write(*rec);
        }
        // SAFETY: `split_payload_uninit` covers the whole payload with exactly
        // `ng` grain and `nc` contact slots, and the two loops above wrote all
        // of them (the slices have the lengths of `frame.grains` and
        // `frame.contacts`), so every payload word is initialised.
        #[allow(unsafe_code)]
        let mut sample = unsafe { sample.assume_init() };
        *sample.user_header_mut() = FrameHeader {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            message: message::FRAME,
            frame_index: index,
            step: index,
            grain_count: ng as u64,
            contact_count: nc as u64,
            checksum: frame.checksum,
            ..Default::default()
        };
        sample.user_header_mut().time = clock::now_s();
        sample.send().map_err(|e| err("sending", e))?;
        let _ = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::FRAME));
        Ok(())
    }

    /// Sends the end-of-run marker.
    pub fn end(&mut self, index: u64) -> anyhow::Result<()> {
        let sample = self
            .publisher
            .loan_slice_uninit(0)
            .map_err(|e| err("loaning the marker", e))?;
        let mut sample = sample.write_from_fn(|_| 0u64);
        *sample.user_header_mut() = FrameHeader {
            schema_version: SCHEMA_VERSION,
            message: message::END_OF_RUN,
            frame_index: index,
            ..Default::default()
        };
        sample.send().map_err(|e| err("sending the marker", e))?;
        let _ = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::END));
        Ok(())
    }
}

/// The peer: subscribes to `name` and records frames until the end-of-run
/// marker. Fails if the publisher vanishes or no frame arrives for `timeout`.
pub fn receive(name: &str, rec: &mut Recorder, timeout: Duration) -> anyhow::Result<()> {
    let cfg = service::config();
    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| err("creating the node", e))?;
    let sname = ServiceName::new(name).map_err(|e| err("service name", e))?;
    let frames = node
        .service_builder(&sname)
        .publish_subscribe::<[u64]>()
        .user_header::<FrameHeader>()
        .open()
        .map_err(|e| err("opening the frame service", e))?;
    let events = node
        .service_builder(&sname)
        .event()
        .open()
        .map_err(|e| err("opening the event service", e))?;
    let sub = frames
        .subscriber_builder()
        .buffer_size(frames.static_config().subscriber_max_buffer_size())
        .create()
        .map_err(|e| err("creating the subscriber", e))?;
    let listener = events
        .listener_builder()
        .create()
        .map_err(|e| err("creating the listener", e))?;
    rec.ready()?;
    let mut last_data = Instant::now();
    loop {
        while let Some(sample) = sub.receive().map_err(|e| err("receiving", e))? {
            let h = *sample.user_header();
            if h.message == message::END_OF_RUN {
                return Ok(());
            }
            let (g, c) = split_payload(&h, sample.payload()).context("benchmark frame")?;
            // Touch the payload: read the last records in place.
            std::hint::black_box((g.last().map(|g| g.mass), c.last().map(|c| c.dissipation)));
            let t = clock::now_s();
            let ack = rec.frame(h.time, t, || {
                payload_checksum(sample.payload()) == h.checksum
            });
            drop(sample);
            last_data = Instant::now();
            if ack {
                rec.ack()?;
            }
        }
        let woken = listener
            .timed_wait(|_| {}, LIVENESS)
            .map_err(|e| err("waiting on the listener", e))?;
        if woken == 0 {
            rec.result.idle_wakeups += 1;
        }
        if last_data.elapsed() >= LIVENESS {
            let _ = node.try_cleanup_dead_nodes();
            if frames.dynamic_config().number_of_publishers() == 0
                && !sub.has_samples().unwrap_or(false)
            {
                bail!("the benchmark publisher vanished");
            }
            if last_data.elapsed() >= timeout {
                bail!("no frame for {:.1} s", timeout.as_secs_f64());
            }
        }
    }
}
