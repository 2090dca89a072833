//! The simulated plant as robot I/O. The plant advances by the time that
//! passed since the previous read, in whole ticks of its own step, with the
//! last written torque held through every tick (as a drive holds its last
//! setpoint through a servo cycle that never came). Optional fault
//! injection into its sensors and actuators.

use crate::{Actuation, Cycle, IoFault, Readings, RobotIo, Sensors};
use mbfc_sim::{ArmPlant, ChainModel, ChainPlant};
use nalgebra::SVector;

/// What the simulated backend needs of a plant: the paper's arm's
/// `ArmPlant` (its figures as they have always been) or the generic
/// `ChainPlant` of any description.
pub trait SimPlant<const N: usize, const D: usize> {
    /// The plant's step, s.
    fn dt(&self) -> f64;
    /// Ticks stepped so far.
    fn tick(&self) -> u64;
    /// Encoder positions, their backward-difference velocity, the force sensor.
    fn sense(&self) -> (SVector<f64, N>, SVector<f64, N>, SVector<f64, D>);
    /// One tick under `tau`; `fd` feeds the energy audit.
    fn step(&mut self, tau: &SVector<f64, N>, fd: &SVector<f64, D>);
    /// The energy audit D(t), J.
    fn absorbed(&self) -> f64;
    /// Fault injection: the drives saturate here (every joint).
    fn set_torque_limit(&mut self, limit: f64);
    /// Fault injection: the wall's new stiffness.
    fn set_wall_stiffness(&mut self, stiffness: f64);
    /// Engage or release holding brakes (a plant without them ignores it).
    fn set_brakes(&mut self, _on: bool) {}
}

impl SimPlant<2, 2> for ArmPlant {
    fn dt(&self) -> f64 {
        self.params().dt
    }
    fn tick(&self) -> u64 {
        ArmPlant::tick(self)
    }
    fn sense(&self) -> (SVector<f64, 2>, SVector<f64, 2>, SVector<f64, 2>) {
        let s = ArmPlant::sense(self);
        (s.q, s.qd, s.fe)
    }
    fn step(&mut self, tau: &SVector<f64, 2>, fd: &SVector<f64, 2>) {
        ArmPlant::step(self, tau, fd)
    }
    fn absorbed(&self) -> f64 {
        self.audit().absorbed()
    }
    fn set_torque_limit(&mut self, limit: f64) {
        ArmPlant::set_torque_limit(self, limit)
    }
    fn set_wall_stiffness(&mut self, stiffness: f64) {
        ArmPlant::set_wall_stiffness(self, stiffness)
    }
}

impl<A: ChainModel<N, D>, const N: usize, const D: usize> SimPlant<N, D> for ChainPlant<A, N, D> {
    fn dt(&self) -> f64 {
        self.params().dt
    }
    fn tick(&self) -> u64 {
        ChainPlant::tick(self)
    }
    fn sense(&self) -> (SVector<f64, N>, SVector<f64, N>, SVector<f64, D>) {
        let s = ChainPlant::sense(self);
        (s.q, s.qd, s.fe)
    }
    fn step(&mut self, tau: &SVector<f64, N>, fd: &SVector<f64, D>) {
        ChainPlant::step(self, tau, fd)
    }
    fn absorbed(&self) -> f64 {
        self.audit().absorbed()
    }
    fn set_torque_limit(&mut self, limit: f64) {
        ChainPlant::set_torque_limit(self, limit)
    }
    fn set_wall_stiffness(&mut self, stiffness: f64) {
        ChainPlant::set_wall_stiffness(self, stiffness)
    }
    fn set_brakes(&mut self, on: bool) {
        ChainPlant::set_brakes(self, on)
    }
}

/// Faults to inject, by plant tick. A fault of one sample fires at the
/// first read at or after its tick (a late servo can skip the tick itself).
/// All `None`: nothing is checked per cycle beyond one flag.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimFaults {
    /// (tick, N): one force reading pushed by N along −x.
    pub force_spike: Option<(u64, f64)>,
    /// One NaN force reading.
    pub force_nan: Option<u64>,
    /// [from, until): the sensor repeats its last reading.
    pub force_dropout: Option<(u64, u64)>,
    /// From this tick the sensor is frozen.
    pub force_stuck: Option<u64>,
    /// (tick, rad): one encoder reading of joint 1 off by rad.
    pub encoder_glitch: Option<(u64, f64)>,
    /// (tick, N m): the drives saturate from then on.
    pub torque_saturation: Option<(u64, f64)>,
    /// (tick, N/m): the wall's new stiffness.
    pub wall_stiffness: Option<(u64, f64)>,
}

