//! The teleop master process. On each ServoState it computes the
//! position–position coupling `Fd = kp (xm − xs) + kd (vm − vs)` against its
//! own (simulated) hand and publishes a ForceCommand; Fd is also the force the
//! operator would feel. Master time runs only while the servo is enabled and
//! alive: while the servo is lost the master holds, and it resumes when the
//! servo returns.
//!
//! The master's motion is its profile, a simulated hand pulled along it
//! (`master.hand = "impedance"`), or a haptic device's driver ([`device`],
//! `master.hand = "device"`). Every cycle it answers on
//! [`proto::MASTER_HAND`] with the hand it used and the force on it.

pub mod device;
pub mod lines;
pub mod profile;

use device::{DeviceInput, DeviceStatus};
use iceoryx2::prelude::*;
use mbfc_config::Config;
use mbfc_config::HandModel;
use mbfc_control::{
    EnergyClaims, ForcePort, ForcePortParams, ForceSample, PortEnergy, PositionCoupling, Vector3,
};
use mbfc_protocol as proto;
use mbfc_protocol::{
    CommandKind, ForceCommand, HandSource, HandState, LinkStatus, ServoMode, ServoState,
};
pub use mbfc_rt::Stops;
use mbfc_sim::{HandParams, OperatorHand};
use profile::Profile;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Clone, clap::Args)]
pub struct MasterArgs {
    #[command(flatten)]
    pub config: mbfc_config::cli::ConfigArgs,
    /// paper | hold | sine | csv:FILE (default: master.profile of the config).
    #[arg(long)]
    pub profile: Option<String>,
}

/// What the master process uses of the configuration, built once at the
/// edge from the validated [`Config`].
#[derive(Debug, Clone, PartialEq)]
pub struct MasterSettings {
    /// The iceoryx2 domain.
    pub domain: String,
    /// The CPU of the soft-real-time processes.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of its loop (`rt.soft_priority`), if any.
    pub priority: Option<u8>,
    pub coupling: PositionCoupling,
    /// The motion profile's name (paper | hold | sine | csv:FILE)…
    pub profile: String,
    /// …and its parameters.
    pub motion: mbfc_config::MasterConfig,
    /// No ServoState for this long: servo lost, the master holds.
    pub servo_lost: Duration,
    /// The operator's hand as an impedance, or `None`: the profile exactly
    /// (or the device).
    pub hand: Option<HandParams>,
    /// The hand comes from a haptic device's driver; held after this long
    /// without a sample. `None`: the master's own hand or profile.
    pub device_lost: Option<Duration>,
    /// The servo at another site couples to this master's motion
    /// ([`Config::coupling_at_servo`]): the master site's port of the channel,
    /// its damper on the hand set from the configured round trip…
    pub port: Option<ForcePortParams>,
    /// …and then from the bridge's measured one, `b = gain · kp · rtt`
    /// (`network.master_damping_gain`; 0: none).
    pub damping_gain: f64,
    /// The servo's port's E_in may rise no faster than this, W…
    pub max_channel_power_w: f64,
    /// …and this many refused claims within a second fault the link.
    pub refused_claims_fault: usize,
    /// The servo's period, ns: the claims' slack.
    pub period_ns: u64,
}

impl MasterSettings {
    /// `profile` overrides `master.profile`.
    pub fn from_config(c: &Config, profile: Option<String>) -> Self {
        MasterSettings {
            domain: c.ipc.domain.clone(),
            cpu: c.rt.other_cpu(),
            priority: c.rt.soft_rt_priority(),
            coupling: PositionCoupling {
                kp: c.teleop.kp,
                kd: c.teleop.kd,
            },
            profile: profile.unwrap_or_else(|| c.master.profile.clone()),
            motion: c.master.clone(),
            servo_lost: Duration::from_secs_f64(c.master.servo_lost_ms * 1e-3),
            hand: (c.master.hand == HandModel::Impedance).then_some(HandParams {
                mass: c.master.hand_mass_kg,
                damping: c.master.hand_damping,
                stiffness: c.master.hand_stiffness,
            }),
            device_lost: (c.master.hand == HandModel::Device)
                .then(|| Duration::from_secs_f64(c.master.device_lost_ms * 1e-3)),
            // The dampers on the hand are bounded by the hand's mass, as offline.
            port: c
                .coupling_at_servo()
                .then(|| mbfc_scenario::teleop::force_port_params(c, c.master.hand_mass_kg)),
            damping_gain: if c.coupling_at_servo() {
                mbfc_scenario::teleop::master_damping_gain(c)
            } else {
                0.0
            },
            max_channel_power_w: c.network.max_channel_power_w,
            refused_claims_fault: c.network.refused_claims_fault as usize,
            period_ns: c.control.period_ns(),
        }
    }
}

pub fn main(args: MasterArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let settings = MasterSettings::from_config(&config, args.profile);
    // Check the profile now (a bad CSV is bad input), against the configured start.
    if let Err(e) = Profile::parse(
        &settings.profile,
        &settings.motion,
        Vector3::new(
            config.telerobotic.start[0],
            config.telerobotic.start[1],
            0.0,
        ),
    ) {
        eprintln!("mbfc master: {e}");
        return ExitCode::from(mbfc_config::cli::EXIT_BAD_INPUT);
    }
    let result = Stops::on_signals()
        .map_err(MasterError::from)
        .and_then(|stops| run(&settings, &stops));
    mbfc_rt::lifecycle::exit("mbfc master", result, 1)
}

