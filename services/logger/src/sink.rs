//! The MCAP file: one protobuf channel per topic (schemas from
//! mbfc-logformat), the 3D and log channels in Foxglove's schemas, zstd
//! chunks closed on a timer so a killed logger leaves a readable file.

use crate::LoggerError;
use crate::LoggerSettings;
use crate::scene::{self, Geometry, LogLine};
use foxglove::Encode;
use mbfc_config::LoggerConfig;
use mbfc_logformat::{
    self as format, DATA_SERVICES, DATA_TOPICS, Encoder, GapEvent, N_DATA_CHANNELS,
};
use mbfc_protocol::{
    ForceCommand, HandState, LinkStatus, ModeCommand, OperatorCommand, Sequenced, ServoState,
    SupervisorStatus, TimingReport,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// One message on its way to the file (and the live view).
// By value: boxing the 1 kHz ServoState would allocate once a message.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Item {
    State(ServoState),
    Timing(TimingReport),
    Force(ForceCommand),
    Mode(ModeCommand),
    Status(SupervisorStatus),
    Operator(OperatorCommand),
    /// A bridge's view of the link to the other site (two sites only).
    Link(LinkStatus),
    /// A haptic device's driver → the master (`master.hand = "device"`).
    HandDevice(HandState),
    /// The master's answer, once a cycle: the hand it used and the force to display.
    MasterHand(HandState),
    Gap(GapEvent),
    /// A process's log line (not a topic: no sequence).
    Line(LogLine),
}

pub use format::N_DATA_CHANNELS as N_CHANNELS;
/// The data channels, in [`Item`] order.
pub const CHANNELS: [&str; N_DATA_CHANNELS] = DATA_TOPICS;

impl Item {
    /// The data channel, in [`CHANNELS`] order (None: a log line).
    pub fn channel(&self) -> Option<usize> {
        Some(match self {
            Item::State(_) => 0,
            Item::Timing(_) => 1,
            Item::Force(_) => 2,
            Item::Mode(_) => 3,
            Item::Status(_) => 4,
            Item::Operator(_) => 5,
            Item::Link(_) => 6,
            Item::HandDevice(_) => 7,
            Item::MasterHand(_) => 8,
            Item::Gap(_) => 9,
            Item::Line(_) => return None,
        })
    }

    /// CLOCK_MONOTONIC publish time (0 for a log line).
    pub fn t_ns(&self) -> u64 {
        match self {
            Item::State(m) => m.t_ns(),
            Item::Timing(m) => m.t_ns(),
            Item::Force(m) => m.t_ns(),
            Item::Mode(m) => m.t_ns(),
            Item::Status(m) => m.t_ns(),
            Item::Operator(m) => m.t_ns(),
            Item::Link(m) => m.t_ns(),
            Item::HandDevice(m) | Item::MasterHand(m) => m.t_ns(),
            Item::Gap(m) => m.t_ns(),
            Item::Line(_) => 0,
        }
    }

    pub fn seq(&self) -> u64 {
        match self {
            Item::State(m) => m.seq(),
            Item::Timing(m) => m.seq(),
            Item::Force(m) => m.seq(),
            Item::Mode(m) => m.seq(),
            Item::Status(m) => m.seq(),
            Item::Operator(m) => m.seq(),
            Item::Link(m) => m.seq(),
            Item::HandDevice(m) | Item::MasterHand(m) => m.seq(),
            Item::Gap(m) => m.seq(),
            Item::Line(_) => 0,
        }
    }

    /// The message's protobuf bytes (a data channel's).
    pub fn encode<'e>(&self, enc: &'e mut Encoder) -> Option<&'e [u8]> {
        use mbfc_logformat::encode;
        let r = match self {
            Item::State(m) => encode(enc, m),
            Item::Timing(m) => encode(enc, m),
            Item::Force(m) => encode(enc, m),
            Item::Mode(m) => encode(enc, m),
            Item::Status(m) => encode(enc, m),
            Item::Operator(m) => encode(enc, m),
            Item::Link(m) => encode(enc, m),
            Item::HandDevice(m) | Item::MasterHand(m) => encode(enc, m),
            Item::Gap(m) => encode(enc, m),
            Item::Line(_) => return None,
        };
        // The protocol's types all encode: a failure is a bug caught by the tests.
        r.ok()
    }
}

