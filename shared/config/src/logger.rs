//! The logger process (`mbfc logger`): how often it drains the shared-memory
//! buffers, how it writes the MCAP file.

use crate::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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
    /// Significant digits of the floats written; 0 writes them exactly. The
    /// default 9 is finer than any sensor (and than f32), and keeps the noise
    /// digits that zstd cannot compress out of the file.
    pub float_digits: u32,
    /// Write MCAP message indexes (16 B per message, uncompressed). Viewers
    /// seek faster with them; without them they fall back to the chunk
    /// index and read whole chunks.
    pub message_indexes: bool,
}

impl Default for LoggerConfig {
    fn default() -> Self {
        LoggerConfig {
            poll_ms: 2.0,
            flush_interval_ms: 500.0,
            queue_capacity: 16384,
            compression_level: 0,
            float_digits: 9,
            message_indexes: true,
        }
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

pub(crate) fn validate(c: &LoggerConfig) -> Result<(), ConfigError> {
    // Past 100 ms a poll is a sizeable part of the 1 s buffer, and a late
    // wake-up on a loaded machine would eat the rest.
    if !(c.poll_ms.is_finite() && c.poll_ms > 0.0 && c.poll_ms <= 100.0) {
        return Err(invalid(
            "logger.poll_ms",
            c.poll_ms,
            "must be more than 0 and at most 100 ms",
        ));
    }
    // A chunk must reach the disk at least every second (what a SIGKILL may lose).
    if !(c.flush_interval_ms.is_finite()
        && c.flush_interval_ms >= 10.0
        && c.flush_interval_ms <= 1000.0)
    {
        return Err(invalid(
            "logger.flush_interval_ms",
            c.flush_interval_ms,
            "must be between 10 and 1000 ms",
        ));
    }
    if !(1024..=4_000_000).contains(&c.queue_capacity) {
        return Err(invalid(
            "logger.queue_capacity",
            c.queue_capacity,
            "must be between 1024 and 4000000 messages",
        ));
    }
    if c.compression_level > 19 {
        return Err(invalid(
            "logger.compression_level",
            c.compression_level,
            "must be 0 (zstd's default) to 19",
        ));
    }
    if !(c.float_digits == 0 || (6..=17).contains(&c.float_digits)) {
        return Err(invalid(
            "logger.float_digits",
            c.float_digits,
            "must be 0 (exact) or 6 to 17 significant digits",
        ));
    }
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
        assert_eq!(c.logger.float_digits, 9);
        for (set, field) in [
            ("logger.poll_ms=0", "logger.poll_ms"),
            ("logger.poll_ms=500", "logger.poll_ms"),
            ("logger.flush_interval_ms=1500", "logger.flush_interval_ms"),
            ("logger.queue_capacity=10", "logger.queue_capacity"),
            ("logger.compression_level=30", "logger.compression_level"),
            ("logger.float_digits=3", "logger.float_digits"),
        ] {
            assert!(refused(set).contains(field), "{set}");
        }
        let exact = Loader::new()
            .overrides(["logger.float_digits=0"])
            .load()
            .expect("exact floats");
        assert_eq!(exact.logger.float_digits, 0);
    }
}
