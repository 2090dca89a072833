//! The 7-joint Panda over the emulated CAN bus: `mbfc run` with
//! `config/panda-can.toml` (seven virtual drives and the 3-D force sensor
//! served by `mbfc drive-sim` on two buses) holds the simulated Panda's
//! bands; the same arm on one 1 Mbit/s bus is refused at load, naming its
//! load; `mbfc can-load` reports both buses; `mbfc can-scan` finds each
//! node on its bus.

mod common;

use common::{run_mbfc, scratch_dir, spawn, unique_domain, workspace_root};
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
        // 250 missed TPDOs are 500 ms at 500 Hz: the stale-sensor check
        // must be longer, or it is what the check names first.
        "--set",
        "servo.sensor_stale_ms=600",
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

#[test]
fn can_scan_finds_every_node_on_its_bus() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch_dir("can-panda-scan");
    let cfg = overlay(&dir);
    let cfg = cfg.to_string_lossy().to_string();
    let mut sim = spawn(
        &["drive-sim", "--config", &cfg, "--duration", "60"],
        &dir.join("drive-sim.log"),
    );
    let start = std::time::Instant::now();
    while !sim.log_text().contains("on cannelloni udp") {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(10),
            "drive-sim did not start:\n{}",
            sim.log_text()
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let out = run_mbfc(&["can-scan", "--config", &cfg]);
    let table = String::from_utf8_lossy(&out.stdout).to_string();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let status = sim.stop(std::time::Duration::from_secs(10));
    assert!(out.status.success(), "{table}{err}");
    assert!(status.is_ok_and(|s| s.success()), "{}", sim.log_text());
    eprintln!("{table}");
    // Each bus' table under the line naming it.
    let (bus0, bus1) = table
        .split_once("bus 1 (can1")
        .unwrap_or_else(|| panic!("no second bus: {table}"));
    assert!(bus0.starts_with("bus 0 (can0"), "{table}");
    let nodes = |part: &str| -> Vec<u8> {
        part.lines()
            .filter(|l| l.contains("pre-operational"))
            .filter_map(|l| l.split_whitespace().next()?.parse().ok())
            .collect()
    };
    assert_eq!(nodes(bus0), vec![1, 2, 3, 4], "{table}");
    assert_eq!(nodes(bus1), vec![5, 6, 7, 16], "{table}");
    assert!(bus1.contains("force sensor"), "{table}");
    assert!(table.contains("8 node(s) on 2 bus(es)"), "{table}");
}

/// `mbfc run` of the Panda over CAN with a fault the drive-sim injects 3 s
/// after the first torque (the arm pressing on the table) on the second
/// bus: the run fails naming it, and the run's MCAP, read by the Python
/// `mcap` reader, holds the safe stop on all seven joints: the fault bit
/// from Enabled, never Enabled again, Fd zero, the arm held (gravity and
/// damping) and then every joint's torque off after `servo.safe_stop_ms`
/// (300 ms).
fn panda_safe_stop_over_can(tag: &str, fault_sets: &[&str], fault: &str, bit: u32, what: &str) {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch_dir(&format!("can-panda-{tag}"));
    let cfg = overlay(&dir);
    let cfg = cfg.to_string_lossy().to_string();
    let out_dir = dir.join("run");
    let out_arg = out_dir.to_string_lossy().to_string();
    let domain = format!("ipc.domain={}", unique_domain("can-panda-stop"));
    let mut args = vec!["run", "--config", &cfg, "--set", &domain, "--out", &out_arg];
    for s in fault_sets {
        args.extend(["--set", s]);
    }
    let out = run_mbfc(&args);
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let servo_log = std::fs::read_to_string(out_dir.join("servo.log")).unwrap_or_default();
    assert!(!out.status.success(), "{tag}: the run should stop: {text}");
    assert!(
        text.contains(&format!("servo stopped: {fault}")),
        "{tag}: {text}"
    );
    assert!(servo_log.contains(what), "{tag}: {servo_log}");

    let c = common::mcap_check_with(&out_dir.join("log.mcap"), &[], &["/servo/state"]);
    assert_eq!(c["complete"], true, "{tag}: {}", c["error"]);
    let states = c["channels"]["/servo/state"]["messages"]
        .as_array()
        .expect("servo states in the log");
    let num = |m: &Value, k: &str| m[k].as_u64().unwrap_or_else(|| panic!("{k} in {m}"));
    let floats = |m: &Value, k: &str| -> Vec<f64> {
        m[k].as_array()
            .unwrap_or_else(|| panic!("{k} in {m}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let enabled = mbfc_protocol::ServoMode::Enabled as u64;
    let at = states
        .iter()
        .position(|m| num(m, "faults") & u64::from(bit) != 0)
        .unwrap_or_else(|| panic!("{tag}: no {fault} in the log"));
    assert_eq!(num(&states[at - 1], "mode"), enabled, "{tag}: from Enabled");
    let t_fault = num(&states[at], "t_ns");
    // Pressing on the table for about 3 s before it.
    assert!(
        t_fault - num(&states[0], "t_ns") > 2_500_000_000,
        "{tag}: the fault came too soon"
    );
    let after = &states[at..];
    assert!(
        after.iter().all(|m| num(m, "mode") != enabled),
        "{tag}: enabled again"
    );
    assert!(
        after
            .iter()
            .all(|m| floats(m, "fd").iter().all(|f| *f == 0.0)),
        "{tag}: Fd not zero in the safe stop"
    );
    let within = |from_ms: u64, to_ms: u64| {
        after.iter().filter(move |m| {
            let dt = num(m, "t_ns") - t_fault;
            dt >= from_ms * 1_000_000 && dt < to_ms * 1_000_000
        })
    };
    // Held first: a geared arm under gravity does not drop at once.
    assert!(
        within(0, 250).any(|m| floats(m, "tau").iter().take(7).any(|t| *t != 0.0)),
        "{tag}: no holding torque in the safe stop"
    );
    let late: Vec<&Value> = within(350, 10_000).collect();
    assert!(
        late.len() > 100,
        "{tag}: the log ends {} ms after the fault, before the torque goes off",
        (num(after.last().unwrap(), "t_ns") - t_fault) / 1_000_000
    );
    for m in late {
        assert!(
            floats(m, "tau").iter().all(|t| *t == 0.0),
            "{tag}: torque not off on every joint: {m}"
        );
    }
}

#[test]
fn a_drive_on_the_second_bus_losing_its_heartbeat_safe_stops_all_seven_joints() {
    panda_safe_stop_over_can(
        "heartbeat7",
        &[
            "can.drive_sim_faults.heartbeat_stop_s=3.0",
            "can.drive_sim_faults.heartbeat_stop_node=7",
        ],
        "io-heartbeat",
        mbfc_protocol::fault::IO_HEARTBEAT,
        "drive 7: heartbeat lost",
    );
}

#[test]
fn an_emcy_from_the_3d_force_sensor_safe_stops_all_seven_joints() {
    panda_safe_stop_over_can(
        "emcy16",
        &[
            "can.drive_sim_faults.emcy_s=3.0",
            "can.drive_sim_faults.emcy_node=16",
            "can.drive_sim_faults.emcy_code=20480",
        ],
        "io-drive-fault",
        mbfc_protocol::fault::IO_DRIVE_FAULT,
        "EMCY",
    );
}
