//! Every algorithm, for every N = 1..=7, allocates nothing: counted with a
//! global allocator while each runs (loading, which allocates, is outside).

mod common;

use mbfc_control::ArmDynamics;
use mbfc_dynamics::sim::RigidPlant;
use mbfc_dynamics::{
    ArmDynamicsExt, Data, FixedModel, LoadOptions, RobotModel, TaskArm, WithJoints,
};
use nalgebra::{Isometry3, SVector};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is passed on to the system allocator unchanged;
// counting touches only thread-local cells, which do not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: the caller's layout, passed on as received.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `System` with this layout (alloc/realloc above).
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: `p` came from `System` with layout `l`, as the caller guarantees.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count(f: impl FnOnce()) -> u64 {
    ALLOCS.with(|a| a.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCS.with(|a| a.get())
}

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
