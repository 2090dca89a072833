//! The fault matrix, one test per row: each runs `mbfc faults --only CASE`
//! against the real processes and checks the verdict and its figures.
//! Thresholds are generous for this VM (about 5x nominal) but a missing
//! reaction fails.

use mbfc_system_tests::{mbfc_bin, run_mbfc, scratch_dir, unique_domain};
use serde_json::Value;
use std::sync::Mutex;

/// One case at a time: each pins a real-time servo to the same CPU.
static CASES: Mutex<()> = Mutex::new(());

fn case(name: &str) -> Value {
    let _ = mbfc_bin();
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
fn unknown_case_is_refused() {
    let out = run_mbfc(&["faults", "--only", "no-such-case"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("master-kill"));
}
