//! Starting, watching and stopping the system's processes: what `mbfc run`
//! does once, and what `mbfc faults` does to each case of its matrix.

use crate::monitor::Monitor;
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{ModeRequest, SystemState};
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// One process of the system.
pub struct Proc {
    pub name: &'static str,
    child: Child,
    pub log: PathBuf,
    /// Exit status once reaped.
    pub status: Option<ExitStatus>,
    /// Killed on purpose (a fault case): its death is not a failure.
    pub killed: bool,
}

impl Proc {
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// SIGTERM, then SIGKILL if it has not exited within `timeout`.
    pub fn stop(&mut self, timeout: Duration) -> Result<ExitStatus, String> {
        if let Some(s) = self.exited() {
            return Ok(s);
        }
        self.signal(libc::SIGCONT);
        self.signal(libc::SIGTERM);
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.exited() {
                return Ok(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        self.status = self.child.wait().ok();
        Err(format!(
            "{} did not stop within {:?} of SIGTERM; killed",
            self.name, timeout
        ))
    }

    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(8)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Exclusive per-domain lock, held while a system runs (flock: released by
/// the kernel even if this process is killed).
pub struct DomainLock(#[allow(dead_code)] File);

pub fn lock_domain(domain: &str) -> Result<DomainLock, String> {
    let path = PathBuf::from(format!("/tmp/mbfc-run-{domain}.lock"));
    let file = File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    // SAFETY: flock on a file we own.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(format!(
            "another `mbfc run` is already running in ipc domain {domain:?} ({}); \
             stop it first, or give this one its own domain with --set ipc.domain=NAME",
            path.display()
        ));
    }
    Ok(DomainLock(file))
}

/// How to start a system.
#[derive(Debug, Clone, Default)]
pub struct StartOptions {
    pub allow_nonpassive: bool,
    pub logger: bool,
    pub tui: bool,
    /// Start `mbfc drive-sim` (virtual CANopen drives) before the servo.
    pub drive_sim: bool,
}

impl StartOptions {
    /// What `config` asks for: the logger per `run.logger`, the drive
    /// simulator for an emulated CAN bus (`can.start_drive_sim`).
    pub fn for_config(config: &Config) -> Self {
        StartOptions {
            allow_nonpassive: false,
            logger: config.run.logger,
            tui: false,
            drive_sim: config.servo.backend == mbfc_config::Backend::Can
                && config.can.start_drive_sim,
        }
    }
}

/// A running system: its run folder, processes and the monitor's view.
pub struct System {
    pub dir: PathBuf,
    pub monitor: Monitor,
    pub procs: Vec<Proc>,
    pub ipc: iceoryx2::config::Config,
    common: Vec<String>,
    timeout: Duration,
    logs_started: usize,
    _lock: DomainLock,
}

/// The stop order: disable, then master, supervisor, servo (it writes
/// timing.json), the drive simulator, and the logger last so it records the end.
pub const STOP_ORDER: [&str; 5] = ["master", "supervisor", "servo", "drive-sim", "logger"];

impl System {
    /// Lock the domain, write the run folder's config, subscribe. Nothing runs yet.
    pub fn prepare(config: &Config, dir: &Path, opts: &StartOptions) -> Result<System, String> {
        let lock = lock_domain(&config.ipc.domain)?;
        let ipc = proto::ipc_config(&config.ipc.domain).map_err(|e| e.to_string())?;
        if proto::live_node_exists(&ipc, proto::node::SERVO) {
            return Err(format!(
                "a servo is already running in ipc domain {:?}; stop it, or use --set ipc.domain=NAME",
                config.ipc.domain
            ));
        }
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create the run folder {}: {e}", dir.display()))?;
        let config_path = dir.join("config.toml");
        std::fs::write(&config_path, config.to_toml())
            .map_err(|e| format!("cannot write {}: {e}", config_path.display()))?;
        let mut common = vec!["--config".to_string(), config_path.display().to_string()];
        if opts.allow_nonpassive {
            common.push("--allow-nonpassive".to_string());
        }
        // The monitor subscribes before anything starts, so it sees every state.
        let monitor = Monitor::new(&config.ipc.domain)?;
        Ok(System {
            dir: dir.to_path_buf(),
            monitor,
            procs: Vec::new(),
            ipc,
            common,
            timeout: Duration::from_secs_f64(config.run.startup_timeout_s),
            logs_started: 0,
            _lock: lock,
        })
    }

    fn args(&self, name: &str, extra: &[String]) -> Vec<String> {
        let mut a = vec![name.to_string()];
        a.extend(self.common.iter().cloned());
        a.extend(extra.iter().cloned());
        a
    }

    /// Start `name` (servo, supervisor, master, logger) and wait until it is up.
    pub fn start(&mut self, name: &'static str, extra: &[String]) -> Result<(), String> {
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
        if name == "logger" {
            let file = if self.logs_started == 0 {
                "log.mcap".to_string()
            } else {
                format!("log.{}.mcap", self.logs_started)
            };
            self.logs_started += 1;
            extra.extend([
                "--out".to_string(),
                self.dir.join(file).display().to_string(),
            ]);
        }
        let out =
            File::create(&log).map_err(|e| format!("cannot create {}: {e}", log.display()))?;
        let err = out.try_clone().map_err(|e| e.to_string())?;
        let exe =
            std::env::current_exe().map_err(|e| format!("cannot find the mbfc executable: {e}"))?;
        let child = Command::new(exe)
            .args(self.args(name, &extra))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| format!("cannot start {name}: {e}"))?;
        // Earlier instances of the same process are gone (killed or stopped).
        self.procs.push(Proc {
            name,
            child,
            log,
            status: None,
            killed: false,
        });
        let node = match name {
            "servo" => proto::node::SERVO,
            "supervisor" => proto::node::SUPERVISOR,
            "master" => proto::node::MASTER,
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
    pub fn kill(&mut self, name: &str, sig: i32) -> Result<u64, String> {
        let p = self
            .proc(name)
            .ok_or_else(|| format!("no {name} is running"))?;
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

    pub fn wait_until(
        &mut self,
        name: &str,
        mut ready: impl FnMut(&mut Monitor) -> bool,
    ) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            if ready(&mut self.monitor) {
                return Ok(());
            }
            if let Some(p) = self.proc(name)
                && let Some(s) = p.exited()
            {
                return Err(format!(
                    "{name} failed to start ({s}); its log ends with:\n{}",
                    p.log_tail()
                ));
            }
            if t0.elapsed() > self.timeout {
                return Err(format!("{name} did not come up within {:?}", self.timeout));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Wait until the supervisor reports `want`.
    pub fn wait_for_state(&mut self, want: SystemState) -> Result<(), String> {
        self.wait_until("supervisor", |m| {
            m.poll();
            m.system_state() == Some(want)
        })
    }

    /// Start everything in the order `mbfc run` uses: logger, supervisor,
    /// master, and the servo last (its ports connect to every peer during
    /// its warm-up, so its real-time loop never maps a new one).
    pub fn start_all(&mut self, opts: &StartOptions) -> Result<(), String> {
        if opts.logger {
            self.start("logger", &[])?;
        }
        let sup = if opts.tui {
            vec!["--tui".to_string()]
        } else {
            vec![]
        };
        self.start("supervisor", &sup)?;
        self.start("master", &[])?;
        if opts.drive_sim {
            self.start("drive-sim", &[])?;
        }
        self.start("servo", &[])?;
        self.wait_for_state(SystemState::Standby)?;
        self.wait_until("master", |m| m.poll().force_commands > 0)
    }

    /// Ask the supervisor to enable, as an operator would, until it has.
    pub fn enable(&mut self) -> Result<(), String> {
        let t0 = Instant::now();
        while self.monitor.system_state() != Some(SystemState::Enabled) {
            if t0.elapsed() > Duration::from_secs(2) {
                return Err(format!(
                    "the supervisor did not enable (state {:?}: {})",
                    self.monitor.system_state().map(|s| s.name()),
                    self.monitor.reason()
                ));
            }
            self.monitor.operator(ModeRequest::Enable, 0);
            std::thread::sleep(Duration::from_millis(20));
            self.monitor.poll();
        }
        Ok(())
    }

    /// Poll the monitor for `d`.
    pub fn watch(&mut self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d {
            self.monitor.poll();
            std::thread::sleep(Duration::from_millis(2));
        }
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
                    Err(e) => ("killed".to_string(), Some(e.clone())),
                };
                out.push((name.to_string(), exit, failure));
            }
        }
        out
    }
}
