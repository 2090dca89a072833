//! Range checks and the passivity check, run once at load.

use crate::check::*;
use crate::{Config, ConfigError};
use mbfc_control::passivity::min_eig_mr_minus_m;
use mbfc_control::{
    ArmDynamics, MatchedModel, PlanarArm2, PointMassModel, ReferenceModel, Vector2,
};

/// The longest force-sensor latency the plant models.
pub const MAX_LATENCY_SAMPLES: usize = 15;

pub(crate) fn validate(c: &Config, allow_nonpassive: bool) -> Result<(), ConfigError> {
    crate::robot::validate(c)?;
    plant(c)?;
    control(c)?;
    experiments(c)?;
    servo(c)?;
    rt(&c.rt)?;
    crate::system::validate(&c.supervisor, &c.run)?;
    crate::faults::validate(&c.faults)?;
    crate::logger::validate(&c.logger)?;
    crate::logger::validate_live(&c.live)?;
    crate::can::validate(c)?;
    crate::network::validate(c)?;
    ipc(&c.ipc)?;
    crate::bridge::validate(c)?;
    if !c.arm.is_present() {
        // An arm on its chain's dynamics: its own start, reach and passivity checks.
        return crate::robot::chain_checks(c, allow_nonpassive);
    }
    start_poses(c)?;
    if !allow_nonpassive {
        let arm = c.arm.arm();
        check_passive(
            "control.matched_eps",
            &arm,
            &MatchedModel {
                eps: c.control.matched_eps,
            },
            c,
        )?;
        check_passive(
            "control.point_mass_kg",
            &arm,
            &PointMassModel {
                mass: c.control.point_mass_kg,
            },
            c,
        )?;
    }
    Ok(())
}

/// Friction, actuators, the wall, the sensor, the simulator.
fn plant(c: &Config) -> Result<(), ConfigError> {
    range(
        "friction.viscous",
        c.friction.viscous,
        0.0,
        100.0,
        "N m s/rad",
    )?;
    range("friction.coulomb", c.friction.coulomb, 0.0, 100.0, "N m")?;
    // A load coefficient of 1 is a gear that locks under any torque.
    range(
        "friction.load_coefficient",
        c.friction.load_coefficient,
        0.0,
        0.99,
        "",
    )?;
    range(
        "actuator.torque_limit",
        c.actuator.torque_limit,
        0.001,
        1000.0,
        "N m",
    )?;
    let w = &c.wall;
    each("wall.point", &w.point, -MAX_POSITION_M, MAX_POSITION_M, "m")?;
    unit_vector("wall.normal", w.normal)?;
    // 1e7 N/m is a steel contact; stiffer needs a finer step than the
    // simulator's substeps give.
    range("wall.stiffness", w.stiffness, 0.0, 1e7, "N/m")?;
    range("wall.damping", w.damping, 0.0, 1e5, "N s/m")?;
    range("sensor.noise_std", c.sensor.noise_std, 0.0, 100.0, "N")?;
    int(
        "sensor.latency_samples",
        c.sensor.latency_samples,
        0,
        MAX_LATENCY_SAMPLES as i64,
        "samples",
    )?;
    int("sim.substeps", c.sim.substeps, 1, 1000, "")?;
    // Beyond a few times the arm's own mass it is another robot, not a payload error.
    range("sim.payload_kg", c.sim.payload_kg, 0.0, 100.0, "kg")?;
    Ok(())
}

