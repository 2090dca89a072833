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
    what_if_opens_in_the_python_reader(&log, &what_if, n);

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

/// The what-if MCAP read by the Python `mcap` reader (tests/mcap_check.py,
/// which refuses damage itself): both torque series, one state each per
/// cycle; the logged one is the run's own log's, the replayed one differs.
fn what_if_opens_in_the_python_reader(log: &Path, what_if: &Path, cycles: u64) {
    // Each state's (seq, τ over its joints).
    let torques = |c: &serde_json::Value, topic: &str| -> Vec<(u64, Vec<f64>)> {
        c["channels"][topic]["messages"]
            .as_array()
            .unwrap_or_else(|| panic!("{topic} not in {}", what_if.display()))
            .iter()
            .map(|m| {
                let dof = m["dof"].as_u64().expect("dof") as usize;
                let tau = m["tau"].as_array().expect("tau")[..dof]
                    .iter()
                    .map(|t| t.as_f64().expect("a number"))
                    .collect();
                (m["seq"].as_u64().expect("seq"), tau)
            })
            .collect()
    };
    let c = common::mcap_check_with(what_if, &[], &["/servo/state", "/replay/servo/state"]);
    assert_eq!(c["complete"], true, "{}", c["error"]);
    for topic in ["/servo/state", "/replay/servo/state"] {
        let ch = &c["channels"][topic];
        // Log times are the run's Unix times (t_ns + the logger's offset),
        // rising: Foxglove plays both series as the run happened.
        assert_eq!(ch["log_time_mismatch"], 0, "{topic}: {ch}");
        assert_eq!(ch["log_time_backwards"], 0, "{topic}: {ch}");
        let first = ch["first_log_time"].as_u64().expect("a log time");
        assert!(
            first > 1_600_000_000_000_000_000,
            "{topic}: {first} is not a date"
        );
    }
    let logged = torques(&c, "/servo/state");
    let replayed = torques(&c, "/replay/servo/state");
    // The logged series is the run's log, every state of it.
    let original = common::mcap_check_with(log, &[], &["/servo/state"]);
    assert_eq!(logged, torques(&original, "/servo/state"));
    assert_eq!(replayed.len() as u64, cycles);
    let by_seq: std::collections::HashMap<u64, &Vec<f64>> =
        logged.iter().map(|(seq, tau)| (*seq, tau)).collect();
    let differing = replayed
        .iter()
        .filter(|(seq, tau)| by_seq.get(seq).expect("a replayed cycle is a logged one") != &tau)
        .count();
    assert!(
        differing as u64 > cycles / 2,
        "kv 30 → 15: {differing} of {cycles} torques differ"
    );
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
    assert_eq!(out.trim(), "identical, 3745 cycles", "{err}");
}

/// The figures a "replayed  controller …:" line of `mbfc replay --set`
/// prints: (steady error %, Fd free motion N, Fd peak N, contact breaks).
fn replayed_figures(out: &str) -> (f64, f64, f64, u64) {
    let line = out
        .lines()
        .find(|l| l.trim_start().starts_with("replayed  controller"))
        .unwrap_or_else(|| panic!("no replayed figures in: {out}"));
    // The number after `key` (its unit is the next word).
    let after = |key: &str| -> f64 {
        let at = line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len();
        let word = line[at..].split_whitespace().next().expect("a value");
        word.trim_end_matches(',').parse().expect("a number")
    };
    (
        after("steady error "),
        after("Fd free motion "),
        after("Fd peak "),
        after("contact breaks ") as u64,
    )
}

