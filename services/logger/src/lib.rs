//! The logger process (`mbfc logger --out FILE.mcap`): subscribes to every
//! topic and writes MCAP that Foxglove and PlotJuggler open as is — one
//! channel per topic, protobuf messages under schemas derived from the
//! protocol's types (mbfc-logformat), zstd chunks — and records every break
//! in a topic's sequence numbers on `/logger/gaps`. Beside the data: the arm
//! in 3D (`/tf`, `/scene/arm`, `/scene/forces`) and the processes' log
//! lines (`/log`) in Foxglove's schemas, and with `--live` the same
//! channels served to Foxglove over WebSocket ([`live`]).
//!
//! Two threads, both at normal priority on the housekeeping CPU. The drain
//! thread empties the shared-memory buffers every `logger.poll_ms` and
//! checks sequence numbers; it never touches the disk. The writer thread
//! encodes, compresses and writes, and closes a chunk every
//! `logger.flush_interval_ms`. Between them a bounded queue: when the disk
//! stalls long enough to fill it, messages are dropped and recorded as
//! gaps instead of letting the shared-memory buffers overflow silently.
//! The servo never waits for any of this: its services use safe overflow.

pub mod lines;
pub mod live;
pub mod scene;
pub mod seq;
pub mod sink;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use mbfc_config::Config;
use mbfc_config::cli::{ConfigArgs, load_config};
pub use mbfc_logformat::GAPS_TOPIC;
use mbfc_logformat::GapEvent;
use mbfc_protocol::Sequenced;
use mbfc_protocol::{
    self as proto, ForceCommand, HandState, LinkStatus, ModeCommand, OperatorCommand, ServoState,
    SupervisorStatus, TimingReport,
};
pub use mbfc_rt::Stops;
use scene::Geometry;
use seq::{SeqTracker, TopicStats};
use sink::{CHANNELS, Item, McapSink, SinkStats};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// `mbfc logger`.
#[derive(Debug, Clone, clap::Args)]
pub struct LoggerArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The MCAP file to write (replaced if it exists); its counts go to FILE.mcap.summary.json.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<mbfc_config::cli::DurationArg>,
    /// Also serve the live view to Foxglove (WebSocket on live.address, 127.0.0.1:8765 by default).
    #[arg(long)]
    pub live: bool,
    /// Follow the *.log files of DIR (the processes' output) into /log.
    #[arg(long, value_name = "DIR")]
    pub process_logs: Option<PathBuf>,
}

/// What a logger does beyond writing the file.
#[derive(Debug, Clone, Default)]
pub struct LoggerOptions {
    pub live: bool,
    pub process_logs: Option<PathBuf>,
}

/// Why the logger could not record, or could not finish its file.
#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    /// iceoryx2 refused a node, service or port.
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    /// A subscriber failed to receive on its topic.
    #[error("receive on {topic}: {source}")]
    Receive {
        topic: &'static str,
        #[source]
        source: iceoryx2::port::ReceiveError,
    },
    /// The file could not be created or written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: WriteError,
    },
    /// The writer thread could not start.
    #[error("writer thread: {0}")]
    Spawn(#[source] std::io::Error),
    #[error("writer thread: panicked")]
    Panicked,
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

/// What failed writing the log or its summary.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error(transparent)]
    File(#[from] std::io::Error),
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
}

/// One topic of the final summary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSummary {
    pub topic: &'static str,
    pub stats: TopicStats,
    /// Messages of this channel in the file, by the MCAP writer's count.
    pub in_file: u64,
}

/// What a run of the logger recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggerSummary {
    pub file: PathBuf,
    pub duration_s: f64,
    pub bytes: u64,
    pub chunks: u64,
    /// The topics in [`sink::CHANNELS`] order (without the gap channel).
    pub topics: Vec<TopicSummary>,
    /// Messages on `/logger/gaps`.
    pub gap_records: u64,
    /// Messages of the 3D and log channels.
    pub view_messages: u64,
    /// Copies the live view could not take (its queue was full).
    pub live_dropped: u64,
}

