//! The simulated arm of PLANT.md built from config.

use mbfc_config::Config;
use mbfc_sim::{ArmPlant, ArmPlantParams, FrictionParams, SensorParams, Wall};
use nalgebra::Vector2;

/// The simulated arm's settings from a configuration (`[robot]`, `[friction]`, `[actuator]`, `[wall]`, `[sensor]`, `[sim]`).
pub fn plant_params(c: &Config) -> ArmPlantParams {
    ArmPlantParams {
        arm: c.arm.arm(),
        friction: FrictionParams {
            viscous: c.friction.viscous,
            coulomb: c.friction.coulomb,
            load_coefficient: c.friction.load_coefficient,
        },
        torque_limit: c.actuator.torque_limit,
        wall: c.wall.enabled.then(|| Wall {
            point: Vector2::new(c.wall.point[0], c.wall.point[1]),
            normal: Vector2::new(c.wall.normal[0], c.wall.normal[1]),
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
    }
}

/// A plant at rest with its end effector at `start` (validated reachable at load).
pub fn plant_at(c: &Config, start: [f64; 2]) -> ArmPlant {
    let arm = c.arm.arm();
    let q0 = arm
        .inverse_kinematics(&Vector2::from(start), c.arm.elbow_up)
        .unwrap_or_else(|_| Vector2::zeros());
    ArmPlant::new(plant_params(c), q0)
}
