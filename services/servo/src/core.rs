//! The servo's policy, free of I/O and IPC so it can be tested cycle by
//! cycle: modes, command freshness and validation, heartbeat, limits, the
//! controller. Each cycle comes with its time and the periods that passed
//! since the previous one ([`Cycle`]); the controller integrates those, and
//! a period over `servo.max_period_ms` is a fault. `step` allocates nothing.

use crate::settings::{CoreSettings, ServoPolicy};
use mbfc_config::ControllerKind;
use mbfc_control::{ForceController, ForceInput, PlanarArm2, Vector2};
use mbfc_io::{Actuation, Cycle, IoFault, Sensors};
use mbfc_protocol::{
    ForceCommand, MAX_JOINTS, ModeCommand, ModeRequest, ServoMode, ServoState, SupervisorStatus,
    TASK_DIM, fault, flag,
};
use mbfc_scenario::ArmController;

/// Something worth a log line; handed out of the real-time thread through a ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServoEvent {
    Mode {
        from: ServoMode,
        to: ServoMode,
        faults: u32,
    },
    CommandRejected {
        seq: u64,
    },
    CommandStale {
        last_seq: u64,
    },
    CommandFresh {
        seq: u64,
    },
    ControllerSelected {
        code: u8,
    },
    RequestIgnored {
        request: u8,
        mode: ServoMode,
    },
    IoFault(IoFault),
}

pub struct ServoCore {
    policy: ServoPolicy,
    arm: PlanarArm2,
    controllers: [ArmController; 4],
    active: ControllerKind,
    standalone: bool,
    mode: ServoMode,
    faults: u32,
    mode_since_ns: u64,
    /// When the core was made: the controllers' time zero.
    start_ns: u64,

    cmd: Option<ForceCommand>,
    cmd_rx_ns: u64,
    stale: bool,
    stale_since_ns: u64,
    fd_at_stale: Vector2<f64>,
    rejected_this_cycle: bool,
    commands_rejected: u64,
    commands_stale: u64,

    last_heartbeat_ns: Option<u64>,
    enabled_at_ns: u64,
    last_fd: Vector2<f64>,
    /// The last force reading, bit for bit, and since when it has not changed.
    last_fe_bits: [u64; 2],
    fe_same_since_ns: u64,
}

/// What one cycle decided.
pub struct CycleOutput {
    pub actuation: Actuation<2, 2>,
    pub state: ServoState,
}

impl ServoCore {
    /// A servo in Standby (or, standalone, about to enable itself).
    pub fn new(settings: &CoreSettings, standalone: bool, now_ns: u64) -> Self {
        ServoCore {
            policy: settings.policy.clone(),
            arm: settings.arm,
            controllers: settings.controllers,
            active: settings.initial,
            standalone,
            mode: ServoMode::Standby,
            faults: 0,
            mode_since_ns: now_ns,
            start_ns: now_ns,
            cmd: None,
            cmd_rx_ns: 0,
            stale: true,
            stale_since_ns: now_ns,
            fd_at_stale: Vector2::zeros(),
            rejected_this_cycle: false,
            commands_rejected: 0,
            commands_stale: 0,
            last_heartbeat_ns: None,
            enabled_at_ns: now_ns,
            last_fd: Vector2::zeros(),
            last_fe_bits: [0; 2],
            fe_same_since_ns: now_ns,
        }
    }

    pub fn mode(&self) -> ServoMode {
        self.mode
    }

    pub fn faults(&self) -> u32 {
        self.faults
    }

    pub fn commands_rejected(&self) -> u64 {
        self.commands_rejected
    }

    pub fn commands_stale(&self) -> u64 {
        self.commands_stale
    }

    fn set_mode(&mut self, to: ServoMode, now_ns: u64, events: &mut impl FnMut(ServoEvent)) {
        if to == self.mode {
            return;
        }
        events(ServoEvent::Mode {
            from: self.mode,
            to,
            faults: self.faults,
        });
        if to == ServoMode::Enabled {
            // Start the model from rest with the robot (it is at rest in Standby).
            self.controllers[self.active as usize].reset();
            self.enabled_at_ns = now_ns;
        }
        self.mode = to;
        self.mode_since_ns = now_ns;
    }

