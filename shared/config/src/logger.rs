//! The logger process (`mbfc logger`): how often it drains the shared-memory
//! buffers, how it writes the MCAP file.

use crate::ConfigError;
use crate::check::*;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[logger]`: the logger process (`mbfc logger`).
pub struct LoggerConfig {
    /// Drain every subscriber this often, ms. The services buffer 1 s of
    /// ServoState, so anything well under that loses nothing; a short period
    /// keeps the bursts small.
    pub poll_ms: f64,
    /// Close the open MCAP chunk and hand it to the kernel at least this
    /// often, ms: a SIGKILLed logger loses at most this much (plus what is
    /// still queued), and the file stays readable up to there.
    pub flush_interval_ms: f64,
    /// Messages queued between the draining thread and the writing thread
    /// (16 s of ServoState by default). When full, messages are dropped,
    /// counted and recorded as gaps rather than stalling the draining.
    pub queue_capacity: usize,
    /// zstd level of the chunks; 0 is zstd's default (3).
    pub compression_level: u32,
    /// How floats are stored: `f32` (protobuf `float`, 7 significant
    /// digits, finer than any sensor of the robot) or `f64` (`double`,
    /// exact). The servo computes in f64 either way; f32 halves the bytes
    /// zstd cannot compress while the robot moves. The robot's readings
    /// are f32 as read (`mbfc_io::Readings`), so either width keeps them
    /// to the bit, and the master's command stays `double`: `mbfc replay`
    /// steps a core over both.
    pub floats: FloatWidth,
    /// The 3D channels (`/tf`, `/scene/forces`) are recorded at this rate,
    /// Hz (the 1 kHz data itself is always recorded whole).
    pub scene_hz: f64,
    /// Write MCAP message indexes (16 B per message, uncompressed). Viewers
    /// seek faster with them; without them they fall back to the chunk
    /// index and read whole chunks.
    pub message_indexes: bool,
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::invalid(field, value, reason)
}

pub(crate) fn validate(c: &LoggerConfig) -> Result<(), ConfigError> {
    // Past 100 ms a poll is a sizeable part of the 1 s buffer, and a late
    // wake-up on a loaded machine would eat the rest.
    range("logger.poll_ms", c.poll_ms, 0.1, 100.0, "ms")?;
    // A chunk must reach the disk at least every second (what a SIGKILL may lose).
    range(
        "logger.flush_interval_ms",
        c.flush_interval_ms,
        10.0,
        1000.0,
        "ms",
    )?;
    // The channel allocates every slot at start, a message (about 500 B)
    // each: 262144 slots are about 130 MB, over 4 min of ServoState.
    int(
        "logger.queue_capacity",
        c.queue_capacity,
        1024,
        262_144,
        "messages",
    )?;
    int(
        "logger.compression_level",
        c.compression_level,
        0,
        19,
        "(0 is zstd's default)",
    )?;
    range("logger.scene_hz", c.scene_hz, 1.0, 1000.0, "Hz")?;
    Ok(())
}

/// How floats are written to the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FloatWidth {
    /// 32-bit floats (half the size; about 7 significant digits).
    F32,
    /// 64-bit floats (exact).
    F64,
}

/// The live view (`mbfc logger --live`, `mbfc run --live`): a Foxglove
/// WebSocket server in the logger process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveConfig {
    /// host:port to listen on. Anything but a loopback address needs
    /// `allow_remote = true`: whoever reaches the port sees the robot's data.
    pub address: String,
    /// Accept a non-loopback `address` (no authentication: whoever reaches the port sees the data).
    pub allow_remote: bool,
    /// Each client receives the 1 kHz topics and the 3D channels at most
    /// this often, Hz (the file keeps everything).
    pub rate_hz: f64,
    /// Messages queued per client before the oldest are dropped (a slow
    /// client loses its own messages, nothing else).
    pub client_queue: usize,
}

impl LiveConfig {
    /// The address, parsed (validated at load).
    pub fn socket_addr(&self) -> std::net::SocketAddr {
        self.address
            .parse()
            .unwrap_or_else(|_| std::net::SocketAddr::from(([127, 0, 0, 1], 8765)))
    }
}

pub(crate) fn validate_live(c: &LiveConfig) -> Result<(), ConfigError> {
    let addr: std::net::SocketAddr = c.address.parse().map_err(|_| {
        invalid(
            "live.address",
            &c.address,
            "must be host:port with a numeric host, e.g. 127.0.0.1:8765",
        )
    })?;
    if !addr.ip().is_loopback() && !c.allow_remote {
        return Err(invalid(
            "live.address",
            &c.address,
            "is not a loopback address: set live.allow_remote = true to serve the robot's data to the network",
        ));
    }
    range("live.rate_hz", c.rate_hz, 1.0, 1000.0, "Hz")?;
    int("live.client_queue", c.client_queue, 16, 65_536, "messages")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::{ConfigError, Loader};

    fn refused(set: &str) -> String {
        match Loader::new().overrides([set]).load() {
            Err(e @ ConfigError::Invalid { .. }) => e.to_string(),
            other => panic!("{set}: {other:?}"),
        }
    }

    #[test]
    fn defaults_load_and_bad_values_are_refused_by_name() {
        let c = Loader::new().load().expect("defaults");
        assert_eq!(c.logger.floats, crate::FloatWidth::F32);
        assert_eq!(c.live.address, "127.0.0.1:8765");
        for (set, field) in [
            ("logger.poll_ms=0", "logger.poll_ms"),
            ("logger.poll_ms=500", "logger.poll_ms"),
            ("logger.flush_interval_ms=1500", "logger.flush_interval_ms"),
            ("logger.queue_capacity=10", "logger.queue_capacity"),
            ("logger.compression_level=30", "logger.compression_level"),
            ("logger.scene_hz=0", "logger.scene_hz"),
            ("live.address=\"0.0.0.0:8765\"", "live.allow_remote"),
            ("live.address=\"localhost\"", "live.address"),
            ("live.rate_hz=0", "live.rate_hz"),
        ] {
            assert!(refused(set).contains(field), "{set}");
        }
        let exact = Loader::new()
            .overrides(["logger.floats=\"f64\""])
            .load()
            .expect("exact floats");
        assert_eq!(exact.logger.floats, crate::FloatWidth::F64);
        let remote = Loader::new()
            .overrides(["live.address=\"0.0.0.0:9000\"", "live.allow_remote=true"])
            .load()
            .expect("a remote live view, allowed");
        assert_eq!(remote.live.socket_addr().port(), 9000);
    }
}
