//! `mbfc report`: a run's MCAP log turned into `report.md` with its plots —
//! forces (the Fig. 6 layout), the end-effector path, servo timing
//! histograms, the supervisor's state over time — and, on request, one CSV
//! per topic.

use crate::ReportError;
use crate::figures::{controller_title, force_panel, wall_obstacles};
use crate::log::{self, RunLog, StateRow};
use mbfc_config::Config;
use mbfc_logformat::{controller_name, mode_name, state_name};
use mbfc_plot::{Bucket, PALETTE, Series};
use mbfc_protocol::{ServoMode, fault};
use mbfc_scenario::figures::{fixed, sci};
use mbfc_scenario::{TraceSample, TrackingFigures, WallGeometry};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Servo timing over every logged cycle, µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingFigures {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// What [`write_report`] wrote and found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSummary {
    pub report: PathBuf,
    pub plots: Vec<PathBuf>,
    pub csv_files: Vec<PathBuf>,
    /// The logger finished the file (else it was read up to its last complete chunk).
    pub complete: bool,
    /// Damage found by the CRC checks, one line each (empty: none).
    pub corruption: Vec<String>,
    /// The spans read intact, s from the first message read (meaningful when damaged).
    pub readable_s: Vec<(f64, f64)>,
    /// First to last message, s.
    pub duration_s: f64,
    /// Messages per topic, in the order they first appear.
    pub messages: Vec<(String, u64)>,
    pub gaps: u64,
    pub missing: u64,
    pub restarts: u64,
    pub figures: Option<TrackingFigures>,
    pub lateness_us: Option<TimingFigures>,
    pub compute_us: Option<TimingFigures>,
    pub supervisor_messages: u64,
    /// Things a reader should know (no supervisor, a plot that could not be drawn).
    pub notes: Vec<String>,
}

/// The MCAP log of a run folder: `log.mcap`, or its only `.mcap` file.
pub fn find_log(dir: &Path) -> Result<PathBuf, ReportError> {
    let preferred = dir.join("log.mcap");
    if preferred.is_file() {
        return Ok(preferred);
    }
    let entries = std::fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(ReportError::NoLog {
            dir: dir.to_path_buf(),
        }),
        _ => Err(ReportError::SeveralLogs {
            dir: dir.to_path_buf(),
            found,
        }),
    }
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn timing_figures(values_us: &mut [f64]) -> Option<TimingFigures> {
    if values_us.is_empty() {
        return None;
    }
    values_us.sort_by(f64::total_cmp);
    Some(TimingFigures {
        p50: percentile(values_us, 0.50),
        p90: percentile(values_us, 0.90),
        p99: percentile(values_us, 0.99),
        p999: percentile(values_us, 0.999),
        max: *values_us.last().expect("non-empty"),
    })
}

/// Log-spaced buckets, ten per decade, over sorted values (µs).
fn log_buckets(sorted: &[f64]) -> Vec<Bucket> {
    let lo = sorted.first().copied().unwrap_or(1.0).max(0.1);
    let hi = sorted.last().copied().unwrap_or(1.0).max(lo);
    let k_lo = (lo.log10() * 10.0).floor() as i32;
    let k_hi = ((hi.log10() * 10.0).ceil() as i32).max(k_lo + 1);
    let mut buckets = Vec::new();
    let mut i = 0;
    for k in (k_lo + 1)..=k_hi {
        let upper = 10f64.powf(k as f64 / 10.0);
        let start = i;
        while i < sorted.len() && (sorted[i] <= upper || k == k_hi) {
            i += 1;
        }
        buckets.push(Bucket {
            upper,
            count: (i - start) as u64,
        });
    }
    buckets
}

fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "—".to_string()
    }
}

const STATE_NAMES: [&str; 5] = ["Init", "Standby", "Enabled", "Fault", "SafeStop"];

/// How many rows of a transition table the report lists before "… more".
const MAX_ROWS: usize = 40;

/// The states of real control cycles: the servo's last message (torque
/// off) has no robot data (`dof` = `task_dim` = 0) and no timing.
fn cycles(states: &[StateRow]) -> impl Iterator<Item = &StateRow> {
    states.iter().filter(|s| s.dof > 0 || s.task_dim > 0)
}

