//! The supervisor's decisions, free of IPC so they can be tested message by
//! message: the system state machine, liveness, the passivity observer and
//! the limits. Every decision to command the servo comes out as an
//! [`Action`]; the process sends them.

use mbfc_config::{Config, ControllerKind};
use mbfc_control::Vector2;
use mbfc_control::passivity::{PassivityObserver, PortAlignment};
use mbfc_protocol::{
    ModeRequest, OperatorCommand, ServoMode, ServoState, SupervisorStatus, SystemState, alive,
    fault,
};

/// A ModeCommand to send to the servo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Action {
    pub request: ModeRequest,
    pub controller: u8,
}

impl Action {
    fn new(request: ModeRequest) -> Self {
        Action {
            request,
            controller: 0,
        }
    }
}

/// One state change, for the run summary and the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub t_ns: u64,
    pub from: SystemState,
    pub to: SystemState,
    pub reason: String,
}

/// Transitions the core holds until the process takes them.
pub const PENDING_TRANSITIONS: usize = 64;

pub struct SupervisorCore {
    cfg: mbfc_config::SupervisorConfig,
    state: SystemState,
    reason: String,
    /// Transitions not yet taken (logged) by the process: at most
    /// [`PENDING_TRANSITIONS`], the oldest dropped beyond that.
    transitions: std::collections::VecDeque<Transition>,
    transitions_dropped: u64,

    observer: PassivityObserver<2, 2>,
    servo_alive: bool,
    servo_lost_since: Option<u64>,
    last_state_ns: u64,
    /// The newest ServoState; `None` until the servo was first seen.
    last_state: Option<ServoState>,
    enable_sent_ns: Option<u64>,

    master_alive: bool,
    last_force_ns: Option<u64>,
    master_lost_since: Option<u64>,
    logger_alive: bool,
}

impl SupervisorCore {
    pub fn new(config: &Config) -> Self {
        let latency = config.sensor.latency_samples;
        let (fd_align, fe_align) = PortAlignment::for_latency(latency);
        SupervisorCore {
            cfg: config.supervisor.clone(),
            state: SystemState::Init,
            reason: "waiting for the servo".to_string(),
            transitions: std::collections::VecDeque::new(),
            transitions_dropped: 0,
            observer: PassivityObserver::new(config.control.period_s, [fd_align, fe_align]),
            servo_alive: false,
            servo_lost_since: None,
            last_state_ns: 0,
            last_state: None,
            enable_sent_ns: None,
            master_alive: false,
            last_force_ns: None,
            master_lost_since: None,
            logger_alive: false,
        }
    }

    pub fn state(&self) -> SystemState {
        self.state
    }

    pub fn reason(&self) -> &str {
        &self.reason
    }

    /// The transitions since the last call, and how many older ones were
    /// dropped untaken (the queue is bounded: a supervisor runs for days).
    pub fn take_transitions(&mut self) -> (Vec<Transition>, u64) {
        let dropped = std::mem::take(&mut self.transitions_dropped);
        (self.transitions.drain(..).collect(), dropped)
    }

    pub fn passivity_energy(&self) -> f64 {
        self.observer.energy()
    }

    pub fn servo_alive(&self) -> bool {
        self.servo_alive
    }

    pub fn master_alive(&self) -> bool {
        self.master_alive
    }

    /// Whether a master has ever sent a command.
    pub fn master_seen(&self) -> bool {
        self.last_force_ns.is_some()
    }

    pub fn last_state(&self) -> Option<&ServoState> {
        self.last_state.as_ref()
    }

    pub fn set_logger_alive(&mut self, alive: bool) {
        self.logger_alive = alive;
    }

    pub fn logger_alive(&self) -> bool {
        self.logger_alive
    }

    fn go(&mut self, to: SystemState, now_ns: u64, reason: impl Into<String>) {
        let reason = reason.into();
        if to != self.state || reason != self.reason {
            if to != self.state {
                if self.transitions.len() == PENDING_TRANSITIONS {
                    self.transitions.pop_front();
                    self.transitions_dropped += 1;
                }
                self.transitions.push_back(Transition {
                    t_ns: now_ns,
                    from: self.state,
                    to,
                    reason: reason.clone(),
                });
            }
            self.state = to;
            self.reason = reason;
        }
    }

