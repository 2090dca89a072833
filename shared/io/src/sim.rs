//! The simulated plant as robot I/O: one plant tick per servo cycle, with
//! optional fault injection into its sensors and actuators.

use crate::{Actuation, IoFault, RobotIo, Sensors};
use mbfc_sim::ArmPlant;
use nalgebra::Vector2;

/// Faults to inject, by plant tick. All `None`: nothing is checked per cycle
/// beyond one flag.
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

pub struct SimRobotIo {
    plant: ArmPlant,
    faults: SimFaults,
    active: bool,
    last_fe: Vector2<f64>,
}

impl SimRobotIo {
    pub fn new(plant: ArmPlant) -> Self {
        Self::with_faults(plant, SimFaults::default())
    }

    pub fn with_faults(plant: ArmPlant, faults: SimFaults) -> Self {
        SimRobotIo {
            plant,
            active: faults.any(),
            faults,
            last_fe: Vector2::zeros(),
        }
    }

    pub fn plant(&self) -> &ArmPlant {
        &self.plant
    }

    fn inject(&mut self, s: &mut mbfc_sim::ArmSensors) {
        let k = self.plant.tick();
        let f = &self.faults;
        let frozen = f.force_stuck.is_some_and(|t| k >= t)
            || f.force_dropout.is_some_and(|(a, b)| k >= a && k < b);
        if frozen {
            s.fe = self.last_fe;
        }
        if let Some((t, n)) = f.force_spike
            && k == t
        {
            s.fe.x -= n;
        }
        if f.force_nan == Some(k) {
            s.fe.x = f64::NAN;
        }
        // A glitched encoder count also shows in the velocity the servo is
        // given (a backward difference): out by rad/dt, then back.
        if let Some((t, rad)) = f.encoder_glitch {
            let dt = self.plant.params().dt;
            if k == t {
                s.q[0] += rad;
                s.qd[0] += rad / dt;
            } else if k == t + 1 {
                s.qd[0] -= rad / dt;
            }
        }
        if !frozen {
            self.last_fe = s.fe;
        }
    }
}

impl RobotIo<2, 2> for SimRobotIo {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn simulated(&self) -> bool {
        true
    }

    fn read(&mut self) -> Result<Sensors<2, 2>, IoFault> {
        let mut s = self.plant.sense();
        if self.active {
            self.inject(&mut s);
        }
        Ok(Sensors {
            q: s.q,
            qd: s.qd,
            fe: s.fe,
            energy_j: self.plant.audit().absorbed(),
        })
    }

    fn write(&mut self, cmd: &Actuation<2, 2>) -> Result<(), IoFault> {
        if self.active {
            let k = self.plant.tick();
            if let Some((t, nm)) = self.faults.torque_saturation
                && k == t
            {
                self.plant.set_torque_limit(nm);
            }
            if let Some((t, stiffness)) = self.faults.wall_stiffness
                && k == t
            {
                self.plant.set_wall_stiffness(stiffness);
            }
        }
        self.plant.step(&cmd.tau, &cmd.fd);
        Ok(())
    }

    fn torque_off(&mut self) {
        self.plant.step(&Vector2::zeros(), &Vector2::zeros());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_sim::{ArmPlantParams, FrictionParams, SensorParams};

    fn plant() -> ArmPlant {
        let arm = mbfc_config::Config::default().arm.arm();
        let q0 = arm
            .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
            .unwrap();
        ArmPlant::new(
            ArmPlantParams {
                arm,
                friction: FrictionParams {
                    viscous: 0.5,
                    coulomb: 0.3,
                    load_coefficient: 0.25,
                },
                torque_limit: 30.0,
                wall: None,
                sensor: SensorParams {
                    noise_std: 0.05,
                    latency_ticks: 2,
                    seed: 1,
                },
                dt: 1e-3,
                substeps: 10,
            },
            q0,
        )
    }

    fn readings(faults: SimFaults, n: usize) -> Vec<Sensors<2, 2>> {
        let mut io = SimRobotIo::with_faults(plant(), faults);
        (0..n)
            .map(|_| {
                let s = io.read().unwrap();
                io.write(&Actuation::zero()).unwrap();
                s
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
        assert!((spike[10].fe.x - (clean[10].fe.x - 500.0)).abs() < 1e-12);
        assert_eq!(spike[11].fe, clean[11].fe);
        let nan = readings(
            SimFaults {
                force_nan: Some(12),
                ..SimFaults::default()
            },
            40,
        );
        assert!(nan[12].fe.x.is_nan() && nan[13].fe.x.is_finite());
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
        assert!((glitch[5].q[0] - clean[5].q[0] - 0.2).abs() < 1e-12);
        assert!(
            (glitch[5].qd[0] - clean[5].qd[0] - 200.0).abs() < 1e-9,
            "the velocity jumps too"
        );
        assert_eq!(glitch[6].q, clean[6].q);
        assert!(
            (glitch[6].qd[0] - clean[6].qd[0] + 200.0).abs() < 1e-9,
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
        for _ in 0..3 {
            io.write(&big).unwrap();
        }
        assert_eq!(io.plant().truth().tau_applied, Vector2::new(10.0, -10.0));
        io.write(&big).unwrap();
        assert_eq!(io.plant().truth().tau_applied, Vector2::new(2.0, -2.0));
    }
}