fn trace(states: &[StateRow], t0: u64) -> Vec<TraceSample> {
    // Only the first task_dim elements of the arrays are meaningful (z: not logged here).
    let axes = |v: [f64; 2], n: u8| [v[0], if n >= 2 { v[1] } else { f64::NAN }, 0.0];
    cycles(states)
        .filter(|s| s.task_dim >= 1)
        .map(|s| TraceSample {
            t: (s.t_ns as f64 - t0 as f64) / 1e9,
            x: axes(s.x, s.task_dim),
            xd: axes(s.xd, s.task_dim),
            fd: axes(s.fd, s.task_dim),
            fe: axes(s.fe, s.task_dim),
            energy_j: s.energy_j,
            port_work_j: f64::NAN,
        })
        .collect()
}

struct Plots {
    dir: PathBuf,
    written: Vec<PathBuf>,
    notes: Vec<String>,
}

impl Plots {
    /// Draw one plot; a plot that cannot be drawn is a note, not a failed report.
    fn draw(
        &mut self,
        name: &str,
        what: &str,
        f: impl FnOnce(&Path) -> Result<(), mbfc_plot::PlotError>,
    ) -> Option<String> {
        let path = self.dir.join(name);
        match f(&path) {
            Ok(()) => {
                self.written.push(path);
                Some(format!("![{what}]({name})\n"))
            }
            Err(e) => {
                self.notes.push(format!("{what}: not drawn ({e})"));
                None
            }
        }
    }
}

/// Read `mcap`, write `report.md` and its plots into `out_dir` (created if
/// need be) and, with `csv_dir`, one CSV per topic. `config` gives the wall
/// the force-tracking figures are measured against.
pub fn write_report(
    mcap: &Path,
    out_dir: &Path,
    csv_dir: Option<&Path>,
    config: &Config,
) -> Result<ReportSummary, ReportError> {
    std::fs::create_dir_all(out_dir).map_err(|e| ReportError::io(out_dir, e))?;
    let log = log::read(mcap, csv_dir)?;
    let mut plots = Plots {
        dir: out_dir.to_path_buf(),
        written: Vec::new(),
        notes: Vec::new(),
    };
    let mut md = String::new();
    let name = mcap.parent().and_then(Path::file_name).map_or_else(
        || mcap.display().to_string(),
        |n| n.to_string_lossy().to_string(),
    );
    let _ = writeln!(md, "# Run report: {name}\n");
    let file = file_section(&mut md, &log, mcap);
    let seqs = messages_section(&mut md, &log);
    let t0 = time_zero(&log);
    let figures = force_tracking_section(&mut md, &mut plots, &log, config, t0);
    let (lateness_us, compute_us) = timing_section(&mut md, &mut plots, &log);
    let _ = writeln!(md, "\n## States and faults\n");
    mode_table(&mut md, &log, t0);
    supervisor_section(&mut md, &mut plots, &log, t0);
    if !log.csv_files.is_empty() {
        let _ = writeln!(md, "\n## CSV\n");
        for p in &log.csv_files {
            let _ = writeln!(md, "- `{}`", p.display());
        }
    }
    if !plots.notes.is_empty() {
        let _ = writeln!(md, "\n## Notes\n");
        for n in &plots.notes {
            let _ = writeln!(md, "- {n}");
        }
    }

    let report = out_dir.join("report.md");
    std::fs::write(&report, md).map_err(|e| ReportError::io(&report, e))?;
    Ok(ReportSummary {
        report,
        plots: plots.written,
        csv_files: log.csv_files.clone(),
        complete: log.complete,
        corruption: file.corruption,
        readable_s: file.readable_s,
        duration_s: file.duration_s,
        messages: log
            .channels
            .iter()
            .map(|c| (c.topic.clone(), c.messages))
            .collect(),
        gaps: seqs.gaps,
        missing: seqs.missing,
        restarts: seqs.restarts,
        figures,
        lateness_us,
        compute_us,
        supervisor_messages: log.status_messages,
        notes: plots.notes,
    })
}

/// The state of the file, for the summary.
struct FileState {
    duration_s: f64,
    readable_s: Vec<(f64, f64)>,
    corruption: Vec<String>,
}

