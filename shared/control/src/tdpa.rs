//! Time-domain passivity (TDPA) for a delayed communication channel seen as
//! a two-port (Hannaford & Ryu, IEEE T-RA 18(1) 2002; Ryu & Preusche,
//! ICRA 2007; Artigas, Ryu, Preusche, Hirzinger, IROS 2011).
//!
//! Each end of the channel is a *port* with an effort `f` and a flow `v`.
//! Here a port sample is written from the channel's point of view as it
//! delivers: `f · v` is the power flowing **out of** the channel into that
//! site (negative when the site feeds energy into the channel).
//!
//! - [`PortEnergy`] splits each sample's energy by sign into E_in (into the
//!   channel) and E_out (out of it), both non-decreasing sums of ΔT·|P|.
//! - Each site sends its E_in with its data; the receiver keeps the largest
//!   it has received ([`PortEnergy::receive_peer`]), so lost or reordered
//!   packets are harmless: E_in never decreases at the sender.
//! - The observer `W = E_in,peer − E_out + E_diss`, with E_out summed from
//!   the effort/flow the channel delivers *before* the damper and E_diss the
//!   energy the damper took. The channel is passive while W ≥ 0 at both
//!   ports. (Summing E_out after the damper and also adding E_diss would count
//!   the dissipation twice and let the channel give energy away.)
//! - [`ImpedancePc`]: a port whose channel delivers an effort (a force to a
//!   hand or a robot) gets a variable damper `f' = f − α v`,
//!   `α = −W / (ΔT |v|²)`.
//! - [`AdmittancePc`]: a port whose channel delivers a flow (a motion
//!   command) gets a series damper `v' = v − β f`, `β = −W / (ΔT |f|²)`.
//!
//! Both floor the squared denominator, bound the damper below its
//! discrete-time stability limit, and book exactly what the damper
//! dissipated. The bound never stops the damper from cancelling the
//! channel's own delivery of the sample along the motion (`f'·v = 0`): that
//! damped effort never opposes the motion, so it cannot set up the discrete
//! damper's overshoot, and while W ≥ 0 before a sample it is all that is
//! ever needed. So W stays ≥ 0 at every sample; the bound acts only on a
//! deficit carried in from elsewhere (a controller switched on with W < 0),
//! which it then takes over several samples.
//!
//! [`CouplingPort`] and [`ForcePort`] assemble them for position–position
//! teleoperation over a delayed channel: one site sends its device's motion
//! and applies the coupling force that comes back ([`ForcePort`]), the other
//! computes the coupling against its own device ([`CouplingPort`]). In the
//! shipped architecture the master site is the force port and the slave site
//! the coupling port (the master's motion goes to the slave, the force comes
//! back); with the coupling at the master site the roles swap. Everything is
//! fixed-size and allocation-free: the slave's port runs in the servo's
//! real-time thread, the master's in the master process.

use crate::teleop::PositionCoupling;
use nalgebra::SVector;

/// Squared flow below which an impedance damper's gain is computed as if the
/// flow were this large ((m/s)²): keeps α finite at rest.
pub const FLOW_SQ_FLOOR: f64 = 1e-24;
/// Squared effort below which an admittance damper's gain is computed as if
/// the effort were this large (N²).
pub const EFFORT_SQ_FLOOR: f64 = 1e-24;

/// One port's energy flow split by sign, its damper's dissipation, and the
/// largest input energy received from the peer port.
///
/// ```
/// use mbfc_control::PortEnergy;
///
/// let mut port = PortEnergy::default();
/// port.book(-0.5); // the site fed 0.5 J into the channel
/// port.book(0.2); // the channel delivered 0.2 J here
/// assert_eq!((port.e_in, port.e_out), (0.5, 0.2));
/// // The peer's E_in arrives out of order: the largest is kept.
/// port.receive_peer(0.3);
/// port.receive_peer(0.1);
/// port.receive_peer(f64::NAN);
/// assert_eq!(port.peer_e_in, 0.3);
/// // W = E_in,peer − E_out + E_diss: 0.1 J still to deliver.
/// assert!((port.margin() - 0.1).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PortEnergy {
    /// Energy that entered the channel at this port (J), non-decreasing.
    pub e_in: f64,
    /// Energy the channel delivered at this port, before the damper (J), non-decreasing.
    pub e_out: f64,
    /// Energy this port's damper dissipated (J), non-decreasing.
    pub e_diss: f64,
    /// The largest E_in received from the peer port (J).
    pub peer_e_in: f64,
    /// The smallest margin W seen after a sample (J); 0 at start.
    pub min_margin: f64,
}

impl PortEnergy {
    /// Book one sample's energy out of the channel (ΔT · f·v before the damper).
    pub fn book(&mut self, energy_out: f64) {
        if energy_out > 0.0 {
            self.e_out += energy_out;
        } else if energy_out < 0.0 {
            self.e_in -= energy_out;
        }
    }

    /// The peer's E_in as received (any order, any gaps): keep the largest.
    /// Non-finite values are ignored.
    pub fn receive_peer(&mut self, peer_e_in: f64) {
        if peer_e_in.is_finite() && peer_e_in > self.peer_e_in {
            self.peer_e_in = peer_e_in;
        }
    }

    /// The observer W = E_in,peer − E_out + E_diss (J): ≥ 0 while the channel
    /// has delivered at this port no more than the peer put in.
    pub fn margin(&self) -> f64 {
        self.peer_e_in - self.e_out + self.e_diss
    }

    fn dissipate(&mut self, energy: f64) {
        self.e_diss += energy;
    }

    fn note_margin(&mut self) {
        self.min_margin = self.min_margin.min(self.margin());
    }
}

/// What a passivity controller did at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PcOutput<const D: usize> {
    /// The damped effort (impedance) or flow (admittance) to deliver.
    pub value: SVector<f64, D>,
    /// The damper's gain this sample (α in N s/m or β in m/(N s); 0: idle).
    pub gain: f64,
    /// Energy dissipated this sample (J).
    pub dissipated: f64,
    /// The gain hit its bound: part of the deficit is left for later samples.
    pub saturated: bool,
    /// W after this sample (J).
    pub margin: f64,
}

