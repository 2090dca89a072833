//! `mbfc run`: the whole system as separate OS processes — servo,
//! supervisor, master and logger — started, checked, enabled, run for the
//! scenario, stopped in order and reaped; a run folder with the summary,
//! timing, logs and plots.

use crate::SystemError;
use crate::system::{StartOptions, System};
use mbfc_config::{BridgeRole, Config};
use mbfc_protocol::{LinkStatus, SiteRole, SystemState};
use mbfc_scenario::OnlineChannelFigures;
use mbfc_scenario::figures::{fixed, sci};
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
    /// The run folder (default: `run.out_dir/<timestamp>`).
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

/// Datagrams that reached the emulated CAN bus's UDP endpoints from
/// anyone but their peer: ignored, but someone on this host sent them.
#[derive(Debug, Serialize)]
struct ForeignDatagrams {
    /// To the servo's endpoint (can.udp_servo), not from the drive simulator.
    servo: Option<u64>,
    /// To the drive simulator's (can.udp_drive_sim), not from the servo.
    drive_sim: Option<u64>,
}

/// A bridge's last view of the link, for the summary.
#[derive(Debug, Serialize)]
struct LinkOut {
    site: String,
    peer: String,
    rtt_ms: f64,
    rtt_max_ms: f64,
    rtt_samples: u64,
    sent: u64,
    forwarded: u64,
    late: u64,
    out_of_order: u64,
    lost: u64,
    refused: u64,
    /// Refused: from another bridge than the followed peer (a second
    /// master, anyone else on the keys), and from how many.
    foreign: u64,
    foreign_senders: u64,
    emulated_drops: u64,
    note: String,
}

impl LinkOut {
    fn from(l: &LinkStatus) -> LinkOut {
        LinkOut {
            site: SiteRole::from_u8(l.site)
                .map_or("?", |s| s.name())
                .to_string(),
            peer: l.peer_state().name().to_string(),
            rtt_ms: l.rtt_ns as f64 * 1e-6,
            rtt_max_ms: l.rtt_max_ns as f64 * 1e-6,
            rtt_samples: l.rtt_samples,
            sent: l.sent,
            forwarded: l.forwarded,
            late: l.late,
            out_of_order: l.out_of_order,
            lost: l.lost,
            refused: l.refused,
            foreign: l.foreign,
            foreign_senders: l.foreign_senders,
            emulated_drops: l.emulated_drops,
            note: l.note().to_string(),
        }
    }
}

/// The slave site's configuration when both sites run on this PC.
pub fn slave_site_config(config: &Config) -> Config {
    let mut c = config.clone();
    c.bridge.role = BridgeRole::Slave;
    c.bridge.both_sites = false;
    c
}

/// The master site's configuration when both sites run on this PC: its own
/// domain, its bridge connecting to the slave site's listen endpoints.
pub fn master_site_config(config: &Config) -> Config {
    let mut c = config.clone();
    c.ipc.domain = config.bridge.master_domain.clone();
    c.bridge.role = BridgeRole::Master;
    c.bridge.both_sites = false;
    c.bridge.connect = config.bridge.listen.clone();
    c.bridge.listen = Vec::new();
    c
}

