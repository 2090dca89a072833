//! The servo's policy, free of I/O and IPC so it can be tested cycle by
//! cycle: modes, command freshness and validation, heartbeat, limits, the
//! controller. Each cycle comes with its time and the periods that passed
//! since the previous one ([`Cycle`]); the controller integrates those, and
//! a period over `servo.max_period_ms` is a fault. `step` allocates nothing.

use crate::settings::{CoreSettings, ServoPolicy};
use mbfc_config::ControllerKind;
use mbfc_control::tdpa::CouplingPortOutput;
use mbfc_control::{
    ArmDynamics, ArmTerms, ClaimRefusal, CouplingPort, EnergyClaims, ForceController, ForceInput,
    MotionSample, PortEnergy, SVector,
};
use mbfc_io::{Actuation, Cycle, IoFault, Sensors};
use mbfc_protocol::{
    CommandKind, ForceCommand, ModeCommand, ModeRequest, ServoMode, ServoState, SupervisorStatus,
    fault, flag,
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
        reason: Rejection,
    },
    /// The first command of another master's stream, the old one stale.
    StreamStarted {
        stream: u64,
        seq: u64,
    },
    /// A remote master's energy claim was refused, and why.
    EnergyClaimRefused {
        seq: u64,
        refusal: ClaimRefusal,
    },
    /// Repeated refused energy claims: the link is faulted (`channel-energy`).
    ChannelFaulted {
        refused: u64,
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

/// Why a ForceCommand was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Rejection {
    /// A value that is NaN or infinite (or a negative energy).
    NotFinite = 1,
    /// |Fd| over `servo.max_command_force_n`.
    TooLarge = 2,
    /// Fd from a master that couples itself, to a servo that couples to
    /// the master's motion, or the reverse: the two sites' `network.coupling`
    /// (or `bridge.role`) disagree.
    WrongKind = 3,
    /// From a second master's stream while the followed one is fresh.
    OtherStream = 4,
    /// A sequence number not above the stream's last one.
    SequenceBackwards = 5,
    /// The master port's E_in fell or rose faster than the channel's power
    /// bound allows (`network.max_channel_power_w`), or the link is faulted
    /// for repeated such claims.
    EnergyClaim = 6,
}

impl Rejection {
    pub fn from_u8(code: u8) -> Option<Self> {
        [
            Self::NotFinite,
            Self::TooLarge,
            Self::WrongKind,
            Self::OtherStream,
            Self::SequenceBackwards,
            Self::EnergyClaim,
        ]
        .into_iter()
        .find(|r| *r as u8 == code)
    }

    /// For the log: `expects` is the kind this servo takes.
    pub fn describe(self, max_force_n: f64, expects: CommandKind) -> String {
        match self {
            Rejection::NotFinite => "a value is not finite".to_string(),
            Rejection::TooLarge => {
                format!("|Fd| over servo.max_command_force_n = {max_force_n} N")
            }
            Rejection::WrongKind => format!(
                "not a {} command: this servo takes {} commands (network.coupling and \
                 bridge.role of the two sites disagree)",
                expects.name(),
                expects.name()
            ),
            Rejection::OtherStream => "from a second master's stream while the first one is \
                 fresh (one master at a time)"
                .to_string(),
            Rejection::SequenceBackwards => {
                "its sequence number is not above the stream's last".to_string()
            }
            Rejection::EnergyClaim => "its E_in claims more energy than the channel can carry \
                 (network.max_channel_power_w), or the link is faulted for such claims"
                .to_string(),
        }
    }
}

/// The servo's policy over an arm of N joints in a task space of D
/// coordinates (`A`: its dynamics). Built once at start-up for the robot's
/// own N and D, so a cycle never sees a runtime size.
pub struct ServoCore<A, const N: usize, const D: usize> {
    policy: ServoPolicy,
    arm: A,
    controllers: [ArmController<A, N, D>; 4],
    active: ControllerKind,
    standalone: bool,
    mode: ServoMode,
    faults: u32,
    mode_since_ns: u64,
    /// When the core was made: the controllers' time zero.
    start_ns: u64,

    cmd: Option<ForceCommand>,
    cmd_rx_ns: u64,
    /// The command's age as the servo judges it: time the servo itself was
    /// stalled does not count (see [`ServoCore::age_the_command`]).
    cmd_age_at_rx_ns: u64,
    stalled_since_rx_ns: u64,
    stale: bool,
    stale_since_ns: u64,
    fd_at_stale: SVector<f64, D>,
    rejected_this_cycle: bool,
    commands_rejected: u64,
    commands_stale: u64,
    commands_out_of_stream: u64,
    /// The remote master's E_in, believed only as far as physics allows.
    claims: EnergyClaims,

    last_heartbeat_ns: Option<u64>,
    enabled_at_ns: u64,
    last_fd: SVector<f64, D>,
    /// The last force reading, bit for bit, and since when it has not changed.
    last_fe_bits: [u64; D],
    fe_same_since_ns: u64,
    /// The coupling to a remote master's motion, with the servo's port of
    /// the channel (`None`: the master sends Fd).
    coupling: Option<CouplingPort<D>>,
}