/// A variable damper on a port where the channel delivers an effort:
/// `f' = f − α v` with `α = −W / (ΔT |v|²)` when the observer goes negative.
///
/// ```
/// use mbfc_control::{ImpedancePc, Vector2};
///
/// let mut pc = ImpedancePc::<2>::new(100.0, true);
/// // The peer has put 1 mJ into the channel; the channel now delivers
/// // 2 N along a 0.1 m/s motion for 10 ms: 2 mJ, more than came in.
/// pc.energy.receive_peer(1e-3);
/// let f = Vector2::new(2.0, 0.0);
/// let v = Vector2::new(0.1, 0.0);
/// let out = pc.step(&f, &v, 0.01);
/// // The damper takes the excess: the observer is back to zero, not below.
/// assert!(out.gain > 0.0 && out.value.x < f.x);
/// assert!(out.margin.abs() < 1e-12);
/// assert!((out.dissipated - 1e-3).abs() < 1e-12);
///
/// // Off, it only observes: the force passes and W goes negative.
/// let mut off = ImpedancePc::<2>::new(100.0, false);
/// let out = off.step(&f, &v, 0.01);
/// assert_eq!(out.value, f);
/// assert!(out.margin < 0.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedancePc<const D: usize> {
    /// The port's energy books (the observer W).
    pub energy: PortEnergy,
    /// Bound on α (N s/m), below the discrete limit 2 m / ΔT of the mass it acts on.
    pub alpha_max: f64,
    /// Off: observe and book only (the channel's energy without TDPA).
    pub enabled: bool,
}

impl<const D: usize> ImpedancePc<D> {
    /// A damper with gain bound `alpha_max` (N s/m); `enabled = false` only observes.
    pub fn new(alpha_max: f64, enabled: bool) -> Self {
        ImpedancePc {
            energy: PortEnergy::default(),
            alpha_max,
            enabled,
        }
    }

    /// `f`: the effort the channel delivers before the damper (the force on
    /// the hand or robot); `v`: that site's flow at the same sample; `dt`:
    /// the sample's period.
    pub fn step(&mut self, f: &SVector<f64, D>, v: &SVector<f64, D>, dt: f64) -> PcOutput<D> {
        let damper = Damper {
            floor: FLOW_SQ_FLOOR,
            bound: self.alpha_max,
            enabled: self.enabled,
        };
        damper.step(&mut self.energy, f, v, dt)
    }
}

/// The damper both controllers are: on the port's delivered quantity
/// `value` (an effort or a flow) against its conjugate `across`, with gain
/// `−W / (ΔT |across|²)` when the observer goes negative. The impedance and
/// admittance forms differ only in which of the two they damp.
struct Damper {
    /// Floor of `|across|²`.
    floor: f64,
    /// Bound on the gain.
    bound: f64,
    enabled: bool,
}

impl Damper {
    fn step<const D: usize>(
        &self,
        energy: &mut PortEnergy,
        value: &SVector<f64, D>,
        across: &SVector<f64, D>,
        dt: f64,
    ) -> PcOutput<D> {
        energy.book(dt * value.dot(across));
        let w = energy.margin();
        let mut out = PcOutput {
            value: *value,
            gain: 0.0,
            dissipated: 0.0,
            saturated: false,
            margin: w,
        };
        if self.enabled && w < 0.0 && dt > 0.0 {
            let across2 = across.norm_squared();
            let denominator = dt * across2.max(self.floor);
            let wanted = -w / denominator;
            // Cancelling this sample's own delivery along `across` never
            // reverses it, so it is allowed whatever the bound.
            let cancel = (dt * value.dot(across)).max(0.0) / denominator;
            let gain = wanted.min(self.bound.max(cancel));
            let dissipated = dt * gain * across2;
            energy.dissipate(dissipated);
            out.value = value - across * gain;
            out.gain = gain;
            out.dissipated = dissipated;
            out.saturated = gain < wanted;
            out.margin = energy.margin();
        }
        energy.note_margin();
        out
    }
}

/// A series damper on a port where the channel delivers a flow:
/// `v' = v − β f` with `β = −W / (ΔT |f|²)` when the observer goes negative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmittancePc<const D: usize> {
    /// The port's energy books (the observer W).
    pub energy: PortEnergy,
    /// Bound on β (m/(N s)), below the discrete limit of the stiffness the
    /// corrected flow drives (2 / (k ΔT) for a spring k).
    pub beta_max: f64,
    /// Off: observe and book only (the channel's energy without TDPA).
    pub enabled: bool,
}

impl<const D: usize> AdmittancePc<D> {
    /// A damper with gain bound `beta_max` (m/(N s)); `enabled = false` only observes.
    pub fn new(beta_max: f64, enabled: bool) -> Self {
        AdmittancePc {
            energy: PortEnergy::default(),
            beta_max,
            enabled,
        }
    }

    /// `v`: the flow the channel delivers before the damper; `f`: the effort
    /// the receiving site answers with at the same sample (the force the
    /// channel has to apply to move it).
    pub fn step(&mut self, v: &SVector<f64, D>, f: &SVector<f64, D>, dt: f64) -> PcOutput<D> {
        let damper = Damper {
            floor: EFFORT_SQ_FLOOR,
            bound: self.beta_max,
            enabled: self.enabled,
        };
        damper.step(&mut self.energy, v, f, dt)
    }
}

/// The motion one site sends (its device's position and velocity) with its
/// port's E_in. In the shipped architecture the master site sends the hand's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSample<const D: usize> {
    /// Increasing per sample at the sender; orders samples that arrive out of order.
    pub seq: u64,
    /// The sender's device position, m.
    pub x: SVector<f64, D>,
    /// The sender's device velocity, m/s.
    pub v: SVector<f64, D>,
    /// The sender's port E_in so far (J).
    pub e_in: f64,
}

/// The coupling force one site sends back with its port's E_in. In the
/// shipped architecture the slave site sends Fd.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceSample<const D: usize> {
    /// Increasing per sample at the sender; orders samples that arrive out of order.
    pub seq: u64,
    /// The coupling force on the sender's device (the slave's Fd); the
    /// receiver's device feels its reverse.
    pub force: SVector<f64, D>,
    /// The sender's port E_in so far (J).
    pub e_in: f64,
}

/// Where the coupling site observes and damps its port of the channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PortPlacement {
    /// At its own device (the slave robot): the port is `(F, v_device)` and
    /// the coupling is part of the network between the hand and the robot.
    /// An impedance damper on the force, with this cycle's device velocity.
    #[default]
    Device,
    /// At the coupling's command (the communication channel's own output):
    /// the port is `(F, ẋ_cmd)`, so stretching the coupling spring is
    /// energy the channel delivers. An admittance damper on the command.
    Command,
}

/// Settings of the site that computes the coupling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouplingPortParams {
    /// The position–position coupling the site computes.
    pub coupling: PositionCoupling,
    /// Passivity control on (off: the observer runs, nothing is damped).
    pub tdpa: bool,
    /// Where the port is observed and damped.
    pub placement: PortPlacement,
    /// Drift compensation (1/s): the command is steered back toward the
    /// received position at this rate, inside the energy budget…
    pub drift_gain: f64,
    /// …and never faster than this (m/s), so held-back motion is not
    /// released as a lurch.
    pub drift_speed_max: f64,
    /// Bound on the device damper (N s/m), [`PortPlacement::Device`].
    pub alpha_max: f64,
    /// Bound on the command damper (m/(N s)), [`PortPlacement::Command`].
    pub beta_max: f64,
}

