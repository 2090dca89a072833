//! The fault matrix, one test per row: each runs `mbfc faults --only CASE`
//! against the real processes and checks the verdict and its figures.
//! Thresholds are generous for this VM (about 5x nominal) but a missing
//! reaction fails.

mod common;

use common::{mcap_check_with, run_mbfc, scratch_dir, unique_domain};
use mbfc_protocol::{ModeRequest, PeerState, ServoMode, SystemState, flag};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// One case at a time: each pins a real-time servo to the same CPU.
static CASES: Mutex<()> = Mutex::new(());

fn case(name: &str) -> Value {
    case_then(name, |_| {})
}

/// [`case`], with `observe` looking at the case's folder (its MCAP) before
/// the verdict is checked: the case passes only if what the independent
/// reader finds in the log agrees.
fn case_then(name: &str, observe: impl FnOnce(&Path)) -> Value {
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
    observe(&dir.join(name));
    assert_eq!(
        r["pass"],
        true,
        "{name} failed: {}",
        serde_json::to_string_pretty(&r).unwrap()
    );
    assert!(out.status.success(), "a passing case exits 0");
    r
}

/// The messages of `topics` in `mcap`, decoded by tests/mcap_check.py (the
/// Python `mcap` reader; it refuses a damaged file itself), the file finished.
fn logged(mcap: &Path, topics: &[&str]) -> Value {
    let c = mcap_check_with(mcap, &[], topics);
    assert_eq!(c["complete"], true, "{}: {}", mcap.display(), c["error"]);
    c
}

fn messages<'a>(c: &'a Value, topic: &str) -> &'a [Value] {
    c["channels"][topic]["messages"]
        .as_array()
        .map_or(&[][..], Vec::as_slice)
}

