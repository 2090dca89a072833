//! `mbfc faults`: the fault matrix against the real processes. Each case is
//! a short run of the whole system with its fault: one runner starts it,
//! plays the case's steps (watch, kill, restart, wait for a state…) and
//! stops it; the case's judge then reads what the processes published (the
//! monitor's view, the run's MCAP log, the servo's timing JSON). The matrix
//! is a table of those descriptions.

mod remote;

use crate::SystemError;
use crate::system::{StartOptions, System};
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{ForceCommand, ServoMode, ServoState, SystemState, alive, fault, flag};
use mbfc_servo::TimingJson;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Output;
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

/// What a case starts before its steps.
#[derive(Clone, Copy)]
enum Setup {
    /// The whole system as `mbfc run` starts it, enabled; with the logger or not.
    Enabled { logger: bool },
    /// Supervisor and servo only, not enabled: the runner is the master.
    NoMaster,
    /// Nothing: the case runs commands of its own.
    Nothing,
    /// Both sites of a remote teleoperation on this PC (config/remote.toml),
    /// enabled; the master site's bridge speaking the next message version
    /// (then nothing is enabled).
    TwoSites { next_version_master: bool },
}

/// One thing a case does to the running system, in order. `mark` names the
/// moment (CLOCK_MONOTONIC ns) for the judge.
#[derive(Clone, Copy)]
enum Step {
    Watch(Duration),
    /// Watch for the servo's safe-stop damping time plus this much.
    WatchSafeStopPlus(Duration),
    Signal {
        proc: &'static str,
        sig: i32,
        mark: &'static str,
    },
    Start {
        proc: &'static str,
        mark: &'static str,
    },
    /// Wait for a supervisor state; a case fails (rather than errs) if it never comes.
    WaitFor {
        state: SystemState,
        mark: &'static str,
    },
    /// Wait until some servo state carries a fault bit.
    UntilServoFault,
    Enable {
        mark: &'static str,
    },
    Mark(&'static str),
    /// Something only this case does.
    Custom(fn(&mut Ctx) -> Result<(), SystemError>),
}

/// A case of the matrix.
struct CaseSpec {
    name: &'static str,
    /// The configuration change the case runs with.
    config: fn(&mut Config),
    allow_nonpassive: bool,
    setup: Setup,
    steps: &'static [Step],
    judge: fn(&mut Ctx) -> Result<Verdict, SystemError>,
}

/// What the judge says besides pass/fail (collected in the context's Judge).
struct Verdict {
    detected_by: &'static str,
    reaction: String,
    detection_ms: Option<f64>,
    lost: Option<u64>,
}

/// Everything a case's steps and judge see.
struct Ctx {
    config: Config,
    dir: PathBuf,
    exe: PathBuf,
    sys: Option<System>,
    /// The master site of a two-site case.
    master_site: Option<System>,
    marks: HashMap<&'static str, u64>,
    /// Output of commands a custom step ran.
    outputs: Vec<(String, Output)>,
    /// The servo's timing JSON, once the system has stopped.
    timing: Option<TimingJson>,
    judge: Judge,
}

impl Ctx {
    fn sys(&mut self) -> &mut System {
        self.sys.as_mut().expect("the case started a system")
    }

    /// The system a process name of a step belongs to: `master-site/NAME`
    /// is the master site's process of a two-site case.
    fn site_of(&mut self, proc: &'static str) -> (&mut System, &'static str) {
        match proc.strip_prefix("master-site/") {
            Some(name) => (
                self.master_site
                    .as_mut()
                    .expect("a two-site case started the master site"),
                name,
            ),
            None => (self.sys(), proc),
        }
    }

    fn mark(&self, name: &str) -> u64 {
        self.marks.get(name).copied().unwrap_or(u64::MAX)
    }

    fn set_mark(&mut self, name: &'static str) {
        self.marks.insert(name, mbfc_rt::now_ns());
    }

    fn read_log(&self, file: &str) -> Result<mbfc_report::log::RunLog, SystemError> {
        let path = self.dir.join(file);
        mbfc_report::read_log(&path).map_err(|e| SystemError::Log {
            path: path.clone(),
            message: e.to_string(),
        })
    }
}

struct Judge {
    notes: Vec<String>,
    pass: bool,
}

impl Judge {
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
}

/// The cases' names, in the matrix's order.
pub fn case_names() -> impl Iterator<Item = &'static str> {
    CASES.iter().map(|c| c.name)
}

