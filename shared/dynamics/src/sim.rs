//! A rigid-body plant on these dynamics: `M q̈ = τ − C q̇ − g`, integrated
//! by semi-implicit Euler (velocity first, then position with the new
//! velocity), as the servo's simulated plant integrates. No gears, friction
//! or contact here: those belong to the plant that uses it.

use crate::fixed::{Data, FixedModel};
use nalgebra::SVector;

/// The state of a simulated arm and its buffers.
#[derive(Debug, Clone)]
pub struct RigidPlant<const N: usize> {
    /// The model (its armature and gravity included).
    pub model: FixedModel<N>,
    /// Joint positions.
    pub q: SVector<f64, N>,
    /// Joint velocities.
    pub qd: SVector<f64, N>,
    data: Data<N>,
}

impl<const N: usize> RigidPlant<N> {
    /// At rest or moving, at `q`, `qd`.
    pub fn new(model: FixedModel<N>, q: SVector<f64, N>, qd: SVector<f64, N>) -> Self {
        RigidPlant {
            model,
            q,
            qd,
            data: Data::new(),
        }
    }

    /// One step of `dt` seconds under joint torques `tau`. Returns false
    /// (and leaves the state) if M is not positive definite here.
    pub fn step(&mut self, tau: &SVector<f64, N>, dt: f64) -> bool {
        self.model.compute_all(&mut self.data, &self.q, &self.qd);
        let d = &self.data;
        let rhs = tau - d.coriolis * self.qd - d.gravity;
        let Some(chol) = d.mass.cholesky() else {
            return false;
        };
        self.qd += chol.solve(&rhs) * dt;
        self.q += self.qd * dt;
        true
    }

    /// Kinetic + potential energy at the current state (J; potential zero
    /// with every centre of mass at the base origin).
    pub fn energy(&mut self) -> f64 {
        self.model.compute_all(&mut self.data, &self.q, &self.qd);
        self.model.kinetic_energy(&self.data, &self.qd) + self.model.potential_energy(&self.data)
    }

    /// The buffers of the last evaluation.
    pub fn data(&self) -> &Data<N> {
        &self.data
    }
}
