//! Support for the workspace's cross-crate tests and benchmarks: finding (and
//! if need be building) the real `mbfc` binary, and scratch directories.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The `mbfc` binary of the same profile as the running test, built on first
/// use. `MBFC_BIN` overrides it (e.g. to test an installed binary).
pub fn mbfc_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("MBFC_BIN") {
            return PathBuf::from(p);
        }
        // Tests run from target/<profile>/deps/; the binary lives in target/<profile>/.
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>/deps layout")
            .to_path_buf();
        let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--quiet", "-p", "mbfc", "--bin", "mbfc"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env("CARGO_TARGET_DIR", &target_dir);
        if !cfg!(debug_assertions) {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build for the mbfc binary");
        assert!(status.success(), "cargo build -p mbfc failed");
        profile_dir.join("mbfc")
    })
}

/// The workspace root (where `config/` lives).
pub fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty scratch directory for one test, under the target directory
/// so CI cleans it with the build.
pub fn scratch_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let base = exe
        .parent()
        .and_then(Path::parent)
        .map_or_else(std::env::temp_dir, |p| p.join("test-scratch"));
    let dir = base.join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// `mbfc` with these arguments, run to completion from the workspace root.
pub fn run_mbfc(args: &[&str]) -> std::process::Output {
    Command::new(mbfc_bin())
        .args(args)
        .current_dir(workspace_root())
        .output()
        .expect("run mbfc")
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

/// A child process that is killed if the test ends without reaping it.
pub struct Process {
    pub child: std::process::Child,
    pub log: PathBuf,
}

impl Process {
    /// `mbfc args…` from the workspace root, stdout and stderr into `log`.
    pub fn spawn(args: &[&str], log: &Path) -> Process {
        let out = std::fs::File::create(log).expect("create log");
        let err = out.try_clone().expect("clone log handle");
        let child = Command::new(mbfc_bin())
            .args(args)
            .current_dir(workspace_root())
            .stdout(out)
            .stderr(err)
            .spawn()
            .expect("spawn mbfc");
        Process {
            child,
            log: log.to_path_buf(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: plain syscall on our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Wait up to `timeout` for the exit status.
    pub fn wait_timeout(
        &mut self,
        timeout: std::time::Duration,
    ) -> Option<std::process::ExitStatus> {
        let until = std::time::Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            if std::time::Instant::now() >= until {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The test process standing in for the supervisor and the master: it
/// publishes heartbeats, mode requests and force commands, and reads the
/// servo's state, through the same services the real processes use.
pub mod harness {
    use iceoryx2::port::publisher::Publisher;
    use iceoryx2::port::subscriber::Subscriber;
    use iceoryx2::prelude::*;
    use mbfc_protocol as proto;
    use mbfc_protocol::{
        ForceCommand, ModeCommand, ModeRequest, ServoState, SupervisorStatus, SystemState,
    };

    pub struct Harness {
        _node: Node<ipc::Service>,
        status: Publisher<ipc::Service, SupervisorStatus, ()>,
        mode: Publisher<ipc::Service, ModeCommand, ()>,
        force: Publisher<ipc::Service, ForceCommand, ()>,
        state: Subscriber<ipc::Service, ServoState, ()>,
        seq: u64,
    }

    impl Harness {
        pub fn new(domain: &str) -> Harness {
            let cfg = proto::ipc_config(domain).expect("domain");
            let node = proto::create_node(&cfg, "mbfc-test-harness").expect("node");
            let status = proto::open_topic::<SupervisorStatus>(&node, &proto::SUPERVISOR_STATUS)
                .expect("status service")
                .publisher_builder()
                .create()
                .expect("status publisher");
            let mode = proto::open_topic::<ModeCommand>(&node, &proto::MODE_COMMAND)
                .expect("mode service")
                .publisher_builder()
                .create()
                .expect("mode publisher");
            let force = proto::open_topic::<ForceCommand>(&node, &proto::FORCE_COMMAND)
                .expect("force service")
                .publisher_builder()
                .create()
                .expect("force publisher");
            let state = proto::open_topic::<ServoState>(&node, &proto::SERVO_STATE)
                .expect("state service")
                .subscriber_builder()
                .buffer_size(proto::SERVO_STATE.qos.buffer)
                .create()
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

/// The test process as an operator and observer of a full system (a real
/// supervisor owns the heartbeat): operator requests, supervisor status,
/// servo states and the master's commands.
pub mod operator {
    use iceoryx2::port::publisher::Publisher;
    use iceoryx2::port::subscriber::Subscriber;
    use iceoryx2::prelude::*;
    use mbfc_protocol as proto;
    use mbfc_protocol::{
        ForceCommand, ModeRequest, OperatorCommand, ServoState, SupervisorStatus, SystemState,
    };
    use std::time::{Duration, Instant};

    pub struct Operator {
        _node: Node<ipc::Service>,
        operator: Publisher<ipc::Service, OperatorCommand, ()>,
        status: Subscriber<ipc::Service, SupervisorStatus, ()>,
        states: Subscriber<ipc::Service, ServoState, ()>,
        forces: Subscriber<ipc::Service, ForceCommand, ()>,
        seq: u64,
        pub last_status: Option<SupervisorStatus>,
        pub statuses: Vec<SupervisorStatus>,
        pub servo_states: Vec<ServoState>,
        pub force_commands: Vec<(u64, ForceCommand)>,
    }

    impl Operator {
        pub fn new(domain: &str) -> Operator {
            let cfg = proto::ipc_config(domain).expect("domain");
            let node = proto::create_node(&cfg, "mbfc-test-operator").expect("node");
            let operator = proto::open_topic::<OperatorCommand>(&node, &proto::OPERATOR_COMMAND)
                .expect("operator service")
                .publisher_builder()
                .create()
                .expect("operator publisher");
            let status = proto::open_topic::<SupervisorStatus>(&node, &proto::SUPERVISOR_STATUS)
                .expect("status service")
                .subscriber_builder()
                .buffer_size(proto::SUPERVISOR_STATUS.qos.buffer)
                .create()
                .expect("status subscriber");
            let states = proto::open_topic::<ServoState>(&node, &proto::SERVO_STATE)
                .expect("state service")
                .subscriber_builder()
                .buffer_size(proto::SERVO_STATE.qos.buffer)
                .create()
                .expect("state subscriber");
            let forces = proto::open_topic::<ForceCommand>(&node, &proto::FORCE_COMMAND)
                .expect("force service")
                .subscriber_builder()
                .buffer_size(proto::FORCE_COMMAND.qos.buffer)
                .create()
                .expect("force subscriber");
            Operator {
                _node: node,
                operator,
                status,
                states,
                forces,
                seq: 0,
                last_status: None,
                statuses: Vec::new(),
                servo_states: Vec::new(),
                force_commands: Vec::new(),
            }
        }

        pub fn request(&mut self, request: ModeRequest) {
            self.seq += 1;
            let _ = self.operator.send_copy(OperatorCommand {
                seq: self.seq,
                t_ns: mbfc_rt::now_ns(),
                request: request as u8,
                controller: 0,
            });
        }

        pub fn poll(&mut self) {
            let now = mbfc_rt::now_ns();
            while let Ok(Some(s)) = self.status.receive() {
                self.last_status = Some(*s);
                self.statuses.push(*s);
            }
            while let Ok(Some(s)) = self.states.receive() {
                self.servo_states.push(*s);
            }
            while let Ok(Some(f)) = self.forces.receive() {
                self.force_commands.push((now, *f));
            }
        }

        pub fn state(&self) -> Option<SystemState> {
            self.last_status.and_then(|s| SystemState::from_u8(s.state))
        }

        /// Poll until the supervisor is in `state` (or panic after `timeout`).
        pub fn wait_for(&mut self, state: SystemState, timeout: Duration) -> SupervisorStatus {
            let t0 = Instant::now();
            loop {
                self.poll();
                if self.state() == Some(state) {
                    return self.last_status.expect("status");
                }
                assert!(
                    t0.elapsed() < timeout,
                    "supervisor never reached {} (now {:?}: {})",
                    state.name(),
                    self.state().map(|s| s.name()),
                    self.last_status
                        .map(|s| s.reason().to_string())
                        .unwrap_or_default()
                );
                std::thread::sleep(Duration::from_millis(2));
            }
        }

        /// Poll for `ms` milliseconds.
        pub fn watch(&mut self, ms: u64) {
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_millis(ms) {
                self.poll();
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
}