/// Run the matrix (or one case of it); every case's result, also written
/// to `faults.json` in the output folder.
pub fn run(config: &Config, opts: &FaultOptions) -> Result<Vec<CaseResult>, SystemError> {
    let selected: Vec<&CaseSpec> = match &opts.only {
        Some(name) => match CASES.iter().find(|c| c.name == name) {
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
    for (i, spec) in selected.into_iter().enumerate() {
        let mut c = config.clone();
        // Each case in a domain of its own: a crashed case cannot leak into the next.
        let base: String = c.ipc.domain.chars().take(12).collect();
        c.ipc.domain = format!("{base}-f{i}-{}", std::process::id() % 100_000);
        if opts.progress {
            eprintln!("mbfc faults: {} …", spec.name);
        }
        let result =
            run_case(spec, c, &out.join(spec.name), &opts.exe).unwrap_or_else(|e| CaseResult {
                case: spec.name.to_string(),
                detected_by: "—".to_string(),
                reaction: "—".to_string(),
                detection_ms: None,
                lost_samples: None,
                pass: false,
                notes: vec![format!("the case could not run: {e}")],
            });
        results.push(result);
    }
    let _ = std::fs::create_dir_all(&out);
    let _ = std::fs::write(
        out.join("faults.json"),
        serde_json::to_string_pretty(&results).unwrap_or_default(),
    );
    Ok(results)
}

/// Start the case's system, play its steps, stop it, judge.
fn run_case(
    spec: &CaseSpec,
    mut config: Config,
    dir: &Path,
    exe: &Path,
) -> Result<CaseResult, SystemError> {
    (spec.config)(&mut config);
    let opts = StartOptions {
        allow_nonpassive: spec.allow_nonpassive,
        logger: matches!(spec.setup, Setup::Enabled { logger: true }),
        drive_sim: false,
        ..StartOptions::for_config(&config, exe)
    };
    // The judges look at every message of the case: a recording with room
    // for the longest case, whose overflow fails the case rather than
    // letting a judge miss what came later.
    let prepare = |config: &Config| -> Result<System, SystemError> {
        let mut sys = System::prepare(config, dir, &opts)?;
        sys.monitor.record(CASE_RECORDING);
        Ok(sys)
    };
    let sys = match spec.setup {
        Setup::Enabled { .. } => {
            let mut sys = prepare(&config)?;
            sys.start_all(&opts)?;
            sys.enable()?;
            Some(sys)
        }
        Setup::NoMaster => Some(prepare(&config)?),
        Setup::Nothing => None,
        Setup::TwoSites { .. } => None,
    };
    let mut master_site = None;
    let sys = match spec.setup {
        Setup::TwoSites {
            next_version_master,
        } => {
            let (slave, master) = remote::start_two_sites(&config, dir, exe, next_version_master)?;
            master_site = Some(master);
            Some(slave)
        }
        _ => sys,
    };
    let mut ctx = Ctx {
        config,
        dir: dir.to_path_buf(),
        exe: exe.to_path_buf(),
        sys,
        master_site,
        marks: HashMap::new(),
        outputs: Vec::new(),
        timing: None,
        judge: Judge {
            notes: Vec::new(),
            pass: true,
        },
    };
    for step in spec.steps {
        play(&mut ctx, step)?;
    }
    if let Some(m) = ctx.master_site.as_mut() {
        if let Some(sys) = ctx.sys.as_mut() {
            sys.monitor.operator(mbfc_protocol::ModeRequest::Disable, 0);
        }
        for (name, exit, failure) in m.stop_all() {
            if let Some(f) = failure {
                ctx.judge.check(
                    false,
                    format!("master site: {name} did not stop cleanly (exit {exit}): {f}"),
                );
            }
        }
    }
    if let Some(sys) = ctx.sys.as_mut() {
        for (name, exit, failure) in sys.stop_all() {
            if let Some(f) = failure {
                ctx.judge.check(
                    false,
                    format!("{name} did not stop cleanly (exit {exit}): {f}"),
                );
            }
        }
        ctx.timing = TimingJson::read(&sys.dir.join("timing.json")).ok();
        let rec = sys.monitor.recorded();
        ctx.judge.check(
            !rec.is_full(),
            format!(
                "the case outran its recording ({} messages of a kind; {} left out)",
                rec.cap(),
                rec.left_out
            ),
        );
    }
    let v = (spec.judge)(&mut ctx)?;
    Ok(CaseResult {
        case: spec.name.to_string(),
        detected_by: v.detected_by.to_string(),
        reaction: v.reaction,
        detection_ms: v.detection_ms,
        lost_samples: v.lost,
        pass: ctx.judge.pass,
        notes: ctx.judge.notes,
    })
}

fn play(ctx: &mut Ctx, step: &Step) -> Result<(), SystemError> {
    match *step {
        Step::Watch(d) => {
            if ctx.master_site.is_some() {
                remote::watch_both(ctx, d);
            } else {
                ctx.sys().watch(d)
            }
        }
        Step::WatchSafeStopPlus(d) => {
            let damping = Duration::from_secs_f64(ctx.config.servo.safe_stop_ms * 1e-3);
            ctx.sys().watch(d + damping);
        }
        Step::Signal { proc, sig, mark } => {
            let (sys, name) = ctx.site_of(proc);
            let t = sys.kill(name, sig)?;
            ctx.marks.insert(mark, t);
        }
        Step::Start { proc, mark } => {
            let (sys, name) = ctx.site_of(proc);
            sys.start(name, &[])?;
            ctx.set_mark(mark);
        }
        Step::WaitFor { state, mark } => match ctx.sys().wait_for_state(state) {
            Ok(()) => ctx.set_mark(mark),
            Err(e) => ctx.judge.check(false, e.to_string()),
        },
        Step::UntilServoFault => ctx.sys().wait_until("servo", |m| {
            m.poll();
            m.faults_seen() != 0
        })?,
        Step::Enable { mark } => {
            ctx.set_mark(mark);
            ctx.sys().enable()?;
        }
        Step::Mark(mark) => ctx.set_mark(mark),
        Step::Custom(f) => f(ctx)?,
    }
    Ok(())
}

/// Print the results as a table, with each case's notes under it.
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

fn ms_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-6
}

/// Servo seqs missing from a log between its first and last state.
fn missing_in_log(log: &mbfc_report::log::RunLog) -> u64 {
    let seqs: Vec<u64> = log.states.iter().map(|s| s.seq).collect();
    let (Some(first), Some(last)) = (seqs.first(), seqs.last()) else {
        return 0;
    };
    (last - first + 1).saturating_sub(seqs.len() as u64)
}

/// Energy audit of the states (the simulator's D(t)).
fn energy_min<'a>(states: impl IntoIterator<Item = &'a ServoState>) -> f64 {
    states
        .into_iter()
        .filter(|s| s.energy_j.is_finite())
        .map(|s| s.energy_j)
        .fold(f64::INFINITY, f64::min)
}

