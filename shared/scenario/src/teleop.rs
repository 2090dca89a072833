//! Telerobotic force tracking across a network: the master site (the paper's
//! position-source master, or a hand modelled as an impedance) and the slave
//! site joined by a delay line in each direction, with the coupling computed
//! at the slave site (shipped) or at the master site (the non-passive
//! baseline), and time-domain passivity control of the channel at both ends.
//!
//! With no delay, no TDPA and the position source this is exactly the
//! paper's experiment: the slave's Fd at tick k is the coupling on the
//! master's motion and the slave's state of tick k.

use crate::experiment::{Trace, TraceSample};
use crate::master::PaperProfile;
use crate::network::{DelayLine, Direction};
use crate::slave::{Body, ExperimentError, Setup, Slave, null_space_speed, to_xyz, with_slave};
use mbfc_config::{Config, ControllerKind, CouplingSite, HandModel, TdpaPort};
use mbfc_control::tdpa::{CouplingPortOutput, ForcePortOutput};
use mbfc_control::{
    CouplingPort, CouplingPortParams, ForceController, ForceInput, ForcePort, ForcePortParams,
    ForceSample, MotionSample, PortEnergy, PortPlacement, PositionCoupling,
};
use mbfc_sim::{HandParams, OperatorHand};
use nalgebra::SVector;

/// The channel and the master site at one tick, in the base frame's x, y, z
/// (z = 0 for a planar task).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChannelSample {
    /// The hand (the master) at this tick: position, velocity, and the force
    /// the channel applies to it (for a position source: the force it would feel).
    pub hand_x: [f64; 3],
    /// The hand's velocity.
    pub hand_v: [f64; 3],
    /// The force on the hand.
    pub hand_force: [f64; 3],
    /// The coupling's remote end as commanded, and its drift from the newest
    /// remote position received (mm).
    pub x_cmd: [f64; 3],
    /// The drift, mm.
    pub drift_mm: f64,
    /// The two ports of the channel.
    pub master: PortEnergy,
    /// The slave's port.
    pub slave: PortEnergy,
}

fn hand_params(c: &Config) -> HandParams {
    HandParams {
        mass: c.master.hand_mass_kg,
        damping: c.master.hand_damping,
        stiffness: c.master.hand_stiffness,
    }
}

/// The operator: the profile itself, or a hand pulled along it.
enum Master<const D: usize> {
    Position(PaperProfile<D>),
    Hand(PaperProfile<D>, OperatorHand<D>),
}

impl<const D: usize> Master<D> {
    fn state(&self, t: f64) -> (SVector<f64, D>, SVector<f64, D>) {
        match self {
            Master::Position(p) => p.at(t),
            Master::Hand(_, h) => (h.position(), h.velocity()),
        }
    }

    fn advance(&mut self, t: f64, force: &SVector<f64, D>, dt: f64) {
        if let Master::Hand(p, h) = self {
            let (x_ref, v_ref) = p.at(t);
            h.step(&x_ref, &v_ref, force, dt);
        }
    }
}

/// The coupling site's settings from `[teleop]` and `[network]`; `mass`
/// bounds its device damper (the mass it acts on).
pub fn coupling_port_params(c: &Config, mass: f64) -> CouplingPortParams {
    let coupling = PositionCoupling {
        kp: c.teleop.kp,
        kd: c.teleop.kd,
    };
    let dt = c.control.period_s;
    let n = &c.network;
    CouplingPortParams {
        coupling,
        tdpa: n.tdpa,
        placement: match n.tdpa_port {
            TdpaPort::Device => PortPlacement::Device,
            TdpaPort::Command => PortPlacement::Command,
        },
        drift_gain: n.drift_gain_per_s,
        drift_speed_max: n.drift_speed_max_mps,
        alpha_max: ForcePortParams::alpha_limit(mass, dt),
        beta_max: CouplingPortParams::beta_limit(&coupling, dt),
    }
}

/// The force site's settings; `mass` bounds its dampers (the mass they act
/// on). With TDPA and the coupling at the slave, the force site is the
/// operator's, and it damps a hand (simulated or a device's, not the
/// position source) by the configured round trip
/// ([`ForcePortParams::injected_damping`]); online the master process
/// replaces that by the bridge's measured round trip.
pub fn force_port_params(c: &Config, mass: f64) -> ForcePortParams {
    let n = &c.network;
    let alpha_max = ForcePortParams::alpha_limit(mass, c.control.period_s);
    let round_trip_s = (n.forward_delay_ms() + n.backward_delay_ms()) * 1e-3;
    ForcePortParams {
        tdpa: n.tdpa,
        alpha_max,
        damping: ForcePortParams::injected_damping(
            master_damping_gain(c),
            c.teleop.kp,
            round_trip_s,
            alpha_max,
        ),
    }
}

