//! Starting, watching and stopping the system's processes: what `mbfc run`
//! does once, and what `mbfc faults` does to each case of its matrix.

use crate::monitor::Monitor;
use crate::terminal::TerminalGuard;
use crate::{Proc, SpawnOptions, SystemError};
use mbfc_config::{BridgeRole, Config};
use mbfc_protocol as proto;
use mbfc_protocol::runtime;
use mbfc_protocol::{ModeRequest, SystemState};
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Exclusive per-domain lock, held while a system runs (flock: released by
/// the kernel even if this process is killed).
pub struct DomainLock(#[allow(dead_code)] File);

/// Take the domain's run lock, or say who holds it. The lock file is in the
/// user's private runtime directory, opened without following symlinks, and
/// refused if another user owns it (see [`mbfc_protocol::runtime`]).
pub fn lock_domain(domain: &str) -> Result<DomainLock, SystemError> {
    let path = runtime::runtime_dir()?.join(format!("run-{domain}.lock"));
    let file = runtime::open_private_file(&path)?;
    // SAFETY: flock on a file we own.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(SystemError::DomainLocked {
            domain: domain.to_string(),
            path,
        });
    }
    Ok(DomainLock(file))
}

/// How to start a system.
#[derive(Debug, Clone)]
pub struct StartOptions {
    /// The `mbfc` binary whose subcommands are the processes.
    pub exe: PathBuf,
    pub allow_nonpassive: bool,
    pub logger: bool,
    pub tui: bool,
    /// The logger serves the live view (`mbfc logger --live`).
    pub live: bool,
    /// Start `mbfc drive-sim` (virtual CANopen drives) before the servo.
    pub drive_sim: bool,
    /// Which site this system is (`bridge.role`): all of it on one PC, the
    /// robot's site with a bridge instead of the master, or the operator's.
    pub role: BridgeRole,
}

impl StartOptions {
    /// What `config` asks for: the logger per `run.logger`, the drive
    /// simulator for an emulated CAN bus (`can.start_drive_sim`); the
    /// processes are subcommands of `exe`.
    pub fn for_config(config: &Config, exe: &Path) -> Self {
        StartOptions {
            exe: exe.to_path_buf(),
            allow_nonpassive: false,
            logger: config.run.logger,
            tui: false,
            live: false,
            drive_sim: config.servo.backend == mbfc_config::Backend::Can
                && config.can.start_drive_sim,
            role: config.bridge.role,
        }
    }
}

/// A running system: its run folder, processes and the monitor's view.
pub struct System {
    pub dir: PathBuf,
    pub monitor: Monitor,
    pub procs: Vec<Proc>,
    pub ipc: iceoryx2::config::Config,
    exe: PathBuf,
    common: Vec<String>,
    timeout: Duration,
    logs_started: usize,
    /// The supervisor draws its dashboard on the user's terminal.
    tui: bool,
    /// The terminal's settings from before the dashboard, put back once the
    /// supervisor is gone.
    terminal: Option<TerminalGuard>,
    _lock: DomainLock,
}

/// The signal a child gets if this process dies (SIGKILL, a crash, the OOM
/// killer): the children never outlive the system's parent. The servo takes
/// SIGHUP as a safe stop (damping, then torque off); the logger and the
/// drive simulator as "finish once the servo has stopped", so the log holds
/// the torque going off and the drives carry the safe stop out. The others
/// just stop.
pub fn death_signal(name: &str) -> i32 {
    match name {
        "servo" | "logger" | "drive-sim" => libc::SIGHUP,
        _ => libc::SIGTERM,
    }
}

/// The stop order: disable, then master, supervisor, servo (it writes
/// timing.json), the drive simulator, the bridge, and the logger last so it
/// records the end.
pub const STOP_ORDER: [&str; 6] = [
    "master",
    "supervisor",
    "servo",
    "drive-sim",
    "bridge",
    "logger",
];