fn no_change(_: &mut Config) {}

/// The monitor of the case's system (a free function, so the judge can
/// borrow it beside `ctx.judge`).
fn monitor(sys: &Option<System>) -> &crate::Monitor {
    &sys.as_ref().expect("the case started a system").monitor
}

/// Messages of each kind a case's monitor keeps: 30 s of ServoState at
/// 1 kHz, twice the longest case.
const CASE_RECORDING: usize = 30_000;

const fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

/// The matrix, in the order of the fault table.
const CASES: [CaseSpec; 19] = [
    CaseSpec {
        name: "master-kill",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(700)), // mid-motion, before the impact
            Step::Signal {
                proc: "master",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            Step::Watch(ms(800)),
        ],
        judge: judge_master_kill,
    },
    CaseSpec {
        name: "master-restart",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(500)),
            Step::Signal {
                proc: "master",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            // The supervisor disables after the master has been lost for a while.
            Step::WaitFor {
                state: SystemState::Standby,
                mark: "disabled",
            },
            Step::Start {
                proc: "master",
                mark: "restart",
            },
            Step::Watch(ms(800)),
            Step::Enable { mark: "enable" },
            Step::Watch(ms(300)),
        ],
        judge: judge_master_restart,
    },
    CaseSpec {
        name: "supervisor-kill",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: false },
        steps: &[
            Step::Watch(ms(500)),
            Step::Signal {
                proc: "supervisor",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            Step::WatchSafeStopPlus(ms(300)),
        ],
        judge: judge_supervisor_kill,
    },
    CaseSpec {
        name: "logger-kill-restart",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(1500)),
            Step::Signal {
                proc: "logger",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            Step::Watch(ms(500)),
            Step::Start {
                proc: "logger",
                mark: "restart",
            },
            Step::Watch(ms(1500)),
        ],
        judge: judge_logger_kill_restart,
    },
    CaseSpec {
        name: "logger-stop",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(800)),
            Step::Signal {
                proc: "logger",
                sig: libc::SIGSTOP,
                mark: "stop",
            },
            Step::Watch(ms(2000)),
            Step::Signal {
                proc: "logger",
                sig: libc::SIGCONT,
                mark: "cont",
            },
            Step::Watch(ms(1200)),
        ],
        judge: judge_logger_stop,
    },
    CaseSpec {
        name: "servo-kill",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: false },
        steps: &[
            Step::Watch(ms(700)),
            Step::Signal {
                proc: "servo",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            Step::Watch(ms(500)),
        ],
        judge: judge_servo_kill,
    },
    CaseSpec {
        name: "servo-restart",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(500)),
            Step::Signal {
                proc: "servo",
                sig: libc::SIGKILL,
                mark: "kill",
            },
            Step::WaitFor {
                state: SystemState::Fault,
                mark: "fault",
            },
            // No cleanup by hand: the new servo and the supervisor deal with what the old one left.
            Step::Mark("restart"),
            Step::Start {
                proc: "servo",
                mark: "started",
            },
            Step::WaitFor {
                state: SystemState::Standby,
                mark: "standby",
            },
            Step::Enable { mark: "enable" },
            Step::Watch(ms(300)),
        ],
        judge: judge_servo_restart,
    },
    CaseSpec {
        name: "bad-commands",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::NoMaster,
        steps: &[Step::Custom(send_bad_commands)],
        judge: judge_bad_commands,
    },
    CaseSpec {
        name: "sensor-spike",
        config: |c| c.faults.force_spike_at_s = Some(1.0),
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[Step::UntilServoFault, Step::Watch(ms(200))],
        judge: |ctx| judge_sensor(ctx, fault::FORCE_LIMIT, "force limit"),
    },
    CaseSpec {
        name: "sensor-nan",
        config: |c| c.faults.force_nan_at_s = Some(1.0),
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[Step::UntilServoFault, Step::Watch(ms(200))],
        judge: |ctx| judge_sensor(ctx, fault::SENSOR_INVALID, "invalid sensor"),
    },
    CaseSpec {
        name: "sensor-dropout",
        config: |c| c.faults.force_dropout_at_s = Some(1.0),
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[Step::UntilServoFault, Step::Watch(ms(200))],
        judge: |ctx| judge_sensor(ctx, fault::SENSOR_STALE, "stale sensor"),
    },
    CaseSpec {
        name: "nonpassive-model",
        config: |c| c.control.matched_eps = -0.5, // Mr = 0.5 M
        allow_nonpassive: true,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Mark("enabled"),
            Step::WaitFor {
                state: SystemState::SafeStop,
                mark: "safe-stop",
            },
            Step::Watch(ms(200)),
        ],
        judge: judge_nonpassive,
    },
    CaseSpec {
        name: "wrong-version",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Enabled { logger: true },
        steps: &[
            Step::Watch(ms(300)),
            Step::Custom(subscribe_with_next_version),
            Step::Watch(ms(300)),
            Step::Custom(still_running),
        ],
        judge: judge_wrong_version,
    },
    CaseSpec {
        name: "bad-config",
        config: no_change,
        allow_nonpassive: false,
        setup: Setup::Nothing,
        steps: &[Step::Custom(run_bad_configs)],
        judge: judge_bad_config,
    },
    remote::BRIDGE_KILL_SLAVE_SITE,
    remote::BRIDGE_KILL_MASTER_SITE,
    remote::NETWORK_PARTITION,
    remote::NETWORK_STALL,
    remote::BRIDGE_VERSION,
];