/// `network.master_damping_gain` where the master damps the hand (TDPA on,
/// the coupling at the slave, a hand), else 0. A position source cannot
/// sway, and damping it would only add to what it is reported to feel.
pub fn master_damping_gain(c: &Config) -> f64 {
    let n = &c.network;
    if n.tdpa && n.coupling == CouplingSite::SlaveSite && c.master.hand != HandModel::Position {
        n.master_damping_gain
    } else {
        0.0
    }
}

/// Telerobotic force tracking with the configured network and master, on
/// the configuration's arm: the master's profile starts at the tool's start
/// and moves along `master.direction` (its task coordinates).
pub fn run_telerobotic(c: &Config, kind: ControllerKind) -> Result<Trace, ExperimentError> {
    with_slave(c, kind, c.telerobotic.start, Telerobotic { kind })
}

struct Telerobotic {
    kind: ControllerKind,
}

impl Body for Telerobotic {
    type Output = Trace;

    fn run<S, C, const N: usize, const D: usize>(self, c: &Config, setup: Setup<S, C, D>) -> Trace
    where
        S: Slave<N, D>,
        C: ForceController<N, D>,
    {
        let Setup {
            mut slave,
            mut controller,
            start_x,
            min_mass: slave_mass,
        } = setup;
        let profile = PaperProfile::<D>::from_config(c, start_x);
        let mut master = match c.master.hand {
            HandModel::Position => Master::Position(profile),
            // Offline there is no device: the simulated one (examples/haptic_device.rs)
            // is this same hand, pulled along the profile.
            HandModel::Impedance | HandModel::Device => Master::Hand(
                profile,
                OperatorHand::new(hand_params(c), profile.at(0.0).0),
            ),
        };
        let dt = c.control.period_s;
        let mut channel = Channel::<D>::from_config(c, slave_mass);
        let ticks = (c.telerobotic.duration_s / dt).round() as usize;
        let mut samples = Vec::with_capacity(ticks);
        let mut channel_samples = Vec::with_capacity(ticks);
        let mut null_speed = Vec::with_capacity(if N > D { ticks } else { 0 });

        for k in 0..ticks as u64 {
            let t = slave.time();
            let s = slave.sense();
            let (x, j) = slave.tool(&s.q);
            let xd = j * s.qd;
            let (xh, vh) = master.state(t);
            let e = channel.exchange((&xh, &vh), (&x, &xd), dt, k);

            let out = controller.step(&ForceInput {
                t,
                dt,
                q: s.q,
                qd: s.qd,
                fd: e.fd,
                fe: s.fe,
            });
            slave.step(&out.tau, &e.fd);
            master.advance(t, &e.hand_force, dt);
            if let Some(v) = null_space_speed(&j, &s.qd) {
                null_speed.push(v);
            }
            samples.push(TraceSample {
                t,
                x: to_xyz(&x),
                xd: to_xyz(&xd),
                fd: to_xyz(&e.fd),
                fe: to_xyz(&s.fe),
                energy_j: slave.audit().absorbed(),
                port_work_j: slave.audit().port_work,
            });
            channel_samples.push(ChannelSample {
                hand_x: to_xyz(&xh),
                hand_v: to_xyz(&vh),
                hand_force: to_xyz(&e.hand_force),
                x_cmd: to_xyz(&e.x_cmd),
                drift_mm: e.drift.norm() * 1e3,
                master: e.master_energy,
                slave: e.slave_energy,
            });
        }
        Trace {
            controller: self.kind,
            samples,
            energy_min_j: slave.audit().min_absorbed,
            channel: channel_samples,
            null_space_speed: null_speed,
        }
    }
}

/// What crosses the network, either way: a device's motion (to the site
/// that couples) or the coupling's force (back to the other site).
#[derive(Debug, Clone, Copy)]
enum Wire<const D: usize> {
    Motion(MotionSample<D>),
    Force(ForceSample<D>),
}