#[derive(Debug, Serialize)]
struct Summary {
    ok: bool,
    failures: Vec<String>,
    controller: String,
    domain: String,
    duration_s: f64,
    wall_time_s: f64,
    states_received: u64,
    states_missing: u64,
    /// ForceCommands the servo rejected (NaN, infinite, over its force limit).
    commands_rejected: u64,
    /// Of those: from a second command stream, or with a sequence number
    /// that did not rise…
    commands_out_of_stream: u64,
    /// …or claiming more channel energy than physics allows.
    energy_claims_refused: u64,
    figures: Option<TrackingFigures>,
    /// The channel between the sites, when the servo couples to a remote
    /// master: stability, the hand, each port's energy, the drift.
    #[serde(skip_serializing_if = "Option::is_none")]
    channel: Option<OnlineChannelFigures>,
    /// Whether the passivity controllers acted (`network.tdpa`), with `channel`.
    #[serde(skip_serializing_if = "Option::is_none")]
    tdpa: Option<bool>,
    timing: Option<TimingJson>,
    /// CAN over UDP: datagrams from other addresses than the configured peer.
    #[serde(skip_serializing_if = "Option::is_none")]
    foreign_datagrams: Option<ForeignDatagrams>,
    /// The first supervisor transitions (at most 256)…
    transitions: Vec<TransitionOut>,
    /// …and how many more there were.
    transitions_left_out: u64,
    processes: Vec<ProcessOut>,
    /// Each site's bridge (two sites only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    links: Vec<LinkOut>,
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
    if let Some(w) = config.bridge.insecure_warning() {
        eprintln!("mbfc run: {w}");
    }
    let sites = Sites::of(config, &dir);
    let opts = StartOptions {
        allow_nonpassive: args.allow_nonpassive,
        tui: args.tui,
        live: args.live,
        ..StartOptions::for_config(&sites.primary, &args.exe)
    };
    std::fs::create_dir_all(&dir).map_err(|e| SystemError::io("create the run folder", &dir, e))?;
    let mut sys = System::prepare(&sites.primary, &sites.slave_dir, &opts)?;
    print_start(config, &sites, duration, &dir, args.live);
    // The dashboard has the terminal: the run's own lines go to run.log.
    let mut log = RunLog::new(args.tui, &dir);
    let mut failures: Vec<String> = Vec::new();
    let mut master_sys: Option<System> = None;
    if let Err(e) = start_sites(&mut sys, &mut master_sys, &opts, &sites, &args.exe) {
        log.line(&format!("mbfc run: {e}"));
        failures.push(e.to_string());
    }
    let watch = Watch {
        config,
        duration,
        tui: args.tui,
        interrupted,
    };
    let interrupted_run = watch.run(&mut sys, master_sys.as_mut(), &mut log, &mut failures);
    let (links, processes) = stop_sites(&mut sys, master_sys.as_mut(), &mut failures);
    let summary = Summary {
        wall_time_s: started.elapsed().as_secs_f64(),
        links,
        processes,
        ..Summary::of(&sys, config, duration, failures, &sites.slave_dir)
    };
    write_run_folder(&summary, &sys, config, &sites, &dir)?;
    // The terminal is the user's again: the summary goes to both.
    let text = summary_text(&summary, &dir);
    print!("{text}");
    if args.tui {
        log.line(text.trim_end());
    }
    Ok(if interrupted_run {
        RunOutcome::Interrupted
    } else if summary.ok {
        RunOutcome::Completed
    } else {
        RunOutcome::Failed
    })
}

/// The sites a run starts: on two sites on this PC the slave site in
/// ipc.domain (the run's main view), the master site in
/// bridge.master_domain, each in a subfolder of the run folder.
struct Sites {
    primary: Config,
    remote_master: Option<Config>,
    slave_dir: PathBuf,
    master_dir: PathBuf,
}

impl Sites {
    fn of(config: &Config, dir: &Path) -> Sites {
        if config.bridge.both_sites {
            Sites {
                primary: slave_site_config(config),
                remote_master: Some(master_site_config(config)),
                slave_dir: dir.join("slave"),
                master_dir: dir.join("master"),
            }
        } else {
            Sites {
                primary: config.clone(),
                remote_master: None,
                slave_dir: dir.to_path_buf(),
                master_dir: dir.to_path_buf(),
            }
        }
    }
}