fn judge_master_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let kill_ns = ctx.mark("kill");
    let log = ctx.read_log("log.mcap")?;
    let config = &ctx.config;
    let m = monitor(&ctx.sys);
    let j = &mut ctx.judge;
    let last_cmd = m
        .recorded()
        .force_commands
        .iter()
        .map(|f| f.t_ns)
        .filter(|t| *t <= kill_ns)
        .max()
        .unwrap_or(kill_ns);
    let after: Vec<&ServoState> = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > kill_ns)
        .collect();
    let stale = after.iter().find(|s| s.flags & flag::COMMAND_STALE != 0);
    let zero_at = after.iter().position(|s| s.fd[0] == 0.0 && s.fd[1] == 0.0);
    let nominal = config.servo.command_stale_ms + config.servo.command_ramp_ms;
    let detection = stale.map(|s| ms_between(last_cmd, s.t_ns));
    j.check(
        detection.is_some(),
        "the servo never marked the command stale",
    );
    let ramp_ms = zero_at.map(|i| ms_between(last_cmd, after[i].t_ns));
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
    let emin = energy_min(&m.recorded().states);
    j.check(
        emin >= -1e-3,
        format!("the loop generated energy: D min {emin:.2e} J"),
    );
    let reported = m.recorded().statuses.iter().any(|s| {
        s.t_ns > kill_ns && s.alive & alive::MASTER == 0 && s.reason().contains("master lost")
    });
    j.check(reported, "the supervisor never reported the master lost");
    let lost = missing_in_log(&log);
    j.check(
        lost == 0,
        format!("{lost} servo samples missing from the log"),
    );
    Ok(Verdict {
        detected_by: "servo (stale command), supervisor",
        reaction: format!(
            "Fd → 0 in {:.0} ms; D min {:.1e} J; master lost",
            ramp_ms.unwrap_or(f64::NAN),
            emin
        ),
        detection_ms: detection,
        lost: Some(lost),
    })
}

