//! The logger as a real process next to a real servo, its MCAP read back by
//! independent implementations: the Python `mcap` package, every message
//! decoded by `mcap-protobuf-support` with the schema the file carries
//! (tests/mcap_check.py, in the tests' own venv).
//!
//! No timing is asserted (the VM is noisy): counts, order and contents.

mod common;

use common::harness::Harness;
use common::{mcap_check, scratch_dir, spawn, unique_domain};
use mbfc_protocol::{ModeRequest, SystemState};
use mbfc_system::Proc;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The reader the tests trust is the pinned one: every package of
/// tests/requirements.txt is installed in the tests' venv at its pinned
/// version and imported from there, whatever the system Python has.
#[test]
fn the_python_reader_is_the_pinned_one_from_the_tests_venv() {
    let pins: Vec<(&str, &str)> = include_str!("requirements.txt")
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(|l| {
            l.split_once("==")
                .expect("a pinned requirement: NAME==VERSION")
        })
        .collect();
    assert!(pins.iter().any(|(name, _)| *name == "mcap"), "{pins:?}");
    let script = "import sys, importlib.metadata as m\n\
        for name in sys.argv[1:]:\n\
        \x20   d = m.distribution(name)\n\
        \x20   print(name, d.version, d.locate_file(''))\n";
    let out = common::venv::python_command()
        .args(["-c", script])
        .args(pins.iter().map(|(name, _)| name))
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let venv = std::fs::canonicalize(common::venv::venv_dir()).expect("the venv exists");
    let text = String::from_utf8_lossy(&out.stdout);
    for ((name, pin), line) in pins.iter().zip(text.lines()) {
        let mut fields = line.splitn(3, ' ');
        assert_eq!(fields.next(), Some(*name));
        assert_eq!(fields.next(), Some(*pin), "{name}'s version");
        let location = std::fs::canonicalize(fields.next().unwrap_or("")).expect("a location");
        assert!(
            location.starts_with(&venv),
            "{name} comes from {location:?}, not {venv:?}"
        );
    }
    assert_eq!(text.lines().count(), pins.len(), "{text}");
}

fn wait_for_log(p: &Proc, needle: &str, what: &str) {
    let start = Instant::now();
    while !p.log_text().contains(needle) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "{what} never said {needle:?}:\n{}",
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A logger in `domain`, subscribed (its "recording" line printed) before
/// this returns; it follows the `*.log` files of `dir` into `/log`.
fn logger(domain: &str, dir: &Path) -> (Proc, PathBuf) {
    logger_with(domain, dir, &[])
}

/// The logger with `--set` overrides of its own.
fn logger_with(domain: &str, dir: &Path, sets: &[&str]) -> (Proc, PathBuf) {
    let mcap = dir.join("log.mcap");
    let set = format!("ipc.domain={domain}");
    let out = mcap.to_string_lossy().to_string();
    let logs = dir.to_string_lossy().to_string();
    let p = spawn(
        &[
            "logger",
            "--config",
            "config/sim.toml",
            "--set",
            &set,
            "--out",
            &out,
            "--process-logs",
            &logs,
        ]
        .into_iter()
        .chain(sets.iter().flat_map(|s| ["--set", s]))
        .collect::<Vec<_>>(),
        &dir.join("logger.log"),
    );
    wait_for_log(&p, "recording", "the logger");
    (p, mcap)
}

/// A standalone servo (no supervisor needed), enabled before this returns.
fn servo(domain: &str, dir: &Path, name: &str, duration_s: f64) -> Proc {
    let set = format!("ipc.domain={domain}");
    let duration = duration_s.to_string();
    let timing = dir.join(format!("{name}-timing.json"));
    let timing = timing.to_string_lossy().to_string();
    let p = spawn(
        &[
            "servo",
            "--config",
            "config/sim.toml",
            "--set",
            &set,
            "--standalone",
            "--duration",
            &duration,
            "--timing-json",
            &timing,
        ],
        &dir.join(format!("{name}.log")),
    );
    wait_for_log(&p, "enabled", "the servo");
    p
}

fn wait_success(p: &mut Proc, what: &str) {
    let status = p
        .wait_timeout(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("{what} did not exit:\n{}", p.log_text()));
    assert!(status.success(), "{what}: {status:?}\n{}", p.log_text());
}

/// After 300 ms, for the last samples to reach the logger.
fn stop_logger(p: &mut Proc) {
    std::thread::sleep(Duration::from_millis(300));
    p.signal(libc::SIGTERM);
    wait_success(p, "the logger after SIGTERM");
}

fn servo_timing(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("servo-timing.json")).expect("servo timing JSON");
    serde_json::from_str(&text).unwrap()
}

