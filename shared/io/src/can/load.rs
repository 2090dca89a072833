//! `mbfc can-load`: the bus load the configured axes and the force sensor
//! need on each bus, per frame type, with worst-case bit stuffing
//! ([`mbfc_can::busload::CyclicBus`], the same sums the configuration's
//! load check makes).

use mbfc_can::busload::CyclicBus;
use mbfc_can::pdo::FeedbackLayout;
use serde::Serialize;

/// Load above which the cyclic exchange leaves too little room for SDOs,
/// EMCYs and jitter (mbfc_can::busload suggests 0.6–0.7).
pub const DESIGN_LIMIT: f64 = 0.7;

/// The load of one bus.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusLoadReport {
    /// Its name (the interface, or the configuration's field).
    pub bus: String,
    /// Joint drives on this bus.
    pub axes: usize,
    /// The force sensor is on this bus.
    pub force_sensor: bool,
    /// Each frame type's share of a cycle.
    pub frames: Vec<FrameRow>,
    /// Worst-case bits on the bus per servo cycle (stuffing included).
    pub bits_per_cycle: f64,
    /// The bus' bits in one servo period (bit rate / cycle rate).
    pub bits_available: f64,
    /// `bits_per_cycle / bits_available` (1.0 = saturated).
    pub load: f64,
    /// At most 100 %.
    pub fits: bool,
    /// At most [`DESIGN_LIMIT`].
    pub within_design_limit: bool,
}

/// One frame type's share (serialisable).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameRow {
    /// The frame type (SYNC, RPDO, TPDO, …).
    pub frame: &'static str,
    /// Its payload, bytes.
    pub bytes: u8,
    /// Frames of this type per servo cycle (averaged for slower ones).
    pub per_cycle: f64,
    /// Worst-case bits of one frame (stuffing included).
    pub bits_each: u32,
    /// `per_cycle × bits_each`.
    pub bits_per_cycle: f64,
}

/// The bus load of a configuration: every bus, and at the top level the
/// busiest one's figures (the one bus of a single-bus configuration).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CanLoadReport {
    /// The bus' bit rate, bit/s.
    pub bitrate: u32,
    /// The servo's rate, Hz.
    pub cycle_hz: f64,
    /// Axes on every bus together.
    pub axes: usize,
    /// What the drives' TPDOs carry back (`can.feedback`).
    pub feedback: &'static str,
    /// The busiest bus' frames, bits and load.
    pub frames: Vec<FrameRow>,
    /// The busiest bus' worst-case bits per cycle.
    pub bits_per_cycle: f64,
    /// The busiest bus' bits in one servo period.
    pub bits_available: f64,
    /// The busiest bus' load (1.0 = saturated).
    pub load: f64,
    /// Every bus fits (at most 100 %).
    pub fits: bool,
    /// Every bus is within [`DESIGN_LIMIT`].
    pub within_design_limit: bool,
    /// Each bus' own figures.
    pub buses: Vec<BusLoadReport>,
}

/// The load of each bus' cyclic traffic (`buses`: a name and its traffic).
pub fn can_load(buses: &[(String, CyclicBus<'_>)]) -> CanLoadReport {
    let reports: Vec<BusLoadReport> = buses
        .iter()
        .map(|(name, t)| {
            let frames: Vec<FrameRow> = t
                .frames()
                .into_iter()
                .map(|f| FrameRow {
                    frame: f.frame,
                    bytes: f.bytes,
                    per_cycle: f.per_cycle,
                    bits_each: f.bits_each,
                    bits_per_cycle: f.bits_per_cycle,
                })
                .collect();
            let bits_per_cycle: f64 = frames.iter().map(|f| f.bits_per_cycle).sum();
            let bits_available = t.bits_available();
            let load = bits_per_cycle / bits_available;
            BusLoadReport {
                bus: name.clone(),
                axes: t.axes,
                force_sensor: !t.sensors.is_empty(),
                frames,
                bits_per_cycle,
                bits_available,
                load,
                fits: load <= 1.0,
                within_design_limit: load <= DESIGN_LIMIT,
            }
        })
        .collect();
    let busiest = reports
        .iter()
        .max_by(|a, b| a.load.total_cmp(&b.load))
        .cloned();
    let first = buses.first().map(|(_, t)| *t);
    CanLoadReport {
        bitrate: first.map_or(0, |t| t.bitrate),
        cycle_hz: first.map_or(0.0, |t| t.cycle_hz),
        axes: reports.iter().map(|b| b.axes).sum(),
        feedback: match first.map(|t| t.feedback) {
            Some(FeedbackLayout::Velocity) => "velocity",
            _ => "torque",
        },
        frames: busiest.as_ref().map_or_else(Vec::new, |b| b.frames.clone()),
        bits_per_cycle: busiest.as_ref().map_or(0.0, |b| b.bits_per_cycle),
        bits_available: busiest.as_ref().map_or(0.0, |b| b.bits_available),
        load: busiest.as_ref().map_or(0.0, |b| b.load),
        fits: reports.iter().all(|b| b.fits),
        within_design_limit: reports.iter().all(|b| b.within_design_limit),
        buses: reports,
    }
}

impl std::fmt::Display for BusLoadReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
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

impl std::fmt::Display for CanLoadReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, b) in self.buses.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            writeln!(
                f,
                "CAN bus load{}: {} axes ({} feedback){} at {} kbit/s, {:.0} Hz \
                 (worst-case bit stuffing)",
                if self.buses.len() > 1 {
                    format!(" of bus {} ({})", i, b.bus)
                } else {
                    String::new()
                },
                b.axes,
                self.feedback,
                if b.force_sensor {
                    " + force sensor"
                } else {
                    ""
                },
                self.bitrate / 1000,
                self.cycle_hz
            )?;
            write!(f, "{b}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bus(axes: usize, bitrate: u32, feedback: FeedbackLayout) -> CyclicBus<'static> {
        CyclicBus {
            bitrate,
            cycle_hz: 1000.0,
            axes,
            feedback,
            sensors: &[(8, "TPDO1 force sensor Fx + Fy")],
            heartbeat_ms: 50,
        }
    }

    #[test]
    fn two_torque_axes_and_the_sensor_at_1_mbit() {
        let r = can_load(&[("can0".into(), bus(2, 1_000_000, FeedbackLayout::Torque))]);
        // SYNC 55 + 2 × (95 + 135) + sensor 135 + 3 heartbeats of 65 bits / 50 ms.
        assert!((r.bits_per_cycle - (55.0 + 460.0 + 135.0 + 3.0 * 65.0 / 50.0)).abs() < 1e-9);
        assert!(r.fits && r.within_design_limit, "{r}");
        let rv = can_load(&[("can0".into(), bus(2, 1_000_000, FeedbackLayout::Velocity))]);
        assert!(rv.fits && !rv.within_design_limit, "{rv}");
        let slow = can_load(&[("can0".into(), bus(2, 500_000, FeedbackLayout::Torque))]);
        assert!(!slow.fits);
        assert!(r.to_string().contains("force sensor"), "{r}");
        // Two buses: the top level is the busier one, the axes add up.
        let mut b1 = bus(3, 1_000_000, FeedbackLayout::Torque);
        b1.sensors = &[];
        let two = can_load(&[
            ("can0".into(), bus(4, 1_000_000, FeedbackLayout::Torque)),
            ("can1".into(), b1),
        ]);
        assert_eq!(two.axes, 7);
        assert_eq!(two.buses.len(), 2);
        assert_eq!(two.load, two.buses[0].load);
        assert!(two.to_string().contains("bus 1 (can1)"), "{two}");
    }
}