fn judge_master_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let (kill, disabled, restart, enable) = (
        ctx.mark("kill"),
        ctx.mark("disabled"),
        ctx.mark("restart"),
        ctx.mark("enable"),
    );
    let m = monitor(&ctx.sys);
    let between = |t: u64| t > restart && t < enable;
    let resumed_alone = m
        .recorded()
        .states
        .iter()
        .any(|s| between(s.t_ns) && s.mode == ServoMode::Enabled as u8);
    let sup_alone = m
        .recorded()
        .statuses
        .iter()
        .any(|s| between(s.t_ns) && s.state == SystemState::Enabled as u8);
    let enabled = m
        .recorded()
        .states
        .iter()
        .any(|s| s.t_ns > enable && s.mode == ServoMode::Enabled as u8);
    let j = &mut ctx.judge;
    j.check(
        !resumed_alone,
        "the servo enabled again without an explicit enable",
    );
    j.check(
        !sup_alone,
        "the supervisor enabled again without an explicit enable",
    );
    j.check(
        enabled,
        "the servo did not enable after the explicit enable",
    );
    Ok(Verdict {
        detected_by: "supervisor (master lost)",
        reaction: "disabled; resumes only on explicit enable".to_string(),
        detection_ms: Some(ms_between(kill, disabled)),
        lost: None,
    })
}

fn judge_supervisor_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let kill_ns = ctx.mark("kill");
    let config = &ctx.config;
    let m = monitor(&ctx.sys);
    let last_beat = m
        .recorded()
        .statuses
        .iter()
        .map(|s| s.t_ns)
        .filter(|t| *t <= kill_ns)
        .max()
        .unwrap_or(kill_ns);
    let stop = m.recorded().states.iter().find(|s| {
        s.t_ns > kill_ns
            && s.mode == ServoMode::SafeStop as u8
            && s.faults & fault::HEARTBEAT_LOST != 0
    });
    let detection = stop.map(|s| ms_between(last_beat, s.t_ns));
    let nominal = config.servo.heartbeat_timeout_ms;
    let off_after = stop.map_or(u64::MAX, |s| {
        s.t_ns + (config.servo.safe_stop_ms * 1e6) as u64 + 5_000_000
    });
    let torque_off = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > off_after && s.mode != ServoMode::Off as u8)
        .all(|s| s.tau[0] == 0.0 && s.tau[1] == 0.0);
    let safe_stop_ms = config.servo.safe_stop_ms;
    let j = &mut ctx.judge;
    j.check(
        detection.is_some_and(|d| d <= 5.0 * nominal && d >= nominal * 0.9),
        format!("safe stop {detection:?} ms after the last heartbeat (timeout {nominal} ms)"),
    );
    j.check(
        torque_off,
        "torque was not off after the safe stop's damping phase",
    );
    Ok(Verdict {
        detected_by: "servo (heartbeat lost)",
        reaction: format!("safe stop: damping, torque off after {safe_stop_ms} ms"),
        detection_ms: detection,
        lost: None,
    })
}

fn judge_logger_kill_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let kill_ns = ctx.mark("kill");
    let first = ctx.read_log("log.mcap")?;
    let second = ctx.read_log("log.1.mcap")?;
    let m = monitor(&ctx.sys);
    let seq_at_kill = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns <= kill_ns)
        .map(|s| s.seq)
        .max()
        .unwrap_or(0);
    let monitor_missing = m.states_missing();
    let last1 = first.states.last().map_or(0, |s| s.seq);
    let first2 = second.states.first().map_or(0, |s| s.seq);
    let timing = ctx.timing.clone();
    let j = &mut ctx.judge;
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
    j.check(
        monitor_missing == 0,
        format!("the servo's stream had {monitor_missing} holes"),
    );
    if let Some(t) = timing.as_ref() {
        let publish_errors = t.servo.as_ref().map_or(0, |s| s.publish_errors);
        j.check(
            publish_errors == 0,
            format!("servo publish errors: {publish_errors}"),
        );
        j.note(format!(
            "servo lateness p99 {} µs, skipped periods {}",
            t.timing.lateness_ns.p99 / 1000,
            t.timing.skipped_periods
        ));
    }
    Ok(Verdict {
        detected_by: "logger restart (seq gap)",
        reaction: "servo unaffected; new log starts cleanly".to_string(),
        detection_ms: None,
        lost: Some(gap),
    })
}

