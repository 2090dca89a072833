//! `mbfc faults`: the fault matrix against the real processes. Each case is
//! a short run of the whole system with its fault, judged from what the
//! processes published (the run's MCAP log and the servo's timing) and
//! printed as a table, or JSON.

use crate::SystemError;
use crate::system::{StartOptions, System};
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{ForceCommand, ServoMode, ServoState, SystemState, alive, fault, flag};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One row of the matrix.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub case: String,
    pub detected_by: String,
    pub reaction: String,
    /// From the fault to its detection (null where nothing is to detect).
    pub detection_ms: Option<f64>,
    /// Servo samples missing from the log (null where the case has no log).
    pub lost_samples: Option<u64>,
    pub pass: bool,
    /// Why it failed, or what was measured besides.
    pub notes: Vec<String>,
}

/// Where and with what a case runs.
struct Case<'a> {
    config: &'a Config,
    dir: &'a Path,
    exe: &'a Path,
}

type CaseFn = fn(&Case) -> Result<CaseResult, SystemError>;

/// How to run the matrix.
#[derive(Debug, Clone)]
pub struct FaultOptions {
    /// The `mbfc` binary whose subcommands are the processes.
    pub exe: PathBuf,
    /// Run one case only.
    pub only: Option<String>,
    /// Where the cases' run folders go (default: run.out_dir/faults-<timestamp>).
    pub out: Option<PathBuf>,
    /// Print a line as each case starts.
    pub progress: bool,
}

/// The matrix, in the order of the table.
const CASES: [(&str, CaseFn); 14] = [
    ("master-kill", master_kill),
    ("master-restart", master_restart),
    ("supervisor-kill", supervisor_kill),
    ("logger-kill-restart", logger_kill_restart),
    ("logger-stop", logger_stop),
    ("servo-kill", servo_kill),
    ("servo-restart", servo_restart),
    ("bad-commands", bad_commands),
    ("sensor-spike", sensor_spike),
    ("sensor-nan", sensor_nan),
    ("sensor-dropout", sensor_dropout),
    ("nonpassive-model", nonpassive_model),
    ("wrong-version", wrong_version),
    ("bad-config", bad_config),
];

/// The cases' names, in the matrix's order.
pub fn case_names() -> impl Iterator<Item = &'static str> {
    CASES.iter().map(|(n, _)| *n)
}

/// Run the matrix (or one case of it); every case's result, also written
/// to `faults.json` in the output folder.
pub fn run(config: &Config, opts: &FaultOptions) -> Result<Vec<CaseResult>, SystemError> {
    let selected: Vec<&(&str, CaseFn)> = match &opts.only {
        Some(name) => match CASES.iter().find(|(n, _)| n == name) {
            Some(c) => vec![c],
            None => {
                let names: Vec<&str> = case_names().collect();
                return Err(SystemError::BadArgument(format!(
                    "unknown case {name:?}; cases: {}",
                    names.join(", ")
                )));
            }
        },
        None => CASES.iter().collect(),
    };
    let out = opts.out.clone().unwrap_or_else(|| {
        PathBuf::from(&config.run.out_dir).join(format!("faults-{}", crate::run::timestamp()))
    });
    let mut results = Vec::new();
    for (i, (name, case)) in selected.into_iter().enumerate() {
        let mut c = config.clone();
        // Each case in a domain of its own: a crashed case cannot leak into the next.
        let base: String = c.ipc.domain.chars().take(12).collect();
        c.ipc.domain = format!("{base}-f{i}-{}", std::process::id() % 100_000);
        let dir = out.join(name);
        if opts.progress {
            eprintln!("mbfc faults: {name} …");
        }
        let env = Case {
            config: &c,
            dir: &dir,
            exe: &opts.exe,
        };
        let r = match case(&env) {
            Ok(r) => r,
            Err(e) => CaseResult {
                case: name.to_string(),
                detected_by: "—".to_string(),
                reaction: "—".to_string(),
                detection_ms: None,
                lost_samples: None,
                pass: false,
                notes: vec![format!("the case could not run: {e}")],
            },
        };
        results.push(r);
    }
    let _ = std::fs::create_dir_all(&out);
    let _ = std::fs::write(
        out.join("faults.json"),
        serde_json::to_string_pretty(&results).unwrap_or_default(),
    );
    Ok(results)
}

