//! The live source: subscribes to a running simulator over iceoryx2.
//!
//! Connecting: waits (without a deadline unless one is given) for the run's
//! frame service to appear, reads the publisher's attributes and refuses a
//! schema version other than its own with a message naming both, then opens
//! the frame, thermo and event services. Receiving: sleeps on the event
//! listener (no polling loop; an idle subscriber wakes twice a second to check
//! that the publisher is alive and for Ctrl-C), drains the thermo and frame
//! queues, hands every frame to the consumer as borrowed slices of the
//! shared-memory sample and releases the sample right after. Gaps in the frame
//! index are counted as missed frames (lossy delivery); frames before the
//! first one received (a subscriber joining midway) are not.
//!
//! Ending: the end-of-run marker; the publisher gone without a marker
//! (SIGKILL: noticed within about a second through iceoryx2's dead-node
//! cleanup, at most [`LiveOptions::liveness_interval`] plus the cleanup); a
//! consumer stop; SIGINT/SIGTERM.

use super::{
    Consumer, End, Flow, Frame, FrameSource, RunInfo, SourceProgress, SourceStats, StreamError,
};
use grainflow_schemas::records::{end_reason, message};
use grainflow_schemas::service::{self, FrameServiceInfo};
use grainflow_schemas::{split_payload, FrameHeader, RunId, ThermoRecord, SCHEMA_VERSION};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// Options of the live source.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    /// Run to attach to; `None`: the only run publishing (an error if there
    /// are several), waiting for one to appear.
    pub run_id: Option<RunId>,
    /// Give up waiting for the run after this long (`None`: wait forever).
    pub wait: Option<Duration>,
    /// The schema version this subscriber was built for.
    pub schema_version: u32,
    /// Frames to queue (capped by the service's maximum).
    pub buffer: usize,
    /// How often to check that the publisher is alive while no data arrive.
    pub liveness_interval: Duration,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            run_id: None,
            wait: None,
            schema_version: SCHEMA_VERSION,
            buffer: 4,
            liveness_interval: Duration::from_millis(500),
        }
    }
}

/// A schema version mismatch between publisher and subscriber.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("run {run}: the simulator publishes schema version {theirs}, this analyzer reads schema version {ours}; use tools built from the same grainflow version")]
pub struct SchemaMismatch {
    /// Run id.
    pub run: String,
    /// Ours.
    pub ours: u32,
    /// The publisher's.
    pub theirs: u32,
}

/// Why the live source failed; every message names the run once it is
/// known.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The publisher's schema version is not ours.
    #[error(transparent)]
    Schema(#[from] SchemaMismatch),
    /// Listing the runs failed.
    #[error("listing the runs: {0}")]
    ListRuns(String),
    /// Several runs publish and none was chosen.
    #[error("{count} runs are publishing ({runs}); choose one with --run-id")]
    SeveralRuns {
        /// How many.
        count: usize,
        /// Their ids, comma-separated.
        runs: String,
    },
    /// A run id or service name is invalid.
    #[error("{0}")]
    Name(String),
    /// Nothing appeared within `--wait`.
    #[error("no {what} after waiting {seconds:.1} s")]
    TimedOut {
        /// What was waited for.
        what: String,
        /// The wait.
        seconds: f64,
    },
    /// Ctrl-C (or SIGTERM) while waiting.
    #[error("interrupted while waiting for {what}")]
    Interrupted {
        /// What was waited for.
        what: String,
    },
    /// The iceoryx2 node could not be created.
    #[error("creating the iceoryx2 node: {0}")]
    Node(String),
    /// An iceoryx2 call on the run's services failed.
    #[error("run {run}: {what}: {detail}")]
    Transport {
        /// Run id.
        run: String,
        /// What was being done.
        what: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// The services could not be opened within 5 s.
    #[error(
        "run {run}: opening its services failed: frames {frames}, thermo {thermo}, events {events}"
    )]
    Open {
        /// Run id.
        run: String,
        /// The frame service's error, if any.
        frames: String,
        /// The thermo service's.
        thermo: String,
        /// The event service's.
        events: String,
    },
    /// A frame whose payload does not match its header.
    #[error("run {run}: {detail}")]
    Payload {
        /// Run id.
        run: String,
        /// What is wrong.
        detail: String,
    },
}

/// `Some(e)` as iceoryx2 names it, `None` as "none".
fn opt_err<E: std::fmt::Debug>(e: Option<E>) -> String {
    e.map_or("none".to_string(), |e| format!("{e:?}"))
}

type FrameSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, [u64], FrameHeader>;
type ThermoSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ThermoRecord, ()>;
type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [u64],
    FrameHeader,
