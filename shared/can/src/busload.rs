//! Worst-case CAN bus load of the cyclic torque-mode exchange.
//!
//! Frame length with worst-case bit stuffing (Davis, Burns, Bril, Lukkien,
//! "Controller Area Network (CAN) schedulability analysis", 2007):
//! standard id `47 + 8n + ⌊(34 + 8n − 1)/4⌋` bits, extended id
//! `67 + 8n + ⌊(54 + 8n − 1)/4⌋`. The 47 (67) fixed bits already include
//! the 3-bit interframe space (SOF 1 + id 11 + RTR/IDE/r0 3 + DLC 4 +
//! CRC 15 + CRC delimiter 1 + ACK 2 + EOF 7 + IFS 3 = 47); only the first
//! 34 + 8n (54 + 8n) bits are subject to stuffing.

use crate::pdo::FeedbackLayout;

/// Worst-case bits on the wire for a classic data frame with `len` bytes
/// (interframe space included).
pub const fn frame_bits_worst(len: u8, extended: bool) -> u32 {
    let n = if len > 8 { 8 } else { len as u32 };
    if extended {
        67 + 8 * n + (54 + 8 * n - 1) / 4
    } else {
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }
}

/// Bits without stuffing (the best case), for comparison.
pub const fn frame_bits_nominal(len: u8, extended: bool) -> u32 {
    let n = if len > 8 { 8 } else { len as u32 };
    if extended { 67 + 8 * n } else { 47 + 8 * n }
}

/// A bus configuration to evaluate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusLoadConfig {
    /// Bit rate (bit/s).
    pub bitrate: u32,
    /// Servo rate (Hz): one SYNC, one RPDO and the TPDOs per axis per cycle.
    pub cycle_hz: f64,
    /// Axes (drives) on the bus.
    pub axes: usize,
    /// TPDO layout (one 8-byte frame, or 6 + 4 bytes with velocity).
    pub feedback: FeedbackLayout,
    /// SYNC with a counter byte.
    pub sync_counter: bool,
    /// Heartbeat period of each drive (ms; 0 = none).
    pub heartbeat_ms: u16,
    /// Further heartbeat producers (e.g. the master itself).
    pub extra_heartbeat_nodes: usize,
}

impl Default for BusLoadConfig {
    /// 1 Mbit/s, 1 kHz, 2 axes, torque feedback, 50 ms heartbeats.
    fn default() -> Self {
        BusLoadConfig {
            bitrate: 1_000_000,
            cycle_hz: 1000.0,
            axes: 2,
            feedback: FeedbackLayout::Torque,
            sync_counter: false,
            heartbeat_ms: 50,
            extra_heartbeat_nodes: 0,
        }
    }
}

/// The result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusLoad {
    /// Worst-case bits per cycle (heartbeats averaged over the cycle).
    pub bits_per_cycle: f64,
    /// Bits the bus can carry per cycle.
    pub bits_available: f64,
    /// `bits_per_cycle / bits_available` (1.0 = saturated).
    pub load: f64,
    /// Of which the SYNC.
    pub sync_bits: u32,
    /// Of which per axis (RPDO + TPDOs).
    pub axis_bits: u32,
}

/// Worst-case load of `cfg`.
pub fn bus_load(cfg: &BusLoadConfig) -> BusLoad {
    let sync_bits = frame_bits_worst(u8::from(cfg.sync_counter), false);
    let rpdo = frame_bits_worst(4, false);
    let tpdo = match cfg.feedback {
        FeedbackLayout::Torque => frame_bits_worst(8, false),
        FeedbackLayout::Velocity => frame_bits_worst(6, false) + frame_bits_worst(4, false),
    };
    let axis_bits = rpdo + tpdo;
    let hb_per_cycle = if cfg.heartbeat_ms == 0 || cfg.cycle_hz <= 0.0 {
        0.0
    } else {
        let producers = (cfg.axes + cfg.extra_heartbeat_nodes) as f64;
        producers * f64::from(frame_bits_worst(1, false)) * (1000.0 / f64::from(cfg.heartbeat_ms))
            / cfg.cycle_hz
    };
    let bits_per_cycle =
        f64::from(sync_bits) + cfg.axes as f64 * f64::from(axis_bits) + hb_per_cycle;
    let bits_available = if cfg.cycle_hz > 0.0 {
        f64::from(cfg.bitrate) / cfg.cycle_hz
    } else {
        f64::INFINITY
    };
    BusLoad {
        bits_per_cycle,
        bits_available,
        load: bits_per_cycle / bits_available,
        sync_bits,
        axis_bits,
    }
}

/// The most axes whose worst-case load stays at or below `limit` (1.0 =
/// 100 %; leave margin for SDO/EMCY traffic and jitter, e.g. 0.6–0.7).
pub fn max_axes(cfg: &BusLoadConfig, limit: f64) -> usize {
    let mut n = 0;
    while n < 127 {
        let c = BusLoadConfig {
            axes: n + 1,
            ..*cfg
        };
        if bus_load(&c).load > limit {
            break;
        }
        n += 1;
    }
    n
}

/// The cyclic traffic of one bus, frame type by frame type: what
/// `mbfc can-load` prints and what the configuration's load check sums.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CyclicBus<'a> {
    /// Bit rate (bit/s).
    pub bitrate: u32,
    /// Servo rate (Hz): one SYNC, one RPDO and the TPDOs per axis per cycle.
    pub cycle_hz: f64,
    /// Axes (drives) on the bus.
    pub axes: usize,
    /// What each axis's TPDOs carry besides statusword and position.
    pub feedback: FeedbackLayout,
    /// Sensor nodes on the bus: each sends one TPDO of this many bytes per
    /// SYNC, named as given.
    pub sensors: &'a [(u8, &'static str)],
    /// Heartbeat period of every node (ms; 0 = none).
    pub heartbeat_ms: u16,
}