impl LoggerSummary {
    pub fn total_gaps(&self) -> u64 {
        self.topics.iter().map(|t| t.stats.gaps).sum()
    }
    pub fn total_missing(&self) -> u64 {
        self.topics.iter().map(|t| t.stats.missing).sum()
    }
    pub fn total_restarts(&self) -> u64 {
        self.topics.iter().map(|t| t.stats.restarts).sum()
    }
    pub fn total_queue_dropped(&self) -> u64 {
        self.topics.iter().map(|t| t.stats.queue_dropped).sum()
    }

    /// The summary file's content.
    pub fn to_json(&self) -> String {
        let topics: serde_json::Map<String, serde_json::Value> = self
            .topics
            .iter()
            .map(|t| {
                let st = &t.stats;
                let entry = serde_json::json!({
                    "received": st.received,
                    "written": st.written,
                    "in_file": t.in_file,
                    "gaps": st.gaps,
                    "missing": st.missing,
                    "restarts": st.restarts,
                    "queue_dropped": st.queue_dropped,
                    "first_seq": st.first_seq,
                    "last_seq": st.last_seq,
                });
                (t.topic.to_string(), entry)
            })
            .collect();
        let summary = serde_json::json!({
            "file": self.file.display().to_string(),
            // Milliseconds are what a log's length is read to.
            "duration_s": (self.duration_s * 1e3).round() / 1e3,
            "bytes": self.bytes,
            "chunks": self.chunks,
            "view_messages": self.view_messages,
            "live_dropped": self.live_dropped,
            "gap_records": self.gap_records,
            "gaps": self.total_gaps(),
            "missing": self.total_missing(),
            "restarts": self.total_restarts(),
            "queue_dropped": self.total_queue_dropped(),
            "topics": topics,
        });
        format!("{summary}\n")
    }

    /// The path of the summary file next to an MCAP file.
    pub fn path_for(mcap: &Path) -> PathBuf {
        let mut name = mcap.as_os_str().to_owned();
        name.push(".summary.json");
        PathBuf::from(name)
    }
}

/// `mbfc logger`: load the config, log until SIGINT/SIGTERM (or the duration), exit 0.
pub fn run(args: LoggerArgs) -> ExitCode {
    let config = match load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let stops = match Stops::on_signals().and_then(Stops::with_parent_lost) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("mbfc logger: {}", mbfc_rt::lifecycle::chain(&e));
            return ExitCode::FAILURE;
        }
    };
    let opts = LoggerOptions {
        live: args.live,
        process_logs: args.process_logs.clone(),
    };
    match run_logger(
        &LoggerSettings::from_config(&config),
        &args.out,
        args.duration.map(|d| d.secs()),
        &stops,
        &opts,
    ) {
        Ok(summary) => {
            let state = summary.topics.first();
            eprintln!(
                "mbfc logger: wrote {} ({} bytes, {:.1} s): {} ServoState; gaps {} ({} missing), restarts {}, queue drops {}",
                summary.file.display(),
                summary.bytes,
                summary.duration_s,
                state.map_or(0, |t| t.in_file),
                summary.total_gaps(),
                summary.total_missing(),
                summary.total_restarts(),
                summary.total_queue_dropped(),
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mbfc logger: {e}");
            ExitCode::FAILURE
        }
    }
}

/// A subscriber with its topic's sequence check.
struct Tap<T: ZeroCopySend + Debug + 'static> {
    /// None: a topic this run does not record (its channel stays empty).
    subscriber: Option<Subscriber<ipc::Service, T, ()>>,
    tracker: SeqTracker,
    wrap: fn(T) -> Item,
}

/// The writer thread went away (it failed; its error comes from `join`).
struct WriterGone;

/// The drain side of the queue to the writer thread.
struct Queue {
    tx: SyncSender<Item>,
    /// Copies for the live view (None without --live).
    live: Option<live::LiveFeed>,
    /// Items sent and not yet taken by the writer. Only this thread adds, so
    /// the room it sees can only grow until it sends.
    in_flight: Arc<AtomicUsize>,
    capacity: usize,
    gap_records: u64,
}

