//! The supervisor's decisions, free of IPC so they can be tested message by
//! message: the system state machine, liveness, the passivity observer and
//! the limits. Every decision to command the servo comes out as an
//! [`Action`]; the process sends them.

use mbfc_config::{Config, ControllerKind};
use mbfc_control::Vector3;
use mbfc_control::passivity::{PassivityObserver, PortAlignment};
use mbfc_protocol::{
    ModeRequest, OperatorCommand, ServoMode, ServoState, SupervisorStatus, SystemState, alive,
    fault,
};

fn ns_of_ms(ms: f64) -> u64 {
    (ms * 1e6).max(0.0) as u64
}

/// The limits the supervisor checks on every state of an enabled servo.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// The passivity observer's energy floor, J (negative)…
    pub passivity_floor_j: f64,
    /// …enforced for these controllers (indexed by [`ControllerKind`] as u8);
    /// for the others the energy is reported only.
    pub passivity_guards: [bool; 4],
    pub force_limit_n: f64,
    pub joint_speed_limit_rad_s: f64,
    /// The box the end effector must stay in, m (base frame; a planar
    /// arm's z is 0).
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
}

/// What [`SupervisorCore`] decides with, from `supervisor.*` (and the
/// servo's period and the sensor's latency, for the observer).
#[derive(Debug, Clone, PartialEq)]
pub struct CoreSettings {
    /// Lost this long: a fault.
    pub servo_lost_fault_ns: u64,
    /// No ForceCommand for this long: master lost…
    pub master_lost_ns: u64,
    /// …and disabled this much later.
    pub master_lost_disable_ns: u64,
    /// After an enable, a servo still in Standby this long returns the system to Standby.
    pub enable_grace_ns: u64,
    pub limits: Limits,
    /// The passivity observer integrates at the servo's period…
    pub observer_period_s: f64,
    /// …with its ports aligned for this sensor latency (samples).
    pub sensor_latency: usize,
}