impl CouplingPortParams {
    /// β bounded at half the discrete limit of the coupling's spring,
    /// 1 / (kp ΔT): a correction never changes the next force by more than
    /// the force itself.
    pub fn beta_limit(coupling: &PositionCoupling, dt: f64) -> f64 {
        if coupling.kp > 0.0 && dt > 0.0 {
            1.0 / (coupling.kp * dt)
        } else {
            f64::INFINITY
        }
    }
}

/// One cycle of the coupling site.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouplingPortOutput<const D: usize> {
    /// The force to apply to the local device (the slave's Fd), after the
    /// damper; zero before any sample from the other site.
    pub force: SVector<f64, D>,
    /// The sample to send back: the coupling force before the damper, so the
    /// other site feels (and pays for) what the coupling asks.
    pub reply: ForceSample<D>,
    /// The coupling's remote end: the command the local device is pulled to.
    pub x_cmd: SVector<f64, D>,
    /// The newest remote position received, and the command's drift from it.
    pub x_remote: SVector<f64, D>,
    /// The command's drift from the newest remote position, m.
    pub drift: SVector<f64, D>,
    /// The port's energy books after this sample.
    pub energy: PortEnergy,
    /// What the passivity controller did this sample.
    pub pc: PcOutput<D>,
    /// A sample from the other site has been received.
    pub connected: bool,
}

/// The site that computes the position–position coupling (the slave site in
/// the shipped architecture, the servo's RT thread online). It receives the
/// other site's motion (delayed, possibly lost or reordered) and computes
/// `F = kp (x_cmd − x) + kd (v_remote − v)` against its own device's state of
/// this cycle; x_cmd follows the received position.
///
/// With [`PortPlacement::Device`] (default) the observer books `F · v` of
/// the device and an impedance damper `F' = F − α v` keeps it within what
/// the other site put in: the coupling spring stores energy inside the
/// network, so pressing on a wall costs nothing once there. While the damper
/// works, the part of the received motion along the device's own motion is
/// held back (it would only stretch the coupling for a lurch later); the
/// drift is returned at `drift_gain`, at most `drift_speed_max`, while the
/// damper is idle. None of this shaping can break passivity: every joule
/// reaching the device passes the observer.
///
/// With [`PortPlacement::Command`] the observer books `F · Δx_cmd` (the
/// channel's own output) and an admittance damper moves the command back
/// along F; the drift term is then part of the pre-damper motion, so drift
/// is recovered only as far as the observed energy allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouplingPort<const D: usize> {
    params: CouplingPortParams,
    impedance: ImpedancePc<D>,
    admittance: AdmittancePc<D>,
    newest: Option<MotionSample<D>>,
    /// The remote position the command last followed.
    followed: Option<SVector<f64, D>>,
    x_cmd: SVector<f64, D>,
    /// The device damper dissipated on the last cycle.
    damping: bool,
}

impl<const D: usize> CouplingPort<D> {
    /// A port that has received nothing yet, with zero energy.
    pub fn new(params: CouplingPortParams) -> Self {
        CouplingPort {
            params,
            impedance: ImpedancePc::new(params.alpha_max, params.tdpa),
            admittance: AdmittancePc::new(params.beta_max, params.tdpa),
            newest: None,
            followed: None,
            x_cmd: SVector::zeros(),
            damping: false,
        }
    }

    /// The settings it was made with.
    pub fn params(&self) -> &CouplingPortParams {
        &self.params
    }

    /// Follow the remote site again from its next sample, placing the
    /// command there (the device was not coupled meanwhile, so the remote
    /// motion of that time is no step to take). The energies are kept: both
    /// ports' sums run for the whole session.
    pub fn restart(&mut self) {
        self.followed = None;
        self.damping = false;
    }

    /// Take a sample from the other site (any order): the newest motion by
    /// sequence number is kept, and the largest E_in.
    pub fn receive(&mut self, sample: &MotionSample<D>) {
        self.energy_mut().receive_peer(sample.e_in);
        if self.newest.is_none_or(|n| sample.seq > n.seq) {
            self.newest = Some(*sample);
        }
    }

    /// The port's energy books.
    pub fn energy(&self) -> &PortEnergy {
        match self.params.placement {
            PortPlacement::Device => &self.impedance.energy,
            PortPlacement::Command => &self.admittance.energy,
        }
    }

    fn energy_mut(&mut self) -> &mut PortEnergy {
        match self.params.placement {
            PortPlacement::Device => &mut self.impedance.energy,
            PortPlacement::Command => &mut self.admittance.energy,
        }
    }

    /// The drift term's velocity toward `target`, at most `drift_speed_max`.
    fn drift_rate(&self, target: &SVector<f64, D>) -> SVector<f64, D> {
        let rate = (target - self.x_cmd) * self.params.drift_gain;
        let speed = rate.norm();
        if speed > self.params.drift_speed_max {
            rate * (self.params.drift_speed_max / speed)
        } else {
            rate
        }
    }

    /// One cycle against the local device's measured position and velocity;
    /// `seq` numbers the reply.
    pub fn step(
        &mut self,
        x_local: &SVector<f64, D>,
        v_local: &SVector<f64, D>,
        dt: f64,
        seq: u64,
    ) -> CouplingPortOutput<D> {
        let Some(m) = self.newest else {
            let energy = *self.energy();
            return CouplingPortOutput {
                force: SVector::zeros(),
                reply: ForceSample {
                    seq,
                    force: SVector::zeros(),
                    e_in: energy.e_in,
                },
                x_cmd: *x_local,
                x_remote: *x_local,
                drift: SVector::zeros(),
                energy,
                pc: PcOutput {
                    value: SVector::zeros(),
                    gain: 0.0,
                    dissipated: 0.0,
                    saturated: false,
                    margin: energy.margin(),
                },
                connected: false,
            };
        };
        // The first sample places the command at the remote end: no jump, no energy.
        let previous = match self.followed {
            Some(p) => p,
            None => {
                self.x_cmd = m.x;
                m.x
            }
        };
        self.followed = Some(m.x);
        let c = self.params.coupling;
        let per_second = if dt > 0.0 { 1.0 / dt } else { 0.0 };
        let received = m.x - previous;
        let (applied, sent, pc) = match (self.params.tdpa, self.params.placement) {
            (false, placement) => {
                self.x_cmd = m.x;
                let force = c.force(&m.x, &m.v, x_local, v_local);
                // Observe only, at the chosen port.
                let pc = match placement {
                    PortPlacement::Device => self.impedance.step(&force, v_local, dt),
                    PortPlacement::Command => {
                        self.admittance.step(&(received * per_second), &force, dt)
                    }
                };
                (force, force, pc)
            }
            (true, PortPlacement::Device) => {
                let mut step = received;
                if self.damping {
                    let speed = v_local.norm();
                    let along = if speed > 0.0 {
                        step.dot(v_local) / speed
                    } else {
                        0.0
                    };
                    if along > 0.0 {
                        step -= v_local * (along / speed);
                    }
                } else {
                    step += self.drift_rate(&(m.x - step)) * dt;
                }
                self.x_cmd += step;
                let force = c.force(&self.x_cmd, &m.v, x_local, v_local);
                let pc = self.impedance.step(&force, v_local, dt);
                self.damping = pc.dissipated > 0.0;
                (pc.value, force, pc)
            }
            (true, PortPlacement::Command) => {
                let displacement = received + self.drift_rate(&m.x) * dt;
                let force = c.force(&(self.x_cmd + displacement), &m.v, x_local, v_local);
                let pc = self
                    .admittance
                    .step(&(displacement * per_second), &force, dt);
                self.x_cmd += pc.value * dt;
                (force, force, pc)
            }
        };
        let energy = *self.energy();
        CouplingPortOutput {
            force: applied,
            reply: ForceSample {
                seq,
                force: sent,
                e_in: energy.e_in,
            },
            x_cmd: self.x_cmd,
            x_remote: m.x,
            drift: m.x - self.x_cmd,
            energy,
            pc,
            connected: true,
        }
    }
}

