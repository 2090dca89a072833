//! The view `mbfc run` and `mbfc ctl` have of a live system: they subscribe
//! like any other process, and speak to the supervisor as an operator.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
use mbfc_protocol::{
    ForceCommand, ModeRequest, OperatorCommand, ServoMode, ServoState, SupervisorStatus,
    SystemState, TimingReport,
};
use mbfc_scenario::TraceSample;

use crate::SystemError;

pub struct Counts {
    pub states: usize,
    pub force_commands: usize,
}

pub struct Monitor {
    _node: Node<ipc::Service>,
    states: Subscriber<ipc::Service, ServoState, ()>,
    status: Subscriber<ipc::Service, SupervisorStatus, ()>,
    forces: Subscriber<ipc::Service, ForceCommand, ()>,
    timing: Subscriber<ipc::Service, TimingReport, ()>,
    operator: Publisher<ipc::Service, OperatorCommand, ()>,
    operator_seq: u64,
    missing: u64,
    last_timing: Option<TimingReport>,
    /// Index in `all_states` of the first enabled state.
    enabled_from: Option<usize>,
    transitions: Vec<(f64, SystemState, SystemState, String)>,
    /// Every status, and every ForceCommand, for fault judgments.
    pub statuses: Vec<SupervisorStatus>,
    pub force_commands: Vec<ForceCommand>,
    /// Every ServoState, not only those after enable.
    pub all_states: Vec<ServoState>,
}

/// An iceoryx2 failure of the monitor while doing `what`.
fn err<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> SystemError {
    move |e| SystemError::ipc(format!("{what} for the monitor"), e)
}

impl Monitor {
    /// Subscribe to a domain's topics, and be ready to speak as its operator.
    pub fn new(domain: &str) -> Result<Monitor, SystemError> {
        let cfg = proto::ipc_config(domain).map_err(err("configure the domain"))?;
        let node = proto::create_node(&cfg, "mbfc-run").map_err(err("create a node"))?;
        let states = proto::open_topic::<ServoState>(&node, &proto::SERVO_STATE)
            .map_err(err("open a port"))?
            .subscriber_builder()
            .buffer_size(proto::SERVO_STATE.qos.buffer)
            .create()
            .map_err(err("open a port"))?;
        let status = proto::open_topic::<SupervisorStatus>(&node, &proto::SUPERVISOR_STATUS)
            .map_err(err("open a port"))?
            .subscriber_builder()
            .buffer_size(proto::SUPERVISOR_STATUS.qos.buffer)
            .create()
            .map_err(err("open a port"))?;
        let forces = proto::open_topic::<ForceCommand>(&node, &proto::FORCE_COMMAND)
            .map_err(err("open a port"))?
            .subscriber_builder()
            .buffer_size(64)
            .create()
            .map_err(err("open a port"))?;
        let timing = proto::open_topic::<TimingReport>(&node, &proto::SERVO_TIMING)
            .map_err(err("open a port"))?
            .subscriber_builder()
            .create()
            .map_err(err("open a port"))?;
        let operator = proto::open_topic::<OperatorCommand>(&node, &proto::OPERATOR_COMMAND)
            .map_err(err("open a port"))?
            .publisher_builder()
            .create()
            .map_err(err("open a port"))?;
        Ok(Monitor {
            _node: node,
            states,
            status,
            forces,
            timing,
            operator,
            operator_seq: 0,
            missing: 0,
            last_timing: None,
            enabled_from: None,
            transitions: Vec::new(),
            statuses: Vec::new(),
            force_commands: Vec::new(),
            all_states: Vec::with_capacity(16_384),
        })
    }

    /// Take everything queued.
    pub fn poll(&mut self) -> Counts {
        while let Ok(Some(s)) = self.states.receive() {
            let st = *s;
            if let Some(prev) = self.all_states.last().map(|p| p.seq)
                && st.seq > prev + 1
            {
                self.missing += st.seq - prev - 1;
            }
            if self.enabled_from.is_none() && st.mode == ServoMode::Enabled as u8 {
                self.enabled_from = Some(self.all_states.len());
            }
            self.all_states.push(st);
        }
        while let Ok(Some(s)) = self.status.receive() {
            let new = *s;
            let t0 = self.statuses.first().map_or(new.t_ns, |f| f.t_ns);
            let prev = self.statuses.last().map(|p| p.state);
            if prev != Some(new.state)
                && let (Some(from), Some(to)) = (
                    prev.and_then(SystemState::from_u8)
                        .or(Some(SystemState::Init)),
                    SystemState::from_u8(new.state),
                )
                && (prev.is_some() || to != SystemState::Init)
            {
                self.transitions.push((
                    (new.t_ns - t0) as f64 * 1e-9,
                    from,
                    to,
                    new.reason().to_string(),
                ));
            }
            self.statuses.push(new);
        }
        while let Ok(Some(f)) = self.forces.receive() {
            self.force_commands.push(*f);
        }
        while let Ok(Some(t)) = self.timing.receive() {
            self.last_timing = Some(*t);
        }
        Counts {
            states: self.all_states.len(),
            force_commands: self.force_commands.len(),
        }
    }

