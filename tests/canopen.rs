//! An independent CANopen master against `mbfc drive-sim`: the Python
//! `canopen` package (with `python-can`, over a bus class of our own in
//! `tests/canopen/cannelloni_bus.py` that speaks the emulated bus's
//! cannelloni framing) runs the scenarios of `tests/canopen/conformance.py`
//! on the virtual drives and force sensor, using the EDS files of
//! `config/eds/` as its object dictionary. Each scenario checks itself and
//! prints what it measured; these tests run it and look at the figures.
//!
//! The packages (pinned in tests/requirements.txt) come from the tests'
//! own venv (tests/common/venv.rs).

mod common;

use common::{scratch_dir, spawn, workspace_root};
use mbfc_system::Proc;
use serde_json::Value;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One at a time: each scenario owns a drive-sim and times what it sees.
static SERIAL: Mutex<()> = Mutex::new(());

/// `mbfc drive-sim` with `config/can-emulated.toml` and `sets` on ports of
/// its own; the scenario's JSON.
fn scenario(name: &str, sets: &[&str]) -> Value {
    scenario_on("config/can-emulated.toml", 1, name, sets)
}

/// Ports the kernel hands out, released again for the processes.
fn ports(n: usize) -> Vec<std::net::SocketAddr> {
    let s: Vec<_> = (0..n)
        .map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap())
        .collect();
    s.iter().map(|s| s.local_addr().unwrap()).collect()
}

/// A scenario against drive `drive` of `config`: the planar arm's one bus,
/// or the Panda's (config/panda-can.toml) second bus, which has drives
/// 5 to 7 and the force sensor.
fn scenario_on(config: &str, drive: u8, name: &str, sets: &[&str]) -> Value {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let py = common::venv::python();
    let p = ports(4);
    let (local, remote) = (p[2], p[3]);
    let mut args = vec![
        "drive-sim".to_string(),
        "--config".into(),
        config.into(),
        "--duration".into(),
        "120".into(),
        "--set".into(),
        format!("can.udp_servo=\"{local}\""),
        "--set".into(),
        format!("can.udp_drive_sim=\"{remote}\""),
    ];
    if config.contains("panda") {
        args.extend([
            "--set".into(),
            format!(
                "can.buses=[{{interface=\"can0\", udp_servo=\"{}\", udp_drive_sim=\"{}\", \
                 nodes=[1, 2, 3, 4]}}, {{interface=\"can1\", udp_servo=\"{local}\", \
                 udp_drive_sim=\"{remote}\", nodes=[5, 6, 7, 16]}}]",
                p[0], p[1]
            ),
        ]);
    }
    for s in sets {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let dir = scratch_dir(&format!("canopen-{name}"));
    let mut sim = spawn(&args, &dir.join("drive-sim.log"));
    wait_bound(&sim);
    let out = Command::new(py)
        .arg(workspace_root().join("tests/canopen/conformance.py"))
        .arg(name)
        .args([
            "--local",
            &local.to_string(),
            "--remote",
            &remote.to_string(),
        ])
        .arg("--eds-dir")
        .arg(workspace_root().join("config/eds"))
        .args(["--drive", &drive.to_string()])
        .output()
        .expect("run conformance.py");
    let _ = sim.stop(Duration::from_secs(5));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "scenario {name} failed:\n{}\n{stdout}\ndrive-sim:\n{}",
        String::from_utf8_lossy(&out.stderr),
        sim.log_text()
    );
    let v: Value = serde_json::from_str(stdout.trim()).expect("the scenario prints JSON");
    eprintln!("{name}: {v}");
    v
}