/// Settings of the site that applies the force it receives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForcePortParams {
    /// Passivity control on (off: the observer runs, nothing is damped).
    pub tdpa: bool,
    /// Bound on the impedance damper on the device (N s/m).
    pub alpha_max: f64,
    /// The site's own damper on its device, `−b v` (N s/m), outside the
    /// channel ([`ForcePort::set_damping`]); 0: none.
    pub damping: f64,
}

impl ForcePortParams {
    /// α bounded at half the discrete limit 2 m / ΔT of the mass m it acts
    /// on (hand and device): one sample's damping never more than stops it.
    pub fn alpha_limit(mass: f64, dt: f64) -> f64 {
        if dt > 0.0 { mass / dt } else { f64::INFINITY }
    }

    /// Delay-dependent damping injection at the operator's site,
    /// `b = gain · kp · round trip` (N s/m), bounded like α by `alpha_max`.
    ///
    /// The channel's passivity controllers keep the loop passive at any
    /// delay, but not still: a lightly damped hand answers the drag the
    /// slave modulates one round trip late, and the slave sways in free
    /// motion. Local damping that grows with the delay is the classic cure
    /// for a delayed P-like coupling (the P+d controllers surveyed by Nuño,
    /// Basañez, Ortega, Automatica 47(3), 2011); here it is at the master
    /// only, where it costs the operator a drag of b v and nothing at rest.
    pub fn injected_damping(gain: f64, kp: f64, round_trip_s: f64, alpha_max: f64) -> f64 {
        (gain * kp * round_trip_s).clamp(0.0, alpha_max)
    }
}

/// One cycle of the force site.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForcePortOutput<const D: usize> {
    /// The force on the local device (the operator's hand, to display on a
    /// haptic device): the received force reversed, − α v (the channel's
    /// damper), − b v (the site's own, [`ForcePortParams::damping`]).
    pub force: SVector<f64, D>,
    /// The sample to send to the coupling site.
    pub sample: MotionSample<D>,
    /// The port's energy books after this sample.
    pub energy: PortEnergy,
    /// What the passivity controller did this sample.
    pub pc: PcOutput<D>,
    /// A sample from the coupling site has been received.
    pub connected: bool,
}

/// The site that sends its device's motion and applies the coupling force
/// that comes back (the master site in the shipped architecture), through an
/// impedance damper: the channel delivers an effort here.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForcePort<const D: usize> {
    pc: ImpedancePc<D>,
    newest: Option<ForceSample<D>>,
    damping: f64,
}

impl<const D: usize> ForcePort<D> {
    /// A port that has received nothing yet, with zero energy.
    pub fn new(params: ForcePortParams) -> Self {
        ForcePort {
            pc: ImpedancePc::new(params.alpha_max, params.tdpa),
            newest: None,
            damping: params.damping,
        }
    }

    /// The site's own damper (N s/m; negative or non-finite: 0), for a round
    /// trip measured while running. It acts on the device beside the
    /// channel: the port books only what the channel delivers, so the
    /// damper's work is neither the channel's output nor an input the peer
    /// may spend.
    pub fn set_damping(&mut self, damping: f64) {
        self.damping = if damping.is_finite() {
            damping.max(0.0)
        } else {
            0.0
        };
    }

    /// The site's own damping b, N s/m.
    pub fn damping(&self) -> f64 {
        self.damping
    }

    /// Take a sample from the coupling site (any order): the newest force by
    /// sequence number is kept, and the largest E_in.
    pub fn receive(&mut self, sample: &ForceSample<D>) {
        self.pc.energy.receive_peer(sample.e_in);
        if self.newest.is_none_or(|n| sample.seq > n.seq) {
            self.newest = Some(*sample);
        }
    }

    /// The port's energy books.
    pub fn energy(&self) -> &PortEnergy {
        &self.pc.energy
    }

    /// One cycle with the device's measured position and velocity; `seq`
    /// numbers the sample sent.
    pub fn step(
        &mut self,
        x_local: &SVector<f64, D>,
        v_local: &SVector<f64, D>,
        dt: f64,
        seq: u64,
    ) -> ForcePortOutput<D> {
        let fed_back = self.newest.map_or(SVector::zeros(), |s| -s.force);
        let pc = self.pc.step(&fed_back, v_local, dt);
        ForcePortOutput {
            force: pc.value - v_local * self.damping,
            sample: MotionSample {
                seq,
                x: *x_local,
                v: *v_local,
                e_in: self.pc.energy.e_in,
            },
            energy: self.pc.energy,
            pc,
            connected: self.newest.is_some(),
        }
    }
}

/// Why a peer's E_in was not believed ([`EnergyClaims::judge`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClaimRefusal {
    /// NaN, infinite or negative.
    NotFinite,
    /// Below the last one believed: E_in never decreases at its sender.
    Fell {
        /// The last E_in believed, J.
        last_j: f64,
        /// The E_in claimed, J.
        claimed_j: f64,
    },
    /// Rose faster than the channel's power bound allows since the last one
    /// believed.
    TooFast {
        /// The most E_in could have risen to, J.
        allowed_j: f64,
        /// The E_in claimed, J.
        claimed_j: f64,
    },
}