impl SimFaults {
    fn any(&self) -> bool {
        *self != SimFaults::default()
    }
}

/// The simulated plant `P` of an arm of N joints in a task of D.
pub struct SimRobotIo<P, const N: usize, const D: usize> {
    plant: P,
    /// Faults still to fire (one-shot ones are taken when they fire).
    faults: SimFaults,
    active: bool,
    last_fe: SVector<f64, D>,
    /// The glitch of the previous reading, undone in the velocity of this one.
    glitch_undo: Option<f64>,
    /// The plant's step, ns.
    tick_ns: u64,
    /// CLOCK_MONOTONIC of plant tick 0: the first read.
    start_ns: Option<u64>,
    /// Time passed that is not yet a whole plant tick, ns.
    pending_ns: u64,
    /// The last command, held until the next write.
    held: Actuation<N, D>,
    /// The servo's mode is Enabled: the drives stay on whatever they are told.
    enabled: bool,
}

impl<P: SimPlant<N, D>, const N: usize, const D: usize> SimRobotIo<P, N, D> {
    /// The plant, without injected faults.
    pub fn new(plant: P) -> Self {
        Self::with_faults(plant, SimFaults::default())
    }

    /// The plant with the faults of `faults` injected at their times.
    pub fn with_faults(plant: P, faults: SimFaults) -> Self {
        let tick_ns = ((plant.dt() * 1e9).round() as u64).max(1);
        SimRobotIo {
            plant,
            active: faults.any(),
            faults,
            last_fe: SVector::zeros(),
            glitch_undo: None,
            tick_ns,
            start_ns: None,
            pending_ns: 0,
            held: Actuation::zero(),
            enabled: false,
        }
    }

    /// The simulated plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// One plant tick under the held command.
    fn tick(&mut self) {
        if self.active {
            let k = self.plant.tick();
            if let Some((t, nm)) = self.faults.torque_saturation
                && k >= t
            {
                self.plant.set_torque_limit(nm);
                self.faults.torque_saturation = None;
            }
            if let Some((t, stiffness)) = self.faults.wall_stiffness
                && k >= t
            {
                self.plant.set_wall_stiffness(stiffness);
                self.faults.wall_stiffness = None;
            }
        }
        self.plant.step(&self.held.tau, &self.held.fd);
    }

    fn inject(&mut self, s: &mut Sensors<N, D>) {
        let k = self.plant.tick();
        let dt = self.plant.dt();
        let f = &mut self.faults;
        let frozen = f.force_stuck.is_some_and(|t| k >= t)
            || f.force_dropout.is_some_and(|(a, b)| k >= a && k < b);
        if frozen {
            s.fe = self.last_fe;
        }
        if let Some((t, n)) = f.force_spike
            && k >= t
        {
            s.fe[0] -= n;
            f.force_spike = None;
        }
        if let Some(t) = f.force_nan
            && k >= t
        {
            s.fe[0] = f64::NAN;
            f.force_nan = None;
        }
        // A glitched encoder count also shows in the velocity the servo is
        // given (a backward difference): out by rad/dt, then back.
        if let Some(rad) = self.glitch_undo.take() {
            s.qd[0] -= rad / dt;
        }
        if let Some((t, rad)) = f.encoder_glitch
            && k >= t
        {
            s.q[0] += rad;
            s.qd[0] += rad / dt;
            self.glitch_undo = Some(rad);
            f.encoder_glitch = None;
        }
        if !frozen {
            self.last_fe = s.fe;
        }
    }
}

impl<P: SimPlant<N, D>, const N: usize, const D: usize> RobotIo<N, D> for SimRobotIo<P, N, D> {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn simulated(&self) -> bool {
        true
    }