/// One frame type's share of a cycle.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameShare {
    /// The frame type (`SYNC`, `RPDO1`, …).
    pub frame: &'static str,
    /// Payload bytes.
    pub bytes: u8,
    /// Frames per cycle (heartbeats averaged over the cycle).
    pub per_cycle: f64,
    /// Worst-case bits of one frame, interframe space included.
    pub bits_each: u32,
    /// Worst-case bits per cycle of all frames of this type.
    pub bits_per_cycle: f64,
}

impl CyclicBus<'_> {
    /// Every frame type of the cycle, worst-case stuffed.
    pub fn frames(&self) -> Vec<FrameShare> {
        let row = |frame, bytes: u8, per_cycle: f64| {
            let bits_each = frame_bits_worst(bytes, false);
            FrameShare {
                frame,
                bytes,
                per_cycle,
                bits_each,
                bits_per_cycle: per_cycle * f64::from(bits_each),
            }
        };
        let n = self.axes as f64;
        let mut frames = vec![
            row("SYNC", 0, 1.0),
            row("RPDO1 controlword + target torque", 4, n),
        ];
        match self.feedback {
            FeedbackLayout::Torque => {
                frames.push(row("TPDO1 statusword + position + torque", 8, n));
            }
            FeedbackLayout::Velocity => {
                frames.push(row("TPDO1 statusword + position", 6, n));
                frames.push(row("TPDO2 velocity", 4, n));
            }
        }
        for &(bytes, name) in self.sensors {
            frames.push(row(name, bytes, 1.0));
        }
        let nodes = self.axes + self.sensors.len();
        let hb = if self.heartbeat_ms == 0 || self.cycle_hz <= 0.0 {
            0.0
        } else {
            nodes as f64 * 1000.0 / f64::from(self.heartbeat_ms) / self.cycle_hz
        };
        frames.push(row("heartbeats", 1, hb));
        frames
    }

    /// Bits the bus can carry per cycle.
    pub fn bits_available(&self) -> f64 {
        if self.cycle_hz > 0.0 {
            f64::from(self.bitrate) / self.cycle_hz
        } else {
            f64::INFINITY
        }
    }

    /// Worst-case bits per cycle over bits available (1.0 = saturated).
    pub fn load(&self) -> f64 {
        let bits: f64 = self.frames().iter().map(|f| f.bits_per_cycle).sum();
        bits / self.bits_available()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclic_bus_sums_what_bus_load_does() {
        let sensors = [(8, "sensor")];
        let b = CyclicBus {
            bitrate: 1_000_000,
            cycle_hz: 1000.0,
            axes: 7,
            feedback: FeedbackLayout::Torque,
            sensors: &sensors,
            heartbeat_ms: 50,
        };
        let old = bus_load(&BusLoadConfig {
            axes: 7,
            extra_heartbeat_nodes: 1,
            ..Default::default()
        });
        assert!((b.load() - old.load - 135.0 / 1000.0).abs() < 1e-12);
        // 7 axes and a sensor at 1 kHz: 1.8 Mbit/s of worst-case traffic.
        assert!(b.load() > 1.8 && b.load() < 1.9, "{}", b.load());
    }

    #[test]
    fn frame_lengths() {
        assert_eq!(frame_bits_worst(0, false), 55);
        assert_eq!(frame_bits_worst(1, false), 65);
        assert_eq!(frame_bits_worst(4, false), 95);
        assert_eq!(frame_bits_worst(6, false), 115);
        assert_eq!(frame_bits_worst(8, false), 135);
        assert_eq!(frame_bits_worst(8, true), 160);
        assert_eq!(frame_bits_nominal(8, false), 111);
    }

    #[test]
    fn torque_axes_at_1mbit_1khz() {
        let two = bus_load(&BusLoadConfig::default());
        // SYNC 55 + 2 × (95 + 135) + 2 heartbeats of 65 bits per 50 ms.
        assert!((two.bits_per_cycle - (55.0 + 460.0 + 2.6)).abs() < 1e-9);
        assert!(two.load < 1.0);
        let three = bus_load(&BusLoadConfig {
            axes: 3,
            ..Default::default()
        });
        let four = bus_load(&BusLoadConfig {
            axes: 4,
            ..Default::default()
        });
        let five = bus_load(&BusLoadConfig {
            axes: 5,
            ..Default::default()
        });
        // Worst case stuffing: 3 and even 4 axes fit under 100 %, 5 do not.
        assert!(three.load < 1.0, "{three:?}");
        assert!(four.load < 1.0, "{four:?}");
        assert!(five.load > 1.0, "{five:?}");
        assert_eq!(max_axes(&BusLoadConfig::default(), 1.0), 4);
        // With a 60 % design limit (margin for SDO/EMCY and jitter) it is two.
        assert_eq!(max_axes(&BusLoadConfig::default(), 0.6), 2);
    }

    #[test]
    fn velocity_layout_and_slower_bus() {
        let v = BusLoadConfig {
            feedback: FeedbackLayout::Velocity,
            ..Default::default()
        };
        assert_eq!(bus_load(&v).axis_bits, 95 + 115 + 95);
        assert_eq!(max_axes(&v, 1.0), 3);
        let slow = BusLoadConfig {
            bitrate: 500_000,
            ..Default::default()
        };
        assert_eq!(max_axes(&slow, 1.0), 1);
    }
}
