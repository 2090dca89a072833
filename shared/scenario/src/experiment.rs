//! The paper's experiments in one process: deterministic, faster than real
//! time, for any arm the configuration describes ([`crate::slave`]).

use crate::figures::{TrackingFigures, WallGeometry};
use crate::network::{DelayLine, Direction};
use crate::slave::{
    Body, ExperimentError, Setup, Slave, from_xyz, null_space_speed, to_xyz, with_slave,
};
use crate::teleop::ChannelSample;
use mbfc_config::{Config, ControllerKind};
use mbfc_control::{ForceController, ForceInput, ModelBased1Dof, OneDofInput};
use mbfc_sim::{MassSpring1Dof, MassSpringParams};
use nalgebra::Vector3;

/// One control tick as a servo would log it, in the base frame's x, y, z
/// (z = 0 for a planar task).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceSample {
    /// Time since the start, s.
    pub t: f64,
    /// Measured end-effector position and velocity.
    pub x: [f64; 3],
    /// Measured end-effector velocity J q̇.
    pub xd: [f64; 3],
    /// Desired force applied this tick.
    pub fd: [f64; 3],
    /// Measured force used this tick.
    pub fe: [f64; 3],
    /// Energy audit D(t) at the end of the tick (NaN when unknown).
    pub energy_j: f64,
    /// Work done on the robot through its ports so far, ∫ (Fd − Fe)·ẋ dt
    /// (the audit's D plus the stored energy; NaN when unknown).
    pub port_work_j: f64,
}

/// A run of an experiment.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Who ran.
    pub controller: ControllerKind,
    /// Every tick.
    pub samples: Vec<TraceSample>,
    /// Minimum of the energy audit over the run.
    pub energy_min_j: f64,
    /// Telerobotic runs: the master and the channel at each tick (empty otherwise).
    pub channel: Vec<ChannelSample>,
    /// A redundant arm (more joints than task coordinates): the joint speed
    /// the tool does not see at each tick, rad/s
    /// ([`null_space_speed`]); empty otherwise.
    pub null_space_speed: Vec<f64>,
}

impl Trace {
    /// The force-tracking figures against `wall`.
    pub fn figures(&self, wall: &WallGeometry) -> TrackingFigures {
        TrackingFigures::compute(
            self.controller.name(),
            &self.samples,
            wall,
            Some(self.energy_min_j),
        )
    }

    /// The largest null-space joint speed over the samples with `from_s ≤ t
    /// < to_s` (rad/s); `None` for an arm without redundancy.
    pub fn null_space_speed_peak(&self, from_s: f64, to_s: f64) -> Option<f64> {
        self.samples
            .iter()
            .zip(&self.null_space_speed)
            .filter(|(s, _)| s.t >= from_s && s.t < to_s)
            .map(|(_, v)| *v)
            .fold(None, |acc: Option<f64>, v| {
                Some(acc.map_or(v, |a| a.max(v)))
            })
    }
}

pub(crate) fn ticks(c: &Config, duration_s: f64) -> usize {
    (duration_s / c.control.period_s).round() as usize
}

/// The unit-force push: a constant desired force from rest. The command
/// crosses the forward delay line (late, jittered, lossy: the slave holds
/// the newest it has); nothing comes back through the network, so there is
/// no loop for passivity control to guard. The paper's test of a planar
/// arm: `push.force` lies in the x–y plane of the base frame.
pub fn run_push(c: &Config, kind: ControllerKind) -> Result<Trace, ExperimentError> {
    let force = Vector3::new(c.push.force[0], c.push.force[1], 0.0);
    let mut line: DelayLine<(u64, Vector3<f64>)> = DelayLine::from_config(c, Direction::Forward);
    let mut newest: Option<(u64, Vector3<f64>)> = None;
    let mut k = 0u64;
    run_with_desired_force(c, kind, c.push.start, c.push.duration_s, |_, _, _| {
        line.send(k, (k, force));
        line.deliver(k, |m| {
            if newest.is_none_or(|n| m.0 > n.0) {
                newest = Some(*m);
            }
        });
        k += 1;
        newest.map_or(Vector3::zeros(), |n| n.1)
    })
}

/// The slave alone from rest, no network (the push, and
/// `examples/free_force.rs`): each tick's desired force from
/// `desired_force(t, x, ẋ)` in the base frame's x, y, z (the task's
/// coordinates of it are applied; z is 0 for a planar task). The planar
/// arm's tool starts at `start` (solved on the configured branch); an arm
/// with `robot.start_q` starts there.
pub fn run_with_desired_force(
    c: &Config,
    kind: ControllerKind,
    start: [f64; 2],
    duration_s: f64,
    desired_force: impl FnMut(f64, &Vector3<f64>, &Vector3<f64>) -> Vector3<f64>,
) -> Result<Trace, ExperimentError> {
    with_slave(
        c,
        kind,
        start,
        DesiredForce {
            kind,
            duration_s,
            desired_force,
        },
    )
}

