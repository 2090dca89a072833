//! The simulated slave an offline experiment drives, for any arm: the
//! planar closed form on [`ArmPlant`] (the paper's figures, exactly as they
//! were), or the configuration's arm on [`ChainPlant`] through
//! [`crate::robot::dispatch`], with the unmodelled payload of
//! `sim.payload_kg` in the plant only ([`Payload`]).
//!
//! An experiment is a [`Body`]: a loop written once for a [`Slave`] of N
//! joints in a task of D coordinates and a controller for it;
//! [`with_slave`] builds both for the configuration and runs the loop,
//! monomorphized for the arm's N and D.

use crate::controllers::ArmController;
use crate::plant::plant_at;
use crate::robot::{WithArm, chain_plant, dispatch, min_cartesian_mass, start_q_at};
use mbfc_config::{Config, ControllerKind, SimIntegrator};
use mbfc_control::{ArmDynamics, ForceController, SMatrix, SVector};
use mbfc_sim::chain::ChainTerms;
use mbfc_sim::{ArmPlant, ChainModel, ChainPlant, EnergyAudit};

/// Why an experiment did not run: the configuration was changed in code
/// past what the loader checks (a loaded configuration always runs).
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentError(pub String);

impl std::fmt::Display for ExperimentError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ExperimentError {}

/// What a servo reads at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensed<const N: usize, const D: usize> {
    /// Encoder positions.
    pub q: SVector<f64, N>,
    /// Backward difference of the encoder positions over the tick.
    pub qd: SVector<f64, N>,
    /// The force sensor (late and noisy).
    pub fe: SVector<f64, D>,
}

/// A simulated slave: the plant and the kinematics a servo computes from
/// its encoders.
pub trait Slave<const N: usize, const D: usize> {
    /// Time since the start, s.
    fn time(&self) -> f64;
    /// The measurements of this tick.
    fn sense(&self) -> Sensed<N, D>;
    /// The tool's position and Jacobian at `q`, as the servo computes them.
    fn tool(&mut self, q: &SVector<f64, N>) -> (SVector<f64, D>, SMatrix<f64, D, N>);
    /// One control tick with `tau` held; `fd` feeds the energy audit.
    fn step(&mut self, tau: &SVector<f64, N>, fd: &SVector<f64, D>);
    /// The energy audit.
    fn audit(&self) -> &EnergyAudit;
}

impl Slave<2, 2> for ArmPlant {
    fn time(&self) -> f64 {
        ArmPlant::time(self)
    }

    fn sense(&self) -> Sensed<2, 2> {
        let s = ArmPlant::sense(self);
        Sensed {
            q: s.q,
            qd: s.qd,
            fe: s.fe,
        }
    }

    fn tool(&mut self, q: &SVector<f64, 2>) -> (SVector<f64, 2>, SMatrix<f64, 2, 2>) {
        let t = self.params().arm.terms(q);
        (t.x, t.jacobian)
    }

    fn step(&mut self, tau: &SVector<f64, 2>, fd: &SVector<f64, 2>) {
        ArmPlant::step(self, tau, fd)
    }

    fn audit(&self) -> &EnergyAudit {
        ArmPlant::audit(self)
    }
}

/// The configuration's arm on the generic plant, with the payload.
#[derive(Debug, Clone)]
pub struct ChainSlave<A: ChainModel<N, D>, const N: usize, const D: usize> {
    /// The plant (its arm carries the payload).
    pub plant: ChainPlant<Payload<A>, N, D>,
    /// The arm as the servo knows it, for the kinematics.
    arm: A,
    buffers: A::Buffers,
    terms: ChainTerms<N, D>,
}

impl<A: ChainModel<N, D> + Copy, const N: usize, const D: usize> ChainSlave<A, N, D> {
    /// `arm` at rest at `q0` with `payload` at its tool.
    pub fn new(
        c: &Config,
        arm: A,
        payload: Payload<A>,
        q0: SVector<f64, N>,
    ) -> Result<Self, ExperimentError> {
        let plant = chain_plant(c, payload, q0)
            .map_err(|e| ExperimentError(format!("the simulated plant: {e}")))?;
        Ok(ChainSlave {
            plant,
            arm,
            buffers: arm.buffers(),
            terms: ChainTerms::default(),
        })
    }
}

impl<A: ChainModel<N, D>, const N: usize, const D: usize> Slave<N, D> for ChainSlave<A, N, D> {
    fn time(&self) -> f64 {
        self.plant.time()
    }

