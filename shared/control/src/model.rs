//! Reference models: the frictionless robot the controller simulates.
//!
//! A model gives the joint-space matrices Mr(q) and Cr(q, q̇) of
//! `Mr q̈m + Cr q̇m = τd − τe`, evaluated at the measured q and q̇. The loop is
//! passive where Mr − M is positive semidefinite (paper §IV).

use crate::dynamics::{ArmDynamics, ArmTerms};
use nalgebra::{SMatrix, SVector};

/// Implement this to give the robot a feel of your own.
pub trait ReferenceModel<const N: usize, const D: usize> {
    /// (Mr, Cr) from the cycle's terms at the measured (q, q̇)
    /// ([`ArmDynamics::terms`]): what the controller calls, so the arm's
    /// kinematics run once a cycle.
    fn matrices_with<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        terms: &ArmTerms<N, D>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>);

    /// [`ReferenceModel::matrices_with`], given the null-space projector P
    /// at q from the same terms (a redundant arm whose posture needs P too
    /// computes it once a cycle). The default ignores it.
    fn matrices_with_projector<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        terms: &ArmTerms<N, D>,
        _projector: &SMatrix<f64, N, N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        self.matrices_with(arm, terms, q, qd)
    }

    /// (Mr, Cr) at the measured joint position and velocity, bit for bit
    /// [`ReferenceModel::matrices_with`] of the terms there.
    fn matrices<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        self.matrices_with(arm, &arm.terms(q, qd), q, qd)
    }
}

/// The robot's own dynamics, scaled up slightly: Mr = (1 + ε) M, Cr = (1 + ε) C
/// (eq. 22). The lightest passive model; the user feels Coriolis forces.
///
/// ```
/// use mbfc_control::{ArmDynamics, MatchedModel, PlanarArmParams, ReferenceModel, Vector2};
///
/// let arm = PlanarArmParams {
///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
///     elbow_up: true,
/// }
/// .arm();
/// let (q, qd) = (Vector2::new(0.3, 1.2), Vector2::new(0.5, -0.2));
/// let (mr, cr) = ReferenceModel::<2, 2>::matrices(&MatchedModel { eps: 0.01 }, &arm, &q, &qd);
/// assert!((mr - arm.mass(&q) * 1.01).norm() < 1e-12);
/// assert!((cr - arm.coriolis(&q, &qd) * 1.01).norm() < 1e-12);
/// // Mr − M = ε M is positive definite: the loop is passive.
/// assert!((mr - arm.mass(&q)).cholesky().is_some());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchedModel {
    /// ε, the scale-up of the robot's own dynamics (dimensionless, > 0 for passivity).
    pub eps: f64,
}

impl<const N: usize, const D: usize> ReferenceModel<N, D> for MatchedModel {
    fn matrices_with<A: ArmDynamics<N, D>>(
        &self,
        _arm: &A,
        terms: &ArmTerms<N, D>,
        _q: &SVector<f64, N>,
        _qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        let scale = 1.0 + self.eps;
        (terms.mass * scale, terms.coriolis * scale)
    }
}

/// A point mass `m` at the end effector on massless links: Mr = m JᵀJ,
/// Cr = m Jᵀ J̇ (eq. 23–24). Linear feel, passive only where m exceeds the
/// arm's effective Cartesian mass.
///
/// A redundant arm (N > D) moves in J's null space without moving the
/// tool, where m JᵀJ has no inertia: the model would be singular. There it
/// gets the arm's own inertia, `Mr = m JᵀJ + Pᵀ M P` with P = I − J⁺J the
/// dynamically consistent null-space projector (J⁺ = M⁻¹Jᵀ Λ, Λ = (J M⁻¹
/// Jᵀ)⁻¹). P splits a joint velocity M-orthogonally into the part that
/// moves the tool and the part that does not, so q̇ᵀ (Mr − M) q̇ =
/// ẋᵀ (m I − Λ) ẋ: passive exactly where the paper's point mass is (m above
/// the arm's Cartesian mass), and the null-space motion is the arm's own,
/// damped by Kv like every joint. (Its Coriolis part is left out: Cr stays
/// m Jᵀ J̇; it matters only for fast self-motion.)
///
/// ```
/// use mbfc_control::{ArmDynamics, PlanarArmParams, PointMassModel, ReferenceModel, Vector2};
///
/// let arm = PlanarArmParams {
///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
///     elbow_up: true,
/// }
/// .arm();
/// let q = Vector2::new(0.3, 1.2);
/// let model = PointMassModel { mass: 5.5 };
/// let (mr, _cr) = ReferenceModel::<2, 2>::matrices(&model, &arm, &q, &Vector2::zeros());
/// let j = arm.jacobian(&q);
/// assert!((mr - j.transpose() * j * 5.5).norm() < 1e-12);
/// // Passive where m exceeds the arm's Cartesian mass: Mr − M ⪰ 0.
/// let lambda = arm.cartesian_mass(&q).unwrap();
/// let heavier = lambda.symmetric_eigenvalues().max() < 5.5;
/// assert_eq!(heavier, (mr - arm.mass(&q)).symmetric_eigenvalues().min() >= -1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMassModel {
    /// The point mass m, kg.
    pub mass: f64,
}

