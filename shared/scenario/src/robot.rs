//! The configuration's robot as the code paths built for it: which
//! dynamics (the planar closed form, or the description's chain for its own
//! N joints and task dimension D), its start pose, and its simulated plant.
//!
//! [`dispatch`] is the one place a runtime joint count becomes a type: a
//! process calls it once at start-up and runs, from there on, code built
//! for that N and D (`WithArm::run`), so a cycle never sees a runtime size.

use mbfc_config::{Config, SimIntegrator, TaskKind};
use mbfc_control::passivity::symmetric_min_eigenvalue;
use mbfc_control::{ArmDynamics, PlanarArm2, SVector, Vector2};
use mbfc_dynamics::{FixedModel, TaskArm, WithJoints};
use mbfc_sim::{
    ChainModel, ChainPlant, ChainPlantParams, FrictionParams, Integrator, JointParams, Plane,
    SensorParams, StopParams,
};
use nalgebra::Vector3;

/// A computation for any of the configuration's arms.
pub trait WithArm {
    /// What it gives.
    type Output;
    /// Run with the arm's dynamics `arm` for N joints and D task coordinates.
    fn run<A, const N: usize, const D: usize>(self, c: &Config, arm: A) -> Self::Output
    where
        A: ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static;
}

/// Run `v` on the configuration's arm: the planar closed form when the
/// description is the paper's kind of arm, else the description's chain
/// (its drives' reflected rotor inertia and the configured gravity), in
/// the configured task space.
pub fn dispatch<V: WithArm>(c: &Config, v: V) -> Option<V::Output> {
    if c.arm.is_present() {
        return Some(v.run::<PlanarArm2, 2, 2>(c, c.arm.arm()));
    }
    let model = c.robot_model()?;
    Some(model.dispatch(Chain { c, v }))
}

struct Chain<'a, V> {
    c: &'a Config,
    v: V,
}

impl<V: WithArm> WithJoints for Chain<'_, V> {
    type Output = V::Output;
    fn run<const N: usize>(self, model: FixedModel<N>) -> V::Output {
        let drives = self.c.drives();
        let armature =
            SVector::<f64, N>::from_fn(|i, _| drives.get(i).map_or(0.0, |d| d.armature()));
        let model = model
            .with_armature(armature)
            .with_gravity(Vector3::from(self.c.robot.gravity));
        match self.c.robot.task {
            TaskKind::Planar => self
                .v
                .run::<TaskArm<N, 2>, N, 2>(self.c, TaskArm::new(model)),
            TaskKind::Translation => self
                .v
                .run::<TaskArm<N, 3>, N, 3>(self.c, TaskArm::new(model)),
        }
    }
}

/// The start pose: `robot.start_q`, or for the planar arm the
/// telerobotic start solved on the configured branch.
pub fn start_q<A: ArmDynamics<N, D>, const N: usize, const D: usize>(
    c: &Config,
) -> SVector<f64, N> {
    start_q_at::<N>(c, c.telerobotic.start)
}

/// The start pose for a planar arm's tool at `start` (the push starts
/// elsewhere than the master's profile), or `robot.start_q`.
pub fn start_q_at<const N: usize>(c: &Config, start: [f64; 2]) -> SVector<f64, N> {
    if !c.robot.start_q.is_empty() {
        return SVector::from_fn(|i, _| c.robot.start_q.get(i).copied().unwrap_or(0.0));
    }
    let q = c
        .arm
        .arm()
        .inverse_kinematics(&Vector2::from(start), c.arm.elbow_up)
        .unwrap_or_else(|_| Vector2::zeros());
    SVector::from_fn(|i, _| q.get(i).copied().unwrap_or(0.0))
}

/// The smallest eigenvalue of the arm's Cartesian mass at `q`, kg (what a
/// damper on the desired force acts on); 1 kg at a singularity.
pub fn min_cartesian_mass<A: ArmDynamics<N, D>, const N: usize, const D: usize>(
    arm: &A,
    q: &SVector<f64, N>,
) -> f64 {
    arm.cartesian_mass(q)
        .map(symmetric_min_eigenvalue)
        .unwrap_or(1.0)
}

/// The first D of a base-frame vector.
pub fn task_of<const D: usize>(v: &[f64; 3]) -> SVector<f64, D> {
    SVector::from_fn(|i, _| v[i])
}

/// The simulated plant of the configuration's arm: its drives' friction,
/// torque and position limits, the wall, the sensor, the integrator.
pub fn chain_plant_params<A: ChainModel<N, D>, const N: usize, const D: usize>(
    c: &Config,
    arm: A,
) -> ChainPlantParams<A, N, D> {
    let drives = c.drives();
    let joints = std::array::from_fn(|i| match drives.get(i) {
        Some(d) => JointParams {
            friction: FrictionParams {
                viscous: d.viscous,
                coulomb: d.coulomb,
                load_coefficient: d.load_coefficient,
            },
            torque_limit: d.torque_limit,
            lower: d.position_min,
            upper: d.position_max,
        },
        None => JointParams::default(),
    });
    ChainPlantParams {
        arm,
        joints,
        stops: StopParams::DEFAULT,
        wall: c.wall.enabled.then(|| Plane {
            point: task_of(&c.wall.point),
            normal: task_of(&c.wall.normal),
            stiffness: c.wall.stiffness,
            damping: c.wall.damping,
        }),
        sensor: SensorParams {
            noise_std: c.sensor.noise_std,
            latency_ticks: c.sensor.latency_samples,
            seed: c.sensor.seed,
        },
        dt: c.control.period_s,
        substeps: c.sim.substeps,
        integrator: match c.sim.integrator {
            SimIntegrator::SemiImplicitEuler => Integrator::SemiImplicitEuler,
            SimIntegrator::SymplecticEuler => Integrator::SymplecticEuler,
        },
    }
}

/// The plant at rest at `q0`; the loader has checked what it would refuse.
pub fn chain_plant<A: ChainModel<N, D>, const N: usize, const D: usize>(
    c: &Config,
    arm: A,
    q0: SVector<f64, N>,
) -> Result<ChainPlant<A, N, D>, mbfc_sim::chain::ChainParamsError> {
    ChainPlant::new(chain_plant_params(c, arm), q0)
}