    fn trip(&mut self, bits: u32, to: ServoMode, now_ns: u64, events: &mut impl FnMut(ServoEvent)) {
        self.faults |= bits;
        if matches!(self.mode, ServoMode::Standby | ServoMode::Enabled) {
            self.set_mode(to, now_ns, events);
        }
    }

    /// A ForceCommand arrived (call for the newest of the cycle).
    pub fn on_force_command(
        &mut self,
        cmd: &ForceCommand,
        now_ns: u64,
        events: &mut impl FnMut(ServoEvent),
    ) {
        let valid = cmd.fd[..2].iter().all(|f| f.is_finite())
            && (cmd.fd[0] * cmd.fd[0] + cmd.fd[1] * cmd.fd[1]).sqrt()
                <= self.policy.max_command_force_n;
        if !valid {
            // Rejected: counted, and it does not refresh the command, so it is treated as stale.
            self.commands_rejected += 1;
            self.rejected_this_cycle = true;
            events(ServoEvent::CommandRejected { seq: cmd.seq });
            return;
        }
        self.cmd = Some(*cmd);
        self.cmd_rx_ns = now_ns;
    }

    /// The process that started the servo is gone (SIGHUP): a safe stop,
    /// from any mode; the loop ends once its damping phase is over.
    pub fn on_parent_lost(&mut self, now_ns: u64, events: &mut impl FnMut(ServoEvent)) {
        self.trip(fault::PARENT_LOST, ServoMode::SafeStop, now_ns, events);
    }

    /// How long a safe stop damps before the torque goes off, ns.
    pub fn safe_stop_ns(&self) -> u64 {
        self.policy.safe_stop_ns
    }

    pub fn on_heartbeat(&mut self, _status: &SupervisorStatus, now_ns: u64) {
        self.last_heartbeat_ns = Some(now_ns);
    }

    pub fn on_mode_command(
        &mut self,
        cmd: &ModeCommand,
        now_ns: u64,
        events: &mut impl FnMut(ServoEvent),
    ) {
        let ignored = |s: &Self, events: &mut dyn FnMut(ServoEvent)| {
            events(ServoEvent::RequestIgnored {
                request: cmd.request,
                mode: s.mode,
            })
        };
        match ModeRequest::from_u8(cmd.request) {
            Some(ModeRequest::Enable) if self.mode == ServoMode::Standby && self.faults == 0 => {
                self.set_mode(ServoMode::Enabled, now_ns, events)
            }
            Some(ModeRequest::Disable)
                if matches!(self.mode, ServoMode::Enabled | ServoMode::Standby) =>
            {
                self.set_mode(ServoMode::Standby, now_ns, events)
            }
            Some(ModeRequest::SafeStop) => {
                self.trip(fault::SUPERVISOR_STOP, ServoMode::SafeStop, now_ns, events)
            }
            Some(ModeRequest::ResetFault)
                if matches!(self.mode, ServoMode::Fault | ServoMode::SafeStop) =>
            {
                self.faults = 0;
                self.set_mode(ServoMode::Standby, now_ns, events);
            }
            Some(ModeRequest::SelectController) if self.mode == ServoMode::Standby => {
                match ControllerKind::from_code(cmd.controller) {
                    Some(kind) => {
                        self.active = kind;
                        events(ServoEvent::ControllerSelected {
                            code: cmd.controller,
                        });
                    }
                    None => ignored(self, events),
                }
            }
            _ => ignored(self, events),
        }
    }

