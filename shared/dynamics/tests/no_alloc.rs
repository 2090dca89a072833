//! Every algorithm, for every N = 1..=7, allocates nothing: counted with a
//! global allocator while each runs (loading, which allocates, is outside).

mod common;

use mbfc_control::ArmDynamics;
use mbfc_dynamics::sim::RigidPlant;
use mbfc_dynamics::{
    ArmDynamicsExt, Data, FixedModel, LoadOptions, RobotModel, TaskArm, WithJoints,
};
use mbfc_rt::alloc::{CountingAllocator, allocations_during as count};
use nalgebra::{Isometry3, SVector};
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// A chain of `n` revolute and prismatic joints with axes along x, y and z in turn.
fn chain(n: usize) -> String {
    let mut s = String::from("<robot name=\"chain\"><link name=\"l0\"/>");
    for k in 1..=n {
        let axis = ["1 0 0", "0 1 0", "0 0 1"][k % 3];
        let kind = if k % 4 == 0 { "prismatic" } else { "revolute" };
        s += &format!(
            "<link name=\"l{k}\"><inertial><origin xyz=\"0.05 0.01 0.1\" rpy=\"0.1 0 0\"/><mass value=\"1.5\"/>\
             <inertia ixx=\"0.01\" ixy=\"0\" ixz=\"0\" iyy=\"0.012\" iyz=\"0\" izz=\"0.009\"/></inertial></link>\
             <joint name=\"j{k}\" type=\"{kind}\"><parent link=\"l{}\"/><child link=\"l{k}\"/>\
             <origin xyz=\"0 0.02 0.2\" rpy=\"0 0.3 0\"/><axis xyz=\"{axis}\"/>\
             <limit lower=\"-1\" upper=\"1\" effort=\"10\" velocity=\"1\"/></joint>",
            k - 1
        );
    }
    s + "</robot>"
}

struct NoAlloc;

impl WithJoints for NoAlloc {
    type Output = ();
    fn run<const N: usize>(self, model: FixedModel<N>) {
        let model = model.with_armature(SVector::from_element(0.1));
        let q = SVector::<f64, N>::from_fn(|i, _| 0.1 * i as f64 - 0.2);
        let qd = SVector::<f64, N>::from_fn(|i, _| 0.3 - 0.05 * i as f64);
        let qdd = SVector::<f64, N>::from_element(0.7);
        let tau = SVector::<f64, N>::from_element(0.2);
        let mut plant = RigidPlant::new(model, q, qd);
        let mut poses = [Isometry3::identity(); 8];
        let arm2: TaskArm<N, 2> = TaskArm::new(model);
        let arm3: TaskArm<N, 3> = TaskArm::new(model);
        // Warm up (lazy statics of the standard library, if any).
        let mut d = Data::<N>::new();
        model.compute_all(&mut d, &q, &qd);
        let n = count(|| {
            let mut d = Data::<N>::new();
            for _ in 0..100 {
                model.compute_all(&mut d, &q, &qd);
                black_box(d.mass.cholesky().map(|c| c.solve(&tau)));
                black_box(model.rnea(&mut d, &q, &qd, &qdd));
                model.kinematics(&mut d, &q);
                model.velocities(&mut d, &qd);
                model.crba(&mut d);
                model.gravity_torque(&mut d);
                black_box(model.kinetic_energy(&d, &qd) + model.potential_energy(&d));
                black_box(d.coriolis_times_qd(&qd));
                black_box(arm2.mass(&q));
                black_box(arm2.coriolis(&q, &qd));
                black_box(arm2.jacobian(&q));
                black_box(arm2.jacobian_dot(&q, &qd));
                black_box(arm2.forward_kinematics(&q));
                black_box(arm2.cartesian_mass(&q));
                black_box(arm2.terms(&q, &qd));
                black_box(arm2.mass_and_jacobian(&q));
                black_box(arm3.mass(&q));
                black_box(arm3.coriolis(&q, &qd));
                black_box(arm3.jacobian(&q));
                black_box(arm3.jacobian_dot(&q, &qd));
                black_box(arm3.forward_kinematics(&q));
                black_box(arm3.cartesian_mass(&q));
                black_box(arm3.terms(&q, &qd));
                black_box(arm3.mass_and_jacobian(&q));
                black_box(arm3.gravity_torque(&q));
                black_box(arm3.inverse_dynamics(&q, &qd, &qdd));
                black_box(arm3.coriolis_times_qd(&q, &qd));
                arm3.body_poses(&q, &mut poses);
                black_box(plant.step(&tau, 1e-4));
                black_box(plant.energy());
            }
        });
        assert_eq!(n, 0, "N = {N}: {n} allocations in 100 cycles");
        println!("N = {N}: 0 allocations in 100 cycles of every algorithm");
    }
}

#[test]
fn no_algorithm_allocates_for_any_joint_count() {
    // The counter counts.
    assert_eq!(count(|| drop(black_box(vec![1u8; 10]))), 1);
    for n in 1..=7 {
        let m = RobotModel::from_urdf_str(&chain(n), "chain", &LoadOptions::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.dof(), n);
        m.dispatch(NoAlloc);
    }
    for m in [common::panda(), common::ur5(), common::planar2()] {
        m.dispatch(NoAlloc);
    }
}