    /// A fault the supervisor detected: tell the servo to safe-stop.
    fn fault(&mut self, now_ns: u64, reason: String, actions: &mut Vec<Action>) {
        if matches!(self.state, SystemState::Fault | SystemState::SafeStop) {
            return;
        }
        self.go(SystemState::Fault, now_ns, reason);
        actions.push(Action::new(ModeRequest::SafeStop));
    }

    pub fn on_force_command(&mut self, now_ns: u64) {
        self.last_force_ns = Some(now_ns);
        self.master_alive = true;
        self.master_lost_since = None;
    }

    /// Each ServoState, in order.
    pub fn on_servo_state(&mut self, st: &ServoState, now_ns: u64) -> Vec<Action> {
        let mut actions = Vec::new();
        self.last_state_ns = now_ns;
        self.servo_alive = true;
        let was_lost = self.servo_lost_since.take().is_some();
        let mode = ServoMode::from_u8(st.mode);
        self.last_state = Some(*st);
        match (self.state, mode) {
            (_, Some(ServoMode::Off)) => {
                self.go(SystemState::Init, now_ns, "the servo shut down");
                return actions;
            }
            (SystemState::Init, Some(ServoMode::Standby)) => {
                self.go(SystemState::Standby, now_ns, "servo up")
            }
            (SystemState::Init, Some(ServoMode::Enabled)) => {
                // Joined a running system (e.g. the supervisor restarted): adopt it.
                self.go(SystemState::Enabled, now_ns, "servo already enabled");
            }
            (SystemState::Init, Some(ServoMode::Fault | ServoMode::SafeStop)) => {
                self.go(
                    SystemState::SafeStop,
                    now_ns,
                    format!("servo stopped: {}", describe(st.faults)),
                );
            }
            (SystemState::Fault, Some(ServoMode::Standby))
                if was_lost || self.reason.starts_with("servo lost") =>
            {
                self.go(SystemState::Standby, now_ns, "servo restarted");
            }
            _ => {}
        }

        if self.state == SystemState::Enabled {
            match mode {
                Some(ServoMode::Fault | ServoMode::SafeStop) => {
                    // The servo stopped on its own (its limits, heartbeat, I/O).
                    self.go(
                        SystemState::Fault,
                        now_ns,
                        format!("servo stopped: {}", describe(st.faults)),
                    );
                }
                Some(ServoMode::Standby) => {
                    let waited = self
                        .enable_sent_ns
                        .map_or(u64::MAX, |t| now_ns.saturating_sub(t));
                    if waited > 200_000_000 {
                        self.go(SystemState::Standby, now_ns, "the servo is in standby");
                    }
                }
                _ => {}
            }
        }
        if self.state == SystemState::Fault
            && matches!(mode, Some(ServoMode::Fault | ServoMode::SafeStop))
        {
            let reason = self.reason.clone();
            self.go(SystemState::SafeStop, now_ns, reason);
        }
        if self.state == SystemState::SafeStop && mode == Some(ServoMode::Standby) {
            self.go(SystemState::Standby, now_ns, "reset");
        }

        if self.state == SystemState::Enabled && mode == Some(ServoMode::Enabled) {
            self.check_limits(st, now_ns, &mut actions);
        }
        actions
    }

    fn check_limits(&mut self, st: &ServoState, now_ns: u64, actions: &mut Vec<Action>) {
        let v = Vector2::new(st.xd[0], st.xd[1]);
        let fd = Vector2::new(st.fd[0], st.fd[1]);
        let fe = Vector2::new(st.fe[0], st.fe[1]);
        let energy = self.observer.observe(&[(fd, v), (-fe, v)]);
        let guarded = ControllerKind::from_code(st.controller)
            .is_some_and(|k| self.cfg.passivity_guards.contains(&k));
        let c = &self.cfg;
        let reason = if guarded && energy < c.passivity_floor_j {
            Some(format!(
                "passivity observer {energy:.3} J < {:.3} J",
                c.passivity_floor_j
            ))
        } else if fe.norm() > c.force_limit_n {
            Some(format!(
                "force {:.1} N > {:.1} N",
                fe.norm(),
                c.force_limit_n
            ))
        } else if st.qd[..2]
            .iter()
            .any(|w| w.abs() > c.joint_speed_limit_rad_s)
        {
            Some(format!(
                "joint speed over {:.2} rad/s",
                c.joint_speed_limit_rad_s
            ))
        } else if st.x[0] < c.workspace_min[0]
            || st.x[1] < c.workspace_min[1]
            || st.x[0] > c.workspace_max[0]
            || st.x[1] > c.workspace_max[1]
        {
            Some(format!(
                "end effector at ({:.3}, {:.3}) m left the workspace",
                st.x[0], st.x[1]
            ))
        } else {
            None
        };
        if let Some(r) = reason {
            self.fault(now_ns, r, actions);
        }
    }