    /// The desired force for this cycle under the fault policy.
    fn desired_force(&mut self, now_ns: u64, events: &mut impl FnMut(ServoEvent)) -> Vector2<f64> {
        if self.standalone {
            let t = now_ns.saturating_sub(self.enabled_at_ns) as f64 * 1e-9;
            let p = &self.policy;
            let mut fd = Vector2::from(p.standalone_fd);
            for step in &p.standalone_fd_script {
                if step[0] <= t {
                    fd = Vector2::new(step[1], step[2]);
                }
            }
            return fd;
        }
        let fresh = self.cmd.is_some_and(|c| {
            now_ns.saturating_sub(self.cmd_rx_ns) <= self.policy.stale_ns
                && now_ns.saturating_sub(c.t_ns) <= self.policy.stale_ns
        });
        match (fresh, self.stale) {
            (true, true) => {
                self.stale = false;
                events(ServoEvent::CommandFresh {
                    seq: self.cmd.map_or(0, |c| c.seq),
                });
            }
            (false, false) => {
                self.stale = true;
                // The ramp starts when the command went stale, not when a late cycle noticed.
                self.stale_since_ns = self.cmd.map_or(now_ns, |c| {
                    (self.cmd_rx_ns.min(c.t_ns) + self.policy.stale_ns).min(now_ns)
                });
                self.fd_at_stale = self.last_fd;
                self.commands_stale += 1;
                events(ServoEvent::CommandStale {
                    last_seq: self.cmd.map_or(0, |c| c.seq),
                });
            }
            _ => {}
        }
        if !self.stale {
            let c = self.cmd.expect("fresh implies a command");
            return Vector2::new(c.fd[0], c.fd[1]);
        }
        // Stale: ramp from the last applied Fd to zero; the robot stays back-drivable.
        let since = now_ns.saturating_sub(self.stale_since_ns) as f64;
        let left = if self.policy.ramp_ns == 0 {
            0.0
        } else {
            (1.0 - since / self.policy.ramp_ns as f64).max(0.0)
        };
        self.fd_at_stale * left
    }

    /// One cycle: sensors in, torques and the state to publish out.
    pub fn step(
        &mut self,
        cycle: &Cycle,
        sensors: Result<Sensors<2, 2>, IoFault>,
        events: &mut impl FnMut(ServoEvent),
    ) -> CycleOutput {
        let now_ns = cycle.now_ns;
        if self.standalone && self.mode == ServoMode::Standby && self.faults == 0 {
            self.set_mode(ServoMode::Enabled, now_ns, events);
        }
        // A stalled thread: the robot ran on the last torque for all that
        // time. One step of the reference model over it would be a guess.
        if self.mode == ServoMode::Enabled && cycle.period_ns > self.policy.max_period_ns {
            self.trip(fault::PERIOD_TOO_LONG, ServoMode::Fault, now_ns, events);
        }
        let sensors = match sensors {
            Ok(s) => Some(s),
            Err(e) => {
                events(ServoEvent::IoFault(e));
                self.trip(e.fault_bit(), ServoMode::Fault, now_ns, events);
                None
            }
        };
        let valid = sensors.filter(|s| {
            s.q.iter()
                .chain(s.qd.iter())
                .chain(s.fe.iter())
                .all(|v| v.is_finite())
        });
        if sensors.is_some() && valid.is_none() {
            self.trip(fault::SENSOR_INVALID, ServoMode::Fault, now_ns, events);
        }
        if let Some(s) = &valid {
            if s.fe.norm() > self.policy.force_limit_n {
                self.trip(fault::FORCE_LIMIT, ServoMode::Fault, now_ns, events);
            }
            if s.qd
                .iter()
                .any(|w| w.abs() > self.policy.joint_speed_limit_rad_s)
            {
                self.trip(fault::JOINT_SPEED, ServoMode::Fault, now_ns, events);
            }
            let bits = [s.fe.x.to_bits(), s.fe.y.to_bits()];
            if bits != self.last_fe_bits {
                self.last_fe_bits = bits;
                self.fe_same_since_ns = now_ns;
            } else if self.policy.sensor_stale_ns > 0
                && now_ns.saturating_sub(self.fe_same_since_ns) > self.policy.sensor_stale_ns
            {
                self.trip(fault::SENSOR_STALE, ServoMode::Fault, now_ns, events);
            }
        }
        if !self.standalone && self.mode == ServoMode::Enabled {
            let last = self.last_heartbeat_ns.unwrap_or(self.mode_since_ns);
            if now_ns.saturating_sub(last) > self.policy.heartbeat_ns {
                self.trip(fault::HEARTBEAT_LOST, ServoMode::SafeStop, now_ns, events);
            }
        }

        let mut fd = Vector2::zeros();
        let mut tau = Vector2::zeros();
        let mut qm_dot = Vector2::zeros();
        let fd_candidate = self.desired_force(now_ns, events);
        match (self.mode, &valid) {
            (ServoMode::Enabled, Some(s)) => {
                fd = fd_candidate;
                let out = self.controllers[self.active as usize].step(&ForceInput {
                    t: now_ns.saturating_sub(self.start_ns) as f64 * 1e-9,
                    dt: cycle.period_s(),
                    q: s.q,
                    qd: s.qd,
                    fd,
                    fe: s.fe,
                });
                tau = out.tau;
                qm_dot = out.qm_dot;
            }
            (ServoMode::SafeStop | ServoMode::Fault, Some(s))
                if now_ns.saturating_sub(self.mode_since_ns) < self.policy.safe_stop_ns =>
            {
                tau = -s.qd * self.policy.damping;
            }
            _ => {}
        }
        self.last_fd = fd;

        let mut state = ServoState {
            mode: self.mode as u8,
            controller: self.active.code(),
            faults: self.faults,
            dof: 2,
            task_dim: 2,
            commands_rejected: self.commands_rejected,
            commands_stale: self.commands_stale,
            ..ServoState::default()
        };
        if self.stale && !self.standalone {
            state.flags |= flag::COMMAND_STALE;
        }
        if self.standalone {
            state.flags |= flag::STANDALONE;
        }
        if self.rejected_this_cycle {
            state.flags |= flag::COMMAND_REJECTED;
            self.rejected_this_cycle = false;
        }
        if let Some(c) = &self.cmd {
            state.cmd_seq = c.seq;
            state.cmd_age_ms = now_ns.saturating_sub(c.t_ns) as f64 * 1e-6;
        }
        if let Some(s) = &sensors {
            let terms = self.arm.terms(&s.q);
            let xd = terms.jacobian * s.qd;
            copy2(&mut state.q, &s.q);
            copy2(&mut state.qd, &s.qd);
            copy2t(&mut state.x, &terms.x);
            copy2t(&mut state.xd, &xd);
            copy2t(&mut state.fe, &s.fe);
            state.energy_j = s.energy_j;
        }
        copy2(&mut state.qm_dot, &qm_dot);
        copy2(&mut state.tau, &tau);
        copy2t(&mut state.fd, &fd);
        CycleOutput {
            actuation: Actuation { tau, fd },
            state,
        }
    }
}