impl std::fmt::Display for ClaimRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClaimRefusal::NotFinite => write!(f, "E_in is not a finite, non-negative energy"),
            ClaimRefusal::Fell { last_j, claimed_j } => {
                write!(f, "E_in fell from {last_j} J to {claimed_j} J")
            }
            ClaimRefusal::TooFast {
                allowed_j,
                claimed_j,
            } => write!(
                f,
                "E_in {claimed_j} J is more than the channel's power bound allows ({allowed_j} J)"
            ),
        }
    }
}

/// How many refusals within [`EnergyClaims::REPEAT_WINDOW_NS`] count as
/// repeated, at most.
pub const MAX_REPEAT_COUNT: usize = 16;

/// The peer port's E_in believed only as far as physics allows: finite,
/// never falling, and rising no faster than the channel's power bound
/// `P_max` (the largest force the channel carries times the fastest motion)
/// over the sender's time since the last value believed, plus one period
/// of slack for the restamping's jitter. An authenticated peer that claims
/// more (a forgery, a corrupted sender) would otherwise hand this port an
/// energy budget that disables its passivity controller for the rest of
/// the session.
///
/// The first claim of a stream is its baseline, credited as zero: energy
/// the peer put in before this port listened went to whoever listened
/// then (a restarted servo gets no budget from its predecessor's session),
/// and a first message cannot be judged against a rate. Fixed-size: it
/// runs in the servo's cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnergyClaims {
    max_power_w: f64,
    slack_ns: u64,
    repeat_count: usize,
    /// The stream's first claim, J.
    baseline_j: Option<f64>,
    /// The last claim believed and its sender time (ns).
    believed_j: f64,
    believed_t_ns: u64,
    /// The times of the newest refusals (a ring of `repeat_count`).
    refused_at: [u64; MAX_REPEAT_COUNT],
    refused_total: u64,
}

impl EnergyClaims {
    /// Refusals this close together (ns) are "repeated".
    pub const REPEAT_WINDOW_NS: u64 = 1_000_000_000;

    /// `repeat_count` refusals within a second make
    /// [`EnergyClaims::repeated`] true (clamped to 1..=16).
    pub fn new(max_power_w: f64, slack_ns: u64, repeat_count: usize) -> Self {
        EnergyClaims {
            max_power_w,
            slack_ns,
            repeat_count: repeat_count.clamp(1, MAX_REPEAT_COUNT),
            baseline_j: None,
            believed_j: 0.0,
            believed_t_ns: 0,
            refused_at: [0; MAX_REPEAT_COUNT],
            refused_total: 0,
        }
    }

    /// A new stream from the peer (another master, a restarted servo): its
    /// next claim is the baseline. The refusals are kept.
    pub fn new_stream(&mut self) {
        self.baseline_j = None;
        self.believed_j = 0.0;
        self.believed_t_ns = 0;
    }

    /// Judge a claim of E_in `claimed_j` sent at `t_ns`: the energy to
    /// credit (the claim less the stream's baseline), or why not. A believed
    /// claim becomes the reference of the next.
    pub fn judge(&mut self, claimed_j: f64, t_ns: u64) -> Result<f64, ClaimRefusal> {
        let verdict = if !claimed_j.is_finite() || claimed_j < 0.0 {
            Err(ClaimRefusal::NotFinite)
        } else if self.baseline_j.is_none() {
            Ok(())
        } else if claimed_j < self.believed_j {
            Err(ClaimRefusal::Fell {
                last_j: self.believed_j,
                claimed_j,
            })
        } else {
            let dt_ns = t_ns.saturating_sub(self.believed_t_ns) + self.slack_ns;
            let allowed_j = self.believed_j + self.max_power_w * dt_ns as f64 * 1e-9;
            if claimed_j > allowed_j {
                Err(ClaimRefusal::TooFast {
                    allowed_j,
                    claimed_j,
                })
            } else {
                Ok(())
            }
        };
        match verdict {
            Ok(()) => {
                let baseline = *self.baseline_j.get_or_insert(claimed_j);
                self.believed_j = claimed_j;
                self.believed_t_ns = self.believed_t_ns.max(t_ns);
                Ok(claimed_j - baseline)
            }
            Err(refusal) => {
                let slot = (self.refused_total % self.repeat_count as u64) as usize;
                self.refused_at[slot] = t_ns.max(1);
                self.refused_total += 1;
                Err(refusal)
            }
        }
    }

    /// Whether the last `repeat_count` claims refused all came within a
    /// second of `now_ns` (the sender's time, as the claims').
    pub fn repeated(&self, now_ns: u64) -> bool {
        self.refused_total >= self.repeat_count as u64
            && self.refused_at[..self.repeat_count]
                .iter()
                .all(|t| now_ns.saturating_sub(*t) <= Self::REPEAT_WINDOW_NS)
    }

    /// Claims refused so far.
    pub fn refused(&self) -> u64 {
        self.refused_total
    }

    /// The newest claim believed, J (as claimed, baseline included).
    pub fn believed(&self) -> f64 {
        self.believed_j
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector1, Vector2};

    const DT: f64 = 1e-3;

    #[test]
    fn energy_splits_by_sign_into_non_decreasing_sums() {
        let mut e = PortEnergy::default();
        let mut last = (0.0, 0.0);
        for (i, p) in [0.5, -0.25, 0.0, 1.0, -2.0, 0.125].into_iter().enumerate() {
            e.book(p);
            assert!(e.e_in >= last.0 && e.e_out >= last.1, "sample {i}");
            last = (e.e_in, e.e_out);
        }
        assert_eq!(e.e_out, 1.625);
        assert_eq!(e.e_in, 2.25);
    }

    #[test]
    fn receiver_keeps_the_largest_peer_energy_whatever_the_order() {
        let mut e = PortEnergy::default();
        for v in [0.1, 0.4, 0.2, f64::NAN, f64::INFINITY, -1.0, 0.3] {
            e.receive_peer(v);
        }
        assert_eq!(e.peer_e_in, 0.4);
    }

    #[test]
    fn impedance_damper_takes_exactly_the_deficit_counted_before_it() {
        // The channel pushes along the motion; the peer has put in 1 mJ.
        let mut pc = ImpedancePc::<2>::new(f64::INFINITY, true);
        pc.energy.receive_peer(1e-3);
        let v = Vector2::new(0.1, 0.0);
        let f = Vector2::new(2.0, 1.0);
        let mut delivered = 0.0;
        for _ in 0..100 {
            let out = pc.step(&f, &v, DT);
            delivered += DT * out.value.dot(&v);
            assert!(out.margin >= -1e-15, "W = {}", out.margin);
            assert!(
                pc.energy.e_out <= pc.energy.peer_e_in + pc.energy.e_diss + 1e-15,
                "output beyond input"
            );
        }
        // 2 N · 0.1 m/s for 0.1 s would be 20 mJ: only the 1 mJ received goes through.
        assert!((delivered - 1e-3).abs() < 1e-12, "delivered {delivered}");
        assert!((pc.energy.e_out - pc.energy.e_diss - delivered).abs() < 1e-12);
        // The damper acts along the motion only.
        let out = pc.step(&f, &v, DT);
        assert_eq!(out.value.y, 1.0);
        assert!((out.value.x).abs() < 1e-9, "along v the push is cancelled");
    }