/// The `/servo/state` entries of an mcap_check report's gaps.
fn state_gaps(c: &Value) -> Vec<&Value> {
    c["gaps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["topic"] == "/servo/state")
        .collect()
}

fn summary_file(mcap: &Path) -> Value {
    let path = mbfc_logger::LoggerSummary::path_for(mcap);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("summary JSON")
}

fn seqs(check: &Value, topic: &str) -> Vec<u64> {
    check["channels"][topic]["seqs"]
        .as_array()
        .unwrap_or_else(|| panic!("no {topic} messages: {}", check["channels"][topic]))
        .iter()
        .map(|v| v.as_u64().expect("seq"))
        .collect()
}

fn assert_contiguous(s: &[u64], what: &str) {
    if let Some(w) = s.windows(2).find(|w| w[1] != w[0] + 1) {
        panic!("{what}: seq {} follows {}", w[1], w[0]);
    }
}

const CHANNELS: [(&str, &str); 14] = [
    ("/servo/state", "mbfc.v4.ServoState"),
    ("/servo/timing", "mbfc.v1.TimingReport"),
    ("/master/force_command", "mbfc.v3.ForceCommand"),
    ("/supervisor/mode_command", "mbfc.v1.ModeCommand"),
    ("/supervisor/status", "mbfc.v1.SupervisorStatus"),
    ("/operator/command", "mbfc.v1.OperatorCommand"),
    ("/bridge/link", "mbfc.v2.LinkStatus"),
    ("/master/hand_device", "mbfc.v1.HandState"),
    ("/master/hand", "mbfc.v1.HandState"),
    ("/logger/gaps", "mbfc.v1.LoggerGap"),
    ("/tf", "foxglove.FrameTransforms"),
    ("/scene/arm", "foxglove.SceneUpdate"),
    ("/scene/forces", "foxglove.SceneUpdate"),
    ("/log", "foxglove.Log"),
];

#[test]
#[allow(
    clippy::too_many_lines,
    reason = "one run, then every check of it in the order a reader looks"
)]
fn every_servo_seq_is_logged_once_and_every_message_fits_its_schema() {
    let d = unique_domain("logall");
    let dir = scratch_dir("logger-all");
    let (mut log, mcap) = logger(&d, &dir);
    let mut h = Harness::new(&d);
    let mut s = servo(&d, &dir, "servo", 4.0);
    // The harness shares one seq counter between its publishers: one topic
    // at a time keeps each topic's seqs contiguous.
    let reason = "limit \"force\" \\ 120 N — é\tok";
    for k in 0..20 {
        let _ = h.status(
            if k < 10 {
                SystemState::Standby
            } else {
                SystemState::Enabled
            },
            reason,
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    h.request(ModeRequest::SelectController, 0);
    operator_commands(&d, 2);
    for _ in 0..50 {
        h.force(0.0, 0.0);
        std::thread::sleep(Duration::from_millis(2));
    }
    wait_success(&mut s, "the servo");
    // Both threads: normal priority, on the housekeeping CPU (rt.housekeeping_cpu = 0).
    let tasks = std::fs::read_dir(format!("/proc/{}/task", log.pid())).expect("logger tasks");
    let mut n_threads = 0;
    for t in tasks.flatten() {
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap();
        let policy: u32 = stat[stat.rfind(')').unwrap() + 2..]
            .split_whitespace()
            .nth(38)
            .and_then(|p| p.parse().ok())
            .expect("policy field");
        assert_eq!(policy, 0, "SCHED_OTHER: {stat}");
        let status = std::fs::read_to_string(t.path().join("status")).unwrap();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .map(str::trim);
        assert_eq!(cpus, Some("0"), "pinned to the housekeeping CPU");
        n_threads += 1;
    }
    assert!(n_threads >= 2, "a drain and a writer thread");
    stop_logger(&mut log);

    let c = mcap_check(&mcap, &["/servo/state", "/supervisor/status"]);
    assert_eq!(c["complete"], true, "{}", c["error"]);
    let mut decoded = 0;
    for (topic, schema) in CHANNELS {
        let ch = &c["channels"][topic];
        assert_eq!(ch["schema_name"], schema, "{topic}: {ch}");
        assert_eq!(ch["schema_encoding"], "protobuf", "{topic}");
        assert_eq!(ch["message_encoding"], "protobuf", "{topic}");
        assert_ne!(ch["schema_id"], 0, "{topic}: PlotJuggler needs a schema");
        assert_eq!(
            ch["undecodable"], 0,
            "{topic}: the independent decoder failed: {}",
            ch["first_error"]
        );
        assert_eq!(
            ch["log_time_mismatch"], 0,
            "{topic}: log time is t_ns + the file's realtime_minus_monotonic_ns"
        );
        assert_eq!(ch["publish_time_mismatch"], 0, "{topic}");
        decoded += ch["count"].as_u64().unwrap();
    }
    assert_eq!(decoded, c["messages"], "every message of the file decoded");
    // The 3D channels at logger.scene_hz (20 Hz) and the arm every second.
    let tf = c["channels"]["/tf"]["count"].as_u64().unwrap();
    assert!((60..=110).contains(&tf), "{tf} transforms in 4 s");
    assert_eq!(c["channels"]["/scene/forces"]["count"], tf);
    assert!(c["channels"]["/scene/arm"]["count"].as_u64().unwrap() >= 3);
    let frames: Vec<&str> = c["channels"]["/tf"]["sample"]["transforms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["child_frame_id"].as_str().unwrap())
        .collect();
    assert_eq!(frames, ["link1", "link2", "tool"]);
    // The servo's own lines, read from its log file.
    assert!(
        c["channels"]["/log"]["count"].as_u64().unwrap() >= 1,
        "no log lines: {}",
        c["channels"]["/log"]
    );

    // Every ServoState from the servo's first to its last, once, in order.
    let states = seqs(&c, "/servo/state");
    assert_eq!(
        states[0], 0,
        "the logger was subscribed before the servo started"
    );
    assert_contiguous(&states, "/servo/state");
    // A rate floor, not a timing figure: 4 s at 1 kHz is 4000 states; a
    // quarter of that still passes on a VM that stalls (states >= cycles
    // below is the exact check).
    assert!(states.len() > 1000, "{} states in 4 s", states.len());
    let timing = servo_timing(&dir);
    assert!(
        states.len() as u64 >= timing["cycles"].as_u64().unwrap(),
        "{} states logged, the servo ran {} cycles",
        states.len(),
        timing["cycles"]
    );
    assert!(c["channels"]["/servo/timing"]["count"].as_u64().unwrap() >= 3);
    assert_eq!(c["channels"]["/supervisor/status"]["count"], 20);
    assert_eq!(c["channels"]["/supervisor/mode_command"]["count"], 1);
    assert_eq!(c["channels"]["/master/force_command"]["count"], 50);
    assert_eq!(c["channels"]["/operator/command"]["count"], 2);
    // One site, no master, no device: the channels are there, empty, and
    // their missing publishers are no gap and no complaint.
    for topic in ["/bridge/link", "/master/hand_device", "/master/hand"] {
        assert_eq!(c["channels"][topic]["count"], 0, "{topic}");
    }
    assert!(!log.log_text().contains("warning"), "{}", log.log_text());
    assert_eq!(c["channels"]["/logger/gaps"]["count"], 0, "{}", c["gaps"]);

    // Field names are the Rust ones; the enums are protobuf enums.
    let m = &c["channels"]["/servo/state"]["sample"];
    for field in [
        "seq",
        "t_ns",
        "cmd_seq",
        "lateness_ns",
        "compute_ns",
        "skipped_periods",
        "commands_rejected",
        "commands_stale",
        "faults",
        "flags",
        "mode",
        "controller",
        "dof",
        "task_dim",
        "energy_j",
        "q",
        "qd",
        "qm_dot",
        "tau",
        "x",
        "xd",
        "fe",
        "fd",
    ] {
        assert!(
            m.get(field).is_some(),
            "ServoState field {field} missing: {m}"
        );
    }
    assert_eq!(m["mode"], mbfc_protocol::ServoMode::Enabled as u8, "{m}");
    assert_eq!(m["controller"], 0, "{m}");
    assert_ne!(
        m["flags"].as_u64().unwrap() as u32 & mbfc_protocol::flag::STANDALONE,
        0,
        "{m}"
    );
    assert_eq!(m["q"].as_array().unwrap().len(), mbfc_protocol::MAX_JOINTS);
    // Standalone: no command, so its age is infinite; protobuf keeps that.
    assert_eq!(m["cmd_age_ms"], "inf", "{m}");

    // Foxglove's path: the index finds what the stream holds.
    let indexed = &c["indexed"];
    assert!(indexed["chunk_indexes"].as_u64().unwrap() >= 2, "{indexed}");
    for (topic, _) in CHANNELS {
        let n = c["channels"][topic]["count"].as_u64().unwrap();
        if n > 0 {
            assert_eq!(indexed["counts"][topic], n, "{topic}: {indexed}");
            assert_eq!(indexed["statistics_counts"][topic], n, "{topic}");
        }
    }
    assert_eq!(c["metadata"]["mbfc"]["t_ns"], "CLOCK_MONOTONIC");
    assert_eq!(c["metadata"]["mbfc"]["log_time"], "unix_epoch_ns");
    // Log times are Unix time: this run happened after 2020.
    let first = c["channels"]["/servo/state"]["first_log_time"]
        .as_u64()
        .unwrap();
    assert!(first > 1_577_836_800_000_000_000, "{first}");

    // The summary file and line agree with the file.
    let sum = summary_file(&mcap);
    let st = &sum["topics"]["/servo/state"];
    assert_eq!(st["received"], states.len() as u64, "{sum}");
    assert_eq!(st["in_file"], states.len() as u64, "{sum}");
    assert_eq!(
        (&sum["gaps"], &sum["missing"]),
        (&Value::from(0), &Value::from(0))
    );
    assert!(
        log.log_text().contains("gaps 0 (0 missing)"),
        "{}",
        log.log_text()
    );
    // The reason survives JSON escaping: read one status back.
    let status_seqs = seqs(&c, "/supervisor/status");
    assert_contiguous(&status_seqs, "/supervisor/status");
    assert_eq!(
        c["channels"]["/supervisor/status"]["sample"]["reason"],
        reason
    );
}

/// `n` operator requests (Enable), as `mbfc ctl` sends them.
fn operator_commands(domain: &str, n: u64) {
    use mbfc_protocol as proto;
    let cfg = proto::ipc_config(domain).expect("domain");
    let node = proto::create_node(&cfg, "mbfc-test-operator").expect("node");
    let publisher = proto::publisher::<proto::OperatorCommand>(&node, &proto::OPERATOR_COMMAND)
        .expect("operator publisher");
    for seq in 1..=n {
        let reached = publisher
            .send_copy(proto::OperatorCommand {
                seq,
                t_ns: mbfc_rt::now_ns(),
                request: ModeRequest::Enable as u8,
                controller: 0,
            })
            .expect("send");
        assert!(
            reached >= 1,
            "the logger is not subscribed to /operator/command"
        );
    }
    // The publisher owns the samples' memory: samples the logger had not
    // taken yet were gone with it when it was dropped at once (seen here).
    // Let the logger take them first.
    std::thread::sleep(Duration::from_millis(200));
}

#[test]
fn a_sigkilled_logger_leaves_a_file_readable_up_to_its_last_second() {
    let d = unique_domain("logkill");
    let dir = scratch_dir("logger-kill");
    let (mut log, mcap) = logger(&d, &dir);
    let mut s = servo(&d, &dir, "servo", 8.0);
    // 6 s of logging before the kill, so the bound on what is lost below
    // (3 s) is well inside what a logger writing nothing until its end loses.
    std::thread::sleep(Duration::from_secs(6));
    let kill_ns = mbfc_rt::now_ns();
    log.signal(libc::SIGKILL);
    log.wait_timeout(Duration::from_secs(10))
        .expect("the logger dies");
    wait_success(&mut s, "the servo (its logger was killed)");

    let c = mcap_check(&mcap, &["/servo/state"]);
    assert_eq!(c["complete"], false, "no summary after a SIGKILL");
    let states = seqs(&c, "/servo/state");
    assert_eq!(states[0], 0);
    assert_contiguous(&states, "/servo/state up to the kill");
    assert_eq!(c["channels"]["/servo/state"]["undecodable"], 0);
    let offset: i128 = c["metadata"]["mbfc"]["realtime_minus_monotonic_ns"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    let last_ns = c["channels"]["/servo/state"]["last_log_time"]
        .as_u64()
        .unwrap();
    let lost_s = (kill_ns as i128 + offset - last_ns as i128) as f64 / 1e9;
    // Chunks are closed every 0.5 s, so nominally at most 0.5 s is lost;
    // 3 s (6x) leaves room for a stalled VM while a logger that keeps its
    // chunks open (all 6 s lost) still fails.
    assert!(
        lost_s < 3.0,
        "the file ends {lost_s:.3} s before the kill (chunks are closed every 0.5 s)"
    );
    // 6 s at 1 kHz is 6000: a third of that is a floor for a stalled VM.
    assert!(states.len() > 2000, "{} states", states.len());
}

#[test]
fn a_logger_stopped_for_200_ms_loses_nothing() {
    let d = unique_domain("logpause");
    let dir = scratch_dir("logger-pause");
    let (mut log, mcap) = logger(&d, &dir);
    let mut s = servo(&d, &dir, "servo", 6.0);
    std::thread::sleep(Duration::from_millis(800));
    for _ in 0..3 {
        log.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(200));
        log.signal(libc::SIGCONT);
        std::thread::sleep(Duration::from_millis(800));
    }
    wait_success(&mut s, "the servo");
    stop_logger(&mut log);

    let c = mcap_check(&mcap, &["/servo/state"]);
    assert_eq!(c["complete"], true, "{}", c["error"]);
    let states = seqs(&c, "/servo/state");
    assert_eq!(states[0], 0);
    assert_contiguous(&states, "/servo/state across three 200 ms stops");
    assert!(states.len() > 5000, "{} states", states.len());
    assert_eq!(c["channels"]["/logger/gaps"]["count"], 0, "{}", c["gaps"]);
    let sum = summary_file(&mcap);
    assert_eq!(sum["gaps"], 0, "{sum}");
    assert_eq!(sum["missing"], 0, "{sum}");
}

#[test]
fn a_stop_longer_than_the_buffer_is_recorded_as_a_gap_of_the_right_size() {
    let d = unique_domain("loggap");
    let dir = scratch_dir("logger-gap");
    let (mut log, mcap) = logger(&d, &dir);
    let mut h = Harness::new(&d);
    let mut s = servo(&d, &dir, "servo", 6.0);
    std::thread::sleep(Duration::from_millis(1000));
    h.states();
    log.signal(libc::SIGSTOP);
    // Two seconds: twice the 1 s shared-memory buffer.
    let during = h.run_for(2000, |_, _| {});
    log.signal(libc::SIGCONT);
    wait_success(&mut s, "the servo");
    stop_logger(&mut log);

    // The stopped logger never held the servo back.
    let during: Vec<u64> = during.iter().map(|st| st.seq).collect();
    assert!(during.len() > 1500, "{} states in 2 s", during.len());
    assert_contiguous(&during, "the servo while its logger was stopped");
    let timing = servo_timing(&dir);
    assert_eq!(timing["publish_errors"], 0, "{timing}");

    let c = mcap_check(&mcap, &["/servo/state"]);
    assert_eq!(c["complete"], true, "{}", c["error"]);
    let states = seqs(&c, "/servo/state");
    let (first, last) = (states[0], *states.last().unwrap());
    let present: std::collections::BTreeSet<u64> = states.iter().copied().collect();
    assert_eq!(present.len(), states.len(), "a seq logged twice");
    let absent: Vec<u64> = (first..=last).filter(|s| !present.contains(s)).collect();
    assert!(
        absent.len() > 500,
        "only {} seqs absent after a 2 s stop",
        absent.len()
    );

    let gaps = state_gaps(&c);
    assert!(!gaps.is_empty(), "no gap recorded: {}", c["gaps"]);
    let mut recorded = 0;
    for g in &gaps {
        assert_eq!(g["kind"], 0, "a gap (GapKind.GAP): {g}");
        let (e, got, missing) = (
            g["expected_seq"].as_u64().unwrap(),
            g["got_seq"].as_u64().unwrap(),
            g["missing"].as_u64().unwrap(),
        );
        assert_eq!(missing, got - e, "{g}");
        // Exactly a hole of the state channel: e-1 and got present, nothing between.
        assert!(present.contains(&(e - 1)) && present.contains(&got), "{g}");
        assert!((e..got).all(|s| !present.contains(&s)), "{g}");
        assert_eq!(g["logger_dropped"], 0, "the write queue never filled: {g}");
        recorded += missing;
    }
    assert_eq!(
        recorded,
        absent.len() as u64,
        "missing in /logger/gaps vs seqs absent from /servo/state"
    );
    let sum = summary_file(&mcap);
    assert_eq!(sum["topics"]["/servo/state"]["missing"], recorded, "{sum}");
    assert_eq!(sum["topics"]["/servo/state"]["gaps"], gaps.len(), "{sum}");
    assert_eq!(c["channels"]["/logger/gaps"]["undecodable"], 0);
}

#[test]
fn a_restarted_servo_is_a_restart_not_a_gap() {
    let d = unique_domain("logrestart");
    let dir = scratch_dir("logger-restart");
    let (mut log, mcap) = logger(&d, &dir);
    let mut a = servo(&d, &dir, "servo-a", 1.5);
    wait_success(&mut a, "the first servo");
    let mut b = servo(&d, &dir, "servo-b", 1.5);
    wait_success(&mut b, "the second servo");
    stop_logger(&mut log);

    let c = mcap_check(&mcap, &["/servo/state"]);
    // A finished file, every state decoded by the independent reader (the
    // checker itself refuses a failed CRC or an undecodable message).
    assert_eq!(c["complete"], true, "{}", c["error"]);
    assert_eq!(c["channels"]["/servo/state"]["undecodable"], 0);
    assert_eq!(c["channels"]["/logger/gaps"]["undecodable"], 0);
    assert_eq!(c["damage"], Value::Array(vec![]), "{}", c["damage"]);
    let states = seqs(&c, "/servo/state");
    let restart = states
        .windows(2)
        .position(|w| w[1] < w[0])
        .expect("the second servo's seqs start again")
        + 1;
    assert_eq!(states[0], 0);
    assert_eq!(states[restart], 0);
    assert_contiguous(&states[..restart], "the first servo");
    assert_contiguous(&states[restart..], "the second servo");
    let gaps = state_gaps(&c);
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert_eq!(gaps[0]["kind"], 1, "GapKind.RESTART");
    assert_eq!(gaps[0]["missing"], 0);
    assert_eq!(gaps[0]["got_seq"], 0);
    let sum = summary_file(&mcap);
    let st = &sum["topics"]["/servo/state"];
    assert_eq!(
        (&st["gaps"], &st["restarts"]),
        (&Value::from(0), &Value::from(1)),
        "{sum}"
    );
}

/// The checker every test reads logs with refuses a damaged file itself: one
/// flipped bit in a chunk of a finished log (a failed CRC, or data that no
/// longer decompresses) exits 4 naming the damage; a file cut short is no
/// damage; `--report-damage` lists it instead.
#[test]
fn the_log_checker_refuses_a_damaged_file_and_reports_it_when_asked() {
    let d = unique_domain("logdamage");
    let dir = scratch_dir("logger-damage");
    let (mut log, mcap) = logger(&d, &dir);
    let mut s = servo(&d, &dir, "servo", 1.5);
    wait_success(&mut s, "the servo");
    stop_logger(&mut log);
    let good = mcap_check(&mcap, &[]);
    assert_eq!(good["complete"], true, "{}", good["error"]);
    assert_eq!(good["damage"], Value::Array(vec![]));

    let bytes = std::fs::read(&mcap).unwrap();
    // Cut short (a SIGKILLed logger): not damage, only incomplete.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let c = mcap_check(&cut, &[]);
    assert_eq!(c["complete"], false, "{c}");
    assert_eq!(c["damage"], Value::Array(vec![]));

    // One bit flipped in the middle of the file (inside a chunk's data).
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x40;
    let bad = dir.join("flipped.mcap");
    std::fs::write(&bad, &flipped).unwrap();
    let (code, stderr) = common::mcap_check_status(&bad);
    assert_eq!(
        code,
        Some(4),
        "a damaged file must fail the checker: {stderr}"
    );
    assert!(stderr.contains("is damaged"), "{stderr}");
    let r = common::mcap_check_report_damage(&bad);
    let damage = r["damage"].as_array().unwrap();
    assert!(
        damage.iter().any(|d| {
            let d = d.as_str().unwrap_or_default();
            d.contains("crc") || d.contains("Zstd") || d.contains("undecodable")
        }),
        "{damage:?}"
    );
}

#[test]
fn the_masters_answers_to_a_hand_are_recorded_only_with_a_device() {
    // A stand-in master publishes its answer and a stand-in device its
    // samples, 200 of each, to a logger configured without a device and
    // then to one with `master.hand = "device"`.
    use mbfc_protocol::{self as proto, HandSource, HandState};
    for (sets, answers_logged) in [(&[][..], false), (&["master.hand=\"device\""][..], true)] {
        let d = unique_domain("loghand");
        let dir = scratch_dir("logger-hand");
        let (mut log, mcap) = logger_with(&d, &dir, sets);
        let ipc = proto::ipc_config(&d).expect("domain");
        let node = proto::create_node(&ipc, "mbfc-test-hand").expect("node");
        let answers = proto::publisher::<HandState>(&node, &proto::MASTER_HAND).expect("answers");
        let device = proto::publisher::<HandState>(&node, &proto::HAND_DEVICE).expect("device");
        for seq in 1..=200u64 {
            let sample = |source: HandSource| HandState {
                seq,
                t_ns: mbfc_rt::now_ns(),
                task_dim: 2,
                source: source as u8,
                x: [0.25, 0.4, 0.0],
                ..HandState::default()
            };
            let _ = answers.send_copy(sample(HandSource::Simulated));
            let _ = device.send_copy(sample(HandSource::Device));
            std::thread::sleep(Duration::from_millis(1));
        }
        stop_logger(&mut log);
        let c = mcap_check(&mcap, &[]);
        assert_eq!(c["complete"], true, "{}", c["error"]);
        assert_eq!(
            c["channels"]["/master/hand_device"]["count"], 200,
            "{sets:?}"
        );
        let answered = c["channels"]["/master/hand"]["count"].as_u64().unwrap();
        assert_eq!(answered, if answers_logged { 200 } else { 0 }, "{sets:?}");
        assert_eq!(c["channels"]["/logger/gaps"]["count"], 0, "{}", c["gaps"]);
    }
}
