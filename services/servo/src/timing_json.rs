//! The timing JSON the servo and the baseline loop write: one shape for both,
//! so servo/floor ratios come from the same fields.

use crate::ServoError;
use mbfc_rt::{RtReport, TimingSummary};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What only the servo's real-time thread knows at the end of a run.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RtOutcome {
    #[serde(skip)]
    pub rt: Option<RtReport>,
    /// Counted from the end of warm-up: calls to the system allocator from
    /// the real-time thread (must be zero)…
    pub allocations_after_start: u64,
    /// …and blocks it took from the preallocated real-time pool (constant
    /// time, no locks, no syscalls; iceoryx2 takes one per published sample).
    pub pool_allocations_after_start: u64,
    pub minor_faults_after_start: u64,
    pub major_faults_after_start: u64,
    pub commands_rejected: u64,
    pub commands_stale: u64,
    pub publish_errors: u64,
    pub receive_errors: u64,
    /// Commands skipped because a newer one was already queued.
    pub commands_skipped: u64,
    pub warmup_cycles: u64,
    /// CAN over UDP: datagrams from anyone but the configured peer, ignored.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub foreign_datagrams: Option<u64>,
    /// Wall time against the time the sensors described, over the run.
    #[serde(default)]
    pub sample_lag: SampleLag,
    pub final_mode: String,
    pub faults: Vec<String>,
}

/// How far the robot's time (the simulated plant's, or the drives' SYNC)
/// ran from the servo's wall clock, both counted from the first cycle:
/// `(now − first now) − (sampled − first sampled)`, ns. Positive: the
/// robot's time is behind. With the periods that really passed it stays
/// within one period; a plant that took one tick per cycle run fell behind
/// by a period at every skipped one.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct SampleLag {
    pub min_ns: i64,
    pub max_ns: i64,
    /// At the last cycle.
    pub last_ns: i64,
    #[serde(skip)]
    origin: Option<(u64, u64)>,
}

impl SampleLag {
    /// The sensors of the cycle at `now_ns` describe `sampled_ns`.
    pub fn record(&mut self, now_ns: u64, sampled_ns: u64) {
        let (now0, sampled0) = *self.origin.get_or_insert((now_ns, sampled_ns));
        let lag = now_ns.wrapping_sub(now0) as i64 - sampled_ns.wrapping_sub(sampled0) as i64;
        self.min_ns = self.min_ns.min(lag);
        self.max_ns = self.max_ns.max(lag);
        self.last_ns = lag;
    }
}

/// The timing JSON: written by the servo and the baseline loop, read back
/// typed by `mbfc run`, the fault matrix and the benchmarks.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TimingJson {
    #[serde(flatten)]
    pub timing: TimingSummary,
    pub rt: Option<RtReport>,
    #[serde(flatten)]
    pub servo: Option<RtOutcome>,
}

impl TimingJson {
    pub fn new(timing: TimingSummary, outcome: RtOutcome) -> Self {
        TimingJson {
            timing,
            rt: outcome.rt.clone(),
            servo: Some(outcome),
        }
    }

    pub fn baseline(timing: TimingSummary, rt: RtReport) -> Self {
        TimingJson {
            timing,
            rt: Some(rt),
            servo: None,
        }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Read a timing JSON file back.
    pub fn read(path: &Path) -> Result<TimingJson, ServoError> {
        let output = |source: crate::OutputError| ServoError::Output {
            verb: "read",
            path: path.to_path_buf(),
            source,
        };
        let text = std::fs::read_to_string(path).map_err(|e| output(e.into()))?;
        serde_json::from_str(&text).map_err(|e| output(e.into()))
    }

    pub fn write(&self, path: &Path) -> Result<(), ServoError> {
        std::fs::write(path, self.to_json() + "\n").map_err(|e| ServoError::Output {
            verb: "write",
            path: path.to_path_buf(),
            source: e.into(),
        })
    }
}