    /// The WaitSet saw no ServoState event within the deadline. The next
    /// [`tick`](Self::tick) judges the loss, and its actions are sent.
    pub fn on_servo_deadline_missed(&mut self) {
        if self.last_state.is_some() && self.servo_lost_since.is_none() {
            // Lost since the last state arrived.
            self.servo_lost_since = Some(self.last_state_ns.max(1));
        }
        self.servo_alive = false;
    }

    pub fn on_operator(&mut self, cmd: &OperatorCommand, now_ns: u64) -> Vec<Action> {
        let mut actions = Vec::new();
        let Some(request) = ModeRequest::from_u8(cmd.request) else {
            return actions;
        };
        match (request, self.state) {
            (ModeRequest::Enable, SystemState::Standby) if self.servo_alive => {
                self.observer.reset();
                self.enable_sent_ns = Some(now_ns);
                self.go(SystemState::Enabled, now_ns, "enabled by the operator");
                actions.push(Action::new(ModeRequest::Enable));
            }
            (ModeRequest::Disable, SystemState::Enabled | SystemState::Standby) => {
                self.go(SystemState::Standby, now_ns, "disabled by the operator");
                actions.push(Action::new(ModeRequest::Disable));
            }
            (ModeRequest::SafeStop, _) => {
                self.fault(
                    now_ns,
                    "safe stop by the operator".to_string(),
                    &mut actions,
                );
            }
            (ModeRequest::ResetFault, SystemState::Fault | SystemState::SafeStop) => {
                actions.push(Action::new(ModeRequest::ResetFault));
            }
            (ModeRequest::SelectController, SystemState::Standby) => {
                actions.push(Action {
                    request: ModeRequest::SelectController,
                    controller: cmd.controller,
                });
            }
            _ => {}
        }
        actions
    }

    /// Periodic checks: staleness of the servo's and master's traffic.
    pub fn tick(&mut self, now_ns: u64) -> Vec<Action> {
        let mut actions = Vec::new();
        let ms = |v: f64| (v * 1e6) as u64;
        if let Some(since) = self.servo_lost_since
            && now_ns.saturating_sub(since) > ms(self.cfg.servo_lost_fault_ms)
            && !matches!(
                self.state,
                SystemState::Fault | SystemState::SafeStop | SystemState::Init
            )
        {
            self.go(SystemState::Fault, now_ns, "servo lost");
        }
        if let Some(last) = self.last_force_ns
            && now_ns.saturating_sub(last) > ms(self.cfg.master_lost_ms)
        {
            if self.master_alive {
                self.master_alive = false;
                self.master_lost_since = Some(last + ms(self.cfg.master_lost_ms));
            }
            if self.state == SystemState::Enabled
                && self.master_lost_since.is_some_and(|t| {
                    now_ns.saturating_sub(t) >= ms(self.cfg.master_lost_disable_ms)
                })
            {
                self.go(
                    SystemState::Standby,
                    now_ns,
                    "master lost: disabled; enable again when it is back",
                );
                actions.push(Action::new(ModeRequest::Disable));
            }
        }
        actions
    }

    pub fn status(&self, seq: u64, now_ns: u64) -> SupervisorStatus {
        let mut s = SupervisorStatus {
            seq,
            t_ns: now_ns,
            passivity_energy_j: self.observer.energy(),
            state: self.state as u8,
            alive: (if self.servo_alive { alive::SERVO } else { 0 })
                | (if self.master_alive { alive::MASTER } else { 0 })
                | (if self.logger_alive { alive::LOGGER } else { 0 }),
            ..SupervisorStatus::default()
        };
        let reason =
            if self.last_state.is_some() && !self.servo_alive && self.state != SystemState::Init {
                format!("servo lost; {}", self.reason)
            } else if self.state == SystemState::Enabled
                && !self.master_alive
                && self.last_force_ns.is_some()
            {
                format!("master lost; {}", self.reason)
            } else {
                self.reason.clone()
            };
        s.set_reason(&reason);
        s
    }
}

fn describe(bits: u32) -> String {
    let names: Vec<&str> = fault::describe(bits).collect();
    if names.is_empty() {
        "no fault bits".to_string()
    } else {
        names.join(", ")
    }
}
