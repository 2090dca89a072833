//! One case from start to verdict: the system its setup names started, its
//! steps played, the system stopped, and the judge's reading of what the
//! processes published.

use super::cases::{CaseSpec, Setup};
use super::{CaseResult, remote, steps};
use crate::SystemError;
use crate::system::{StartOptions, System};
use mbfc_config::Config;
use mbfc_servo::TimingJson;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Output;

/// What the judge says besides pass/fail (collected in the context's Judge).
pub(super) struct Verdict {
    pub(super) detected_by: &'static str,
    pub(super) reaction: String,
    pub(super) detection_ms: Option<f64>,
    pub(super) lost: Option<u64>,
}

/// Everything a case's steps and judge see.
pub(super) struct Ctx {
    pub(super) config: Config,
    pub(super) dir: PathBuf,
    pub(super) exe: PathBuf,
    pub(super) sys: Option<System>,
    /// The master site of a two-site case.
    pub(super) master_site: Option<System>,
    pub(super) marks: HashMap<&'static str, u64>,
    /// Output of commands a custom step ran.
    pub(super) outputs: Vec<(String, Output)>,
    /// The servo's timing JSON, once the system has stopped.
    pub(super) timing: Option<TimingJson>,
    pub(super) judge: Judge,
}

impl Ctx {
    pub(super) fn sys(&mut self) -> &mut System {
        self.sys.as_mut().expect("the case started a system")
    }

    /// The system a process name of a step belongs to: `master-site/NAME`
    /// is the master site's process of a two-site case.
    pub(super) fn site_of(&mut self, proc: &'static str) -> (&mut System, &'static str) {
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

    pub(super) fn mark(&self, name: &str) -> u64 {
        self.marks.get(name).copied().unwrap_or(u64::MAX)
    }

    pub(super) fn set_mark(&mut self, name: &'static str) {
        self.marks.insert(name, mbfc_rt::now_ns());
    }

    pub(super) fn read_log(&self, file: &str) -> Result<mbfc_report::log::RunLog, SystemError> {
        let path = self.dir.join(file);
        mbfc_report::read_log(&path).map_err(|source| SystemError::Log { path, source })
    }
}

pub(super) struct Judge {
    pub(super) notes: Vec<String>,
    pub(super) pass: bool,
}

impl Judge {
    /// Record a check; a failing one fails the case.
    pub(super) fn check(&mut self, ok: bool, what: impl Into<String>) {
        if !ok {
            self.pass = false;
            self.notes.push(format!("FAILED: {}", what.into()));
        }
    }

    pub(super) fn note(&mut self, what: impl Into<String>) {
        self.notes.push(what.into());
    }
}

/// Start the case's system, play its steps, stop it, judge.
pub(super) fn run_case(
    spec: &CaseSpec,
    mut config: Config,
    dir: &Path,
    exe: &Path,
) -> Result<CaseResult, SystemError> {
    (spec.config)(&mut config);
    let (sys, master_site) = start(spec, &config, dir, exe)?;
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
    for step in &spec.steps {
        steps::play(&mut ctx, step)?;
    }
    stop(&mut ctx);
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

/// What the case's setup starts: the (slave site's) system, and the master
/// site of a two-site case.
fn start(
    spec: &CaseSpec,
    config: &Config,
    dir: &Path,
    exe: &Path,
) -> Result<(Option<System>, Option<System>), SystemError> {
    let opts = StartOptions {
        allow_nonpassive: spec.allow_nonpassive,
        logger: matches!(spec.setup, Setup::Enabled { logger: true }),
        drive_sim: false,
        ..StartOptions::for_config(config, exe)
    };
    // The judges look at every message of the case: a recording with room
    // for the longest case, whose overflow fails the case rather than
    // letting a judge miss what came later.
    let prepare = || -> Result<System, SystemError> {
        let mut sys = System::prepare(config, dir, &opts)?;
        sys.monitor.record(CASE_RECORDING);
        Ok(sys)
    };
    Ok(match spec.setup {
        Setup::Enabled { .. } => {
            let mut sys = prepare()?;
            sys.start_all(&opts)?;
            sys.enable()?;
            (Some(sys), None)
        }
        Setup::NoMaster => (Some(prepare()?), None),
        Setup::Nothing => (None, None),
        Setup::TwoSites {
            next_version_master,
        } => {
            let (slave, master) = remote::start_two_sites(config, dir, exe, next_version_master)?;
            (Some(slave), Some(master))
        }
    })
}

/// Stop the master site (the slave site disabled first), then the system;
/// a process that does not stop cleanly, or a recording that overflowed,
/// fails the case. The servo's timing JSON is read once it has stopped.
fn stop(ctx: &mut Ctx) {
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
}

/// The monitor of the case's system (a free function, so the judge can
/// borrow it beside `ctx.judge`).
pub(super) fn monitor(sys: &Option<System>) -> &crate::Monitor {
    &sys.as_ref().expect("the case started a system").monitor
}

/// Messages of each kind a case's monitor keeps: 30 s of ServoState at
/// 1 kHz, twice the longest case.
pub(super) const CASE_RECORDING: usize = 30_000;