/// What the run is, where it goes and, with `live`, where to watch it.
fn print_start(config: &Config, sites: &Sites, duration: f64, dir: &Path, live: bool) {
    let primary = &sites.primary;
    println!(
        "mbfc run: {} for {duration} s in {}{}",
        config.control.controller,
        dir.display(),
        match (sites.remote_master.is_some(), primary.bridge.role) {
            (true, _) => format!(
                " (both sites on this PC: slave in domain {}, master in {}, Zenoh between)",
                primary.ipc.domain, config.bridge.master_domain
            ),
            (false, BridgeRole::Off) => String::new(),
            (false, role) => format!(" ({} site; the other site is remote)", role.name()),
        }
    );
    if live {
        println!(
            "mbfc run: live view on ws://{} (Foxglove: Open connection → Foxglove WebSocket; layout config/foxglove/mbfc.json)",
            config.live.address
        );
    }
}

/// Start the system, the master site of two sites on this PC (into
/// `master_sys` even if it fails to start, so that it is stopped), and
/// enable unless this is the master site.
fn start_sites(
    sys: &mut System,
    master_sys: &mut Option<System>,
    opts: &StartOptions,
    sites: &Sites,
    exe: &Path,
) -> Result<(), SystemError> {
    sys.start_all(opts)?;
    if let Some(mc) = &sites.remote_master {
        let mopts = StartOptions {
            tui: false,
            live: false,
            ..StartOptions::for_config(mc, exe)
        };
        let mut m = System::prepare(mc, &sites.master_dir, &mopts)?;
        let started = m.start_all(&mopts);
        *master_sys = Some(m);
        started?;
    }
    if opts.role == BridgeRole::Slave {
        sys.wait_for_master()?;
    }
    if opts.role != BridgeRole::Master {
        sys.enable()?;
    }
    Ok(())
}

/// The run's watch while it is enabled.
/// Past `servo.safe_stop_ms`: the torque-off cycle and the logger's last
/// states.
const SAFE_STOP_MARGIN_MS: f64 = 200.0;

struct Watch<'a> {
    config: &'a Config,
    duration: f64,
    tui: bool,
    interrupted: &'a AtomicBool,
}

impl Watch<'_> {
    /// Watch until the duration is over or something fails (into
    /// `failures`), with a progress line a second; whether the run was
    /// stopped early by the user.
    fn run(
        &self,
        sys: &mut System,
        mut master_sys: Option<&mut System>,
        log: &mut RunLog,
        failures: &mut Vec<String>,
    ) -> bool {
        let config = self.config;
        let enabled_at = Instant::now();
        let mut last_progress = Instant::now();
        let mut interrupted_run = false;
        let mut rejections = RejectionWatch::new(config.run.max_rejected_commands_per_s);
        while failures.is_empty() && enabled_at.elapsed().as_secs_f64() < self.duration {
            std::thread::sleep(Duration::from_millis(5));
            sys.monitor.poll();
            if let Some(stopped) = self.stopped_early(sys) {
                interrupted_run = true;
                failures.push(stopped.to_string());
                break;
            }
            failures.extend(sys.dead());
            if let Some(m) = master_sys.as_deref_mut() {
                m.monitor.poll();
                failures.extend(m.dead().into_iter().map(|d| format!("master site: {d}")));
            }
            if let Some(st @ (SystemState::Fault | SystemState::SafeStop)) =
                sys.monitor.system_state()
            {
                failures.push(format!(
                    "the supervisor went to {}: {}",
                    st.name(),
                    sys.monitor.reason()
                ));
            }
            if last_progress.elapsed() >= Duration::from_secs(1) {
                last_progress = Instant::now();
                failures.extend(rejections.check(sys.monitor.commands_rejected(), config));
                log.line(
                    &sys.monitor
                        .progress_line(enabled_at.elapsed().as_secs_f64(), self.duration),
                );
            }
        }
        // The last, partial second.
        failures.extend(rejections.check(sys.monitor.commands_rejected(), config));
        if !interrupted_run
            && matches!(
                sys.monitor.system_state(),
                Some(SystemState::Fault | SystemState::SafeStop)
            )
        {
            self.let_the_safe_stop_finish(sys);
        }
        interrupted_run
    }

    /// The servo's safe stop (damping, then torque off after
    /// `servo.safe_stop_ms`) runs to its end before the processes are
    /// stopped: stopping the servo cuts it short, and the log then ends
    /// before the torque goes off.
    fn let_the_safe_stop_finish(&self, sys: &mut System) {
        let wait =
            Duration::from_secs_f64((self.config.servo.safe_stop_ms + SAFE_STOP_MARGIN_MS) * 1e-3);
        let start = Instant::now();
        while start.elapsed() < wait && !self.interrupted.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
            sys.monitor.poll();
        }
    }

    /// Why the user stopped the run early, if they did.
    fn stopped_early(&self, sys: &mut System) -> Option<&'static str> {
        if self.interrupted.load(Ordering::Relaxed) {
            return Some("interrupted (Ctrl-C): stopped early");
        }
        // q or Ctrl-C on the dashboard: the supervisor quit cleanly.
        if self.tui
            && let Some(p) = sys.proc("supervisor")
            && p.exited().is_some_and(|s| s.success())
        {
            return Some("stopped from the dashboard (q or Ctrl-C): stopped early");
        }
        None
    }
}