/// `mbfc experiment telerobotic --json ARGS`'s first controller:
/// the same four figures.
fn experiment_figures(args: &[&str]) -> (f64, f64, f64, u64) {
    let mut all = vec!["experiment", "telerobotic", "--json"];
    all.extend(args);
    let o = run_mbfc(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let r = &v[0];
    let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    (
        f("steady_error_pct"),
        f("fd_free_motion_n"),
        f("fd_peak_accel_n"),
        r["contact_breaks_after_1s"].as_u64().expect("breaks"),
    )
}

/// Closed loop with a change is the real "what if" of a simulated run: the
/// plant answers the new torques and the master's coupling the new motion,
/// so the replayed run's figures are those of the offline experiment with
/// the same change. A gain (kv 30 → 15: small moves) and another
/// controller (P, Kp = 1: the friction error of ~15 % the model hides);
/// the logged run's own figures (matched, kv 30) are far from the latter,
/// so a replay that ignored the change fails it.
#[test]
fn closed_loop_what_if_gives_the_offline_experiments_figures_for_the_same_change() {
    // The experiment's profile: impact at ~1.4 s, then the steady window.
    let log = run("what-if", "12", &[]);
    let changes: [(&str, &[&str]); 2] = [
        ("control.kv=15", &["--set", "control.kv=15"]),
        ("control.controller=p1", &["--controller", "p1"]),
    ];
    for (set, experiment_args) in changes {
        let out_file = log.with_file_name(format!("{}.mcap", set.replace('=', "-")));
        let out_s = out_file.to_string_lossy().to_string();
        let (code, out, err) = replay(&log, &["--closed-loop", "--set", set, "--out", &out_s]);
        assert_eq!(code, 0, "{out}{err}");
        let (err_pct, free, peak, breaks) = replayed_figures(&out);
        let (x_err_pct, x_free, x_peak, x_breaks) = experiment_figures(experiment_args);
        // The bands' tolerance (docs/plant.md): the steady error to half a
        // percentage point, the free-motion and peak Fd to 10 %; the
        // online run's wake-up jitter and its 1 ms command path are what
        // the experiment does not have.
        assert!(
            (err_pct - x_err_pct).abs() < 0.5,
            "{set}: steady error {err_pct} % vs {x_err_pct} %\n{out}"
        );
        assert!(
            (free - x_free).abs() < 0.1 * x_free,
            "{set}: Fd free motion {free} vs {x_free}\n{out}"
        );
        assert!(
            (peak - x_peak).abs() < 0.1 * x_peak,
            "{set}: Fd peak {peak} vs {x_peak}\n{out}"
        );
        assert_eq!(breaks, x_breaks, "{set}: contact breaks\n{out}");
    }
}

/// Reads a log's ServoStates with the Python `mcap` reader and counts, of
/// each state's q, q̇ and Fe (its first dof / task_dim values) and of its
/// torques, the values an f32 does not hold whole.
const F32_CHECK: &str = r#"
import json, struct, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

def whole_in_f32(v):
    return v != v or struct.unpack("<f", struct.pack("<f", v))[0] == v

counts = {"states": 0, "readings": 0, "readings_not_f32": 0, "tau": 0, "tau_not_f32": 0}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _, _, _, m in reader.iter_decoded_messages(topics=["/servo/state"]):
        counts["states"] += 1
        for field, n in (("q", m.dof), ("qd", m.dof), ("fe", m.task_dim)):
            for v in list(getattr(m, field))[:n]:
                counts["readings"] += 1
                counts["readings_not_f32"] += not whole_in_f32(v)
        for v in list(m.tau)[: m.dof]:
            counts["tau"] += 1
            counts["tau_not_f32"] += not whole_in_f32(v)
print(json.dumps(counts))
"#;

/// The robot I/O reads f32s (`mbfc_io::Readings`), so the default log's
/// `float`s hold the readings whole. A log with every float a `double`
/// shows it: in the Python reader each of its readings is an f32 while its
/// torques (computed in f64) are not, and it replays to the bit too.
#[test]
fn the_readings_are_f32s_so_a_float_holds_them_whole() {
    let log = run("f64-floats", "2", &["--set", "logger.floats=\"f64\""]);
    let mut cmd = common::venv::python_command();
    cmd.args(["-c", F32_CHECK]).arg(&log);
    let c = common::python_json(cmd, "the f32 check");
    let count = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{k} in {c}"));
    assert!(count("states") > 1900, "{c}");
    // 2 joints and 2 force axes a state (the shutdown state has none).
    assert!(count("readings") >= (count("states") - 1) * 6, "{c}");
    assert_eq!(count("readings_not_f32"), 0, "{c}");
    // The doubles are doubles: most torques need more than an f32.
    assert!(count("tau_not_f32") > count("tau") / 2, "{c}");
    replays_identically(&log, 1900);
}