/// The results as a table, with each case's notes under it.
pub fn print_table(results: &[CaseResult]) {
    println!(
        "{:<20} {:<34} {:<44} {:>10} {:>6} {:>5}",
        "case", "detected by", "reaction", "detect ms", "lost", "pass"
    );
    for r in results {
        println!(
            "{:<20} {:<34} {:<44} {:>10} {:>6} {:>5}",
            r.case,
            r.detected_by,
            r.reaction,
            r.detection_ms
                .map_or("—".to_string(), |v| format!("{v:.1}")),
            r.lost_samples.map_or("—".to_string(), |v| v.to_string()),
            if r.pass { "yes" } else { "NO" }
        );
        for n in &r.notes {
            println!("{:<20} {n}", "");
        }
    }
}

struct Judge {
    name: String,
    notes: Vec<String>,
    pass: bool,
}

impl Judge {
    fn new(name: &str) -> Self {
        Judge {
            name: name.to_string(),
            notes: Vec::new(),
            pass: true,
        }
    }

    /// Record a check; a failing one fails the case.
    fn check(&mut self, ok: bool, what: impl Into<String>) {
        if !ok {
            self.pass = false;
            self.notes.push(format!("FAILED: {}", what.into()));
        }
    }

    fn note(&mut self, what: impl Into<String>) {
        self.notes.push(what.into());
    }

    fn done(
        self,
        detected_by: &str,
        reaction: String,
        detection_ms: Option<f64>,
        lost: Option<u64>,
    ) -> CaseResult {
        CaseResult {
            case: self.name,
            detected_by: detected_by.to_string(),
            reaction,
            detection_ms,
            lost_samples: lost,
            pass: self.pass,
            notes: self.notes,
        }
    }
}

fn ms_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-6
}

fn start(case: &Case, config: &Config, logger: bool) -> Result<System, SystemError> {
    start_with(
        case,
        config,
        &StartOptions {
            exe: case.exe.to_path_buf(),
            logger,
            ..StartOptions::default()
        },
    )
}

fn start_with(case: &Case, config: &Config, opts: &StartOptions) -> Result<System, SystemError> {
    let mut sys = System::prepare(config, case.dir, opts)?;
    sys.start_all(opts)?;
    sys.enable()?;
    Ok(sys)
}