impl System {
    /// Lock the domain, write the run folder's config, subscribe. Nothing runs yet.
    pub fn prepare(
        config: &Config,
        dir: &Path,
        opts: &StartOptions,
    ) -> Result<System, SystemError> {
        let lock = lock_domain(&config.ipc.domain)?;
        let ipc = proto::ipc_config(&config.ipc.domain).map_err(|e| match e {
            proto::ProtocolError::Runtime(e) => SystemError::Runtime(e),
            e => SystemError::ipc("configure the domain", e),
        })?;
        if proto::live_node_exists(&ipc, proto::node::SERVO) {
            return Err(SystemError::ServoRunning {
                domain: config.ipc.domain.clone(),
            });
        }
        std::fs::create_dir_all(dir)
            .map_err(|e| SystemError::io("create the run folder", dir, e))?;
        let config_path = dir.join("config.toml");
        std::fs::write(&config_path, config.to_toml())
            .map_err(|e| SystemError::io("write", &config_path, e))?;
        let mut common = vec!["--config".to_string(), config_path.display().to_string()];
        if opts.allow_nonpassive {
            common.push("--allow-nonpassive".to_string());
        }
        // The monitor subscribes before anything starts, so it sees every state.
        let mut monitor = Monitor::new(&config.ipc.domain)?;
        monitor.set_press_direction(config.wall.normal);
        let wall = mbfc_scenario::WallGeometry::from_config(config);
        monitor.track_figures(wall);
        if config.coupling_at_servo() && config.bridge.role != mbfc_config::BridgeRole::Master {
            monitor.track_channel(wall);
        }
        Ok(System {
            dir: dir.to_path_buf(),
            monitor,
            procs: Vec::new(),
            ipc,
            exe: opts.exe.clone(),
            common,
            timeout: Duration::from_secs_f64(config.run.startup_timeout_s),
            logs_started: 0,
            tui: opts.tui,
            terminal: if opts.tui {
                TerminalGuard::save()
            } else {
                None
            },
            _lock: lock,
        })
    }

    fn args(&self, name: &str, extra: &[String]) -> Vec<String> {
        let mut a = vec![name.to_string()];
        a.extend(self.common.iter().cloned());
        a.extend(extra.iter().cloned());
        a
    }

    /// Start `name` (servo, supervisor, master, logger, drive-sim) and wait until it is up.
    pub fn start(&mut self, name: &'static str, extra: &[String]) -> Result<(), SystemError> {
        let restarts = self.procs.iter().filter(|p| p.name == name).count();
        let log = if restarts == 0 {
            self.dir.join(format!("{name}.log"))
        } else {
            self.dir.join(format!("{name}.{restarts}.log"))
        };
        let mut extra = extra.to_vec();
        if name == "servo" && restarts == 0 {
            extra.extend([
                "--timing-json".to_string(),
                self.dir.join("timing.json").display().to_string(),
            ]);
        }
        if name == "drive-sim" && restarts == 0 {
            extra.extend([
                "--summary-json".to_string(),
                self.dir.join("drive-sim.json").display().to_string(),
            ]);
        }
        if name == "logger" {
            let file = if self.logs_started == 0 {
                "log.mcap".to_string()
            } else {
                format!("log.{}.mcap", self.logs_started)
            };
            self.logs_started += 1;
            // The processes' output files of the run folder become the log's /log channel.
            extra.extend([
                "--out".to_string(),
                self.dir.join(file).display().to_string(),
                "--process-logs".to_string(),
                self.dir.display().to_string(),
            ]);
        }
        let opts = SpawnOptions {
            death_signal: Some(death_signal(name)),
            // The dashboard reads the terminal: it stays in its foreground group.
            own_group: !(name == "supervisor" && self.tui),
            terminal: name == "supervisor" && self.tui,
        };
        let proc = Proc::spawn_with(&self.exe, name, &self.args(name, &extra), &log, opts)?;
        // Earlier instances of the same process are gone (killed or stopped).
        self.procs.push(proc);
        let node = match name {
            "servo" => proto::node::SERVO,
            "supervisor" => proto::node::SUPERVISOR,
            "master" => proto::node::MASTER,
            "bridge" => proto::node::BRIDGE,
            _ => proto::node::LOGGER,
        };
        let before = self.monitor.poll().states;
        let ipc = self.ipc.clone();
        let log = self.procs.last().map(|p| p.log.clone()).unwrap_or_default();
        self.wait_until(name, |m| match name {
            "servo" => m.poll().states > before,
            // The drive simulator is not on iceoryx2: it says when its bus is up.
            "drive-sim" => {
                std::fs::read_to_string(&log).is_ok_and(|t| t.contains("on cannelloni udp"))
            }
            _ => proto::live_node_exists(&ipc, node),
        })
    }

