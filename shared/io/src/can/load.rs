//! `mbfc can-load`: the bus load the configured axes and the force sensor
//! need, per frame type, with worst-case bit stuffing
//! ([`mbfc_can::busload`]).

use mbfc_can::busload::{BusLoadConfig, bus_load, frame_bits_worst};
use mbfc_can::pdo::FeedbackLayout;
use mbfc_config::{CanFeedback, Config};
use serde::Serialize;

/// Load above which the cyclic exchange leaves too little room for SDOs,
/// EMCYs and jitter (mbfc_can::busload suggests 0.6–0.7).
pub const DESIGN_LIMIT: f64 = 0.7;

/// One frame type's share.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameLoad {
    pub frame: &'static str,
    /// Payload bytes.
    pub bytes: u8,
    /// Frames per cycle (heartbeats averaged over the cycle).
    pub per_cycle: f64,
    /// Worst-case bits of one frame, interframe space included.
    pub bits_each: u32,
    pub bits_per_cycle: f64,
}

/// The bus load of a configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CanLoadReport {
    pub bitrate: u32,
    pub cycle_hz: f64,
    pub axes: usize,
    pub feedback: &'static str,
    pub frames: Vec<FrameLoad>,
    pub bits_per_cycle: f64,
    pub bits_available: f64,
    /// `bits_per_cycle / bits_available` (1.0 = saturated).
    pub load: f64,
    /// At most 100 %.
    pub fits: bool,
    /// At most [`DESIGN_LIMIT`].
    pub within_design_limit: bool,
}

pub fn layout(f: CanFeedback) -> FeedbackLayout {
    match f {
        CanFeedback::Torque => FeedbackLayout::Torque,
        CanFeedback::Velocity => FeedbackLayout::Velocity,
    }
}

/// The load of the configured axes plus the force sensor node.
pub fn can_load(c: &Config) -> CanLoadReport {
    let k = &c.can;
    let axes = k.joint_nodes.len();
    let cycle_hz = 1.0 / c.control.period_s;
    let feedback = layout(k.feedback);
    let hb_per_cycle = |nodes: usize| {
        if k.heartbeat_producer_ms == 0 {
            0.0
        } else {
            nodes as f64 * 1000.0 / f64::from(k.heartbeat_producer_ms) / cycle_hz
        }
    };
    let row = |frame, bytes: u8, per_cycle: f64| {
        let bits_each = frame_bits_worst(bytes, false);
        FrameLoad {
            frame,
            bytes,
            per_cycle,
            bits_each,
            bits_per_cycle: per_cycle * f64::from(bits_each),
        }
    };
    let n = axes as f64;
    let mut frames = vec![
        row("SYNC", 0, 1.0),
        row("RPDO1 controlword + target torque", 4, n),
    ];
    match feedback {
        FeedbackLayout::Torque => {
            frames.push(row("TPDO1 statusword + position + torque", 8, n));
        }
        FeedbackLayout::Velocity => {
            frames.push(row("TPDO1 statusword + position", 6, n));
            frames.push(row("TPDO2 velocity", 4, n));
        }
    }
    frames.push(row("TPDO1 force sensor Fx + Fy", 8, 1.0));
    frames.push(row(
        "heartbeats (drives + sensor)",
        1,
        hb_per_cycle(axes + 1),
    ));
    let bits_per_cycle: f64 = frames.iter().map(|f| f.bits_per_cycle).sum();
    // Cross-check against the crate's own arithmetic for the drives.
    let drives = bus_load(&BusLoadConfig {
        bitrate: k.bitrate,
        cycle_hz,
        axes,
        feedback,
        sync_counter: false,
        heartbeat_ms: k.heartbeat_producer_ms,
        extra_heartbeat_nodes: 1,
    });
    let sensor_tpdo = f64::from(frame_bits_worst(8, false));
    debug_assert!((drives.bits_per_cycle + sensor_tpdo - bits_per_cycle).abs() < 1e-6);
    let bits_available = f64::from(k.bitrate) / cycle_hz;
    let load = bits_per_cycle / bits_available;
    CanLoadReport {
        bitrate: k.bitrate,
        cycle_hz,
        axes,
        feedback: match feedback {
            FeedbackLayout::Torque => "torque",
            FeedbackLayout::Velocity => "velocity",
        },
        frames,
        bits_per_cycle,
        bits_available,
        load,
        fits: load <= 1.0,
        within_design_limit: load <= DESIGN_LIMIT,
    }
}

impl std::fmt::Display for CanLoadReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "CAN bus load: {} axes ({} feedback) + force sensor at {} kbit/s, {:.0} Hz \
             (worst-case bit stuffing)",
            self.axes,
            self.feedback,
            self.bitrate / 1000,
            self.cycle_hz
        )?;
        writeln!(
            f,
            "  {:<40} {:>5} {:>9} {:>9} {:>11} {:>7}",
            "frame", "bytes", "per cycle", "bits each", "bits/cycle", "load"
        )?;
        for r in &self.frames {
            writeln!(
                f,
                "  {:<40} {:>5} {:>9.3} {:>9} {:>11.1} {:>6.1}%",
                r.frame,
                r.bytes,
                r.per_cycle,
                r.bits_each,
                r.bits_per_cycle,
                100.0 * r.bits_per_cycle / self.bits_available
            )?;
        }
        writeln!(
            f,
            "  {:<40} {:>5} {:>9} {:>9} {:>11.1} {:>6.1}%",
            "total",
            "",
            "",
            "",
            self.bits_per_cycle,
            100.0 * self.load
        )?;
        let verdict = if !self.fits {
            "does NOT fit: the cyclic exchange needs more than the bus carries"
        } else if !self.within_design_limit {
            "fits, but above the 70 % design limit (little room for SDO, EMCY and jitter)"
        } else {
            "fits, within the 70 % design limit"
        };
        write!(
            f,
            "  {:.0} of {:.0} bits per cycle: {verdict}",
            self.bits_per_cycle, self.bits_available
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_torque_axes_and_the_sensor_at_1_mbit() {
        let c = Config::default();
        let r = can_load(&c);
        // SYNC 55 + 2 × (95 + 135) + sensor 135 + 3 heartbeats of 65 bits / 50 ms.
        assert!((r.bits_per_cycle - (55.0 + 460.0 + 135.0 + 3.0 * 65.0 / 50.0)).abs() < 1e-9);
        assert!(r.fits && r.within_design_limit, "{r}");
        let mut v = c.clone();
        v.can.feedback = CanFeedback::Velocity;
        let rv = can_load(&v);
        assert!(rv.fits && !rv.within_design_limit, "{rv}");
        let mut slow = c.clone();
        slow.can.bitrate = 500_000;
        assert!(!can_load(&slow).fits);
        assert!(r.to_string().contains("force sensor"), "{r}");
    }
}
