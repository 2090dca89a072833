//! A frictionless mass pressing on a bilateral spring: the 1-DOF plant of the
//! passivity study. x = 0 is the spring at rest; the robot pushes in +x.

use crate::audit::EnergyAudit;
use crate::rng::NoiseRng;

#[derive(Debug, Clone, Copy, PartialEq)]
/// The 1-DOF plant's settings.
pub struct MassSpringParams {
    /// Mass, kg.
    pub mass: f64,
    /// The spring's stiffness, N/m.
    pub stiffness: f64,
    /// Standard deviation of the force sensor's noise, N.
    pub noise_std: f64,
    /// The force read at tick k was true at tick k − latency.
    pub latency_ticks: usize,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Control tick, s.
    pub dt: f64,
    /// Integration substeps per tick.
    pub substeps: usize,
}

const HISTORY: usize = crate::arm::MAX_SENSOR_LATENCY + 1;

#[derive(Debug, Clone)]
/// The 1-DOF plant: a frictionless mass pressing on a bilateral spring.
pub struct MassSpring1Dof {
    params: MassSpringParams,
    x: f64,
    v: f64,
    x_last_tick: f64,
    tick: u64,
    fe_readings: [f64; HISTORY],
    rng: NoiseRng,
    audit: EnergyAudit,
}

/// One tick's measurements: position, backward-difference velocity, and the
/// delayed, noisy spring force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneDofSensors {
    /// Position, m.
    pub x: f64,
    /// Backward difference of the positions, m/s.
    pub xd: f64,
    /// The spring force, N, delayed and noisy.
    pub fe: f64,
}

impl MassSpring1Dof {
    /// At rest at x = 0 (latency clamped to [`MAX_SENSOR_LATENCY`](crate::arm::MAX_SENSOR_LATENCY), at least one substep).
    pub fn new(mut params: MassSpringParams) -> Self {
        params.latency_ticks = params.latency_ticks.min(crate::arm::MAX_SENSOR_LATENCY);
        params.substeps = params.substeps.max(1);
        let mut plant = MassSpring1Dof {
            params,
            x: 0.0,
            v: 0.0,
            x_last_tick: 0.0,
            tick: 0,
            fe_readings: [0.0; HISTORY],
            rng: NoiseRng::new(params.seed),
            audit: EnergyAudit::default(),
        };
        plant.record_sensor_reading();
        plant
    }

    fn record_sensor_reading(&mut self) {
        let noise = self.rng.normal() * self.params.noise_std;
        self.fe_readings[(self.tick % HISTORY as u64) as usize] =
            self.params.stiffness * self.x + noise;
    }

    /// This tick's measurements.
    pub fn sense(&self) -> OneDofSensors {
        let latency = self.params.latency_ticks as u64;
        let fe = if self.tick >= latency {
            self.fe_readings[((self.tick - latency) % HISTORY as u64) as usize]
        } else {
            0.0
        };
        OneDofSensors {
            x: self.x,
            xd: (self.x - self.x_last_tick) / self.params.dt,
            fe,
        }
    }

    /// Position now, m.
    pub fn position(&self) -> f64 {
        self.x
    }

    /// The energy audit so far.
    pub fn audit(&self) -> &EnergyAudit {
        &self.audit
    }

    /// Advance one tick with actuator force `force` held; `fd` feeds the audit.
    pub fn step(&mut self, force: f64, fd: f64) {
        let force = if force.is_finite() { force } else { 0.0 };
        self.x_last_tick = self.x;
        let h = self.params.dt / self.params.substeps as f64;
        let k = self.params.stiffness;
        for _ in 0..self.params.substeps {
            self.v += h * (force - k * self.x) / self.params.mass;
            let x_next = self.x + h * self.v;
            // Spring force at the midpoint: the spring's work is exact.
            let work = (fd - k * 0.5 * (self.x + x_next)) * (x_next - self.x);
            self.x = x_next;
            self.audit
                .record(work, 0.5 * self.params.mass * self.v * self.v);
        }
        self.tick += 1;
        self.record_sensor_reading();
    }
}
