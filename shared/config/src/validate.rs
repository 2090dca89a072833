//! Range checks and the passivity check, run once at load.

use crate::{Config, ConfigError};
use mbfc_control::passivity::min_eig_mr_minus_m;
use mbfc_control::{
    ArmDynamics, MatchedModel, PlanarArm2, PointMassModel, ReferenceModel, Vector2,
};

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            v,
            "must be a finite number greater than zero",
        ))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be a finite number, zero or more"))
    }
}

fn finite(field: &str, v: &[f64]) -> Result<(), ConfigError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(invalid(field, format!("{v:?}"), "must be finite"))
    }
}

fn unit(field: &str, v: [f64; 2]) -> Result<(), ConfigError> {
    finite(field, &v)?;
    let norm = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if (norm - 1.0).abs() > 1e-6 {
        return Err(invalid(
            field,
            format!("{v:?}"),
            &format!("must be a unit vector (its length is {norm})"),
        ));
    }
    Ok(())
}

/// The longest force-sensor latency the plant models.
pub const MAX_LATENCY_SAMPLES: usize = 15;

pub(crate) fn validate(c: &Config, allow_nonpassive: bool) -> Result<(), ConfigError> {
    let a = &c.arm;
    for (field, v) in [
        ("arm.l1", a.l1),
        ("arm.l2", a.l2),
        ("arm.m1", a.m1),
        ("arm.m2", a.m2),
        ("arm.gear_ratio", a.gear_ratio),
    ] {
        positive(field, v)?;
    }
    for (field, v) in [
        ("arm.lc1", a.lc1),
        ("arm.i1", a.i1),
        ("arm.m_elbow", a.m_elbow),
        ("arm.lc2", a.lc2),
        ("arm.i2", a.i2),
        ("arm.rotor_inertia", a.rotor_inertia),
        ("friction.viscous", c.friction.viscous),
        ("friction.coulomb", c.friction.coulomb),
        ("friction.load_coefficient", c.friction.load_coefficient),
        ("wall.stiffness", c.wall.stiffness),
        ("wall.damping", c.wall.damping),
        ("sensor.noise_std", c.sensor.noise_std),
        ("control.kv", c.control.kv),
        ("control.p1_kp", c.control.p1_kp),
        ("control.p2_kp", c.control.p2_kp),
        ("teleop.kp", c.teleop.kp),
        ("teleop.kd", c.teleop.kd),
        ("master.speed", c.master.speed),
        ("master.cruise_s", c.master.cruise_s),
        ("master.start_delay_s", c.master.start_delay_s),
        ("passivity_1dof.kv", c.passivity_1dof.kv),
        ("passivity_1dof.pulse_s", c.passivity_1dof.pulse_s),
    ] {
        non_negative(field, v)?;
    }
    for (field, v) in [
        ("actuator.torque_limit", c.actuator.torque_limit),
        ("control.period_s", c.control.period_s),
        ("control.point_mass_kg", c.control.point_mass_kg),
        ("master.ramp_s", c.master.ramp_s),
        ("telerobotic.duration_s", c.telerobotic.duration_s),
        ("push.duration_s", c.push.duration_s),
        ("push.travel_m", c.push.travel_m),
        ("passivity_1dof.mass", c.passivity_1dof.mass),
        ("passivity_1dof.stiffness", c.passivity_1dof.stiffness),
        ("passivity_1dof.duration_s", c.passivity_1dof.duration_s),
    ] {
        positive(field, v)?;
    }
    finite("control.matched_eps", &[c.control.matched_eps])?;
    finite("wall.point", &c.wall.point)?;
    finite("push.force", &c.push.force)?;
    finite("passivity_1dof.pulse_n", &[c.passivity_1dof.pulse_n])?;
    unit("wall.normal", c.wall.normal)?;
    unit("master.direction", c.master.direction)?;
    if c.control.period_s > 0.1 {
        return Err(invalid(
            "control.period_s",
            c.control.period_s,
            "must be at most 0.1 s",
        ));
    }
    if c.sim.substeps == 0 || c.sim.substeps > 1000 {
        return Err(invalid(
            "sim.substeps",
            c.sim.substeps,
            "must be between 1 and 1000",
        ));
    }
    for (field, v) in [
        ("sensor.latency_samples", c.sensor.latency_samples),
        (
            "passivity_1dof.latency_samples",
            c.passivity_1dof.latency_samples,
        ),
    ] {
        if v > MAX_LATENCY_SAMPLES {
            return Err(invalid(
                field,
                v,
                &format!("must be at most {MAX_LATENCY_SAMPLES}"),
            ));
        }
    }

    let s = &c.servo;
    for (field, v) in [
        ("servo.command_stale_ms", s.command_stale_ms),
        ("servo.command_ramp_ms", s.command_ramp_ms),
        ("servo.heartbeat_timeout_ms", s.heartbeat_timeout_ms),
        ("servo.max_command_force_n", s.max_command_force_n),
        ("servo.force_limit_n", s.force_limit_n),
        ("servo.joint_speed_limit_rad_s", s.joint_speed_limit_rad_s),
    ] {
        positive(field, v)?;
    }
    non_negative("servo.safe_stop_damping", s.safe_stop_damping)?;
    non_negative("servo.sensor_stale_ms", s.sensor_stale_ms)?;
    non_negative("servo.safe_stop_ms", s.safe_stop_ms)?;
    finite("servo.standalone_fd", &s.standalone_fd)?;
    let mut last_t = f64::NEG_INFINITY;
    for (i, step) in s.standalone_fd_script.iter().enumerate() {
        let field = format!("servo.standalone_fd_script[{i}]");
        finite(&field, step)?;
        if step[0] < last_t {
            return Err(invalid(
                &field,
                format!("{step:?}"),
                "steps must be in time order",
            ));
        }
        last_t = step[0];
    }
    if !(1..=99).contains(&c.rt.priority) {
        return Err(invalid("rt.priority", c.rt.priority, "must be 1..=99"));
    }
    for (field, v) in [
        ("rt.cpu", c.rt.cpu),
        ("rt.housekeeping_cpu", c.rt.housekeeping_cpu),
    ] {
        if v < -1 {
            return Err(invalid(field, v, "must be a CPU number, or -1 for any"));
        }
    }
    crate::system::validate(&c.supervisor, &c.run)?;
    // Over CAN a missing sensor TPDO holds the last reading; that is the
    // missed-TPDO check's to catch, so a frozen reading must outlast it.
    let tpdo_window_ms = f64::from(c.can.missed_tpdo_limit) * c.control.period_s * 1e3;
    if c.servo.backend == crate::Backend::Can
        && s.sensor_stale_ms > 0.0
        && s.sensor_stale_ms <= tpdo_window_ms
    {
        return Err(invalid(
            "servo.sensor_stale_ms",
            s.sensor_stale_ms,
            &format!(
                "must exceed can.missed_tpdo_limit × control.period_s = {tpdo_window_ms} ms over CAN (or be 0 to turn the check off)"
            ),
        ));
    }
    crate::faults::validate(&c.faults)?;
    crate::logger::validate(&c.logger)?;
    crate::logger::validate_live(&c.live)?;
    crate::can::validate(c)?;
    crate::network::validate(c)?;
    for (field, v) in [
        ("master.sine_amplitude_m", c.master.sine_amplitude_m),
        ("master.sine_hz", c.master.sine_hz),
    ] {
        non_negative(field, v)?;
    }
    positive("master.servo_lost_ms", c.master.servo_lost_ms)?;
    let p = &c.master.profile;
    if !(p == "paper"
        || p == "hold"
        || p == "sine"
        || p.strip_prefix("csv:").is_some_and(|f| !f.is_empty()))
    {
        return Err(invalid(
            "master.profile",
            format!("{p:?}"),
            "must be paper, hold, sine or csv:FILE",
        ));
    }
    let d = &c.ipc.domain;
    if d.is_empty()
        || d.len() > 24
        || !d
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(invalid(
            "ipc.domain",
            format!("{d:?}"),
            "use 1 to 24 letters, digits, '_' or '-' (it names the iceoryx2 files)",
        ));
    }

    let arm = a.arm();
    for (field, start) in [
        ("telerobotic.start", c.telerobotic.start),
        ("push.start", c.push.start),
    ] {
        finite(field, &start)?;
        arm.inverse_kinematics(&Vector2::from(start), a.elbow_up)
            .map_err(|e| {
                invalid(
                    field,
                    format!("{start:?}"),
                    &format!("impossible start pose: {e}"),
                )
            })?;
    }
    if !allow_nonpassive {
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

/// The configured path: each experiment's start to where it can go (the
/// master's travel, or the push's), stopping at the wall and at the edge of reach.
pub fn configured_path(c: &Config) -> Vec<Vector2<f64>> {
    let arm = c.arm.arm();
    let wall_stop = |from: Vector2<f64>, dir: Vector2<f64>, len: f64| -> f64 {
        if !c.wall.enabled {
            return len;
        }
        let n = Vector2::from(c.wall.normal);
        let towards = -dir.dot(&n);
        if towards <= 0.0 {
            return len;
        }
        let gap = (from - Vector2::from(c.wall.point)).dot(&n);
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
            Vector2::from(c.master.direction),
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
