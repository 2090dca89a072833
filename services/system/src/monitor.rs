//! The view `mbfc run` and `mbfc ctl` have of a live system: they subscribe
//! like any other process, and speak to the supervisor as an operator.
//!
//! Its memory is bounded however long the system runs: it keeps counters,
//! the newest of each message, the run's force-tracking figures as a
//! streaming accumulator, a decimated trace for the run's plot and the
//! first supervisor transitions. Keeping messages themselves is opt-in and
//! capped ([`Monitor::record`]): fault cases and tests judge from that.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
use mbfc_protocol::{
    ForceCommand, LinkStatus, ModeRequest, OperatorCommand, ServoMode, ServoState,
    SupervisorStatus, SystemState, TimingReport,
};
use mbfc_scenario::{
    ChannelAccumulator, OnlineChannelFigures, PortReport, TraceSample, TrackingAccumulator,
    TrackingFigures, WallGeometry,
};

use crate::SystemError;

/// Messages received so far (counted, not kept).
pub struct Counts {
    pub states: u64,
    pub force_commands: u64,
}

/// The supervisor transitions a monitor keeps; later ones are counted.
pub const MAX_TRANSITIONS: usize = 256;
/// Samples of the run's plot trace: halved (every other one dropped) when full.
pub const PLOT_SAMPLES: usize = 4096;

/// Messages a monitor keeps when asked to ([`Monitor::record`]): the first
/// `cap` of each kind. What did not fit is counted, so a judgment can
/// tell that it saw only part of the run.
#[derive(Debug, Default)]
pub struct Recording {
    cap: usize,
    /// Every ServoState, not only those after enable.
    pub states: Vec<ServoState>,
    pub statuses: Vec<SupervisorStatus>,
    pub force_commands: Vec<ForceCommand>,
    /// This domain's bridge's LinkStatus (none on one PC).
    pub links: Vec<LinkStatus>,
    /// Messages received after their kind's `cap` was reached.
    pub left_out: u64,
}

impl Recording {
    fn keep<T>(cap: usize, v: &mut Vec<T>, left_out: &mut u64, item: T) {
        if v.len() < cap {
            v.push(item);
        } else if cap > 0 {
            *left_out += 1;
        }
    }

    /// Messages of some kind arrived after the cap.
    pub fn is_full(&self) -> bool {
        self.left_out > 0
    }

    pub fn cap(&self) -> usize {
        self.cap
    }
}

/// A trace for the run's plot in bounded memory: every `stride`-th sample;
/// when full, every other one is dropped and the stride doubles.
#[derive(Debug, Default)]
struct DecimatedTrace {
    samples: Vec<TraceSample>,
    stride: u64,
    seen: u64,
}

impl DecimatedTrace {
    fn push(&mut self, s: TraceSample) {
        let stride = self.stride.max(1);
        if self.seen.is_multiple_of(stride) {
            if self.samples.len() == PLOT_SAMPLES {
                let mut i = 0;
                self.samples.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride = stride * 2;
            }
            if self.seen.is_multiple_of(self.stride.max(1)) {
                self.samples.push(s);
            }
        }
        self.seen += 1;
    }
}

/// The run's force tracking: from the first enabled state (its t = 0), the
/// states while enabled.
struct Tracking {
    t0_ns: Option<u64>,
    figures: TrackingAccumulator,
    plot: DecimatedTrace,
    /// The channel's figures, when the servo couples to a remote master.
    channel: Option<ChannelAccumulator>,
}

/// A supervisor transition: at (s since its first status), from, to, reason.
pub type Transition = (f64, SystemState, SystemState, String);

pub struct Monitor {
    _node: Node<ipc::Service>,
    states: Subscriber<ipc::Service, ServoState, ()>,
    status: Subscriber<ipc::Service, SupervisorStatus, ()>,
    forces: Subscriber<ipc::Service, ForceCommand, ()>,
    timing: Subscriber<ipc::Service, TimingReport, ()>,
    link: Subscriber<ipc::Service, LinkStatus, ()>,
    operator: Publisher<ipc::Service, OperatorCommand, ()>,
    operator_seq: u64,
    states_received: u64,
    force_commands_received: u64,
    missing: u64,
    last_state: Option<ServoState>,
    /// The newest state that was not Off (the servo's last message is Off).
    last_active_state: Option<ServoState>,
    /// Every fault bit any state carried.
    faults_seen: u32,
    first_status_ns: Option<u64>,
    last_status: Option<SupervisorStatus>,
    last_force_command: Option<ForceCommand>,
    last_timing: Option<TimingReport>,
    transitions: Vec<Transition>,
    transitions_left_out: u64,
    tracking: Option<Tracking>,
    recording: Recording,
    last_link: Option<LinkStatus>,
    /// The direction the robot presses the wall (into it), for the progress line.
    press: [f64; 3],
}

