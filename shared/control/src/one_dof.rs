//! The 1-DOF model-based force controller (eq. 1–2): a frictionless mass Mr
//! driven by Fd − Fe, and a velocity loop `Fc = Kv (ẋm − ẋ)`.

/// One tick's measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneDofInput {
    /// The period this step covers, s.
    pub dt: f64,
    pub xd: f64,
    pub fd: f64,
    pub fe: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneDofOutput {
    /// Actuator force Fd + Fc.
    pub force: f64,
    pub xm_dot: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelBased1Dof {
    pub mr: f64,
    pub kv: f64,
    xm_dot: f64,
}

impl ModelBased1Dof {
    pub fn new(mr: f64, kv: f64) -> Self {
        ModelBased1Dof {
            mr,
            kv,
            xm_dot: 0.0,
        }
    }

    pub fn step(&mut self, input: &OneDofInput) -> OneDofOutput {
        self.xm_dot += input.dt * (input.fd - input.fe) / self.mr;
        let fc = self.kv * (self.xm_dot - input.xd);
        OneDofOutput {
            force: input.fd + fc,
            xm_dot: self.xm_dot,
        }
    }

    pub fn reset(&mut self) {
        self.xm_dot = 0.0;
    }
}
