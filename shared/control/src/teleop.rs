//! Position–position teleoperation coupling (eq. 26).

use nalgebra::SVector;

/// `Fd = kp (x_master − x_slave) + kd (ẋ_master − ẋ_slave)`. Fd is both the
/// slave's desired force and the force the operator feels at the master.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionCoupling {
    /// Position gain kp, N/m.
    pub kp: f64,
    /// Velocity gain kd, N s/m.
    pub kd: f64,
}

impl PositionCoupling {
    /// The coupling force Fd for the two devices' positions (m) and velocities (m/s).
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
