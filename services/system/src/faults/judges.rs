//! The judges: each case's reading of what the processes published (the
//! monitor's recording, the run's MCAP log, the servo's timing JSON) as
//! checks and a verdict.

use super::runner::{Ctx, Judge, Verdict, monitor};
use super::steps::BAD_CONFIGS;
use crate::{Monitor, SystemError};
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{ServoMode, ServoState, SystemState, alive, fault, flag};

/// From `from_ns` to `to_ns` (0 if it is earlier), ms.
pub(super) fn ms_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-6
}

/// Servo seqs missing from a log between its first and last state.
pub(super) fn missing_in_log(log: &mbfc_report::log::RunLog) -> u64 {
    let seqs: Vec<u64> = log.states.iter().map(|s| s.seq).collect();
    let (Some(first), Some(last)) = (seqs.first(), seqs.last()) else {
        return 0;
    };
    (last - first + 1).saturating_sub(seqs.len() as u64)
}

/// Energy audit of the states (the simulator's D(t)).
pub(super) fn energy_min<'a>(states: impl IntoIterator<Item = &'a ServoState>) -> f64 {
    states
        .into_iter()
        .filter(|s| s.energy_j.is_finite())
        .map(|s| s.energy_j)
        .fold(f64::INFINITY, f64::min)
}

pub(super) fn judge_master_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
    let kill_ns = ctx.mark("kill");
    let log = ctx.read_log("log.mcap")?;
    let m = monitor(&ctx.sys);
    let j = &mut ctx.judge;
    let stop = command_stopped(m, &ctx.config, j, kill_ns, |s| {
        s.fd[0] == 0.0 && s.fd[1] == 0.0
    });
    if let Some(i) = stop.ramp_end {
        let rest_ok = stop.after[i..]
            .iter()
            .all(|s| s.fd[0] == 0.0 && s.fd[1] == 0.0);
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
            stop.ramp_ms.unwrap_or(f64::NAN),
            emin
        ),
        detection_ms: stop.detection_ms,
        lost: Some(lost),
    })
}

/// What the servo made of the master's commands stopping at `fault_ns`.
pub(super) struct CommandStop<'a> {
    /// The servo's states after the fault.
    pub(super) after: Vec<&'a ServoState>,
    /// From the last command to the servo's first stale mark, ms.
    pub(super) detection_ms: Option<f64>,
    /// Where in `after` the ramp to Fd = 0 ended.
    pub(super) ramp_end: Option<usize>,
    /// From the last command to the ramp's end, ms.
    pub(super) ramp_ms: Option<f64>,
}

/// The command stopped at `fault_ns`: when did the servo notice (its stale
/// mark), and when was the ramp over (the first state after the fault that
/// `ramp_ended` accepts)? Both counted from the last command before the
/// fault and checked: a stale mark, the ramp within 5x its nominal time.
pub(super) fn command_stopped<'a>(
    m: &'a Monitor,
    config: &Config,
    j: &mut Judge,
    fault_ns: u64,
    ramp_ended: impl Fn(&ServoState) -> bool,
) -> CommandStop<'a> {
    let last_cmd = m
        .recorded()
        .force_commands
        .iter()
        .map(|f| f.t_ns)
        .filter(|t| *t <= fault_ns)
        .max()
        .unwrap_or(fault_ns);
    let after: Vec<&ServoState> = m
        .recorded()
        .states
        .iter()
        .filter(|s| s.t_ns > fault_ns)
        .collect();
    let stale = after.iter().find(|s| s.flags & flag::COMMAND_STALE != 0);
    let detection_ms = stale.map(|s| ms_between(last_cmd, s.t_ns));
    j.check(
        detection_ms.is_some(),
        "the servo never marked the command stale",
    );
    let ramp_end = after.iter().position(|s| ramp_ended(s));
    let ramp_ms = ramp_end.map(|i| ms_between(last_cmd, after[i].t_ns));
    let nominal = config.servo.command_stale_ms + config.servo.command_ramp_ms;
    j.check(
        ramp_ms.is_some_and(|v| v <= 5.0 * nominal),
        format!("Fd reached zero {ramp_ms:?} ms after the last command (nominal {nominal} ms, allowed 5x)"),
    );
    CommandStop {
        after,
        detection_ms,
        ramp_end,
        ramp_ms,
    }
}

pub(super) fn judge_master_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_supervisor_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_logger_kill_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_logger_stop(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_servo_kill(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_servo_restart(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_bad_commands(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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
pub(super) fn judge_sensor(ctx: &mut Ctx, bit: u32, what: &str) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_nonpassive(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_wrong_version(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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

pub(super) fn judge_bad_config(ctx: &mut Ctx) -> Result<Verdict, SystemError> {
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