impl<const N: usize, const D: usize> ReferenceModel<N, D> for PointMassModel {
    fn matrices_with<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        terms: &ArmTerms<N, D>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        let projector = if N > D {
            null_space_projector(&terms.mass, &terms.jacobian)
        } else {
            None
        };
        self.point_mass_matrices(arm, terms, projector.as_ref(), q, qd)
    }

    fn matrices_with_projector<A: ArmDynamics<N, D>>(
        &self,
        arm: &A,
        terms: &ArmTerms<N, D>,
        projector: &SMatrix<f64, N, N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        self.point_mass_matrices(arm, terms, Some(projector), q, qd)
    }
}

impl PointMassModel {
    /// m JᵀJ and m Jᵀ J̇, plus the arm's own null-space inertia Pᵀ M P and
    /// its Coriolis term where there is a projector P (a redundant arm away
    /// from a singularity).
    fn point_mass_matrices<A: ArmDynamics<N, D>, const N: usize, const D: usize>(
        &self,
        arm: &A,
        terms: &ArmTerms<N, D>,
        projector: Option<&SMatrix<f64, N, N>>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        let j = terms.jacobian;
        let jt = j.transpose();
        let mut mr = jt * j * self.mass;
        let mut cr = jt * terms.jacobian_dot * self.mass;
        if N > D
            && let Some(p) = projector
        {
            mr += p.transpose() * terms.mass * p;
            cr += null_space_coriolis(arm, q, qd);
        }
        (mr, cr)
    }
}

/// Pᵀ M P for M(q) and J(q); `None` at a singularity.
fn null_space_inertia<const N: usize, const D: usize>(
    mass: &SMatrix<f64, N, N>,
    j: &SMatrix<f64, D, N>,
) -> Option<SMatrix<f64, N, N>> {
    let p = null_space_projector(mass, j)?;
    Some(p.transpose() * mass * p)
}

/// [`null_space_inertia`] at `q`, from one evaluation of M and J.
fn null_space_inertia_at<A: ArmDynamics<N, D>, const N: usize, const D: usize>(
    arm: &A,
    q: &SVector<f64, N>,
) -> Option<SMatrix<f64, N, N>> {
    let (mass, j) = arm.mass_and_jacobian(q);
    null_space_inertia(&mass, &j)
}

/// ½ d/dt (Pᵀ M P) along the arm's motion q̇, by central differences: the
/// Coriolis term that makes Ṁn − 2Cn zero, so the null-space inertia's
/// kinetic energy changes only by the work done on it. Without it that
/// energy rose and fell with the pose, and the null-space motion slipped
/// the tool off the wall (2 contact breaks on the Panda).
fn null_space_coriolis<A: ArmDynamics<N, D>, const N: usize, const D: usize>(
    arm: &A,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
) -> SMatrix<f64, N, N> {
    // A joint step of 1e-6 rad: central differences' error (h²) and
    // rounding (ε/h) both near 1e-10 of M.
    let speed = qd.amax();
    if speed <= 0.0 || !speed.is_finite() {
        return SMatrix::zeros();
    }
    let h = 1e-6 / speed;
    match (
        null_space_inertia_at(arm, &(q + qd * h)),
        null_space_inertia_at(arm, &(q - qd * h)),
    ) {
        (Some(ahead), Some(behind)) => (ahead - behind) * (0.25 / h),
        _ => SMatrix::zeros(),
    }
}

/// P = I − J⁺J with J⁺ = M⁻¹ Jᵀ (J M⁻¹ Jᵀ)⁻¹, for M(q) and J(q); `None`
/// at a singularity. What [`ReferenceModel::matrices_with_projector`] is given.
pub fn null_space_projector<const N: usize, const D: usize>(
    mass: &SMatrix<f64, N, N>,
    j: &SMatrix<f64, D, N>,
) -> Option<SMatrix<f64, N, N>> {
    let m_inv = mass.cholesky()?.inverse();
    let lambda = (j * m_inv * j.transpose()).try_inverse()?;
    let j_plus = m_inv * j.transpose() * lambda;
    Some(SMatrix::<f64, N, N>::identity() - j_plus * j)
}
