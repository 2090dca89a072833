//! The multi-process system: supervisor limits and liveness, the teleop
//! master process, and `mbfc run`.

use crate::check::*;
use crate::{ConfigError, ControllerKind};
use serde::{Deserialize, Serialize};

/// The supervisor: state machine, liveness, passivity observer, limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    pub workspace_min: [f64; 3],
    /// The box's upper corner, m (base frame).
    pub workspace_max: [f64; 3],
    /// How often to clean up what dead processes left in shared memory, s.
    pub cleanup_interval_s: f64,
}

/// `mbfc run`: the whole system as separate processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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

pub(crate) fn validate(s: &SupervisorConfig, r: &RunConfig) -> Result<(), ConfigError> {
    // It is the servo's heartbeat: at least 20 Hz, at most the servo's own rate.
    range(
        "supervisor.status_rate_hz",
        s.status_rate_hz,
        20.0,
        1000.0,
        "Hz",
    )?;
    for (field, v) in [
        ("supervisor.servo_lost_ms", s.servo_lost_ms),
        ("supervisor.servo_lost_fault_ms", s.servo_lost_fault_ms),
        ("supervisor.master_lost_ms", s.master_lost_ms),
    ] {
        range(field, v, 1.0, MAX_TIMEOUT_MS, "ms")?;
    }
    range(
        "supervisor.master_lost_disable_ms",
        s.master_lost_disable_ms,
        0.0,
        MAX_TIMEOUT_MS,
        "ms",
    )?;
    range_why(
        "supervisor.passivity_floor_j",
        s.passivity_floor_j,
        -1e4,
        -1e-6,
        "J",
        "a negative energy",
    )?;
    int(
        "supervisor.passivity_guards",
        s.passivity_guards.len(),
        0,
        ControllerKind::ALL.len() as i64,
        "controllers",
    )?;
    range(
        "supervisor.force_limit_n",
        s.force_limit_n,
        0.01,
        MAX_FORCE_N,
        "N",
    )?;
    range(
        "supervisor.joint_speed_limit_rad_s",
        s.joint_speed_limit_rad_s,
        0.01,
        100.0,
        "rad/s",
    )?;
    each(
        "supervisor.workspace_min",
        &s.workspace_min,
        -MAX_POSITION_M,
        MAX_POSITION_M,
        "m",
    )?;
    each(
        "supervisor.workspace_max",
        &s.workspace_max,
        -MAX_POSITION_M,
        MAX_POSITION_M,
        "m",
    )?;
    if !(0..3).all(|i| s.workspace_min[i] < s.workspace_max[i]) {
        return Err(ConfigError::invalid(
            "supervisor.workspace_min",
            format!("{:?} .. {:?}", s.workspace_min, s.workspace_max),
            "must be below workspace_max on every axis",
        ));
    }
    range(
        "supervisor.cleanup_interval_s",
        s.cleanup_interval_s,
        0.01,
        3600.0,
        "s",
    )?;
    path_text("run.out_dir", &r.out_dir)?;
    range(
        "run.max_rejected_commands_per_s",
        r.max_rejected_commands_per_s,
        0.0,
        1000.0,
        "commands/s",
    )?;
    range(
        "run.startup_timeout_s",
        r.startup_timeout_s,
        0.1,
        600.0,
        "s",
    )?;
    Ok(())
}
