//! `ChainPlant::step` (and what the servo reads after it) allocates
//! nothing: counted with a global allocator, for the planar arm (N = 2)
//! and the Panda (N = 7), through free motion, friction, contact and the
//! joint stops. Construction, which allocates, is outside.

use mbfc_config::Config;
use mbfc_control::ArmDynamics;
use mbfc_dynamics::{LoadOptions, RobotModel, TaskArm};
use mbfc_rt::alloc::{CountingAllocator, allocations_during as count};
use mbfc_sim::chain::{ChainPlant, ChainPlantParams, Integrator, JointParams, Plane, StopParams};
use mbfc_sim::{FrictionParams, SensorParams};
use nalgebra::{SVector, Vector2, Vector3};
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const FRICTION: FrictionParams = FrictionParams {
    viscous: 0.5,
    coulomb: 0.3,
    load_coefficient: 0.25,
};

const SENSOR: SensorParams = SensorParams {
    noise_std: 0.05,
    latency_ticks: 2,
    seed: 1,
};

#[test]
fn the_counter_counts() {
    assert_eq!(
        count(|| {
            black_box(Vec::<u8>::with_capacity(8));
        }),
        1
    );
}

#[test]
fn the_planar_chain_steps_without_allocating() {
    let arm = Config::default().arm.arm();
    let q0 = arm
        .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
        .expect("reachable");
    let mut joints = [JointParams {
        friction: FRICTION,
        torque_limit: 30.0,
        ..JointParams::default()
    }; 2];
    // An elbow stop the push reaches.
    joints[1].upper = q0[1] + 0.3;
    for integrator in [Integrator::SemiImplicitEuler, Integrator::SymplecticEuler] {
        let mut plant = ChainPlant::new(
            ChainPlantParams {
                arm,
                joints,
                stops: StopParams::default(),
                wall: Some(Plane {
                    point: Vector2::new(0.015, 0.0),
                    normal: Vector2::new(1.0, 0.0),
                    stiffness: 7e4,
                    damping: 10.0,
                }),
                sensor: SENSOR,
                dt: 1e-3,
                substeps: 10,
                integrator,
            },
            q0,
        )
        .expect("valid");
        let (mut contact, mut stopped) = (0, 0);
        let n = count(|| {
            for k in 0..3000 {
                let s = plant.sense();
                let t = plant.truth();
                let f = Vector2::new(-8.0, 3.0 * (k as f64 * 0.01).sin());
                let tau = if k < 1000 {
                    Vector2::new(0.0, 4.0)
                } else {
                    arm.jacobian(&s.q).transpose() * f
                };
                plant.step(&tau, &f);
                contact += usize::from(t.penetration > 0.0);
                stopped += usize::from(t.stop_depth[1] > 0.0);
                black_box((plant.audit().absorbed(), plant.energy()));
            }
        });
        assert_eq!(n, 0, "{integrator:?}: {n} allocations in 3000 ticks");
        assert!(contact > 100 && stopped > 100, "{contact} {stopped}");
    }
}

#[test]
fn the_panda_steps_without_allocating() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/panda.urdf"
    );
    let opts = LoadOptions {
        tool_link: Some("panda_hand_tcp".to_string()),
        ..LoadOptions::default()
    };
    let model =
        RobotModel::from_file(std::path::Path::new(path), &opts).unwrap_or_else(|e| panic!("{e}"));
    let arm = TaskArm::<7, 3>::new(model.fixed::<7>().expect("7 joints").with_armature(
        SVector::from_row_slice(&[0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1]),
    ));
    let mut joints = [JointParams {
        friction: FRICTION,
        ..JointParams::default()
    }; 7];
    for (j, info) in joints.iter_mut().zip(&model.joints) {
        j.torque_limit = info.limits.effort;
        j.lower = info.limits.lower;
        j.upper = info.limits.upper;
    }
    let q0 = SVector::<f64, 7>::from_row_slice(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]);
    let x0 = arm.forward_kinematics(&q0);
    for integrator in [Integrator::SymplecticEuler, Integrator::SemiImplicitEuler] {
        let mut plant = ChainPlant::new(
            ChainPlantParams {
                arm,
                joints,
                stops: StopParams::default(),
                wall: Some(Plane {
                    point: x0 - Vector3::new(0.0, 0.0, 0.05),
                    normal: Vector3::new(0.0, 0.0, 1.0),
                    stiffness: 7e4,
                    damping: 10.0,
                }),
                sensor: SENSOR,
                dt: 1e-3,
                substeps: 10,
                integrator,
            },
            q0,
        )
        .expect("valid");
        let (mut contact, mut stopped) = (0, 0);
        let n = count(|| {
            for k in 0..2000 {
                let s = plant.sense();
                let f = Vector3::new(0.0, 0.0, -30.0);
                let mut tau = arm.gravity(&s.q) + arm.jacobian(&s.q).transpose() * f;
                // Joint 6 pushed into its lower stop after a second.
                if k >= 1000 {
                    tau[5] -= 11.0;
                }
                plant.step(&tau, &f);
                let t = plant.truth();
                contact += usize::from(t.penetration > 0.0);
                stopped += usize::from(t.stop_depth.amax() > 0.0);
                black_box((plant.audit().absorbed(), plant.energy()));
            }
        });
        assert_eq!(n, 0, "{integrator:?}: {n} allocations in 2000 ticks");
        assert!(contact > 100 && stopped > 10, "{contact} {stopped}");
    }
}
