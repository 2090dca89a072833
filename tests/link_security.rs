//! The link between sites lets in only its peer (issue: a second local user
//! commanded the robot through the loopback listener). With a client we did
//! not write (Python eclipse-zenoh, tests/zenoh_stranger.py) speaking
//! docs/wire.md:
//!
//! - another user of this PC cannot open a session to either bridge of a
//!   shipped two-site config, and nothing reaches the servo;
//! - an authenticated second master is refused while the first keeps control;
//! - a forged energy claim of the authenticated peer is refused, and
//!   repeated ones end in a safe stop that names why.
//!
//! The tests run as root (like CI) and play the other user with setpriv as
//! `nobody`; the runtime directory the bridges' socket lives in is 0700.

mod common;

use common::{scratch_dir, unique_domain, workspace_root};
use serde_json::Value;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One system with a real-time servo at a time.
static RUNS: Mutex<()> = Mutex::new(());

const NOBODY: u32 = 65534;
/// The stranger's sequence numbers start here (tests/zenoh_stranger.py).
const FORGED_SEQ0: u64 = 1_000_000_000_000;

fn root() -> bool {
    // SAFETY: geteuid cannot fail.
    unsafe { libc::geteuid() == 0 }
}

fn text(out: &std::process::Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The stranger's script run by the tests' venv as this user.
fn stranger(args: &[&str]) -> Value {
    let mut cmd = common::venv::python_command();
    cmd.arg(workspace_root().join("tests/zenoh_stranger.py"))
        .args(args)
        .current_dir(workspace_root().join("tests"));
    common::python_json(cmd, "zenoh_stranger.py")
}

/// A copy of the stranger's script, the wire tables and the zenoh package
/// that `nobody` can read, and an interpreter `nobody` can run: the venv's
/// own may sit under a home directory others cannot enter.
fn nobody_kit() -> (PathBuf, PathBuf) {
    let kit = PathBuf::from(format!("/tmp/mbfc-stranger-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&kit);
    std::fs::create_dir_all(&kit).unwrap();
    for file in [
        "tests/zenoh_stranger.py",
        "tests/zenoh_reader.py",
        "docs/wire.md",
    ] {
        let src = workspace_root().join(file);
        std::fs::copy(&src, kit.join(src.file_name().unwrap())).unwrap();
    }
    let python = common::venv::python();
    let site = common::venv::venv_dir().join("lib");
    let zenoh = std::fs::read_dir(&site)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("site-packages/zenoh"))
        .find(|p| p.is_dir())
        .expect("the venv has the zenoh package");
    let out = Command::new("cp")
        .arg("-r")
        .arg(&zenoh)
        .arg(&kit)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let out = Command::new("chmod")
        .args(["-R", "a+rX"])
        .arg(&kit)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let real = std::fs::canonicalize(python).unwrap();
    let candidates = [real, PathBuf::from("/usr/bin/python3")];
    let interpreter = candidates
        .iter()
        .find(|p| {
            as_nobody(p)
                .args(["-c", "import zenoh"])
                .env("PYTHONPATH", &kit)
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .unwrap_or_else(|| {
            panic!("no Python that nobody can run imports zenoh: tried {candidates:?}")
        })
        .clone();
    (interpreter, kit)
}

fn as_nobody(program: &Path) -> Command {
    let mut cmd = Command::new("setpriv");
    cmd.args([
        format!("--reuid={NOBODY}"),
        format!("--regid={NOBODY}"),
        "--clear-groups".to_string(),
    ])
    .arg(program)
    .current_dir("/tmp");
    cmd
}

/// The stranger's script run as `nobody`.
fn stranger_as_nobody(kit: &(PathBuf, PathBuf), args: &[&str]) -> Value {
    let (python, dir) = kit;
    let out = as_nobody(python)
        .arg(dir.join("zenoh_stranger.py"))
        .args(args)
        .env("PYTHONPATH", dir)
        .current_dir(dir)
        .output()
        .expect("run the stranger as nobody");
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&out)))
}

/// The sockets process `pid` listens on: `tcp <addr:port>` and `unix <path>`.
fn listening_sockets(pid: u32) -> Vec<String> {
    let inodes: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter_map(|e| std::fs::read_link(e.path()).ok())
                .filter_map(|l| {
                    let l = l.to_string_lossy().to_string();
                    l.strip_prefix("socket:[")
                        .and_then(|s| s.strip_suffix(']'))
                        .map(String::from)
                })
                .collect()
        })
        .unwrap_or_default();
    let mut out = Vec::new();
    for table in ["tcp", "tcp6", "udp", "udp6"] {
        let text = std::fs::read_to_string(format!("/proc/net/{table}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let cols: Vec<&str> = line.split_whitespace().collect();
            // TCP LISTEN is state 0A; any bound UDP socket receives.
            let listening = table.starts_with("udp") || cols.get(3) == Some(&"0A");
            if cols.len() > 9 && listening && inodes.iter().any(|i| i == cols[9]) {
                out.push(format!("{table} {}", cols[1]));
            }
        }
    }
    let unix = std::fs::read_to_string("/proc/net/unix").unwrap_or_default();
    for line in unix.lines().skip(1) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        // Flags 00010000: __SO_ACCEPTCON, a listening socket.
        if cols.len() > 7 && cols[3] == "00010000" && inodes.iter().any(|i| i == cols[6]) {
            out.push(format!("unix {}", cols[7]));
        }
    }
    out
}

