//! The MCAP file: one channel per topic, JSON messages under JSON Schemas,
//! zstd chunks closed on a timer so a killed logger leaves a readable file.

use crate::fields::{JsonWriter, LogRecord, json_schema};
use crate::records::GapEvent;
use crate::{GAPS_TOPIC, LoggerError};
use mbfc_config::LoggerConfig;
use mbfc_protocol::Sequenced;
use mbfc_protocol::{
    self as proto, ForceCommand, ModeCommand, OperatorCommand, ServoState, SupervisorStatus,
    TimingReport,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// One message on its way to the file.
#[derive(Debug, Clone, Copy)]
pub enum Item {
    State(ServoState),
    Timing(TimingReport),
    Force(ForceCommand),
    Mode(ModeCommand),
    Status(SupervisorStatus),
    Operator(OperatorCommand),
    Gap(GapEvent),
}

/// How many channels a log has.
pub const N_CHANNELS: usize = 7;

/// The channels, in [`Item`] order: the topics (the five of
/// [`proto::ALL_TOPICS`], then the operator's requests to the supervisor),
/// then the logger's own gap records.
pub const CHANNELS: [&str; N_CHANNELS] = [
    proto::SERVO_STATE.log_topic,
    proto::SERVO_TIMING.log_topic,
    proto::FORCE_COMMAND.log_topic,
    proto::MODE_COMMAND.log_topic,
    proto::SUPERVISOR_STATUS.log_topic,
    proto::OPERATOR_COMMAND.log_topic,
    GAPS_TOPIC,
];

/// The logger's own gap records carry a seq and a time like every message.
impl Sequenced for GapEvent {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Item {
    pub fn channel(&self) -> usize {
        match self {
            Item::State(_) => 0,
            Item::Timing(_) => 1,
            Item::Force(_) => 2,
            Item::Mode(_) => 3,
            Item::Status(_) => 4,
            Item::Operator(_) => 5,
            Item::Gap(_) => 6,
        }
    }

    pub fn t_ns(&self) -> u64 {
        match self {
            Item::State(m) => m.t_ns(),
            Item::Timing(m) => m.t_ns(),
            Item::Force(m) => m.t_ns(),
            Item::Mode(m) => m.t_ns(),
            Item::Status(m) => m.t_ns(),
            Item::Operator(m) => m.t_ns(),
            Item::Gap(m) => m.t_ns(),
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
            Item::Gap(m) => m.seq(),
        }
    }
}

/// What was written, from the MCAP writer's own summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SinkStats {
    /// Messages per channel, in [`CHANNELS`] order.
    pub messages: [u64; N_CHANNELS],
    pub bytes: u64,
    pub chunks: u64,
}

pub struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channel_ids: [u16; N_CHANNELS],
    json: JsonWriter,
    /// Messages written since the last chunk was closed.
    unflushed: u64,
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> LoggerError + '_ {
    move |e| LoggerError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl McapSink {
    /// Create (or overwrite) `path` with every schema and channel registered;
    /// `metadata` goes into an `mbfc` metadata record.
    pub fn create(
        path: &Path,
        config: &LoggerConfig,
        metadata: &BTreeMap<String, String>,
    ) -> Result<McapSink, LoggerError> {
        let file = File::create(path).map_err(|e| LoggerError::Write {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let err = mcap_err(path);
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(config.compression_level)
            // One thread: zstd's workers would be more threads competing
            // with the servo's housekeeping for the same core.
            .compression_threads(0)
            .emit_message_indexes(config.message_indexes)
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
        let schemas = [
            (ServoState::SCHEMA_NAME, json_schema::<ServoState>()),
            (TimingReport::SCHEMA_NAME, json_schema::<TimingReport>()),
            (ForceCommand::SCHEMA_NAME, json_schema::<ForceCommand>()),
            (ModeCommand::SCHEMA_NAME, json_schema::<ModeCommand>()),
            (
                SupervisorStatus::SCHEMA_NAME,
                json_schema::<SupervisorStatus>(),
            ),
            (
                OperatorCommand::SCHEMA_NAME,
                json_schema::<OperatorCommand>(),
            ),
            (GapEvent::SCHEMA_NAME, json_schema::<GapEvent>()),
        ];
        let services = [
            proto::SERVO_STATE.service,
            proto::SERVO_TIMING.service,
            proto::FORCE_COMMAND.service,
            proto::MODE_COMMAND.service,
            proto::SUPERVISOR_STATUS.service,
            proto::OPERATOR_COMMAND.service,
        ];
        let mut channel_ids = [0u16; N_CHANNELS];
        for (i, (name, schema)) in schemas.iter().enumerate() {
            // Never schema id 0: PlotJuggler refuses channels without a schema.
            let schema_id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(&err)?;
            let mut meta = BTreeMap::new();
            meta.insert("schema".to_string(), name.to_string());
            if let Some(service) = services.get(i) {
                meta.insert("iceoryx2_service".to_string(), service.to_string());
            }
            channel_ids[i] = writer
                .add_channel(schema_id, CHANNELS[i], "json", &meta)
                .map_err(&err)?;
        }
        let mut sink = McapSink {
            path: path.to_path_buf(),
            writer,
            channel_ids,
            json: JsonWriter::with_float_digits(config.float_digits),
            unflushed: 0,
        };
        // Schemas and channels on disk before the first message.
        sink.writer.flush().map_err(mcap_err(path))?;
        Ok(sink)
    }

    pub fn write(&mut self, item: &Item) -> Result<(), LoggerError> {
        let channel = item.channel();
        let data = match item {
            Item::State(m) => self.json.encode(m),
            Item::Timing(m) => self.json.encode(m),
            Item::Force(m) => self.json.encode(m),
            Item::Mode(m) => self.json.encode(m),
            Item::Status(m) => self.json.encode(m),
            Item::Operator(m) => self.json.encode(m),
            Item::Gap(m) => self.json.encode(m),
        };
        let t = item.t_ns();
        let header = mcap::records::MessageHeader {
            channel_id: self.channel_ids[channel],
            // MCAP's sequence is 32 bits; the full seq is in the message.
            sequence: item.seq() as u32,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_err(&self.path))?;
        self.unflushed += 1;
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
            stats.chunks = s.chunk_count as u64;
        }
        drop(self.writer);
        stats.bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        Ok(stats)
    }
}