>;

/// A connected live source.
pub struct LiveSource {
    // Field order = drop order: ports before services before the node.
    frames_sub: FrameSub,
    thermo_sub: ThermoSub,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    frames: FrameService,
    _thermo: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        ThermoRecord,
        (),
    >,
    _events: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    node: Node<ipc::Service>,
    run: RunId,
    info: FrameServiceInfo,
    opts: LiveOptions,
    /// Where a resumed stream starts ([`LiveSource::resume_from`]).
    resume: Option<SourceProgress>,
}

/// True once SIGINT or SIGTERM was received (iceoryx2's handler is installed
/// by the node). Latched, with the same latch as a republisher's wait for a
/// stalled subscriber ([`grainflow_schemas::publisher::termination_requested`]),
/// so that neither consumes the other's signal.
pub fn termination_requested() -> bool {
    grainflow_schemas::publisher::termination_requested()
}

fn pick_run(
    opts: &LiveOptions,
    cfg: &iceoryx2::config::Config,
) -> Result<Option<RunId>, LiveError> {
    if let Some(r) = &opts.run_id {
        return Ok(Some(r.clone()));
    }
    let runs = service::list_runs(cfg).map_err(LiveError::ListRuns)?;
    match runs.len() {
        0 => Ok(None),
        1 => Ok(Some(
            RunId::new(&runs[0].run_id).map_err(|e| LiveError::Name(e.to_string()))?,
        )),
        count => Err(LiveError::SeveralRuns {
            count,
            runs: runs
                .iter()
                .map(|r| r.run_id.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

impl LiveSource {
    /// Waits for the run and connects. Fails on a schema mismatch (the error
    /// is a [`SchemaMismatch`]), on timeout, or on Ctrl-C while waiting.
    pub fn connect(opts: LiveOptions) -> Result<Self, LiveError> {
        let cfg = service::config();
        let t0 = Instant::now();
        let mut announced = false;
        let timed_out = |what: &str| -> Result<(), LiveError> {
            if let Some(w) = opts.wait {
                if t0.elapsed() >= w {
                    return Err(LiveError::TimedOut {
                        what: what.to_string(),
                        seconds: w.as_secs_f64(),
                    });
                }
            }
            if termination_requested() {
                return Err(LiveError::Interrupted {
                    what: what.to_string(),
                });
            }
            Ok(())
        };
        // The node installs the SIGINT/SIGTERM handler, so create it first.
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(|e| LiveError::Node(e.to_string()))?;
        let run = loop {
            if let Some(r) = pick_run(&opts, &cfg)? {
                break r;
            }
            if !announced {
                tracing::info!(
                    "waiting for a simulator to publish (grainflow-sim run SCENE --publish)"
                );
                announced = true;
            }
            timed_out("run publishing")?;
            std::thread::sleep(Duration::from_millis(100));
        };
        let name = |n: String| ServiceName::new(&n).map_err(|e| LiveError::Name(e.to_string()));
        let frames_name = name(run.frames_service())?;
        let thermo_name = name(run.thermo_service())?;
        let transport = |what: &'static str, detail: String| LiveError::Transport {
            run: run.to_string(),
            what,
            detail,
        };
        let info = loop {
            let d = ipc::Service::details(&frames_name, &cfg, MessagingPattern::PublishSubscribe)
                .map_err(|e| transport("reading service details", format!("{e:?}")))?;
            if let Some(d) = d {
                let info = FrameServiceInfo::from_attributes(d.static_details.attributes())
                    .map_err(|e| transport("frame service", e.to_string()))?;
                if info.schema_version != opts.schema_version {
                    return Err(SchemaMismatch {
                        run: run.to_string(),
                        ours: opts.schema_version,
                        theirs: info.schema_version,
                    }
                    .into());
                }
                break info;
            }
            if !announced {
                tracing::info!("waiting for run {run} to start publishing");
                announced = true;
            }
            timed_out(&format!("run {run}"))?;
            std::thread::sleep(Duration::from_millis(100));
        };
        // The simulator creates the frame, thermo and event services one after
        // the other: retry the opens for a moment.
        let t_open = Instant::now();
        let (frames, thermo, events) = loop {
            let f = node
                .service_builder(&frames_name)
                .publish_subscribe::<[u64]>()
                .user_header::<FrameHeader>()
                .open();
            let t = node
                .service_builder(&thermo_name)
                .publish_subscribe::<ThermoRecord>()
                .open();
            let e = node.service_builder(&frames_name).event().open();
            match (f, t, e) {
                (Ok(f), Ok(t), Ok(e)) => break (f, t, e),
                (f, t, e) => {
                    if t_open.elapsed() > Duration::from_secs(5) {
                        return Err(LiveError::Open {
                            run: run.to_string(),
                            frames: opt_err(f.err()),
                            thermo: opt_err(t.err()),
                            events: opt_err(e.err()),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        };
        let max_buf = frames.static_config().subscriber_max_buffer_size();
        let frames_sub = frames
            .subscriber_builder()
            .buffer_size(opts.buffer.clamp(1, max_buf.max(1)))
            .create()
            .map_err(|e| {
                transport(
                    "creating the frame subscriber",
                    format!("{e:?} (too many subscribers? the simulator's --max-subscribers)"),
                )
            })?;
        let thermo_sub = thermo
            .subscriber_builder()
            .create()
            .map_err(|e| transport("creating the thermo subscriber", format!("{e:?}")))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| transport("creating the event listener", format!("{e:?}")))?;
        Ok(LiveSource {
            frames_sub,
            thermo_sub,
            listener,
            frames,
            _thermo: thermo,
            _events: events,
            node,
            run,
            info,
            opts,
            resume: None,
        })
    }

    /// The run attached to.
    pub fn run_id(&self) -> &RunId {
        &self.run
    }

    /// What the publisher states about its service.
    pub fn info(&self) -> &FrameServiceInfo {
        &self.info
    }

    /// Delivers the thermo records of steps below `before` (the held one
    /// first, then the queue's), holding the first later one.
    fn thermo_before<C: Consumer + ?Sized>(
        &mut self,
        before: u64,
        held: &mut Option<ThermoRecord>,
        consumer: &mut C,
        stats: &mut SourceStats,
    ) -> Result<Flow, StreamError<LiveError, C::Error>> {
        loop {
            let Some(t) = self.next_thermo(held).map_err(StreamError::Source)? else {
                return Ok(Flow::Continue);
            };
            if t.step >= before {
                *held = Some(t);
                return Ok(Flow::Continue);
            }
            stats.thermo += 1;
            if consumer.thermo(&t).map_err(StreamError::Consumer)? == Flow::Stop {
                return Ok(Flow::Stop);
            }
        }
    }

    /// The next thermo record: the held one, else the queue's next (none
    /// when the queue is empty).
    fn next_thermo(
        &mut self,
        held: &mut Option<ThermoRecord>,
    ) -> Result<Option<ThermoRecord>, LiveError> {
        if let Some(t) = held.take() {
            return Ok(Some(t));
        }
        match self.thermo_sub.receive() {
            Ok(s) => Ok(s.map(|s| *s.payload())),
            Err(e) => Err(LiveError::Transport {
                run: self.run.to_string(),
                what: "receiving thermo",
                detail: format!("{e:?}"),
            }),
        }
    }

    /// Continues the counters of a checkpoint's analysis: frame gaps,
    /// received counts and the first frame are those of the run it resumes.
    pub fn resume_from(&mut self, progress: SourceProgress) {
        self.resume = Some(progress);
    }

    fn publisher_alive(&self) -> bool {
        // Dead nodes (SIGKILL) keep their ports registered until someone cleans
        // up after them; do it here, then count.
        let _ = self.node.try_cleanup_dead_nodes();
        self.frames.dynamic_config().number_of_publishers() > 0
    }
}

impl FrameSource for LiveSource {
    type Error = LiveError;

    fn run<C: Consumer + ?Sized>(
        &mut self,
        consumer: &mut C,
    ) -> Result<(End, SourceStats), StreamError<LiveError, C::Error>> {
        let info = RunInfo {
            run_id: self.run.to_string(),
            dim: self.info.dim,
            scene: self.info.scene.clone(),
            schema_version: self.info.schema_version,
            delivery: self.info.delivery.name().to_string(),
        };
        // Spans: the run at `info`, each frame at `trace` (free unless
        // `RUST_LOG` asks for it).
        let _run = tracing::info_span!("run", run_id = %info.run_id).entered();
        // A resumed analysis goes on from its checkpoint's counters.
        let from = self.resume.take().unwrap_or_default();
        let mut stats = from.stats;
        let mut last_index: Option<u64> = from.last_index;
        let mut last_step: Option<u64> = from.last_step;
        let mut failure: Option<StreamError<LiveError, C::Error>> = None;
        let run_name = self.run.to_string();
        let transport = |what: &'static str, detail: String| {
            StreamError::Source(LiveError::Transport {
                run: run_name.clone(),
                what,
                detail,
            })
        };
        let mut last_data = Instant::now();
        if let Err(e) = consumer.begin(&info) {
            let _ = consumer.finish(&End::Stopped, &stats);
            return Err(StreamError::Consumer(e));
        }
        // Records go to the consumer in the order the simulator sent them,
        // whatever the timing of the two queues: a frame after every thermo
        // record of an earlier step (the simulator sends a step's frame,
        // then its thermo record), a marker after every thermo record up to
        // its step. `held` is the first thermo record taken off its queue
        // that must wait for a frame.
        let mut held: Option<ThermoRecord> = None;
        let end = 'outer: loop {
            loop {
                let sample = match self.frames_sub.receive() {
                    Ok(s) => s,
                    Err(e) => {
                        failure = Some(transport("receiving a frame", format!("{e:?}")));
                        break 'outer End::Stopped;
                    }
                };
                let Some(sample) = sample else {
                    // No frame: one thermo record, unless a frame sent
                    // before it has arrived meanwhile.
                    let t = match self.next_thermo(&mut held) {
                        Ok(t) => t,
                        Err(e) => {
                            failure = Some(StreamError::Source(e));
                            break 'outer End::Stopped;
                        }
                    };
                    let Some(t) = t else { break };
                    if self.frames_sub.has_samples().unwrap_or(false) {
                        held = Some(t);
                        continue;
                    }
                    last_data = Instant::now();
                    stats.thermo += 1;
                    match consumer.thermo(&t) {
                        Ok(Flow::Continue) => continue,
                        Ok(Flow::Stop) => break 'outer End::Stopped,
                        Err(e) => {
                            failure = Some(StreamError::Consumer(e));
                            break 'outer End::Stopped;
                        }
                    }
                };
                last_data = Instant::now();
                let h = *sample.user_header();
                if h.schema_version != self.opts.schema_version {
                    failure = Some(StreamError::Source(
                        SchemaMismatch {
                            run: self.run.to_string(),
                            ours: self.opts.schema_version,
                            theirs: h.schema_version,
                        }
                        .into(),
                    ));
                    break 'outer End::Stopped;
                }
                // The thermo records sent before this frame or marker.
                let before = match h.message {
                    message::END_OF_RUN => u64::MAX,
                    message::CHECKPOINT => h.step.saturating_add(1),
                    _ => h.step,
                };
                match self.thermo_before(before, &mut held, consumer, &mut stats) {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => break 'outer End::Stopped,
                    Err(e) => {
                        failure = Some(e);
                        break 'outer End::Stopped;
                    }
                }
                if h.message == message::CHECKPOINT {
                    let at = SourceProgress {
                        stats,
                        last_index,
                        last_step,
                    };
                    if let Err(e) = consumer.checkpoint(h.step, &at) {
                        failure = Some(StreamError::Consumer(e));
                        break 'outer End::Stopped;
                    }
                    continue;
                }
                if let Some(l) = last_index {
                    if h.frame_index > l + 1 {
                        stats.missed += h.frame_index - l - 1;
                    }
                }
                last_index = Some(h.frame_index);
                if h.message == message::END_OF_RUN {
                    break 'outer End::Marker {
                        step: h.step,
                        reason: end_reason::name(h.end_reason).to_string(),
                    };
                }
                if stats.frames == 0 {
                    stats.first_frame = Some(h.frame_index);
                }
                let (grains, contacts) = match split_payload(&h, sample.payload()) {
                    Ok(x) => x,
                    Err(e) => {
                        failure = Some(StreamError::Source(LiveError::Payload {
                            run: self.run.to_string(),
                            detail: e.to_string(),
                        }));
                        break 'outer End::Stopped;
                    }
                };
                stats.frames += 1;
                last_step = Some(h.step);
                let _frame =
                    tracing::trace_span!("frame", index = h.frame_index, step = h.step).entered();
                let flow = consumer.frame(&Frame {
                    header: &h,
                    grains,
                    contacts,
                });
                drop(sample);
                match flow {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => break 'outer End::Stopped,
                    Err(e) => {
                        failure = Some(StreamError::Consumer(e));
                        break 'outer End::Stopped;
                    }
                }
            }
            if termination_requested() {
                break End::Stopped;
            }
            let _ = self
                .listener
                .timed_wait(|_| {}, self.opts.liveness_interval);
            if last_data.elapsed() >= self.opts.liveness_interval && !self.publisher_alive() {
                // Samples already queued survive the publisher: drain them first.
                if self.frames_sub.has_samples().unwrap_or(false)
                    || self.thermo_sub.has_samples().unwrap_or(false)
                {
                    continue;
                }
                break End::PublisherLost { last_step };
            }
        };
        let fin = consumer.finish(&end, &stats);
        if let Some(e) = failure {
            return Err(e);
        }
        fin.map_err(StreamError::Consumer)?;
        Ok((end, stats))
    }
}