/// An iceoryx2 failure of the monitor while doing `what`.
fn err(what: &'static str) -> impl Fn(proto::ProtocolError) -> SystemError {
    move |e| SystemError::ipc(format!("{what} for the monitor"), e)
}

impl Monitor {
    /// Subscribe to a domain's topics, and be ready to speak as its operator.
    pub fn new(domain: &str) -> Result<Monitor, SystemError> {
        let cfg = proto::ipc_config(domain).map_err(|e| match e {
            proto::ProtocolError::Runtime(e) => SystemError::Runtime(e),
            e => SystemError::ipc("configure the domain for the monitor", e),
        })?;
        let node = proto::create_node(&cfg, "mbfc-run").map_err(err("create a node"))?;
        use proto::Reading::{Every, Newest};
        let states = proto::subscriber::<ServoState>(&node, &proto::SERVO_STATE, Every)
            .map_err(err("open a port"))?;
        let status = proto::subscriber::<SupervisorStatus>(&node, &proto::SUPERVISOR_STATUS, Every)
            .map_err(err("open a port"))?;
        let forces = proto::subscriber::<ForceCommand>(&node, &proto::FORCE_COMMAND, Every)
            .map_err(err("open a port"))?;
        let timing = proto::subscriber::<TimingReport>(&node, &proto::SERVO_TIMING, Newest)
            .map_err(err("open a port"))?;
        let link = proto::subscriber::<LinkStatus>(&node, &proto::LINK_STATUS, Every)
            .map_err(err("open a port"))?;
        let operator = proto::publisher::<OperatorCommand>(&node, &proto::OPERATOR_COMMAND)
            .map_err(err("open a port"))?;
        Ok(Monitor {
            _node: node,
            states,
            status,
            forces,
            timing,
            link,
            operator,
            operator_seq: 0,
            states_received: 0,
            force_commands_received: 0,
            missing: 0,
            last_state: None,
            last_active_state: None,
            press: [-1.0, 0.0, 0.0],
            faults_seen: 0,
            first_status_ns: None,
            last_status: None,
            last_force_command: None,
            last_timing: None,
            transitions: Vec::new(),
            transitions_left_out: 0,
            tracking: None,
            recording: Recording::default(),
            last_link: None,
        })
    }

    /// Compute the run's force-tracking figures (and keep a decimated trace
    /// for its plot) as the states arrive.
    pub fn track_figures(&mut self, wall: WallGeometry) {
        self.tracking = Some(Tracking {
            t0_ns: None,
            figures: TrackingAccumulator::new(wall),
            plot: DecimatedTrace::default(),
            channel: None,
        });
    }

    /// Also compute the channel's figures (a two-site run with the coupling
    /// at the servo): call after [`Monitor::track_figures`].
    pub fn track_channel(&mut self, wall: WallGeometry) {
        if let Some(t) = self.tracking.as_mut() {
            t.channel = Some(ChannelAccumulator::new(wall));
        }
    }

    /// The channel's figures so far (with [`Monitor::track_channel`]).
    pub fn channel_figures(&self) -> Option<OnlineChannelFigures> {
        self.tracking
            .as_ref()
            .and_then(|t| t.channel.as_ref())
            .map(|c| c.figures())
    }

    /// Keep the first `cap` messages of each kind from now on (fault cases,
    /// tests); see [`Monitor::recorded`].
    pub fn record(&mut self, cap: usize) {
        self.recording.cap = cap;
    }

    /// What [`Monitor::record`] kept (empty unless asked).
    pub fn recorded(&self) -> &Recording {
        &self.recording
    }