/// What one cycle decided.
pub struct CycleOutput<const N: usize, const D: usize> {
    pub actuation: Actuation<N, D>,
    pub state: ServoState,
}

impl<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize> ServoCore<A, N, D> {
    /// A servo in Standby (or, standalone, about to enable itself).
    pub fn new(settings: &CoreSettings<A, N, D>, standalone: bool, now_ns: u64) -> Self {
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
            cmd_age_at_rx_ns: 0,
            stalled_since_rx_ns: 0,
            stale: true,
            stale_since_ns: now_ns,
            fd_at_stale: SVector::zeros(),
            rejected_this_cycle: false,
            commands_rejected: 0,
            commands_stale: 0,
            commands_out_of_stream: 0,
            claims: EnergyClaims::new(
                settings.policy.max_channel_power_w,
                settings.policy.period_ns,
                settings.policy.refused_claims_fault,
            ),
            last_heartbeat_ns: None,
            enabled_at_ns: now_ns,
            last_fd: SVector::zeros(),
            last_fe_bits: [0; D],
            fe_same_since_ns: now_ns,
            coupling: settings.coupling.map(CouplingPort::new),
        }
    }

    /// Commands rejected for coming from a second stream or out of sequence.
    pub fn commands_out_of_stream(&self) -> u64 {
        self.commands_out_of_stream
    }

    /// Energy claims of a remote master refused.
    pub fn energy_claims_refused(&self) -> u64 {
        self.claims.refused()
    }

    /// The kind of ForceCommand this servo takes.
    pub fn expects(&self) -> CommandKind {
        if self.coupling.is_some() {
            CommandKind::Motion
        } else {
            CommandKind::Force
        }
    }

    /// The servo's port of the channel to a remote master, if it couples.
    pub fn port_energy(&self) -> Option<&PortEnergy> {
        self.coupling.as_ref().map(|c| c.energy())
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
            // The coupling starts again at the master's newest position: what
            // the master did while the servo was not enabled is not a step.
            if let Some(c) = &mut self.coupling {
                c.restart();
            }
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
        let expects = self.expects();
        let refused = if cmd.kind != expects as u8 {
            Some(Rejection::WrongKind)
        } else if expects == CommandKind::Force {
            if !cmd.fd[..D].iter().all(|f| f.is_finite()) {
                Some(Rejection::NotFinite)
            } else if cmd.fd[..D].iter().map(|f| f * f).sum::<f64>().sqrt()
                > self.policy.max_command_force_n
            {
                Some(Rejection::TooLarge)
            } else {
                None
            }
        } else if !motion_is_valid::<D>(cmd) {
            Some(Rejection::NotFinite)
        } else {
            None
        };
        let refused = refused.or_else(|| self.judge_stream(cmd, now_ns, events));
        let mut credited_e_in = cmd.e_in;
        let refused = refused.or_else(|| match self.judge_energy(cmd, events) {
            Ok(e) => {
                credited_e_in = e;
                None
            }
            Err(r) => Some(r),
        });
        if let Some(reason) = refused {
            // Rejected: counted, and it does not refresh the command, so it is treated as stale.
            self.commands_rejected += 1;
            self.rejected_this_cycle = true;
            events(ServoEvent::CommandRejected {
                seq: cmd.seq,
                reason,
            });
            return;
        }
        if let Some(c) = &mut self.coupling {
            c.receive(&MotionSample {
                seq: cmd.seq,
                x: task_vector(&cmd.x_master),
                v: task_vector(&cmd.xd_master),
                e_in: credited_e_in,
            });
        }
        self.cmd = Some(*cmd);
        self.cmd_rx_ns = now_ns;
        self.cmd_age_at_rx_ns = now_ns.saturating_sub(cmd.t_ns);
        self.stalled_since_rx_ns = 0;
    }

    /// One stream at a time, its sequence rising: a command of another
    /// stream is taken only once the followed one is stale (its master
    /// died or was replaced), so two masters never interleave.
    fn judge_stream(
        &mut self,
        cmd: &ForceCommand,
        now_ns: u64,
        events: &mut impl FnMut(ServoEvent),
    ) -> Option<Rejection> {
        let last = self.cmd.as_ref().map(|c| (c.stream, c.seq));
        let refused = match last {
            Some((stream, _)) if stream != cmd.stream => {
                if self.is_fresh(now_ns) {
                    Some(Rejection::OtherStream)
                } else {
                    events(ServoEvent::StreamStarted {
                        stream: cmd.stream,
                        seq: cmd.seq,
                    });
                    self.claims.new_stream();
                    None
                }
            }
            Some((_, seq)) if cmd.seq <= seq => Some(Rejection::SequenceBackwards),
            _ => None,
        };
        if refused.is_some() {
            self.commands_out_of_stream += 1;
        }
        refused
    }

    /// A motion command's E_in against the channel's power bound: the
    /// energy to credit the port with, or the rejection. Repeated refusals
    /// fault the link: its commands are refused (so Fd ramps down) until a
    /// reset, and the supervisor safe-stops on the fault bit.
    fn judge_energy(
        &mut self,
        cmd: &ForceCommand,
        events: &mut impl FnMut(ServoEvent),
    ) -> Result<f64, Rejection> {
        if self.coupling.is_none() {
            return Ok(cmd.e_in);
        }
        if self.faults & fault::CHANNEL_ENERGY != 0 {
            return Err(Rejection::EnergyClaim);
        }
        let refusal = match self.claims.judge(cmd.e_in, cmd.t_ns) {
            Ok(credited) => return Ok(credited),
            Err(r) => r,
        };
        // The first few say why; a flood is counted by the rejection line.
        if self.claims.refused() <= self.policy.refused_claims_fault as u64 {
            events(ServoEvent::EnergyClaimRefused {
                seq: cmd.seq,
                refusal,
            });
        }
        if self.claims.repeated(cmd.t_ns) {
            self.faults |= fault::CHANNEL_ENERGY;
            events(ServoEvent::ChannelFaulted {
                refused: self.claims.refused(),
            });
        }
        Err(Rejection::EnergyClaim)
    }

    /// A stalled servo publishes no state, and the master answers states:
    /// the commands it did not get while stalled are its own absence, not a
    /// lost master. So a cycle's time beyond one period (the stall) does not
    /// age the command. Without this the first cycle after a 50–100 ms stall
    /// judged the command stale, took Fd to zero at once (its ramp long
    /// over) and integrated the model across the stall under Fe alone: the
    /// arm jumped off the wall. A master that is really gone still goes stale
    /// after `command_stale_ms` of the servo running, and a stall over
    /// `servo.max_period_ms` faults anyway.
    fn age_the_command(&mut self, cycle: &Cycle) {
        let stalled = cycle.period_ns.saturating_sub(self.policy.period_ns);
        if self.cmd_rx_ns == cycle.now_ns {
            // Received in this cycle: the part of its age that the stall
            // just ended covers is the servo's, not the link's.
            let in_stall = stalled.min(self.cmd_age_at_rx_ns);
            self.cmd_age_at_rx_ns -= in_stall;
        } else {
            self.stalled_since_rx_ns += stalled;
        }
    }

    /// The command's age on the servo's running clock.
    fn command_age_ns(&self, now_ns: u64) -> u64 {
        (self.cmd_age_at_rx_ns + now_ns.saturating_sub(self.cmd_rx_ns))
            .saturating_sub(self.stalled_since_rx_ns)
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

    /// The desired force for this cycle under the fault policy; `coupled`
    /// is this cycle's coupling force to a remote master's motion, if the
    /// servo couples and could step it.
    fn desired_force(
        &mut self,
        now_ns: u64,
        coupled: Option<SVector<f64, D>>,
        events: &mut impl FnMut(ServoEvent),
    ) -> SVector<f64, D> {
        if self.standalone {
            let t = now_ns.saturating_sub(self.enabled_at_ns) as f64 * 1e-9;
            let p = &self.policy;
            let mut fd = task_vector(&p.standalone_fd);
            for step in &p.standalone_fd_script {
                if step[0] <= t {
                    fd = task_vector(&[step[1], step[2]]);
                }
            }
            return fd;
        }
        let fresh = self.is_fresh(now_ns);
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
                self.stale_since_ns = match self.cmd {
                    Some(_) => now_ns.saturating_sub(
                        self.command_age_ns(now_ns)
                            .saturating_sub(self.policy.stale_ns),
                    ),
                    None => now_ns,
                };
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
            return match coupled {
                Some(f) => saturate(f, self.policy.max_command_force_n),
                None if self.coupling.is_some() => SVector::zeros(),
                None => task_vector(&c.fd),
            };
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

    /// A command sent (hence received) within `servo.command_stale_ms` of
    /// the servo running.
    fn is_fresh(&self, now_ns: u64) -> bool {
        self.cmd.is_some() && self.command_age_ns(now_ns) <= self.policy.stale_ns
    }

    /// One cycle: sensors in, torques and the state to publish out.
    pub fn step(
        &mut self,
        cycle: &Cycle,
        sensors: Result<Sensors<N, D>, IoFault>,
        events: &mut impl FnMut(ServoEvent),
    ) -> CycleOutput<N, D> {
        let now_ns = cycle.now_ns;
        self.begin_cycle(cycle, events);
        let (sensors, valid) = self.judge_sensors(sensors, now_ns, events);
        self.check_heartbeat(now_ns, events);
        // The arm's dynamics at the readings, one pass a cycle: the end
        // effector's position and velocity for the coupling and the state,
        // and everything the controller needs.
        let terms = sensors.as_ref().map(|s| self.arm.terms(&s.q, &s.qd));
        let task = sensors
            .as_ref()
            .zip(terms.as_ref())
            .map(|(s, t)| (t.x, t.jacobian * s.qd));
        let port = self.couple(cycle, task, valid.is_some());
        let fd_candidate = self.desired_force(now_ns, port.as_ref().map(|p| p.force), events);
        // Valid readings are the readings, so the terms are theirs too.
        let valid = valid.as_ref().zip(terms.as_ref());
        let actuation = self.actuate(cycle, valid, fd_candidate);
        self.last_fd = actuation.fd;
        let state = self.state_of(
            cycle,
            sensors.as_ref(),
            task.as_ref(),
            &actuation,
            port.as_ref(),
        );
        CycleOutput {
            actuation: Actuation {
                tau: actuation.tau,
                fd: actuation.fd,
            },
            state,
        }
    }

    /// Before the sensors: the command ages, a standalone servo enables
    /// itself, a stalled thread faults.
    #[inline]
    fn begin_cycle(&mut self, cycle: &Cycle, events: &mut impl FnMut(ServoEvent)) {
        let now_ns = cycle.now_ns;
        self.age_the_command(cycle);
        if self.standalone && self.mode == ServoMode::Standby && self.faults == 0 {
            self.set_mode(ServoMode::Enabled, now_ns, events);
        }
        // A stalled thread: the robot ran on the last torque for all that
        // time. One step of the reference model over it would be a guess.
        if self.mode == ServoMode::Enabled && cycle.period_ns > self.policy.max_period_ns {
            self.trip(fault::PERIOD_TOO_LONG, ServoMode::Fault, now_ns, events);
        }
    }

    /// The readings (none on an I/O fault) and the valid ones among them
    /// (finite), with the limits checked on the valid ones.
    #[inline]
    #[allow(clippy::type_complexity)]
    fn judge_sensors(
        &mut self,
        sensors: Result<Sensors<N, D>, IoFault>,
        now_ns: u64,
        events: &mut impl FnMut(ServoEvent),
    ) -> (Option<Sensors<N, D>>, Option<Sensors<N, D>>) {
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
            self.check_limits(s, now_ns, events);
        }
        (sensors, valid)
    }

    /// The force and joint-speed limits, and a force reading that stopped changing.
    #[inline]
    fn check_limits(
        &mut self,
        s: &Sensors<N, D>,
        now_ns: u64,
        events: &mut impl FnMut(ServoEvent),
    ) {
        if s.fe.norm() > self.policy.force_limit_n {
            self.trip(fault::FORCE_LIMIT, ServoMode::Fault, now_ns, events);
        }
        if s.qd
            .iter()
            .any(|w| w.abs() > self.policy.joint_speed_limit_rad_s)
        {
            self.trip(fault::JOINT_SPEED, ServoMode::Fault, now_ns, events);
        }
        let bits: [u64; D] = std::array::from_fn(|i| s.fe[i].to_bits());
        if bits != self.last_fe_bits {
            self.last_fe_bits = bits;
            self.fe_same_since_ns = now_ns;
        } else if self.policy.sensor_stale_ns > 0
            && now_ns.saturating_sub(self.fe_same_since_ns) > self.policy.sensor_stale_ns
        {
            self.trip(fault::SENSOR_STALE, ServoMode::Fault, now_ns, events);
        }
    }

    /// Enabled under a supervisor: its heartbeat must keep coming.
    #[inline]
    fn check_heartbeat(&mut self, now_ns: u64, events: &mut impl FnMut(ServoEvent)) {
        if !self.standalone && self.mode == ServoMode::Enabled {
            let last = self.last_heartbeat_ns.unwrap_or(self.mode_since_ns);
            if now_ns.saturating_sub(last) > self.policy.heartbeat_ns {
                self.trip(fault::HEARTBEAT_LOST, ServoMode::SafeStop, now_ns, events);
            }
        }
    }

    /// The coupling to a remote master runs in this cycle, on this cycle's
    /// motion, while enabled on valid sensors and a fresh command.
    #[inline]
    fn couple(
        &mut self,
        cycle: &Cycle,
        task: Option<(SVector<f64, D>, SVector<f64, D>)>,
        valid: bool,
    ) -> Option<CouplingPortOutput<D>> {
        let fresh = self.is_fresh(cycle.now_ns);
        if let (Some(c), ServoMode::Enabled, Some((x, xd)), true, true) =
            (&mut self.coupling, self.mode, task, valid, fresh)
        {
            return Some(c.step(&x, &xd, cycle.period_s(), 0));
        }
        None
    }

    /// Enabled: the active controller's torque for `fd`; stopping: gravity
    /// and damping for the safe stop's time; otherwise nothing.
    #[inline]
    fn actuate(
        &mut self,
        cycle: &Cycle,
        valid: Option<(&Sensors<N, D>, &ArmTerms<N, D>)>,
        fd_candidate: SVector<f64, D>,
    ) -> Applied<N, D> {
        let now_ns = cycle.now_ns;
        let mut applied = Applied {
            fd: SVector::zeros(),
            tau: SVector::zeros(),
            qm_dot: SVector::zeros(),
        };
        match (self.mode, valid) {
            (ServoMode::Enabled, Some((s, terms))) => {
                applied.fd = fd_candidate;
                let input = ForceInput {
                    t: now_ns.saturating_sub(self.start_ns) as f64 * 1e-9,
                    dt: cycle.period_s(),
                    q: s.q,
                    qd: s.qd,
                    fd: applied.fd,
                    fe: s.fe,
                };
                let out = self.controllers[self.active as usize].step_with(&input, terms);
                applied.tau = out.tau;
                applied.qm_dot = out.qm_dot;
            }
            (ServoMode::SafeStop | ServoMode::Fault, Some((s, terms)))
                if now_ns.saturating_sub(self.mode_since_ns) < self.policy.safe_stop_ns =>
            {
                // Damping holds the arm's weight too: an arm under gravity
                // must not fall while it is brought to rest.
                applied.tau = terms.gravity - s.qd * self.policy.damping;
            }
            _ => {}
        }
        applied
    }

    /// The state this cycle publishes.
    #[inline]
    fn state_of(
        &mut self,
        cycle: &Cycle,
        sensors: Option<&Sensors<N, D>>,
        task: Option<&(SVector<f64, D>, SVector<f64, D>)>,
        applied: &Applied<N, D>,
        port: Option<&CouplingPortOutput<D>>,
    ) -> ServoState {
        let now_ns = cycle.now_ns;
        let mut state = ServoState {
            mode: self.mode as u8,
            controller: self.active.code(),
            faults: self.faults,
            dof: N as u8,
            task_dim: D as u8,
            commands_rejected: self.commands_rejected,
            commands_stale: self.commands_stale,
            commands_out_of_stream: self.commands_out_of_stream,
            energy_claims_refused: self.claims.refused(),
            period_ns: cycle.period_ns,
            core_start_ns: self.start_ns,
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
        if let (Some(s), Some((x, xd))) = (sensors, task) {
            copy_into(&mut state.q, s.q.as_slice());
            copy_into(&mut state.qd, s.qd.as_slice());
            copy_into(&mut state.x, x.as_slice());
            copy_into(&mut state.xd, xd.as_slice());
            copy_into(&mut state.fe, s.fe.as_slice());
            state.energy_j = s.energy_j;
        }
        copy_into(&mut state.qm_dot, applied.qm_dot.as_slice());
        copy_into(&mut state.tau, applied.tau.as_slice());
        copy_into(&mut state.fd, applied.fd.as_slice());
        if let Some(c) = &self.coupling {
            // The energies ride along every state, stepped or not: the master
            // site bounds its port with them whatever arrives.
            let e = c.energy();
            state.port_e_in = e.e_in;
            state.port_e_out = e.e_out;
            state.port_e_diss = e.e_diss;
            state.port_peer_e_in = e.peer_e_in;
            if let Some(out) = port {
                copy_into(&mut state.coupling_force, out.reply.force.as_slice());
                state.coupling_drift_m = out.drift.norm();
            }
        }
        state
    }
}

/// What a cycle applies: the desired force, the joint torques, and the
/// reference model's joint velocity (for the state).
struct Applied<const N: usize, const D: usize> {
    fd: SVector<f64, D>,
    tau: SVector<f64, N>,
    qm_dot: SVector<f64, N>,
}

/// A robot I/O fault as [`ServoState::io_fault`] carries it (never 0).
pub fn io_fault_code(e: &IoFault) -> u32 {
    use mbfc_protocol::input::encode_io_fault;
    match *e {
        IoFault::MissedFeedback { node } => encode_io_fault(1, node, 0),
        IoFault::DriveFault { node, code } => encode_io_fault(2, node, code),
        IoFault::Heartbeat { node } => encode_io_fault(3, node, 0),
        IoFault::Bus => encode_io_fault(4, 0, 0),
        IoFault::Other => encode_io_fault(5, 0, 0),
    }
}

/// The fault of an [`io_fault_code`] (`None`: 0, or a code of no fault).
pub fn io_fault_from_code(v: u32) -> Option<IoFault> {
    let (kind, node, code) = mbfc_protocol::input::decode_io_fault(v);
    Some(match kind {
        1 => IoFault::MissedFeedback { node },
        2 => IoFault::DriveFault { node, code },
        3 => IoFault::Heartbeat { node },
        4 => IoFault::Bus,
        5 => IoFault::Other,
        _ => return None,
    })
}

/// A master's motion and energy that can be coupled to: finite, E_in ≥ 0.
fn motion_is_valid<const D: usize>(cmd: &ForceCommand) -> bool {
    let finite = cmd.x_master[..D]
        .iter()
        .chain(cmd.xd_master[..D].iter())
        .all(|v| v.is_finite());
    finite && cmd.e_in.is_finite() && cmd.e_in >= 0.0
}

/// `f` shortened to at most `max` N, direction kept.
fn saturate<const D: usize>(f: SVector<f64, D>, max: f64) -> SVector<f64, D> {
    let n = f.norm();
    if n > max { f * (max / n) } else { f }
}

/// The first D of a message's task-space array (the rest unused).
fn task_vector<const D: usize>(v: &[f64]) -> SVector<f64, D> {
    SVector::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0))
}