    fn sense(&self) -> Sensed<N, D> {
        let s = self.plant.sense();
        Sensed {
            q: s.q,
            qd: s.qd,
            fe: s.fe,
        }
    }

    fn tool(&mut self, q: &SVector<f64, N>) -> (SVector<f64, D>, SMatrix<f64, D, N>) {
        // One pass of the model for both (the trait's methods would make two).
        self.arm
            .evaluate(&mut self.buffers, q, &SVector::zeros(), &mut self.terms);
        (self.terms.x, self.terms.jacobian)
    }

    fn step(&mut self, tau: &SVector<f64, N>, fd: &SVector<f64, D>) {
        self.plant.step(tau, fd)
    }

    fn audit(&self) -> &EnergyAudit {
        self.plant.audit()
    }
}

/// An arm with an unmodelled point mass at its tool point: what the plant
/// simulates when `sim.payload_kg` > 0, while the controllers keep the arm
/// without it. The mass adds its inertia `m JᵀJ` to M, its Coriolis
/// `m Jᵀ J̇` to C (the pair keeps Ṁ − 2C skew), its weight `−m Jᵀ g` to the
/// gravity torque and `−m g·x` to the potential energy, with J the tool
/// point's Jacobian in the task space (exact when the tool moves only in
/// the task's coordinates, as it does for both shipped tasks). It sits
/// between the flange and the force sensor, so the sensor measures the
/// contact alone and the weight is a disturbance the controllers must
/// reject. With no mass it changes nothing, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Payload<A> {
    /// The arm without the payload.
    pub arm: A,
    /// The payload, kg.
    pub mass: f64,
    /// Gravity in the base frame, m/s².
    pub gravity: [f64; 3],
}

impl<A> Payload<A> {
    /// The configuration's payload (`sim.payload_kg`, `robot.gravity`) on `arm`.
    pub fn from_config(c: &Config, arm: A) -> Self {
        Payload {
            arm,
            mass: c.sim.payload_kg,
            gravity: c.robot.gravity,
        }
    }

    fn weight<const D: usize>(&self) -> SVector<f64, D> {
        SVector::from_fn(|i, _| self.mass * self.gravity.get(i).copied().unwrap_or(0.0))
    }
}

impl<A: ArmDynamics<N, D>, const N: usize, const D: usize> ArmDynamics<N, D> for Payload<A> {
    fn mass(&self, q: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        let j = self.arm.jacobian(q);
        self.arm.mass(q) + j.transpose() * j * self.mass
    }
    fn coriolis(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        let j = self.arm.jacobian(q);
        self.arm.coriolis(q, qd) + j.transpose() * self.arm.jacobian_dot(q, qd) * self.mass
    }
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        self.arm.jacobian(q)
    }
    fn jacobian_dot(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        self.arm.jacobian_dot(q, qd)
    }
    fn forward_kinematics(&self, q: &SVector<f64, N>) -> SVector<f64, D> {
        self.arm.forward_kinematics(q)
    }
    fn gravity(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        self.arm.gravity(q) - self.arm.jacobian(q).transpose() * self.weight::<D>()
    }
}

impl<A: ChainModel<N, D>, const N: usize, const D: usize> ChainModel<N, D> for Payload<A> {
    type Buffers = A::Buffers;

    fn buffers(&self) -> A::Buffers {
        self.arm.buffers()
    }

    fn evaluate(
        &self,
        buffers: &mut A::Buffers,
        q: &SVector<f64, N>,
        v: &SVector<f64, N>,
        out: &mut ChainTerms<N, D>,
    ) {
        self.arm.evaluate(buffers, q, v, out);
        if self.mass == 0.0 {
            return;
        }
        let jt = out.jacobian.transpose();
        let m = self.mass;
        out.mass += jt * out.jacobian * m;
        // J̇ costs the model another kinematic pass; only a payload pays it.
        out.coriolis += jt * self.arm.jacobian_dot(q, v) * m;
        let w = self.weight::<D>();
        out.gravity -= jt * w;
        out.potential = out.potential.map(|p| p - w.dot(&out.x));
    }
}

/// The setup an experiment's loop gets.
pub struct Setup<S, C, const D: usize> {
    /// The plant at rest at the start pose.
    pub slave: S,
    /// The controller of the experiment's kind, for the arm as modelled.
    pub controller: C,
    /// The tool's start position.
    pub start_x: SVector<f64, D>,
    /// The smallest Cartesian mass of the arm at the start (kg): what a
    /// damper on the slave's desired force acts on.
    pub min_mass: f64,
}

