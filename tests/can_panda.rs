//! The 7-joint Panda over the emulated CAN bus: `mbfc run` with
//! `config/panda-can.toml` (seven virtual drives and the 3-D force sensor
//! served by `mbfc drive-sim` on two buses) holds the simulated Panda's
//! bands; the same arm on one 1 Mbit/s bus is refused at load, naming its
//! load; `mbfc can-load` reports both buses.

mod common;

use common::{run_mbfc, scratch_dir, unique_domain, workspace_root};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The runs pin real-time servos and the drive simulator: one at a time.
static RUNS: Mutex<()> = Mutex::new(());

const CONFIG: &str = "config/panda-can.toml";

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// An overlay of `config/panda-can.toml` with four UDP ports the kernel
/// hands out (released again for the processes), so that runs do not
/// collide with each other or another engineer's.
fn overlay(dir: &Path) -> PathBuf {
    let ports: Vec<String> = (0..4)
        .map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap())
        .collect::<Vec<_>>()
        .iter()
        .map(|s| s.local_addr().unwrap().to_string())
        .collect();
    let base = workspace_root().join(CONFIG);
    let text = format!(
        "extends = {:?}\n\n\
         [[can.buses]]\ninterface = \"can0\"\nudp_servo = \"{}\"\nudp_drive_sim = \"{}\"\nnodes = [1, 2, 3, 4]\n\n\
         [[can.buses]]\ninterface = \"can1\"\nudp_servo = \"{}\"\nudp_drive_sim = \"{}\"\nnodes = [5, 6, 7, 16]\n",
        base.to_string_lossy(),
        ports[0],
        ports[1],
        ports[2],
        ports[3]
    );
    let path = dir.join("ports.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// `mbfc run` of the Panda over CAN with `controller`: its summary.
fn run_over_can(controller: &str) -> (Value, String) {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch_dir(&format!("can-panda-{controller}"));
    let cfg = overlay(&dir);
    let cfg = cfg.to_string_lossy().to_string();
    let out_dir = dir.join("run").to_string_lossy().to_string();
    let domain = format!("ipc.domain={}", unique_domain("can-panda"));
    let ctl = format!("control.controller=\"{controller}\"");
    let out = run_mbfc(&[
        "run", "--config", &cfg, "--set", &domain, "--set", &ctl, "--out", &out_dir,
    ]);
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = std::fs::read_to_string(Path::new(&out_dir).join("summary.json"))
        .map(|t| serde_json::from_str(&t).expect("summary.json parses"))
        .unwrap_or(Value::Null);
    let servo_log =
        std::fs::read_to_string(Path::new(&out_dir).join("servo.log")).unwrap_or_default();
    assert!(out.status.success(), "{text}\n{servo_log}");
    assert_eq!(summary["ok"], true, "{summary}\n{text}");
    (summary, servo_log)
}

/// The bands of the simulated Panda run (tests/experiments_panda.rs):
/// |steady error| < 3 %, the table met and about 10 N held, no contact
/// break once the impact has settled, no allocation in the RT thread, and
/// every cycle over CAN.
fn assert_panda_bands(controller: &str) {
    let (summary, servo_log) = run_over_can(controller);
    let fig = &summary["figures"];
    eprintln!("Panda over CAN, {controller}: {fig}");
    eprintln!(
        "{}",
        servo_log
            .lines()
            .filter(|l| l.contains("CAN:"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert!(
        fig["impact_time_s"].as_f64().is_some(),
        "never met the table: {fig}"
    );
    let e = f(fig, "steady_error_pct");
    assert!(
        e.abs() < 3.0,
        "{controller} over CAN: steady error {e} %: {fig}"
    );
    let fd = f(fig, "fd_steady_n");
    assert!(
        (9.0..11.0).contains(&fd),
        "{controller}: steady Fd {fd} N: {fig}"
    );
    assert_eq!(fig["contact_breaks_after_1s"], 0, "{controller}: {fig}");
    assert!(f(fig, "impact_peak_n") < 300.0, "{fig}");
    let timing = &summary["timing"];
    assert_eq!(timing["allocations_after_start"], 0, "{timing}");
    // The servo ran on the CAN backend with both buses.
    assert!(
        servo_log.contains("on 2 bus(es)"),
        "the servo's CAN report: {servo_log}"
    );
}

#[test]
fn the_panda_over_two_emulated_can_buses_holds_the_matched_model_bands() {
    assert_panda_bands("matched");
}

#[test]
fn the_panda_over_two_emulated_can_buses_holds_the_point_mass_bands() {
    assert_panda_bands("point-mass");
}

#[test]
fn the_panda_on_one_1_mbit_bus_is_refused_at_load_naming_its_load() {
    // Not beside a run: the runs want the machine's CPUs.
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    // `can.buses = []`: every node on the one bus of can.interface.
    for cmd in [
        &["config", "check"][..],
        &["run"][..],
        &["servo"][..],
        &["drive-sim"][..],
    ] {
        let mut args: Vec<&str> = cmd.to_vec();
        args.extend(["--config", CONFIG, "--set", "can.buses=[]"]);
        let out = run_mbfc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        for what in [
            "`can.joint_nodes`",
            "7 drives + the force sensor",
            "1.79 Mbit/s",
            "179 %",
        ] {
            assert!(err.contains(what), "{args:?}: {what:?} in {err}");
        }
        assert!(err.contains("[[can.buses]]"), "says what to do: {err}");
    }
    // At 500 Hz the same single bus carries it (89 %): accepted.
    let out = run_mbfc(&[
        "config",
        "check",
        "--config",
        CONFIG,
        "--set",
        "can.buses=[]",
        "--set",
        "control.period_s=0.002",
        // 100 missed TPDOs are 200 ms at 500 Hz: the stale-sensor check
        // must be longer, or it is what the check names first.
        "--set",
        "servo.sensor_stale_ms=250",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    // 7 drives on one bus are still more than the master runs on one.
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("at most 4 per bus"), "{err}");
    // Node assignments that do not hold together are refused by field.
    let buses = |a: &str, b: &str, servo1: &str| {
        format!(
            "can.buses=[{{interface=\"can0\", udp_servo=\"127.0.0.1:29810\", \
             udp_drive_sim=\"127.0.0.1:29811\", nodes={a}}}, {{interface=\"can1\", \
             udp_servo=\"{servo1}\", udp_drive_sim=\"127.0.0.1:29813\", nodes={b}}}]"
        )
    };
    let ok = buses("[1, 2, 3, 4]", "[5, 6, 7, 16]", "127.0.0.1:29812");
    let out = run_mbfc(&["config", "check", "--config", CONFIG, "--set", &ok]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cases = [
        (
            buses("[1, 2, 3, 4]", "[5, 6, 16]", "127.0.0.1:29812"),
            "can.buses",
        ),
        (
            buses("[1, 2, 3, 4]", "[4, 5, 6, 7, 16]", "127.0.0.1:29812"),
            "can.buses",
        ),
        (
            buses("[1, 2, 3, 4]", "[5, 6, 7, 16]", "127.0.0.1:29810"),
            "can.buses[1].udp_servo / udp_drive_sim",
        ),
        (
            buses("[1, 2, 3, 4]", "[5, 6, 7, 16, 40]", "127.0.0.1:29812"),
            "can.buses[1].nodes",
        ),
        (
            buses("[1, 2, 3, 4, 5]", "[6, 7, 16]", "127.0.0.1:29812"),
            "can.buses[0].nodes",
        ),
        (
            "can.joint_nodes=[1, 2, 3, 4, 5, 6]".to_string(),
            "can.joint_nodes",
        ),
        (
            "can.joint_units.panda_joint2.max_torque_permille=3000".to_string(),
            "can.joint_units.panda_joint2.max_torque_permille",
        ),
        (
            "servo.force_limit_n=400.0".to_string(),
            "servo.force_limit_n",
        ),
    ];
    for (set, field) in &cases {
        let out = run_mbfc(&["config", "check", "--config", CONFIG, "--set", set]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{set}: {err}");
        assert!(err.contains(&format!("`{field}`")), "{set}: {err}");
    }
}

#[test]
fn can_load_reports_both_panda_buses_and_the_single_bus_overload() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let out = run_mbfc(&["can-load", "--config", CONFIG, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["axes"], 7, "{j}");
    assert_eq!(j["fits"], true, "{j}");
    let buses = j["buses"].as_array().unwrap();
    assert_eq!(buses.len(), 2, "{j}");
    // SYNC 55 + 4 × (95 + 135) + 4 heartbeats of 65 bits / 50 ms.
    assert!((f(&buses[0], "bits_per_cycle") - (55.0 + 920.0 + 4.0 * 65.0 / 50.0)).abs() < 1e-9);
    assert_eq!(buses[0]["axes"], 4);
    // SYNC + 3 axes + the 3-D sensor's 6-byte TPDO (115 bits) + 4 heartbeats.
    assert!(
        (f(&buses[1], "bits_per_cycle") - (55.0 + 690.0 + 115.0 + 4.0 * 65.0 / 50.0)).abs() < 1e-9
    );
    assert_eq!(buses[1]["force_sensor"], true);
    for b in buses {
        let total: f64 = b["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|fr| f(fr, "bits_per_cycle"))
            .sum();
        assert!((total - f(b, "bits_per_cycle")).abs() < 1e-6);
        assert_eq!(b["fits"], true);
        assert_eq!(b["within_design_limit"], false, "above 70 %: {b}");
    }
    // One bus: can-load shows what the servo refuses, and exits 1.
    let out = run_mbfc(&["can-load", "--config", CONFIG, "--set", "can.buses=[]"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("does NOT fit") && text.contains("179.0%"),
        "{text}"
    );
}
