//! The simulated plant as robot I/O: one plant tick per servo cycle.

use crate::{Actuation, IoFault, RobotIo, Sensors};
use mbfc_sim::ArmPlant;
use nalgebra::Vector2;

pub struct SimRobotIo {
    plant: ArmPlant,
}

impl SimRobotIo {
    pub fn new(plant: ArmPlant) -> Self {
        SimRobotIo { plant }
    }

    pub fn plant(&self) -> &ArmPlant {
        &self.plant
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
        let s = self.plant.sense();
        Ok(Sensors {
            q: s.q,
            qd: s.qd,
            fe: s.fe,
            energy_j: self.plant.audit().absorbed(),
        })
    }

    fn write(&mut self, cmd: &Actuation<2, 2>) -> Result<(), IoFault> {
        self.plant.step(&cmd.tau, &cmd.fd);
        Ok(())
    }

    fn torque_off(&mut self) {
        self.plant.step(&Vector2::zeros(), &Vector2::zeros());
    }
}
