//! The servo as a real process on iceoryx2, driven and watched from the test
//! process (standing in for supervisor and master) or from other processes:
//! what needs the process (ports, the real-time thread, signals, its timer).
//! The fault policy itself (stale and rejected commands, the heartbeat, the
//! limits, the period) is `ServoCore`'s, tested cycle by cycle in
//! services/servo/src/core.rs; `mbfc faults` (tests/faults.rs) runs each
//! against the whole system once.

mod common;

use common::harness::Harness;
use common::{run_mbfc, scratch_dir, spawn, unique_domain};
use mbfc_protocol::{ModeRequest, ServoMode, ServoState};
use mbfc_system::Proc;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A servo in its own domain. The wall is taken away so that the forces
/// these tests command never end in an impact (that is tested elsewhere).
fn servo(domain: &str, dir: &Path, extra: &[&str]) -> (Proc, PathBuf) {
    let timing = dir.join("timing.json");
    let set = format!("ipc.domain={domain}");
    let mut args = vec![
        "servo",
        "--config",
        "config/sim.toml",
        "--set",
        &set,
        "--set",
        "wall.enabled=false",
    ];
    let timing_arg = timing.to_string_lossy().to_string();
    args.extend(["--timing-json", &timing_arg]);
    args.extend(extra);
    (spawn(&args, &dir.join("servo.log")), timing)
}

