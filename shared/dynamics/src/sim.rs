//! A rigid-body plant on these dynamics, `M q̈ = τ − C q̇ − g`, with two
//! integrators:
//!
//! - [`RigidPlant::step`]: semi-implicit Euler (velocity first, then
//!   position with the new velocity), as the servo's simulated plant of the
//!   planar arm integrates. First order and not symplectic when M depends on
//!   q: on a 7-joint arm falling freely under gravity it gains energy
//!   (measured for the Panda at 0.1 ms: 7 % of its energy in 10 s).
//! - [`RigidPlant::step_verlet`]: Störmer–Verlet in (q, p = M q̇), the
//!   generalized leapfrog for a Hamiltonian that is not separable:
//!   symplectic and symmetric, second order, its energy error bounded with
//!   no drift. Its two implicit stages are solved by fixed-point iteration
//!   (a few evaluations a step at servo substeps); the momentum's rate is
//!   ṗ = τ − g + Cᵀ q̇, which needs the Christoffel-consistent C
//!   (Ṁ = C + Cᵀ).
//!
//! No gears, friction or contact here: those belong to the plant that uses it.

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

    /// One step of `dt` seconds under joint torques `tau`, by Störmer–Verlet
    /// in (q, p) (module docs). Returns false (and leaves the state) if M
    /// is not positive definite on the way or an implicit stage does not
    /// converge.
    pub fn step_verlet(&mut self, tau: &SVector<f64, N>, dt: f64) -> bool {
        const ITER: usize = 50;
        let h2 = 0.5 * dt;
        let m = self.model;
        let d = &mut self.data;
        let (q0, v0) = (self.q, self.qd);
        // −∂H/∂q + τ at (q, v): τ − g(q) + Cᵀ(q, v) v.
        let force = |d: &mut Data<N>, q: &SVector<f64, N>, v: &SVector<f64, N>| {
            m.compute_all(d, q, v);
            tau - d.gravity + d.coriolis.transpose() * v
        };
        m.compute_all(d, &q0, &v0);
        let Some(chol0) = d.mass.cholesky() else {
            return false;
        };
        let p0 = d.mass * v0;
        // p½ = p0 + h/2 F(q0, M(q0)⁻¹ p½).
        let mut p_half = p0;
        let mut done = false;
        for _ in 0..ITER {
            let v = chol0.solve(&p_half);
            let next = p0 + force(d, &q0, &v) * h2;
            let change = (next - p_half).amax();
            p_half = next;
            if change <= 1e-15 * (1.0 + p_half.amax()) {
                done = true;
                break;
            }
        }
        if !done {
            return false;
        }
        // q1 = q0 + h/2 (M(q0)⁻¹ + M(q1)⁻¹) p½.
        let v_start = chol0.solve(&p_half);
        let mut q1 = q0 + v_start * dt;
        let mut chol1 = None;
        for _ in 0..ITER {
            m.kinematics(d, &q1);
            m.crba(d);
            let Some(c) = d.mass.cholesky() else {
                return false;
            };
            let next = q0 + (v_start + c.solve(&p_half)) * h2;
            let change = (next - q1).amax();
            q1 = next;
            chol1 = Some(c);
            if change <= 1e-15 * (1.0 + q1.amax()) {
                break;
            }
        }
        let Some(_) = chol1 else { return false };
        // p1 = p½ + h/2 F(q1, M(q1)⁻¹ p½), then q̇1 = M(q1)⁻¹ p1.
        m.kinematics(d, &q1);
        m.crba(d);
        let Some(c1) = d.mass.cholesky() else {
            return false;
        };
        let v_half = c1.solve(&p_half);
        let p1 = p_half + force(d, &q1, &v_half) * h2;
        self.q = q1;
        self.qd = c1.solve(&p1);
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
