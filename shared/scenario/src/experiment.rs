//! The paper's experiments in one process: deterministic, faster than real time.

use crate::controllers::ArmController;
use crate::figures::{TrackingFigures, WallGeometry};
use crate::network::{DelayLine, Direction};
use crate::plant::plant_at;
use crate::teleop::ChannelSample;
use mbfc_config::{Config, ControllerKind};
use mbfc_control::{ForceController, ForceInput, ModelBased1Dof, OneDofInput};
use mbfc_sim::{MassSpring1Dof, MassSpringParams};
use nalgebra::Vector2;

/// One control tick as a servo would log it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceSample {
    pub t: f64,
    /// Measured end-effector position and velocity.
    pub x: [f64; 2],
    pub xd: [f64; 2],
    /// Desired force applied this tick, measured force used this tick.
    pub fd: [f64; 2],
    pub fe: [f64; 2],
    /// Energy audit D(t) at the end of the tick (NaN when unknown).
    pub energy_j: f64,
    /// Work done on the robot through its ports so far, ∫ (Fd − Fe)·ẋ dt
    /// (the audit's D plus kinetic energy; NaN when unknown).
    pub port_work_j: f64,
}

#[derive(Debug, Clone)]
pub struct Trace {
    pub controller: ControllerKind,
    pub samples: Vec<TraceSample>,
    /// Minimum of the energy audit over the run.
    pub energy_min_j: f64,
    /// Telerobotic runs: the master and the channel at each tick (empty otherwise).
    pub channel: Vec<ChannelSample>,
}

impl Trace {
    pub fn figures(&self, wall: &WallGeometry) -> TrackingFigures {
        TrackingFigures::compute(
            self.controller.name(),
            &self.samples,
            wall,
            Some(self.energy_min_j),
        )
    }
}

fn ticks(c: &Config, duration_s: f64) -> usize {
    (duration_s / c.control.period_s).round() as usize
}

/// The unit-force push: a constant desired force from rest. The command
/// crosses the forward delay line (late, jittered, lossy: the slave holds
/// the newest it has); nothing comes back through the network, so there is
/// no loop for passivity control to guard.
pub fn run_push(c: &Config, kind: ControllerKind) -> Trace {
    let force = Vector2::from(c.push.force);
    let mut line: DelayLine<(u64, Vector2<f64>)> = DelayLine::from_config(c, Direction::Forward);
    let mut newest: Option<(u64, Vector2<f64>)> = None;
    let mut k = 0u64;
    run_with_desired_force(c, kind, c.push.start, c.push.duration_s, |_, _, _| {
        line.send(k, (k, force));
        line.deliver(k, |m| {
            if newest.is_none_or(|n| m.0 > n.0) {
                newest = Some(*m);
            }
        });
        k += 1;
        newest.map_or(Vector2::zeros(), |n| n.1)
    })
}

/// The slave alone from rest at `start`: each tick's desired force from
/// `desired_force(t, x, ẋ)`, no network (the push, and
/// `examples/free_force.rs`).
pub fn run_with_desired_force(
    c: &Config,
    kind: ControllerKind,
    start: [f64; 2],
    duration_s: f64,
    mut desired_force: impl FnMut(f64, &Vector2<f64>, &Vector2<f64>) -> Vector2<f64>,
) -> Trace {
    let mut plant = plant_at(c, start);
    let arm = plant.params().arm;
    let mut controller = ArmController::from_config(c, kind);
    let n = ticks(c, duration_s);
    // One plant tick per step: the nominal period, exactly.
    let dt = c.control.period_s;
    let mut samples = Vec::with_capacity(n);
    for _ in 0..n {
        let t = plant.time();
        let s = plant.sense();
        let terms = arm.terms(&s.q);
        let x = terms.x;
        let xd = terms.jacobian * s.qd;
        let fd = desired_force(t, &x, &xd);
        let out = controller.step(&ForceInput {
            t,
            dt,
            q: s.q,
            qd: s.qd,
            fd,
            fe: s.fe,
        });
        plant.step(&out.tau, &fd);
        samples.push(TraceSample {
            t,
            x: x.into(),
            xd: xd.into(),
            fd: fd.into(),
            fe: s.fe.into(),
            energy_j: plant.audit().absorbed(),
            port_work_j: plant.audit().port_work,
        });
    }
    Trace {
        controller: kind,
        samples,
        energy_min_j: plant.audit().min_absorbed,
        channel: Vec::new(),
    }
}

/// Result of the 1-DOF passivity study.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OneDofResult {
    pub mass_ratio: f64,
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
