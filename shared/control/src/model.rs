//! Reference models: the frictionless robot the controller simulates.
//!
//! A model gives the joint-space matrices Mr(q) and Cr(q, q̇) of
//! `Mr q̈m + Cr q̇m = τd − τe`, evaluated at the measured q and q̇. The loop is
//! passive where Mr − M is positive semidefinite (paper §IV).

use crate::dynamics::ArmDynamics;
use nalgebra::{SMatrix, SVector};

/// Implement this to give the robot a feel of your own.
pub trait ReferenceModel<const N: usize, const D: usize> {
    /// (Mr, Cr) at the measured joint position and velocity.
    fn matrices<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>);
}

/// The robot's own dynamics, scaled up slightly: Mr = (1 + ε) M, Cr = (1 + ε) C
/// (eq. 22). The lightest passive model; the user feels Coriolis forces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchedModel {
    pub eps: f64,
}

impl<const N: usize, const D: usize> ReferenceModel<N, D> for MatchedModel {
    fn matrices<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        let scale = 1.0 + self.eps;
        (arm.mass(q) * scale, arm.coriolis(q, qd) * scale)
    }
}

/// A point mass `m` at the end effector on massless links: Mr = m JᵀJ,
/// Cr = m Jᵀ J̇ (eq. 23–24). Linear feel, passive only where m exceeds the
/// arm's effective Cartesian mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMassModel {
    pub mass: f64,
}

impl<const N: usize, const D: usize> ReferenceModel<N, D> for PointMassModel {
    fn matrices<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        let jt = arm.jacobian(q).transpose();
        (
            jt * arm.jacobian(q) * self.mass,
            jt * arm.jacobian_dot(q, qd) * self.mass,
        )
    }
}
