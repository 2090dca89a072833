//! `mbfc run`: the whole system as separate OS processes — servo,
//! supervisor, master and logger — started, checked, enabled, run for the
//! scenario, stopped in order and reaped; a run folder with the summary,
//! timing, logs and plots.

use crate::cli::{CtlArgs, CtlRequest, RunArgs};
use crate::monitor::Monitor;
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{ModeRequest, SystemState};
use mbfc_scenario::{TrackingFigures, WallGeometry};
use serde::Serialize;
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Exit status when the run started but something failed.
const EXIT_RUN_FAILED: u8 = 1;

struct Child_ {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

impl Child_ {
    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    fn stop(&mut self, timeout: Duration) -> Result<std::process::ExitStatus, String> {
        if let Some(s) = self.exited() {
            return Ok(s);
        }
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.exited() {
                return Ok(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        Err(format!(
            "{} did not stop within {:?} of SIGTERM; killed",
            self.name, timeout
        ))
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(8)..].join("\n")
    }
}

impl Drop for Child_ {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Exclusive per-domain lock, held for the whole run (flock: released by the
/// kernel even if this process is killed).
struct RunLock(#[allow(dead_code)] File);

fn lock_domain(domain: &str) -> Result<RunLock, String> {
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
    Ok(RunLock(file))
}

fn timestamp() -> String {
    // SAFETY: time and localtime_r with valid pointers.
    unsafe {
        let t = libc::time(std::ptr::null_mut());
        let mut tm: libc::tm = std::mem::zeroed();
        libc::localtime_r(&t, &mut tm);
        format!(
            "{:04}{:02}{:02}-{:02}{:02}{:02}",
            tm.tm_year + 1900,
            tm.tm_mon + 1,
            tm.tm_mday,
            tm.tm_hour,
            tm.tm_min,
            tm.tm_sec
        )
    }
}

fn spawn(name: &'static str, args: &[String], dir: &Path) -> Result<Child_, String> {
    let log = dir.join(format!("{name}.log"));
    let out = File::create(&log).map_err(|e| format!("cannot create {}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let exe =
        std::env::current_exe().map_err(|e| format!("cannot find the mbfc executable: {e}"))?;
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| format!("cannot start {name}: {e}"))?;
    Ok(Child_ { name, child, log })
}

#[derive(Debug, Serialize)]
struct TransitionOut {
    t_s: f64,
    from: String,
    to: String,
    reason: String,
}

#[derive(Debug, Serialize)]
struct ProcessOut {
    name: String,
    exit: String,
}

#[derive(Debug, Serialize)]
struct Summary {
    ok: bool,
    failures: Vec<String>,
    controller: String,
    domain: String,
    duration_s: f64,
    wall_time_s: f64,
    states_received: usize,
    states_missing: u64,
    figures: Option<TrackingFigures>,
    timing: Option<serde_json::Value>,
    transitions: Vec<TransitionOut>,
    processes: Vec<ProcessOut>,
}

pub fn run(args: RunArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let interrupted = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, interrupted.clone());
    }
    match run_system(&config, &args, &interrupted) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(EXIT_RUN_FAILED),
        Err(e) => {
            eprintln!("mbfc run: {e}");
            ExitCode::from(EXIT_RUN_FAILED)
        }
    }
}

fn run_system(config: &Config, args: &RunArgs, interrupted: &AtomicBool) -> Result<bool, String> {
    let started = Instant::now();
    let domain = config.ipc.domain.clone();
    let _lock = lock_domain(&domain)?;
    let ipc = proto::ipc_config(&domain).map_err(|e| e.to_string())?;
    if proto::live_node_exists(&ipc, proto::node::SERVO) {
        return Err(format!(
            "a servo is already running in ipc domain {domain:?}; stop it, or use --set ipc.domain=NAME"
        ));
    }
    let duration = args.duration.unwrap_or(config.telerobotic.duration_s);
    if !(duration.is_finite() && duration > 0.0) {
        return Err(format!(
            "invalid --duration {duration}: must be a positive number of seconds"
        ));
    }
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(&config.run.out_dir).join(timestamp()));
    std::fs::create_dir_all(&dir)
        .map_err(|e| format!("cannot create the run folder {}: {e}", dir.display()))?;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml())
        .map_err(|e| format!("cannot write {}: {e}", config_path.display()))?;
    println!(
        "mbfc run: {} for {duration} s in {}",
        config.control.controller,
        dir.display()
    );

