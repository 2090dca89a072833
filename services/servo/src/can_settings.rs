//! The CAN backend's settings ([`CanIoSettings`]), built here at the edge
//! from the validated configuration: `shared/io` never sees the
//! configuration.

use mbfc_config::{CanTransport, Config};
use mbfc_io::can::{BusSettings, CanIoSettings, TransportSettings};
use std::path::PathBuf;

/// A value of the configuration the CAN backend refuses (the loader lets
/// none of them through).
#[derive(Debug, thiserror::Error)]
pub enum CanSettingsError {
    /// A node id that is none, as the configuration's bus layout
    /// (`Config::can_masters`) names it: field and value.
    #[error("{0}")]
    NodeId(String),
}

/// Every bus (`[[can.buses]]`, or the one of `can.interface` /
/// `can.udp_servo`) with its master and joints, and the servo's timing.
/// Fails only on a value the loader let through (a node id that is none).
pub fn from_config(c: &Config) -> Result<CanIoSettings, CanSettingsError> {
    let buses = c
        .can_masters()
        .map_err(CanSettingsError::NodeId)?
        .into_iter()
        .map(|(b, master)| BusSettings {
            transport: match c.can.transport {
                CanTransport::Socketcan => TransportSettings::SocketCan {
                    interface: b.interface.clone(),
                },
                CanTransport::Udp => TransportSettings::Udp {
                    local: b.udp_servo,
                    peer: b.udp_drive_sim,
                },
            },
            interface: b.interface,
            master,
            joints: b.joints,
        })
        .collect();
    Ok(CanIoSettings {
        buses,
        period_ns: c.control.period_ns(),
        tpdo_wait_ns: u64::from(c.can.tpdo_wait_us) * 1000,
        velocity_feedback: c.can.feedback == mbfc_config::CanFeedback::Velocity,
        safe_stop_ns: (c.servo.safe_stop_ms * 1e6).max(0.0) as u64,
        startup_timeout_ms: c.can.startup_timeout_ms,
        trace_cpu: c.rt.other_cpu(),
        drive_eds: (!c.can.drive_eds.is_empty()).then(|| PathBuf::from(&c.can.drive_eds)),
        sync_ticked_drives: c.can.identity.drives.vendor_id == mbfc_config::VIRTUAL_VENDOR_ID,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_io::can::{CanIoError, check_eds};
    use std::path::Path;

    fn shipped_eds() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/eds/mbfc-virtual-drive.eds")
    }

    fn config(eds: &Path, feedback: mbfc_config::CanFeedback) -> Config {
        let mut c = Config::default();
        c.can.drive_eds = eds.to_string_lossy().into_owned();
        c.can.feedback = feedback;
        c
    }

    /// The shipped EDS with one line of one object's section replaced.
    fn edited(tag: &str, section: &str, key: &str, value: &str) -> PathBuf {
        let text = std::fs::read_to_string(shipped_eds()).unwrap();
        let mut out = String::new();
        let mut inside = false;
        for line in text.lines() {
            if line.starts_with('[') {
                inside = line == format!("[{section}]");
            }
            if inside && line.starts_with(&format!("{key}=")) {
                out.push_str(&format!("{key}={value}\r\n"));
            } else {
                out.push_str(line);
                out.push_str("\r\n");
            }
        }
        let path = std::env::temp_dir().join(format!("mbfc-eds-{tag}-{}.eds", std::process::id()));
        std::fs::write(&path, out).unwrap();
        path
    }

    fn check(path: &Path, feedback: mbfc_config::CanFeedback) -> Result<(), CanIoError> {
        let s = from_config(&config(path, feedback)).unwrap();
        check_eds(s.drive_eds.as_deref(), &s.buses[0].master)
    }

    #[test]
    fn the_configured_pdo_mappings_are_checked_against_the_drives_eds() {
        use mbfc_config::CanFeedback::{Torque, Velocity};
        check(&shipped_eds(), Torque).unwrap();
        check(&shipped_eds(), Velocity).unwrap();
        for (tag, section, key, value, object, feedback) in [
            ("unmappable", "6077", "PDOMapping", "0", "0x6077:00", Torque),
            ("size", "6064", "DataType", "0x0006", "0x6064:00", Torque),
            ("direction", "6071", "AccessType", "ro", "0x6071:00", Torque),
            ("velocity", "606C", "PDOMapping", "0", "0x606c:00", Velocity),
        ] {
            let path = edited(tag, section, key, value);
            let e = check(&path, feedback).unwrap_err().to_string();
            let _ = std::fs::remove_file(&path);
            assert!(e.contains(&path.display().to_string()), "{tag}: {e}");
            assert!(e.contains(object), "{tag}: {e}");
        }
        let missing = Path::new("/nonexistent/drive.eds");
        let e = check(missing, Torque).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/drive.eds"), "{e}");
        // No EDS configured: nothing to check.
        let s = from_config(&Config::default()).unwrap();
        assert_eq!(s.drive_eds, None);
        check_eds(None, &s.buses[0].master).unwrap();
    }

    #[test]
    fn the_planar_arm_is_one_bus_of_two_drives_and_the_sensor() {
        let s = from_config(&Config::default()).unwrap();
        assert_eq!(s.buses.len(), 1);
        assert_eq!(s.buses[0].joints, vec![0, 1]);
        assert_eq!(s.buses[0].master.sensors.len(), 1);
        assert_eq!(s.buses[0].master.sensors[0].tpdo1_len, 8);
        s.check(2).unwrap();
        assert!(s.check(7).is_err());
    }
}