/// The master's clock and hand, separate from IPC so it can be tested.
pub struct MasterCore {
    coupling: PositionCoupling,
    profile_name: String,
    motion: mbfc_config::MasterConfig,
    profile: Option<Profile>,
    /// The operator's hand as an impedance (`master.hand = "impedance"`),
    /// placed at the profile's start when it begins; `None` until then, and
    /// always for the position source.
    hand_params: Option<HandParams>,
    hand: Option<OperatorHand<3>>,
    /// The hand from a haptic device (`master.hand = "device"`), held at
    /// `rest` (where the slave was when first enabled) until its first sample.
    device: Option<DeviceInput>,
    rest: Vector3<f64>,
    /// The master site's port of the channel, when the servo couples
    /// ([`CommandKind::Motion`]); `None`: the master couples and sends Fd.
    port: Option<ForcePort<3>>,
    port_params: Option<ForcePortParams>,
    damping_gain: f64,
    /// The servo port's E_in, believed only as far as physics allows; a
    /// restarted servo (its sequence began again) is a new stream.
    claims: EnergyClaims,
    last_state_seq: Option<u64>,
    link_faulted: bool,
    /// Master time advanced so far (only while the servo is enabled and alive).
    master_t: f64,
    last_advance_ns: Option<u64>,
    pub holding: bool,
}

/// One ForceCommand's content, and what the operator's hand feels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coupled {
    pub kind: CommandKind,
    /// The coupling force on the slave (Force), zero for Motion.
    pub fd: Vector3<f64>,
    /// The master's motion: the profile, or the hand.
    pub xm: Vector3<f64>,
    pub vm: Vector3<f64>,
    pub master_t: f64,
    /// The force on the hand: the channel's, after the master port's damper,
    /// and the master's own damper when the servo couples; for a position
    /// source, what it would feel.
    pub hand_force: Vector3<f64>,
    /// The master port's energies (zero when the master couples itself).
    pub energy: PortEnergy,
}

/// Hand steps no longer than this: a burst of late states is integrated in
/// small steps, not one long one.
const HAND_MAX_STEP_S: f64 = 1e-3;

impl MasterCore {
    pub fn new(settings: &MasterSettings) -> Self {
        MasterCore {
            coupling: settings.coupling,
            profile_name: settings.profile.clone(),
            motion: settings.motion.clone(),
            profile: None,
            hand_params: settings.hand,
            hand: None,
            device: settings.device_lost.map(DeviceInput::new),
            rest: Vector3::zeros(),
            port: settings.port.map(ForcePort::new),
            port_params: settings.port,
            damping_gain: settings.damping_gain,
            claims: EnergyClaims::new(
                settings.max_channel_power_w,
                settings.period_ns,
                settings.refused_claims_fault,
            ),
            last_state_seq: None,
            link_faulted: false,
            master_t: 0.0,
            last_advance_ns: None,
            holding: false,
        }
    }

    pub fn master_time(&self) -> f64 {
        self.master_t
    }

    pub fn kind(&self) -> CommandKind {
        if self.port.is_some() {
            CommandKind::Motion
        } else {
            CommandKind::Force
        }
    }

    /// Where the hand comes from, for the master's answers.
    pub fn source(&self) -> HandSource {
        if self.device.is_some() {
            HandSource::Device
        } else {
            HandSource::Simulated
        }
    }

    /// The device input, with `master.hand = "device"`.
    pub fn device(&self) -> Option<&DeviceInput> {
        self.device.as_ref()
    }

    /// A device sample received at `now_ns`; refused (and counted) if it is
    /// not a device's, not finite or stale. Ignored with another hand model.
    pub fn offer_device(&mut self, s: &HandState, now_ns: u64) -> Result<(), device::Refusal> {
        match &mut self.device {
            Some(d) => d.offer(s, now_ns),
            None => Ok(()),
        }
    }

    /// The round trip the bridge measured (s): the master's damper on the
    /// hand follows it. Returns the damping now in use (N s/m), `None`
    /// without a damper to set.
    pub fn on_round_trip(&mut self, round_trip_s: f64) -> Option<f64> {
        let (port, params) = (self.port.as_mut()?, self.port_params?);
        if self.damping_gain <= 0.0 || !round_trip_s.is_finite() {
            return None;
        }
        port.set_damping(ForcePortParams::injected_damping(
            self.damping_gain,
            self.coupling.kp,
            round_trip_s,
            params.alpha_max,
        ));
        Some(port.damping())
    }

    /// The servo's energy claims refused so far.
    pub fn claims_refused(&self) -> u64 {
        self.claims.refused()
    }

    /// The servo's claims were refused repeatedly: the master stops
    /// commanding (the robot's site then stops on a lost master).
    pub fn link_faulted(&self) -> bool {
        self.link_faulted
    }

    /// The master's damper on the hand in use (N s/m; 0: none).
    pub fn hand_damping(&self) -> f64 {
        self.port.as_ref().map_or(0.0, |p| p.damping())
    }