/// Wait until the servo publishes (the harness must exist before it starts,
/// so its ports are connected before the servo's warm-up ends).
fn wait_for_states(h: &mut Harness, servo: &Proc) -> Vec<ServoState> {
    let start = Instant::now();
    loop {
        h.heartbeat();
        let s = h.states();
        if !s.is_empty() {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "servo never published:\n{}",
            servo.log_text()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn timing_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("timing JSON parses")
}

#[test]
fn a_subscriber_process_sees_every_seq_in_order() {
    let d = unique_domain("seq");
    let dir = scratch_dir("servo-seq");
    let (mut s, _) = servo(&d, &dir, &["--standalone", "--duration", "5"]);
    std::thread::sleep(Duration::from_millis(800));
    let set = format!("ipc.domain={d}");
    let out = run_mbfc(&[
        "topic",
        "echo",
        "/servo/state",
        "--set",
        &set,
        "--summary",
        "--duration",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    assert!(summary["received"].as_u64().unwrap() > 2000, "{summary}");
    assert_eq!(summary["gaps"], 0, "{summary}");
    assert_eq!(summary["out_of_order"], 0, "{summary}");
    let last = summary["last_seq"].as_u64().unwrap();
    let first = summary["first_seq"].as_u64().unwrap();
    assert_eq!(last - first + 1, summary["received"].as_u64().unwrap());
    assert!(
        s.wait_timeout(Duration::from_secs(10))
            .expect("servo exits")
            .success()
    );
}

#[test]
fn rt_thread_allocates_nothing_and_faults_no_pages_after_warmup() {
    let d = unique_domain("alloc");
    let dir = scratch_dir("servo-alloc");
    // Every port the servo reads has a live publisher before it starts.
    let mut h = Harness::new(&d);
    let (mut s, timing) = servo(&d, &dir, &["--duration", "4"]);
    wait_for_states(&mut h, &s);
    h.request(ModeRequest::Enable, 0);
    let states = h.run_for(3000, |h, k| {
        h.heartbeat();
        // Commands, some stale gaps and rejections: every path of the loop runs.
        if k % 700 < 500 {
            h.force((k as f64 / 150.0).sin(), 0.3 * (k as f64 / 90.0).cos());
        }
        if k % 997 == 0 {
            h.force(f64::NAN, 0.0);
        }
    });
    assert!(
        s.wait_timeout(Duration::from_secs(10))
            .expect("servo exits")
            .success()
    );
    assert!(states.iter().any(|st| st.mode == ServoMode::Enabled as u8));
    let j = timing_json(&timing);
    assert!(j["cycles"].as_u64().unwrap() > 3000, "{j}");
    assert_eq!(
        j["allocations_after_start"], 0,
        "system allocations in the RT thread: {j}"
    );
    assert_eq!(
        j["minor_faults_after_start"], 0,
        "page faults in the RT thread: {j}"
    );
    assert!(j["commands_rejected"].as_u64().unwrap() >= 2, "{j}");
    assert!(j["commands_stale"].as_u64().unwrap() >= 2, "{j}");
}

#[test]
fn sigterm_turns_torque_off_and_writes_the_timing_file() {
    let d = unique_domain("term");
    let dir = scratch_dir("servo-term");
    let mut h = Harness::new(&d);
    let (mut s, timing) = servo(&d, &dir, &["--standalone"]);
    wait_for_states(&mut h, &s);
    std::thread::sleep(Duration::from_millis(1500));
    s.signal(libc::SIGTERM);
    let status = s
        .wait_timeout(Duration::from_secs(10))
        .expect("exits after SIGTERM");
    assert!(
        status.success(),
        "exit status {status:?}:\n{}",
        s.log_text()
    );
    let j = timing_json(&timing);
    assert!(j["cycles"].as_u64().unwrap() > 1000);
    for key in ["lateness_ns", "compute_ns", "period_ns"] {
        for p in ["p50", "p90", "p99", "p999", "max"] {
            assert!(j[key][p].is_u64(), "{key}.{p} missing: {j}");
        }
    }
    for key in [
        "skipped_periods",
        "overruns",
        "allocations_after_start",
        "minor_faults_after_start",
        "commands_rejected",
        "commands_stale",
    ] {
        assert!(j[key].is_u64(), "{key} missing: {j}");
    }
    assert!(j["rt"]["policy"].is_string() && j["rt"]["mlocked"].is_boolean());
    // The last state it published says torque off.
    let last = h.states().into_iter().last().expect("final state");
    assert_eq!(last.mode, ServoMode::Off as u8);
}

#[test]
fn a_subscriber_of_another_message_version_is_refused_with_both_type_names() {
    let d = unique_domain("ver");
    let dir = scratch_dir("servo-ver");
    let mut h = Harness::new(&d);
    let (_s, _) = servo(&d, &dir, &["--standalone", "--duration", "4"]);
    wait_for_states(&mut h, &_s);
    let set = format!("ipc.domain={d}");
    let out = run_mbfc(&[
        "topic",
        "echo",
        "/servo/state",
        "--set",
        &set,
        "--next-version",
        "--count",
        "1",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("mbfc::ServoState.v4") && err.contains("mbfc::ServoState.v5"),
        "{err}"
    );
    // The servo is unaffected.
    let before = h.states().last().map_or(0, |s| s.seq);
    std::thread::sleep(Duration::from_millis(300));
    assert!(h.states().last().expect("still publishing").seq > before + 100);
}

#[test]
fn a_stopped_subscriber_never_blocks_the_servo() {
    let d = unique_domain("stop");
    let dir = scratch_dir("servo-sigstop");
    let mut h = Harness::new(&d);
    let (mut s, timing) = servo(&d, &dir, &["--standalone", "--duration", "6"]);
    wait_for_states(&mut h, &s);
    let set = format!("ipc.domain={d}");
    let echo = spawn(
        &[
            "topic",
            "echo",
            "/servo/state",
            "--set",
            &set,
            "--summary",
            "--duration",
            "5",
        ],
        &dir.join("echo.log"),
    );
    std::thread::sleep(Duration::from_millis(500));
    echo.signal(libc::SIGSTOP);
    // Two seconds stopped: twice its 1 s buffer.
    let during = h.run_for(2000, |_, _| {});
    echo.signal(libc::SIGCONT);
    let seqs: Vec<u64> = during.iter().map(|st| st.seq).collect();
    assert!(
        seqs.len() > 1500,
        "servo published only {} states while a subscriber was stopped",
        seqs.len()
    );
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "this subscriber lost samples"
    );
    assert!(
        s.wait_timeout(Duration::from_secs(10))
            .expect("servo exits")
            .success()
    );
    let j = timing_json(&timing);
    assert_eq!(j["publish_errors"], 0, "{j}");
}

/// On a domain where nothing runs, `topic echo` gives up after its wait and
/// says what it waited for, instead of waiting forever.
#[test]
fn topic_echo_on_an_empty_domain_gives_up_naming_the_topic_and_domain() {
    let d = unique_domain("empty");
    let set = format!("ipc.domain={d}");
    let t0 = Instant::now();
    let out = run_mbfc(&[
        "topic",
        "echo",
        "/supervisor/status",
        "--set",
        &set,
        "--wait",
        "1",
    ]);
    let took = t0.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("/supervisor/status") && err.contains(&d) && err.contains("within 1 s"),
        "{err}"
    );
    assert!(err.contains("nothing publishes it"), "{err}");
    assert!(took < Duration::from_secs(10), "took {took:?}");
    // The default wait is bounded too.
    let t0 = Instant::now();
    let out = run_mbfc(&["topic", "echo", "/servo/state", "--set", &set]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("within 5 s"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(t0.elapsed() < Duration::from_secs(30));
}

/// Issue 12: the simulated plant advances by the periods that really
/// passed. Twenty injected late wake-ups of 3.5 ms each skip three periods
/// each (60 in all, plus whatever this VM adds); a plant that took one tick
/// per cycle run would end 60 ms behind the wall clock.
#[test]
fn injected_late_wake_ups_keep_plant_time_within_a_period_of_wall_time() {
    let d = unique_domain("late");
    let dir = scratch_dir("servo-late");
    let times: Vec<String> = (0..20)
        .map(|k| format!("{:.2}", 0.6 + 0.1 * k as f64))
        .collect();
    let at = format!("faults.servo_late_wakeup_at_s=[{}]", times.join(","));
    let (mut s, timing) = servo(
        &d,
        &dir,
        &[
            "--standalone",
            "--duration",
            "3",
            "--set",
            &at,
            "--set",
            "faults.servo_late_wakeup_ms=3.5",
            "--set",
            "servo.standalone_fd=[-2.0, 0.0, 0.0]",
        ],
    );
    let status = s
        .wait_timeout(Duration::from_secs(15))
        .expect("servo exits");
    assert!(status.success(), "{}", s.log_text());
    let j = timing_json(&timing);
    let skipped = j["skipped_periods"].as_u64().unwrap();
    assert!(skipped >= 60, "the late wake-ups skipped periods: {j}");
    let period = 1_000_000;
    let lag = &j["sample_lag"];
    let (min, max) = (
        lag["min_ns"].as_i64().unwrap(),
        lag["max_ns"].as_i64().unwrap(),
    );
    assert!(
        min > -period && max < period,
        "plant time left wall time by more than a period ({skipped} skipped): {lag}"
    );
    // 3.5 ms is no stall: the servo stayed enabled, under force control.
    assert_eq!(j["final_mode"], "enabled", "{j}");
    assert_eq!(j["faults"].as_array().unwrap().len(), 0, "{j}");
}