/// An experiment's loop, for any slave.
pub trait Body {
    /// What it gives.
    type Output;
    /// Run on `setup`.
    fn run<S, C, const N: usize, const D: usize>(
        self,
        c: &Config,
        setup: Setup<S, C, D>,
    ) -> Self::Output
    where
        S: Slave<N, D>,
        C: ForceController<N, D>;
}

/// Whether the planar closed form's own plant ([`ArmPlant`]) simulates the
/// configuration: the paper's arm, its integrator, one friction and torque
/// limit for both joints as `[friction]` and `[actuator]` give them, no
/// joint limits, no payload. It gives the paper's figures as they always
/// were, and faster than the generic plant; anything else takes
/// [`ChainPlant`].
pub fn closed_form_plant(c: &Config) -> bool {
    c.arm.is_present()
        && c.sim.payload_kg == 0.0
        && c.sim.integrator == SimIntegrator::SemiImplicitEuler
        && c.drives().iter().all(|d| {
            d.viscous == c.friction.viscous
                && d.coulomb == c.friction.coulomb
                && d.load_coefficient == c.friction.load_coefficient
                && d.torque_limit == c.actuator.torque_limit
                && d.position_min == f64::NEG_INFINITY
                && d.position_max == f64::INFINITY
        })
}

/// Run `body` on the configuration's slave under controller `kind`, the
/// tool starting at `start` for the planar arm (solved on the configured
/// branch) or at `robot.start_q`.
pub fn with_slave<B: Body>(
    c: &Config,
    kind: ControllerKind,
    start: [f64; 2],
    body: B,
) -> Result<B::Output, ExperimentError> {
    if closed_form_plant(c) {
        let slave = plant_at(c, start);
        let arm = slave.params().arm;
        let q0 = ArmPlant::sense(&slave).q;
        let setup = Setup {
            controller: ArmController::from_config(c, kind),
            start_x: SVector::<f64, 2>::from(start),
            min_mass: min_cartesian_mass(&arm, &q0),
            slave,
        };
        return Ok(body.run::<_, _, 2, 2>(c, setup));
    }
    dispatch(c, OnArm { kind, start, body })
        .ok_or_else(|| ExperimentError("the configuration has no robot".to_string()))?
}

struct OnArm<B> {
    kind: ControllerKind,
    start: [f64; 2],
    body: B,
}

impl<B: Body> WithArm for OnArm<B> {
    type Output = Result<B::Output, ExperimentError>;

    fn run<A, const N: usize, const D: usize>(self, c: &Config, arm: A) -> Self::Output
    where
        A: ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static,
    {
        let q0 = start_q_at::<N>(c, self.start);
        let mut slave = ChainSlave::new(c, arm, Payload::from_config(c, arm), q0)?;
        // The start the arm was solved for, exactly; else where start_q puts the tool.
        let start_x = if c.robot.start_q.is_empty() {
            SVector::from_fn(|i, _| self.start.get(i).copied().unwrap_or(0.0))
        } else {
            slave.tool(&q0).0
        };
        let setup = Setup {
            controller: ArmController::new(c, self.kind, arm),
            start_x,
            min_mass: min_cartesian_mass(&arm, &q0),
            slave,
        };
        Ok(self.body.run::<_, _, N, D>(c, setup))
    }
}

/// The part of `qd` the tool does not see, ‖q̇ − J⁺ J q̇‖ (J⁺ = Jᵀ (J Jᵀ)⁻¹,
/// the minimum-norm inverse), rad/s; `None` for an arm without redundancy
/// (N ≤ D) or at a singular pose.
pub fn null_space_speed<const N: usize, const D: usize>(
    j: &SMatrix<f64, D, N>,
    qd: &SVector<f64, N>,
) -> Option<f64> {
    if N <= D {
        return None;
    }
    let jjt = j * j.transpose();
    let seen = j.transpose() * jjt.cholesky()?.solve(&(j * qd));
    Some((qd - seen).norm())
}

/// A task-space vector as the traces keep it: x, y, z (0 beyond D).
pub fn to_xyz<const D: usize>(v: &SVector<f64, D>) -> [f64; 3] {
    std::array::from_fn(|i| if i < D { v[i] } else { 0.0 })
}

/// The first D of x, y, z.
pub fn from_xyz<const D: usize>(v: &[f64; 3]) -> SVector<f64, D> {
    SVector::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0))
}
