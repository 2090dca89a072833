//! `mbfc replay`: a run's log stepped through the servo's core again gives
//! back every output to the bit; a damaged log is damaged, not a
//! divergence; an incident kept in the repository stays a regression test.

mod common;

use common::{run_mbfc, scratch_dir, unique_domain};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// One servo at a time: each pins a real-time thread to the same CPU.
static RUNS: Mutex<()> = Mutex::new(());

/// `mbfc run` for `duration` s with `extra`; the run folder's log.
fn run(name: &str, duration: &str, extra: &[&str]) -> PathBuf {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain(name);
    let dir = scratch_dir(&format!("replay-{name}"));
    let out = dir.join("run");
    let set = format!("ipc.domain={d}");
    let out_s = out.to_string_lossy().to_string();
    let mut args = vec![
        "run",
        "--set",
        &set,
        "--out",
        &out_s,
        "--duration",
        duration,
    ];
    args.extend(extra);
    let o = run_mbfc(&args);
    // A two-site run's folder has both sites': the servo's is the slave's.
    let log = [out.join("log.mcap"), out.join("slave/log.mcap")]
        .into_iter()
        .find(|p| p.exists())
        .unwrap_or_else(|| out.join("log.mcap"));
    assert!(
        log.exists(),
        "no log: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    log
}

fn replay(log: &Path, extra: &[&str]) -> (i32, String, String) {
    let log_s = log.to_string_lossy().to_string();
    let mut args = vec!["replay", &log_s];
    args.extend(extra);
    let o = run_mbfc(&args);
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// "identical, N cycles": N.
fn identical_cycles(stdout: &str) -> Option<u64> {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("identical, "))
        .and_then(|l| l.strip_suffix(" cycles"))
        .and_then(|n| n.parse().ok())
}

#[test]
fn the_default_run_replays_identically_and_a_flipped_bit_is_damage() {
    let log = run("default", "2", &[]);
    let (code, out, err) = replay(&log, &[]);
    assert_eq!(code, 0, "{out}{err}");
    let n = identical_cycles(&out).unwrap_or_else(|| panic!("{out}"));
    assert!(n > 1900, "{n} cycles of a 2 s run");
    // Closed loop: the plant simulator re-run with the core, states included.
    let (code, out, err) = replay(&log, &["--closed-loop"]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(
        out.trim(),
        format!("identical, {n} cycles, closed loop (states included)")
    );

    // Closed loop with the gain it had: the master's coupling re-run on the
    // replayed states gives back the run, every cycle.
    let same = log.with_file_name("same.mcap");
    let same_s = same.to_string_lossy().to_string();
    let (code, out, err) = replay(
        &log,
        &["--closed-loop", "--set", "control.kv=30", "--out", &same_s],
    );
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains(&format!("{n} cycles; 0 differ")), "{out}");
    assert!(
        out.contains("coupling re-run on the replayed states for "),
        "{out}"
    );
    assert!(!out.contains("for 0 of the commands"), "{out}");

    // The same log with a changed gain: open loop, said so, outputs differ.
    let what_if = log.with_file_name("what-if.mcap");
    let w = what_if.to_string_lossy().to_string();
    let (code, out, err) = replay(&log, &["--set", "control.kv=15", "--out", &w]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("open loop"), "{out}");
    let differ: u64 = out
        .lines()
        .find_map(|l| l.split_once(" cycles; "))
        .and_then(|(_, rest)| rest.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("{out}"));
    assert!(differ > n / 2, "kv 30 → 15 changes most cycles: {out}");
    assert!(out.contains("logged") && out.contains("replayed"), "{out}");
    // The what-if file is a log too: its logged series replays identically.
    let (code, out, err) = replay(&what_if, &[]);
    assert_eq!((code, identical_cycles(&out)), (0, Some(n)), "{out}{err}");

    // One flipped bit in a data chunk: damaged (exit 3), never a divergence.
    let mut bytes = std::fs::read(&log).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x04;
    let flipped = log.with_file_name("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();
    let (code, out, err) = replay(&flipped, &[]);
    assert_eq!(code, 3, "{out}{err}");
    assert!(out.starts_with("damaged"), "{out}");
    assert!(!out.contains("differs"), "{out}");
    assert!(err.contains("CRC"), "{err}");
}

/// Open and closed loop both identical, over at least `min` cycles.
fn replays_identically(log: &Path, min: u64) {
    let (code, out, err) = replay(log, &[]);
    assert_eq!(code, 0, "{out}{err}");
    let n = identical_cycles(&out).unwrap_or_else(|| panic!("{out}"));
    assert!(n >= min, "{n} cycles: {out}");
    let (code, out, err) = replay(log, &["--closed-loop"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.starts_with(&format!("identical, {n} cycles, closed loop")),
        "{out}"
    );
}

#[test]
fn a_run_with_injected_faults_and_late_wake_ups_replays_identically() {
    let log = run(
        "faults",
        "2.5",
        &[
            "--set",
            "faults.force_spike_at_s=1.8",
            "--set",
            "faults.servo_late_wakeup_at_s=[0.5,1.0,1.2]",
        ],
    );
    replays_identically(&log, 1500);
}

/// 20 late wake-ups (3.5 ms each): the cycles that follow cover the
/// skipped periods, and closed loop the plant is stepped over them alike.
#[test]
fn twenty_late_wake_ups_replay_to_identical_states_in_closed_loop() {
    let at: Vec<String> = (1..=20).map(|k| format!("{:.1}", 0.1 * k as f64)).collect();
    let set = format!("faults.servo_late_wakeup_at_s=[{}]", at.join(","));
    let log = run("late", "2.5", &["--set", &set]);
    replays_identically(&log, 2300);
}

#[test]
fn a_two_site_run_with_tdpa_at_100_ms_replays_identically() {
    let master = unique_domain("replay-master");
    let set = format!("bridge.master_domain={master}");
    let log = run(
        "remote",
        "3",
        &[
            "--config",
            "config/remote.toml",
            "--set",
            &set,
            "--set",
            "network.round_trip_ms=100",
        ],
    );
    assert!(log.ends_with("slave/log.mcap"), "{}", log.display());
    replays_identically(&log, 2800);
}

#[test]
fn a_panda_run_replays_identically() {
    let log = run("panda", "2", &["--config", "config/panda.toml"]);
    replays_identically(&log, 1900);
}

/// Over the emulated CAN bus: open loop identical; closed loop refused
/// (the drives, not the simulator, were the robot).
#[test]
fn a_run_over_the_emulated_can_bus_replays_identically_open_loop() {
    let log = run("can", "2", &["--config", "config/can-emulated.toml"]);
    let (code, out, err) = replay(&log, &[]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(identical_cycles(&out).is_some_and(|n| n > 1900), "{out}");
    let (code, _, err) = replay(&log, &["--closed-loop"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("servo.backend"), "{err}");
}

/// A 3.4 s run kept in the repository (under 800 kB): the wall's stiffness
/// changes at 2.5 s (3 contact breaks after 1 s in contact), a 500 N spike
/// at 3.2 s faults the servo (force-limit, safe stop), two late wake-ups
/// (0.5 s, 2.7 s) skip periods. Made by
/// `mbfc run --duration 3.4 --set faults.wall_stiffness_at_s=2.5
/// --set faults.force_spike_at_s=3.2 --set 'faults.servo_late_wakeup_at_s=[0.5,2.7]'`.
/// A change to the core that changes what it did in this incident fails
/// here, naming the first cycle and field: if the change is meant, make the
/// log again with the command above and say so in the commit.
#[test]
fn the_kept_incident_log_still_replays_to_the_bit() {
    let log = common::workspace_root().join("tests/data/incident-contact-breaks-force-limit.mcap");
    assert!(std::fs::metadata(&log).unwrap().len() < 1 << 20);
    let (code, out, err) = replay(&log, &["--check"]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(out.trim(), "identical, 3242 cycles", "{err}");
}
