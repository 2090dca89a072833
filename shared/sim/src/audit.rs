//! The energy audit: `D(t) = ∫ (Fd − Fe)·ẋ dt − kinetic energy`, the energy
//! absorbed by friction and control since rest. D ≥ 0 at all times for a
//! passive closed loop.

#[derive(Debug, Clone, Copy, PartialEq, Default)]
/// The energy audit D(t) of one robot since rest, J.
pub struct EnergyAudit {
    /// Net work done on the robot through its two ports, ∫ (Fd − Fe)·ẋ dt.
    pub port_work: f64,
    /// Current kinetic energy.
    pub kinetic: f64,
    /// The most negative D seen (0 when D never went below zero).
    pub min_absorbed: f64,
}

impl EnergyAudit {
    /// D(t) now.
    pub fn absorbed(&self) -> f64 {
        self.port_work - self.kinetic
    }

    pub(crate) fn record(&mut self, work: f64, kinetic: f64) {
        self.port_work += work;
        self.kinetic = kinetic;
        self.min_absorbed = self.min_absorbed.min(self.absorbed());
    }
}