struct DesiredForce<F> {
    kind: ControllerKind,
    duration_s: f64,
    desired_force: F,
}

impl<F: FnMut(f64, &Vector3<f64>, &Vector3<f64>) -> Vector3<f64>> Body for DesiredForce<F> {
    type Output = Trace;

    fn run<S, C, const N: usize, const D: usize>(
        mut self,
        c: &Config,
        setup: Setup<S, C, D>,
    ) -> Trace
    where
        S: Slave<N, D>,
        C: ForceController<N, D>,
    {
        let Setup {
            mut slave,
            mut controller,
            ..
        } = setup;
        let n = ticks(c, self.duration_s);
        // One plant tick per step: the nominal period, exactly.
        let dt = c.control.period_s;
        let mut samples = Vec::with_capacity(n);
        let mut null_speed = Vec::with_capacity(if N > D { n } else { 0 });
        for _ in 0..n {
            let t = slave.time();
            let s = slave.sense();
            let (x, j) = slave.tool(&s.q);
            let xd = j * s.qd;
            let (x3, xd3) = (to_xyz(&x), to_xyz(&xd));
            let fd = from_xyz::<D>(
                &(self.desired_force)(t, &Vector3::from(x3), &Vector3::from(xd3)).into(),
            );
            let out = controller.step(&ForceInput {
                t,
                dt,
                q: s.q,
                qd: s.qd,
                fd,
                fe: s.fe,
            });
            slave.step(&out.tau, &fd);
            if let Some(v) = null_space_speed(&j, &s.qd) {
                null_speed.push(v);
            }
            samples.push(TraceSample {
                t,
                x: x3,
                xd: xd3,
                fd: to_xyz(&fd),
                fe: to_xyz(&s.fe),
                energy_j: slave.audit().absorbed(),
                port_work_j: slave.audit().port_work,
            });
        }
        Trace {
            controller: self.kind,
            samples,
            energy_min_j: slave.audit().min_absorbed,
            channel: Vec::new(),
            null_space_speed: null_speed,
        }
    }
}

/// Result of the 1-DOF passivity study.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OneDofResult {
    /// The point-mass model's mass over the robot's, Mr / M.
    pub mass_ratio: f64,
    /// Minimum of the energy audit D(t), J (negative: the loop produced energy).
    pub energy_min_j: f64,
    /// Oscillation amplitude over the last quarter second over that of the
    /// first quarter second after the pulse: < 1 decays, > 1 grows.
    pub amplitude_growth: f64,
}

/// A frictionless mass on a spring under the 1-DOF model-based controller
/// with Mr = mass_ratio · M, kicked by a force pulse.
pub fn run_passivity_1dof(c: &Config, mass_ratio: f64) -> OneDofResult {
    let p = &c.passivity_1dof;
    let dt = c.control.period_s;
    let mut plant = MassSpring1Dof::new(MassSpringParams {
        mass: p.mass,
        stiffness: p.stiffness,
        noise_std: c.sensor.noise_std,
        latency_ticks: p.latency_samples,
        seed: c.sensor.seed,
        dt,
        substeps: c.sim.substeps,
    });
    let mut controller = ModelBased1Dof::new(mass_ratio * p.mass, p.kv);
    let n = ticks(c, p.duration_s);
    let mut x = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * dt;
        let s = plant.sense();
        let fd = if t < p.pulse_s { p.pulse_n } else { 0.0 };
        let out = controller.step(&OneDofInput {
            dt,
            xd: s.xd,
            fd,
            fe: s.fe,
        });
        plant.step(out.force, fd);
        x.push((t, plant.position()));
    }
    let window = 0.25f64.min(p.duration_s / 4.0);
    let amplitude = |from: f64, to: f64| {
        let (lo, hi) = x
            .iter()
            .filter(|(t, _)| *t >= from && *t < to)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, v)| {
                (lo.min(v), hi.max(v))
            });
        if hi >= lo { 0.5 * (hi - lo) } else { 0.0 }
    };
    let early = amplitude(p.pulse_s, p.pulse_s + window);
    let late = amplitude(p.duration_s - window, p.duration_s);
    OneDofResult {
        mass_ratio,
        energy_min_j: plant.audit().min_absorbed,
        amplitude_growth: if early > 0.0 { late / early } else { f64::NAN },
    }
}
