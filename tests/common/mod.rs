//! Support shared by the top-level tests and benchmarks: the real `mbfc`
//! binary (cargo builds it for them: `CARGO_BIN_EXE_mbfc`), scratch folders,
//! unique ipc domains, and a stand-in for the supervisor and the master.
//! Each test file includes it as `mod common;` and uses only part of it.
//! Tests that need Python packages run `venv::python()`, the tests' own
//! venv (`venv.rs`; one pinned package a line in tests/requirements.txt).
#![allow(dead_code)]

pub mod venv;

use mbfc_system::Proc;
use std::path::{Path, PathBuf};

/// The `mbfc` binary of this build.
pub fn mbfc_bin() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_mbfc"))
}

/// The workspace root (where `config/` lives; tests run from here).
pub fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty scratch directory for one test, under the target directory
/// so CI cleans it with the build.
pub fn scratch_dir(name: &str) -> PathBuf {
    let base = mbfc_bin()
        .parent()
        .map_or_else(std::env::temp_dir, |p| p.join("test-scratch"));
    let dir = base.join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// `mbfc` with these arguments, run to completion from the workspace root.
pub fn run_mbfc(args: &[&str]) -> std::process::Output {
    std::process::Command::new(mbfc_bin())
        .args(args)
        .current_dir(workspace_root())
        .output()
        .expect("run mbfc")
}

/// `mbfc args…` in the background, its output into `log`; killed if the
/// test drops it unreaped.
pub fn spawn(args: &[&str], log: &Path) -> Proc {
    Proc::spawn(
        mbfc_bin(),
        args.first().copied().unwrap_or("mbfc"),
        args,
        log,
    )
    .expect("spawn mbfc")
}

/// Read `mcap` with tests/mcap_check.py (the Python `mcap` and
/// `mcap-protobuf-support` packages, in the tests' venv): its JSON report;
/// the seqs of `seq_topics` are listed.
pub fn mcap_check(mcap: &Path, seq_topics: &[&str]) -> serde_json::Value {
    mcap_check_with(mcap, seq_topics, &[])
}

/// [`mcap_check`], and every decoded message of `message_topics` listed.
pub fn mcap_check_with(
    mcap: &Path,
    seq_topics: &[&str],
    message_topics: &[&str],
) -> serde_json::Value {
    let mut cmd = venv::python_command();
    cmd.arg(workspace_root().join("tests/mcap_check.py"))
        .arg(mcap);
    for t in seq_topics {
        cmd.args(["--seqs", t]);
    }
    for t in message_topics {
        cmd.args(["--messages", t]);
    }
    python_json(cmd, "mcap_check.py")
}

/// tests/mcap_check.py with `--report-damage`: damage (a failed CRC, an
/// undecodable message) is listed in the report's "damage" instead of failing.
pub fn mcap_check_report_damage(mcap: &Path) -> serde_json::Value {
    let mut cmd = venv::python_command();
    cmd.arg(workspace_root().join("tests/mcap_check.py"))
        .arg(mcap)
        .arg("--report-damage");
    python_json(cmd, "mcap_check.py --report-damage")
}

/// tests/mcap_check.py on `mcap` as every test runs it: its exit status and stderr.
pub fn mcap_check_status(mcap: &Path) -> (Option<i32>, String) {
    let out = venv::python_command()
        .arg(workspace_root().join("tests/mcap_check.py"))
        .arg(mcap)
        .output()
        .expect("run the venv's python");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

/// Run one of the tests' Python scripts (exit 3: a package is missing) and
/// parse the JSON it prints.
pub fn python_json(mut cmd: std::process::Command, script: &str) -> serde_json::Value {
    let out = cmd.output().expect("run the venv's python");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        out.status.code(),
        Some(3),
        "a Python package is missing: {stderr}"
    );
    assert!(out.status.success(), "{script} failed: {stderr}");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{script} prints JSON: {e}"))
}

/// `mbfc run --config config/remote.toml --out OUT`, then `extra`, then a
/// `--set` for each of `sets`: a two-site run on this PC.
pub fn remote_run_args(out: &Path, extra: &[&str], sets: &[String]) -> Vec<String> {
    let mut args: Vec<String> = ["run", "--config", "config/remote.toml", "--out"]
        .into_iter()
        .map(String::from)
        .collect();
    args.push(out.to_string_lossy().to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    for s in sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    args
}

/// The Zenoh endpoint of a bridge's Unix socket named `name` in the private
/// runtime directory (where the bridge puts a relative path), for a client
/// the tests run as this user.
pub fn socket_endpoint(name: &str) -> String {
    let dir = mbfc_protocol::runtime::runtime_dir().expect("the private runtime directory");
    format!("unixsock-stream/{}", dir.join(name).display())
}

/// A domain name no other test (or running system) uses.
pub fn unique_domain(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let tag: String = tag
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(16)
        .collect();
    format!(
        "t{}{}n{}",
        std::process::id(),
        tag,
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The test process standing in for the supervisor and the master: it
/// publishes heartbeats, mode requests and force commands, and reads the
/// servo's state, through the same services the real processes use.
pub mod harness {
    use iceoryx2::prelude::*;
    use mbfc_protocol as proto;
    use mbfc_protocol::{
        ForceCommand, ModeCommand, ModeRequest, ServoState, SupervisorStatus, SystemState,
    };

    pub struct Harness {
        _node: Node<ipc::Service>,
        status: proto::Publisher<SupervisorStatus>,
        mode: proto::Publisher<ModeCommand>,
        force: proto::Publisher<ForceCommand>,
        state: proto::Subscriber<ServoState>,
        seq: u64,
    }

    impl Harness {
        pub fn new(domain: &str) -> Harness {
            let cfg = proto::ipc_config(domain).expect("domain");
            let node = proto::create_node(&cfg, "mbfc-test-harness").expect("node");
            let status = proto::publisher(&node, &proto::SUPERVISOR_STATUS).expect("status");
            let mode = proto::publisher(&node, &proto::MODE_COMMAND).expect("mode");
            let force = proto::publisher(&node, &proto::FORCE_COMMAND).expect("force");
            let state = proto::subscriber(&node, &proto::SERVO_STATE, proto::Reading::Every)
                .expect("state subscriber");
            Harness {
                _node: node,
                status,
                mode,
                force,
                state,
                seq: 0,
            }
        }

        fn next(&mut self) -> (u64, u64) {
            self.seq += 1;
            (self.seq, mbfc_rt::now_ns())
        }

        pub fn heartbeat(&mut self) {
            let (seq, t_ns) = self.next();
            let msg = SupervisorStatus {
                seq,
                t_ns,
                state: SystemState::Enabled as u8,
                ..SupervisorStatus::default()
            };
            let _ = self.status.send_copy(msg);
        }

        /// A SupervisorStatus with this state and reason (heartbeat() sends
        /// Enabled, no reason); how many subscribers it reached (0 on error).
        pub fn status(&mut self, state: SystemState, reason: &str) -> usize {
            let (seq, t_ns) = self.next();
            let mut msg = SupervisorStatus {
                seq,
                t_ns,
                state: state as u8,
                ..SupervisorStatus::default()
            };
            msg.set_reason(reason);
            self.status.send_copy(msg).unwrap_or(0)
        }

        pub fn request(&mut self, request: ModeRequest, controller: u8) {
            let (seq, t_ns) = self.next();
            let _ = self.mode.send_copy(ModeCommand {
                seq,
                t_ns,
                request: request as u8,
                controller,
            });
        }

        pub fn force(&mut self, fx: f64, fy: f64) {
            let (seq, t_ns) = self.next();
            let _ = self.force.send_copy(ForceCommand {
                seq,
                t_ns,
                task_dim: 2,
                fd: [fx, fy, 0.0],
                ..ForceCommand::default()
            });
        }

        /// Every ServoState queued since the last call.
        pub fn states(&mut self) -> Vec<ServoState> {
            let mut out = Vec::new();
            while let Ok(Some(s)) = self.state.receive() {
                out.push(*s);
            }
            out
        }

        /// Run `each` every millisecond for `ms` milliseconds, collecting states.
        pub fn run_for(
            &mut self,
            ms: u64,
            mut each: impl FnMut(&mut Harness, u64),
        ) -> Vec<ServoState> {
            let mut out = Vec::new();
            let start = std::time::Instant::now();
            let mut k = 0;
            while start.elapsed().as_millis() < ms as u128 {
                each(self, k);
                out.extend(self.states());
                k += 1;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            out
        }
    }
}