impl Queue {
    fn send(&self, item: Item) -> Result<bool, WriterGone> {
        match self.tx.try_send(item) {
            Ok(()) => {
                self.in_flight.fetch_add(1, Ordering::Relaxed);
                Ok(true)
            }
            Err(TrySendError::Full(_)) => Ok(false),
            Err(TrySendError::Disconnected(_)) => Err(WriterGone),
        }
    }

    /// Queue one received message, with the gap record it reveals first.
    /// Both go in or neither: a dropped message then widens the next
    /// record's gap instead of making a record of its own.
    fn offer(
        &mut self,
        tracker: &mut SeqTracker,
        seq: u64,
        t_ns: u64,
        item: Item,
    ) -> Result<(), WriterGone> {
        tracker.stats.received += 1;
        let event = tracker.check(seq, t_ns, mbfc_rt::now_ns());
        if let Some(live) = &mut self.live {
            live.offer(&item);
        }
        let needed = 1 + usize::from(event.is_some());
        let room = self
            .capacity
            .saturating_sub(self.in_flight.load(Ordering::Relaxed));
        if room < needed {
            tracker.message_dropped();
            return Ok(());
        }
        if let Some(mut event) = event {
            event.seq = self.gap_records + 1;
            if let Some(live) = &mut self.live {
                live.offer(&Item::Gap(event));
            }
            if !self.send(Item::Gap(event))? {
                tracker.message_dropped();
                return Ok(());
            }
            self.gap_records += 1;
            tracker.event_written(&event);
        }
        if self.send(item)? {
            tracker.message_written(seq);
        } else {
            tracker.message_dropped();
        }
        Ok(())
    }

    /// A log line: to the file if there is room, and to the live view.
    fn line(&mut self, line: scene::LogLine) -> Result<(), WriterGone> {
        let item = Item::Line(line);
        if let Some(live) = &mut self.live {
            live.offer(&item);
        }
        // Lines never take the last room from the topics.
        if self.in_flight.load(Ordering::Relaxed) + 64 < self.capacity {
            self.send(item)?;
        }
        Ok(())
    }

    /// At shutdown the writer drains the queue, so here a record may wait for room.
    fn offer_blocking(&mut self, mut event: GapEvent, tracker: &mut SeqTracker) {
        event.seq = self.gap_records + 1;
        if self.tx.send(Item::Gap(event)).is_ok() {
            self.in_flight.fetch_add(1, Ordering::Relaxed);
            self.gap_records += 1;
            tracker.event_written(&event);
        }
    }
}

impl<T: ZeroCopySend + Debug + Copy + Sequenced + 'static> Tap<T> {
    fn open(
        node: &Node<ipc::Service>,
        topic: &proto::Topic,
        wrap: fn(T) -> Item,
    ) -> Result<Self, LoggerError> {
        // All of the service's buffer (1 s of ServoState): room for a
        // logger descheduled for 250 ms and more.
        let subscriber = proto::subscriber::<T>(node, topic, proto::Reading::Every)?;
        Ok(Tap {
            subscriber: Some(subscriber),
            tracker: SeqTracker::new(topic.log_topic),
            wrap,
        })
    }

    /// A topic left out of this run's log.
    fn skipped(topic: &proto::Topic, wrap: fn(T) -> Item) -> Self {
        Tap {
            subscriber: None,
            tracker: SeqTracker::new(topic.log_topic),
            wrap,
        }
    }

    /// Everything queued in shared memory, into the write queue.
    fn drain(&mut self, queue: &mut Queue) -> Result<usize, DrainError> {
        let Some(subscriber) = &self.subscriber else {
            return Ok(0);
        };
        let mut n = 0;
        loop {
            let msg: T = match subscriber.receive() {
                Ok(Some(sample)) => *sample,
                Ok(None) => return Ok(n),
                Err(source) => {
                    return Err(DrainError::Ipc(LoggerError::Receive {
                        topic: self.tracker.topic,
                        source,
                    }));
                }
            };
            n += 1;
            queue
                .offer(&mut self.tracker, msg.seq(), msg.t_ns(), (self.wrap)(msg))
                .map_err(|_| DrainError::WriterGone)?;
        }
    }
}