fn judge_logger_stop(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let (stopped_ns, cont_ns) = (ctx.mark("stop"), ctx.mark("cont"));
    let log = ctx.read_log("log.mcap")?;
    let during: Vec<u64> = monitor(&ctx.sys)
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > stopped_ns && s.t_ns < cont_ns)
        .map(|s| s.seq)
        .collect();
    let missing = missing_in_log(&log);
    let reported: u64 = log
        .gaps
        .iter()
        .filter(|g| g.topic == proto::SERVO_STATE.log_topic && g.kind == "gap")
        .map(|g| g.missing)
        .sum();
    let publish_errors = ctx
        .timing
        .as_ref()
        .and_then(|t| t.servo.as_ref())
        .map_or(0, |s| s.publish_errors);
    let j = &mut ctx.judge;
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
    j.check(missing > 0, "a 2 s stop should overflow the 1 s buffer");
    j.check(
        reported == missing,
        format!("the logger reported {reported} lost samples, {missing} are missing"),
    );
    j.check(publish_errors == 0, "servo publish errors");
    Ok(Verdict {
        detected_by: "logger (seq check)",
        reaction: "servo never blocked; exact gap in /logger/gaps".to_string(),
        detection_ms: None,
        lost: Some(missing),
    })
}

fn judge_servo_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let kill_ns = ctx.mark("kill");
    let nominal = ctx.config.supervisor.servo_lost_ms;
    let master_log = std::fs::read_to_string(ctx.dir.join("master.log")).unwrap_or_default();
    let m = monitor(&ctx.sys);
    let last_state = m
        .recorded()
        .states
        .iter()
        .map(|s| s.t_ns)
        .filter(|t| *t <= kill_ns + 2_000_000)
        .max()
        .unwrap_or(kill_ns);
    let noticed = m
        .recorded()
        .statuses
        .iter()
        .find(|s| s.t_ns > last_state && s.alive & alive::SERVO == 0)
        .map(|s| ms_between(last_state, s.t_ns));
    let commands_after = m
        .recorded()
        .force_commands
        .iter()
        .filter(|f| f.t_ns > kill_ns + 20_000_000)
        .count();
    let j = &mut ctx.judge;
    j.check(
        noticed.is_some_and(|d| d <= 5.0 * nominal),
        format!("the supervisor noticed {noticed:?} ms after the last state (nominal {nominal} ms, allowed 5x)"),
    );
    j.check(
        commands_after == 0,
        format!("the master sent {commands_after} commands to a dead servo"),
    );
    j.check(
        master_log.contains("servo lost; holding"),
        "the master did not report holding",
    );
    Ok(Verdict {
        detected_by: "supervisor, master (WaitSet deadline)",
        reaction: "alarm; master holds".to_string(),
        detection_ms: noticed,
        lost: None,
    })
}

fn judge_servo_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let (restart, standby) = (ctx.mark("restart"), ctx.mark("standby"));
    let enabled = monitor(&ctx.sys)
        .recorded()
        .states
        .iter()
        .any(|s| s.t_ns > restart && s.mode == ServoMode::Enabled as u8);
    ctx.judge
        .check(enabled, "the restarted servo could not be enabled");
    Ok(Verdict {
        detected_by: "supervisor (servo back)",
        reaction: format!(
            "Standby {:.0} ms after the restart; enables",
            ms_between(restart, standby)
        ),
        detection_ms: None,
        lost: None,
    })
}

/// The runner is the master: a steady Fd = 0 with a NaN, an Inf and a
/// 1e9 N command among them, each alone in its cycle.
fn send_bad_commands(ctx: &mut Ctx) -> Result<(), SystemError> {
    let ipc = |e: String| SystemError::ipc("stand in for the master", e);
    let cfg = proto::ipc_config(&ctx.config.ipc.domain).map_err(|e| ipc(e.to_string()))?;
    let node = proto::create_node(&cfg, proto::node::MASTER).map_err(|e| ipc(e.to_string()))?;
    let publisher = proto::publisher::<ForceCommand>(&node, &proto::FORCE_COMMAND)
        .map_err(|e| ipc(e.to_string()))?;
    let sys = ctx.sys();
    // Logged, so tests/faults.rs reads the refusals from the MCAP.
    sys.start("logger", &[])?;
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
        std::thread::sleep(ms(1));
    }
    sys.enable()?;
    ctx.set_mark("enabled");
    let sys = ctx.sys();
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
            std::thread::sleep(ms(3));
        }
        send([0.0; 3]);
        sys.monitor.poll();
        std::thread::sleep(ms(1));
    }
    ctx.set_mark("sent");
    Ok(())
}