impl CoreSettings {
    pub fn from_config(c: &Config) -> Self {
        let s = &c.supervisor;
        CoreSettings {
            servo_lost_fault_ns: ns_of_ms(s.servo_lost_fault_ms),
            master_lost_ns: ns_of_ms(s.master_lost_ms),
            master_lost_disable_ns: ns_of_ms(s.master_lost_disable_ms),
            enable_grace_ns: 200_000_000,
            limits: Limits {
                passivity_floor_j: s.passivity_floor_j,
                passivity_guards: ControllerKind::ALL.map(|k| s.passivity_guards.contains(&k)),
                force_limit_n: s.force_limit_n,
                joint_speed_limit_rad_s: s.joint_speed_limit_rad_s,
                workspace_min: s.workspace_min,
                workspace_max: s.workspace_max,
            },
            observer_period_s: c.control.period_s,
            sensor_latency: c.sensor.latency_samples,
        }
    }
}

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
    cfg: CoreSettings,
    state: SystemState,
    reason: String,
    /// Transitions not yet taken (logged) by the process: at most
    /// [`PENDING_TRANSITIONS`], the oldest dropped beyond that.
    transitions: std::collections::VecDeque<Transition>,
    transitions_dropped: u64,

    /// Over the task's three coordinates: a planar task's z is 0, so it adds nothing.
    observer: PassivityObserver<2, 3>,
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
    pub fn new(settings: &CoreSettings) -> Self {
        let (fd_align, fe_align) = PortAlignment::for_latency(settings.sensor_latency);
        SupervisorCore {
            cfg: settings.clone(),
            state: SystemState::Init,
            reason: "waiting for the servo".to_string(),
            transitions: std::collections::VecDeque::new(),
            transitions_dropped: 0,
            observer: PassivityObserver::new(settings.observer_period_s, [fd_align, fe_align]),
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
                    if waited > self.cfg.enable_grace_ns {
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
        let v = Vector3::from(st.xd);
        let fd = Vector3::from(st.fd);
        let fe = Vector3::from(st.fe);
        let energy = self.observer.observe(&[(fd, v), (-fe, v)]);
        let c = &self.cfg.limits;
        let guarded = ControllerKind::from_code(st.controller)
            .is_some_and(|k| c.passivity_guards[k as usize]);
        let reason = if st.faults & fault::CHANNEL_ENERGY != 0 {
            // The servo already refuses the link's commands (Fd ramps down);
            // the robot is stopped here, naming why.
            Some(format!(
                "link faulted (channel-energy): {} energy claims of the remote master refused",
                st.energy_claims_refused
            ))
        } else if guarded && energy < c.passivity_floor_j {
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
        } else if st
            .qd
            .iter()
            // Every slot: the ones past `dof` are zero.
            .any(|w| w.abs() > c.joint_speed_limit_rad_s)
        {
            Some(format!(
                "joint speed over {:.2} rad/s",
                c.joint_speed_limit_rad_s
            ))
        } else if (0..3).any(|i| st.x[i] < c.workspace_min[i] || st.x[i] > c.workspace_max[i]) {
            Some(format!(
                "end effector at ({:.3}, {:.3}, {:.3}) m left the workspace",
                st.x[0], st.x[1], st.x[2]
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
        let (lost_fault_ns, master_lost_ns, disable_ns) = (
            self.cfg.servo_lost_fault_ns,
            self.cfg.master_lost_ns,
            self.cfg.master_lost_disable_ns,
        );
        if let Some(since) = self.servo_lost_since
            && now_ns.saturating_sub(since) > lost_fault_ns
            && !matches!(
                self.state,
                SystemState::Fault | SystemState::SafeStop | SystemState::Init
            )
        {
            self.go(SystemState::Fault, now_ns, "servo lost");
        }
        if let Some(last) = self.last_force_ns
            && now_ns.saturating_sub(last) > master_lost_ns
        {
            if self.master_alive {
                self.master_alive = false;
                self.master_lost_since = Some(last + master_lost_ns);
            }
            if self.state == SystemState::Enabled
                && self
                    .master_lost_since
                    .is_some_and(|t| now_ns.saturating_sub(t) >= disable_ns)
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

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_protocol::alive;

    const MS: u64 = 1_000_000;

    fn config() -> Config {
        Config::default()
    }

    /// A servo at rest in the middle of the workspace, matched controller.
    fn servo(mode: ServoMode) -> ServoState {
        ServoState {
            mode: mode as u8,
            controller: ControllerKind::Matched.code(),
            x: [0.25, 0.40, 0.0],
            ..ServoState::default()
        }
    }

    fn operator(request: ModeRequest) -> OperatorCommand {
        OperatorCommand {
            request: request as u8,
            ..OperatorCommand::default()
        }
    }

    fn requests(actions: &[Action]) -> Vec<ModeRequest> {
        actions.iter().map(|a| a.request).collect()
    }

    /// Supervisor, servo and master at 1 kHz from t = 1 s; `t` is the time
    /// of the last message.
    struct System {
        core: SupervisorCore,
        t: u64,
    }

    impl System {
        fn new(config: &Config) -> System {
            System {
                core: SupervisorCore::new(&CoreSettings::from_config(config)),
                t: 1000 * MS,
            }
        }

        /// One millisecond: a ServoState in `mode` (and a ForceCommand when
        /// `master`), then the periodic tick.
        fn ms(&mut self, st: &ServoState, master: bool) -> Vec<Action> {
            self.t += MS;
            let mut actions = self.core.on_servo_state(st, self.t);
            if master {
                self.core.on_force_command(self.t);
            }
            actions.extend(self.core.tick(self.t));
            actions
        }

        fn run(&mut self, n: u64, st: &ServoState, master: bool) -> Vec<Action> {
            (0..n).flat_map(|_| self.ms(st, master)).collect()
        }

        fn operator(&mut self, request: ModeRequest) -> Vec<Action> {
            self.core.on_operator(&operator(request), self.t)
        }

        /// Up, enabled by the operator, servo confirming, master commanding.
        fn enabled(config: &Config) -> System {
            let mut s = System::new(config);
            s.ms(&servo(ServoMode::Standby), false);
            assert_eq!(
                requests(&s.operator(ModeRequest::Enable)),
                [ModeRequest::Enable]
            );
            s.run(10, &servo(ServoMode::Enabled), true);
            assert_eq!(s.core.state(), SystemState::Enabled);
            s
        }
    }

    #[test]
    fn init_standby_enabled_standby_by_the_operator() {
        let c = config();
        let mut s = System::new(&c);
        assert_eq!(s.core.state(), SystemState::Init);
        assert!(
            s.operator(ModeRequest::Enable).is_empty(),
            "no enable before the servo is up"
        );
        s.ms(&servo(ServoMode::Standby), false);
        assert_eq!(s.core.state(), SystemState::Standby);
        assert_eq!(s.core.reason(), "servo up");
        let enable = s.operator(ModeRequest::Enable);
        assert_eq!(requests(&enable), [ModeRequest::Enable]);
        assert_eq!(s.core.state(), SystemState::Enabled);
        // The servo takes a few cycles to follow: no fallback to Standby meanwhile.
        s.run(50, &servo(ServoMode::Standby), true);
        assert_eq!(s.core.state(), SystemState::Enabled);
        s.run(100, &servo(ServoMode::Enabled), true);
        assert_eq!(s.core.state(), SystemState::Enabled);
        assert_eq!(
            requests(&s.operator(ModeRequest::Disable)),
            [ModeRequest::Disable]
        );
        assert_eq!(s.core.state(), SystemState::Standby);
        let (transitions, _) = s.core.take_transitions();
        let path: Vec<_> = transitions.iter().map(|t| (t.from, t.to)).collect();
        assert_eq!(
            path,
            [
                (SystemState::Init, SystemState::Standby),
                (SystemState::Standby, SystemState::Enabled),
                (SystemState::Enabled, SystemState::Standby),
            ]
        );
    }

    #[test]
    fn a_servo_that_stays_in_standby_after_an_enable_returns_the_system_to_standby() {
        let c = config();
        let mut s = System::new(&c);
        s.ms(&servo(ServoMode::Standby), false);
        s.operator(ModeRequest::Enable);
        s.run(200, &servo(ServoMode::Standby), true);
        assert_eq!(s.core.state(), SystemState::Enabled, "200 ms is its grace");
        s.run(2, &servo(ServoMode::Standby), true);
        assert_eq!(s.core.state(), SystemState::Standby);
        assert_eq!(s.core.reason(), "the servo is in standby");
    }

    #[test]
    fn joining_a_running_servo_adopts_its_mode() {
        let c = config();
        let mut s = System::new(&c);
        s.ms(&servo(ServoMode::Enabled), true);
        assert_eq!(s.core.state(), SystemState::Enabled);
        assert_eq!(s.core.reason(), "servo already enabled");

        let mut s = System::new(&c);
        let mut stopped = servo(ServoMode::SafeStop);
        stopped.faults = fault::HEARTBEAT_LOST;
        s.ms(&stopped, false);
        assert_eq!(s.core.state(), SystemState::SafeStop);
        assert_eq!(s.core.reason(), "servo stopped: heartbeat-lost");
    }

    #[test]
    fn a_servo_that_stops_by_itself_is_a_fault_then_a_safe_stop_and_reset_returns_to_standby() {
        let c = config();
        let mut s = System::enabled(&c);
        let mut stopped = servo(ServoMode::Fault);
        stopped.faults = fault::FORCE_LIMIT | fault::SENSOR_STALE;
        let actions = s.ms(&stopped, true);
        assert!(actions.is_empty(), "the servo stopped already: {actions:?}");
        let (transitions, _) = s.core.take_transitions();
        let tail: Vec<_> = transitions[2..]
            .iter()
            .map(|t| (t.to, t.reason.as_str()))
            .collect();
        assert_eq!(
            tail,
            [
                (
                    SystemState::Fault,
                    "servo stopped: force-limit, sensor-stale"
                ),
                (
                    SystemState::SafeStop,
                    "servo stopped: force-limit, sensor-stale"
                ),
            ]
        );
        // Enable is refused until a reset; the reset goes to the servo, and
        // the system follows when the servo confirms it.
        assert!(s.operator(ModeRequest::Enable).is_empty());
        assert_eq!(s.core.state(), SystemState::SafeStop);
        assert_eq!(
            requests(&s.operator(ModeRequest::ResetFault)),
            [ModeRequest::ResetFault]
        );
        s.run(3, &stopped, true);
        assert_eq!(s.core.state(), SystemState::SafeStop);
        s.ms(&servo(ServoMode::Standby), true);
        assert_eq!(s.core.state(), SystemState::Standby);
        assert_eq!(s.core.reason(), "reset");
        assert_eq!(
            requests(&s.operator(ModeRequest::Enable)),
            [ModeRequest::Enable]
        );
    }

    #[test]
    fn operator_safe_stop_is_sent_once_from_any_state() {
        let c = config();
        for standby in [true, false] {
            let mut s = if standby {
                let mut s = System::new(&c);
                s.ms(&servo(ServoMode::Standby), false);
                s
            } else {
                System::enabled(&c)
            };
            assert_eq!(
                requests(&s.operator(ModeRequest::SafeStop)),
                [ModeRequest::SafeStop]
            );
            assert_eq!(s.core.state(), SystemState::Fault);
            assert_eq!(s.core.reason(), "safe stop by the operator");
            assert!(
                s.operator(ModeRequest::SafeStop).is_empty(),
                "already stopping"
            );
            s.ms(&servo(ServoMode::SafeStop), false);
            assert_eq!(s.core.state(), SystemState::SafeStop);
        }
    }

    #[test]
    fn a_controller_is_selected_only_in_standby() {
        let c = config();
        let select = |s: &mut System| {
            s.core.on_operator(
                &OperatorCommand {
                    request: ModeRequest::SelectController as u8,
                    controller: ControllerKind::P2.code(),
                    ..OperatorCommand::default()
                },
                s.t,
            )
        };
        let mut s = System::new(&c);
        s.ms(&servo(ServoMode::Standby), false);
        assert_eq!(
            select(&mut s),
            [Action {
                request: ModeRequest::SelectController,
                controller: ControllerKind::P2.code()
            }]
        );
        let mut s = System::enabled(&c);
        assert!(select(&mut s).is_empty());
    }

    #[test]
    fn the_servo_shutting_down_returns_the_system_to_init() {
        let c = config();
        let mut s = System::enabled(&c);
        s.ms(&servo(ServoMode::Off), false);
        assert_eq!(s.core.state(), SystemState::Init);
        assert_eq!(s.core.reason(), "the servo shut down");
        assert!(s.operator(ModeRequest::Enable).is_empty());
    }

    #[test]
    fn servo_lost_is_an_alarm_first_then_a_fault_and_a_restarted_servo_returns_to_standby() {
        let c = config();
        let fault_after = (c.supervisor.servo_lost_fault_ms * 1e6) as u64;
        let mut s = System::enabled(&c);
        let last = s.t;
        // The WaitSet's deadline (servo_lost_ms) passes.
        s.t += (c.supervisor.servo_lost_ms * 1e6) as u64 + MS;
        s.core.on_servo_deadline_missed();
        assert!(!s.core.servo_alive());
        let status = s.core.status(1, s.t);
        assert_eq!(status.alive & alive::SERVO, 0);
        assert!(
            status.reason().starts_with("servo lost; "),
            "{}",
            status.reason()
        );
        // Lost, but not yet for servo_lost_fault_ms: still Enabled.
        s.t = last + fault_after;
        assert!(s.core.tick(s.t).is_empty());
        assert_eq!(s.core.state(), SystemState::Enabled);
        s.t += MS;
        s.core.tick(s.t);
        assert_eq!(s.core.state(), SystemState::Fault);
        assert_eq!(s.core.reason(), "servo lost");
        // A new servo comes up in Standby: the system follows, ready to enable.
        s.ms(&servo(ServoMode::Standby), true);
        assert_eq!(s.core.state(), SystemState::Standby);
        assert_eq!(s.core.reason(), "servo restarted");
        assert!(s.core.servo_alive());
        assert_ne!(s.core.status(2, s.t).alive & alive::SERVO, 0);
    }

    #[test]
    fn a_servo_back_before_the_fault_deadline_keeps_the_system_enabled() {
        let c = config();
        let mut s = System::enabled(&c);
        s.t += 20 * MS;
        s.core.on_servo_deadline_missed();
        s.core.tick(s.t);
        s.run(200, &servo(ServoMode::Enabled), true);
        assert_eq!(s.core.state(), SystemState::Enabled);
        assert!(s.core.servo_alive());
        assert_eq!(s.core.status(1, s.t).reason(), "enabled by the operator");
    }

    #[test]
    fn master_lost_disables_after_its_delay_and_a_returning_master_needs_an_enable() {
        let c = config();
        let lost_ms = c.supervisor.master_lost_ms as u64;
        let disable_ms = c.supervisor.master_lost_disable_ms as u64;
        let mut s = System::enabled(&c);
        let enabled = servo(ServoMode::Enabled);
        // The master stops; the servo keeps going.
        let actions = s.run(lost_ms, &enabled, false);
        assert!(actions.is_empty());
        assert!(s.core.master_alive(), "{lost_ms} ms is not yet lost");
        s.ms(&enabled, false);
        assert!(!s.core.master_alive());
        assert_eq!(s.core.state(), SystemState::Enabled, "an alarm first");
        assert!(
            s.core.status(1, s.t).reason().starts_with("master lost; "),
            "{}",
            s.core.status(1, s.t).reason()
        );
        // Lost since lost_ms after its last command; disabled disable_ms later.
        let actions = s.run(disable_ms - 2, &enabled, false);
        assert!(actions.is_empty(), "{actions:?}");
        assert_eq!(s.core.state(), SystemState::Enabled);
        let actions = s.run(2, &enabled, false);
        assert_eq!(requests(&actions), [ModeRequest::Disable]);
        assert_eq!(s.core.state(), SystemState::Standby);
        assert!(s.core.reason().starts_with("master lost: disabled"));
        // Back: alive again, but nothing enables by itself.
        let actions = s.run(100, &servo(ServoMode::Standby), true);
        assert!(actions.is_empty());
        assert!(s.core.master_alive());
        assert_eq!(s.core.state(), SystemState::Standby);
    }

    #[test]
    fn master_lost_in_standby_is_only_an_alarm() {
        let c = config();
        let mut s = System::new(&c);
        s.run(10, &servo(ServoMode::Standby), true);
        let actions = s.run(500, &servo(ServoMode::Standby), false);
        assert!(actions.is_empty());
        assert!(!s.core.master_alive() && s.core.master_seen());
        assert_eq!(s.core.state(), SystemState::Standby);
        // A master never seen is not lost.
        let mut s = System::new(&c);
        s.run(500, &servo(ServoMode::Standby), false);
        assert!(!s.core.master_seen());
        assert_eq!(s.core.status(1, s.t).reason(), "servo up");
    }

    /// States in which the environment pushes back on a robot moving into
    /// it harder than the operator pushes: the robot generates energy.
    fn generating(controller: ControllerKind) -> ServoState {
        ServoState {
            controller: controller.code(),
            xd: [-0.5, 0.0, 0.0],
            fe: [-10.0, 0.0, 0.0],
            fd: [0.0; 3],
            ..servo(ServoMode::Enabled)
        }
    }

    #[test]
    fn the_passivity_observer_trips_a_guarded_controller() {
        let c = config();
        let per_state = 10.0 * 0.5 * c.control.period_s;
        let floor = c.supervisor.passivity_floor_j;
        let mut s = System::enabled(&c);
        let mut tripped_at = None;
        for k in 0..100 {
            let actions = s.ms(&generating(ControllerKind::Matched), true);
            if !actions.is_empty() {
                assert_eq!(requests(&actions), [ModeRequest::SafeStop]);
                tripped_at = Some(k);
                break;
            }
        }
        let k = tripped_at.expect("the observer trips");
        // −5 mJ a state once the aligned samples are through the delay lines.
        let expected = (-floor / per_state) as usize;
        assert!(
            (expected..expected + 6).contains(&k),
            "tripped after {k} states, expected about {expected}"
        );
        assert!(s.core.passivity_energy() < floor);
        assert_eq!(s.core.state(), SystemState::Fault);
        assert!(
            s.core.reason().starts_with("passivity observer"),
            "{}",
            s.core.reason()
        );
    }

    #[test]
    fn the_passivity_observer_only_reports_an_unguarded_controller() {
        let c = config();
        let mut s = System::enabled(&c);
        let actions = s.run(200, &generating(ControllerKind::P1), true);
        assert!(actions.is_empty(), "{actions:?}");
        assert_eq!(s.core.state(), SystemState::Enabled);
        assert!(
            s.core.passivity_energy() < 10.0 * c.supervisor.passivity_floor_j,
            "the energy is still observed: {}",
            s.core.passivity_energy()
        );
    }

    #[test]
    fn an_enable_starts_the_observer_afresh() {
        let c = config();
        let mut s = System::enabled(&c);
        s.run(8, &generating(ControllerKind::Matched), true);
        assert!(s.core.passivity_energy() < 0.0);
        s.operator(ModeRequest::Disable);
        s.ms(&servo(ServoMode::Standby), true);
        s.operator(ModeRequest::Enable);
        assert_eq!(s.core.passivity_energy(), 0.0);
    }

    #[test]
    fn each_limit_faults_and_safe_stops_once() {
        let c = config();
        let l = &c.supervisor;
        let enabled = servo(ServoMode::Enabled);
        let over = [
            (
                ServoState {
                    fe: [l.force_limit_n + 1.0, 0.0, 0.0],
                    ..enabled
                },
                "force ",
            ),
            (
                ServoState {
                    qd: [
                        0.0,
                        -(l.joint_speed_limit_rad_s + 0.1),
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                    ],
                    ..enabled
                },
                "joint speed",
            ),
            (
                ServoState {
                    x: [l.workspace_min[0] - 0.01, 0.4, 0.0],
                    ..enabled
                },
                "left the workspace",
            ),
            (
                ServoState {
                    x: [0.25, l.workspace_max[1] + 0.01, 0.0],
                    ..enabled
                },
                "left the workspace",
            ),
            (
                ServoState {
                    faults: fault::CHANNEL_ENERGY,
                    energy_claims_refused: 3,
                    ..enabled
                },
                "channel-energy",
            ),
        ];
        for (st, reason) in over {
            let mut s = System::enabled(&c);
            let actions = s.ms(&st, true);
            assert_eq!(requests(&actions), [ModeRequest::SafeStop], "{reason}");
            assert_eq!(s.core.state(), SystemState::Fault);
            assert!(s.core.reason().contains(reason), "{}", s.core.reason());
            // Still over the limit, but the stop was sent once.
            assert!(s.ms(&st, true).is_empty());
        }
        // Just inside every limit: nothing.
        let inside = ServoState {
            fe: [l.force_limit_n - 0.1, 0.0, 0.0],
            qd: [
                l.joint_speed_limit_rad_s - 0.01,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            x: [l.workspace_max[0] - 0.01, l.workspace_min[1] + 0.01, 0.0],
            ..enabled
        };
        let mut s = System::enabled(&c);
        // Zero velocity in task space: no energy through the ports.
        assert!(s.run(100, &inside, true).is_empty());
        assert_eq!(s.core.state(), SystemState::Enabled);
        // Limits are the enabled servo's: in Standby they are not checked.
        let mut s = System::new(&c);
        s.ms(&servo(ServoMode::Standby), false);
        assert!(
            s.run(
                10,
                &ServoState {
                    mode: ServoMode::Standby as u8,
                    ..over_force(&c)
                },
                false
            )
            .is_empty()
        );
        assert_eq!(s.core.state(), SystemState::Standby);
    }

    fn over_force(c: &Config) -> ServoState {
        ServoState {
            fe: [c.supervisor.force_limit_n * 2.0, 0.0, 0.0],
            ..servo(ServoMode::Enabled)
        }
    }
}