/// The report's first lines: the file and its state (complete, cut short
/// or damaged, and where), its duration and its messages.
fn file_section(md: &mut String, log: &RunLog, mcap: &Path) -> FileState {
    let duration_s = match (log.first_t_ns, log.last_t_ns) {
        (Some(a), Some(b)) => (b - a) as f64 / 1e9,
        _ => 0.0,
    };
    let file_name = mcap
        .file_name()
        .map_or(String::new(), |n| n.to_string_lossy().to_string());
    let base = log.first_t_ns.unwrap_or(0);
    let secs = |t: u64| (t as f64 - base as f64) / 1e9;
    let readable_s: Vec<(f64, f64)> = log
        .integrity
        .readable
        .iter()
        .map(|(a, b)| (secs(*a), secs(*b)))
        .collect();
    let spans = readable_s
        .iter()
        .map(|(a, b)| format!("{a:.3}–{b:.3} s"))
        .collect::<Vec<_>>()
        .join(", ");
    let corruption: Vec<String> = log
        .integrity
        .corrupt
        .iter()
        .map(|c| {
            format!(
                "at byte {}: {}{}",
                c.offset,
                c.what,
                c.lost.map_or(String::new(), |(a, b)| {
                    if a >= base && b >= a {
                        format!(" (messages of {:.3}–{:.3} s lost)", secs(a), secs(b))
                    } else {
                        String::new()
                    }
                })
            )
        })
        .collect();
    let state_of_file = if !corruption.is_empty() {
        format!(
            "**CORRUPTED**: {} of {} chunks failed their CRC check and were skipped; what could still be read: {}",
            log.integrity.chunks_lost,
            log.integrity.chunks,
            if spans.is_empty() {
                "nothing".to_string()
            } else {
                spans
            }
        )
    } else if log.complete {
        "complete (every CRC checked)".to_string()
    } else {
        format!(
            "**cut short** (the logger did not finish it: killed, or the disk filled); read up to its last complete chunk{}",
            log.cut_short
                .as_ref()
                .map_or(String::new(), |e| format!(" — the reader stopped at: {e}"))
        )
    };
    let _ = writeln!(md, "- Log: `{file_name}`, {state_of_file}");
    for c in &corruption {
        let _ = writeln!(md, "- Damage {c}");
    }
    let _ = writeln!(md, "- Duration: {duration_s:.3} s (first to last message)");
    let messages: u64 = log.channels.iter().map(|c| c.messages).sum();
    let _ = writeln!(md, "- Messages: {messages}");
    FileState {
        duration_s,
        readable_s,
        corruption,
    }
}

/// What the logger's sequence checks found, over every topic.
struct SeqCounts {
    gaps: u64,
    missing: u64,
    restarts: u64,
}

/// Messages and gaps per topic: the standard topics always (an empty one
/// says something), then any other.
fn messages_section(md: &mut String, log: &RunLog) -> SeqCounts {
    let gap_topics = |topic: &str, kind: &str| -> (u64, u64) {
        log.gaps
            .iter()
            .filter(|g| g.topic == topic && g.kind == kind)
            .fold((0, 0), |(n, m), g| (n + 1, m + g.missing))
    };
    let _ = writeln!(md, "\n## Messages\n");
    let _ = writeln!(
        md,
        "| topic | messages | first seq | last seq | gaps | missing | restarts |"
    );
    let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|---:|");
    let opt = |v: Option<u64>| v.map_or("—".to_string(), |v| v.to_string());
    let mut rows: Vec<log::ChannelCount> = log::standard_channels()
        .iter()
        .map(|topic| {
            log.channels
                .iter()
                .find(|c| c.topic == *topic)
                .cloned()
                .unwrap_or_else(|| log::ChannelCount {
                    topic: topic.to_string(),
                    ..log::ChannelCount::default()
                })
        })
        .collect();
    rows.extend(
        log.channels
            .iter()
            .filter(|c| !log::standard_channels().iter().any(|t| *t == c.topic))
            .cloned(),
    );
    for c in &rows {
        let (gaps, missing) = gap_topics(&c.topic, "gap");
        let (restarts, _) = gap_topics(&c.topic, "restart");
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {gaps} | {missing} | {restarts} |",
            c.topic,
            c.messages,
            opt(c.first_seq),
            opt(c.last_seq)
        );
    }
    let gaps = log.gaps.iter().filter(|g| g.kind == "gap").count() as u64;
    let missing: u64 = log
        .gaps
        .iter()
        .filter(|g| g.kind == "gap")
        .map(|g| g.missing)
        .sum();
    let restarts = log.gaps.iter().filter(|g| g.kind == "restart").count() as u64;
    let dropped: u64 = log.gaps.iter().map(|g| g.logger_dropped).sum();
    let _ = writeln!(
        md,
        "\nSequence gaps seen by the logger: {gaps} ({missing} messages missing{}); publisher restarts: {restarts}.",
        if dropped > 0 {
            format!(", {dropped} of them dropped by the logger's full write queue")
        } else {
            String::new()
        }
    );
    SeqCounts {
        gaps,
        missing,
        restarts,
    }
}