fn control(c: &Config) -> Result<(), ConfigError> {
    let k = &c.control;
    // 10 kHz to 10 Hz: the servo's loop and the drives' SYNC.
    range("control.period_s", k.period_s, 1e-4, 0.1, "s")?;
    range("control.kv", k.kv, 0.0, 1e4, "N m s/rad")?;
    // Mr = (1 + ε) M must stay a mass; negative ε is caught by the passivity check.
    range("control.matched_eps", k.matched_eps, -0.99, 100.0, "")?;
    range(
        "control.point_mass_kg",
        k.point_mass_kg,
        0.001,
        1000.0,
        "kg",
    )?;
    range("control.p1_kp", k.p1_kp, 0.0, 100.0, "")?;
    range("control.p2_kp", k.p2_kp, 0.0, 100.0, "")?;
    range(
        "control.null_space_stiffness",
        k.null_space_stiffness,
        0.0,
        1e4,
        "N m/rad",
    )?;
    range(
        "control.null_space_damping",
        k.null_space_damping,
        0.0,
        1e4,
        "N m s/rad",
    )?;
    range("teleop.kp", c.teleop.kp, 0.0, 1e5, "N/m")?;
    range("teleop.kd", c.teleop.kd, 0.0, 1e4, "N s/m")?;
    let m = &c.master;
    unit_vector("master.direction", m.direction)?;
    range("master.speed", m.speed, 0.0, 10.0, "m/s")?;
    range("master.ramp_s", m.ramp_s, 0.001, 600.0, "s")?;
    range("master.cruise_s", m.cruise_s, 0.0, 3600.0, "s")?;
    range("master.start_delay_s", m.start_delay_s, 0.0, 3600.0, "s")?;
    range(
        "master.sine_amplitude_m",
        m.sine_amplitude_m,
        0.0,
        MAX_POSITION_M,
        "m",
    )?;
    range("master.sine_hz", m.sine_hz, 0.0, 100.0, "Hz")?;
    range(
        "master.servo_lost_ms",
        m.servo_lost_ms,
        1.0,
        MAX_TIMEOUT_MS,
        "ms",
    )?;
    range(
        "master.device_lost_ms",
        m.device_lost_ms,
        1.0,
        MAX_TIMEOUT_MS,
        "ms",
    )?;
    let p = &m.profile;
    let csv_ok = p
        .strip_prefix("csv:")
        .is_some_and(|f| path_text("master.profile", f).is_ok());
    if !(p == "paper" || p == "hold" || p == "sine" || csv_ok) {
        let shown: String = p.chars().take(60).collect();
        return Err(ConfigError::invalid(
            "master.profile",
            format!("{shown:?}"),
            &format!(
                "must be paper, hold, sine or csv:FILE (a path of at most {MAX_PATH_BYTES} bytes)"
            ),
        ));
    }
    Ok(())
}

/// An experiment's duration: at least a tick, and at most what its
/// in-memory trace holds comfortably (see [`MAX_EXPERIMENT_S`]).
fn experiment_duration(field: &str, v: f64, period_s: f64) -> Result<(), ConfigError> {
    let max = MAX_EXPERIMENT_S.min(MAX_EXPERIMENT_TICKS * period_s);
    range_why(
        field,
        v,
        period_s.max(0.01),
        max,
        "s",
        &format!(
            "an experiment keeps every tick in memory: at most {} s and {} ticks of control.period_s",
            num(MAX_EXPERIMENT_S),
            num(MAX_EXPERIMENT_TICKS)
        ),
    )
}

fn experiments(c: &Config) -> Result<(), ConfigError> {
    let period = c.control.period_s;
    experiment_duration("telerobotic.duration_s", c.telerobotic.duration_s, period)?;
    experiment_duration("push.duration_s", c.push.duration_s, period)?;
    each("push.force", &c.push.force, -1000.0, 1000.0, "N")?;
    range("push.travel_m", c.push.travel_m, 0.001, MAX_POSITION_M, "m")?;
    let p = &c.passivity_1dof;
    range("passivity_1dof.mass", p.mass, 0.001, 1000.0, "kg")?;
    range("passivity_1dof.stiffness", p.stiffness, 1.0, 1e7, "N/m")?;
    range("passivity_1dof.kv", p.kv, 0.0, 1e4, "N s/m")?;
    range("passivity_1dof.pulse_n", p.pulse_n, -1000.0, 1000.0, "N")?;
    experiment_duration("passivity_1dof.duration_s", p.duration_s, period)?;
    range_why(
        "passivity_1dof.pulse_s",
        p.pulse_s,
        0.0,
        p.duration_s,
        "s",
        "within passivity_1dof.duration_s",
    )?;
    int(
        "passivity_1dof.latency_samples",
        p.latency_samples,
        0,
        MAX_LATENCY_SAMPLES as i64,
        "samples",
    )?;
    Ok(())
}