    /// The servo went silent: stop the clock until it returns.
    pub fn servo_lost(&mut self) {
        self.holding = true;
        self.last_advance_ns = None;
    }

    /// Couple against this ServoState, received at `now_ns`.
    pub fn on_state(
        &mut self,
        st: &ServoState,
        now_ns: u64,
    ) -> Result<Coupled, profile::ProfileError> {
        self.holding = false;
        let kind = self.kind();
        let xs = Vector3::from(st.x);
        let vs = Vector3::from(st.xd);
        let enabled = st.mode == ServoMode::Enabled as u8;
        if let Some(port) = &mut self.port {
            if self.last_state_seq.is_some_and(|last| st.seq <= last) {
                self.claims.new_stream();
            }
            self.last_state_seq = Some(st.seq);
            // Every state carries the servo port's energy, enabled or not;
            // a state whose claim is refused is not coupled to at all.
            match self.claims.judge(st.port_e_in, st.t_ns) {
                Ok(credited) => port.receive(&ForceSample {
                    seq: st.seq,
                    force: Vector3::from(st.coupling_force),
                    e_in: credited,
                }),
                Err(_) => {
                    if self.claims.repeated(st.t_ns) {
                        self.link_faulted = true;
                    }
                }
            }
        }
        let mut dt = 0.0;
        if !enabled {
            // Not driving the robot: the hand rests where the slave is.
            self.last_advance_ns = None;
            if self.profile.is_none() {
                return Ok(Coupled {
                    kind,
                    fd: Vector3::zeros(),
                    xm: xs,
                    vm: Vector3::zeros(),
                    master_t: self.master_t,
                    hand_force: Vector3::zeros(),
                    energy: self.port.map(|p| *p.energy()).unwrap_or_default(),
                });
            }
        }
        if self.profile.is_none() {
            // The profile starts from wherever the slave is when first enabled.
            let profile = Profile::parse(&self.profile_name, &self.motion, xs)?;
            self.rest = xs;
            self.hand = self
                .hand_params
                .map(|h| OperatorHand::new(h, profile.at(0.0).0));
            self.profile = Some(profile);
        }
        if enabled {
            if let Some(last) = self.last_advance_ns {
                dt = now_ns.saturating_sub(last) as f64 * 1e-9;
                self.master_t += dt;
            }
            self.last_advance_ns = Some(now_ns);
        }
        let (x_ref, v_ref) = self
            .profile
            .as_ref()
            .map_or((xs, Vector3::zeros()), |p| p.at(self.master_t));
        let (xm, vm) = match (&mut self.device, &self.hand) {
            (Some(d), _) => d.motion(now_ns, self.rest),
            (None, Some(h)) => (h.position(), h.velocity()),
            (None, None) => (x_ref, v_ref),
        };
        let (fd, hand_force, energy) = match &mut self.port {
            Some(port) => {
                let out = port.step(&xm, &vm, dt, st.seq);
                (Vector3::zeros(), out.force, out.energy)
            }
            None => {
                let fd = self.coupling.force(&xm, &vm, &xs, &vs);
                (fd, -fd, PortEnergy::default())
            }
        };
        if let Some(h) = &mut self.hand {
            // The hand moves under the force over the time that passed, in
            // steps the integrator is accurate for, toward this instant's profile.
            let steps = (dt / HAND_MAX_STEP_S).ceil().max(1.0);
            let h_dt = dt / steps;
            for _ in 0..steps as usize {
                h.step(&x_ref, &v_ref, &hand_force, h_dt);
            }
        }
        Ok(Coupled {
            kind,
            fd,
            xm,
            vm,
            master_t: self.master_t,
            hand_force,
            energy,
        })
    }
}