    pub fn system_state(&self) -> Option<SystemState> {
        self.statuses
            .last()
            .and_then(|s| SystemState::from_u8(s.state))
    }

    /// The newest SupervisorStatus.
    pub fn last_status(&self) -> Option<&SupervisorStatus> {
        self.statuses.last()
    }

    /// Poll for `d`.
    pub fn watch(&mut self, d: std::time::Duration) {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < d {
            self.poll();
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    /// Poll until the supervisor reports `want` (its status then), or
    /// fail after `timeout` naming the state it is in.
    pub fn wait_for(
        &mut self,
        want: SystemState,
        timeout: std::time::Duration,
    ) -> Result<SupervisorStatus, SystemError> {
        let t0 = std::time::Instant::now();
        loop {
            self.poll();
            if let Some(s) = self.last_status().filter(|s| s.state == want as u8) {
                return Ok(*s);
            }
            if t0.elapsed() > timeout {
                return Err(SystemError::StateTimeout {
                    want: want.name(),
                    state: self.system_state().map_or("?", |s| s.name()).to_string(),
                    reason: self.reason(),
                });
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    /// The reason the supervisor gives for its state.
    pub fn reason(&self) -> String {
        self.statuses
            .last()
            .map(|s| s.reason().to_string())
            .unwrap_or_default()
    }

    pub fn operator(&mut self, request: ModeRequest, controller: u8) {
        self.operator_seq += 1;
        let _ = self.operator.send_copy(OperatorCommand {
            seq: self.operator_seq,
            t_ns: mbfc_rt::now_ns(),
            request: request as u8,
            controller,
        });
    }

    pub fn states_received(&self) -> usize {
        self.all_states.len()
    }

    pub fn states_missing(&self) -> u64 {
        self.missing
    }

    /// The newest ServoState.
    pub fn last_state(&self) -> Option<&ServoState> {
        self.all_states.last()
    }

    /// ForceCommands the servo has rejected so far (its own count).
    pub fn commands_rejected(&self) -> u64 {
        self.last_state().map_or(0, |s| s.commands_rejected)
    }

    pub fn transitions(&self) -> &[(f64, SystemState, SystemState, String)] {
        &self.transitions
    }

    /// States since the first enabled one.
    fn since_enabled(&self) -> &[ServoState] {
        self.enabled_from.map_or(&[], |i| &self.all_states[i..])
    }

    /// The run as the experiment's trace: time from the first enabled state,
    /// while enabled.
    pub fn trace(&self) -> Vec<TraceSample> {
        let Some(t0) = self.since_enabled().first().map(|s| s.t_ns) else {
            return Vec::new();
        };
        self.since_enabled()
            .iter()
            .filter(|s| s.mode == ServoMode::Enabled as u8)
            .map(|s| TraceSample {
                t: s.t_ns.saturating_sub(t0) as f64 * 1e-9,
                x: [s.x[0], s.x[1]],
                xd: [s.xd[0], s.xd[1]],
                fd: [s.fd[0], s.fd[1]],
                fe: [s.fe[0], s.fe[1]],
                energy_j: s.energy_j,
                port_work_j: f64::NAN,
            })
            .collect()
    }

    pub fn progress_line(&self, t: f64, duration: f64) -> String {
        let st = self
            .since_enabled()
            .iter()
            .rev()
            .find(|s| s.mode != ServoMode::Off as u8);
        let (fd, fe) = st.map_or((f64::NAN, f64::NAN), |s| (-s.fd[0], -s.fe[0]));
        let timing = self.last_timing.map_or(String::new(), |t| {
            format!(
                " | lateness p99 {:.0} µs, skipped {}",
                t.lateness.p99 as f64 / 1e3,
                t.skipped_periods
            )
        });
        format!(
            "mbfc run: t {t:4.1}/{duration:.1} s | {} | Fd {fd:6.2} N  Fe {fe:6.2} N{timing}",
            self.system_state().map_or("?", |s| s.name())
        )
    }
}
