//! `ArmDynamics::terms` and `mass_and_jacobian` (one pass of kinematics)
//! give each term bit for bit what its own method gives: the controllers
//! read them instead, and logged runs replay to the bit.

mod common;

use common::*;
use mbfc_control::{ArmDynamics, PointMassModel, ReferenceModel, null_space_projector};
use mbfc_dynamics::{FixedModel, RobotModel, TaskArm, WithJoints};
use nalgebra::{SMatrix, SVector, Vector3};

fn bits<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

fn same<const N: usize, const D: usize>(
    arm: &TaskArm<N, D>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) where
    TaskArm<N, D>: ArmDynamics<N, D>,
{
    let t = arm.terms(q, qd);
    assert_eq!(bits(&t.x), bits(&arm.forward_kinematics(q)), "x at {q:?}");
    assert_eq!(bits(&t.jacobian), bits(&arm.jacobian(q)), "J at {q:?}");
    assert_eq!(
        bits(&t.jacobian_dot),
        bits(&arm.jacobian_dot(q, qd)),
        "J̇ at {q:?}"
    );
    assert_eq!(bits(&t.mass), bits(&arm.mass(q)), "M at {q:?}");
    assert_eq!(bits(&t.coriolis), bits(&arm.coriolis(q, qd)), "C at {q:?}");
    assert_eq!(bits(&t.gravity), bits(&arm.gravity(q)), "g at {q:?}");
    let (m, j) = arm.mass_and_jacobian(q);
    assert_eq!((bits(&m), bits(&j)), (bits(&t.mass), bits(&t.jacobian)));
    // The point mass given the cycle's projector (shared with the posture
    // on the model) is the point mass that computes its own.
    if let Some(p) = null_space_projector(&t.mass, &t.jacobian) {
        let model = PointMassModel { mass: 5.0 };
        let own = model.matrices_with(arm, &t, q, qd);
        let given = model.matrices_with_projector(arm, &t, &p, q, qd);
        assert_eq!(
            (bits(&own.0), bits(&own.1)),
            (bits(&given.0), bits(&given.1)),
            "Mr, Cr at {q:?}"
        );
    }
}

struct Check(Vec<Vec<f64>>);

impl WithJoints for Check {
    type Output = ();
    fn run<const N: usize>(self, model: FixedModel<N>) {
        let model = model
            .with_armature(SVector::from_fn(|i, _| 0.1 + 0.05 * i as f64))
            .with_gravity(Vector3::new(0.0, 0.0, -9.81));
        let arm2: TaskArm<N, 2> = TaskArm::new(model);
        let arm3: TaskArm<N, 3> = TaskArm::new(model);
        for (k, q) in self.0.iter().enumerate() {
            let q = SVector::<f64, N>::from_column_slice(q);
            let qd = SVector::<f64, N>::from_fn(|i, _| 0.7 * ((k + 3 * i) as f64).sin());
            same(&arm2, &q, &qd);
            same(&arm3, &q, &qd);
        }
    }
}

fn check(m: &RobotModel, seed: u64) {
    let mut rng = Rng(seed);
    let poses = (0..200).map(|_| random_q(m, &mut rng)).collect();
    m.dispatch(Check(poses));
}

#[test]
fn terms_are_each_method_bit_for_bit() {
    check(&panda(), 1);
    check(&ur5(), 2);
    check(&planar2(), 3);
}
