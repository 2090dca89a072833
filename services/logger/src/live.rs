//! The live view: a Foxglove WebSocket server (the Foxglove SDK) in the
//! logger process, on threads of its own. The drain thread hands it copies
//! through a bounded queue that never blocks (a full queue drops, counted),
//! the 1 kHz topics already thinned to `live.rate_hz`; each client has its
//! own bounded queue in the SDK that drops its oldest messages. So a stalled
//! client, or a stalled live thread, costs the file and the publishers
//! nothing: the worst it can do is miss messages of its own.

use crate::LoggerSettings;
use crate::scene::{self, Geometry};
use crate::sink::{CHANNELS, Item, N_CHANNELS, epoch};
use foxglove::messages::{FrameTransforms, Log, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, WebSocketServer};
use mbfc_logformat::{self as format, Encoder};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::Duration;

/// Items queued for the live thread; past this, new ones are dropped.
const QUEUE: usize = 4096;

/// The periodic streams thinned to the rate limit: /servo/state,
/// /master/force_command, /master/hand_device and /master/hand (1 kHz),
/// /supervisor/status (up to 1 kHz). Events (mode and operator commands,
/// gaps), the 1 Hz timing and the 10 Hz link status always go through.
const RATE_LIMITED: [usize; 5] = [0, 2, 4, 7, 8];

/// The drain thread's side: decides what goes live and hands it over.
pub struct LiveFeed {
    tx: SyncSender<Item>,
    period_ns: u64,
    /// The rate-limit bucket (t_ns / period) last sent, per data channel.
    last_bucket: [Option<u64>; N_CHANNELS],
    pub dropped: Arc<AtomicU64>,
}