    /// Kill the newest instance of a process on purpose (fault injection).
    pub fn kill(&mut self, name: &str, sig: i32) -> Result<u64, SystemError> {
        let p = self.proc(name).ok_or_else(|| SystemError::NotRunning {
            name: name.to_string(),
        })?;
        if sig == libc::SIGKILL {
            p.killed = true;
        }
        p.signal(sig);
        Ok(mbfc_rt::now_ns())
    }

    /// The newest instance of a process.
    pub fn proc(&mut self, name: &str) -> Option<&mut Proc> {
        self.procs.iter_mut().rev().find(|p| p.name == name)
    }

    /// Poll until `ready` holds; an error if process `name` exits first
    /// or the start-up timeout passes.
    pub fn wait_until(
        &mut self,
        name: &str,
        mut ready: impl FnMut(&mut Monitor) -> bool,
    ) -> Result<(), SystemError> {
        let t0 = Instant::now();
        loop {
            if ready(&mut self.monitor) {
                return Ok(());
            }
            if let Some(p) = self.proc(name)
                && let Some(s) = p.exited()
            {
                return Err(SystemError::StartFailed {
                    name: name.to_string(),
                    status: s,
                    log_tail: p.log_tail(),
                });
            }
            if t0.elapsed() > self.timeout {
                return Err(SystemError::StartTimeout {
                    name: name.to_string(),
                    timeout: self.timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Wait until the supervisor reports `want`.
    pub fn wait_for_state(&mut self, want: SystemState) -> Result<(), SystemError> {
        match self.wait_until("supervisor", |m| {
            m.poll();
            m.system_state() == Some(want)
        }) {
            Err(SystemError::StartTimeout { .. }) => Err(SystemError::StateTimeout {
                want: want.name(),
                state: self
                    .monitor
                    .system_state()
                    .map_or("?", |s| s.name())
                    .to_string(),
                reason: self.monitor.reason(),
            }),
            other => other,
        }
    }

    /// Start everything in the order `mbfc run` uses: logger, supervisor,
    /// master, and the servo last (its ports connect to every peer during
    /// its warm-up, so its real-time loop never maps a new one).
    pub fn start_all(&mut self, opts: &StartOptions) -> Result<(), SystemError> {
        if opts.logger {
            let live = if opts.live {
                vec!["--live".to_string()]
            } else {
                vec![]
            };
            self.start("logger", &live)?;
        }
        let sup = if opts.tui {
            vec!["--tui".to_string()]
        } else {
            vec![]
        };
        if opts.role == BridgeRole::Master {
            // The operator's site: the robot's state comes through the bridge.
            self.start("bridge", &[])?;
            return self.start("master", &[]);
        }
        self.start("supervisor", &sup)?;
        if opts.role == BridgeRole::Slave {
            self.start("bridge", &[])?;
        } else {
            self.start("master", &[])?;
        }
        if opts.drive_sim {
            self.start("drive-sim", &[])?;
        }
        self.start("servo", &[])?;
        self.wait_for_state(SystemState::Standby)?;
        if opts.role == BridgeRole::Off {
            self.wait_for_master()?;
        }
        Ok(())
    }

    /// Wait until the master's commands arrive (from its process, or
    /// through the bridge from the other site).
    pub fn wait_for_master(&mut self) -> Result<(), SystemError> {
        let name = if self.proc("bridge").is_some() {
            "bridge"
        } else {
            "master"
        };
        self.wait_until(name, |m| m.poll().force_commands > 0)
    }

    /// Ask the supervisor to enable, as an operator would, until it has.
    pub fn enable(&mut self) -> Result<(), SystemError> {
        let t0 = Instant::now();
        while self.monitor.system_state() != Some(SystemState::Enabled) {
            if t0.elapsed() > Duration::from_secs(2) {
                return Err(SystemError::StateTimeout {
                    want: SystemState::Enabled.name(),
                    state: self
                        .monitor
                        .system_state()
                        .map_or("?", |s| s.name())
                        .to_string(),
                    reason: self.monitor.reason(),
                });
            }
            self.monitor.operator(ModeRequest::Enable, 0);
            std::thread::sleep(Duration::from_millis(20));
            self.monitor.poll();
        }
        Ok(())
    }

    /// Poll the monitor for `d`.
    pub fn watch(&mut self, d: Duration) {
        self.monitor.watch(d);
    }

    /// Processes of the current instances that have died.
    pub fn dead(&mut self) -> Vec<String> {
        let mut out = Vec::new();
        for name in STOP_ORDER {
            if let Some(p) = self.proc(name)
                && let Some(s) = p.exited()
            {
                out.push(format!(
                    "{name} died during the run ({s}); its log ends with:\n{}",
                    p.log_tail()
                ));
            }
        }
        out
    }

    /// Disable, then stop every process in [`STOP_ORDER`]; (name, exit, failure).
    pub fn stop_all(&mut self) -> Vec<(String, String, Option<String>)> {
        self.monitor.operator(ModeRequest::Disable, 0);
        std::thread::sleep(Duration::from_millis(30));
        self.monitor.poll();
        let mut out = Vec::new();
        for name in STOP_ORDER {
            let mut i = self.procs.len();
            while i > 0 {
                i -= 1;
                if self.procs[i].name != name {
                    continue;
                }
                let newest = self.procs[i + 1..].iter().all(|p| p.name != name);
                let already = self.procs[i].exited();
                let result = self.procs[i].stop(Duration::from_secs(3));
                self.monitor.poll();
                if !newest {
                    // Earlier instances were killed on purpose (fault cases).
                    continue;
                }
                let p = &self.procs[i];
                if p.killed {
                    out.push((name.to_string(), "killed (on purpose)".to_string(), None));
                    continue;
                }
                let (exit, failure) = match &result {
                    Ok(s) if s.success() => ("0".to_string(), None),
                    Ok(s) => (
                        s.to_string(),
                        Some(format!(
                            "{name} {} {s}; its log ends with:\n{}",
                            if already.is_some() {
                                "had exited with"
                            } else {
                                "exited with"
                            },
                            p.log_tail()
                        )),
                    ),
                    Err(e) => ("killed".to_string(), Some(e.to_string())),
                };
                out.push((name.to_string(), exit, failure));
            }
            if name == "supervisor" {
                // Killed, or failed: it may have left the terminal raw and in
                // its alternate screen.
                let crashed = self
                    .proc("supervisor")
                    .and_then(|p| p.status)
                    .is_none_or(|s| !s.success());
                self.restore_terminal(crashed);
            }
        }
        out
    }

    /// Put the terminal back as it was before the dashboard, whatever the
    /// supervisor left it in (it may have been killed mid-draw).
    pub fn restore_terminal(&mut self, crashed: bool) {
        if let Some(t) = self.terminal.as_mut() {
            t.restore(crashed);
        }
    }
}
