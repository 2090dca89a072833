//! `mbfc run`: the whole system as separate OS processes — servo,
//! supervisor, master and logger — started, checked, enabled, run for the
//! scenario, stopped in order and reaped; a run folder with the summary,
//! timing, logs and plots.

use crate::SystemError;
use crate::system::{StartOptions, System};
use mbfc_config::Config;
use mbfc_protocol::SystemState;
use mbfc_scenario::{TrackingFigures, WallGeometry};
use mbfc_servo::TimingJson;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How to run a system.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The `mbfc` binary whose subcommands are the processes.
    pub exe: PathBuf,
    /// How long to run once enabled (default: telerobotic.duration_s).
    pub duration: Option<mbfc_config::cli::DurationArg>,
    /// The run folder (default: run.out_dir/<timestamp>).
    pub out: Option<PathBuf>,
    /// Run the supervisor's dashboard in the terminal.
    pub tui: bool,
    /// The logger serves the live view to Foxglove.
    pub live: bool,
    /// Start a reference model that is not passive (a non-passive baseline).
    pub allow_nonpassive: bool,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunOutcome {
    /// Ran its time with no failure.
    Completed,
    /// Something failed (named in the summary and printed).
    Failed,
    /// Stopped early by SIGINT or SIGTERM.
    Interrupted,
}

/// Local time as YYYYMMDD-HHMMSS, for run folder names.
pub fn timestamp() -> String {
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
    timing: Option<TimingJson>,
    transitions: Vec<TransitionOut>,
    processes: Vec<ProcessOut>,
}

/// `mbfc run`: start the system, enable it, run the scenario for the
/// duration with a progress line a second, stop it in order, and write the
/// run folder (summary, timing, logs, figure, report). `interrupted` is set
/// by the caller's signal handlers.
pub fn run(
    config: &Config,
    args: &RunOptions,
    interrupted: &AtomicBool,
) -> Result<RunOutcome, SystemError> {
    let started = Instant::now();
    // Both validated at the edge: the argument by its type, the default at load.
    let duration = args
        .duration
        .map_or(config.telerobotic.duration_s, |d| d.secs());
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(&config.run.out_dir).join(timestamp()));
    let opts = StartOptions {
        allow_nonpassive: args.allow_nonpassive,
        tui: args.tui,
        live: args.live,
        ..StartOptions::for_config(config, &args.exe)
    };
    let mut sys = System::prepare(config, &dir, &opts)?;
    println!(
        "mbfc run: {} for {duration} s in {}",
        config.control.controller,
        dir.display()
    );
    if args.live {
        println!(
            "mbfc run: live view on ws://{} (Foxglove: Open connection → Foxglove WebSocket; layout config/foxglove/mbfc.json)",
            config.live.address
        );
    }
    let mut failures: Vec<String> = Vec::new();
    if let Err(e) = sys.start_all(&opts).and_then(|()| sys.enable()) {
        eprintln!("mbfc run: {e}");
        failures.push(e.to_string());
    }

    let enabled_at = Instant::now();
    let mut last_progress = Instant::now();
    let mut interrupted_run = false;
    while failures.is_empty() && enabled_at.elapsed().as_secs_f64() < duration {
        std::thread::sleep(Duration::from_millis(5));
        sys.monitor.poll();
        if interrupted.load(Ordering::Relaxed) {
            interrupted_run = true;
            failures.push("interrupted (Ctrl-C): stopped early".to_string());
            break;
        }
        failures.extend(sys.dead());
        if let Some(st @ (SystemState::Fault | SystemState::SafeStop)) = sys.monitor.system_state()
        {
            failures.push(format!(
                "the supervisor went to {}: {}",
                st.name(),
                sys.monitor.reason()
            ));
        }
        if last_progress.elapsed() >= Duration::from_secs(1) {
            last_progress = Instant::now();
            println!(
                "{}",
                sys.monitor
                    .progress_line(enabled_at.elapsed().as_secs_f64(), duration)
            );
        }
    }

    let mut processes = Vec::new();
    for (name, exit, failure) in sys.stop_all() {
        failures.extend(failure);
        processes.push(ProcessOut { name, exit });
    }

    let monitor = &sys.monitor;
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
    let timing = TimingJson::read(&dir.join("timing.json")).ok();
    let summary = Summary {
        ok: failures.is_empty(),
        failures: failures.clone(),
        controller: config.control.controller.name().to_string(),
        domain: config.ipc.domain.clone(),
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
    let summary_path = dir.join("summary.json");
    std::fs::write(&summary_path, format!("{json}\n"))
        .map_err(|e| SystemError::io("write", &summary_path, e))?;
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
    let mcap = dir.join("log.mcap");
    if mcap.exists() {
        match mbfc_report::write_report(&mcap, &dir, None, config) {
            Ok(_) => println!("mbfc run: report {}", dir.join("report.md").display()),
            Err(e) => eprintln!("mbfc run: no report: {e}"),
        }
    }
    print_summary(&summary, &dir);
    Ok(if interrupted_run {
        RunOutcome::Interrupted
    } else if summary.ok {
        RunOutcome::Completed
    } else {
        RunOutcome::Failed
    })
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
        let us = |ns: u64| ns as f64 / 1e3;
        let (lateness, compute) = (&t.timing.lateness_ns, &t.timing.compute_ns);
        println!(
            "  servo timing: {} cycles; lateness p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; \
             compute p99.9 {:.1} µs; skipped periods {}; RT allocations {}",
            t.timing.cycles,
            us(lateness.p50),
            us(lateness.p99),
            us(lateness.p999),
            us(lateness.max),
            us(compute.p999),
            t.timing.skipped_periods,
            t.servo.as_ref().map_or(0, |s| s.allocations_after_start)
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