    /// Take everything queued.
    pub fn poll(&mut self) -> Counts {
        while let Ok(Some(s)) = self.states.receive() {
            let st = *s;
            self.on_state(st);
        }
        while let Ok(Some(s)) = self.status.receive() {
            let new = *s;
            self.on_status(new);
        }
        while let Ok(Some(f)) = self.forces.receive() {
            self.force_commands_received += 1;
            if let Some(tr) = self.tracking.as_mut()
                && let (Some(t0), Some(ch)) = (tr.t0_ns, tr.channel.as_mut())
            {
                ch.push_command(
                    f.t_ns.saturating_sub(t0) as f64 * 1e-9,
                    &f.hand_force,
                    PortReport {
                        e_in: f.e_in,
                        e_out: f.e_out,
                        e_diss: f.e_diss,
                        peer_e_in: f.peer_e_in,
                    },
                );
            }
            self.last_force_command = Some(*f);
            let r = &mut self.recording;
            Recording::keep(r.cap, &mut r.force_commands, &mut r.left_out, *f);
        }
        while let Ok(Some(t)) = self.timing.receive() {
            self.last_timing = Some(*t);
        }
        while let Ok(Some(l)) = self.link.receive() {
            self.last_link = Some(*l);
            let r = &mut self.recording;
            Recording::keep(r.cap, &mut r.links, &mut r.left_out, *l);
        }
        Counts {
            states: self.states_received,
            force_commands: self.force_commands_received,
        }
    }

    fn on_state(&mut self, st: ServoState) {
        if let Some(prev) = self.last_state.map(|p| p.seq)
            && st.seq > prev + 1
        {
            self.missing += st.seq - prev - 1;
        }
        self.states_received += 1;
        self.faults_seen |= st.faults;
        self.last_state = Some(st);
        if st.mode != ServoMode::Off as u8 {
            self.last_active_state = Some(st);
        }
        let enabled = st.mode == ServoMode::Enabled as u8;
        if let Some(tr) = self.tracking.as_mut() {
            if tr.t0_ns.is_none() && enabled {
                tr.t0_ns = Some(st.t_ns);
            }
            if let (Some(t0), true) = (tr.t0_ns, enabled) {
                let sample = TraceSample {
                    t: st.t_ns.saturating_sub(t0) as f64 * 1e-9,
                    x: st.x,
                    xd: st.xd,
                    fd: st.fd,
                    fe: st.fe,
                    energy_j: st.energy_j,
                    port_work_j: f64::NAN,
                };
                tr.figures.push(&sample);
                if let Some(ch) = tr.channel.as_mut() {
                    let stepped = st.flags & proto::flag::COMMAND_STALE == 0;
                    ch.push_state(
                        sample.t,
                        &sample.x,
                        &sample.fe,
                        PortReport {
                            e_in: st.port_e_in,
                            e_out: st.port_e_out,
                            e_diss: st.port_e_diss,
                            peer_e_in: st.port_peer_e_in,
                        },
                        stepped.then_some(st.coupling_drift_m),
                    );
                }
                tr.plot.push(sample);
            }
        }
        let r = &mut self.recording;
        Recording::keep(r.cap, &mut r.states, &mut r.left_out, st);
    }

    fn on_status(&mut self, new: SupervisorStatus) {
        let t0 = *self.first_status_ns.get_or_insert(new.t_ns);
        let prev = self.last_status.map(|p| p.state);
        if prev != Some(new.state)
            && let (Some(from), Some(to)) = (
                prev.and_then(SystemState::from_u8)
                    .or(Some(SystemState::Init)),
                SystemState::from_u8(new.state),
            )
            && (prev.is_some() || to != SystemState::Init)
        {
            if self.transitions.len() < MAX_TRANSITIONS {
                self.transitions.push((
                    (new.t_ns - t0) as f64 * 1e-9,
                    from,
                    to,
                    new.reason().to_string(),
                ));
            } else {
                self.transitions_left_out += 1;
            }
        }
        self.last_status = Some(new);
        let r = &mut self.recording;
        Recording::keep(r.cap, &mut r.statuses, &mut r.left_out, new);
    }

    pub fn system_state(&self) -> Option<SystemState> {
        self.last_status
            .as_ref()
            .and_then(|s| SystemState::from_u8(s.state))
    }

    /// The newest SupervisorStatus.
    pub fn last_status(&self) -> Option<&SupervisorStatus> {
        self.last_status.as_ref()
    }

    /// The newest LinkStatus of this domain's bridge (none on one PC).
    pub fn last_link(&self) -> Option<&LinkStatus> {
        self.last_link.as_ref()
    }