/// The delayed channel between the two sites, with a port at each end: the
/// coupling port where the coupling is computed (the slave site, shipped;
/// or the master site), the force port at the other end.
struct Channel<const D: usize> {
    coupling_site: CouplingSite,
    coupling: CouplingPort<D>,
    force: ForcePort<D>,
    /// Master → slave.
    forward: DelayLine<Wire<D>>,
    /// Slave → master.
    backward: DelayLine<Wire<D>>,
}

/// One tick of the channel as the two sites see it.
struct Exchanged<const D: usize> {
    /// The slave's desired force.
    fd: SVector<f64, D>,
    /// The force on the hand.
    hand_force: SVector<f64, D>,
    /// The coupling's remote end as commanded, and its drift.
    x_cmd: SVector<f64, D>,
    drift: SVector<f64, D>,
    master_energy: PortEnergy,
    slave_energy: PortEnergy,
}

impl<const D: usize> Channel<D> {
    fn from_config(c: &Config, slave_mass: f64) -> Self {
        let hand_mass = c.master.hand_mass_kg;
        // Each site's damper is bounded by the mass of its own device.
        let (coupling_mass, force_mass) = match c.network.coupling {
            CouplingSite::SlaveSite => (slave_mass, hand_mass),
            CouplingSite::MasterSite => (hand_mass, slave_mass),
        };
        Channel {
            coupling_site: c.network.coupling,
            coupling: CouplingPort::new(coupling_port_params(c, coupling_mass)),
            force: ForcePort::new(force_port_params(c, force_mass)),
            forward: DelayLine::from_config(c, Direction::Forward),
            backward: DelayLine::from_config(c, Direction::Backward),
        }
    }

    /// One tick: the hand's and the slave's (position, velocity) in, each
    /// site's output of this tick out.
    fn exchange(
        &mut self,
        hand: (&SVector<f64, D>, &SVector<f64, D>),
        slave: (&SVector<f64, D>, &SVector<f64, D>),
        dt: f64,
        k: u64,
    ) -> Exchanged<D> {
        match self.coupling_site {
            CouplingSite::SlaveSite => {
                let (m, s) = couple(
                    &mut self.force,
                    hand,
                    &mut self.forward,
                    &mut self.coupling,
                    slave,
                    &mut self.backward,
                    dt,
                    k,
                );
                Exchanged {
                    fd: s.force,
                    hand_force: m.force,
                    x_cmd: s.x_cmd,
                    drift: s.drift,
                    master_energy: m.energy,
                    slave_energy: s.energy,
                }
            }
            CouplingSite::MasterSite => {
                let (s, m) = couple(
                    &mut self.force,
                    slave,
                    &mut self.backward,
                    &mut self.coupling,
                    hand,
                    &mut self.forward,
                    dt,
                    k,
                );
                Exchanged {
                    fd: s.force,
                    hand_force: m.force,
                    x_cmd: m.x_cmd,
                    drift: m.drift,
                    master_energy: m.energy,
                    slave_energy: s.energy,
                }
            }
        }
    }
}

/// One tick of a coupling across the network, whichever site couples. The
/// force port's site takes the newest force back, damps, and sends its
/// device's motion on `to_coupling`; the coupling site takes the newest
/// motion, couples it against its own device's state of this tick, and
/// sends the force back on `to_force`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn couple<const D: usize>(
    force_port: &mut ForcePort<D>,
    force_device: (&SVector<f64, D>, &SVector<f64, D>),
    to_coupling: &mut DelayLine<Wire<D>>,
    coupling_port: &mut CouplingPort<D>,
    coupling_device: (&SVector<f64, D>, &SVector<f64, D>),
    to_force: &mut DelayLine<Wire<D>>,
    dt: f64,
    k: u64,
) -> (ForcePortOutput<D>, CouplingPortOutput<D>) {
    to_force.deliver(k, |m| {
        if let Wire::Force(f) = m {
            force_port.receive(f)
        }
    });
    let fo = force_port.step(force_device.0, force_device.1, dt, k);
    to_coupling.send(k, Wire::Motion(fo.sample));
    to_coupling.deliver(k, |m| {
        if let Wire::Motion(s) = m {
            coupling_port.receive(s)
        }
    });
    let co = coupling_port.step(coupling_device.0, coupling_device.1, dt, k);
    to_force.send(k, Wire::Force(co.reply));
    (fo, co)
}