    #[test]
    fn impedance_damper_is_idle_while_the_channel_takes_energy_in() {
        let mut pc = ImpedancePc::<1>::new(f64::INFINITY, true);
        let out = pc.step(&Vector1::new(-3.0), &Vector1::new(0.5), DT);
        assert_eq!(out.gain, 0.0);
        assert_eq!(out.value, Vector1::new(-3.0));
        assert_eq!(pc.energy.e_in, 1.5e-3);
        assert_eq!(pc.energy.e_diss, 0.0);
    }

    #[test]
    fn disabled_controller_only_observes() {
        let mut pc = ImpedancePc::<1>::new(f64::INFINITY, false);
        let out = pc.step(&Vector1::new(3.0), &Vector1::new(0.5), DT);
        assert_eq!(out.value, Vector1::new(3.0));
        assert!(out.margin < 0.0 && pc.energy.min_margin < 0.0);
        let mut pc = AdmittancePc::<1>::new(f64::INFINITY, false);
        let out = pc.step(&Vector1::new(0.5), &Vector1::new(3.0), DT);
        assert_eq!(out.value, Vector1::new(0.5));
        assert_eq!(out.margin, -1.5e-3);
    }

    #[test]
    fn bound_never_stops_the_damper_from_cancelling_the_own_push() {
        let mut pc = ImpedancePc::<1>::new(100.0, true);
        // 10 N along a slow motion: cancelling needs α = 10 / 0.01 = 1000 > bound.
        let out = pc.step(&Vector1::new(10.0), &Vector1::new(0.01), DT);
        assert!(!out.saturated);
        assert!((out.gain - 1000.0).abs() < 1e-9);
        assert!(
            out.value.x.abs() < 1e-12,
            "the push is cancelled, not reversed"
        );
        assert!(out.margin.abs() < 1e-15);
        let mut pc = AdmittancePc::<1>::new(0.01, true);
        let out = pc.step(&Vector1::new(0.2), &Vector1::new(0.1), DT);
        assert!(!out.saturated && out.value.x.abs() < 1e-12);
    }

    #[test]
    fn bounded_impedance_damper_carries_a_deficit_and_books_only_what_it_took() {
        // A deficit carried in (the observer started with W < 0): the bound holds.
        let mut pc = ImpedancePc::<1>::new(100.0, false);
        pc.step(&Vector1::new(10.0), &Vector1::new(1.0), DT);
        pc.enabled = true;
        let f = Vector1::new(0.0);
        let v = Vector1::new(0.01);
        let out = pc.step(&f, &v, DT);
        assert!(out.saturated);
        assert_eq!(out.gain, 100.0);
        assert!((out.dissipated - DT * 100.0 * 1e-4).abs() < 1e-18);
        assert!((pc.energy.e_diss - out.dissipated).abs() < 1e-18);
        assert!(out.margin < 0.0, "the rest is left in W");
        let f = Vector1::new(10.0);
        // At rest the floor keeps α finite and nothing is dissipated (no motion, no power).
        let out = pc.step(&Vector1::new(10.0), &Vector1::zeros(), DT);
        assert!(out.gain.is_finite() && out.gain <= 100.0);
        assert_eq!(out.dissipated, 0.0);
        // Energy coming back in settles the debt.
        pc.energy.receive_peer(1.0);
        let out = pc.step(&f, &v, DT);
        assert_eq!(out.gain, 0.0);
        assert!(out.margin > 0.0);
    }

    #[test]
    fn admittance_damper_slows_the_flow_to_the_budget() {
        let mut pc = AdmittancePc::<2>::new(f64::INFINITY, true);
        pc.energy.receive_peer(2e-4);
        let f = Vector2::new(-4.0, 0.0);
        let v = Vector2::new(-0.2, 0.05);
        let mut delivered = 0.0;
        for _ in 0..50 {
            let out = pc.step(&v, &f, DT);
            delivered += DT * f.dot(&out.value);
            assert!(out.margin >= -1e-15);
        }
        assert!((delivered - 2e-4).abs() < 1e-12, "delivered {delivered}");
        // The flow across the effort is untouched.
        let out = pc.step(&v, &f, DT);
        assert_eq!(out.value.y, 0.05);
        assert!(out.value.x.abs() < 1e-9);
        assert!(!out.saturated);
    }

    #[test]
    fn limits_sit_at_half_the_discrete_stability_limit() {
        let c = PositionCoupling {
            kp: 100.0,
            kd: 30.0,
        };
        assert!((CouplingPortParams::beta_limit(&c, DT) - 10.0).abs() < 1e-12);
        assert!((ForcePortParams::alpha_limit(1.5, DT) - 1500.0).abs() < 1e-9);
    }

    fn params(tdpa: bool, placement: PortPlacement, drift_gain: f64) -> CouplingPortParams {
        let coupling = PositionCoupling {
            kp: 100.0,
            kd: 30.0,
        };
        CouplingPortParams {
            coupling,
            tdpa,
            placement,
            drift_gain,
            drift_speed_max: f64::INFINITY,
            alpha_max: 4.0 / DT,
            beta_max: CouplingPortParams::beta_limit(&coupling, DT),
        }
    }

    fn slave_params(tdpa: bool, drift_gain: f64) -> CouplingPortParams {
        params(tdpa, PortPlacement::Command, drift_gain)
    }

    fn sample(seq: u64, x: f64, v: f64, e_in: f64) -> MotionSample<1> {
        MotionSample {
            seq,
            x: Vector1::new(x),
            v: Vector1::new(v),
            e_in,
        }
    }

    #[test]
    fn slave_site_without_tdpa_is_the_plain_coupling_on_the_newest_sample() {
        let mut site = CouplingPort::<1>::new(slave_params(false, 0.0));
        let xs = Vector1::new(0.0);
        let vs = Vector1::new(0.01);
        let none = site.step(&xs, &vs, DT, 1);
        assert!(!none.connected);
        assert_eq!(none.force, Vector1::zeros());
        // Newer first, then an older one arriving late: the older is ignored.
        site.receive(&sample(5, 0.02, 0.1, 0.0));
        site.receive(&sample(3, 0.01, 0.3, 0.5));
        let out = site.step(&xs, &vs, DT, 2);
        let c = PositionCoupling {
            kp: 100.0,
            kd: 30.0,
        };
        assert_eq!(
            out.force,
            c.force(&Vector1::new(0.02), &Vector1::new(0.1), &xs, &vs)
        );
        assert_eq!(out.energy.peer_e_in, 0.5, "the largest E_in is kept");
        assert_eq!(out.reply.seq, 2);
        assert_eq!(out.reply.force, out.force);
    }