fn servo(c: &Config) -> Result<(), ConfigError> {
    let s = &c.servo;
    for (field, v) in [
        ("servo.command_stale_ms", s.command_stale_ms),
        ("servo.command_ramp_ms", s.command_ramp_ms),
        ("servo.heartbeat_timeout_ms", s.heartbeat_timeout_ms),
    ] {
        range(field, v, 1.0, MAX_TIMEOUT_MS, "ms")?;
    }
    range(
        "servo.max_command_force_n",
        s.max_command_force_n,
        0.01,
        MAX_FORCE_N,
        "N",
    )?;
    range(
        "servo.force_limit_n",
        s.force_limit_n,
        0.01,
        MAX_FORCE_N,
        "N",
    )?;
    range(
        "servo.joint_speed_limit_rad_s",
        s.joint_speed_limit_rad_s,
        0.01,
        100.0,
        "rad/s",
    )?;
    range(
        "servo.sensor_stale_ms",
        s.sensor_stale_ms,
        0.0,
        MAX_TIMEOUT_MS,
        "ms",
    )?;
    // One skipped period is jitter, not a stall.
    range_why(
        "servo.max_period_ms",
        s.max_period_ms,
        2e3 * c.control.period_s,
        MAX_TIMEOUT_MS,
        "ms",
        "at least two servo periods (control.period_s): one skipped period is no stall",
    )?;
    range(
        "servo.safe_stop_damping",
        s.safe_stop_damping,
        0.0,
        1000.0,
        "N m s/rad",
    )?;
    range(
        "servo.safe_stop_ms",
        s.safe_stop_ms,
        0.0,
        MAX_TIMEOUT_MS,
        "ms",
    )?;
    each(
        "servo.standalone_fd",
        &s.standalone_fd,
        -MAX_FORCE_N,
        MAX_FORCE_N,
        "N",
    )?;
    // A script is read at start-up; ten thousand steps is hours of steps.
    int(
        "servo.standalone_fd_script",
        s.standalone_fd_script.len(),
        0,
        10_000,
        "steps",
    )?;
    let mut last_t = 0.0;
    for (i, step) in s.standalone_fd_script.iter().enumerate() {
        let field = format!("servo.standalone_fd_script[{i}]");
        range(&field, step[0], last_t, MAX_RUN_S, "s (t_s, in time order)")?;
        each(&field, &step[1..], -MAX_FORCE_N, MAX_FORCE_N, "N")?;
        last_t = step[0];
    }
    // Over CAN a missing sensor TPDO holds the last reading; that is the
    // missed-TPDO check's to catch, so a frozen reading must outlast it.
    let tpdo_window_ms = f64::from(c.can.missed_tpdo_limit) * c.control.period_s * 1e3;
    if s.backend == crate::Backend::Can
        && s.sensor_stale_ms > 0.0
        && s.sensor_stale_ms <= tpdo_window_ms
    {
        return Err(ConfigError::invalid(
            "servo.sensor_stale_ms",
            num(s.sensor_stale_ms),
            &format!(
                "must exceed can.missed_tpdo_limit × control.period_s = {} ms over CAN (or be 0 to turn the check off)",
                num(tpdo_window_ms)
            ),
        ));
    }
    Ok(())
}

/// The real-time thread's set-up.
fn rt(r: &crate::RtConfig) -> Result<(), ConfigError> {
    int("rt.priority", r.priority, 1, 99, "(SCHED_FIFO)")?;
    // Below the servo's, so a soft-real-time loop never preempts it.
    int(
        "rt.soft_priority",
        r.soft_priority,
        0,
        i64::from(r.priority) - 1,
        "(SCHED_FIFO, below rt.priority; 0: normal scheduling)",
    )?;
    cpu("rt.cpu", r.cpu)?;
    cpu("rt.housekeeping_cpu", r.housekeeping_cpu)?;
    // The stack is touched below the current frame of a thread with a 4 MiB
    // stack (the servo's and the baseline's RT threads): half of it at most.
    int(
        "rt.prefault_stack_kib",
        r.prefault_stack_kib,
        0,
        2048,
        "KiB",
    )?;
    // Locked for the process's life with mlockall: the servo needs a few MiB.
    int(
        "rt.prefault_heap_kib",
        r.prefault_heap_kib,
        0,
        262_144,
        "KiB (256 MiB)",
    )?;
    Ok(())
}