enum DrainError {
    Ipc(LoggerError),
    WriterGone,
}

/// The subscribers.
struct Taps {
    state: Tap<ServoState>,
    timing: Tap<TimingReport>,
    force: Tap<ForceCommand>,
    mode: Tap<ModeCommand>,
    status: Tap<SupervisorStatus>,
    operator: Tap<OperatorCommand>,
    link: Tap<LinkStatus>,
    hand_device: Tap<HandState>,
    master_hand: Tap<HandState>,
}

impl Taps {
    /// A subscriber per recorded topic (`MASTER_HAND` only when recorded).
    fn open(node: &Node<ipc::Service>, config: &LoggerSettings) -> Result<Taps, LoggerError> {
        Ok(Taps {
            state: Tap::open(node, &proto::SERVO_STATE, Item::State)?,
            timing: Tap::open(node, &proto::SERVO_TIMING, Item::Timing)?,
            force: Tap::open(node, &proto::FORCE_COMMAND, Item::Force)?,
            mode: Tap::open(node, &proto::MODE_COMMAND, Item::Mode)?,
            status: Tap::open(node, &proto::SUPERVISOR_STATUS, Item::Status)?,
            operator: Tap::open(node, &proto::OPERATOR_COMMAND, Item::Operator)?,
            link: Tap::open(node, &proto::LINK_STATUS, Item::Link)?,
            // Published only on a master's site (the device only with
            // master.hand = "device"); without a publisher they stay empty.
            hand_device: Tap::open(node, &proto::HAND_DEVICE, Item::HandDevice)?,
            master_hand: if config.record_master_hand {
                Tap::open(node, &proto::MASTER_HAND, Item::MasterHand)?
            } else {
                Tap::skipped(&proto::MASTER_HAND, Item::MasterHand)
            },
        })
    }

    fn drain(&mut self, q: &mut Queue) -> Result<usize, DrainError> {
        Ok(self.state.drain(q)?
            + self.timing.drain(q)?
            + self.force.drain(q)?
            + self.mode.drain(q)?
            + self.status.drain(q)?
            + self.operator.drain(q)?
            + self.link.drain(q)?
            + self.hand_device.drain(q)?
            + self.master_hand.drain(q)?)
    }

    fn trackers(&mut self) -> [&mut SeqTracker; 9] {
        [
            &mut self.state.tracker,
            &mut self.timing.tracker,
            &mut self.force.tracker,
            &mut self.mode.tracker,
            &mut self.status.tracker,
            &mut self.operator.tracker,
            &mut self.link.tracker,
            &mut self.hand_device.tracker,
            &mut self.master_hand.tracker,
        ]
    }
}