/// Each bridge's view of the link while both sites still run, then the
/// master site stopped (the slave site disabled first, so losing the master
/// on the way down changes nothing) and the system; how each process ended.
fn stop_sites(
    sys: &mut System,
    mut master_sys: Option<&mut System>,
    failures: &mut Vec<String>,
) -> (Vec<LinkOut>, Vec<ProcessOut>) {
    let links: Vec<LinkOut> = std::iter::once(&mut *sys)
        .chain(master_sys.as_deref_mut())
        .filter_map(|s| {
            s.monitor.poll();
            s.monitor.last_link().map(LinkOut::from)
        })
        .collect();
    let mut processes = Vec::new();
    if let Some(m) = master_sys {
        sys.monitor.operator(mbfc_protocol::ModeRequest::Disable, 0);
        std::thread::sleep(Duration::from_millis(30));
        for (name, exit, failure) in m.stop_all() {
            failures.extend(failure.map(|f| format!("master site: {f}")));
            processes.push(ProcessOut {
                name: format!("master-site/{name}"),
                exit,
            });
        }
    }
    for (name, exit, failure) in sys.stop_all() {
        failures.extend(failure);
        processes.push(ProcessOut { name, exit });
    }
    (links, processes)
}

impl Summary {
    /// The summary of a stopped system (without the wall time, the links
    /// and the processes, which the run adds).
    fn of(
        sys: &System,
        config: &Config,
        duration_s: f64,
        failures: Vec<String>,
        slave_dir: &Path,
    ) -> Summary {
        let monitor = &sys.monitor;
        let channel = monitor.channel_figures();
        let timing = TimingJson::read(&slave_dir.join("timing.json")).ok();
        let foreign_datagrams = ForeignDatagrams::read(timing.as_ref(), slave_dir);
        let transitions = monitor.transitions();
        Summary {
            ok: failures.is_empty(),
            failures,
            controller: config.control.controller.name().to_string(),
            domain: config.ipc.domain.clone(),
            duration_s,
            wall_time_s: 0.0,
            states_received: monitor.states_received(),
            states_missing: monitor.states_missing(),
            commands_rejected: monitor.commands_rejected(),
            commands_out_of_stream: monitor.last_state().map_or(0, |s| s.commands_out_of_stream),
            energy_claims_refused: monitor.last_state().map_or(0, |s| s.energy_claims_refused),
            figures: monitor.figures(config.control.controller.name()),
            tdpa: channel.is_some().then_some(config.network.tdpa),
            channel,
            timing,
            foreign_datagrams,
            transitions: transitions
                .0
                .iter()
                .map(|(t, from, to, reason)| TransitionOut {
                    t_s: *t,
                    from: from.name().to_string(),
                    to: to.name().to_string(),
                    reason: reason.clone(),
                })
                .collect(),
            transitions_left_out: transitions.1,
            processes: Vec::new(),
            links: Vec::new(),
        }
    }
}

