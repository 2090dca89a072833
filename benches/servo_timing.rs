//! The servo's timing against the machine's floor, back to back in one run:
//! `mbfc bench loop-baseline` (a bare clock_nanosleep loop with the servo's
//! exact RT settings), then `mbfc servo --standalone` for as long, with a
//! subscriber process attached. Prints lateness, compute and period
//! percentiles and the servo/floor ratios.
//!
//! `cargo bench --bench servo_timing` (MBFC_BENCH_SECONDS, default 30 each).
//! Targets: servo lateness p99 ≤ 1.1× the baseline's; skipped periods ≤ the
//! baseline's + 1 per 10⁵ cycles; compute p99.9 ≤ 20 µs with the sim plant.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{mbfc_bin, scratch_dir, spawn, unique_domain};
use serde_json::Value;
use std::process::Command;
use std::time::Duration;

fn us(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN) / 1000.0
}

fn main() {
    let seconds: f64 = std::env::var("MBFC_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(30.0);
    let dir = scratch_dir("bench-servo-timing");
    let bin = mbfc_bin();
    let domain = unique_domain("bench");
    let set = format!("ipc.domain={domain}");
    let secs = seconds.to_string();

    let out = Command::new(bin)
        .args([
            "bench",
            "loop-baseline",
            "--config",
            "config/sim.toml",
            "--duration",
            &secs,
            "--json",
        ])
        .current_dir(common::workspace_root())
        .output()
        .expect("run loop-baseline");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let base: Value = serde_json::from_slice(&out.stdout).expect("baseline JSON");

    let timing = dir.join("servo-timing.json");
    let timing_s = timing.to_string_lossy().to_string();
    let mut servo = spawn(
        &[
            "servo",
            "--config",
            "config/sim.toml",
            "--set",
            &set,
            "--standalone",
            "--duration",
            &secs,
            "--timing-json",
            &timing_s,
        ],
        &dir.join("servo.log"),
    );
    std::thread::sleep(Duration::from_millis(300));
    let _echo = spawn(
        &[
            "topic",
            "echo",
            "/servo/state",
            "--set",
            &set,
            "--summary",
            "--duration",
            &secs,
        ],
        &dir.join("echo.log"),
    );
    let status = servo
        .wait_timeout(Duration::from_secs_f64(seconds + 30.0))
        .expect("servo finishes");
    assert!(status.success(), "{}", servo.log_text());
    let srv: Value = serde_json::from_str(&std::fs::read_to_string(&timing).unwrap()).unwrap();

    println!(
        "servo vs loop-baseline, {seconds} s each at 1 kHz (µs); rt = {}",
        srv["rt"]
    );
    println!(
        "{:<22} {:>12} {:>12} {:>8}",
        "", "baseline", "servo", "ratio"
    );
    for (key, label) in [
        ("lateness_ns", "lateness"),
        ("period_ns", "period"),
        ("compute_ns", "compute"),
    ] {
        for p in ["p50", "p90", "p99", "p999", "max"] {
            let (b, s) = (us(&base[key][p]), us(&srv[key][p]));
            println!(
                "{:<22} {:>12.1} {:>12.1} {:>8.2}",
                format!("{label} {p}"),
                b,
                s,
                s / b
            );
        }
    }
    let (bc, sc) = (
        base["cycles"].as_u64().unwrap_or(0),
        srv["cycles"].as_u64().unwrap_or(0),
    );
    let (bs, ss) = (
        base["skipped_periods"].as_u64().unwrap_or(0),
        srv["skipped_periods"].as_u64().unwrap_or(0),
    );
    println!("{:<22} {:>12} {:>12}", "cycles", bc, sc);
    println!(
        "{:<22} {:>12} {:>12}   (per 10^5 cycles: {:.1} vs {:.1})",
        "skipped periods",
        bs,
        ss,
        bs as f64 * 1e5 / bc.max(1) as f64,
        ss as f64 * 1e5 / sc.max(1) as f64
    );
    println!(
        "{:<22} {:>12} {:>12}",
        "overruns", base["overruns"], srv["overruns"]
    );
    println!(
        "servo: allocations after start {}, pool blocks {}, minor faults {}",
        srv["allocations_after_start"],
        srv["pool_allocations_after_start"],
        srv["minor_faults_after_start"]
    );
    let ratio = us(&srv["lateness_ns"]["p99"]) / us(&base["lateness_ns"]["p99"]);
    println!(
        "lateness p99 servo/baseline = {ratio:.2} (target ≤ 1.1); compute p99.9 = {:.1} µs (target ≤ 20)",
        us(&srv["compute_ns"]["p999"])
    );
}