fn wait_bound(p: &Proc) {
    let start = Instant::now();
    while !p.log_text().contains("on cannelloni udp") {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "drive-sim did not start:\n{}",
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn every_mandatory_object_uploads_from_both_devices() {
    let v = scenario("mandatory", &[]);
    assert_eq!(v["1"]["device_type"], 0x0002_0192);
    assert_eq!(v["16"]["device_type"], 0x0000_0194);
    assert_eq!(v["1"]["device_name"], "mbfc virtual CiA 402 drive");
    assert_eq!(v["supported_drive_modes"], 1 << 9);
}

#[test]
fn python_canopen_reads_and_drives_the_pandas_seventh_drive_on_its_second_bus() {
    // Drive 7 and the 3-D force sensor on the Panda's second emulated bus.
    let v = scenario_on("config/panda-can.toml", 7, "mandatory", &[]);
    assert_eq!(v["7"]["device_type"], 0x0002_0192, "{v}");
    assert_eq!(v["7"]["serial"], 7, "{v}");
    assert_eq!(
        v["16"]["device_name"], "mbfc virtual 3-D force sensor",
        "{v}"
    );
    let v = scenario_on(
        "config/panda-can.toml",
        7,
        "cia402",
        &[
            "can.drive_sim_faults.from=\"first-sync\"",
            "can.drive_sim_faults.emcy_s=0.3",
            "can.drive_sim_faults.emcy_node=7",
            "can.drive_sim_sync_watchdog_ms=0",
        ],
    );
    assert_eq!(v["states"][2], "OPERATION ENABLED", "{v}");
    assert_eq!(v["emcy"]["code"], "0x2310", "{v}");
}

#[test]
fn refused_sdos_carry_the_cia301_abort_codes() {
    let v = scenario("aborts", &[]);
    assert_eq!(v["no object"], "0x06020000");
    assert_eq!(v["unsupported mode"], "0x06090030");
    assert_eq!(v["not mappable"], "0x06040041");
    assert_eq!(v.as_object().unwrap().len(), 8);
}

#[test]
fn strings_go_segmented_both_ways() {
    let v = scenario("segmented", &[]);
    assert_eq!(v["device_name"], "mbfc virtual CiA 402 drive");
    assert!(v["upload_26_bytes_ms"].as_f64().unwrap() > 0.0);
}

#[test]
fn nmt_states_heartbeats_and_what_each_reset_resets() {
    let v = scenario("nmt", &[]);
    for node in ["1", "16"] {
        let per_s = v[format!("heartbeats_{node}_per_s")].as_u64().unwrap();
        assert!(
            (40..=55).contains(&per_s),
            "node {node}: {per_s} heartbeats/s at 20 ms"
        );
    }
    assert_eq!(v["after_reset_communication"]["mode"], 10);
    assert_eq!(v["after_reset_node"]["mode"], 0);
}

#[test]
fn pdos_remapped_with_pdomap_save_sync_event_and_rtr() {
    let v = scenario("pdo", &[]);
    assert_eq!(v["sync_tpdos_for_20_syncs"], 10);
    assert_eq!(v["rtr_answered"], 1);
    assert_eq!(v["rtr_refused_answers"], 0);
}

#[test]
fn basenode402_drives_the_state_machine_and_sees_the_emcy() {
    // One SYNC starts the fault clock; the SYNC watchdog is off so the
    // fault seen is the injected over-current, with no SYNC after it.
    let v = scenario(
        "cia402",
        &[
            "can.drive_sim_faults.from=\"first-sync\"",
            "can.drive_sim_faults.emcy_s=0.3",
            "can.drive_sim_sync_watchdog_ms=0",
        ],
    );
    assert_eq!(v["states"][2], "OPERATION ENABLED");
    assert_eq!(v["emcy"]["code"], "0x2310");
    assert_eq!(v["after_reset"], "SWITCH ON DISABLED");
}

#[test]
fn every_object_the_eds_files_list_uploads_with_its_type_and_default() {
    let v = scenario("eds_values", &[]);
    assert!(v["1"].as_u64().unwrap() > 100, "{v}");
    assert!(v["16"].as_u64().unwrap() > 20, "{v}");
}

#[test]
fn the_eds_files_in_config_are_what_drive_sim_exports() {
    for (config, node, file) in [
        ("config/can-emulated.toml", 1, "mbfc-virtual-drive.eds"),
        (
            "config/can-emulated.toml",
            16,
            "mbfc-virtual-force-sensor.eds",
        ),
        // The Panda's sensor sends Fx, Fy, Fz: another product, another file.
        (
            "config/panda-can.toml",
            16,
            "mbfc-virtual-3d-force-sensor.eds",
        ),
    ] {
        let out = common::run_mbfc(&["drive-sim", "--config", config, "--eds", &node.to_string()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let kept = std::fs::read_to_string(workspace_root().join("config/eds").join(file)).unwrap();
        assert!(
            String::from_utf8_lossy(&out.stdout) == kept,
            "config/eds/{file} differs from `mbfc drive-sim --config {config} --eds {node}`: regenerate it"
        );
    }
    let out = common::run_mbfc(&[
        "drive-sim",
        "--config",
        "config/can-emulated.toml",
        "--eds",
        "9",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("node 9"));
}

/// The drive's EDS against CiA 402 itself (IEC 61800-7-201, object
/// dictionary tables), not against the drive simulator's export: each
/// object's data type (CiA 301 codes: 0x0002 INTEGER8, 0x0003 INTEGER16,
/// 0x0004 INTEGER32, 0x0006 UNSIGNED16, 0x0007 UNSIGNED32), whether it is
/// writable, whether it maps into a PDO, and the defaults the profile fixes.
#[test]
fn the_drive_eds_has_the_types_and_defaults_cia402_gives() {
    let text = std::fs::read_to_string(workspace_root().join("config/eds/mbfc-virtual-drive.eds"))
        .unwrap();
    let entry = |index: &str| -> std::collections::HashMap<String, String> {
        let head = format!("[{index}]");
        text.lines()
            .map(str::trim)
            .skip_while(|l| !l.eq_ignore_ascii_case(&head))
            .skip(1)
            .take_while(|l| !l.starts_with('['))
            .filter_map(|l| l.split_once('='))
            .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
            .collect()
    };
    let number = |v: &str| -> i64 {
        v.strip_prefix("0x")
            .or_else(|| v.strip_prefix("0X"))
            .map_or_else(|| v.parse(), |h| i64::from_str_radix(h, 16))
            .unwrap_or_else(|e| panic!("{v}: {e}"))
    };
    // (index, data type, writable, PDO-mappable) as CiA 402 lists them.
    let table: [(&str, i64, bool, bool); 12] = [
        ("6040", 0x0006, true, true),   // Controlword UNSIGNED16 rw
        ("6041", 0x0006, false, true),  // Statusword UNSIGNED16 ro
        ("605A", 0x0003, true, false),  // Quick stop option code INTEGER16 rw
        ("6060", 0x0002, true, true),   // Modes of operation INTEGER8 rw
        ("6061", 0x0002, false, true),  // Modes of operation display INTEGER8 ro
        ("6064", 0x0004, false, true),  // Position actual value INTEGER32 ro
        ("606C", 0x0004, false, true),  // Velocity actual value INTEGER32 ro
        ("6071", 0x0003, true, true),   // Target torque INTEGER16 rw
        ("6072", 0x0006, true, false),  // Max torque UNSIGNED16 rw
        ("6076", 0x0007, true, false),  // Motor rated torque UNSIGNED32 rw
        ("6077", 0x0003, false, true),  // Torque actual value INTEGER16 ro
        ("6502", 0x0007, false, false), // Supported drive modes UNSIGNED32 ro
    ];
    for (index, data_type, writable, mappable) in table {
        let e = entry(index);
        assert!(!e.is_empty(), "object {index} is missing from the EDS");
        assert_eq!(
            number(&e["DataType"]),
            data_type,
            "{index} data type: {e:?}"
        );
        let access = e["AccessType"].to_ascii_lowercase();
        assert_eq!(
            access.starts_with("rw") || access == "wo",
            writable,
            "{index} access {access}: {e:?}"
        );
        // A PDO-mappable object of CiA 402 may be mapped here; the others must not be.
        if !mappable {
            assert_eq!(e["PDOMapping"], "0", "{index}: {e:?}");
        }
    }
    // Device type 1000h: profile number 402 (0x0192) in the low word, device
    // type 0x02 (servo drive) in bits 16..23.
    let device_type = number(&entry("1000")["DefaultValue"]);
    assert_eq!(device_type & 0xFFFF, 402, "{device_type:#x}");
    assert_eq!((device_type >> 16) & 0xFF, 0x02, "{device_type:#x}");
    // Quick stop option code's default is 2 (slow down on the quick stop
    // ramp, then Switch on disabled).
    assert_eq!(number(&entry("605A")["DefaultValue"]), 2);
    // Supported drive modes: bit 9 is cyclic synchronous torque, the mode the
    // servo runs (6060h = 10).
    assert_ne!(number(&entry("6502")["DefaultValue"]) & (1 << 9), 0);
    // Statusword at power-up is Switch on disabled: bits 0-3 and 5 clear, bit 6 set.
    assert_eq!(number(&entry("6041")["DefaultValue"]) & 0x6F, 0x40);
}