/// A message's array filled from the front; the rest stays zero.
fn copy_into<const M: usize>(dst: &mut [f64; M], src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_control::{PlanarArm2, Vector2};

    /// The paper's arm's servo.
    type Planar = ServoCore<PlanarArm2, 2, 2>;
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
    fn enabled(config: &Config) -> (Planar, u64) {
        let mut core = ServoCore::new(&CoreSettings::planar(config), false, 0);
        let t = 1000 * MS;
        core.on_heartbeat(&heartbeat(), t);
        core.on_mode_command(&mode(ModeRequest::Enable), t, &mut |_| {});
        assert_eq!(core.mode(), ServoMode::Enabled);
        (core, t)
    }

    /// The robot's site of a remote teleoperation: the servo couples.
    fn slave_site_config(tdpa: bool) -> Config {
        let mut c = quiet_sensor_config();
        c.bridge.role = mbfc_config::BridgeRole::Slave;
        c.network.tdpa = tdpa;
        c
    }

    fn motion(seq: u64, t_ns: u64, x: [f64; 2], v: [f64; 2], e_in: f64) -> ForceCommand {
        ForceCommand {
            seq,
            t_ns,
            task_dim: 2,
            kind: CommandKind::Motion as u8,
            x_master: [x[0], x[1], 0.0],
            xd_master: [v[0], v[1], 0.0],
            e_in,
            ..ForceCommand::default()
        }
    }

    #[test]
    fn a_coupling_servo_couples_to_the_masters_motion_in_its_own_cycle() {
        let config = slave_site_config(false);
        let (mut core, t0) = enabled(&config);
        assert_eq!(core.expects(), CommandKind::Motion);
        let s = sensors(&config);
        // The master's first sample places the command: no jump at enable.
        core.on_force_command(
            &motion(1, t0, [0.25, 0.4], [0.0, 0.0], 0.0),
            t0,
            &mut |_| {},
        );
        let st = core.step(&at(t0), Ok(s), &mut |_| {}).state;
        assert!(
            st.fd[0].abs() < 1e-9 && st.fd[1].abs() < 1e-9,
            "{:?}",
            st.fd
        );
        // The master moved 1 cm in −x at −0.1 m/s: Fd = kp Δx + kd Δv.
        let t = t0 + MS;
        core.on_force_command(&motion(2, t, [0.24, 0.4], [-0.1, 0.0], 0.0), t, &mut |_| {});
        let st = core.step(&at(t), Ok(s), &mut |_| {}).state;
        let want = config.teleop.kp * -0.01 + config.teleop.kd * -0.1;
        assert!((st.fd[0] - want).abs() < 1e-9, "{} vs {want}", st.fd[0]);
        assert_eq!(st.coupling_force[0], st.fd[0], "TDPA off: sent as applied");
        assert!(st.coupling_drift_m.abs() < 1e-12, "TDPA off: no drift");
        // Its commands went stale: Fd ramps from the last coupling force.
        let late = t + 30 * MS;
        let st = core.step(&at(late), Ok(s), &mut |_| {}).state;
        assert!(st.fd[0] > want && st.fd[0] < 0.0, "ramping: {}", st.fd[0]);
        assert!(st.flags & flag::COMMAND_STALE != 0);
    }

    #[test]
    fn commands_of_the_other_kind_are_rejected_naming_why() {
        let config = slave_site_config(false);
        let (mut core, t) = enabled(&config);
        let mut why = Vec::new();
        core.on_force_command(&command(1, t, -2.0), t, &mut |e| why.push(e));
        assert!(matches!(
            why[..],
            [ServoEvent::CommandRejected {
                seq: 1,
                reason: Rejection::WrongKind
            }]
        ));
        let bad = motion(2, t, [f64::NAN, 0.4], [0.0; 2], 0.0);
        core.on_force_command(&bad, t, &mut |e| why.push(e));
        let negative = motion(3, t, [0.25, 0.4], [0.0; 2], -1.0);
        core.on_force_command(&negative, t, &mut |e| why.push(e));
        assert_eq!(core.commands_rejected(), 3);
        let text = Rejection::WrongKind.describe(250.0, core.expects());
        assert!(
            text.contains("motion") && text.contains("network.coupling"),
            "{text}"
        );
        // And a servo that takes Fd refuses a master's motion.
        let (mut local, t) = enabled(&quiet_sensor_config());
        local.on_force_command(&motion(1, t, [0.25, 0.4], [0.0; 2], 0.0), t, &mut |_| {});
        assert_eq!(local.commands_rejected(), 1);
    }

    #[test]
    fn one_master_stream_at_a_time_and_its_sequence_only_rises() {
        let config = slave_site_config(true);
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        let with_stream = |mut c: ForceCommand, stream| {
            c.stream = stream;
            c
        };
        let at_rest = |seq, t| motion(seq, t, [0.25, 0.4], [0.0; 2], 0.0);
        let mut why = Vec::new();
        for k in 0..10u64 {
            let t = t0 + k * MS;
            core.on_force_command(&with_stream(at_rest(k + 1, t), 7), t, &mut |e| why.push(e));
            // A second master, interleaved, at far higher sequence numbers.
            core.on_force_command(&with_stream(at_rest(1_000_000 + k, t), 9), t, &mut |e| {
                why.push(e)
            });
            let st = core.step(&at(t), Ok(s), &mut |_| {}).state;
            assert_eq!(st.cmd_seq, k + 1, "the first master keeps control");
        }
        assert_eq!(core.commands_out_of_stream(), 10);
        assert!(why.iter().all(|e| matches!(
            e,
            ServoEvent::CommandRejected {
                reason: Rejection::OtherStream,
                ..
            }
        )));
        // Backwards within the stream.
        let t = t0 + 10 * MS;
        core.on_force_command(&with_stream(at_rest(5, t), 7), t, &mut |_| {});
        assert_eq!(core.commands_out_of_stream(), 11);
        let st = core.step(&at(t), Ok(s), &mut |_| {}).state;
        assert_eq!(st.cmd_seq, 10);
        assert_eq!(st.commands_out_of_stream, 11);
        // The first master goes silent: once its command is stale, another
        // stream is taken (from seq 1: a new master process).
        let later = t + 25 * MS;
        core.step(&at(later), Ok(s), &mut |_| {});
        let mut started = Vec::new();
        core.on_force_command(&with_stream(at_rest(1, later), 9), later, &mut |e| {
            started.push(e)
        });
        assert!(matches!(
            started[..],
            [ServoEvent::StreamStarted { stream: 9, seq: 1 }]
        ));
        assert_eq!(core.step(&at(later), Ok(s), &mut |_| {}).state.cmd_seq, 1);
    }

    #[test]
    fn a_forged_energy_claim_is_refused_and_repeated_ones_fault_the_link() {
        let config = slave_site_config(true);
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        let p_max = config.network.max_channel_power_w;
        let mut events = Vec::new();
        let mut seq = 0;
        let mut send = |core: &mut Planar, t: u64, e_in: f64, events: &mut Vec<ServoEvent>| {
            seq += 1;
            core.on_heartbeat(&heartbeat(), t);
            core.on_force_command(&motion(seq, t, [0.25, 0.4], [0.0; 2], e_in), t, &mut |e| {
                events.push(e)
            });
            core.step(&at(t), Ok(s), &mut |_| {}).state
        };
        // The stream's first claim is its baseline: nothing credited.
        let st = send(&mut core, t0, 0.5, &mut events);
        assert_eq!(st.port_peer_e_in, 0.0);
        let st = send(&mut core, t0 + MS, 0.501, &mut events);
        assert!((st.port_peer_e_in - 1e-3).abs() < 1e-12);
        // One forgery: refused, the port's budget untouched.
        let t = t0 + 2 * MS;
        let st = send(&mut core, t, 1e6, &mut events);
        assert_eq!(st.energy_claims_refused, 1);
        assert!((st.port_peer_e_in - 1e-3).abs() < 1e-12);
        assert!(matches!(
            events[..],
            [
                ServoEvent::EnergyClaimRefused { .. },
                ServoEvent::CommandRejected {
                    reason: Rejection::EnergyClaim,
                    ..
                }
            ]
        ));
        // Honest claims go on being believed, the budget within the bound.
        for k in 3..100u64 {
            let t = t0 + k * MS;
            let st = send(&mut core, t, 0.501 + 1e-4 * k as f64, &mut events);
            let bound = p_max * (t - t0) as f64 * 1e-9;
            assert!(st.port_peer_e_in <= bound);
            assert_eq!(st.faults, 0);
        }
        // Repeated forgeries: the link faults, its commands go stale, Fd ramps.
        let mut t = t0 + 100 * MS;
        for _ in 0..config.network.refused_claims_fault {
            t += MS;
            send(&mut core, t, 1e6, &mut events);
        }
        assert!(core.faults() & fault::CHANNEL_ENERGY != 0);
        assert!(
            events
                .iter()
                .any(|e| matches!(e, ServoEvent::ChannelFaulted { .. }))
        );
        let honest = send(&mut core, t + MS, 0.52, &mut events);
        assert!(honest.port_peer_e_in < 0.1, "{}", honest.port_peer_e_in);
        core.on_heartbeat(&heartbeat(), t + 30 * MS);
        let st = core.step(&at(t + 30 * MS), Ok(s), &mut |_| {}).state;
        assert!(
            st.flags & flag::COMMAND_STALE != 0,
            "the link's commands are refused"
        );
        assert_eq!(
            core.mode(),
            ServoMode::Enabled,
            "the supervisor safe-stops it"
        );
    }

    #[test]
    fn the_servos_port_never_delivers_more_than_the_master_put_in() {
        // A master that claims no input energy while its motion pulls hard:
        // with TDPA the servo's port dissipates all the coupling would deliver.
        let config = slave_site_config(true);
        let (mut core, t0) = enabled(&config);
        let arm = config.arm.arm();
        let mut s = sensors(&config);
        let mut t = t0;
        for k in 0..400u64 {
            let x = 0.25 - 0.1 * (k as f64) * 1e-3;
            core.on_force_command(
                &motion(k + 1, t, [x, 0.4], [-0.1, 0.0], 0.0),
                t,
                &mut |_| {},
            );
            let st = core.step(&at(t), Ok(s), &mut |_| {}).state;
            assert!(
                st.port_e_out <= st.port_peer_e_in + st.port_e_diss + 1e-12,
                "cycle {k}: out {} in {} diss {}",
                st.port_e_out,
                st.port_peer_e_in,
                st.port_e_diss
            );
            // The robot moves along the pull (as it would under Fd).
            let xd = Vector2::new(-0.05, 0.0);
            let q = arm.inverse_kinematics(&Vector2::new(0.25 - 0.05 * k as f64 * 1e-3, 0.4), true);
            s.q = q.unwrap();
            s.qd = arm.terms(&s.q).jacobian.try_inverse().unwrap() * xd;
            t += MS;
        }
        let e = core.port_energy().unwrap();
        assert!(
            e.e_out > 1e-4,
            "the coupling had energy to deliver: {}",
            e.e_out
        );
        assert!(
            e.e_diss > 0.9 * e.e_out,
            "dissipated {} of {}",
            e.e_diss,
            e.e_out
        );
    }

    #[test]
    fn stale_command_ramps_fd_to_zero_over_the_configured_ramp() {
        let config = quiet_sensor_config();
        let (mut core, t0) = enabled(&config);
        let s = sensors(&config);
        let fd_at = |core: &mut Planar, t: u64| {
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
    fn the_servos_own_stall_does_not_make_the_masters_command_stale() {
        let config = quiet_sensor_config();
        let stale_ms = config.servo.command_stale_ms as u64;
        let stall = 95 * MS;
        assert!(stall > (stale_ms + config.servo.command_ramp_ms as u64) * MS);
        assert!(stall < (config.servo.max_period_ms * 1e6) as u64);
        let s = sensors(&config);
        // Commands every cycle for 100 ms, then the thread stalls for 95 ms:
        // the cycle that ends it covers 95 periods.
        let stalled = |config: &Config| {
            let (mut core, t0) = enabled(config);
            for k in 0..100 {
                let t = t0 + k * MS;
                core.on_heartbeat(&heartbeat(), t);
                core.on_force_command(&command(k + 1, t, -5.0), t, &mut |_| {});
                core.step(&at(t), Ok(s), &mut |_| {});
            }
            (core, t0 + 99 * MS + stall)
        };
        let cycle_after = |t: u64| Cycle {
            now_ns: t,
            period_ns: stall,
        };

        // No command came in while stalled (the master answers states, and
        // none were published): Fd is held, not ramped away.
        let (mut core, t) = stalled(&config);
        core.on_heartbeat(&heartbeat(), t);
        let st = core.step(&cycle_after(t), Ok(s), &mut |_| {}).state;
        assert_eq!(st.fd[0], -5.0, "Fd after the stall");
        assert_eq!(st.flags & flag::COMMAND_STALE, 0);
        assert_eq!(core.commands_stale(), 0);
        // A master that is really gone still goes stale after the stale
        // time of the servo running, and Fd ramps from there.
        let mut fd_at = |t: u64| {
            core.on_heartbeat(&heartbeat(), t);
            core.step(&at(t), Ok(s), &mut |_| {}).state.fd[0]
        };
        for k in 1..stale_ms {
            assert_eq!(fd_at(t + k * MS), -5.0, "{k} ms after the stall");
        }
        let ramping = fd_at(t + (stale_ms + 25) * MS);
        assert!(
            (ramping + 2.5).abs() < 0.3,
            "halfway through the ramp: {ramping}"
        );
        assert_eq!(fd_at(t + (stale_ms + 60) * MS), 0.0);

        // The answer the master sent just before the stall, read after it:
        // fresh. One sent 30 ms before the stall began, read only after it
        // (a flush): stale, as it would have been on time.
        for (sent_before_stall_ms, fresh) in [(0, true), (30, false)] {
            let (mut core, t) = stalled(&config);
            let sent = t - stall - sent_before_stall_ms * MS;
            core.on_heartbeat(&heartbeat(), t);
            core.on_force_command(&command(1000, sent, -7.0), t, &mut |_| {});
            let st = core.step(&cycle_after(t), Ok(s), &mut |_| {}).state;
            assert_eq!(
                st.flags & flag::COMMAND_STALE == 0,
                fresh,
                "a command sent {sent_before_stall_ms} ms before the stall"
            );
            assert_eq!(st.fd[0] == -7.0, fresh);
        }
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
            out.state.qm_dot,
            [0.0; mbfc_protocol::MAX_JOINTS],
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
        let mut core = ServoCore::new(&CoreSettings::planar(&config), false, 0);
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
        let mut core = ServoCore::new(&CoreSettings::planar(&config), false, 0);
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
    use mbfc_control::Vector2;

    fn at(t_ns: u64) -> Cycle {
        Cycle {
            now_ns: t_ns,
            period_ns: 1_000_000,
        }
    }

    #[test]
    fn a_frozen_force_reading_is_a_fault_a_noisy_one_is_not() {
        let config = Config::default();
        let mut core = ServoCore::new(&CoreSettings::planar(&config), true, 0);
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