    // The monitor subscribes before anything starts, so it sees every state.
    let mut monitor = Monitor::new(&domain)?;
    let common = {
        let mut a = vec!["--config".to_string(), config_path.display().to_string()];
        if args.config.allow_nonpassive {
            a.push("--allow-nonpassive".to_string());
        }
        a
    };
    let with = |cmd: &[&str], extra: &[String]| -> Vec<String> {
        cmd.iter()
            .map(|s| s.to_string())
            .chain(common.iter().cloned())
            .chain(extra.iter().cloned())
            .collect()
    };
    let timeout = Duration::from_secs_f64(config.run.startup_timeout_s);
    let mut children: Vec<Child_> = Vec::new();
    let mut failures: Vec<String> = Vec::new();

    let startup = (|| -> Result<(), String> {
        if config.run.logger {
            let mcap = dir.join("log.mcap").display().to_string();
            children.push(spawn(
                "logger",
                &with(&["logger"], &["--out".to_string(), mcap]),
                &dir,
            )?);
            wait_until(&mut children, timeout, "logger", || {
                proto::live_node_exists(&ipc, proto::node::LOGGER)
            })?;
        }
        // The servo starts last: its ports then connect to every peer during
        // its warm-up, and its real-time loop never has to map a new one.
        let mut sup_args = vec![];
        if args.tui {
            sup_args.push("--tui".to_string());
        }
        children.push(spawn(
            "supervisor",
            &with(&["supervisor"], &sup_args),
            &dir,
        )?);
        wait_until(&mut children, timeout, "supervisor", || {
            proto::live_node_exists(&ipc, proto::node::SUPERVISOR)
        })?;
        children.push(spawn("master", &with(&["master"], &[]), &dir)?);
        wait_until(&mut children, timeout, "master", || {
            proto::live_node_exists(&ipc, proto::node::MASTER)
        })?;
        let timing = dir.join("timing.json").display().to_string();
        children.push(spawn(
            "servo",
            &with(&["servo"], &["--timing-json".to_string(), timing]),
            &dir,
        )?);
        wait_until(&mut children, timeout, "servo", || {
            monitor.poll().states > 0
        })?;
        wait_until(&mut children, timeout, "supervisor", || {
            monitor.poll();
            monitor.system_state() == Some(SystemState::Standby)
        })?;
        wait_until(&mut children, timeout, "master", || {
            monitor.poll().force_commands > 0
        })?;
        // Enable, as an operator would.
        let t0 = Instant::now();
        while monitor.system_state() != Some(SystemState::Enabled) {
            if t0.elapsed() > Duration::from_secs(2) {
                return Err(format!(
                    "the supervisor did not enable (state {:?}: {})",
                    monitor.system_state().map(|s| s.name()),
                    monitor.reason()
                ));
            }
            monitor.operator(ModeRequest::Enable, 0);
            std::thread::sleep(Duration::from_millis(20));
            monitor.poll();
        }
        Ok(())
    })();
    if let Err(e) = startup {
        failures.push(e.clone());
        eprintln!("mbfc run: {e}");
        for c in children.iter_mut() {
            if let Some(s) = c.exited() {
                eprintln!(
                    "mbfc run: {} exited ({s}); its log ends with:\n{}",
                    c.name,
                    c.log_tail()
                );
            }
        }
    }

