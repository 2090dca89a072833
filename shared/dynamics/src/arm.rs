//! The model as an [`ArmDynamics`], so the existing controllers and
//! reference models run on it unchanged: D = 2 is the paper's task space
//! (x–y of the base frame, `"planar"`), D = 3 the tool point's translation
//! (`"translation"`).

use crate::fixed::{Data, FixedModel};
use mbfc_control::{ArmDynamics, ArmTerms};
use nalgebra::{Isometry3, SMatrix, SVector, Vector3};

/// A [`FixedModel`] seen in a task space of `D` coordinates of the tool
/// point in the base frame: the first `D` of (x, y, z). Implemented for
/// D = 2 and D = 3.
///
/// Each trait method computes from scratch into buffers on the stack (no
/// allocation, no cache, no interior mutability); a cycle that needs
/// several terms calls [`ArmDynamics::terms`], one
/// [`FixedModel::compute_all`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskArm<const N: usize, const D: usize> {
    /// The chain.
    pub model: FixedModel<N>,
}

impl<const N: usize, const D: usize> TaskArm<N, D> {
    /// The chain in this task space.
    pub fn new(model: FixedModel<N>) -> Self {
        TaskArm { model }
    }
}

/// What the controllers will need beyond [`ArmDynamics`]: gravity, link
/// poses, inverse dynamics. (A proposal for the trait itself.)
pub trait ArmDynamicsExt<const N: usize> {
    /// Gravity torques g(q), the model's gravity.
    fn gravity_torque(&self, q: &SVector<f64, N>) -> SVector<f64, N>;
    /// τ = M q̈ + C q̇ + g (RNEA).
    fn inverse_dynamics(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> SVector<f64, N>;
    /// Poses in the base frame: `out[i]` for i < N is the frame of the body
    /// that joint i (0-based) moves, its z axis the joint's axis; `out[N]` is
    /// the tool frame. Fills at most `out.len()` slots.
    fn body_poses(&self, q: &SVector<f64, N>, out: &mut [Isometry3<f64>]);
    /// C(q, q̇) q̇.
    fn coriolis_times_qd(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SVector<f64, N>;
}

fn task<const N: usize, const D: usize>(j: &SMatrix<f64, 3, N>) -> SMatrix<f64, D, N> {
    j.fixed_rows::<D>(0).into_owned()
}

macro_rules! task_arm {
    ($d:literal) => {
        impl<const N: usize> ArmDynamics<N, $d> for TaskArm<N, $d> {
            fn mass(&self, q: &SVector<f64, N>) -> SMatrix<f64, N, N> {
                let mut d = Data::new();
                self.model.kinematics(&mut d, q);
                self.model.crba(&mut d);
                d.mass
            }

            fn coriolis(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, N, N> {
                let mut d = Data::new();
                self.model.compute_all(&mut d, q, qd);
                d.coriolis
            }

            fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, $d, N> {
                let mut d = Data::new();
                self.model.kinematics(&mut d, q);
                task(&d.jac)
            }

            fn jacobian_dot(
                &self,
                q: &SVector<f64, N>,
                qd: &SVector<f64, N>,
            ) -> SMatrix<f64, $d, N> {
                let mut d = Data::new();
                self.model.kinematics(&mut d, q);
                self.model.velocities(&mut d, qd);
                task(&d.jac_dot)
            }

            fn forward_kinematics(&self, q: &SVector<f64, N>) -> SVector<f64, $d> {
                let mut d = Data::new();
                self.model.kinematics(&mut d, q);
                d.tool_pos.fixed_rows::<$d>(0).into_owned()
            }

            fn gravity(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
                self.gravity_torque(q)
            }

            /// One [`FixedModel::compute_all`]: its M, C and g are the
            /// same sums as the CRBA's and the gravity pass's, so each term
            /// has the bits of its own method.
            fn terms(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> ArmTerms<N, $d> {
                let mut d = Data::new();
                self.model.compute_all(&mut d, q, qd);
                ArmTerms {
                    x: d.tool_pos.fixed_rows::<$d>(0).into_owned(),
                    jacobian: task(&d.jac),
                    jacobian_dot: task(&d.jac_dot),
                    mass: d.mass,
                    coriolis: d.coriolis,
                    gravity: d.gravity,
                }
            }

            fn mass_and_jacobian(
                &self,
                q: &SVector<f64, N>,
            ) -> (SMatrix<f64, N, N>, SMatrix<f64, $d, N>) {
                let mut d = Data::new();
                self.model.kinematics(&mut d, q);
                self.model.crba(&mut d);
                (d.mass, task(&d.jac))
            }
        }
    };
}

task_arm!(2);
task_arm!(3);

impl<const N: usize, const D: usize> ArmDynamicsExt<N> for TaskArm<N, D> {
    fn gravity_torque(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        let mut d = Data::new();
        self.model.kinematics(&mut d, q);
        self.model.crba(&mut d);
        self.model.gravity_torque(&mut d);
        d.gravity
    }

    fn inverse_dynamics(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        let mut d = Data::new();
        self.model.rnea(&mut d, q, qd, qdd)
    }

    fn body_poses(&self, q: &SVector<f64, N>, out: &mut [Isometry3<f64>]) {
        let mut d = Data::new();
        self.model.kinematics(&mut d, q);
        for (k, slot) in out.iter_mut().enumerate().take(N + 1) {
            let (r, p) = if k < N {
                (d.rot[k], d.pos[k])
            } else {
                (d.tool_rot, d.tool_pos)
            };
            let rot = nalgebra::Rotation3::from_matrix_unchecked(r);
            *slot = Isometry3::from_parts(
                nalgebra::Translation3::from(p),
                nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
            );
        }
    }

    fn coriolis_times_qd(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SVector<f64, N> {
        let mut d = Data::new();
        self.model.compute_all(&mut d, q, qd);
        d.coriolis * qd
    }
}

/// The tool point in the base frame (all three coordinates), for either task.
pub fn tool_position<const N: usize>(model: &FixedModel<N>, q: &SVector<f64, N>) -> Vector3<f64> {
    let mut d = Data::new();
    model.kinematics(&mut d, q);
    d.tool_pos
}