/// The processes whose command line (arguments joined by NUL) holds each of
/// `args_contain`: `mbfc run` lists its processes only at the end.
fn pids_of(args_contain: &[&str]) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| {
                let c = String::from_utf8_lossy(&c);
                args_contain.iter().all(|a| c.contains(a))
            })
        })
        .collect()
}

fn wait_for(log: &Path, what: &str, run: &mut mbfc_system::Proc) {
    let t0 = Instant::now();
    while !std::fs::read_to_string(log).is_ok_and(|t| t.contains(what)) {
        assert!(run.exited().is_none(), "{}", run.log_text());
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", run.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Every ServoState of a run's log, decoded by the independent reader.
fn logged_states(mcap: &Path) -> Vec<Value> {
    let check = common::mcap_check_with(mcap, &[], &["/servo/state"]);
    check["channels"]["/servo/state"]["messages"]
        .as_array()
        .unwrap_or_else(|| panic!("no states in {check}"))
        .clone()
}

fn summary_of(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// On each shipped two-site config, another user of this PC (nobody, with
/// eclipse-zenoh) cannot open a session to either bridge: the slave site's
/// listens only on a Unix socket in the 0700 runtime directory, the master
/// site's on nothing; the old loopback TCP port is closed. The run is
/// untouched: no foreign message, the servo never used a stranger's command.
#[test]
fn another_user_cannot_open_a_session_to_either_bridge_of_a_shipped_config() {
    if !root() {
        eprintln!("skipped: needs root to run a process as another user");
        return;
    }
    let kit = nobody_kit();
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let runtime = mbfc_protocol::runtime::runtime_dir().unwrap();
    let mode = std::fs::metadata(&runtime).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o700, "{}", runtime.display());

    // config/remote.toml: both sites on this PC.
    let d = unique_domain("nobody");
    let socket = format!("bridge-{d}.sock");
    let dir = scratch_dir("link-nobody");
    let sets = vec![
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={d}m"),
        format!("bridge.listen=[\"unixsock-stream/{socket}\"]"),
        format!("bridge.key_prefix=\"mbfc/{d}\""),
    ];
    let args = common::remote_run_args(&dir, &["--duration", "6"], &sets);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let log = dir.with_extension("log");
    let mut run = common::spawn(&refs, &log);
    wait_for(&log, "mbfc run: t ", &mut run);
    let prefix = format!("mbfc/{d}");
    let endpoint = common::socket_endpoint(&socket);
    for target in [endpoint.as_str(), "tcp/127.0.0.1:7447"] {
        let r = stranger_as_nobody(&kit, &["publish", "wire.md", target, &prefix, "1"]);
        assert_eq!(
            r["opened"], false,
            "nobody opened a session to {target}: {r}"
        );
        assert!(
            r["error"]
                .as_str()
                .is_some_and(|e| e.contains("Unable to connect")),
            "{r}"
        );
    }
    // What each site's bridge listens on (`mbfc bridge --config <run folder>/…`).
    let run_dir = dir.to_string_lossy().to_string();
    let bridges = pids_of(&["bridge\0--config", &run_dir]);
    assert_eq!(bridges.len(), 2, "both sites' bridges");
    let listening: Vec<String> = bridges.iter().flat_map(|p| listening_sockets(*p)).collect();
    let want = format!("unix {}", runtime.join(&socket).display());
    assert_eq!(
        listening,
        [want],
        "the bridges listen on exactly the private socket"
    );
    let status = run.wait_timeout(Duration::from_secs(60));
    assert!(status.is_some_and(|s| s.success()), "{}", run.log_text());
    let summary = summary_of(&dir);
    for l in summary["links"].as_array().unwrap() {
        assert_eq!(l["foreign"], 0, "{l}");
    }
    assert!(
        f(&summary["figures"], "steady_error_pct").abs() < 2.0,
        "{summary}"
    );
    let states = logged_states(&dir.join("slave/log.mcap"));
    assert!(states.len() > 4000, "{} states", states.len());
    assert!(
        states
            .iter()
            .all(|s| s["cmd_seq"].as_u64().unwrap() < FORGED_SEQ0)
    );

    // config/remote-slave.toml and config/remote-master.toml, each alone as
    // on its own PC: nobody reaches the slave site's socket; the master
    // site's bridge listens on nothing at all.
    let d = unique_domain("nobodytwo");
    let socket = format!("bridge-{d}.sock");
    let dir = scratch_dir("link-nobody-slave");
    let slave_log = dir.with_extension("log");
    let slave_dir = dir.to_string_lossy().to_string();
    let set_d = format!("ipc.domain={d}");
    let set_l = format!("bridge.listen=[\"unixsock-stream/{socket}\"]");
    let set_p = format!("bridge.key_prefix=\"mbfc/{d}\"");
    let mut slave = common::spawn(
        &[
            "run",
            "--config",
            "config/remote-slave.toml",
            "--out",
            &slave_dir,
            "--duration",
            "2",
            "--set",
            &set_d,
            "--set",
            &set_l,
            "--set",
            &set_p,
        ],
        &slave_log,
    );
    let master_log = scratch_dir("link-nobody-master").join("bridge.log");
    let set_md = format!("ipc.domain={d}m");
    let set_c = format!("bridge.connect=[\"unixsock-stream/{socket}\"]");
    let mut master_bridge = common::spawn(
        &[
            "bridge",
            "--config",
            "config/remote-master.toml",
            "--set",
            &set_md,
            "--set",
            &set_c,
            "--set",
            &set_p,
        ],
        &master_log,
    );
    wait_for(&master_log, "following the peer bridge", &mut master_bridge);
    let r = stranger_as_nobody(
        &kit,
        &[
            "publish",
            "wire.md",
            &common::socket_endpoint(&socket),
            &format!("mbfc/{d}"),
            "1",
        ],
    );
    assert_eq!(r["opened"], false, "{r}");
    let master_pid = master_bridge.pid() as u32;
    assert_eq!(
        listening_sockets(master_pid),
        Vec::<String>::new(),
        "the master site's bridge listens on nothing"
    );
    let _ = master_bridge.stop(Duration::from_secs(5));
    let _ = slave.stop(Duration::from_secs(10));
    let _ = std::fs::remove_dir_all(&kit.1);
}

/// A second master with the site's credentials (this user, eclipse-zenoh),
/// started while the first runs, publishing its own commands at 1 kHz for
/// 2 s: the slave site's bridge refuses every one of them, counts them in the
/// summary, and says so in a few lines; the first master keeps control and
/// the paper's bands hold.
#[test]
fn an_authenticated_second_master_is_refused_and_the_first_keeps_control() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("second");
    let socket = format!("bridge-{d}.sock");
    let dir = scratch_dir("link-second");
    let sets = vec![
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={d}m"),
        format!("bridge.listen=[\"unixsock-stream/{socket}\"]"),
        format!("bridge.key_prefix=\"mbfc/{d}\""),
    ];
    let args = common::remote_run_args(&dir, &[], &sets);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let log = dir.with_extension("log");
    let mut run = common::spawn(&refs, &log);
    wait_for(&log, "mbfc run: t  2.0", &mut run);
    let wire = workspace_root().join("docs/wire.md");
    let r = stranger(&[
        "publish",
        &wire.to_string_lossy(),
        &common::socket_endpoint(&socket),
        &format!("mbfc/{d}"),
        "2",
    ]);
    assert_eq!(r["opened"], true, "{r}");
    let published = r["published"].as_u64().unwrap();
    assert!(published > 1000, "{r}");
    assert!(
        r["states_seen"].as_u64().unwrap() > 0,
        "it reads the robot: {r}"
    );
    let status = run.wait_timeout(Duration::from_secs(60));
    assert!(status.is_some_and(|s| s.success()), "{}", run.log_text());
    let summary = summary_of(&dir);
    let slave = summary["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["site"] == "slave")
        .expect("the slave site's link")
        .clone();
    assert_eq!(slave["foreign"].as_u64(), Some(published), "{slave}");
    assert_eq!(slave["foreign_senders"], 1, "{slave}");
    let fig = &summary["figures"];
    assert!(f(fig, "steady_error_pct").abs() < 2.0, "{fig}");
    assert_eq!(
        summary["channel"]["contact_breaks_after_2s"], 0,
        "{summary}"
    );
    // The bridge's log: about a line a second of refusals, not one a message.
    let bridge_log = std::fs::read_to_string(dir.join("slave/bridge.log")).unwrap();
    let lines = bridge_log.lines().filter(|l| l.contains("refused")).count();
    assert!(
        (1..=6).contains(&lines),
        "{lines} lines about refusals:\n{bridge_log}"
    );
    assert!(bridge_log.lines().count() < 40, "{bridge_log}");
    // The servo never took one of its commands (the independent reader).
    let states = logged_states(&dir.join("slave/log.mcap"));
    assert!(
        states
            .iter()
            .all(|s| s["cmd_seq"].as_u64().unwrap() < FORGED_SEQ0)
    );
    assert_eq!(summary["commands_out_of_stream"], 0, "{summary}");
}

/// The slave site alone (config/remote-slave.toml) with eclipse-zenoh as
/// its only master, the authenticated peer: one forged E_in of 1e6 J is
/// refused and the run goes on, the servo port's received energy never more
/// than the channel's power bound allows; ten in a row end in a safe stop
/// whose reason names the channel's energy.
#[test]
fn forged_energy_claims_of_the_peer_are_refused_and_repeated_ones_safe_stop() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let p_max = 600.0;
    for (forgeries, stops) in [(1, false), (10, true)] {
        let d = unique_domain("forge");
        let socket = format!("bridge-{d}.sock");
        let dir = scratch_dir(&format!("link-forge-{forgeries}"));
        let out_dir = dir.to_string_lossy().to_string();
        let set_d = format!("ipc.domain={d}");
        let set_l = format!("bridge.listen=[\"unixsock-stream/{socket}\"]");
        let set_p = format!("bridge.key_prefix=\"mbfc/{d}\"");
        let log = dir.with_extension("log");
        let mut run = common::spawn(
            &[
                "run",
                "--config",
                "config/remote-slave.toml",
                "--out",
                &out_dir,
                "--duration",
                "3",
                "--set",
                &set_d,
                "--set",
                &set_l,
                "--set",
                &set_p,
                "--set",
                &format!("network.max_channel_power_w={p_max}"),
            ],
            &log,
        );
        wait_for(&log, "the other site is remote", &mut run);
        let wire = workspace_root().join("docs/wire.md");
        let r = stranger(&[
            "peer",
            &wire.to_string_lossy(),
            &common::socket_endpoint(&socket),
            &format!("mbfc/{d}"),
            "5",
            "1.0",
            &forgeries.to_string(),
        ]);
        assert_eq!(r["forged"], forgeries, "{r}");
        let status = run.wait_timeout(Duration::from_secs(60));
        let summary = summary_of(&dir);
        let refused = summary["energy_claims_refused"].as_u64().unwrap();
        let states = logged_states(&dir.join("log.mcap"));
        // The port's received energy: never the forgery, always within the
        // bound of the time since the servo's first state.
        let t0 = states[0]["t_ns"].as_u64().unwrap();
        for s in &states {
            let peer = s["port_peer_e_in"].as_f64().unwrap();
            let t = (s["t_ns"].as_u64().unwrap() - t0) as f64 * 1e-9;
            assert!(peer <= p_max * t + 1e-3, "{peer} J after {t} s");
            assert!(peer < 1.0, "the forged claim reached the port: {peer} J");
        }
        if stops {
            assert!(!status.is_some_and(|s| s.success()), "{}", run.log_text());
            assert!(refused >= 3, "{summary}");
            let why = summary["failures"].to_string() + &summary["transitions"].to_string();
            assert!(why.contains("channel-energy"), "{summary}");
            assert!(
                summary["transitions"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|t| t["to"] == "SafeStop"),
                "{summary}"
            );
        } else {
            assert!(status.is_some_and(|s| s.success()), "{}", run.log_text());
            assert_eq!(refused, 1, "{summary}");
            let servo_log = std::fs::read_to_string(dir.join("servo.log")).unwrap();
            assert!(
                servo_log.contains("more than the channel's power bound allows"),
                "{servo_log}"
            );
        }
    }
}