/// The enabled span of the servo's states, as indices (none if it never was).
fn enabled_span(log: &RunLog) -> (Option<usize>, Option<usize>) {
    let enabled = ServoMode::Enabled as u8;
    (
        log.states.iter().position(|s| s.mode == enabled),
        log.states.iter().rposition(|s| s.mode == enabled),
    )
}

/// The report's time 0: when the servo was first enabled, as in the
/// offline experiments (else the first state or status). t_ns is
/// CLOCK_MONOTONIC in every message (log times are Unix time).
fn time_zero(log: &RunLog) -> u64 {
    enabled_span(log)
        .0
        .map(|i| log.states[i].t_ns)
        .or(log.states.first().map(|s| s.t_ns))
        .or(log.status_changes.first().map(|c| c.t_ns))
        .unwrap_or(0)
}

/// Force tracking, its figures taken over the enabled span only (after a
/// disable Fd is zero, which is not tracking), with the force and path plots.
fn force_tracking_section(
    md: &mut String,
    plots: &mut Plots,
    log: &RunLog,
    config: &Config,
    t0: u64,
) -> Option<TrackingFigures> {
    let (first_enabled, last_enabled) = enabled_span(log);
    let samples = trace(&log.states, t0);
    let tracked = match (first_enabled, last_enabled) {
        (Some(a), Some(b)) => trace(&log.states[a..=b], t0),
        _ => samples.clone(),
    };
    let wall = WallGeometry::from_config(config);
    let _ = writeln!(md, "\n## Force tracking\n");
    let Some(last) = cycles(&log.states).last() else {
        let _ = writeln!(
            md,
            "No ServoState messages in this log: no force-tracking figures."
        );
        plots
            .notes
            .push("no ServoState messages: no force or timing figures".to_string());
        return None;
    };
    let cname = controller_name(last.controller);
    let controllers: std::collections::BTreeSet<u8> =
        log.states.iter().map(|s| s.controller).collect();
    let energy_min = tracked
        .iter()
        .map(|s| s.energy_j)
        .filter(|e| e.is_finite())
        .fold(f64::INFINITY, f64::min);
    let f = TrackingFigures::compute(
        cname,
        &tracked,
        &wall,
        energy_min.is_finite().then_some(energy_min),
    );
    let _ = writeln!(
        md,
        "Controller: **{cname}** ({}){}. Forces along the push direction (into the wall), from the {} ServoState samples {}; t = 0 is {}.\n",
        controller_title(cname),
        if controllers.len() > 1 {
            format!(
                "; the run used {} controllers, these figures take them all",
                controllers.len()
            )
        } else {
            String::new()
        },
        tracked.len(),
        match (tracked.first(), tracked.last(), first_enabled) {
            (Some(a), Some(b), Some(_)) => format!(
                "while the servo was enabled (t = {:.3} … {:.3} s)",
                a.t, b.t
            ),
            _ => "of the run (the servo was never enabled)".to_string(),
        },
        if first_enabled.is_some() {
            "when the servo was first enabled"
        } else {
            "the first ServoState"
        }
    );
    tracking_table(md, &f);
    let panel = force_panel(&controller_title(cname), &samples, &wall);
    if let Some(img) = plots.draw("forces.png", "Fd and Fe against time", |p| {
        mbfc_plot::time_panels(p, "Fd and Fe", &[panel], 1000, 320)
    }) {
        md.push_str(&img);
    }
    let obstacles = wall_obstacles(config);
    let path = Series::new(
        "end effector",
        samples.iter().map(|s| (s.x[0], s.x[1])).collect(),
        PALETTE[0],
    );
    if let Some(img) = plots.draw("path.png", "End-effector path", |p| {
        mbfc_plot::xy_paths(
            p,
            "End-effector path (x–y)",
            "x (m)",
            "y (m)",
            &[path],
            &obstacles,
            800,
            700,
        )
    }) {
        md.push('\n');
        md.push_str(&img);
    }
    Some(f)
}

