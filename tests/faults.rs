//! The fault matrix, one test per row: each runs `mbfc faults --only CASE`
//! against the real processes and checks the verdict and its figures.
//! Thresholds are generous for this VM (about 5x nominal) but a missing
//! reaction fails.

mod common;

use common::{run_mbfc, scratch_dir, unique_domain};
use serde_json::Value;
use std::sync::Mutex;

/// One case at a time: each pins a real-time servo to the same CPU.
static CASES: Mutex<()> = Mutex::new(());

fn case(name: &str) -> Value {
    let _g = CASES.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("faults");
    let dir = scratch_dir(&format!("faults-{name}"));
    let set = format!("ipc.domain={d}");
    let out = run_mbfc(&[
        "faults",
        "--only",
        name,
        "--json",
        "--set",
        &set,
        "--out",
        &dir.to_string_lossy(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "{name}: no JSON ({e}):\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let r = v[0].clone();
    assert_eq!(r["case"], name);
    assert_eq!(
        r["pass"],
        true,
        "{name} failed: {}",
        serde_json::to_string_pretty(&r).unwrap()
    );
    assert!(out.status.success(), "a passing case exits 0");
    r
}

fn ms(r: &Value) -> f64 {
    r["detection_ms"].as_f64().expect("detection_ms")
}

#[test]
fn master_sigkill_mid_motion() {
    let r = case("master-kill");
    // The servo sees the command go stale 20 ms after the last one.
    assert!((15.0..=100.0).contains(&ms(&r)), "{r}");
    assert_eq!(r["lost_samples"], 0);
}

#[test]
fn master_restart_needs_an_explicit_enable() {
    case("master-restart");
}

#[test]
fn supervisor_sigkill() {
    let r = case("supervisor-kill");
    assert!(
        (90.0..=500.0).contains(&ms(&r)),
        "heartbeat timeout is 100 ms: {r}"
    );
}

#[test]
fn logger_sigkill_then_restart() {
    let r = case("logger-kill-restart");
    assert!(
        r["lost_samples"].as_u64().unwrap() > 0,
        "the gap between the two logs is reported: {r}"
    );
}

#[test]
fn logger_sigstop_two_seconds() {
    let r = case("logger-stop");
    // 2 s stopped against a 1 s buffer at 1 kHz: about a second lost, and known exactly.
    let lost = r["lost_samples"].as_u64().unwrap();
    assert!((500..=1600).contains(&lost), "{r}");
}

#[test]
fn servo_sigkill() {
    let r = case("servo-kill");
    assert!(ms(&r) <= 25.0, "5 ms nominal: {r}");
}

#[test]
fn servo_restart_after_sigkill() {
    case("servo-restart");
}

#[test]
fn nan_inf_and_huge_commands() {
    case("bad-commands");
}

#[test]
fn force_sensor_spike() {
    let r = case("sensor-spike");
    assert!(ms(&r) <= 10.0, "{r}");
}

#[test]
fn force_sensor_nan() {
    let r = case("sensor-nan");
    assert!(ms(&r) <= 10.0, "{r}");
}

#[test]
fn force_sensor_dropout() {
    let r = case("sensor-dropout");
    assert!((15.0..=100.0).contains(&ms(&r)), "20 ms stale window: {r}");
}

#[test]
fn non_passive_model_forced() {
    case("nonpassive-model");
}

#[test]
fn wrong_message_version() {
    case("wrong-version");
}

#[test]
fn bad_config() {
    case("bad-config");
}

#[test]
fn bridge_killed_at_the_slave_site() {
    let r = case("bridge-kill-slave-site");
    // The servo sees the command go stale 20 ms after the last one.
    assert!((15.0..=100.0).contains(&ms(&r)), "{r}");
}

#[test]
fn bridge_killed_at_the_master_site() {
    let r = case("bridge-kill-master-site");
    assert!((15.0..=100.0).contains(&ms(&r)), "{r}");
}

#[test]
fn two_second_network_partition() {
    let r = case("network-partition");
    assert!((15.0..=100.0).contains(&ms(&r)), "{r}");
}

#[test]
fn network_stall_that_flushes_old_commands() {
    case("network-stall-flush");
}

#[test]
fn bridge_peer_with_another_message_version() {
    case("bridge-other-version");
}

#[test]
fn unknown_case_is_refused() {
    let out = run_mbfc(&["faults", "--only", "no-such-case"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("master-kill"));
}

/// The plant faults outside the matrix, through a whole `mbfc run`.
fn run_with(set: &[&str]) -> (std::process::Output, Value) {
    let _g = CASES.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("plant");
    let dir = scratch_dir(&format!("plant-fault-{}", set[0].replace(['.', '='], "-")));
    let domain = format!("ipc.domain={d}");
    let out_s = dir.to_string_lossy().to_string();
    let mut args = vec!["run", "--set", &domain, "--out", &out_s, "--duration", "5"];
    for s in set {
        args.extend(["--set", s]);
    }
    let out = run_mbfc(&args);
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(Value::Null);
    (out, summary)
}

#[test]
fn encoder_glitch_and_stuck_sensor_stop_the_robot() {
    for (set, fault) in [
        ("faults.encoder_glitch_at_s=1.0", "joint-speed"),
        ("faults.force_stuck_at_s=1.0", "sensor-stale"),
    ] {
        let (out, summary) = run_with(&[set]);
        assert!(
            !out.status.success(),
            "{set}: the run should stop on the fault"
        );
        assert!(
            summary["failures"].to_string().contains(fault),
            "{set}: {summary}"
        );
        assert!(
            summary["timing"]["faults"].to_string().contains(fault),
            "{set}: {summary}"
        );
    }
}

#[test]
fn a_ten_times_stiffer_wall_and_saturated_drives_keep_the_loop_passive() {
    // Passivity holds against any environment: when the wall stiffens tenfold
    // in contact the model-based loop bounces once or twice and settles (no
    // limit cycle, no energy generated, force tracked again).
    let (out, summary) = run_with(&[
        "faults.wall_stiffness_at_s=3.0",
        "faults.wall_stiffness_n_per_m=7e5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let f = &summary["figures"];
    assert!(f["contact_breaks_after_1s"].as_u64().unwrap() <= 3, "{f}");
    assert!(f["energy_min_j"].as_f64().unwrap() >= -1e-3, "{f}");
    assert!(f["steady_error_pct"].as_f64().unwrap().abs() < 2.0, "{f}");
    // Drives saturated at 0.5 N m cannot push the 6.5 N asked for; the robot
    // presses with what it has, no limit trips, and the supervisor's
    // passivity floor is never reached.
    let (out, summary) = run_with(&[
        "faults.torque_saturation_at_s=0.5",
        "faults.torque_saturation_nm=0.5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let f = &summary["figures"];
    assert!(
        f["fe_steady_n"].as_f64().unwrap() < 0.5 * f["fd_steady_n"].as_f64().unwrap(),
        "{f}"
    );
    assert!(f["energy_min_j"].as_f64().unwrap() > -0.05, "{f}");
}