    #[test]
    fn slave_site_lets_the_command_through_only_as_far_as_the_budget() {
        // The hand moves 10 mm into a slave held at 0 with no energy given:
        // with TDPA the command may not stretch the coupling (that would be
        // work done by the channel), without it the command follows.
        let xs = Vector1::new(0.0);
        let vs = Vector1::new(0.0);
        for tdpa in [false, true] {
            let mut site = CouplingPort::<1>::new(slave_params(tdpa, 0.0));
            let mut out = None;
            for k in 0..=100u64 {
                let x = 1e-4 * k as f64;
                site.receive(&sample(k, x, 0.1, 0.0));
                out = Some(site.step(&xs, &vs, DT, k));
            }
            let out = out.unwrap();
            if tdpa {
                assert!(out.x_cmd.x.abs() < 1e-3, "command {}", out.x_cmd.x);
                assert!(out.energy.margin() >= -1e-12);
                assert!(out.drift.x > 9e-3, "drift {}", out.drift.x);
            } else {
                assert_eq!(out.x_cmd.x, 0.01);
                assert!(out.energy.margin() < -1e-3);
            }
        }
    }

    #[test]
    fn drift_is_recovered_when_energy_arrives_and_not_before() {
        let xs = Vector1::new(0.0);
        let vs = Vector1::new(0.0);
        let mut site = CouplingPort::<1>::new(slave_params(true, 5.0));
        let mut k = 0u64;
        let mut step = |site: &mut CouplingPort<1>, x: f64, e_in: f64| {
            k += 1;
            site.receive(&sample(k, x, 0.0, e_in));
            site.step(&xs, &vs, DT, k)
        };
        step(&mut site, 0.0, 0.0);
        // A jump of the hand by 10 mm with no energy: the command stays.
        let held = (0..500).map(|_| step(&mut site, 0.01, 0.0)).last().unwrap();
        assert!(held.drift.x > 9e-3, "drift {}", held.drift.x);
        // Energy arrives (the hand did work at its end): the drift term
        // spends it and the command comes back toward the hand.
        let back = (0..2000)
            .map(|_| step(&mut site, 0.01, 1.0))
            .last()
            .unwrap();
        assert!(back.drift.x < 1e-4, "drift {}", back.drift.x);
        assert!(back.energy.margin() >= 0.0);
        assert!(back.energy.e_out <= back.energy.peer_e_in + back.energy.e_diss + 1e-12);
    }

    #[test]
    fn the_sites_own_damper_acts_on_the_device_but_not_on_the_channels_books() {
        let mut port = ForcePort::<1>::new(ForcePortParams {
            tdpa: true,
            alpha_max: f64::INFINITY,
            damping: 20.0,
        });
        // The slave pushes 3 N back, and has put 1 J in: nothing to damp.
        port.receive(&ForceSample {
            seq: 1,
            force: Vector1::new(3.0),
            e_in: 1.0,
        });
        let v = Vector1::new(0.1);
        let out = port.step(&Vector1::zeros(), &v, DT, 1);
        // −3 N from the channel, −20 N s/m · 0.1 m/s from the site.
        assert!((out.force.x - (-5.0)).abs() < 1e-12, "{}", out.force.x);
        // Only the channel's −3 N · 0.1 m/s is booked (as input: it opposes v).
        assert!((out.energy.e_in - 3e-4).abs() < 1e-15);
        assert_eq!(out.energy.e_out, 0.0);
        assert_eq!(out.pc.dissipated, 0.0);
        assert_eq!(out.sample.e_in, out.energy.e_in);
        // Changed while running; nonsense is no damping.
        for (set, expect) in [(5.0, 5.0), (-1.0, 0.0), (f64::NAN, 0.0)] {
            port.set_damping(set);
            assert_eq!(port.damping(), expect);
        }
    }

    #[test]
    fn injected_damping_grows_with_the_round_trip_within_the_dampers_bound() {
        let b = |rt| ForcePortParams::injected_damping(0.5, 100.0, rt, 1500.0);
        assert_eq!(b(0.0), 0.0);
        assert!((b(0.2) - 10.0).abs() < 1e-12);
        assert!((b(1.0) - 50.0).abs() < 1e-12);
        assert_eq!(b(100.0), 1500.0, "bounded like α");
        assert_eq!(b(-1.0), 0.0);
    }

    /// A 1-DOF delayed teleoperator: a hand (mass–damper–spring pulled to a
    /// set point) at the master site, a mass against a stiff spring at the
    /// slave site, the coupling at the slave site, `delay` samples each way.
    /// Returns (peak hand force over the last second, min margins).
    fn delayed_loop(tdpa: bool, placement: PortPlacement, delay: usize) -> (f64, f64, f64) {
        let mut slave = CouplingPort::<1>::new(CouplingPortParams {
            drift_speed_max: 0.05,
            ..params(tdpa, placement, 5.0)
        });
        let (m_h, b_h, k_h) = (1.5, 10.0, 300.0);
        let mut master = ForcePort::<1>::new(ForcePortParams {
            tdpa,
            alpha_max: ForcePortParams::alpha_limit(m_h, DT),
            damping: 0.0,
        });
        let (mut xh, mut vh) = (0.0f64, 0.0f64);
        let (mut xs, mut vs) = (0.0f64, 0.0f64);
        let m_s = 4.0;
        let wall = -0.02;
        let mut fwd = std::collections::VecDeque::new();
        let mut back = std::collections::VecDeque::new();
        let (mut peak, mut min_s, mut min_m) = (0.0f64, 0.0f64, 0.0f64);
        let n = 8000;
        for k in 0..n as u64 {
            let target = -0.05;
            if back.len() > delay {
                master.receive(&back.pop_front().unwrap());
            }
            let mo = master.step(&Vector1::new(xh), &Vector1::new(vh), DT, k);
            fwd.push_back(mo.sample);
            if fwd.len() > delay {
                slave.receive(&fwd.pop_front().unwrap());
            }
            let so = slave.step(&Vector1::new(xs), &Vector1::new(vs), DT, k);
            back.push_back(so.reply);
            min_s = min_s.min(so.energy.margin());
            min_m = min_m.min(mo.energy.margin());
            // Slave: a mass pushed by Fd against a wall spring with a little damping.
            let f_wall = if xs < wall {
                -2e4 * (xs - wall) - 20.0 * vs
            } else {
                0.0
            };
            vs += DT / m_s * (so.force.x + f_wall.max(0.0) - 2.0 * vs);
            xs += DT * vs;
            let fh = mo.force.x;
            vh += DT / m_h * (k_h * (target - xh) - b_h * vh + fh);
            xh += DT * vh;
            if k as usize > n - 1000 {
                peak = peak.max(fh.abs());
            }
        }
        (peak, min_s, min_m)
    }