fn copy2(dst: &mut [f64; MAX_JOINTS], v: &Vector2<f64>) {
    dst[0] = v[0];
    dst[1] = v[1];
}

fn copy2t(dst: &mut [f64; TASK_DIM], v: &Vector2<f64>) {
    dst[0] = v[0];
    dst[1] = v[1];
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_config::Config;
    use mbfc_protocol::SystemState;

    const MS: u64 = 1_000_000;

    /// A cycle at `t_ns`, one period after the previous one.
    fn at(t_ns: u64) -> Cycle {
        Cycle {
            now_ns: t_ns,
            period_ns: MS,
        }
    }

    /// These tests feed constant readings: the stale-sensor check is tested on its own.
    fn quiet_sensor_config() -> Config {
        let mut c = Config::default();
        c.servo.sensor_stale_ms = 0.0;
        c
    }

    fn sensors(config: &Config) -> Sensors<2, 2> {
        let arm = config.arm.arm();
        Sensors {
            sampled_ns: 0,
            q: arm
                .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
                .unwrap(),
            qd: Vector2::zeros(),
            fe: Vector2::zeros(),
            energy_j: f64::NAN,
        }
    }

    fn command(seq: u64, t_ns: u64, fx: f64) -> ForceCommand {
        ForceCommand {
            seq,
            t_ns,
            task_dim: 2,
            fd: [fx, 0.0, 0.0],
            ..ForceCommand::default()
        }
    }

    fn mode(request: ModeRequest) -> ModeCommand {
        ModeCommand {
            request: request as u8,
            ..ModeCommand::default()
        }
    }

    fn heartbeat() -> SupervisorStatus {
        SupervisorStatus {
            state: SystemState::Enabled as u8,
            ..SupervisorStatus::default()
        }
    }

    /// A servo enabled at t = 1 s with a supervisor beating every cycle.
    fn enabled(config: &Config) -> (ServoCore, u64) {
        let mut core = ServoCore::new(&CoreSettings::from_config(config), false, 0);
        let t = 1000 * MS;
        core.on_heartbeat(&heartbeat(), t);
        core.on_mode_command(&mode(ModeRequest::Enable), t, &mut |_| {});
        assert_eq!(core.mode(), ServoMode::Enabled);
        (core, t)
    }

    #[test]
    fn stale_command_ramps_fd_to_zero_over_the_configured_ramp() {
        let config = quiet_sensor_config();
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        let fd_at = |core: &mut ServoCore, t: u64| {
            core.on_heartbeat(&heartbeat(), t);
            core.step(&at(t), Ok(s), &mut |_| {}).state.fd[0]
        };
        for k in 0..100 {
            let t = t0 + k * MS;
            core.on_force_command(&command(k + 1, t, -5.0), t, &mut |_| {});
            assert_eq!(fd_at(&mut core, t), -5.0);
        }
        let last = t0 + 99 * MS;
        // Fresh for 20 ms after the last command…
        assert_eq!(fd_at(&mut core, last + 20 * MS), -5.0);
        // …then a linear ramp over 50 ms…
        let mid = fd_at(&mut core, last + 46 * MS);
        assert!((mid + 2.5).abs() < 0.3, "halfway through the ramp: {mid}");
        // …to zero, where it stays; the servo stays enabled (back-drivable).
        assert_eq!(fd_at(&mut core, last + 80 * MS), 0.0);
        assert_eq!(fd_at(&mut core, last + 500 * MS), 0.0);
        assert_eq!(core.commands_stale(), 1);
        assert_eq!(core.mode(), ServoMode::Enabled);
        let st = core.step(&at(last + 501 * MS), Ok(s), &mut |_| {}).state;
        assert_ne!(st.flags & flag::COMMAND_STALE, 0);
    }

    #[test]
    fn nan_inf_and_huge_commands_are_rejected_counted_and_treated_as_stale() {
        let config = quiet_sensor_config();
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        core.on_force_command(&command(1, t0, -3.0), t0, &mut |_| {});
        core.step(&at(t0), Ok(s), &mut |_| {});
        let mut rejected = Vec::new();
        for (i, bad) in [[f64::NAN, 0.0], [0.0, f64::INFINITY], [-1e9, 0.0]]
            .into_iter()
            .enumerate()
        {
            let t = t0 + (i as u64 + 1) * MS;
            core.on_heartbeat(&heartbeat(), t);
            let cmd = ForceCommand {
                fd: [bad[0], bad[1], 0.0],
                ..command(2 + i as u64, t, 0.0)
            };
            core.on_force_command(&cmd, t, &mut |e| rejected.push(e));
            let st = core.step(&at(t), Ok(s), &mut |_| {}).state;
            assert_eq!(st.fd[0], -3.0, "the last valid command stays in use");
            assert_ne!(st.flags & flag::COMMAND_REJECTED, 0);
            assert!(st.tau.iter().all(|v| v.is_finite()));
        }
        assert_eq!(core.commands_rejected(), 3);
        assert_eq!(rejected.len(), 3);
        // Only bad commands from now on: the good one goes stale and Fd ramps away.
        let mut t = t0 + 4 * MS;
        while t < t0 + 200 * MS {
            core.on_heartbeat(&heartbeat(), t);
            core.on_force_command(&command(99, t, f64::NAN), t, &mut |_| {});
            core.step(&at(t), Ok(s), &mut |_| {});
            t += MS;
        }
        assert_eq!(core.step(&at(t), Ok(s), &mut |_| {}).state.fd[0], 0.0);
        assert_eq!(core.commands_stale(), 1);
    }

    #[test]
    fn lost_heartbeat_safe_stops_with_damping_then_torque_off() {
        let config = quiet_sensor_config();
        let (mut core, t0) = enabled(&config);
        let mut s = sensors(&config);
        s.qd = Vector2::new(0.5, -0.2);
        core.step(&at(t0 + 99 * MS), Ok(s), &mut |_| {});
        assert_eq!(
            core.mode(),
            ServoMode::Enabled,
            "99 ms without heartbeat is still fine"
        );
        let out = core.step(&at(t0 + 101 * MS), Ok(s), &mut |_| {});
        assert_eq!(core.mode(), ServoMode::SafeStop);
        assert_ne!(core.faults() & fault::HEARTBEAT_LOST, 0);
        assert_eq!(out.state.fd[0], 0.0);
        assert!(
            out.actuation.tau[0] < 0.0,
            "damping opposes the motion: {}",
            out.actuation.tau
        );
        let later = core.step(&at(t0 + 101 * MS + 301 * MS), Ok(s), &mut |_| {});
        assert_eq!(
            later.actuation.tau,
            Vector2::zeros(),
            "torque off after the damping phase"
        );
        // Enable is refused until the fault is reset.
        core.on_mode_command(&mode(ModeRequest::Enable), t0 + 500 * MS, &mut |_| {});
        assert_eq!(core.mode(), ServoMode::SafeStop);
        core.on_mode_command(&mode(ModeRequest::ResetFault), t0 + 501 * MS, &mut |_| {});
        assert_eq!(core.mode(), ServoMode::Standby);
        assert_eq!(core.faults(), 0);
    }

    #[test]
    fn force_limit_and_invalid_sensors_fault() {
        let config = quiet_sensor_config();
        let (mut core, t0) = enabled(&config);
        let mut s = sensors(&config);
        s.fe = Vector2::new(-(config.servo.force_limit_n + 1.0), 0.0);
        core.step(&at(t0), Ok(s), &mut |_| {});
        assert_eq!(core.mode(), ServoMode::Fault);
        assert_ne!(core.faults() & fault::FORCE_LIMIT, 0);

        let (mut core, t0) = enabled(&config);
        let mut s = sensors(&config);
        s.fe = Vector2::new(f64::NAN, 0.0);
        let out = core.step(&at(t0), Ok(s), &mut |_| {});
        assert_eq!(core.mode(), ServoMode::Fault);
        assert_ne!(core.faults() & fault::SENSOR_INVALID, 0);
        assert!(out.actuation.tau.iter().all(|v| v.is_finite()));
    }

    /// The model velocity after one cycle of `period_ns` under a fresh
    /// Fd = (−5, 0) N, from rest.
    fn model_velocity_after(config: &Config, period_ns: u64) -> ServoState {
        let (mut core, t0) = enabled(config);
        let s = sensors(config);
        let t = t0 + period_ns;
        core.on_heartbeat(&heartbeat(), t);
        core.on_force_command(&command(1, t, -5.0), t, &mut |_| {});
        core.step(
            &Cycle {
                now_ns: t,
                period_ns,
            },
            Ok(s),
            &mut |_| {},
        )
        .state
    }

    #[test]
    fn a_cycle_after_a_3_ms_gap_integrates_3_ms() {
        let config = quiet_sensor_config();
        let one = model_velocity_after(&config, MS);
        let three = model_velocity_after(&config, 3 * MS);
        assert!(
            one.qm_dot[0] != 0.0 && one.qm_dot[1] != 0.0,
            "{:?}",
            one.qm_dot
        );
        for j in 0..2 {
            assert!(
                (three.qm_dot[j] - 3.0 * one.qm_dot[j]).abs() <= 1e-12 * one.qm_dot[j].abs(),
                "joint {j}: {} after 3 ms, {} after 1 ms",
                three.qm_dot[j],
                one.qm_dot[j]
            );
        }
        // And the same as three cycles on time (at rest Cr q̇m vanishes: linear).
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        let mut st = ServoState::default();
        for k in 1..=3 {
            let t = t0 + k * MS;
            core.on_heartbeat(&heartbeat(), t);
            core.on_force_command(&command(k, t, -5.0), t, &mut |_| {});
            st = core.step(&at(t), Ok(s), &mut |_| {}).state;
        }
        for j in 0..2 {
            assert!((st.qm_dot[j] - three.qm_dot[j]).abs() <= 1e-12 * st.qm_dot[j].abs());
        }
    }

    #[test]
    fn a_period_over_the_maximum_faults_instead_of_integrating_it() {
        let config = quiet_sensor_config();
        let max = (config.servo.max_period_ms * 1e6) as u64;
        let at_max = model_velocity_after(&config, max);
        assert_eq!(
            at_max.mode,
            ServoMode::Enabled as u8,
            "the maximum itself is fine"
        );
        assert_eq!(at_max.faults, 0);

        let (mut core, t0) = enabled(&config);
        let mut s = sensors(&config);
        s.qd = Vector2::new(0.4, -0.1);
        let t = t0 + max + MS;
        core.on_heartbeat(&heartbeat(), t);
        core.on_force_command(&command(1, t, -5.0), t, &mut |_| {});
        let mut modes = Vec::new();
        let out = core.step(
            &Cycle {
                now_ns: t,
                period_ns: max + MS,
            },
            Ok(s),
            &mut |e| modes.push(e),
        );
        assert_eq!(core.mode(), ServoMode::Fault);
        assert_eq!(core.faults(), fault::PERIOD_TOO_LONG);
        assert_eq!(
            out.state.qm_dot, [0.0; MAX_JOINTS],
            "the reference model did not take the step"
        );
        assert_eq!(out.state.fd[0], 0.0);
        assert_eq!(
            out.actuation.tau,
            -s.qd * config.servo.safe_stop_damping,
            "damping"
        );
        assert!(modes.iter().any(|e| matches!(
            e,
            ServoEvent::Mode {
                to: ServoMode::Fault,
                ..
            }
        )));

        // In Standby (torque off, nothing integrated) a stall is no fault.
        let mut core = ServoCore::new(&CoreSettings::from_config(&config), false, 0);
        core.step(
            &Cycle {
                now_ns: 10 * max,
                period_ns: 10 * max,
            },
            Ok(sensors(&config)),
            &mut |_| {},
        );
        assert_eq!(core.faults(), 0);
        assert_eq!(core.mode(), ServoMode::Standby);
    }

    #[test]
    fn controller_changes_only_in_standby() {
        let config = quiet_sensor_config();
        let mut core = ServoCore::new(&CoreSettings::from_config(&config), false, 0);
        let select = ModeCommand {
            request: ModeRequest::SelectController as u8,
            controller: ControllerKind::P1.code(),
            ..ModeCommand::default()
        };
        core.on_mode_command(&select, 0, &mut |_| {});
        assert_eq!(
            core.step(&at(0), Ok(sensors(&config)), &mut |_| {})
                .state
                .controller,
            ControllerKind::P1.code()
        );
        let (mut core, t0) = enabled(&config);
        let mut ignored = 0;
        core.on_mode_command(&select, t0, &mut |e| {
            if matches!(e, ServoEvent::RequestIgnored { .. }) {
                ignored += 1
            }
        });
        assert_eq!(ignored, 1);
        assert_eq!(
            core.step(&at(t0), Ok(sensors(&config)), &mut |_| {})
                .state
                .controller,
            ControllerKind::Matched.code()
        );
    }
}

