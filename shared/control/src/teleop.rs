//! Position–position teleoperation coupling (eq. 26).

use nalgebra::SVector;

/// `Fd = kp (x_master − x_slave) + kd (ẋ_master − ẋ_slave)`. Fd is both the
/// slave's desired force and the force the operator feels at the master.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionCoupling {
    pub kp: f64,
    pub kd: f64,
}

impl PositionCoupling {
    pub fn force<const D: usize>(
        &self,
        x_master: &SVector<f64, D>,
        v_master: &SVector<f64, D>,
        x_slave: &SVector<f64, D>,
        v_slave: &SVector<f64, D>,
    ) -> SVector<f64, D> {
        (x_master - x_slave) * self.kp + (v_master - v_slave) * self.kd
    }
}
