//! The 1-DOF model-based force controller (eq. 1–2): a frictionless mass Mr
//! driven by Fd − Fe, and a velocity loop `Fc = Kv (ẋm − ẋ)`.

/// One tick's measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneDofInput {
    /// The period this step covers, s.
    pub dt: f64,
    /// Measured velocity ẋ, m/s.
    pub xd: f64,
    /// Desired force Fd, N.
    pub fd: f64,
    /// Measured contact force Fe, N.
    pub fe: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
/// What the 1-DOF controller commands.
pub struct OneDofOutput {
    /// Actuator force Fd + Fc.
    pub force: f64,
    /// The reference model's velocity ẋm, m/s.
    pub xm_dot: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
/// The 1-DOF model-based force controller: `Mr ẍm = Fd − Fe`, `F = Fd + Kv (ẋm − ẋ)`.
pub struct ModelBased1Dof {
    /// The reference model's mass Mr, kg.
    pub mr: f64,
    /// Velocity gain Kv, N s/m.
    pub kv: f64,
    xm_dot: f64,
}

impl ModelBased1Dof {
    /// A controller whose model starts at rest.
    pub fn new(mr: f64, kv: f64) -> Self {
        ModelBased1Dof {
            mr,
            kv,
            xm_dot: 0.0,
        }
    }

    /// One tick: integrate the model over `dt`, return the actuator force.
    pub fn step(&mut self, input: &OneDofInput) -> OneDofOutput {
        self.xm_dot += input.dt * (input.fd - input.fe) / self.mr;
        let fc = self.kv * (self.xm_dot - input.xd);
        OneDofOutput {
            force: input.fd + fc,
            xm_dot: self.xm_dot,
        }
    }

    /// Put the model back at rest.
    pub fn reset(&mut self) {
        self.xm_dot = 0.0;
    }
}
