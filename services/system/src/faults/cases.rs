//! The matrix: for each case its configuration change, what it starts, the
//! steps it plays and its judge, in the order of the fault table.

use super::judges::{
    judge_bad_commands, judge_bad_config, judge_logger_kill_restart, judge_logger_stop,
    judge_master_kill, judge_master_restart, judge_nonpassive, judge_sensor, judge_servo_kill,
    judge_servo_restart, judge_supervisor_kill, judge_wrong_version,
};
use super::remote::{judge_lost_and_back, judge_other_version, judge_stall};
use super::runner::{Ctx, Verdict};
use super::steps::{
    run_bad_configs, send_bad_commands, still_running, subscribe_with_next_version,
};
use crate::SystemError;
use mbfc_config::Config;
use mbfc_protocol::{SystemState, fault};
use std::time::Duration;

/// What a case starts before its steps.
#[derive(Clone, Copy)]
pub(super) enum Setup {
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

const LOGGED: Setup = Setup::Enabled { logger: true };
const UNLOGGED: Setup = Setup::Enabled { logger: false };
const TWO_SITES: Setup = Setup::TwoSites {
    next_version_master: false,
};

/// One thing a case does to the running system, in order. `mark` names the
/// moment (CLOCK_MONOTONIC ns) for the judge.
#[derive(Clone, Copy)]
pub(super) enum Step {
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

/// Watch for `v` ms.
const fn watch(v: u64) -> Step {
    Step::Watch(ms(v))
}

const fn signal(proc: &'static str, sig: i32, mark: &'static str) -> Step {
    Step::Signal { proc, sig, mark }
}

const fn kill(proc: &'static str, mark: &'static str) -> Step {
    signal(proc, libc::SIGKILL, mark)
}

const fn start(proc: &'static str, mark: &'static str) -> Step {
    Step::Start { proc, mark }
}

const fn wait_for(state: SystemState, mark: &'static str) -> Step {
    Step::WaitFor { state, mark }
}

/// The explicit enable, marked `enable`.
const ENABLE: Step = Step::Enable { mark: "enable" };

/// How a case's judge reads what happened.
pub(super) type JudgeFn = Box<dyn Fn(&mut Ctx) -> Result<Verdict, SystemError>>;

/// A case of the matrix.
pub(super) struct CaseSpec {
    pub(super) name: &'static str,
    /// The configuration change the case runs with.
    pub(super) config: fn(&mut Config),
    pub(super) allow_nonpassive: bool,
    pub(super) setup: Setup,
    pub(super) steps: Vec<Step>,
    pub(super) judge: JudgeFn,
}

impl CaseSpec {
    /// A case with the configuration unchanged and a passive model.
    fn new(
        name: &'static str,
        setup: Setup,
        steps: impl Into<Vec<Step>>,
        judge: impl Fn(&mut Ctx) -> Result<Verdict, SystemError> + 'static,
    ) -> CaseSpec {
        CaseSpec {
            name,
            config: |_| {},
            allow_nonpassive: false,
            setup,
            steps: steps.into(),
            judge: Box::new(judge),
        }
    }

    fn with_config(self, config: fn(&mut Config)) -> CaseSpec {
        CaseSpec { config, ..self }
    }