/// The force-tracking figures as a one-row table.
fn tracking_table(md: &mut String, f: &TrackingFigures) {
    let _ = writeln!(
        md,
        "| impact (s) | peak Fe (N) | Fd steady (N) | Fe steady (N) | error (%) | breaks > 1 s | Fd free motion (N) | Fd accel peak (N) | D min (J) |"
    );
    let _ = writeln!(md, "|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let _ = writeln!(
        md,
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
        fixed(f.impact_time_s, 3),
        fixed(f.impact_peak_n, 1),
        fixed(f.fd_steady_n, 2),
        fixed(f.fe_steady_n, 2),
        fixed(f.steady_error_pct, 2),
        f.contact_breaks_after_1s,
        fixed(f.fd_free_motion_n, 3),
        fixed(f.fd_peak_accel_n, 2),
        sci(f.energy_min_j)
    );
    if f.impact_time_s.is_none() {
        let _ = writeln!(
            md,
            "The end effector never reached the wall: no impact, steady-state figures are of free motion.\n"
        );
    }
}

/// Servo timing, from every cycle's own lateness and compute time, with
/// their histograms.
fn timing_section(
    md: &mut String,
    plots: &mut Plots,
    log: &RunLog,
) -> (Option<TimingFigures>, Option<TimingFigures>) {
    let _ = writeln!(md, "\n## Servo timing\n");
    let mut lateness: Vec<f64> = cycles(&log.states)
        .map(|s| s.lateness_ns as f64 / 1e3)
        .collect();
    let mut compute: Vec<f64> = cycles(&log.states)
        .map(|s| s.compute_ns as f64 / 1e3)
        .collect();
    let lateness_us = timing_figures(&mut lateness);
    let compute_us = timing_figures(&mut compute);
    let (Some(l), Some(c)) = (lateness_us, compute_us) else {
        let _ = writeln!(md, "No ServoState messages: no timing figures.");
        return (lateness_us, compute_us);
    };
    let _ = writeln!(md, "| µs | p50 | p90 | p99 | p99.9 | max |");
    let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|");
    for (label, t) in [("wake-up lateness", l), ("compute (to the publish)", c)] {
        let _ = writeln!(
            md,
            "| {label} | {} | {} | {} | {} | {} |",
            num(t.p50, 1),
            num(t.p90, 1),
            num(t.p99, 1),
            num(t.p999, 1),
            num(t.max, 1)
        );
    }
    let late_1ms = lateness.iter().filter(|v| **v >= 1000.0).count();
    let skipped = match (cycles(&log.states).next(), cycles(&log.states).last()) {
        (Some(a), Some(b)) => b.skipped_periods.saturating_sub(a.skipped_periods),
        _ => 0,
    };
    let _ = writeln!(
        md,
        "\n{} cycles logged; {late_1ms} woke up 1 ms or more late; {skipped} periods skipped (a skipped period is in no percentile).\n",
        lateness.len()
    );
    timing_windows(md, log);
    for (file, title, values, t) in [
        ("lateness.png", "Servo wake-up lateness", &lateness, l),
        ("compute.png", "Servo compute time", &compute, c),
    ] {
        let markers = vec![
            ("p50".to_string(), t.p50),
            ("p99".to_string(), t.p99),
            ("p99.9".to_string(), t.p999),
            ("max".to_string(), t.max),
        ];
        let buckets = log_buckets(values);
        if let Some(img) = plots.draw(file, title, |p| {
            mbfc_plot::latency_histogram(p, title, "µs", &buckets, &markers, 800, 450)
        }) {
            md.push_str(&img);
            md.push('\n');
        }
    }
    (lateness_us, compute_us)
}

/// The worst of the servo's own timing windows (its TimingReports), if it sent any.
fn timing_windows(md: &mut String, log: &RunLog) {
    if log.timing.is_empty() {
        return;
    }
    let worst =
        |f: fn(&log::TimingRow) -> u64| log.timing.iter().map(f).max().unwrap_or(0) as f64 / 1e3;
    let _ = writeln!(
        md,
        "The servo's own {} timing windows (TimingReport; their compute time includes publishing and notifying): worst p99.9 lateness {:.1} µs, worst lateness {:.1} µs, worst p99.9 compute {:.1} µs, worst compute {:.1} µs; overruns {}.\n",
        log.timing.len(),
        worst(|t| t.lateness_p999_ns),
        worst(|t| t.lateness_max_ns),
        worst(|t| t.compute_p999_ns),
        worst(|t| t.compute_max_ns),
        log.timing.last().map_or(0, |t| t.overruns)
    );
}

/// Seconds from the report's time 0.
fn rel(t: u64, t0: u64) -> f64 {
    (t as f64 - t0 as f64) / 1e9
}

