//! The multi-process system: supervisor limits and liveness, the teleop
//! master process, and `mbfc run`.

use crate::{ConfigError, ControllerKind};
use serde::{Deserialize, Serialize};

/// The supervisor: state machine, liveness, passivity observer, limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// SupervisorStatus rate (it is the servo's heartbeat), Hz.
    pub status_rate_hz: f64,
    /// No ServoState for this long: servo lost (an alarm; the master holds)…
    pub servo_lost_ms: f64,
    /// …and lost for this long: a fault (a restarted servo then returns the system to Standby).
    pub servo_lost_fault_ms: f64,
    /// No ForceCommand for this long while enabled: master lost.
    pub master_lost_ms: f64,
    /// After the master is lost, disable the servo this much later (after
    /// its own Fd ramp), so a returning master needs an explicit enable.
    pub master_lost_disable_ms: f64,
    /// The two-port passivity observer's energy floor, J (negative): below
    /// it the loop has generated energy → fault, safe stop.
    pub passivity_floor_j: f64,
    /// Controllers whose passivity the observer enforces. The proportional
    /// controllers are the paper's non-passive baselines: for them the
    /// energy is reported, not enforced.
    pub passivity_guards: Vec<ControllerKind>,
    /// Measured |Fe| above this: fault, N.
    pub force_limit_n: f64,
    /// Any joint faster than this: fault, rad/s.
    pub joint_speed_limit_rad_s: f64,
    /// The end effector must stay inside this box, m.
    pub workspace_min: [f64; 2],
    pub workspace_max: [f64; 2],
    /// How often to clean up what dead processes left in shared memory, s.
    pub cleanup_interval_s: f64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            status_rate_hz: 200.0,
            servo_lost_ms: 5.0,
            servo_lost_fault_ms: 100.0,
            master_lost_ms: 50.0,
            master_lost_disable_ms: 100.0,
            passivity_floor_j: -0.05,
            passivity_guards: vec![ControllerKind::Matched, ControllerKind::PointMass],
            force_limit_n: 120.0,
            joint_speed_limit_rad_s: 4.0,
            workspace_min: [-0.20, 0.10],
            workspace_max: [0.50, 0.65],
            cleanup_interval_s: 1.0,
        }
    }
}

/// `mbfc run`: the whole system as separate processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Where run folders go (`runs/<timestamp>/`).
    pub out_dir: String,
    /// Each process must be up within this, s.
    pub startup_timeout_s: f64,
    /// Start the logger (log.mcap in the run folder).
    pub logger: bool,
    /// More ForceCommands rejected by the servo than this in any second
    /// (NaN, infinite or over servo.max_command_force_n) is a fault of the run.
    pub max_rejected_commands_per_s: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            out_dir: "runs".to_string(),
            startup_timeout_s: 5.0,
            logger: true,
            max_rejected_commands_per_s: 5.0,
        }
    }
}

fn check(
    field: &str,
    ok: bool,
    value: impl std::fmt::Display,
    reason: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        })
    }
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    check(
        field,
        v.is_finite() && v > 0.0,
        v,
        "must be a finite number greater than zero",
    )
}

pub(crate) fn validate(s: &SupervisorConfig, r: &RunConfig) -> Result<(), ConfigError> {
    for (field, v) in [
        ("supervisor.status_rate_hz", s.status_rate_hz),
        ("supervisor.servo_lost_ms", s.servo_lost_ms),
        ("supervisor.servo_lost_fault_ms", s.servo_lost_fault_ms),
        ("supervisor.master_lost_ms", s.master_lost_ms),
        ("supervisor.force_limit_n", s.force_limit_n),
        (
            "supervisor.joint_speed_limit_rad_s",
            s.joint_speed_limit_rad_s,
        ),
        ("supervisor.cleanup_interval_s", s.cleanup_interval_s),
        ("run.startup_timeout_s", r.startup_timeout_s),
    ] {
        positive(field, v)?;
    }
    check(
        "supervisor.status_rate_hz",
        s.status_rate_hz >= 20.0,
        s.status_rate_hz,
        "must be at least 20 Hz (it is the servo's heartbeat)",
    )?;
    check(
        "supervisor.master_lost_disable_ms",
        s.master_lost_disable_ms.is_finite() && s.master_lost_disable_ms >= 0.0,
        s.master_lost_disable_ms,
        "must be a finite number, zero or more",
    )?;
    check(
        "supervisor.passivity_floor_j",
        s.passivity_floor_j.is_finite() && s.passivity_floor_j < 0.0,
        s.passivity_floor_j,
        "must be a finite negative energy",
    )?;
    let box_ok = s
        .workspace_min
        .iter()
        .chain(&s.workspace_max)
        .all(|v| v.is_finite())
        && s.workspace_min[0] < s.workspace_max[0]
        && s.workspace_min[1] < s.workspace_max[1];
    check(
        "supervisor.workspace_min",
        box_ok,
        format!("{:?} .. {:?}", s.workspace_min, s.workspace_max),
        "must be finite with workspace_min < workspace_max on both axes",
    )?;
    check(
        "run.max_rejected_commands_per_s",
        r.max_rejected_commands_per_s.is_finite() && r.max_rejected_commands_per_s >= 0.0,
        r.max_rejected_commands_per_s,
        "must be a finite number of commands per second, zero or more",
    )?;
    check(
        "run.out_dir",
        !r.out_dir.is_empty(),
        format!("{:?}", r.out_dir),
        "must not be empty",
    )?;
    Ok(())
}