fn judge_bad_commands(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let (enabled_ns, sent_ns) = (ctx.mark("enabled"), ctx.mark("sent"));
    let m = monitor(&ctx.sys);
    // Judged while the commands came, not after the stop that follows.
    let Some(last) = m
        .recorded()
        .states
        .iter()
        .rev()
        .find(|s| s.t_ns <= sent_ns)
        .copied()
    else {
        ctx.judge.check(false, "the servo published no state");
        return Ok(Verdict {
            detected_by: "servo (validation)",
            reaction: "—".to_string(),
            detection_ms: None,
            lost: None,
        });
    };
    let start_x = m
        .recorded()
        .states
        .iter()
        .rev()
        .find(|s| s.t_ns <= enabled_ns)
        .map_or(last.x, |s| s.x);
    let applied = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns <= sent_ns)
        .any(|s| s.fd.iter().any(|f| *f != 0.0));
    let j = &mut ctx.judge;
    j.check(
        last.commands_rejected == 3,
        format!("{} commands rejected, 3 sent", last.commands_rejected),
    );
    j.check(!applied, "a bad command was applied");
    j.check(
        last.mode == ServoMode::Enabled as u8,
        "the robot stopped over bad commands",
    );
    let moved = ((last.x[0] - start_x[0]).powi(2) + (last.x[1] - start_x[1]).powi(2)).sqrt();
    j.check(moved < 1e-3, format!("the robot moved {moved:.4} m"));
    Ok(Verdict {
        detected_by: "servo (validation)",
        reaction: format!(
            "rejected {} of 3, counted; robot unaffected",
            last.commands_rejected
        ),
        detection_ms: None,
        lost: None,
    })
}

/// A sensor fault at plant time 1.0 s (mid-motion): fault, safe stop, the
/// sample that caused it in the log.
fn judge_sensor(ctx: &mut Ctx, bit: u32, what: &str) -> Result<Verdict, SystemError> {
    let log = ctx.read_log("log.mcap")?;
    let (force_limit, stale_ms) = (
        ctx.config.servo.force_limit_n,
        ctx.config.servo.sensor_stale_ms,
    );
    let m = monitor(&ctx.sys);
    let tripped = m
        .recorded()
        .states
        .iter()
        .find(|s| s.faults & bit != 0)
        .copied();
    let stopped = m
        .recorded()
        .statuses
        .iter()
        .any(|s| s.state == SystemState::SafeStop as u8);
    let culprit = log.states.iter().find(|s| match bit {
        fault::FORCE_LIMIT => (s.fe[0] * s.fe[0] + s.fe[1] * s.fe[1]).sqrt() > force_limit,
        fault::SENSOR_INVALID => !(s.fe[0].is_finite() && s.fe[1].is_finite()),
        _ => false,
    });
    let in_log = match bit {
        // The frozen readings are all there: identical fe for the stale window.
        fault::SENSOR_STALE => {
            log.states.windows(2).filter(|w| w[0].fe == w[1].fe).count() as f64 >= stale_ms
        }
        _ => culprit.is_some(),
    };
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
    let cause = if bit == fault::SENSOR_STALE {
        frozen_since
    } else {
        culprit.map(|c| c.t_ns)
    };
    let detection = cause.zip(tripped).map(|(c, t)| ms_between(c, t.t_ns));
    let lost = missing_in_log(&log);
    let j = &mut ctx.judge;
    j.check(tripped.is_some(), format!("no {what} fault"));
    j.check(stopped, "the supervisor did not reach SafeStop");
    j.check(in_log, "the sample that caused the fault is not in the log");
    j.check(lost == 0, format!("{lost} samples missing from the log"));
    Ok(Verdict {
        detected_by: match bit {
            fault::FORCE_LIMIT => "servo (force limit)",
            fault::SENSOR_INVALID => "servo (invalid sensor)",
            _ => "servo (stale sensor)",
        },
        reaction: "fault, safe stop; sample logged".to_string(),
        detection_ms: detection,
        lost: Some(lost),
    })
}