/// "… and N more changes." under a table cut at [`MAX_ROWS`].
fn more_changes(md: &mut String, rows: usize) {
    if rows > MAX_ROWS {
        let _ = writeln!(md, "\n… and {} more changes.", rows - MAX_ROWS);
    }
}

/// Each change of the servo's mode or faults.
fn mode_table(md: &mut String, log: &RunLog, t0: u64) {
    let mut mode_changes: Vec<(u64, u8, u32)> = Vec::new();
    for s in &log.states {
        if mode_changes
            .last()
            .is_none_or(|&(_, m, f)| m != s.mode || f != s.faults)
        {
            mode_changes.push((s.t_ns, s.mode, s.faults));
        }
    }
    if mode_changes.is_empty() {
        return;
    }
    let _ = writeln!(md, "Servo mode and faults:\n");
    let _ = writeln!(md, "| t (s) | mode | faults |");
    let _ = writeln!(md, "|---:|---|---|");
    for (t, m, f) in mode_changes.iter().take(MAX_ROWS) {
        let faults: Vec<&str> = fault::describe(*f).collect();
        let _ = writeln!(
            md,
            "| {:.3} | {} | {} |",
            rel(*t, t0),
            mode_name(*m),
            if faults.is_empty() {
                "—".to_string()
            } else {
                faults.join(", ")
            }
        );
    }
    more_changes(md, mode_changes.len());
    md.push('\n');
}

/// Each change of the supervisor's state, and its timeline plot.
fn supervisor_section(md: &mut String, plots: &mut Plots, log: &RunLog, t0: u64) {
    if log.status_messages == 0 {
        let _ = writeln!(
            md,
            "No SupervisorStatus messages in this log (no supervisor ran, e.g. a standalone servo): no supervisor state timeline."
        );
        plots
            .notes
            .push("no supervisor messages: no state timeline".to_string());
        return;
    }
    let _ = writeln!(
        md,
        "Supervisor state ({} status messages):\n",
        log.status_messages
    );
    let _ = writeln!(md, "| t (s) | state | reason |");
    let _ = writeln!(md, "|---:|---|---|");
    for c in log.status_changes.iter().take(MAX_ROWS) {
        let name = state_name(c.state);
        let reason = if c.reason.is_empty() {
            "—".to_string()
        } else {
            c.reason.replace('|', "\\|")
        };
        let _ = writeln!(md, "| {:.3} | {name} | {reason} |", rel(c.t_ns, t0));
    }
    more_changes(md, log.status_changes.len());
    let changes: Vec<(f64, usize)> = log
        .status_changes
        .iter()
        .filter(|c| (c.state as usize) < STATE_NAMES.len())
        .map(|c| (rel(c.t_ns, t0), c.state as usize))
        .collect();
    let t_end = log
        .states
        .last()
        .map(|s| s.t_ns)
        .into_iter()
        .chain(log.status_changes.last().map(|c| c.t_ns))
        .max()
        .map_or(0.0, |t| rel(t, t0));
    md.push('\n');
    if let Some(img) = plots.draw("states.png", "Supervisor state over time", |p| {
        mbfc_plot::state_timeline(
            p,
            "Supervisor state",
            &changes,
            t_end,
            &STATE_NAMES,
            1000,
            300,
        )
    }) {
        md.push_str(&img);
    }
}

/// The log of a run as the report reads it (for tools that want the numbers, not the files).
pub fn read_log(mcap: &Path) -> Result<RunLog, ReportError> {
    log::read(mcap, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=1000).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 500.0);
        assert_eq!(percentile(&v, 0.99), 990.0);
        assert_eq!(percentile(&v, 0.999), 999.0);
        assert_eq!(percentile(&[7.0], 0.999), 7.0);
    }

    #[test]
    fn log_buckets_hold_every_value_once() {
        let mut v: Vec<f64> = (0..5000)
            .map(|i| 0.05 + (i as f64).powf(1.7) * 0.01)
            .collect();
        v.sort_by(f64::total_cmp);
        let b = log_buckets(&v);
        assert_eq!(b.iter().map(|b| b.count).sum::<u64>(), v.len() as u64);
        assert!(b.windows(2).all(|w| w[1].upper > w[0].upper));
        assert!(b.last().unwrap().upper >= *v.last().unwrap());
        let one = log_buckets(&[12.0]);
        assert_eq!(one.iter().map(|b| b.count).sum::<u64>(), 1);
    }
}
