//! The servo's policy, free of I/O and IPC so it can be tested cycle by
//! cycle: modes, command freshness and validation, heartbeat, limits, the
//! controller. `step` allocates nothing.

use mbfc_config::{Config, ControllerKind};
use mbfc_control::{ForceController, ForceInput, PlanarArm2, Vector2};
use mbfc_io::{Actuation, IoFault, Sensors};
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

/// The limits and timeouts of the fault policy, in the units the loop uses.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Policy {
    stale_ns: u64,
    ramp_ns: u64,
    heartbeat_ns: u64,
    max_command_force: f64,
    force_limit: f64,
    joint_speed_limit: f64,
    damping: f64,
    safe_stop_ns: u64,
}

pub struct ServoCore<'c> {
    config: &'c Config,
    policy: Policy,
    arm: PlanarArm2,
    controllers: [ArmController; 4],
    active: ControllerKind,
    standalone: bool,
    mode: ServoMode,
    faults: u32,
    mode_since_ns: u64,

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
}

/// What one cycle decided.
pub struct CycleOutput {
    pub actuation: Actuation<2, 2>,
    pub state: ServoState,
}

impl<'c> ServoCore<'c> {
    /// A servo in Standby (or, standalone, about to enable itself).
    pub fn new(config: &'c Config, standalone: bool, now_ns: u64) -> Self {
        let s = &config.servo;
        let ms = |v: f64| (v * 1e6) as u64;
        ServoCore {
            config,
            policy: Policy {
                stale_ns: ms(s.command_stale_ms),
                ramp_ns: ms(s.command_ramp_ms),
                heartbeat_ns: ms(s.heartbeat_timeout_ms),
                max_command_force: s.max_command_force_n,
                force_limit: s.force_limit_n,
                joint_speed_limit: s.joint_speed_limit_rad_s,
                damping: s.safe_stop_damping,
                safe_stop_ns: ms(s.safe_stop_ms),
            },
            arm: config.arm.arm(),
            controllers: ControllerKind::ALL.map(|k| ArmController::from_config(config, k)),
            active: config.control.controller,
            standalone,
            mode: ServoMode::Standby,
            faults: 0,
            mode_since_ns: now_ns,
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
                <= self.policy.max_command_force;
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
            let s = &self.config.servo;
            let mut fd = Vector2::from(s.standalone_fd);
            for step in &s.standalone_fd_script {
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
                self.stale_since_ns = now_ns;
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
        now_ns: u64,
        sensors: Result<Sensors<2, 2>, IoFault>,
        events: &mut impl FnMut(ServoEvent),
    ) -> CycleOutput {
        if self.standalone && self.mode == ServoMode::Standby && self.faults == 0 {
            self.set_mode(ServoMode::Enabled, now_ns, events);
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
            if s.fe.norm() > self.policy.force_limit {
                self.trip(fault::FORCE_LIMIT, ServoMode::Fault, now_ns, events);
            }
            if s.qd.iter().any(|w| w.abs() > self.policy.joint_speed_limit) {
                self.trip(fault::JOINT_SPEED, ServoMode::Fault, now_ns, events);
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