fn writer_loop(
    mut sink: McapSink,
    rx: Receiver<Item>,
    in_flight: Arc<AtomicUsize>,
    flush_every: Duration,
) -> Result<SinkStats, LoggerError> {
    let mut next_flush = Instant::now() + flush_every;
    loop {
        let now = Instant::now();
        if now >= next_flush {
            sink.flush()?;
            next_flush = now + flush_every;
        }
        match rx.recv_timeout(next_flush.saturating_duration_since(now)) {
            Ok(item) => {
                in_flight.fetch_sub(1, Ordering::Relaxed);
                sink.write(&item)?;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    sink.finish()
}

/// Unix time minus CLOCK_MONOTONIC now, ns: a message's log time is its t_ns plus this.
fn epoch_offset_ns() -> i128 {
    let mono = mbfc_rt::now_ns();
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    real - mono as i128
}

fn run_metadata(config: &LoggerSettings, offset_ns: i128) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    // Log times are Unix time (Foxglove shows them as dates); each
    // message's t_ns is CLOCK_MONOTONIC: log time = t_ns + this offset.
    m.insert("log_time".to_string(), "unix_epoch_ns".to_string());
    m.insert("t_ns".to_string(), "CLOCK_MONOTONIC".to_string());
    m.insert(
        "realtime_minus_monotonic_ns".to_string(),
        offset_ns.to_string(),
    );
    m.insert("domain".to_string(), config.domain.clone());
    m.insert(
        "logger".to_string(),
        format!("mbfc-logger {}", env!("CARGO_PKG_VERSION")),
    );
    m
}

/// How long past the servo's safe stop the logger waits for the servo to
/// end after its parent is lost.
pub const PARENT_LOST_GRACE: Duration = Duration::from_millis(400);

/// What the logger process uses of the configuration, built once at the
/// edge from the validated [`Config`].
#[derive(Debug, Clone, PartialEq)]
pub struct LoggerSettings {
    /// The iceoryx2 domain it records.
    pub domain: String,
    /// The CPU of the soft-real-time processes (`rt.housekeeping_cpu`).
    pub cpu: Option<usize>,
    /// `logger.*`: the MCAP writer, its queue and polling.
    pub logger: mbfc_config::LoggerConfig,
    /// `live.*`: the Foxglove WebSocket server of `--live`.
    pub live: mbfc_config::LiveConfig,
    /// The arm and the wall, for the 3D views.
    pub geometry: Geometry,
    /// After SIGHUP, the longest the logger waits for the servo to end:
    /// its safe stop (`servo.safe_stop_ms`) and [`PARENT_LOST_GRACE`].
    pub parent_lost_wait: Duration,
    /// Record the master's answer to a haptic device (`/master/hand`):
    /// only with `master.hand = "device"`. Otherwise it repeats
    /// /master/force_command and would add a fifth to the log.
    pub record_master_hand: bool,
    /// The effective configuration as TOML (complete, extends nothing):
    /// written into the log as the metadata record [`CONFIG_METADATA`], so
    /// a log stands alone (`mbfc replay` builds the servo's core from it).
    pub config_toml: String,
}

/// The MCAP metadata record holding the run's configuration: its key
/// [`CONFIG_METADATA_KEY`] is the effective configuration as TOML.
pub const CONFIG_METADATA: &str = "mbfc.config";
pub const CONFIG_METADATA_KEY: &str = "toml";

impl LoggerSettings {
    pub fn from_config(c: &Config) -> Self {
        LoggerSettings {
            domain: c.ipc.domain.clone(),
            cpu: c.rt.other_cpu(),
            logger: c.logger.clone(),
            live: c.live.clone(),
            geometry: Geometry::from_config(c),
            parent_lost_wait: Duration::from_secs_f64(c.servo.safe_stop_ms / 1000.0)
                + PARENT_LOST_GRACE,
            record_master_hand: c.master.hand == mbfc_config::HandModel::Device,
            config_toml: c.to_toml(),
        }
    }
}

/// Log every topic of the settings' domain to `out` until `stops` says so or
/// `duration_s` has passed; then finish the file, write its summary file
/// next to it and return the summary.
pub fn run_logger(
    config: &LoggerSettings,
    out: &Path,
    duration_s: Option<f64>,
    stops: &Stops,
    opts: &LoggerOptions,
) -> Result<LoggerSummary, LoggerError> {
    if let Some(cpu) = config.cpu
        && !mbfc_rt::setup::pin_current_thread(cpu)
    {
        eprintln!("mbfc logger: warning: cannot pin to CPU {cpu} (rt.housekeeping_cpu)");
    }
    let ipc = proto::ipc_config(&config.domain)?;
    let node = proto::create_node(&ipc, proto::node::LOGGER)?;
    let mut taps = Taps::open(&node, config)?;
    let offset_ns = epoch_offset_ns();
    let sink = McapSink::create(out, config, &run_metadata(config, offset_ns), offset_ns)?;
    let capacity = config.logger.queue_capacity;
    let (tx, rx) = std::sync::mpsc::sync_channel(capacity);
    let in_flight = Arc::new(AtomicUsize::new(0));
    let flush_every = Duration::from_secs_f64(config.logger.flush_interval_ms / 1000.0);
    // Spawned after pinning: it inherits the housekeeping CPU.
    let writer = {
        let in_flight = in_flight.clone();
        std::thread::Builder::new()
            .name("mbfc-log-write".to_string())
            .spawn(move || writer_loop(sink, rx, in_flight, flush_every))
            .map_err(LoggerError::Spawn)?
    };
    // Spawned after pinning too.
    let (feed, live) = start_live(config, opts, offset_ns);
    let live_dropped = feed.as_ref().map(|f| f.dropped.clone());
    let mut queue = Queue {
        tx,
        live: feed,
        in_flight,
        capacity,
        gap_records: 0,
    };
    eprintln!(
        "mbfc logger: recording domain {} to {}",
        config.domain,
        out.display()
    );
    let start = Instant::now();
    let ipc_error = record(
        &mut taps,
        &mut queue,
        &ipc,
        config,
        opts,
        Until {
            stops,
            duration_s,
            start,
        },
        offset_ns,
    );
    // Drops that no later message revealed are gaps too.
    let now = mbfc_rt::now_ns();
    for tracker in taps.trackers() {
        if let Some(event) = tracker.trailing_drops(now) {
            queue.offer_blocking(event, tracker);
        }
    }
    let gap_records = queue.gap_records;
    drop(queue);
    if let Some(live) = live {
        live.join();
    }
    let written = writer.join().map_err(|_| LoggerError::Panicked)??;
    if let Some(e) = ipc_error {
        return Err(e);
    }
    let topics = taps
        .trackers()
        .into_iter()
        .enumerate()
        .map(|(i, t)| TopicSummary {
            topic: CHANNELS[i],
            stats: t.stats.clone(),
            in_file: written.messages[i],
        })
        .collect();
    let summary = LoggerSummary {
        file: out.to_path_buf(),
        duration_s: start.elapsed().as_secs_f64(),
        bytes: written.bytes,
        chunks: written.chunks,
        topics,
        gap_records,
        view_messages: written.view_messages,
        live_dropped: live_dropped.map_or(0, |d| d.load(Ordering::Relaxed)),
    };
    let path = LoggerSummary::path_for(out);
    std::fs::write(&path, summary.to_json()).map_err(|e| LoggerError::Write {
        path: path.clone(),
        source: e.into(),
    })?;
    Ok(summary)
}

/// With `--live`, the live view and its feed; one that cannot start is a
/// warning: the log comes first.
fn start_live(
    config: &LoggerSettings,
    opts: &LoggerOptions,
    offset_ns: i128,
) -> (Option<live::LiveFeed>, Option<live::Live>) {
    if !opts.live {
        return (None, None);
    }
    let addr = config.live.socket_addr();
    if !addr.ip().is_loopback() {
        eprintln!(
            "mbfc logger: warning: the live view listens on {addr} (live.address, live.allow_remote = true): \
             anyone who can reach this port sees the robot's data"
        );
    }
    match live::start(config, offset_ns) {
        Ok((feed, live)) => {
            eprintln!(
                "mbfc logger: live view on {} (Foxglove: Open connection → Foxglove WebSocket)",
                live.url
            );
            (Some(feed), Some(live))
        }
        Err(e) => {
            eprintln!("mbfc logger: warning: no live view: {e}");
            (None, None)
        }
    }
}

/// When the recording ends.
#[derive(Clone, Copy)]
struct Until<'a> {
    stops: &'a Stops,
    duration_s: Option<f64>,
    start: Instant,
}

/// Drain the shared-memory buffers into the queue every `logger.poll_ms`
/// (the processes' log lines every 100 ms) until stopped, the duration
/// passed, the writer went away, or, once the parent is lost, the servo has
/// stopped. Returns the receive error that ended it, if one did.
fn record(
    taps: &mut Taps,
    queue: &mut Queue,
    ipc: &iceoryx2::config::Config,
    config: &LoggerSettings,
    opts: &LoggerOptions,
    until: Until<'_>,
    offset_ns: i128,
) -> Option<LoggerError> {
    let mut follower = opts.process_logs.as_deref().map(lines::Follower::new);
    let mut lines_buf = Vec::new();
    let mut next_lines = Instant::now();
    let poll = Duration::from_secs_f64(config.logger.poll_ms / 1000.0);
    let parent_lost_wait = config.parent_lost_wait;
    let mut parent_lost_at: Option<Instant> = None;
    let mut last_servo_check = Instant::now();
    loop {
        match taps.drain(queue) {
            Ok(_) => {}
            Err(DrainError::WriterGone) => return None,
            Err(DrainError::Ipc(e)) => return Some(e),
        }
        if let Some(f) = &mut follower
            && Instant::now() >= next_lines
        {
            next_lines = Instant::now() + Duration::from_millis(100);
            f.poll(sink::epoch(mbfc_rt::now_ns(), offset_ns), &mut lines_buf);
            for line in lines_buf.drain(..) {
                if queue.line(line).is_err() {
                    break;
                }
            }
        }
        if until.stops.stop_requested()
            || until
                .duration_s
                .is_some_and(|d| until.start.elapsed().as_secs_f64() >= d)
        {
            return None;
        }
        if parent_lost_at.is_none() && until.stops.parent_lost() {
            eprintln!("mbfc logger: parent lost (SIGHUP): recording until the servo stops");
            parent_lost_at = Some(Instant::now());
        }
        if let Some(at) = parent_lost_at
            && last_servo_check.elapsed() >= Duration::from_millis(20)
        {
            last_servo_check = Instant::now();
            // Its node goes when it exits, after its last state: take that, then end.
            if !proto::live_node_exists(ipc, proto::node::SERVO) || at.elapsed() > parent_lost_wait
            {
                let _ = taps.drain(queue);
                return None;
            }
        }
        std::thread::sleep(poll);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_protocol::ServoState;

    #[test]
    fn a_full_write_queue_drops_whole_messages_and_records_them_as_one_gap() {
        let (tx, rx) = std::sync::mpsc::sync_channel(4);
        let in_flight = Arc::new(AtomicUsize::new(0));
        let mut q = Queue {
            tx,
            live: None,
            in_flight: in_flight.clone(),
            capacity: 4,
            gap_records: 0,
        };
        let mut t = SeqTracker::new("/servo/state");
        let offer = |q: &mut Queue, t: &mut SeqTracker, seq: u64| -> Result<(), WriterGone> {
            let msg = ServoState {
                seq,
                t_ns: 1000 + seq,
                ..ServoState::default()
            };
            q.offer(t, seq, msg.t_ns, Item::State(msg))
        };
        // The writer is stuck: four fit, six are dropped.
        for seq in 0..10 {
            assert!(offer(&mut q, &mut t, seq).is_ok());
        }
        assert_eq!((t.stats.written, t.stats.queue_dropped), (4, 6));
        // The writer catches up.
        let mut taken = Vec::new();
        while let Ok(item) = rx.try_recv() {
            in_flight.fetch_sub(1, Ordering::Relaxed);
            taken.push(item.seq());
        }
        assert_eq!(taken, [0, 1, 2, 3]);
        assert!(offer(&mut q, &mut t, 10).is_ok());
        let gap = match rx.try_recv() {
            Ok(Item::Gap(g)) => g,
            other => panic!("expected the gap record first, got {other:?}"),
        };
        assert_eq!(
            (
                gap.expected_seq,
                gap.got_seq,
                gap.missing,
                gap.logger_dropped
            ),
            (4, 10, 6, 6)
        );
        assert_eq!(
            gap.t_ns, 1010,
            "logged at the time of the message after the gap"
        );
        assert!(matches!(rx.try_recv(), Ok(Item::State(s)) if s.seq == 10));
        assert_eq!((t.stats.gaps, t.stats.missing), (1, 6));
        // A writer that died is noticed.
        drop(rx);
        assert!(offer(&mut q, &mut t, 11).is_err());
    }
}