    /// The case's reference model may be non-passive: it is what the case tests.
    fn nonpassive(self) -> CaseSpec {
        CaseSpec {
            allow_nonpassive: true,
            ..self
        }
    }
}

pub(super) const fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

/// The matrix, in the order of the fault table.
pub(super) fn cases() -> Vec<CaseSpec> {
    let mut cases = one_site_cases();
    cases.extend(two_site_cases());
    cases
}

/// Killed mid-motion, before the impact.
const MASTER_KILL: [Step; 3] = [watch(700), kill("master", "kill"), watch(800)];

const MASTER_RESTART: [Step; 7] = [
    watch(500),
    kill("master", "kill"),
    // The supervisor disables after the master has been lost for a while.
    wait_for(SystemState::Standby, "disabled"),
    start("master", "restart"),
    watch(800),
    ENABLE,
    watch(300),
];

const SUPERVISOR_KILL: [Step; 3] = [
    watch(500),
    kill("supervisor", "kill"),
    Step::WatchSafeStopPlus(ms(300)),
];

const LOGGER_KILL_RESTART: [Step; 5] = [
    watch(1500),
    kill("logger", "kill"),
    watch(500),
    start("logger", "restart"),
    watch(1500),
];

const LOGGER_STOP: [Step; 5] = [
    watch(800),
    signal("logger", libc::SIGSTOP, "stop"),
    watch(2000),
    signal("logger", libc::SIGCONT, "cont"),
    watch(1200),
];

const SERVO_KILL: [Step; 3] = [watch(700), kill("servo", "kill"), watch(500)];

const SERVO_RESTART: [Step; 8] = [
    watch(500),
    kill("servo", "kill"),
    wait_for(SystemState::Fault, "fault"),
    // No cleanup by hand: the new servo and the supervisor deal with what
    // the old one left.
    Step::Mark("restart"),
    start("servo", "started"),
    wait_for(SystemState::Standby, "standby"),
    ENABLE,
    watch(300),
];

const NONPASSIVE: [Step; 3] = [
    Step::Mark("enabled"),
    wait_for(SystemState::SafeStop, "safe-stop"),
    watch(200),
];

const WRONG_VERSION: [Step; 4] = [
    watch(300),
    Step::Custom(subscribe_with_next_version),
    watch(300),
    Step::Custom(still_running),
];

/// The cases of a system on one PC, in the order of the fault table.
fn one_site_cases() -> Vec<CaseSpec> {
    vec![
        CaseSpec::new("master-kill", LOGGED, MASTER_KILL, judge_master_kill),
        CaseSpec::new(
            "master-restart",
            LOGGED,
            MASTER_RESTART,
            judge_master_restart,
        ),
        CaseSpec::new(
            "supervisor-kill",
            UNLOGGED,
            SUPERVISOR_KILL,
            judge_supervisor_kill,
        ),
        CaseSpec::new(
            "logger-kill-restart",
            LOGGED,
            LOGGER_KILL_RESTART,
            judge_logger_kill_restart,
        ),
        CaseSpec::new("logger-stop", LOGGED, LOGGER_STOP, judge_logger_stop),
        CaseSpec::new("servo-kill", UNLOGGED, SERVO_KILL, judge_servo_kill),
        CaseSpec::new("servo-restart", LOGGED, SERVO_RESTART, judge_servo_restart),
        CaseSpec::new(
            "bad-commands",
            Setup::NoMaster,
            [Step::Custom(send_bad_commands)],
            judge_bad_commands,
        ),
        sensor_fault("sensor-spike", fault::FORCE_LIMIT, "force limit")
            .with_config(|c| c.faults.force_spike_at_s = Some(1.0)),
        sensor_fault("sensor-nan", fault::SENSOR_INVALID, "invalid sensor")
            .with_config(|c| c.faults.force_nan_at_s = Some(1.0)),
        sensor_fault("sensor-dropout", fault::SENSOR_STALE, "stale sensor")
            .with_config(|c| c.faults.force_dropout_at_s = Some(1.0)),
        CaseSpec::new("nonpassive-model", LOGGED, NONPASSIVE, judge_nonpassive)
            .with_config(|c| c.control.matched_eps = -0.5) // Mr = 0.5 M
            .nonpassive(),
        CaseSpec::new("wrong-version", LOGGED, WRONG_VERSION, judge_wrong_version),
        CaseSpec::new(
            "bad-config",
            Setup::Nothing,
            [Step::Custom(run_bad_configs)],
            judge_bad_config,
        ),
    ]
}

/// The cases of a remote teleoperation (both sites on this PC), in the
/// order of the fault table.
fn two_site_cases() -> Vec<CaseSpec> {
    vec![
        bridge_kill(
            "bridge-kill-slave-site",
            "bridge",
            "slave site's bridge killed",
        ),
        bridge_kill(
            "bridge-kill-master-site",
            "master-site/bridge",
            "master site's bridge killed",
        ),
        CaseSpec::new(
            "network-partition",
            TWO_SITES,
            link_back_after(&[
                signal("bridge", libc::SIGUSR1, "fault"),
                signal("master-site/bridge", libc::SIGUSR1, "fault-master"),
            ]),
            |ctx| judge_lost_and_back(ctx, "2 s partition, both ways", true),
        )
        .with_config(|c| c.bridge.partition_s = 2.0),
        CaseSpec::new(
            "network-stall-flush",
            TWO_SITES,
            // The slave site's inbound holds 2 s of the master's commands,
            // then delivers them at once.
            link_back_after(&[signal("bridge", libc::SIGUSR2, "fault")]),
            judge_stall,
        )
        .with_config(|c| c.bridge.stall_s = 2.0),
        CaseSpec::new(
            "bridge-other-version",
            Setup::TwoSites {
                next_version_master: true,
            },
            vec![watch(1500)],
            judge_other_version,
        ),
    ]
}

/// A sensor fault at plant time 1.0 s (the case's configuration) until the
/// servo faults, judged by its fault `bit`.
fn sensor_fault(name: &'static str, bit: u32, what: &'static str) -> CaseSpec {
    CaseSpec::new(
        name,
        LOGGED,
        vec![Step::UntilServoFault, watch(200)],
        move |ctx| judge_sensor(ctx, bit, what),
    )
}

/// One site's bridge (`bridge`, or `master-site/bridge`) killed mid-motion
/// and started again once the slave site has disabled.
fn bridge_kill(name: &'static str, bridge: &'static str, what: &'static str) -> CaseSpec {
    let mut steps = vec![
        watch(700),
        kill(bridge, "fault"),
        wait_for(SystemState::Standby, "disabled"),
        watch(300),
        start(bridge, "back"),
        watch(1000),
    ];
    steps.extend(enable_to_end());
    CaseSpec::new(name, TWO_SITES, steps, move |ctx| {
        judge_lost_and_back(ctx, what, true)
    })
}

/// A 2 s link fault of the bridges (`fault`, signals that start it)
/// mid-motion; the link is back by itself.
fn link_back_after(fault: &[Step]) -> Vec<Step> {
    let mut steps = vec![watch(700)];
    steps.extend_from_slice(fault);
    steps.extend([
        wait_for(SystemState::Standby, "disabled"),
        watch(2300),
        Step::Mark("back"),
        watch(700),
    ]);
    steps.extend(enable_to_end());
    steps
}

/// The explicit enable once the link is back, and the end of the case.
fn enable_to_end() -> [Step; 3] {
    [ENABLE, watch(500), Step::Mark("end")]
}