    /// The newest ForceCommand.
    pub fn last_force_command(&self) -> Option<&ForceCommand> {
        self.last_force_command.as_ref()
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
        self.last_status
            .as_ref()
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

    pub fn states_received(&self) -> u64 {
        self.states_received
    }

    pub fn states_missing(&self) -> u64 {
        self.missing
    }

    /// The newest ServoState.
    pub fn last_state(&self) -> Option<&ServoState> {
        self.last_state.as_ref()
    }

    /// Every fault bit a ServoState has carried so far.
    pub fn faults_seen(&self) -> u32 {
        self.faults_seen
    }

    /// ForceCommands the servo has rejected so far (its own count).
    pub fn commands_rejected(&self) -> u64 {
        self.last_state().map_or(0, |s| s.commands_rejected)
    }

    /// The first [`MAX_TRANSITIONS`] supervisor transitions, and how many came after.
    pub fn transitions(&self) -> (&[Transition], u64) {
        (&self.transitions, self.transitions_left_out)
    }

    /// The run's force-tracking figures so far (with [`Monitor::track_figures`],
    /// once the servo has been enabled).
    pub fn figures(&self, controller: &str) -> Option<TrackingFigures> {
        self.tracking
            .as_ref()
            .filter(|t| t.figures.samples() > 0)
            .map(|t| t.figures.figures(controller))
    }

    /// A decimated trace of the run for its plot (at most [`PLOT_SAMPLES`]).
    pub fn plot_trace(&self) -> &[TraceSample] {
        self.tracking.as_ref().map_or(&[], |t| &t.plot.samples)
    }

    /// The progress line's forces are along this direction: into the wall
    /// (the wall's normal reversed).
    pub fn set_press_direction(&mut self, wall_normal: [f64; 3]) {
        self.press = wall_normal.map(|n| -n);
    }

    pub fn progress_line(&self, t: f64, duration: f64) -> String {
        let into = |f: &[f64; 3]| f.iter().zip(&self.press).map(|(a, b)| a * b).sum::<f64>();
        let forces = self
            .last_active_state
            .map_or("Fd —  Fe —".to_string(), |s| {
                format!("Fd {:6.2} N  Fe {:6.2} N", into(&s.fd), into(&s.fe))
            });
        let timing = self.last_timing.map_or(String::new(), |t| {
            format!(
                " | lateness p99 {:.0} µs, skipped {}",
                t.lateness.p99 as f64 / 1e3,
                t.skipped_periods
            )
        });
        let link = self
            .last_link
            .map_or(String::new(), |l| format!(" | {}", l.describe()));
        format!(
            "mbfc run: t {t:4.1}/{duration:.1} s | {} | {forces}{timing}{link}",
            self.system_state().map_or("?", |s| s.name())
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plot_trace_stays_bounded_and_spans_the_run() {
        let mut d = DecimatedTrace::default();
        for i in 0..1_000_000u64 {
            d.push(TraceSample {
                t: i as f64 * 1e-3,
                ..TraceSample::default()
            });
            assert!(d.samples.len() <= PLOT_SAMPLES);
        }
        let first = d.samples.first().unwrap().t;
        let last = d.samples.last().unwrap().t;
        assert_eq!(first, 0.0);
        assert!(last > 990.0, "the trace ends at {last} of 1000 s");
        assert!(d.samples.len() > PLOT_SAMPLES / 2);
        // Evenly spaced.
        let steps: std::collections::BTreeSet<u64> = d
            .samples
            .windows(2)
            .map(|w| ((w[1].t - w[0].t) * 1e3).round() as u64)
            .collect();
        assert_eq!(steps.len(), 1, "{steps:?}");
    }

    #[test]
    fn a_recording_keeps_its_cap_and_counts_the_rest() {
        let mut r = Recording {
            cap: 3,
            ..Recording::default()
        };
        for i in 0..5 {
            Recording::keep(
                r.cap,
                &mut r.states,
                &mut r.left_out,
                ServoState {
                    seq: i,
                    ..ServoState::default()
                },
            );
        }
        assert_eq!(r.states.len(), 3);
        assert_eq!(r.left_out, 2);
        assert!(r.is_full());
        // Without a cap nothing is kept and nothing is "left out".
        let mut off = Recording::default();
        Recording::keep(0, &mut off.states, &mut off.left_out, ServoState::default());
        assert!(off.states.is_empty() && !off.is_full());
    }
}