#[cfg(test)]
mod stale_sensor {
    use super::*;
    use mbfc_config::Config;

    fn at(t_ns: u64) -> Cycle {
        Cycle {
            now_ns: t_ns,
            period_ns: 1_000_000,
        }
    }

    #[test]
    fn a_frozen_force_reading_is_a_fault_a_noisy_one_is_not() {
        let config = Config::default();
        let mut core = ServoCore::new(&CoreSettings::from_config(&config), true, 0);
        let arm = config.arm.arm();
        let q = arm
            .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
            .unwrap();
        let ms = 1_000_000;
        for k in 0..100u64 {
            let fe = Vector2::new(1e-3 * (k % 7) as f64, 0.0);
            let s = Sensors {
                sampled_ns: k * ms,
                q,
                qd: Vector2::zeros(),
                fe,
                energy_j: f64::NAN,
            };
            core.step(&at(k * ms), Ok(s), &mut |_| {});
        }
        assert_eq!(core.faults(), 0);
        let frozen = Sensors {
            sampled_ns: 0,
            q,
            qd: Vector2::zeros(),
            fe: Vector2::new(0.5, 0.1),
            energy_j: f64::NAN,
        };
        for k in 100..119u64 {
            core.step(&at(k * ms), Ok(frozen), &mut |_| {});
        }
        assert_eq!(core.faults(), 0, "19 ms frozen is still within 20 ms");
        for k in 119..125u64 {
            core.step(&at(k * ms), Ok(frozen), &mut |_| {});
        }
        assert_ne!(core.faults() & fault::SENSOR_STALE, 0);
        assert_eq!(core.mode(), ServoMode::Fault);
    }
}