    #[test]
    fn delayed_loop_diverges_without_tdpa_and_settles_with_it() {
        for placement in [PortPlacement::Device, PortPlacement::Command] {
            let (peak_off, min_s_off, min_m_off) = delayed_loop(false, placement, 100);
            assert!(
                peak_off > 50.0 || min_s_off.min(min_m_off) < -1.0,
                "{placement:?}: a 200 ms round trip should destabilize the hand: peak {peak_off} N"
            );
            let (peak_on, min_s, min_m) = delayed_loop(true, placement, 100);
            assert!(
                peak_on < 5.0,
                "{placement:?}: with TDPA the hand settles: {peak_on} N"
            );
            assert!(min_s >= -1e-9 && min_m >= -1e-9, "margins {min_s} {min_m}");
        }
    }

    #[test]
    fn device_port_charges_motion_not_pressing() {
        // No energy from the other site. A device held still (against a wall)
        // gets the full coupling force: no motion, no work. A device that
        // moves along the force gets none of it along the motion.
        let mut site = CouplingPort::<1>::new(params(true, PortPlacement::Device, 0.0));
        site.receive(&sample(1, 0.0, 0.0, 0.0));
        site.step(&Vector1::new(0.0), &Vector1::zeros(), DT, 1);
        site.receive(&sample(2, 0.02, 0.0, 0.0));
        let still = site.step(&Vector1::new(0.0), &Vector1::zeros(), DT, 2);
        assert!((still.force.x - 2.0).abs() < 1e-12, "{}", still.force.x);
        assert_eq!(still.pc.dissipated, 0.0);
        let moving = site.step(&Vector1::new(0.0), &Vector1::new(0.02), DT, 3);
        assert!(moving.force.x.abs() < 1e-9, "{}", moving.force.x);
        // The reply still carries the coupling's force: the other site feels it.
        assert!((moving.reply.force.x - 1.4).abs() < 1e-9);
        assert!(moving.energy.margin() >= -1e-15);
    }

    #[test]
    fn device_port_holds_motion_while_damping_and_returns_it_capped() {
        let mut site = CouplingPort::<1>::new(CouplingPortParams {
            drift_speed_max: 0.01,
            ..params(true, PortPlacement::Device, 5.0)
        });
        let moving = Vector1::new(0.1);
        let mut k = 0;
        let mut run = |site: &mut CouplingPort<1>, x: f64, e_in: f64, v: &Vector1<f64>| {
            k += 1;
            site.receive(&sample(k, x, 0.1, e_in));
            site.step(&Vector1::zeros(), v, DT, k)
        };
        run(&mut site, 0.0, 0.0, &moving);
        // Starved while moving with the hand: the damper works and the
        // command stops following along the motion.
        let mut out = None;
        for i in 1..=100 {
            out = Some(run(&mut site, 1e-4 * i as f64, 0.0, &moving));
        }
        let held = out.unwrap();
        assert!(held.drift.x > 9e-3, "drift {}", held.drift.x);
        // Energy arrives and the device is at rest: the damper idles and the
        // drift comes back no faster than 0.01 m/s.
        let before = held.drift.x;
        let back = run(&mut site, 0.01, 1.0, &Vector1::zeros());
        let back = run(&mut site, 0.01, 1.0, &Vector1::zeros())
            .drift
            .x
            .min(back.drift.x);
        assert!(
            before - back <= 2.0 * 0.01 * DT + 1e-12,
            "{before} → {back}"
        );
        let done = (0..3000)
            .map(|_| run(&mut site, 0.01, 1.0, &Vector1::zeros()))
            .last()
            .unwrap();
        assert!(done.drift.x.abs() < 1e-4, "drift {}", done.drift.x);
    }
    #[test]
    fn energy_claims_are_believed_only_as_far_as_the_power_bound_allows() {
        const MS: u64 = 1_000_000;
        // 100 W, 1 ms of slack, 3 refusals in a second are repeated.
        let mut c = EnergyClaims::new(100.0, MS, 3);
        // The first claim is the baseline, whatever it is: nothing credited.
        assert_eq!(c.judge(2.0, 1000 * MS), Ok(0.0));
        // 10 ms later: at most 100 W · 11 ms = 1.1 J more.
        assert_eq!(c.judge(2.5, 1010 * MS), Ok(0.5));
        assert!(matches!(
            c.judge(1e6, 1011 * MS),
            Err(ClaimRefusal::TooFast { .. })
        ));
        // The forgery changed nothing: the next honest claim is judged from 2.5 J.
        assert_eq!(c.believed(), 2.5);
        assert_eq!(c.judge(2.6, 1012 * MS).map(|e| (e * 10.0).round()), Ok(6.0));
        assert!(matches!(
            c.judge(2.59, 1013 * MS),
            Err(ClaimRefusal::Fell { .. })
        ));
        assert_eq!(c.judge(f64::NAN, 1014 * MS), Err(ClaimRefusal::NotFinite));
        assert_eq!(c.judge(-1.0, 1014 * MS), Err(ClaimRefusal::NotFinite));
        assert_eq!(c.refused(), 4);
        assert!(c.repeated(1015 * MS), "three refusals within a second");
        assert!(!c.repeated(3000 * MS), "not once a second has passed");
        // 1 s later the bound has grown by 100 J.
        assert!(c.judge(102.5, 2012 * MS).is_ok());
        assert!(c.judge(203.0, 3012 * MS).is_err());
        // Equal claims (a master at rest) are always believed.
        assert!(c.judge(102.5, 2012 * MS).is_ok());
        // A new stream starts from its own first claim, lower or not.
        c.new_stream();
        assert_eq!(c.judge(0.0, 3100 * MS), Ok(0.0));
        assert_eq!(c.judge(0.001, 3101 * MS), Ok(0.001));
    }

    #[test]
    fn isolated_refusals_are_not_repeated() {
        const S: u64 = 1_000_000_000;
        let mut c = EnergyClaims::new(10.0, 0, 3);
        c.judge(0.0, 0).unwrap();
        for k in 1..=10u64 {
            assert!(c.judge(f64::INFINITY, k * S).is_err());
            assert!(!c.repeated(k * S), "one refusal a second");
        }
        let mut c = EnergyClaims::new(10.0, 0, 1);
        assert!(c.judge(f64::INFINITY, 5).is_err());
        assert!(c.repeated(5));
    }
}