    fn read(&mut self, cycle: &Cycle) -> Result<Readings<N, D>, IoFault> {
        let start_ns = match self.start_ns {
            // Tick 0 is the first read.
            None => *self.start_ns.insert(cycle.now_ns),
            Some(start) => {
                self.pending_ns += cycle.period_ns;
                let ticks = self.pending_ns / self.tick_ns;
                self.pending_ns %= self.tick_ns;
                for _ in 0..ticks {
                    self.tick();
                }
                start
            }
        };
        let (q, qd, fe) = self.plant.sense();
        let mut s = Sensors {
            sampled_ns: start_ns + self.plant.tick() * self.tick_ns,
            q,
            qd,
            fe,
            energy_j: self.plant.absorbed(),
        };
        if self.active {
            self.inject(&mut s);
        }
        Ok(s.round_to_readings())
    }

    fn write(&mut self, _cycle: &Cycle, cmd: &Actuation<N, D>) -> Result<(), IoFault> {
        self.held = *cmd;
        // Out of Enabled, zero torque is a drive switched off: its brakes
        // hold the arm (the safe stop's damping phase still commands torque).
        self.plant
            .set_brakes(!self.enabled && cmd.tau.iter().all(|t| *t == 0.0));
        Ok(())
    }

    fn torque_off(&mut self) {
        self.held = Actuation::zero();
        self.plant.set_brakes(true);
    }