fn num(m: &Value, key: &str) -> u64 {
    m[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {m}"))
}

/// The supervisor's states as logged, each change once: (t_ns, state, reason).
fn state_changes(c: &Value) -> Vec<(u64, u64, String)> {
    let mut out: Vec<(u64, u64, String)> = Vec::new();
    for m in messages(c, "/supervisor/status") {
        let st = num(m, "state");
        if out.last().is_none_or(|l| l.1 != st) {
            out.push((
                num(m, "t_ns"),
                st,
                m["reason"].as_str().unwrap_or("").to_string(),
            ));
        }
    }
    out
}

/// Every entry into Enabled in the log followed an operator's Enable
/// logged after the previous one (nothing enables by itself); how many.
fn enables_each_asked_for(c: &Value) -> usize {
    let enabled = SystemState::Enabled as u64;
    let asks: Vec<u64> = messages(c, "/operator/command")
        .iter()
        .filter(|m| num(m, "request") == ModeRequest::Enable as u64)
        .map(|m| num(m, "t_ns"))
        .collect();
    let entries: Vec<u64> = state_changes(c)
        .into_iter()
        .filter(|s| s.1 == enabled)
        .map(|s| s.0)
        .collect();
    let mut after = 0;
    for t in &entries {
        assert!(
            asks.iter().any(|a| *a > after && a <= t),
            "Enabled at {t} ns with no operator Enable since {after} ns: enables {asks:?}, entries {entries:?}"
        );
        after = *t;
    }
    entries.len()
}

fn mode_changes(states: &[Value]) -> Vec<u64> {
    let mut out: Vec<u64> = Vec::new();
    for m in states {
        let mode = num(m, "mode");
        if out.last() != Some(&mode) {
            out.push(mode);
        }
    }
    out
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
    case_then("master-restart", |dir| {
        let c = logged(
            &dir.join("log.mcap"),
            &["/supervisor/status", "/operator/command"],
        );
        // The first enable, then the one after the restart: each asked for.
        assert_eq!(enables_each_asked_for(&c), 2, "{:?}", state_changes(&c));
        let changes: Vec<u64> = state_changes(&c).iter().map(|s| s.1).collect();
        let (standby, enabled) = (SystemState::Standby as u64, SystemState::Enabled as u64);
        assert!(
            changes.windows(3).any(|w| w == [enabled, standby, enabled]),
            "disabled for the lost master, then enabled: {changes:?}"
        );
    });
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
    // 5 ms nominal (the supervisor's deadline on the servo's state); 50 ms
    // (10x) leaves room for this VM's hypervisor stalls and still fails a
    // detection left to the 100 ms heartbeat timeout.
    assert!(ms(&r) <= 50.0, "5 ms nominal: {r}");
}

#[test]
fn servo_restart_after_sigkill() {
    case_then("servo-restart", |dir| {
        let c = logged(&dir.join("log.mcap"), &["/servo/state"]);
        let states = messages(&c, "/servo/state");
        // The second servo's states start again at seq 0 and reach Enabled.
        let restart = states
            .windows(2)
            .position(|w| num(&w[1], "seq") < num(&w[0], "seq"))
            .expect("a second servo in the log")
            + 1;
        assert_eq!(num(&states[restart], "seq"), 0);
        assert!(
            mode_changes(&states[restart..]).contains(&(ServoMode::Enabled as u64)),
            "the restarted servo never enabled: {:?}",
            mode_changes(&states[restart..])
        );
    });
}

#[test]
fn nan_inf_and_huge_commands() {
    case_then("bad-commands", |dir| {
        let c = logged(&dir.join("log.mcap"), &["/servo/state"]);
        let states = messages(&c, "/servo/state");
        // All three refused and counted, none applied, the robot enabled throughout.
        let rejected = states.iter().map(|m| num(m, "commands_rejected")).max();
        assert_eq!(rejected, Some(3), "commands_rejected in the log");
        let enabled = ServoMode::Enabled as u64;
        let first = states.iter().position(|m| num(m, "mode") == enabled);
        let first = first.expect("the servo enabled");
        let reached = states
            .iter()
            .position(|m| num(m, "commands_rejected") == 3)
            .unwrap();
        for m in &states[first..=reached] {
            assert_eq!(
                num(m, "mode"),
                enabled,
                "left Enabled over a bad command: {m}"
            );
        }
        for m in states {
            let fd = m["fd"].as_array().unwrap();
            assert!(
                fd.iter().all(|f| f == 0.0),
                "a bad command was applied: {m}"
            );
        }
    });
}

#[test]
fn force_sensor_spike() {
    let r = case("sensor-spike");
    // Caught on the sample itself: 1 ms nominal. Bounded below the 20 ms
    // stale window (so a fault found only by staleness fails) and far above
    // nominal for this VM's stalls.
    assert!(ms(&r) < 20.0, "{r}");
}

#[test]
fn force_sensor_nan() {
    let r = case("sensor-nan");
    // As for the spike: 1 ms nominal, under the 20 ms stale window.
    assert!(ms(&r) < 20.0, "{r}");
}

#[test]
fn force_sensor_dropout() {
    let r = case("sensor-dropout");
    assert!((15.0..=100.0).contains(&ms(&r)), "20 ms stale window: {r}");
}

#[test]
fn non_passive_model_forced() {
    case_then("nonpassive-model", |dir| {
        let c = logged(&dir.join("log.mcap"), &["/supervisor/status"]);
        let changes = state_changes(&c);
        // The observer's trip, then the safe stop.
        let fault = changes
            .iter()
            .position(|s| s.1 == SystemState::Fault as u64)
            .unwrap_or_else(|| panic!("no Fault in the log: {changes:?}"));
        assert!(changes[fault].2.contains("passivity"), "{changes:?}");
        assert!(
            changes[fault..]
                .iter()
                .any(|s| s.1 == SystemState::SafeStop as u64),
            "no safe stop after the trip: {changes:?}"
        );
    });
}

#[test]
fn wrong_message_version() {
    case_then("wrong-version", |dir| {
        let c = logged(
            &dir.join("log.mcap"),
            &["/servo/state", "/supervisor/status"],
        );
        // The refused late process took nothing down: the servo's states
        // run on, one per cycle, with no fault, no safe stop, no restart.
        let states = messages(&c, "/servo/state");
        assert!(states.len() > 500, "{} states", states.len());
        assert!(
            states
                .windows(2)
                .all(|w| num(&w[1], "seq") == num(&w[0], "seq") + 1),
            "the servo's states are not contiguous"
        );
        let changes: Vec<u64> = state_changes(&c).iter().map(|s| s.1).collect();
        assert!(
            !changes.contains(&(SystemState::Fault as u64))
                && !changes.contains(&(SystemState::SafeStop as u64)),
            "{changes:?}"
        );
    });
}

#[test]
fn bad_config() {
    case_then("bad-config", |dir| {
        // Refused before anything started: no run folder, so no log at all.
        for field in ["control.kvv", "servo.force_limit_n"] {
            assert!(!dir.join(field).exists(), "a run folder for {field}");
        }
        let logs: Vec<PathBuf> = walk(dir)
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        assert!(logs.is_empty(), "something logged: {logs:?}");
    });
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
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
    case_then("network-stall-flush", |dir| {
        let c = logged(
            &dir.join("slave/log.mcap"),
            &["/servo/state", "/bridge/link"],
        );
        let states = messages(&c, "/servo/state");
        // The command stopped: a stretch of stale states, the longest over
        // a second of the 2 s stall, Fd ramped to zero within it.
        let mut longest: &[Value] = &[];
        let mut start = None;
        for (i, m) in states.iter().enumerate() {
            let stale = num(m, "flags") & flag::COMMAND_STALE as u64 != 0;
            match (stale, start) {
                (true, None) => start = Some(i),
                (false, Some(s)) => {
                    if i - s > longest.len() {
                        longest = &states[s..i];
                    }
                    start = None;
                }
                _ => {}
            }
        }
        let span_ms = longest
            .last()
            .map_or(0, |l| num(l, "t_ns") - num(&longest[0], "t_ns"))
            / 1_000_000;
        assert!(span_ms >= 1000, "the longest stale stretch: {span_ms} ms");
        let fd_end = longest.last().unwrap()["fd"].as_array().unwrap().clone();
        assert!(
            fd_end.iter().all(|f| f.as_f64().unwrap().abs() < 1e-6),
            "Fd at the end of the stall: {fd_end:?}"
        );
        // The flush was refused as late by the slave site's bridge.
        let link = messages(&c, "/bridge/link")
            .last()
            .expect("link status logged");
        assert!(num(link, "late") >= 1000, "{link}");
    });
}

#[test]
fn bridge_peer_with_another_message_version() {
    case_then("bridge-other-version", |dir| {
        let c = logged(
            &dir.join("slave/log.mcap"),
            &["/bridge/link", "/supervisor/status"],
        );
        // Refused: no command of the other version in the slave's domain,
        // the link says refused, the slave site never enabled.
        let commands = &c["channels"]["/master/force_command"]["count"];
        assert_eq!(commands, 0, "commands reached the servo's domain");
        let link = messages(&c, "/bridge/link")
            .last()
            .expect("link status logged");
        assert_eq!(num(link, "peer"), PeerState::Refused as u64, "{link}");
        assert!(num(link, "refused") > 0, "{link}");
        let changes: Vec<u64> = state_changes(&c).iter().map(|s| s.1).collect();
        assert!(
            !changes.contains(&(SystemState::Enabled as u64)),
            "{changes:?}"
        );
    });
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