impl LiveFeed {
    /// Offer a copy of a message; never blocks.
    pub fn offer(&mut self, item: &Item) {
        if let Some(ch) = item.channel()
            && RATE_LIMITED.contains(&ch)
        {
            let bucket = item.t_ns() / self.period_ns;
            if self.last_bucket[ch] == Some(bucket) {
                return;
            }
            self.last_bucket[ch] = Some(bucket);
        }
        match self.tx.try_send(item.clone()) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The running server.
pub struct Live {
    pub url: String,
    thread: std::thread::JoinHandle<()>,
}

impl Live {
    /// Wait for the live thread after the feed was dropped.
    pub fn join(self) {
        let _ = self.thread.join();
    }
}

/// Start the server per `config.live`; the feed goes to the drain thread.
/// Why the live view did not start (the log goes on without it).
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("cannot start the live view's runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error("cannot serve the live view on {addr}: {source}")]
    Serve {
        addr: std::net::SocketAddr,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("live view: {topic}: {source}")]
    Channel {
        topic: &'static str,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("cannot start the live view's thread: {0}")]
    Thread(#[source] std::io::Error),
}

pub fn start(config: &LoggerSettings, offset_ns: i128) -> Result<(LiveFeed, Live), LiveError> {
    let live = &config.live;
    let addr = live.socket_addr();
    // One worker: the live view shares the housekeeping CPU with the logger.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("mbfc-live-io")
        .enable_all()
        .build()
        .map_err(LiveError::Runtime)?;
    let ctx = Context::new();
    let server = WebSocketServer::new()
        .name("mbfc")
        .bind(addr.ip().to_string(), addr.port())
        .message_backlog_size(live.client_queue)
        .context(&ctx)
        .tokio_runtime(runtime.handle())
        .start_blocking()
        .map_err(|source| LiveError::Serve { addr, source })?;
    let url = format!("ws://{}:{}", addr.ip(), server.port());
    let mut views = Views::new(&ctx, config)?;
    let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
    let thread = std::thread::Builder::new()
        .name("mbfc-live".to_string())
        .spawn(move || {
            views.run(rx, offset_ns);
            // Closes the clients' connections; the runtime goes with it.
            let _ = server.stop();
            runtime.shutdown_background();
        })
        .map_err(LiveError::Thread)?;
    let feed = LiveFeed {
        tx,
        period_ns: (1e9 / live.rate_hz) as u64,
        last_bucket: [None; N_CHANNELS],
        dropped: Arc::new(AtomicU64::new(0)),
    };
    Ok((feed, Live { url, thread }))
}

/// The live channels: the data topics with the file's schemas, and the views.
struct Views {
    /// The SDK holds its context weakly: it lives as long as the views.
    _ctx: Arc<Context>,
    data: Vec<Arc<RawChannel>>,
    tf: Channel<FrameTransforms>,
    arm: Channel<SceneUpdate>,
    forces: Channel<SceneUpdate>,
    log: Channel<Log>,
    geometry: Geometry,
    enc: Encoder,
    next_arm_ns: u64,
}

impl Views {
    fn new(ctx: &Arc<Context>, config: &LoggerSettings) -> Result<Views, LiveError> {
        let floats = config.logger.floats;
        let mut data = Vec::new();
        for (&topic, schema) in CHANNELS.iter().zip(format::data_schemas(floats)) {
            let ch = ChannelBuilder::new(topic)
                .context(ctx)
                .message_encoding(format::schema::MESSAGE_ENCODING)
                .schema(foxglove::Schema::new(
                    schema.name.clone(),
                    format::schema::SCHEMA_ENCODING,
                    schema.data.clone(),
                ))
                .build_raw()
                .map_err(|source| LiveError::Channel { topic, source })?;
            data.push(ch);
        }
        Ok(Views {
            _ctx: ctx.clone(),
            data,
            tf: ChannelBuilder::new(format::TF_TOPIC).context(ctx).build(),
            arm: ChannelBuilder::new(format::SCENE_ARM_TOPIC)
                .context(ctx)
                .build(),
            forces: ChannelBuilder::new(format::SCENE_FORCES_TOPIC)
                .context(ctx)
                .build(),
            log: ChannelBuilder::new(format::LOG_TOPIC).context(ctx).build(),
            geometry: config.geometry.clone(),
            enc: Encoder::new(floats),
            next_arm_ns: 0,
        })
    }

    fn run(&mut self, rx: Receiver<Item>, offset_ns: i128) {
        loop {
            let item = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(item) => item,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return,
            };
            self.publish(&item, offset_ns);
        }
    }

    fn publish(&mut self, item: &Item, offset_ns: i128) {
        let Some(ch) = item.channel() else {
            if let Item::Line(line) = item {
                self.log.log_with_meta(
                    &line.to_log(),
                    PartialMetadata::with_log_time(line.epoch_ns),
                );
            }
            return;
        };
        let log_time = epoch(item.t_ns(), offset_ns);
        let meta = PartialMetadata::with_log_time(log_time);
        let channel = &self.data[ch];
        // Nothing to encode for a topic nobody watches.
        if channel.has_sinks()
            && let Some(bytes) = item.encode(&mut self.enc)
        {
            channel.log_with_meta(bytes, meta);
        }
        if let Item::State(s) = item {
            let stamp = scene::stamp(log_time);
            if self.tf.has_sinks() {
                self.tf
                    .log_with_meta(&scene::transforms(&self.geometry, s, stamp), meta);
            }
            if self.forces.has_sinks() {
                self.forces
                    .log_with_meta(&scene::forces(&self.geometry, s, stamp), meta);
            }
            // Again every second, for clients that connect later.
            if s.t_ns >= self.next_arm_ns {
                self.next_arm_ns = s.t_ns + 1_000_000_000;
                self.arm
                    .log_with_meta(&scene::arm(&self.geometry, stamp), meta);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thinned_channels_are_the_periodic_topics() {
        use mbfc_protocol as p;
        let thinned: Vec<&str> = RATE_LIMITED.iter().map(|&i| CHANNELS[i]).collect();
        assert_eq!(
            thinned,
            [
                p::SERVO_STATE.log_topic,
                p::FORCE_COMMAND.log_topic,
                p::SUPERVISOR_STATUS.log_topic,
                p::HAND_DEVICE.log_topic,
                p::MASTER_HAND.log_topic,
            ]
        );
    }
}
