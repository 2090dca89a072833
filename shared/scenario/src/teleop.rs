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
use mbfc_control::passivity::symmetric_min_eigenvalue;
use mbfc_control::{
    ArmDynamics, CouplingPort, CouplingPortParams, ForceController, ForceInput, ForcePort,
    ForcePortParams, ForceSample, MotionSample, PortEnergy, PortPlacement, PositionCoupling,
};
use mbfc_sim::{HandParams, OperatorHand};
use nalgebra::{SVector, Vector2};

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

/// The smallest effective Cartesian mass of the planar arm with its tool at
/// `x` (kg): what a damper on the slave's desired force acts on. (Any arm:
/// [`crate::robot::min_cartesian_mass`] at its start pose.)
pub fn slave_min_mass(c: &Config, x: [f64; 2]) -> f64 {
    let arm = c.arm.arm();
    arm.inverse_kinematics(&Vector2::from(x), c.arm.elbow_up)
        .ok()
        .and_then(|q| arm.cartesian_mass(&q))
        .map(symmetric_min_eigenvalue)
        .unwrap_or(1.0)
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
        let n = &c.network;
        let hand_mass = c.master.hand_mass_kg;
        // Each site's damper is bounded by the mass of its own device.
        let (coupling_mass, force_mass) = match n.coupling {
            CouplingSite::SlaveSite => (slave_mass, hand_mass),
            CouplingSite::MasterSite => (hand_mass, slave_mass),
        };
        let coupling_port = CouplingPort::<D>::new(coupling_port_params(c, coupling_mass));
        let force_port = ForcePort::<D>::new(force_port_params(c, force_mass));
        let mut forward: DelayLine<Fwd<D>> = DelayLine::from_config(c, Direction::Forward);
        let mut backward: DelayLine<Bwd<D>> = DelayLine::from_config(c, Direction::Backward);

        let ticks = (c.telerobotic.duration_s / dt).round() as usize;
        let mut samples = Vec::with_capacity(ticks);
        let mut channel = Vec::with_capacity(ticks);
        let mut null_speed = Vec::with_capacity(if N > D { ticks } else { 0 });

        // The port at each site: the shipped architecture couples at the slave.
        let mut slave_coupling = None;
        let mut master_force = None;
        let mut master_coupling = None;
        let mut slave_force = None;
        match n.coupling {
            CouplingSite::SlaveSite => {
                slave_coupling = Some(coupling_port);
                master_force = Some(force_port);
            }
            CouplingSite::MasterSite => {
                master_coupling = Some(coupling_port);
                slave_force = Some(force_port);
            }
        }

        for k in 0..ticks as u64 {
            let t = slave.time();
            let s = slave.sense();
            let (x, j) = slave.tool(&s.q);
            let xd = j * s.qd;
            let (xh, vh) = master.state(t);

            let (fd, hand_force, x_cmd, drift, master_energy, slave_energy);
            if let (Some(mport), Some(sport)) = (master_force.as_mut(), slave_coupling.as_mut()) {
                // Master: the newest force back, the damper on the hand, the motion out.
                backward.deliver(k, |m| {
                    if let Bwd::Force(f) = m {
                        mport.receive(f)
                    }
                });
                let mo = mport.step(&xh, &vh, dt, k);
                forward.send(k, Fwd::Motion(mo.sample));
                // Slave: the newest motion in, the coupling on this cycle's state, the force back.
                forward.deliver(k, |m| {
                    if let Fwd::Motion(s) = m {
                        sport.receive(s)
                    }
                });
                let so = sport.step(&x, &xd, dt, k);
                backward.send(k, Bwd::Force(so.reply));
                fd = so.force;
                hand_force = mo.force;
                x_cmd = so.x_cmd;
                drift = so.drift;
                master_energy = mo.energy;
                slave_energy = so.energy;
            } else if let (Some(mport), Some(sport)) =
                (master_coupling.as_mut(), slave_force.as_mut())
            {
                // Slave: the newest Fd in, its damper, the slave's motion out.
                forward.deliver(k, |m| {
                    if let Fwd::Force(f) = m {
                        sport.receive(f)
                    }
                });
                let so = sport.step(&x, &xd, dt, k);
                backward.send(k, Bwd::Motion(so.sample));
                // Master: the coupling against the delayed slave; the hand feels it directly.
                backward.deliver(k, |m| {
                    if let Bwd::Motion(s) = m {
                        mport.receive(s)
                    }
                });
                let mo = mport.step(&xh, &vh, dt, k);
                forward.send(k, Fwd::Force(mo.reply));
                fd = so.force;
                hand_force = mo.force;
                x_cmd = mo.x_cmd;
                drift = mo.drift;
                master_energy = mo.energy;
                slave_energy = so.energy;
            } else {
                unreachable!("one port at each site");
            }

            let out = controller.step(&ForceInput {
                t,
                dt,
                q: s.q,
                qd: s.qd,
                fd,
                fe: s.fe,
            });
            slave.step(&out.tau, &fd);
            master.advance(t, &hand_force, dt);
            if let Some(v) = null_space_speed(&j, &s.qd) {
                null_speed.push(v);
            }
            samples.push(TraceSample {
                t,
                x: to_xyz(&x),
                xd: to_xyz(&xd),
                fd: to_xyz(&fd),
                fe: to_xyz(&s.fe),
                energy_j: slave.audit().absorbed(),
                port_work_j: slave.audit().port_work,
            });
            channel.push(ChannelSample {
                hand_x: to_xyz(&xh),
                hand_v: to_xyz(&vh),
                hand_force: to_xyz(&hand_force),
                x_cmd: to_xyz(&x_cmd),
                drift_mm: drift.norm() * 1e3,
                master: master_energy,
                slave: slave_energy,
            });
        }
        Trace {
            controller: self.kind,
            samples,
            energy_min_j: slave.audit().min_absorbed,
            channel,
            null_space_speed: null_speed,
        }
    }
}

/// Master → slave: the hand's motion (slave-site coupling) or Fd (master-site).
#[derive(Debug, Clone, Copy)]
enum Fwd<const D: usize> {
    Motion(MotionSample<D>),
    Force(ForceSample<D>),
}

/// Slave → master: the coupling force (slave-site) or the slave's motion (master-site).
#[derive(Debug, Clone, Copy)]
enum Bwd<const D: usize> {
    Force(ForceSample<D>),
    Motion(MotionSample<D>),
}