    fn set_mode(&mut self, mode: mbfc_protocol::ServoMode) {
        self.enabled = mode == mbfc_protocol::ServoMode::Enabled;
        if self.enabled {
            self.plant.set_brakes(false);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_control::{PlanarArm2, Vector2};
    use mbfc_sim::{
        ChainPlantParams, FrictionParams, Integrator, JointParams, SensorParams, StopParams,
    };

    fn plant() -> ChainPlant<PlanarArm2, 2, 2> {
        let arm = mbfc_config::Config::default().arm.arm();
        let q0 = arm
            .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
            .unwrap();
        let joint = JointParams {
            friction: FrictionParams {
                viscous: 0.5,
                coulomb: 0.3,
                load_coefficient: 0.25,
            },
            torque_limit: 30.0,
            ..JointParams::default()
        };
        ChainPlant::new(
            ChainPlantParams {
                arm,
                joints: [joint; 2],
                stops: StopParams::DEFAULT,
                wall: None,
                sensor: SensorParams {
                    noise_std: 0.05,
                    latency_ticks: 2,
                    seed: 1,
                },
                dt: 1e-3,
                substeps: 10,
                integrator: Integrator::SemiImplicitEuler,
            },
            q0,
        )
        .unwrap()
    }

    const MS: u64 = 1_000_000;

    /// Cycle `k` of a servo on time: one plant tick each.
    fn on_time(k: u64) -> Cycle {
        Cycle {
            now_ns: 5_000 * MS + k * MS,
            period_ns: MS,
        }
    }

    fn readings(faults: SimFaults, n: usize) -> Vec<Sensors<2, 2>> {
        let mut io = SimRobotIo::with_faults(plant(), faults);
        (0..n as u64)
            .map(|k| {
                let s = io.read(&on_time(k)).unwrap();
                io.write(&on_time(k), &Actuation::zero()).unwrap();
                s.widen()
            })
            .collect()
    }

    #[test]
    fn each_sensor_fault_shows_exactly_where_scheduled() {
        let clean = readings(SimFaults::default(), 40);
        let spike = readings(
            SimFaults {
                force_spike: Some((10, 500.0)),
                ..SimFaults::default()
            },
            40,
        );
        // Within f32's rounding at 500 N (3e-5 N).
        assert!((spike[10].fe[0] - (clean[10].fe[0] - 500.0)).abs() < 1e-4);
        assert_eq!(spike[11].fe, clean[11].fe);
        let nan = readings(
            SimFaults {
                force_nan: Some(12),
                ..SimFaults::default()
            },
            40,
        );
        assert!(nan[12].fe[0].is_nan() && nan[13].fe[0].is_finite());
        let dropout = readings(
            SimFaults {
                force_dropout: Some((20, 25)),
                ..SimFaults::default()
            },
            40,
        );
        assert!(
            (20..25).all(|k| dropout[k].fe == clean[19].fe),
            "the last good reading repeats"
        );
        assert_eq!(dropout[25].fe, clean[25].fe, "and then the sensor is back");
        let stuck = readings(
            SimFaults {
                force_stuck: Some(30),
                ..SimFaults::default()
            },
            40,
        );
        assert!((30..40).all(|k| stuck[k].fe == clean[29].fe));
        let glitch = readings(
            SimFaults {
                encoder_glitch: Some((5, 0.2)),
                ..SimFaults::default()
            },
            40,
        );
        assert!((glitch[5].q[0] - clean[5].q[0] - 0.2).abs() < 1e-6);
        assert!(
            (glitch[5].qd[0] - clean[5].qd[0] - 200.0).abs() < 1e-4,
            "the velocity jumps too"
        );
        assert_eq!(glitch[6].q, clean[6].q);
        assert!(
            (glitch[6].qd[0] - clean[6].qd[0] + 200.0).abs() < 1e-4,
            "and back"
        );
    }

    #[test]
    fn torque_saturation_limits_what_the_plant_applies() {
        let mut io = SimRobotIo::with_faults(
            plant(),
            SimFaults {
                torque_saturation: Some((3, 2.0)),
                ..SimFaults::default()
            },
        );
        let big = Actuation {
            tau: Vector2::new(10.0, -10.0),
            fd: Vector2::zeros(),
        };
        // Ticks 0, 1, 2 run at full torque…
        for k in 0..4 {
            io.read(&on_time(k)).unwrap();
            io.write(&on_time(k), &big).unwrap();
        }
        assert_eq!(io.plant().truth().tau_applied, Vector2::new(10.0, -10.0));
        // …tick 3 saturated.
        io.read(&on_time(4)).unwrap();
        assert_eq!(io.plant().truth().tau_applied, Vector2::new(2.0, -2.0));
    }

    #[test]
    fn a_late_cycle_advances_the_plant_by_the_periods_that_passed_holding_the_torque() {
        let push = Actuation {
            tau: Vector2::new(0.8, -0.4),
            fd: Vector2::zeros(),
        };
        // Reference: a servo on time, the same torque every cycle.
        let mut on_time_io = SimRobotIo::new(plant());
        for k in 0..=10 {
            on_time_io.read(&on_time(k)).unwrap();
            on_time_io.write(&on_time(k), &push).unwrap();
        }
        let reference = on_time_io.read(&on_time(11)).unwrap();

        // The same 11 ms with cycles 3, 4 and 7..=9 never run: the plant
        // steps through them under the torque last written.
        let mut late = SimRobotIo::new(plant());
        let mut last = 0;
        let mut s = late.read(&on_time(0)).unwrap();
        for k in [1, 2, 5, 6, 10, 11] {
            let cycle = Cycle {
                now_ns: on_time(k).now_ns,
                period_ns: (k - last) * MS,
            };
            late.write(&on_time(last), &push).unwrap();
            s = late.read(&cycle).unwrap();
            assert_eq!(
                late.plant().tick(),
                k,
                "plant tick after the cycle of {k} ms"
            );
            assert_eq!(s.sampled_ns, cycle.now_ns, "the sensors describe {k} ms");
            last = k;
        }
        assert_eq!(s.q, reference.q, "same motion as on time");
        assert_eq!(s.qd, reference.qd);
        assert_eq!(s.fe, reference.fe);
    }

    #[test]
    fn plant_time_follows_wall_time_within_a_period_through_late_wake_ups() {
        let mut io = SimRobotIo::new(plant());
        // Deadlines every 1 ms from 5 s; wake-ups late by up to 3.7 ms,
        // each skipping the periods that passed, as the servo's timer does.
        let period = MS;
        let mut deadline = 5_000 * MS;
        let first = deadline;
        let mut worst = 0i64;
        let lateness = |k: u64| match k % 97 {
            13 => 3_700_000,
            40 => 1_200_000,
            71 => 999_000,
            _ => (k * 7919 % 300) * 1000,
        };
        for k in 0..5_000u64 {
            let late = lateness(k);
            let skipped = late / period;
            let now = deadline + late;
            let cycle = Cycle {
                now_ns: now,
                period_ns: if k == 0 {
                    period
                } else {
                    (1 + skipped) * period
                },
            };
            let s = io.read(&cycle).unwrap();
            io.write(&cycle, &Actuation::zero()).unwrap();
            let lag = now as i64 - s.sampled_ns as i64 - (lateness(0) as i64);
            worst = worst.max(lag.abs());
            deadline += (skipped + 1) * period;
        }
        assert!(
            worst < period as i64,
            "plant time off wall time by {worst} ns"
        );
        let wall = deadline - first;
        let plant_ns = io.plant().tick() * MS;
        assert!(
            wall.abs_diff(plant_ns) <= 4 * period,
            "{wall} vs {plant_ns}"
        );
    }
}