/// Why the master stopped before it was asked to.
#[derive(Debug, thiserror::Error)]
pub enum MasterError {
    /// iceoryx2 refused a node, service or port.
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    #[error("cannot create a WaitSet: {0}")]
    WaitSet(#[source] iceoryx2::waitset::WaitSetCreateError),
    #[error("cannot attach the servo event: {0}")]
    Attach(#[source] iceoryx2::waitset::WaitSetAttachmentError),
    #[error("WaitSet failed: {0}")]
    Wait(#[source] iceoryx2::waitset::WaitSetRunError),
    /// The master's motion could not be evaluated.
    #[error(transparent)]
    Profile(#[from] profile::ProfileError),
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

/// The master's iceoryx2 ports.
struct Ports {
    // Kept alive for the ports' lifetime.
    _node: Node<ipc::Service>,
    /// It couples against the newest state only.
    states: proto::Subscriber<ServoState>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    commands: proto::Publisher<ForceCommand>,
    /// The hand it used and the force to display on it, every cycle, for a
    /// device to render (and `mbfc topic echo`, whatever moves the master).
    hand_out: proto::Publisher<HandState>,
    /// `master.hand = "device"`: the device's samples.
    device_in: Option<proto::Subscriber<HandState>>,
    /// The round trip this site's bridge measures sets the damper on the hand.
    link: Option<proto::Subscriber<LinkStatus>>,
    /// A bridge to a remote servo wakes on it to forward each command at once.
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl Ports {
    fn open(settings: &MasterSettings) -> Result<Ports, MasterError> {
        use proto::Reading::Newest;
        let cfg = proto::ipc_config(&settings.domain)?;
        let node = proto::create_node(&cfg, proto::node::MASTER)?;
        let device_in = match settings.device_lost {
            Some(_) => Some(proto::subscriber(&node, &proto::HAND_DEVICE, Newest)?),
            None => None,
        };
        let link = if settings.damping_gain > 0.0 {
            Some(proto::subscriber(&node, &proto::LINK_STATUS, Newest)?)
        } else {
            None
        };
        let notifier = proto::open_event(&node, proto::MASTER_EVENT)?
            .notifier_builder()
            .create()
            .map_err(|e| proto::ProtocolError::port(proto::MASTER_EVENT, e))?;
        Ok(Ports {
            states: proto::subscriber(&node, &proto::SERVO_STATE, Newest)?,
            listener: proto::servo_event_listener(&node)?,
            commands: proto::publisher(&node, &proto::FORCE_COMMAND)?,
            hand_out: proto::publisher(&node, &proto::MASTER_HAND)?,
            device_in,
            link,
            notifier,
            _node: node,
        })
    }

    /// The newest servo state since the last cycle, if any.
    fn newest_state(&self) -> Option<ServoState> {
        let mut newest = None;
        while let Ok(Some(s)) = self.states.receive() {
            newest = Some(*s);
        }
        newest
    }
}

/// The master's loop: its core, its ports and what it has told the operator.
struct Session<'a> {
    settings: &'a MasterSettings,
    ports: &'a Ports,
    lines: lines::Lines,
    core: MasterCore,
    seq: u64,
    /// The servo follows one master's stream at a time: this run's.
    stream: u64,
    said: Said,
}

/// What the master has already said, so each line comes once (or once a second).
#[derive(Default)]
struct Said {
    damping: Option<f64>,
    link_fault: bool,
    last_line: u64,
    last_feel: Vector3<f64>,
    was_holding: bool,
    device: Option<DeviceStatus>,
    refusals: u64,
    last_refusal: Option<device::Refusal>,
}

/// Whether the rest of the cycle runs.
#[derive(PartialEq, Eq)]
enum Flow {
    Continue,
    /// The link faulted on this state: nothing more this cycle.
    Skip,
}

/// Couple the hand to each servo state until `stops` says so: one
/// [`ForceCommand`] (and one [`HandState`] for a device) per state.
pub fn run(settings: &MasterSettings, stops: &Stops) -> Result<(), MasterError> {
    mbfc_rt::lifecycle::soft_real_time("mbfc master", settings.cpu, settings.priority);
    let ports = Ports::open(settings)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(MasterError::WaitSet)?;
    let guard = waitset
        .attach_deadline(&ports.listener, settings.servo_lost)
        .map_err(MasterError::Attach)?;
    let mut session = Session::new(settings, &ports);
    while !stops.stop_requested() {
        let mut missed = false;
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_missed_deadline(&guard) {
                        missed = true;
                    }
                    CallbackProgression::Continue
                },
                Duration::from_millis(20),
            )
            .map_err(MasterError::Wait)?;
        let _ = ports.listener.try_wait(|_| {});
        let now = mbfc_rt::now_ns();
        session.read_device(now);
        session.read_link();
        if session.on_state(ports.newest_state(), missed, now)? == Flow::Skip {
            continue;
        }
        session.say_each_second(now);
    }
    Ok(())
}

impl<'a> Session<'a> {
    fn new(settings: &'a MasterSettings, ports: &'a Ports) -> Session<'a> {
        let lines = lines::Lines::start();
        let core = MasterCore::new(settings);
        if core.hand_damping() > 0.0 {
            lines.say(format!(
                "mbfc master: damping the hand with {:.1} N s/m for the configured round trip, \
                 until the bridge measures it",
                core.hand_damping()
            ));
        }
        match settings.device_lost {
            Some(lost) => lines.say(format!(
                "mbfc master: the hand from a device on {} (held after {} ms without a sample); \
                 waiting for the servo",
                proto::HAND_DEVICE.service,
                lost.as_millis()
            )),
            None => lines.say(format!(
                "mbfc master: profile {}; waiting for the servo",
                settings.profile
            )),
        }
        Session {
            settings,
            ports,
            lines,
            core,
            seq: 0,
            stream: proto::random_id(),
            said: Said::default(),
        }
    }

    /// Every device sample since the last cycle, offered to the core.
    fn read_device(&mut self, now: u64) {
        if let Some(sub) = &self.ports.device_in {
            while let Ok(Some(s)) = sub.receive() {
                if let Err(r) = self.core.offer_device(&s, now) {
                    self.said.last_refusal = Some(r);
                }
            }
        }
    }

    /// The newest round trip the bridge measured sets the hand's damper.
    fn read_link(&mut self) {
        let Some(sub) = &self.ports.link else {
            return;
        };
        let mut rtt_ns = None;
        while let Ok(Some(l)) = sub.receive() {
            if l.rtt_samples > 0 {
                rtt_ns = Some(l.rtt_ns);
            }
        }
        if let Some(b) = rtt_ns.and_then(|r| self.core.on_round_trip(r as f64 * 1e-9))
            && self
                .said
                .damping
                .is_none_or(|said| (b - said).abs() > 0.1 * said.max(1.0))
        {
            self.lines.say(format!(
                "mbfc master: round trip {:.1} ms: damping the hand with {b:.1} N s/m",
                rtt_ns.unwrap_or(0) as f64 * 1e-6
            ));
            self.said.damping = Some(b);
        }
    }

    /// Answer the newest state (a command), or hold when the servo is lost.
    fn on_state(
        &mut self,
        newest: Option<ServoState>,
        missed: bool,
        now: u64,
    ) -> Result<Flow, MasterError> {
        match newest {
            Some(_) if self.core.link_faulted() && !self.said.link_fault => {
                self.lines.say(format!(
                    "mbfc master: link faulted (channel-energy): {} energy claims of the \
                     servo refused, repeatedly; no more commands (the robot's site stops \
                     on a lost master)",
                    self.core.claims_refused()
                ));
                self.said.link_fault = true;
            }
            Some(_) if self.core.link_faulted() => {}
            Some(st) if st.mode != ServoMode::Off as u8 => {
                let c = self.core.on_state(&st, now)?;
                if self.core.link_faulted() {
                    return Ok(Flow::Skip);
                }
                self.publish(&st, &c);
                self.say_after_command(&c);
            }
            _ if missed && !self.core.holding => {
                self.core.servo_lost();
                self.said.was_holding = true;
                self.lines.say(format!(
                    "mbfc master: servo lost; holding at master time {:.3} s",
                    self.core.master_time()
                ));
            }
            _ => {}
        }
        Ok(Flow::Continue)
    }

    /// The command answering `st`, and the hand it used for a device.
    fn publish(&mut self, st: &ServoState, c: &Coupled) {
        self.seq += 1;
        let cmd = ForceCommand {
            seq: self.seq,
            t_ns: mbfc_rt::now_ns(),
            stream: self.stream,
            state_seq: st.seq,
            task_dim: st.task_dim,
            kind: c.kind as u8,
            fd: c.fd.into(),
            x_master: c.xm.into(),
            xd_master: c.vm.into(),
            e_in: c.energy.e_in,
            e_out: c.energy.e_out,
            e_diss: c.energy.e_diss,
            peer_e_in: c.energy.peer_e_in,
            hand_force: c.hand_force.into(),
        };
        let _ = self.ports.commands.send_copy(cmd);
        let _ = self.ports.notifier.notify();
        let _ = self.ports.hand_out.send_copy(HandState {
            seq: self.seq,
            t_ns: mbfc_rt::now_ns(),
            force_seq: st.seq,
            task_dim: st.task_dim,
            source: self.core.source() as u8,
            x: c.xm.into(),
            xd: c.vm.into(),
            force: c.hand_force.into(),
            e_in: c.energy.e_in,
            e_out: c.energy.e_out,
            e_diss: c.energy.e_diss,
            peer_e_in: c.energy.peer_e_in,
        });
        self.said.last_feel = c.hand_force;
    }

    /// The device's status when it changed; the servo back after a hold.
    fn say_after_command(&mut self, c: &Coupled) {
        if let Some(d) = self.core.device()
            && Some(d.status()) != self.said.device
        {
            say_device(
                &self.lines,
                d.status(),
                self.said.device,
                c,
                &self.settings.device_lost,
            );
            self.said.device = Some(d.status());
        }
        if self.said.was_holding {
            self.lines.say(format!(
                "mbfc master: servo back; resuming at master time {:.3} s",
                self.core.master_time()
            ));
            self.said.was_holding = false;
        }
    }

    /// Once a second: the device's refused samples, and what the operator feels.
    fn say_each_second(&mut self, now: u64) {
        if now.saturating_sub(self.said.last_line) <= 1_000_000_000 {
            return;
        }
        self.said.last_line = now;
        if let Some(d) = self.core.device()
            && d.refused > self.said.refusals
        {
            // At most once a second, however fast a broken driver sends.
            self.lines.say(format!(
                "mbfc master: refused {} device sample(s) in the last second ({} in all, {} \
                 accepted); the last: {}",
                d.refused - self.said.refusals,
                d.refused,
                d.accepted,
                self.said
                    .last_refusal
                    .as_ref()
                    .map_or(String::new(), |r| r.to_string())
            ));
            self.said.refusals = d.refused;
        }
        self.lines.say(format!(
            "mbfc master: t {:.2} s, operator feels ({:+.2}, {:+.2}) N{}",
            self.core.master_time(),
            self.said.last_feel.x,
            self.said.last_feel.y,
            if self.core.holding {
                " (holding: servo lost)"
            } else {
                ""
            }
        ));
    }
}

/// One line when the device's status changes (not every cycle).
fn say_device(
    lines: &lines::Lines,
    now: DeviceStatus,
    was: Option<DeviceStatus>,
    c: &Coupled,
    lost: &Option<Duration>,
) {
    let lost_ms = lost.map_or(0, |d| d.as_millis());
    match now {
        DeviceStatus::Live => lines.say(format!(
            "mbfc master: device {} at ({:+.4}, {:+.4}) m",
            if was == Some(DeviceStatus::Lost) {
                "back; moving with it"
            } else {
                "connected; moving with it"
            },
            c.xm.x,
            c.xm.y
        )),
        DeviceStatus::Lost => lines.say(format!(
            "mbfc master: device lost (no sample for {lost_ms} ms); holding the hand at \
             ({:+.4}, {:+.4}) m, the slave stays put",
            c.xm.x, c.xm.y
        )),
        DeviceStatus::Waiting => lines.say(format!(
            "mbfc master: no device sample yet; the hand is held where the slave is, \
             ({:+.4}, {:+.4}) m",
            c.xm.x, c.xm.y
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point of the plane the planar tests move in.
    fn v3(x: f64, y: f64) -> Vector3<f64> {
        Vector3::new(x, y, 0.0)
    }

    fn state(mode: ServoMode, x: [f64; 2]) -> ServoState {
        ServoState {
            mode: mode as u8,
            x: [x[0], x[1], 0.0],
            ..ServoState::default()
        }
    }

    #[test]
    fn master_time_runs_only_while_enabled_and_holds_while_the_servo_is_lost() {
        let config = Config::default();
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, Some("paper".into())));
        let s = 1_000_000_000u64;
        // Standby: no force, no time.
        let c = m
            .on_state(&state(ServoMode::Standby, [0.25, 0.4]), s)
            .unwrap();
        assert_eq!(c.fd, Vector3::zeros());
        for k in 0..=500 {
            m.on_state(
                &state(ServoMode::Enabled, [0.25, 0.4]),
                2 * s + k * 1_000_000,
            )
            .unwrap();
        }
        assert!((m.master_time() - 0.5).abs() < 1e-9);
        m.servo_lost();
        // Back after 3 s away: the clock did not run meanwhile.
        let c = m
            .on_state(&state(ServoMode::Enabled, [0.25, 0.4]), 6 * s)
            .unwrap();
        assert!((c.master_t - 0.5).abs() < 1e-9, "held at {}", c.master_t);
        m.on_state(&state(ServoMode::Enabled, [0.25, 0.4]), 6 * s + 1_000_000)
            .unwrap();
        assert!((m.master_time() - 0.501).abs() < 1e-9);
        // The paper's hand is ahead of a slave that has not moved: pulls in −x.
        assert!(c.fd.x < 0.0 && c.fd.y.abs() < 1e-9, "{}", c.fd);
    }

    #[test]
    fn a_remote_masters_hand_is_pushed_by_the_force_fed_back_within_the_servos_energy() {
        let mut config = Config::default();
        config.bridge.role = mbfc_config::BridgeRole::Master;
        config.master.hand = HandModel::Impedance;
        config.network.tdpa = true;
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, Some("hold".into())));
        assert_eq!(m.kind(), CommandKind::Motion);
        let s = 1_000_000_000u64;
        let mut energy = PortEnergy::default();
        for k in 0..200u64 {
            // The servo reports a coupling force of +5 N on the slave (so −5 N
            // on the hand) and has put in 1 mJ at its port.
            let st = ServoState {
                seq: k + 1,
                coupling_force: [5.0, 0.0, 0.0],
                port_e_in: 1e-3,
                ..state(ServoMode::Enabled, [0.25, 0.4])
            };
            let c = m.on_state(&st, s + k * 1_000_000).unwrap();
            assert_eq!(c.fd, Vector3::zeros(), "the servo couples, not the master");
            // The damper only ever takes from the push, never adds to it.
            assert!(c.hand_force.x >= -5.0 - 1e-9, "{}", c.hand_force.x);
            energy = c.energy;
            assert!(
                energy.e_out <= energy.peer_e_in + energy.e_diss + 1e-12,
                "cycle {k}"
            );
        }
        // The hand yielded to the push; all the channel gave it beyond the
        // servo's 1 mJ was dissipated.
        let xm = m.hand.unwrap().position();
        assert!(xm.x < 0.25, "hand at {}", xm.x);
        assert!(energy.e_out > 1e-3 && energy.e_diss > 0.0, "{energy:?}");
    }

    fn device_master() -> MasterCore {
        let mut config = Config::default();
        config.bridge.role = mbfc_config::BridgeRole::Master;
        config.master.hand = HandModel::Device;
        config.master.device_lost_ms = 20.0;
        config.network.tdpa = true;
        MasterCore::new(&MasterSettings::from_config(&config, None))
    }

    fn sample(seq: u64, t_ns: u64, x: f64, xd: f64) -> HandState {
        HandState {
            seq,
            t_ns,
            source: HandSource::Device as u8,
            task_dim: 2,
            x: [x, 0.4, 0.0],
            xd: [xd, 0.0, 0.0],
            ..HandState::default()
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_device_moves_the_master_and_gets_the_force_after_the_damper() {
        let mut m = device_master();
        assert_eq!(
            (m.kind(), m.source()),
            (CommandKind::Motion, HandSource::Device)
        );
        let t0 = 1_000_000_000u64;
        let st = |k: u64| ServoState {
            seq: k + 1,
            coupling_force: [5.0, 0.0, 0.0],
            port_e_in: 1e-3,
            ..state(ServoMode::Enabled, [0.25, 0.4])
        };
        // Before its first sample the hand is held where the slave is.
        let c = m.on_state(&st(0), t0).unwrap();
        assert_eq!(m.device().unwrap().status(), DeviceStatus::Waiting);
        assert_eq!((c.xm, c.vm), (v3(0.25, 0.4), Vector3::zeros()));
        for k in 1..300u64 {
            let now = t0 + k * MS;
            // The device pulls away in −x at 0.1 m/s; two samples a cycle, newest wins.
            let x = 0.25 - 1e-4 * k as f64;
            m.offer_device(&sample(2 * k, now, x + 1.0, 0.0), now)
                .unwrap();
            m.offer_device(&sample(2 * k + 1, now, x, -0.1), now)
                .unwrap();
            let c = m.on_state(&st(k), now).unwrap();
            assert_eq!(m.device().unwrap().status(), DeviceStatus::Live);
            assert_eq!((c.xm.x, c.vm.x), (x, -0.1), "cycle {k}");
            // The force on the hand: the −5 N push, only ever reduced by the damper.
            assert!(
                (-5.0 - 1e-9..=1e-9).contains(&c.hand_force.x),
                "{}",
                c.hand_force.x
            );
            assert!(c.energy.e_out <= c.energy.peer_e_in + c.energy.e_diss + 1e-12);
        }
        assert_eq!(m.device().unwrap().accepted, 598);
    }

    #[test]
    fn a_servos_forged_energy_claim_is_refused_and_repeated_ones_fault_the_link() {
        let mut config = Config::default();
        config.bridge.role = mbfc_config::BridgeRole::Master;
        config.network.tdpa = true;
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, None));
        let t0 = 1_000_000_000u64;
        let st = |k: u64, e_in: f64| ServoState {
            seq: k + 1,
            t_ns: t0 + k * MS,
            port_e_in: e_in,
            ..state(ServoMode::Enabled, [0.25, 0.4])
        };
        m.on_state(&st(0, 0.0), t0).unwrap();
        let c = m.on_state(&st(1, 1e-3), t0 + MS).unwrap();
        assert!((c.energy.peer_e_in - 1e-3).abs() < 1e-12);
        let c = m.on_state(&st(2, 1e6), t0 + 2 * MS).unwrap();
        assert!((c.energy.peer_e_in - 1e-3).abs() < 1e-12, "{:?}", c.energy);
        assert_eq!(m.claims_refused(), 1);
        assert!(!m.link_faulted());
        for k in 3..3 + config.network.refused_claims_fault as u64 {
            m.on_state(&st(k, 1e6), t0 + k * MS).unwrap();
        }
        assert!(m.link_faulted());
        // A restarted servo (its sequence begins again) is a new stream, not a fall.
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, None));
        m.on_state(&st(10, 0.0), t0).unwrap();
        m.on_state(&st(11, 0.5), t0 + MS).unwrap();
        m.on_state(&st(0, 0.0), t0 + 2 * MS).unwrap();
        assert_eq!(m.claims_refused(), 0);
    }

    #[test]
    fn the_hand_is_damped_by_the_round_trip_configured_then_measured_outside_the_channel() {
        let mut config = Config::default();
        config.bridge.role = mbfc_config::BridgeRole::Master;
        config.master.hand = HandModel::Device;
        config.network.tdpa = true;
        config.network.round_trip_ms = 200.0;
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, None));
        // b = 0.5 · kp 100 · 0.2 s.
        assert!(
            (m.hand_damping() - 10.0).abs() < 1e-9,
            "{}",
            m.hand_damping()
        );
        let t0 = 1_000_000_000u64;
        // A servo with energy to spare (its first claim is the baseline):
        // the channel's own damper stays idle.
        let st = |k: u64| ServoState {
            seq: k + 1,
            t_ns: t0 + k * MS,
            coupling_force: [5.0, 0.0, 0.0],
            port_e_in: if k == 0 { 0.0 } else { 0.5 },
            ..state(ServoMode::Enabled, [0.25, 0.4])
        };
        m.on_state(&st(0), t0).unwrap();
        m.offer_device(&sample(1, t0 + MS, 0.25, -0.1), t0 + MS)
            .unwrap();
        let c = m.on_state(&st(1), t0 + MS).unwrap();
        // −5 N from the channel, +10 N s/m · 0.1 m/s against the motion.
        assert!((c.hand_force.x - (-4.0)).abs() < 1e-9, "{}", c.hand_force.x);
        // The channel books only its own 5 N · 0.1 m/s · 1 ms.
        assert!((c.energy.e_out - 5e-4).abs() < 1e-12, "{:?}", c.energy);
        assert_eq!(c.energy.e_diss, 0.0);
        // The bridge measures 400 ms: twice the damping.
        assert_eq!(m.on_round_trip(0.4), Some(20.0));
        m.offer_device(&sample(2, t0 + 2 * MS, 0.2499, -0.1), t0 + 2 * MS)
            .unwrap();
        let c = m.on_state(&st(2), t0 + 2 * MS).unwrap();
        assert!((c.hand_force.x - (-3.0)).abs() < 1e-9, "{}", c.hand_force.x);
        // A position source cannot sway: nothing to damp.
        let mut position = config.clone();
        position.master.hand = HandModel::Position;
        let mut m = MasterCore::new(&MasterSettings::from_config(&position, None));
        assert_eq!(m.hand_damping(), 0.0);
        assert_eq!(m.on_round_trip(0.4), None);
        // Without TDPA the master adds nothing of its own.
        config.network.tdpa = false;
        let mut m = MasterCore::new(&MasterSettings::from_config(&config, None));
        assert_eq!(m.hand_damping(), 0.0);
        assert_eq!(m.on_round_trip(0.4), None);
    }

    #[test]
    fn a_silent_device_holds_the_hand_at_rest_and_a_returning_one_resumes() {
        let mut m = device_master();
        let t0 = 1_000_000_000u64;
        let enabled = state(ServoMode::Enabled, [0.25, 0.4]);
        m.on_state(&enabled, t0).unwrap();
        m.offer_device(&sample(1, t0 + MS, 0.24, -0.2), t0 + MS)
            .unwrap();
        let c = m.on_state(&enabled, t0 + MS).unwrap();
        assert_eq!((c.xm.x, c.vm.x), (0.24, -0.2));
        // 20 ms without a sample is still the device's last word…
        let c = m.on_state(&enabled, t0 + 21 * MS).unwrap();
        assert_eq!(m.device().unwrap().status(), DeviceStatus::Live);
        assert_eq!(c.vm.x, -0.2);
        // …beyond it the hand holds its last position, at rest, however long.
        for k in 22..2_000u64 {
            let c = m.on_state(&enabled, t0 + k * MS).unwrap();
            assert_eq!(m.device().unwrap().status(), DeviceStatus::Lost);
            assert_eq!((c.xm, c.vm), (v3(0.24, 0.4), Vector3::zeros()));
        }
        let back = t0 + 2_000 * MS;
        m.offer_device(&sample(2, back, 0.23, -0.1), back).unwrap();
        let c = m.on_state(&enabled, back).unwrap();
        assert_eq!(m.device().unwrap().status(), DeviceStatus::Live);
        assert_eq!((c.xm.x, c.vm.x), (0.23, -0.1));
    }

    #[test]
    fn bad_device_samples_are_refused_counted_and_move_nothing() {
        let mut m = device_master();
        let t0 = 1_000_000_000u64;
        let enabled = state(ServoMode::Enabled, [0.25, 0.4]);
        m.offer_device(&sample(1, t0, 0.24, 0.0), t0).unwrap();
        let now = t0 + MS;
        let mut nan = sample(2, now, f64::NAN, 0.0);
        let e = m.offer_device(&nan, now).unwrap_err();
        assert!(e.to_string().contains("x is NaN"), "{e}");
        nan.x[0] = 0.2;
        nan.force[1] = f64::INFINITY;
        assert!(
            m.offer_device(&nan, now)
                .unwrap_err()
                .to_string()
                .contains("force is inf")
        );
        let xd_bad = HandState {
            xd: [0.0, f64::NEG_INFINITY, 0.0],
            ..sample(3, now, 0.2, 0.0)
        };
        assert!(
            m.offer_device(&xd_bad, now)
                .unwrap_err()
                .to_string()
                .contains("xd")
        );
        // The master's own answer on the device's service is not a device.
        let simulated = HandState {
            source: HandSource::Simulated as u8,
            ..sample(4, now, 0.2, 0.0)
        };
        assert!(matches!(
            m.offer_device(&simulated, now),
            Err(device::Refusal::NotADevice { source: 0 })
        ));
        let three_d = HandState {
            task_dim: 3,
            ..sample(5, now, 0.2, 0.0)
        };
        assert!(m.offer_device(&three_d, now).is_err());
        // A sample stamped 50 ms before it arrived (a departed device's history).
        let old = sample(6, now - 50 * MS, 0.2, 0.0);
        let e = m.offer_device(&old, now).unwrap_err();
        assert!(e.to_string().contains("50 ms old"), "{e}");
        let d = m.device().unwrap();
        assert_eq!((d.accepted, d.refused), (1, 6));
        // The hand is still where the one good sample put it.
        let c = m.on_state(&enabled, now).unwrap();
        assert_eq!(c.xm.x, 0.24);
    }

    #[test]
    fn the_master_s_own_hand_is_a_simulated_source() {
        let m = MasterCore::new(&MasterSettings::from_config(&Config::default(), None));
        assert_eq!(m.source(), HandSource::Simulated);
        assert!(m.device().is_none());
    }

    #[test]
    fn csv_profile_interpolates_and_bad_files_are_refused() {
        let dir = std::env::temp_dir().join(format!("mbfc-master-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.csv");
        std::fs::write(&good, "t,x,y\n0,0.25,0.4\n1,0.15,0.4\n").unwrap();
        let config = Config::default();
        let p = Profile::parse(
            &format!("csv:{}", good.display()),
            &config.master,
            Vector3::zeros(),
        )
        .unwrap();
        let (x, v) = p.at(0.5);
        assert!((x.x - 0.20).abs() < 1e-12 && (v.x + 0.1).abs() < 1e-12);
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "0,0.25,0.4\n0.5,abc,0.4\n").unwrap();
        let e = Profile::parse(
            &format!("csv:{}", bad.display()),
            &config.master,
            Vector3::zeros(),
        )
        .unwrap_err();
        assert!(e.0.contains("bad.csv:2"), "{e}");
    }
}