fn judge_nonpassive(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let enabled_ns = ctx.mark("enabled");
    let wall = mbfc_scenario::WallGeometry::from_config(&ctx.config);
    let m = monitor(&ctx.sys);
    let trip = m
        .recorded()
        .statuses
        .iter()
        .find(|s| s.state == SystemState::Fault as u8)
        .copied();
    let reason = trip.map(|s| s.reason().to_string()).unwrap_or_default();
    let trip_ns = trip.map_or(u64::MAX, |s| s.t_ns);
    // Before the limit cycle grows: the first contact (impact) and at most a
    // bounce or two, with little energy generated.
    let mut breaks = 0;
    let mut was_in = false;
    let mut impact_ns = None;
    for s in m
        .recorded()
        .states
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
    let d_at_trip = energy_min(m.recorded().states.iter().filter(|s| s.t_ns <= trip_ns));
    let observer = trip.map_or(f64::NAN, |s| s.passivity_energy_j);
    let j = &mut ctx.judge;
    j.check(
        reason.contains("passivity"),
        format!("the trip was not the observer's: {reason:?}"),
    );
    j.check(
        breaks <= 3,
        format!("{breaks} contact breaks before the trip: the limit cycle had grown"),
    );
    j.check(
        d_at_trip > -1.0,
        format!("D reached {d_at_trip:.2} J before the trip"),
    );
    j.note(format!(
        "observer energy at trip {observer:.3} J; {breaks} contact breaks before it; D min {d_at_trip:.3} J"
    ));
    Ok(Verdict {
        detected_by: "supervisor (passivity observer)",
        reaction: "fault, safe stop".to_string(),
        detection_ms: impact_ns.map(|i| ms_between(i, trip_ns)),
        lost: None,
    })
}

/// A late process built with the next message version subscribes to the
/// servo's state.
fn subscribe_with_next_version(ctx: &mut Ctx) -> Result<(), SystemError> {
    let set = format!("ipc.domain={}", ctx.config.ipc.domain);
    let out = std::process::Command::new(&ctx.exe)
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
    ctx.outputs
        .push(("topic echo --next-version".to_string(), out));
    ctx.set_mark("refused");
    Ok(())
}

/// After the refusal the system runs on: states keep coming, still enabled,
/// nobody died.
fn still_running(ctx: &mut Ctx) -> Result<(), SystemError> {
    let refused = ctx.mark("refused");
    let sys = ctx.sys();
    let states_after = sys
        .monitor
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > refused)
        .count();
    let enabled = sys.monitor.system_state() == Some(SystemState::Enabled);
    let dead = sys.dead();
    let j = &mut ctx.judge;
    j.check(states_after > 200, "the servo stopped publishing");
    j.check(enabled, "the system left Enabled");
    j.check(
        dead.is_empty(),
        format!("a process of the system died: {dead:?}"),
    );
    Ok(())
}

fn judge_wrong_version(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let (_, out) = ctx.outputs.first().expect("the subscription ran");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let failed = !out.status.success();
    let j = &mut ctx.judge;
    j.check(
        failed,
        "the late process with another message version kept running",
    );
    j.check(
        err.contains("mbfc::ServoState.v4") && err.contains("mbfc::ServoState.v5"),
        format!("the error does not name both types: {err}"),
    );
    j.note(err.lines().last().unwrap_or_default().to_string());
    Ok(Verdict {
        detected_by: "the late process (type check)",
        reaction: "exits naming both types; others run on".to_string(),
        detection_ms: None,
        lost: None,
    })
}

/// `mbfc run` with an unknown field and with an out-of-range value.
const BAD_CONFIGS: [(&str, &str); 2] = [
    ("control.kvv=3", "control.kvv"),
    ("servo.force_limit_n=-5", "servo.force_limit_n"),
];

fn run_bad_configs(ctx: &mut Ctx) -> Result<(), SystemError> {
    let set = format!("ipc.domain={}", ctx.config.ipc.domain);
    for (arg, field) in BAD_CONFIGS {
        let out_dir = ctx.dir.join(field);
        let out = std::process::Command::new(&ctx.exe)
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
        ctx.outputs.push((arg.to_string(), out));
    }
    Ok(())
}

fn judge_bad_config(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    for ((arg, field), (_, out)) in BAD_CONFIGS.iter().zip(&ctx.outputs) {
        let err = String::from_utf8_lossy(&out.stderr);
        let j = &mut ctx.judge;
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
            !ctx.dir.join(field).exists(),
            format!("--set {arg}: a run folder was created"),
        );
    }
    let cfg = proto::ipc_config(&ctx.config.ipc.domain)
        .map_err(|e| SystemError::ipc("configure the domain", e))?;
    ctx.judge.check(
        !proto::live_node_exists(&cfg, proto::node::SERVO),
        "a servo started anyway",
    );
    Ok(Verdict {
        detected_by: "config loader",
        reaction: "refused naming the field; nothing started".to_string(),
        detection_ms: None,
        lost: None,
    })
}