impl ForeignDatagrams {
    /// The servo's count (from its timing JSON) and the drive simulator's
    /// (from its drive-sim.json), if either counted.
    fn read(timing: Option<&TimingJson>, dir: &Path) -> Option<ForeignDatagrams> {
        let servo = timing
            .and_then(|t| t.servo.as_ref())
            .and_then(|s| s.foreign_datagrams);
        let drive_sim = std::fs::read_to_string(dir.join("drive-sim.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|j| j["foreign_datagrams"].as_u64());
        (servo.is_some() || drive_sim.is_some()).then_some(ForeignDatagrams { servo, drive_sim })
    }
}

/// summary.json, the Fd/Fe figure and, if the run logged, the report.
fn write_run_folder(
    summary: &Summary,
    sys: &System,
    config: &Config,
    sites: &Sites,
    dir: &Path,
) -> Result<(), SystemError> {
    let json = serde_json::to_string_pretty(summary).unwrap_or_default();
    let summary_path = dir.join("summary.json");
    std::fs::write(&summary_path, format!("{json}\n"))
        .map_err(|e| SystemError::io("write", &summary_path, e))?;
    let samples = sys.monitor.plot_trace();
    if !samples.is_empty() {
        let panel = mbfc_report::figures::force_panel(
            &mbfc_report::figures::controller_title(config.control.controller.name()),
            samples,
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
    let slave_dir = &sites.slave_dir;
    let mcap = slave_dir.join("log.mcap");
    if mcap.exists() {
        match mbfc_report::write_report(&mcap, slave_dir, None, &sites.primary) {
            Ok(_) => println!("mbfc run: report {}", slave_dir.join("report.md").display()),
            Err(e) => eprintln!("mbfc run: no report: {e}"),
        }
    }
    Ok(())
}

/// Rejected commands counted per window of about a second: more than the
/// configured rate in one window is a fault of the run (a master sending
/// garbage leaves the robot without commands, however long the run).
struct RejectionWatch {
    limit_per_s: f64,
    seen: u64,
    since: Instant,
}

impl RejectionWatch {
    fn new(limit_per_s: f64) -> Self {
        RejectionWatch {
            limit_per_s,
            seen: 0,
            since: Instant::now(),
        }
    }

    /// The failure, if the servo's count grew too fast since the last check.
    fn check(&mut self, total: u64, config: &Config) -> Option<String> {
        let new = total.saturating_sub(self.seen);
        let window = self.since.elapsed().as_secs_f64().max(1.0);
        self.seen = total;
        self.since = Instant::now();
        (new as f64 > self.limit_per_s * window).then(|| {
            format!(
                "the servo rejected {new} ForceCommands in {window:.1} s (limit \
                 run.max_rejected_commands_per_s = {}): the master's commands are NaN, \
                 infinite or over servo.max_command_force_n = {} N; {total} rejected in all",
                self.limit_per_s, config.servo.max_command_force_n
            )
        })
    }
}

/// The printed summary.
fn summary_text(s: &Summary, dir: &Path) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "mbfc run: {}",
        if s.ok { "completed" } else { "FAILED" }
    );
    for f in &s.failures {
        let _ = writeln!(out, "  failure: {f}");
    }
    if let Some(f) = &s.figures {
        let _ = writeln!(
            out,
            "  force tracking ({}): impact {} s, peak Fe {} N, steady Fd {} N, Fe {} N, error {} %, \
             contact breaks after 1 s {}, Fd free motion {} N, Fd accel peak {} N, {}",
            f.controller,
            fixed(f.impact_time_s, 3),
            fixed(f.impact_peak_n, 1),
            fixed(f.fd_steady_n, 3),
            fixed(f.fe_steady_n, 3),
            f.steady_error_pct
                .map_or_else(|| "—".to_string(), |e| format!("{e:+.2}")),
            f.contact_breaks_after_1s,
            fixed(f.fd_free_motion_n, 3),
            fixed(f.fd_peak_accel_n, 3),
            match f.energy_min_j {
                Some(e) => format!("energy min {e:.2e} J"),
                None => "no energy audit (the robot I/O reports no plant energy)".to_string(),
            }
        );
        if f.impact_time_s.is_none() {
            let _ = writeln!(
                out,
                "  the end effector never reached the wall: no impact figures"
            );
        }
    }
    if let Some(c) = &s.channel {
        let _ = writeln!(
            out,
            "  channel (TDPA {}): peak Fe {} N, contact breaks after 2 s {}, Fe std last 2 s {} N, \
             hand force peak {} N (last 2 s {} N, std {} N), energy excess max master {} J slave {} J, \
             dissipated master {} J slave {} J, drift end {} mm (max {} mm)",
            if s.tdpa == Some(true) { "on" } else { "off" },
            fixed(c.peak_fe_n, 1),
            c.contact_breaks_after_2s,
            fixed(c.fe_std_last_2s_n, 3),
            fixed(c.hand_force_peak_n, 1),
            fixed(c.hand_force_peak_last_2s_n, 1),
            fixed(c.hand_force_std_last_2s_n, 3),
            sci(c.excess_max_master_j),
            sci(c.excess_max_slave_j),
            sci(c.dissipated_master_j),
            sci(c.dissipated_slave_j),
            fixed(c.drift_end_mm, 1),
            fixed(c.drift_max_mm, 1),
        );
    }
    if let Some(t) = &s.timing {
        let us = |ns: u64| ns as f64 / 1e3;
        let (lateness, compute) = (&t.timing.lateness_ns, &t.timing.compute_ns);
        let _ = writeln!(
            out,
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
    if let Some(f) = &s.foreign_datagrams {
        let n = |v: Option<u64>| v.map_or_else(|| "?".to_string(), |v| v.to_string());
        let _ = writeln!(
            out,
            "  CAN over UDP: {} datagrams to the servo and {} to the drive simulator came from \
             other addresses than their peer (ignored)",
            n(f.servo),
            n(f.drive_sim)
        );
    }
    for l in &s.links {
        let _ = writeln!(
            out,
            "  {} site's bridge: peer {}, rtt {:.2} ms (max {:.2}, {} echoes), sent {}, forwarded {}, \
             late {}, out of order {}, lost {}, refused {}, foreign {} from {} sender(s){}",
            l.site,
            l.peer,
            l.rtt_ms,
            l.rtt_max_ms,
            l.rtt_samples,
            l.sent,
            l.forwarded,
            l.late,
            l.out_of_order,
            l.lost,
            l.refused,
            l.foreign,
            l.foreign_senders,
            if l.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", l.note)
            }
        );
    }
    for tr in &s.transitions {
        let _ = writeln!(
            out,
            "  supervisor at {:7.3} s: {} -> {} ({})",
            tr.t_s, tr.from, tr.to, tr.reason
        );
    }
    if s.transitions_left_out > 0 {
        let _ = writeln!(
            out,
            "  … and {} more supervisor transitions",
            s.transitions_left_out
        );
    }
    let _ = writeln!(
        out,
        "  {} states received ({} missing); {} commands rejected ({} out of stream, {} energy \
         claims); wall time {:.2} s; run folder {}",
        s.states_received,
        s.states_missing,
        s.commands_rejected,
        s.commands_out_of_stream,
        s.energy_claims_refused,
        s.wall_time_s,
        dir.display()
    );
    out
}

/// Where the run's progress lines go: the terminal, or with the dashboard
/// on the terminal, `run.log` in the run folder.
struct RunLog {
    file: Option<std::fs::File>,
}

impl RunLog {
    fn new(to_file: bool, dir: &Path) -> Self {
        let file = to_file
            .then(|| std::fs::File::create(dir.join("run.log")).ok())
            .flatten();
        RunLog { file }
    }

    fn line(&mut self, text: &str) {
        use std::io::Write;
        match self.file.as_mut() {
            Some(f) => {
                let _ = writeln!(f, "{text}");
            }
            None => println!("{text}"),
        }
    }
}