    let enabled_at = Instant::now();
    let mut last_progress = Instant::now();
    let mut interrupted_run = false;
    while failures.is_empty() && enabled_at.elapsed().as_secs_f64() < duration {
        std::thread::sleep(Duration::from_millis(5));
        monitor.poll();
        if interrupted.load(Ordering::Relaxed) {
            interrupted_run = true;
            failures.push("interrupted (Ctrl-C): stopped early".to_string());
            break;
        }
        for c in children.iter_mut() {
            if let Some(s) = c.exited() {
                failures.push(format!(
                    "{} died during the run ({s}); its log ends with:\n{}",
                    c.name,
                    c.log_tail()
                ));
            }
        }
        if let Some(st @ (SystemState::Fault | SystemState::SafeStop)) = monitor.system_state() {
            failures.push(format!(
                "the supervisor went to {}: {}",
                st.name(),
                monitor.reason()
            ));
        }
        if last_progress.elapsed() >= Duration::from_secs(1) {
            last_progress = Instant::now();
            println!(
                "{}",
                monitor.progress_line(enabled_at.elapsed().as_secs_f64(), duration)
            );
        }
    }

    // Stop in order: disable, then the master, the supervisor, the servo
    // (it writes timing.json), and the logger last so it records the end.
    monitor.operator(ModeRequest::Disable, 0);
    std::thread::sleep(Duration::from_millis(30));
    monitor.poll();
    let mut processes = Vec::new();
    for name in ["master", "supervisor", "servo", "logger"] {
        if let Some(c) = children.iter_mut().find(|c| c.name == name) {
            let result = c.stop(Duration::from_secs(3));
            monitor.poll();
            let exit = match &result {
                Ok(s) if s.success() => "0".to_string(),
                Ok(s) => {
                    failures.push(format!(
                        "{name} exited with {s}; its log ends with:\n{}",
                        c.log_tail()
                    ));
                    s.to_string()
                }
                Err(e) => {
                    failures.push(e.clone());
                    "killed".to_string()
                }
            };
            processes.push(ProcessOut {
                name: name.to_string(),
                exit,
            });
        }
    }
    drop(children);