/// Log time (Unix epoch ns) of a CLOCK_MONOTONIC time.
pub fn epoch(t_ns: u64, offset_ns: i128) -> u64 {
    (t_ns as i128 + offset_ns).clamp(0, u64::MAX as i128) as u64
}

/// What was written, from the MCAP writer's own summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SinkStats {
    /// Messages per data channel, in [`CHANNELS`] order.
    pub messages: [u64; N_CHANNELS],
    /// Messages of the 3D and log channels.
    pub view_messages: u64,
    pub bytes: u64,
    pub chunks: u64,
}

/// The 3D and log channels (Foxglove's well-known schemas).
struct Views {
    tf: u16,
    arm: u16,
    forces: u16,
    log: u16,
    geometry: Geometry,
    period_ns: u64,
    next_scene_ns: u64,
    next_arm_ns: u64,
    buf: Vec<u8>,
}

pub struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channel_ids: [u16; N_CHANNELS],
    views: Views,
    enc: Encoder,
    offset_ns: i128,
    /// Messages written since the last chunk was closed.
    unflushed: u64,
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> LoggerError + '_ {
    move |e| LoggerError::Write {
        path: path.to_path_buf(),
        source: e.into(),
    }
}

fn add_view_channel<T: Encode>(
    writer: &mut mcap::Writer<BufWriter<File>>,
    topic: &str,
    err: &dyn Fn(mcap::McapError) -> LoggerError,
) -> Result<u16, LoggerError> {
    let schema = T::get_schema().expect("Foxglove's schemas are known");
    let id = writer
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .map_err(err)?;
    writer
        .add_channel(id, topic, &T::get_message_encoding(), &BTreeMap::new())
        .map_err(err)
}