fn ipc(i: &crate::IpcConfig) -> Result<(), ConfigError> {
    domain_name("ipc.domain", &i.domain)
}

fn start_poses(c: &Config) -> Result<(), ConfigError> {
    let arm = c.arm.arm();
    for (field, start) in [
        ("telerobotic.start", c.telerobotic.start),
        ("push.start", c.push.start),
    ] {
        each(field, &start, -MAX_POSITION_M, MAX_POSITION_M, "m")?;
        arm.inverse_kinematics(&Vector2::from(start), c.arm.elbow_up)
            .map_err(|e| {
                ConfigError::invalid(
                    field,
                    format!("{start:?}"),
                    &format!("impossible start pose: {e}"),
                )
            })?;
    }
    Ok(())
}

/// The configured path: each experiment's start to where it can go (the
/// master's travel, or the push's), stopping at the wall and at the edge of reach.
pub fn configured_path(c: &Config) -> Vec<Vector2<f64>> {
    let arm = c.arm.arm();
    let wall_stop = |from: Vector2<f64>, dir: Vector2<f64>, len: f64| -> f64 {
        if !c.wall.enabled {
            return len;
        }
        let n = Vector2::new(c.wall.normal[0], c.wall.normal[1]);
        let towards = -dir.dot(&n);
        if towards <= 0.0 {
            return len;
        }
        let gap = (from - Vector2::new(c.wall.point[0], c.wall.point[1])).dot(&n);
        (gap / towards).clamp(0.0, len)
    };
    let mut points = Vec::new();
    let push_dir = Vector2::from(c.push.force);
    let push_dir = if push_dir.norm() > 0.0 {
        push_dir.normalize()
    } else {
        push_dir
    };
    for (start, dir, len) in [
        (
            Vector2::from(c.telerobotic.start),
            Vector2::new(c.master.direction[0], c.master.direction[1]),
            c.master.travel(),
        ),
        (Vector2::from(c.push.start), push_dir, c.push.travel_m),
    ] {
        let len = wall_stop(start, dir, len);
        const SAMPLES: usize = 64;
        for i in 0..=SAMPLES {
            let p = start + dir * (len * i as f64 / SAMPLES as f64);
            if arm.inverse_kinematics(&p, c.arm.elbow_up).is_err() {
                break;
            }
            points.push(p);
        }
    }
    points
}

fn check_passive<R: ReferenceModel<2, 2>>(
    field: &str,
    arm: &PlanarArm2,
    model: &R,
    c: &Config,
) -> Result<(), ConfigError> {
    for x in configured_path(c) {
        let Ok(q) = arm.inverse_kinematics(&x, c.arm.elbow_up) else {
            continue;
        };
        let eig = min_eig_mr_minus_m(arm, model, &q);
        if eig < -1e-12 {
            let lambda = arm
                .cartesian_mass(&q)
                .map(|l| mbfc_control::passivity::symmetric_min_eigenvalue(-l).abs())
                .unwrap_or(f64::INFINITY);
            return Err(ConfigError::NonPassive {
                field: field.to_string(),
                detail: format!(
                    "Mr − M is not positive semidefinite at x = ({:.4}, {:.4}) m, q = ({:.4}, {:.4}) rad: \
                     smallest eigenvalue {eig:.5} kg m² (the arm's largest effective Cartesian mass there is {lambda:.3} kg)",
                    x.x, x.y, q[0], q[1]
                ),
            });
        }
    }
    Ok(())
}

/// An iceoryx2 domain name (it names files): 1 to 24 letters, digits, '_' or '-'.
pub(crate) fn domain_name(field: &str, d: &str) -> Result<(), ConfigError> {
    if d.is_empty()
        || d.len() > 24
        || !d
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        let shown: String = d.chars().take(40).collect();
        return Err(ConfigError::invalid(
            field,
            format!("{shown:?}"),
            "use 1 to 24 letters, digits, '_' or '-' (it names the iceoryx2 files)",
        ));
    }
    Ok(())
}