    let samples = monitor.trace();
    let figures = (!samples.is_empty()).then(|| {
        let energy_min = samples
            .iter()
            .map(|s| s.energy_j)
            .fold(f64::INFINITY, f64::min);
        TrackingFigures::compute(
            config.control.controller.name(),
            &samples,
            &WallGeometry::from_config(config),
            energy_min.is_finite().then_some(energy_min),
        )
    });
    let timing: Option<serde_json::Value> = std::fs::read_to_string(dir.join("timing.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let summary = Summary {
        ok: failures.is_empty(),
        failures: failures.clone(),
        controller: config.control.controller.name().to_string(),
        domain,
        duration_s: duration,
        wall_time_s: started.elapsed().as_secs_f64(),
        states_received: monitor.states_received(),
        states_missing: monitor.states_missing(),
        figures,
        timing,
        transitions: monitor
            .transitions()
            .iter()
            .map(|(t, from, to, reason)| TransitionOut {
                t_s: *t,
                from: from.name().to_string(),
                to: to.name().to_string(),
                reason: reason.clone(),
            })
            .collect(),
        processes,
    };
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    std::fs::write(dir.join("summary.json"), format!("{json}\n"))
        .map_err(|e| format!("cannot write summary.json: {e}"))?;
    if !samples.is_empty() {
        let panel = mbfc_report::figures::force_panel(
            &mbfc_report::figures::controller_title(config.control.controller.name()),
            &samples,
            &WallGeometry::from_config(config),
        );
        if let Err(e) = mbfc_plot::time_panels(
            &dir.join("fig6.png"),
            "mbfc run: Fd and Fe",
            &[panel],
            1000,
            320,
        ) {
            eprintln!("mbfc run: {e}");
        }
    }
    print_summary(&summary, &dir);
    if interrupted_run {
        return Ok(false);
    }
    Ok(summary.ok)
}

fn wait_until(
    children: &mut [Child_],
    timeout: Duration,
    name: &str,
    mut ready: impl FnMut() -> bool,
) -> Result<(), String> {
    let t0 = Instant::now();
    loop {
        if ready() {
            return Ok(());
        }
        if let Some(c) = children.iter_mut().find(|c| c.name == name)
            && let Some(s) = c.exited()
        {
            return Err(format!(
                "{name} failed to start ({s}); its log ends with:\n{}",
                c.log_tail()
            ));
        }
        if t0.elapsed() > timeout {
            return Err(format!("{name} did not come up within {timeout:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn print_summary(s: &Summary, dir: &Path) {
    println!("mbfc run: {}", if s.ok { "completed" } else { "FAILED" });
    for f in &s.failures {
        println!("  failure: {f}");
    }
    if let Some(f) = &s.figures {
        println!(
            "  force tracking ({}): impact {:.3} s, peak Fe {:.1} N, steady Fd {:.3} N, Fe {:.3} N, error {:+.2} %, \
             contact breaks after 1 s {}, Fd free motion {:.3} N, Fd accel peak {:.3} N, energy min {:.2e} J",
            f.controller,
            f.impact_time_s,
            f.impact_peak_n,
            f.fd_steady_n,
            f.fe_steady_n,
            f.steady_error_pct,
            f.contact_breaks_after_1s,
            f.fd_free_motion_n,
            f.fd_peak_accel_n,
            f.energy_min_j
        );
    }
    if let Some(t) = &s.timing {
        let us = |k: &str, p: &str| t[k][p].as_f64().unwrap_or(f64::NAN) / 1e3;
        println!(
            "  servo timing: {} cycles; lateness p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; \
             compute p99.9 {:.1} µs; skipped periods {}; RT allocations {}",
            t["cycles"],
            us("lateness_ns", "p50"),
            us("lateness_ns", "p99"),
            us("lateness_ns", "p999"),
            us("lateness_ns", "max"),
            us("compute_ns", "p999"),
            t["skipped_periods"],
            t["allocations_after_start"]
        );
    }
    for tr in &s.transitions {
        println!(
            "  supervisor at {:7.3} s: {} -> {} ({})",
            tr.t_s, tr.from, tr.to, tr.reason
        );
    }
    println!(
        "  {} states received ({} missing); wall time {:.2} s; run folder {}",
        s.states_received,
        s.states_missing,
        s.wall_time_s,
        dir.display()
    );
}

/// `mbfc ctl`: send one operator request to the supervisor and report the state it leads to.
pub fn ctl(args: CtlArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let mut monitor = match Monitor::new(&config.ipc.domain) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("mbfc ctl: {e}");
            return ExitCode::from(EXIT_RUN_FAILED);
        }
    };
    let (request, controller) = match &args.request {
        CtlRequest::Enable => (ModeRequest::Enable, 0),
        CtlRequest::Disable => (ModeRequest::Disable, 0),
        CtlRequest::Reset => (ModeRequest::ResetFault, 0),
        CtlRequest::SafeStop => (ModeRequest::SafeStop, 0),
        CtlRequest::Controller { name } => match mbfc_config::ControllerKind::from_name(name) {
            Some(k) => (ModeRequest::SelectController, k.code()),
            None => {
                eprintln!("mbfc ctl: unknown controller {name:?} (matched, point-mass, p1, p2)");
                return ExitCode::from(mbfc_config::cli::EXIT_BAD_INPUT);
            }
        },
    };
    let t0 = Instant::now();
    while monitor.system_state().is_none() {
        monitor.poll();
        if t0.elapsed() > Duration::from_secs(2) {
            eprintln!(
                "mbfc ctl: no supervisor is running in ipc domain {:?}",
                config.ipc.domain
            );
            return ExitCode::from(EXIT_RUN_FAILED);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let before = monitor.system_state();
    monitor.operator(request, controller);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(500) {
        monitor.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    println!(
        "mbfc ctl: {} sent; supervisor {} -> {} ({})",
        request.name(),
        before.map_or("?", |s| s.name()),
        monitor.system_state().map_or("?", |s| s.name()),
        monitor.reason()
    );
    ExitCode::SUCCESS
}
