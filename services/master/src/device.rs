//! The operator's hand from a haptic device's driver (`master.hand =
//! "device"`): its samples ([`HandState`] on [`mbfc_protocol::HAND_DEVICE`])
//! checked at the edge, the newest kept, and a hold when they stop.

use mbfc_control::Vector3;
use mbfc_protocol::{HandSource, HandState};
use std::fmt;
use std::time::Duration;

/// Where the device stands, as the master last used it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceStatus {
    /// No sample yet: the hand is held where the slave was when enabled.
    Waiting,
    /// Moving with the newest sample.
    Live,
    /// No sample for `master.device_lost_ms`: held at its last position.
    Lost,
}

/// Why a device sample was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// `source` is not [`HandSource::Device`] (e.g. the master's own answer
    /// published on the wrong service).
    NotADevice { source: u8 },
    /// `task_dim` is not 2 (the master's task is planar).
    TaskDim { task_dim: u8 },
    /// A NaN or infinite value in this field.
    NotFinite { field: &'static str, value: f64 },
    /// Sent longer ago than `master.device_lost_ms` (a sample from the
    /// history of a device that has left).
    Stale { age_ms: f64 },
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::NotADevice { source } => {
                write!(
                    f,
                    "source {source} is not a device ({})",
                    HandSource::Device as u8
                )
            }
            Refusal::TaskDim { task_dim } => write!(f, "task_dim {task_dim}, not 2"),
            Refusal::NotFinite { field, value } => write!(f, "{field} is {value}"),
            Refusal::Stale { age_ms } => write!(
                f,
                "t_ns is {age_ms:.0} ms old (CLOCK_MONOTONIC, older than master.device_lost_ms)"
            ),
        }
    }
}

/// The device's newest accepted sample and what the master does without one.
#[derive(Debug, Clone)]
pub struct DeviceInput {
    lost_ns: u64,
    /// Position, velocity and local receive time of the newest accepted sample.
    newest: Option<(Vector3<f64>, Vector3<f64>, u64)>,
    status: DeviceStatus,
    pub accepted: u64,
    pub refused: u64,
}

impl DeviceInput {
    pub fn new(lost: Duration) -> Self {
        DeviceInput {
            lost_ns: lost.as_nanos() as u64,
            newest: None,
            status: DeviceStatus::Waiting,
            accepted: 0,
            refused: 0,
        }
    }

    pub fn status(&self) -> DeviceStatus {
        self.status
    }

    /// A sample received at `now_ns` (the master's CLOCK_MONOTONIC; a device
    /// on this PC stamps `t_ns` with the same clock). Kept if valid: the
    /// newest offered wins.
    pub fn offer(&mut self, s: &HandState, now_ns: u64) -> Result<(), Refusal> {
        let checked = check(s, now_ns, self.lost_ns);
        match checked {
            Ok((x, v)) => {
                self.accepted += 1;
                self.newest = Some((x, v, now_ns));
                Ok(())
            }
            Err(r) => {
                self.refused += 1;
                Err(r)
            }
        }
    }

    /// The hand at `now_ns`: the newest sample while it is fresh; otherwise
    /// at rest, at its last position, or at `rest` before any sample.
    pub fn motion(&mut self, now_ns: u64, rest: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        match self.newest {
            Some((x, v, at)) if now_ns.saturating_sub(at) <= self.lost_ns => {
                self.status = DeviceStatus::Live;
                (x, v)
            }
            Some((x, _, _)) => {
                self.status = DeviceStatus::Lost;
                (x, Vector3::zeros())
            }
            None => {
                self.status = DeviceStatus::Waiting;
                (rest, Vector3::zeros())
            }
        }
    }
}

fn check(
    s: &HandState,
    now_ns: u64,
    lost_ns: u64,
) -> Result<(Vector3<f64>, Vector3<f64>), Refusal> {
    if s.source != HandSource::Device as u8 {
        return Err(Refusal::NotADevice { source: s.source });
    }
    if s.task_dim != 2 {
        return Err(Refusal::TaskDim {
            task_dim: s.task_dim,
        });
    }
    for (field, values) in [("x", &s.x), ("xd", &s.xd), ("force", &s.force)] {
        if let Some(&value) = values.iter().find(|v| !v.is_finite()) {
            return Err(Refusal::NotFinite { field, value });
        }
    }
    let age = now_ns.saturating_sub(s.t_ns);
    if age > lost_ns {
        return Err(Refusal::Stale {
            age_ms: age as f64 * 1e-6,
        });
    }
    Ok((Vector3::from(s.x), Vector3::from(s.xd)))
}