/// Stop everything; the servo's timing JSON, if it wrote one.
fn finish(sys: &mut System, j: &mut Judge) -> Option<serde_json::Value> {
    for (name, exit, failure) in sys.stop_all() {
        if let Some(f) = failure {
            j.check(
                false,
                format!("{name} did not stop cleanly (exit {exit}): {f}"),
            );
        }
    }
    std::fs::read_to_string(sys.dir.join("timing.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
}

/// Servo seqs missing from a log between its first and last state.
fn missing_in_log(log: &mbfc_report::log::RunLog) -> u64 {
    let seqs: Vec<u64> = log.states.iter().map(|s| s.seq).collect();
    let (Some(first), Some(last)) = (seqs.first(), seqs.last()) else {
        return 0;
    };
    (last - first + 1).saturating_sub(seqs.len() as u64)
}

fn read_log(path: &Path) -> Result<mbfc_report::log::RunLog, SystemError> {
    mbfc_report::read_log(path).map_err(|e| SystemError::Log {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Energy audit of the states (the simulator's D(t)).
fn energy_min<'a>(states: impl IntoIterator<Item = &'a ServoState>) -> f64 {
    states
        .into_iter()
        .filter(|s| s.energy_j.is_finite())
        .map(|s| s.energy_j)
        .fold(f64::INFINITY, f64::min)
}

fn master_kill(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("master-kill");
    let mut sys = start(case, config, true)?;
    sys.watch(Duration::from_millis(700)); // mid-motion, before the impact
    let kill_ns = sys.kill("master", libc::SIGKILL)?;
    sys.watch(Duration::from_millis(800));
    let _timing = finish(&mut sys, &mut j);
    let m = &sys.monitor;
    let last_cmd = m
        .force_commands
        .iter()
        .map(|f| f.t_ns)
        .filter(|t| *t <= kill_ns)
        .max()
        .unwrap_or(kill_ns);
    let after: Vec<&ServoState> = m.all_states.iter().filter(|s| s.t_ns > kill_ns).collect();
    let stale = after.iter().find(|s| s.flags & flag::COMMAND_STALE != 0);
    let zero_at = after.iter().position(|s| s.fd[0] == 0.0 && s.fd[1] == 0.0);
    let zero = zero_at.map(|i| after[i]);
    let nominal = config.servo.command_stale_ms + config.servo.command_ramp_ms;
    let detection = stale.map(|s| ms_between(last_cmd, s.t_ns));
    j.check(
        detection.is_some(),
        "the servo never marked the command stale",
    );
    let ramp_ms = zero.map(|s| ms_between(last_cmd, s.t_ns));
    j.check(
        ramp_ms.is_some_and(|v| v <= 5.0 * nominal),
        format!("Fd reached zero {ramp_ms:?} ms after the last command (nominal {nominal} ms, allowed 5x)"),
    );
    if let Some(i) = zero_at {
        let rest_ok = after[i..].iter().all(|s| s.fd[0] == 0.0 && s.fd[1] == 0.0);
        j.check(
            rest_ok,
            "Fd came back after ramping to zero without a master",
        );
    }
    let emin = energy_min(&m.all_states);
    j.check(
        emin >= -1e-3,
        format!("the loop generated energy: D min {emin:.2e} J"),
    );
    let reported = m.statuses.iter().any(|s| {
        s.t_ns > kill_ns && s.alive & alive::MASTER == 0 && s.reason().contains("master lost")
    });
    j.check(reported, "the supervisor never reported the master lost");
    let log = read_log(&sys.dir.join("log.mcap"))?;
    let lost = missing_in_log(&log);
    j.check(
        lost == 0,
        format!("{lost} servo samples missing from the log"),
    );
    let reaction = format!(
        "Fd → 0 in {:.0} ms; D min {:.1e} J; master lost",
        ramp_ms.unwrap_or(f64::NAN),
        emin
    );
    Ok(j.done(
        "servo (stale command), supervisor",
        reaction,
        detection,
        Some(lost),
    ))
}

fn master_restart(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("master-restart");
    let mut sys = start(case, config, false)?;
    sys.watch(Duration::from_millis(500));
    let kill_ns = sys.kill("master", libc::SIGKILL)?;
    // The supervisor disables after the master has been lost for a while.
    sys.wait_for_state(SystemState::Standby)?;
    let disabled_ns = mbfc_rt::now_ns();
    sys.start("master", &[])?;
    let restart_ns = mbfc_rt::now_ns();
    sys.watch(Duration::from_millis(800));
    let resumed_alone = sys
        .monitor
        .all_states
        .iter()
        .any(|s| s.t_ns > restart_ns && s.mode == ServoMode::Enabled as u8);
    j.check(
        !resumed_alone,
        "the servo enabled again without an explicit enable",
    );
    let sup_alone = sys
        .monitor
        .statuses
        .iter()
        .any(|s| s.t_ns > restart_ns && s.state == SystemState::Enabled as u8);
    j.check(
        !sup_alone,
        "the supervisor enabled again without an explicit enable",
    );
    let enable_ns = mbfc_rt::now_ns();
    sys.enable()?;
    sys.watch(Duration::from_millis(300));
    let enabled = sys
        .monitor
        .all_states
        .iter()
        .any(|s| s.t_ns > enable_ns && s.mode == ServoMode::Enabled as u8);
    j.check(
        enabled,
        "the servo did not enable after the explicit enable",
    );
    let _ = finish(&mut sys, &mut j);
    let detection = ms_between(kill_ns, disabled_ns);
    Ok(j.done(
        "supervisor (master lost)",
        "disabled; resumes only on explicit enable".to_string(),
        Some(detection),
        None,
    ))
}

fn supervisor_kill(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("supervisor-kill");
    let mut sys = start(case, config, false)?;
    sys.watch(Duration::from_millis(500));
    let kill_ns = sys.kill("supervisor", libc::SIGKILL)?;
    sys.watch(
        Duration::from_millis(300) + Duration::from_secs_f64(config.servo.safe_stop_ms * 1e-3),
    );
    let _ = finish(&mut sys, &mut j);
    let m = &sys.monitor;
    let last_beat = m
        .statuses
        .iter()
        .map(|s| s.t_ns)
        .filter(|t| *t <= kill_ns)
        .max()
        .unwrap_or(kill_ns);
    let stop = m.all_states.iter().find(|s| {
        s.t_ns > kill_ns
            && s.mode == ServoMode::SafeStop as u8
            && s.faults & fault::HEARTBEAT_LOST != 0
    });
    let detection = stop.map(|s| ms_between(last_beat, s.t_ns));
    let nominal = config.servo.heartbeat_timeout_ms;
    j.check(
        detection.is_some_and(|d| d <= 5.0 * nominal && d >= nominal * 0.9),
        format!("safe stop {detection:?} ms after the last heartbeat (timeout {nominal} ms)"),
    );
    let off_after = stop.map_or(u64::MAX, |s| {
        s.t_ns + (config.servo.safe_stop_ms * 1e6) as u64 + 5_000_000
    });
    let torque_off = m
        .all_states
        .iter()
        .filter(|s| s.t_ns > off_after && s.mode != ServoMode::Off as u8)
        .all(|s| s.tau[0] == 0.0 && s.tau[1] == 0.0);
    j.check(
        torque_off,
        "torque was not off after the safe stop's damping phase",
    );
    Ok(j.done(
        "servo (heartbeat lost)",
        format!(
            "safe stop: damping, torque off after {} ms",
            config.servo.safe_stop_ms
        ),
        detection,
        None,
    ))
}

fn logger_kill_restart(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("logger-kill-restart");
    let mut sys = start(case, config, true)?;
    sys.watch(Duration::from_millis(1500));
    let kill_ns = sys.kill("logger", libc::SIGKILL)?;
    sys.watch(Duration::from_millis(500));
    sys.start("logger", &[])?;
    sys.watch(Duration::from_millis(1500));
    let timing = finish(&mut sys, &mut j);
    let first = read_log(&sys.dir.join("log.mcap"))?;
    let second = read_log(&sys.dir.join("log.1.mcap"))?;
    let seq_at_kill = sys
        .monitor
        .all_states
        .iter()
        .filter(|s| s.t_ns <= kill_ns)
        .map(|s| s.seq)
        .max()
        .unwrap_or(0);
    let last1 = first.states.last().map_or(0, |s| s.seq);
    let first2 = second.states.first().map_or(0, |s| s.seq);
    j.check(
        !first.states.is_empty(),
        "the killed logger's file is unreadable or empty",
    );
    j.check(
        last1 + 1000 + 100 >= seq_at_kill,
        format!("the killed logger's file ends at seq {last1}, the kill was at {seq_at_kill} (more than 1 s lost)"),
    );
    j.check(
        missing_in_log(&first) == 0,
        "the killed logger's file has holes",
    );
    j.check(second.complete, "the new log was not finished cleanly");
    j.check(missing_in_log(&second) == 0, "the new log has holes");
    j.check(
        first2 > last1,
        "the new log does not start after the old one",
    );
    let gap = first2.saturating_sub(last1 + 1);
    j.note(format!("log.mcap ends at seq {last1}; log.1.mcap starts at {first2}: {gap} samples between them not logged"));
    let monitor_missing = sys.monitor.states_missing();
    j.check(
        monitor_missing == 0,
        format!("the servo's stream had {monitor_missing} holes"),
    );
    if let Some(t) = &timing {
        j.check(
            t["publish_errors"] == 0,
            format!("servo publish errors: {}", t["publish_errors"]),
        );
        j.note(format!(
            "servo lateness p99 {} µs, skipped periods {}",
            t["lateness_ns"]["p99"].as_u64().unwrap_or(0) / 1000,
            t["skipped_periods"]
        ));
    }
    Ok(j.done(
        "logger restart (seq gap)",
        "servo unaffected; new log starts cleanly".to_string(),
        None,
        Some(gap),
    ))
}

fn logger_stop(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("logger-stop");
    let mut sys = start(case, config, true)?;
    sys.watch(Duration::from_millis(800));
    let stopped_ns = sys.kill("logger", libc::SIGSTOP)?;
    sys.watch(Duration::from_secs(2));
    sys.kill("logger", libc::SIGCONT)?;
    sys.watch(Duration::from_millis(1200));
    let timing = finish(&mut sys, &mut j);
    let during: Vec<u64> = sys
        .monitor
        .all_states
        .iter()
        .filter(|s| s.t_ns > stopped_ns && s.t_ns < stopped_ns + 2_000_000_000)
        .map(|s| s.seq)
        .collect();
    j.check(
        during.len() > 1500,
        format!(
            "the servo published only {} states while the logger was stopped",
            during.len()
        ),
    );
    j.check(
        during.windows(2).all(|w| w[1] == w[0] + 1),
        "the servo's stream had holes while the logger was stopped",
    );
    let log = read_log(&sys.dir.join("log.mcap"))?;
    let missing = missing_in_log(&log);
    let reported: u64 = log
        .gaps
        .iter()
        .filter(|g| g.topic == proto::SERVO_STATE.log_topic && g.kind == "gap")
        .map(|g| g.missing)
        .sum();
    j.check(missing > 0, "a 2 s stop should overflow the 1 s buffer");
    j.check(
        reported == missing,
        format!("the logger reported {reported} lost samples, {missing} are missing"),
    );
    if let Some(t) = &timing {
        j.check(t["publish_errors"] == 0, "servo publish errors");
    }
    Ok(j.done(
        "logger (seq check)",
        "servo never blocked; exact gap in /logger/gaps".to_string(),
        None,
        Some(missing),
    ))
}

fn servo_kill(case: &Case) -> Result<CaseResult, SystemError> {
    let (config, dir) = (case.config, case.dir);
    let mut j = Judge::new("servo-kill");
    let mut sys = start(case, config, false)?;
    sys.watch(Duration::from_millis(700));
    let kill_ns = sys.kill("servo", libc::SIGKILL)?;
    sys.watch(Duration::from_millis(500));
    let m = &sys.monitor;
    let last_state = m
        .all_states
        .iter()
        .map(|s| s.t_ns)
        .filter(|t| *t <= kill_ns + 2_000_000)
        .max()
        .unwrap_or(kill_ns);
    let noticed = m
        .statuses
        .iter()
        .find(|s| s.t_ns > last_state && s.alive & alive::SERVO == 0)
        .map(|s| ms_between(last_state, s.t_ns));
    let nominal = config.supervisor.servo_lost_ms;
    j.check(
        noticed.is_some_and(|d| d <= 5.0 * nominal),
        format!("the supervisor noticed {noticed:?} ms after the last state (nominal {nominal} ms, allowed 5x)"),
    );
    let commands_after = m
        .force_commands
        .iter()
        .filter(|f| f.t_ns > kill_ns + 20_000_000)
        .count();
    j.check(
        commands_after == 0,
        format!("the master sent {commands_after} commands to a dead servo"),
    );
    let master_log = std::fs::read_to_string(dir.join("master.log")).unwrap_or_default();
    j.check(
        master_log.contains("servo lost; holding"),
        "the master did not report holding",
    );
    let _ = finish(&mut sys, &mut j);
    Ok(j.done(
        "supervisor, master (WaitSet deadline)",
        "alarm; master holds".to_string(),
        noticed,
        None,
    ))
}

fn servo_restart(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("servo-restart");
    let mut sys = start(case, config, false)?;
    sys.watch(Duration::from_millis(500));
    sys.kill("servo", libc::SIGKILL)?;
    sys.wait_for_state(SystemState::Fault)?;
    // No cleanup by hand: the new servo and the supervisor deal with what the old one left.
    let restart_ns = mbfc_rt::now_ns();
    sys.start("servo", &[])?;
    sys.wait_for_state(SystemState::Standby)?;
    let back_ms = ms_between(restart_ns, mbfc_rt::now_ns());
    sys.enable()?;
    sys.watch(Duration::from_millis(300));
    let enabled = sys
        .monitor
        .all_states
        .iter()
        .any(|s| s.t_ns > restart_ns && s.mode == ServoMode::Enabled as u8);
    j.check(enabled, "the restarted servo could not be enabled");
    let _ = finish(&mut sys, &mut j);
    Ok(j.done(
        "supervisor (servo back)",
        format!("Standby {back_ms:.0} ms after the restart; enables"),
        None,
        None,
    ))
}

fn bad_commands(case: &Case) -> Result<CaseResult, SystemError> {
    let (config, dir) = (case.config, case.dir);
    let mut j = Judge::new("bad-commands");
    // The runner is the master here: a steady Fd = 0 with three bad commands among them.
    let opts = StartOptions {
        exe: case.exe.to_path_buf(),
        ..StartOptions::default()
    };
    let mut sys = System::prepare(config, dir, &opts)?;
    let ipc = |e| SystemError::ipc("stand in for the master", e);
    let cfg = proto::ipc_config(&config.ipc.domain).map_err(|e| ipc(e.to_string()))?;
    let node = proto::create_node(&cfg, proto::node::MASTER).map_err(|e| ipc(e.to_string()))?;
    let publisher = proto::open_topic::<ForceCommand>(&node, &proto::FORCE_COMMAND)
        .map_err(|e| ipc(e.to_string()))?
        .publisher_builder()
        .create()
        .map_err(|e| ipc(e.to_string()))?;
    sys.start("supervisor", &[])?;
    sys.start("servo", &[])?;
    let mut seq = 0;
    let mut send = |fd: [f64; 3]| {
        seq += 1;
        let _ = publisher.send_copy(ForceCommand {
            seq,
            t_ns: mbfc_rt::now_ns(),
            task_dim: 2,
            fd,
            ..ForceCommand::default()
        });
    };
    for _ in 0..200 {
        send([0.0; 3]);
        sys.monitor.poll();
        std::thread::sleep(Duration::from_millis(1));
    }
    sys.enable()?;
    let start_x = sys
        .monitor
        .all_states
        .last()
        .map(|s| s.x)
        .unwrap_or_default();
    let bad = [
        [f64::NAN, 0.0, 0.0],
        [0.0, f64::INFINITY, 0.0],
        [-1e9, 0.0, 0.0],
    ];
    let mut sent_bad = 0;
    for k in 0..1200 {
        if k % 300 == 150 && sent_bad < bad.len() {
            send(bad[sent_bad]);
            sent_bad += 1;
            // Alone in its cycle, so the servo judges it (it takes the newest).
            std::thread::sleep(Duration::from_millis(3));
        }
        send([0.0; 3]);
        sys.monitor.poll();
        std::thread::sleep(Duration::from_millis(1));
    }
    let m = &sys.monitor;
    let last = *m.all_states.last().ok_or(SystemError::NotRunning {
        name: "servo (no states)".to_string(),
    })?;
    j.check(
        last.commands_rejected == 3,
        format!("{} commands rejected, 3 sent", last.commands_rejected),
    );
    j.check(
        m.all_states.iter().all(|s| s.fd.iter().all(|f| *f == 0.0)),
        "a bad command was applied",
    );
    j.check(
        last.mode == ServoMode::Enabled as u8,
        "the robot stopped over bad commands",
    );
    let moved = ((last.x[0] - start_x[0]).powi(2) + (last.x[1] - start_x[1]).powi(2)).sqrt();
    j.check(moved < 1e-3, format!("the robot moved {moved:.4} m"));
    drop(publisher);
    drop(node);
    let _ = finish(&mut sys, &mut j);
    Ok(j.done(
        "servo (validation)",
        format!(
            "rejected {} of 3, counted; robot unaffected",
            last.commands_rejected
        ),
        None,
        None,
    ))
}

/// A sensor fault at plant time 1.0 s (mid-motion): fault, safe stop, the sample in the log.
fn sensor_case(
    name: &str,
    case: &Case,
    set: &str,
    bit: u32,
    what: &str,
) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new(name);
    let mut c = config.clone();
    let bad = |e: String| SystemError::CaseConfig(format!("{set}: {e}"));
    let mut table = toml::Table::try_from(&c).map_err(|e| bad(e.to_string()))?;
    mbfc_config::apply_override(&mut table, set).map_err(|e| bad(e.to_string()))?;
    c = table
        .try_into()
        .map_err(|e: toml::de::Error| bad(e.to_string()))?;
    let mut sys = start(case, &c, true)?;
    sys.wait_until("servo", |m| {
        m.poll();
        m.all_states.iter().any(|s| s.faults != 0)
    })?;
    sys.watch(Duration::from_millis(200));
    let _ = finish(&mut sys, &mut j);
    let m = &sys.monitor;
    let tripped = m.all_states.iter().find(|s| s.faults & bit != 0).copied();
    j.check(tripped.is_some(), format!("no {what} fault"));
    let stopped = m
        .statuses
        .iter()
        .any(|s| s.state == SystemState::SafeStop as u8);
    j.check(stopped, "the supervisor did not reach SafeStop");
    let log = read_log(&sys.dir.join("log.mcap"))?;
    let culprit = log.states.iter().find(|s| match bit {
        fault::FORCE_LIMIT => {
            (s.fe[0] * s.fe[0] + s.fe[1] * s.fe[1]).sqrt() > c.servo.force_limit_n
        }
        fault::SENSOR_INVALID => !(s.fe[0].is_finite() && s.fe[1].is_finite()),
        _ => false,
    });
    let in_log = match bit {
        fault::SENSOR_STALE => {
            // The frozen readings are all there: identical fe for the stale window.
            let run: usize = log.states.windows(2).filter(|w| w[0].fe == w[1].fe).count();
            run as f64 >= c.servo.sensor_stale_ms
        }
        _ => culprit.is_some(),
    };
    j.check(in_log, "the sample that caused the fault is not in the log");
    // For a frozen sensor the cause is the first of the identical readings before the trip.
    let frozen_since = tripped.and_then(|t| {
        let before: Vec<_> = log.states.iter().filter(|s| s.t_ns <= t.t_ns).collect();
        let last = before.last()?;
        before
            .iter()
            .rev()
            .take_while(|s| s.fe == last.fe)
            .last()
            .map(|s| s.t_ns)
    });
    let detection = match (
        culprit.map(|c| c.t_ns).or(if bit == fault::SENSOR_STALE {
            frozen_since
        } else {
            None
        }),
        tripped,
    ) {
        (Some(cause), Some(t)) => Some(ms_between(cause, t.t_ns)),
        _ => None,
    };
    let lost = missing_in_log(&log);
    j.check(lost == 0, format!("{lost} samples missing from the log"));
    Ok(j.done(
        &format!("servo ({what})"),
        "fault, safe stop; sample logged".to_string(),
        detection,
        Some(lost),
    ))
}

fn sensor_spike(case: &Case) -> Result<CaseResult, SystemError> {
    sensor_case(
        "sensor-spike",
        case,
        "faults.force_spike_at_s=1.0",
        fault::FORCE_LIMIT,
        "force limit",
    )
}

fn sensor_nan(case: &Case) -> Result<CaseResult, SystemError> {
    sensor_case(
        "sensor-nan",
        case,
        "faults.force_nan_at_s=1.0",
        fault::SENSOR_INVALID,
        "invalid sensor",
    )
}

fn sensor_dropout(case: &Case) -> Result<CaseResult, SystemError> {
    sensor_case(
        "sensor-dropout",
        case,
        "faults.force_dropout_at_s=1.0",
        fault::SENSOR_STALE,
        "stale sensor",
    )
}

fn nonpassive_model(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("nonpassive-model");
    let mut c = config.clone();
    c.control.matched_eps = -0.5; // Mr = 0.5 M
    let opts = StartOptions {
        allow_nonpassive: true,
        logger: true,
        ..StartOptions::for_config(&c, case.exe)
    };
    let mut sys = start_with(case, &c, &opts)?;
    let enabled_ns = mbfc_rt::now_ns();
    let tripped = sys.wait_for_state(SystemState::SafeStop);
    j.check(tripped.is_ok(), "the passivity observer never tripped");
    sys.watch(Duration::from_millis(200));
    let _ = finish(&mut sys, &mut j);
    let m = &sys.monitor;
    let trip = m
        .statuses
        .iter()
        .find(|s| s.state == SystemState::Fault as u8)
        .copied();
    let reason = trip.map(|s| s.reason().to_string()).unwrap_or_default();
    j.check(
        reason.contains("passivity"),
        format!("the trip was not the observer's: {reason:?}"),
    );
    let trip_ns = trip.map_or(u64::MAX, |s| s.t_ns);
    // Before the limit cycle grows: the first contact (impact) and at most a
    // bounce or two, with little energy generated.
    let wall = mbfc_scenario::WallGeometry::from_config(&c);
    let mut breaks = 0;
    let mut was_in = false;
    let mut impact_ns = None;
    for s in m
        .all_states
        .iter()
        .filter(|s| s.t_ns >= enabled_ns && s.t_ns <= trip_ns)
    {
        let inside =
            (wall.point.x - s.x[0]) * wall.normal.x + (wall.point.y - s.x[1]) * wall.normal.y > 0.0;
        if inside && impact_ns.is_none() {
            impact_ns = Some(s.t_ns);
        }
        if was_in && !inside {
            breaks += 1;
        }
        was_in = inside;
    }
    let d_at_trip = energy_min(m.all_states.iter().filter(|s| s.t_ns <= trip_ns));
    j.check(
        breaks <= 3,
        format!("{breaks} contact breaks before the trip: the limit cycle had grown"),
    );
    j.check(
        d_at_trip > -1.0,
        format!("D reached {d_at_trip:.2} J before the trip"),
    );
    let detection = impact_ns.map(|i| ms_between(i, trip_ns));
    j.note(format!("observer energy at trip {:.3} J; {breaks} contact breaks before it; D min {d_at_trip:.3} J", trip.map_or(f64::NAN, |s| s.passivity_energy_j)));
    Ok(j.done(
        "supervisor (passivity observer)",
        "fault, safe stop".to_string(),
        detection,
        None,
    ))
}

fn wrong_version(case: &Case) -> Result<CaseResult, SystemError> {
    let config = case.config;
    let mut j = Judge::new("wrong-version");
    let mut sys = start(case, config, false)?;
    sys.watch(Duration::from_millis(300));
    let exe = case.exe;
    let set = format!("ipc.domain={}", config.ipc.domain);
    let out = std::process::Command::new(exe)
        .args([
            "topic",
            "echo",
            "/servo/state",
            "--set",
            &set,
            "--next-version",
            "--count",
            "1",
        ])
        .output()
        .map_err(|source| SystemError::Spawn {
            name: "mbfc topic echo".to_string(),
            source,
        })?;
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    j.check(
        !out.status.success(),
        "the late process with another message version kept running",
    );
    j.check(
        err.contains("mbfc::ServoState.v1") && err.contains("mbfc::ServoState.v2"),
        format!("the error does not name both types: {err}"),
    );
    let before = sys.monitor.all_states.len();
    sys.watch(Duration::from_millis(300));
    j.check(
        sys.monitor.all_states.len() > before + 200,
        "the servo stopped publishing",
    );
    j.check(
        sys.monitor.system_state() == Some(SystemState::Enabled),
        "the system left Enabled",
    );
    j.check(sys.dead().is_empty(), "a process of the system died");
    let _ = finish(&mut sys, &mut j);
    j.note(err.lines().last().unwrap_or_default().to_string());
    Ok(j.done(
        "the late process (type check)",
        "exits naming both types; others run on".to_string(),
        None,
        None,
    ))
}

fn bad_config(case: &Case) -> Result<CaseResult, SystemError> {
    let (config, dir) = (case.config, case.dir);
    let mut j = Judge::new("bad-config");
    let exe = case.exe;
    let set = format!("ipc.domain={}", config.ipc.domain);
    for (arg, field) in [
        ("control.kvv=3", "control.kvv"),
        ("servo.force_limit_n=-5", "servo.force_limit_n"),
    ] {
        let out_dir = dir.join(field);
        let out = std::process::Command::new(exe)
            .args([
                "run",
                "--set",
                &set,
                "--set",
                arg,
                "--out",
                &out_dir.to_string_lossy(),
            ])
            .output()
            .map_err(|source| SystemError::Spawn {
                name: "mbfc run".to_string(),
                source,
            })?;
        let err = String::from_utf8_lossy(&out.stderr);
        j.check(
            out.status.code() == Some(2),
            format!(
                "--set {arg}: exit status {:?}, expected 2",
                out.status.code()
            ),
        );
        j.check(
            err.contains(field),
            format!("--set {arg}: the message does not name {field}: {err}"),
        );
        j.check(
            !out_dir.exists(),
            format!("--set {arg}: a run folder was created"),
        );
    }
    let cfg = proto::ipc_config(&config.ipc.domain)
        .map_err(|e| SystemError::ipc("configure the domain", e))?;
    j.check(
        !proto::live_node_exists(&cfg, proto::node::SERVO),
        "a servo started anyway",
    );
    Ok(j.done(
        "config loader",
        "refused naming the field; nothing started".to_string(),
        None,
        None,
    ))
}