impl McapSink {
    /// Create (or overwrite) `path` with every schema and channel registered;
    /// `metadata` goes into an `mbfc` metadata record. `offset_ns` turns
    /// CLOCK_MONOTONIC into Unix time.
    pub fn create(
        path: &Path,
        config: &LoggerSettings,
        metadata: &BTreeMap<String, String>,
        offset_ns: i128,
    ) -> Result<McapSink, LoggerError> {
        let lc: &LoggerConfig = &config.logger;
        let file = File::create(path).map_err(|e| LoggerError::Write {
            path: path.to_path_buf(),
            source: e.into(),
        })?;
        let err = mcap_err(path);
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(lc.compression_level)
            // One thread: zstd's workers would be more threads competing
            // with the servo's housekeeping for the same core.
            .compression_threads(0)
            .emit_message_indexes(lc.message_indexes)
            // Chunks are closed on the flush timer; this only bounds memory
            // if messages arrive faster than expected.
            .chunk_size(Some(8 << 20))
            // Build each chunk in memory and write it whole, so the file on
            // disk only ever ends after a complete record (a seeking writer
            // leaves a half chunk with a placeholder header behind a SIGKILL).
            .disable_seeking(true)
            .create(BufWriter::with_capacity(256 << 10, file))
            .map_err(&err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "mbfc".to_string(),
                metadata: metadata.clone(),
            })
            .map_err(&err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: crate::CONFIG_METADATA.to_string(),
                metadata: BTreeMap::from([(
                    crate::CONFIG_METADATA_KEY.to_string(),
                    config.config_toml.clone(),
                )]),
            })
            .map_err(&err)?;
        let mut channel_ids = [0u16; N_CHANNELS];
        for (i, schema) in format::data_schemas(lc.floats).iter().enumerate() {
            // Never schema id 0: PlotJuggler refuses channels without a schema.
            let schema_id = writer
                .add_schema(&schema.name, format::schema::SCHEMA_ENCODING, &schema.data)
                .map_err(&err)?;
            let mut meta = BTreeMap::new();
            if let Some(service) = DATA_SERVICES[i] {
                meta.insert("iceoryx2_service".to_string(), service.to_string());
            }
            channel_ids[i] = writer
                .add_channel(
                    schema_id,
                    CHANNELS[i],
                    format::schema::MESSAGE_ENCODING,
                    &meta,
                )
                .map_err(&err)?;
        }
        use foxglove::messages::{FrameTransforms, Log, SceneUpdate};
        let views = Views {
            tf: add_view_channel::<FrameTransforms>(&mut writer, format::TF_TOPIC, &err)?,
            arm: add_view_channel::<SceneUpdate>(&mut writer, format::SCENE_ARM_TOPIC, &err)?,
            forces: add_view_channel::<SceneUpdate>(&mut writer, format::SCENE_FORCES_TOPIC, &err)?,
            log: add_view_channel::<Log>(&mut writer, format::LOG_TOPIC, &err)?,
            geometry: config.geometry.clone(),
            period_ns: (1e9 / lc.scene_hz) as u64,
            next_scene_ns: 0,
            next_arm_ns: 0,
            buf: Vec::with_capacity(1024),
        };
        let mut sink = McapSink {
            path: path.to_path_buf(),
            writer,
            channel_ids,
            views,
            enc: Encoder::new(lc.floats),
            offset_ns,
            unflushed: 0,
        };
        // Schemas and channels on disk before the first message.
        sink.writer.flush().map_err(mcap_err(path))?;
        Ok(sink)
    }

    fn write_raw(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), LoggerError> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: log_time,
        };
        let path = &self.path;
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_err(path))?;
        self.unflushed += 1;
        Ok(())
    }

    fn write_view<T: Encode>(
        &mut self,
        channel_id: u16,
        log_time: u64,
        msg: &T,
    ) -> Result<(), LoggerError> {
        let mut buf = std::mem::take(&mut self.views.buf);
        buf.clear();
        // Encoding into a Vec cannot run out of room.
        let _ = msg.encode(&mut buf);
        let r = self.write_raw(channel_id, 0, log_time, &buf);
        self.views.buf = buf;
        r
    }

    pub fn write(&mut self, item: &Item) -> Result<(), LoggerError> {
        let Some(channel) = item.channel() else {
            if let Item::Line(line) = item {
                let log = line.to_log();
                return self.write_view(self.views.log, line.epoch_ns, &log);
            }
            return Ok(());
        };
        let log_time = epoch(item.t_ns(), self.offset_ns);
        let id = self.channel_ids[channel];
        let data = item.encode(&mut self.enc).unwrap_or_default();
        // MCAP's sequence is 32 bits; the full seq is in the message.
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: item.seq() as u32,
            log_time,
            publish_time: log_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_err(&self.path))?;
        self.unflushed += 1;
        if let Item::State(s) = item {
            self.scene(s, log_time)?;
        }
        Ok(())
    }

    /// The 3D channels at `logger.scene_hz`, the arm's geometry every second.
    fn scene(&mut self, s: &ServoState, log_time: u64) -> Result<(), LoggerError> {
        let v = &mut self.views;
        let t = s.t_ns;
        if t >= v.next_arm_ns {
            v.next_arm_ns = t + 1_000_000_000;
            let arm = scene::arm(&v.geometry, scene::stamp(log_time));
            let id = v.arm;
            self.write_view(id, log_time, &arm)?;
        }
        let v = &mut self.views;
        if t >= v.next_scene_ns {
            // On the grid, so the rate holds whatever the phase.
            v.next_scene_ns = (t / v.period_ns + 1) * v.period_ns;
            let stamp = scene::stamp(log_time);
            let tf = scene::transforms(&v.geometry, s, stamp);
            let forces = scene::forces(&v.geometry, s, stamp);
            let (tf_id, forces_id) = (v.tf, v.forces);
            self.write_view(tf_id, log_time, &tf)?;
            self.write_view(forces_id, log_time, &forces)?;
        }
        Ok(())
    }

    /// Close the open chunk (if it has messages) and hand it to the kernel:
    /// from here a SIGKILL cannot take it.
    pub fn flush(&mut self) -> Result<(), LoggerError> {
        if self.unflushed > 0 {
            self.writer.flush().map_err(mcap_err(&self.path))?;
            self.unflushed = 0;
        }
        Ok(())
    }

    /// Write the summary and the index, and close the file.
    pub fn finish(mut self) -> Result<SinkStats, LoggerError> {
        let summary = self.writer.finish().map_err(mcap_err(&self.path))?;
        let mut stats = SinkStats::default();
        if let Some(s) = &summary.stats {
            for (i, id) in self.channel_ids.iter().enumerate() {
                stats.messages[i] = s.channel_message_counts.get(id).copied().unwrap_or(0);
            }
            let v = &self.views;
            stats.view_messages = [v.tf, v.arm, v.forces, v.log]
                .iter()
                .map(|id| s.channel_message_counts.get(id).copied().unwrap_or(0))
                .sum();
            stats.chunks = s.chunk_count as u64;
        }
        drop(self.writer);
        stats.bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        Ok(stats)
    }
}
