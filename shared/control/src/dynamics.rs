//! Rigid-body dynamics of serial arms, and the 2-DOF planar arm of PLANT.md.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// Dynamics and kinematics of an arm with `N` joints whose end effector moves
/// in a `D`-dimensional task space: `M(q) q̈ + C(q, q̇) q̇ = τ`.
///
/// ```
/// use mbfc_control::{ArmDynamics, PlanarArmParams, Vector2};
///
/// let arm = PlanarArmParams {
///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
///     elbow_up: true,
/// }
/// .arm();
/// let q = Vector2::new(0.3, 1.2);
/// let m = arm.mass(&q);
/// assert_eq!(m, m.transpose());
/// assert!(m.cholesky().is_some(), "positive definite");
/// // ẋ = J q̇, checked against a finite difference of the kinematics.
/// let qd = Vector2::new(0.2, -0.1);
/// let h = 1e-6;
/// let numeric = (arm.forward_kinematics(&(q + qd * h)) - arm.forward_kinematics(&q)) / h;
/// assert!((arm.jacobian(&q) * qd - numeric).norm() < 1e-6);
/// // Ṁ − 2C is skew-symmetric.
/// let m_dot = (arm.mass(&(q + qd * h)) - arm.mass(&(q - qd * h))) / (2.0 * h);
/// let n = m_dot - arm.coriolis(&q, &qd) * 2.0;
/// assert!((n + n.transpose()).norm() < 1e-8);
/// // Λ = (J M⁻¹ Jᵀ)⁻¹ is defined away from a singularity.
/// assert!(arm.cartesian_mass(&q).is_some());
/// ```
pub trait ArmDynamics<const N: usize, const D: usize> {
    /// Joint-space mass matrix M(q) (symmetric positive definite).
    fn mass(&self, q: &SVector<f64, N>) -> SMatrix<f64, N, N>;
    /// Centripetal and Coriolis matrix C(q, q̇), chosen so that Ṁ − 2C is skew.
    fn coriolis(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, N, N>;
    /// End-effector Jacobian J(q): ẋ = J q̇.
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, D, N>;
    /// Time derivative of the Jacobian along q̇.
    fn jacobian_dot(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, D, N>;
    /// End-effector position.
    fn forward_kinematics(&self, q: &SVector<f64, N>) -> SVector<f64, D>;
    /// Gravity torques g(q) (the torque that holds the arm still); zero for
    /// an arm in a horizontal plane, as the paper's.
    fn gravity(&self, _q: &SVector<f64, N>) -> SVector<f64, N> {
        SVector::zeros()
    }

    /// Effective Cartesian mass Λ = (J M⁻¹ Jᵀ)⁻¹, `None` at a singularity.
    fn cartesian_mass(&self, q: &SVector<f64, N>) -> Option<SMatrix<f64, D, D>> {
        let m_inv = self.mass(q).try_inverse()?;
        let j = self.jacobian(q);
        (j * m_inv * j.transpose()).try_inverse()
    }

    /// Everything a control cycle needs at (q, q̇): the terms above, each
    /// bit for bit what its own method returns. The default calls those
    /// methods; an arm whose terms share a pass of kinematics (a chain's
    /// general dynamics recomputes it in every method) should override it
    /// to run that pass once. ([`PlanarArm2`]'s own `terms(q)`, the
    /// plant's [`PlanarTerms`], shadows this one on that type: call it as
    /// `ArmDynamics::terms(&arm, &q, &qd)`.)
    fn terms(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> ArmTerms<N, D> {
        ArmTerms {
            x: self.forward_kinematics(q),
            jacobian: self.jacobian(q),
            jacobian_dot: self.jacobian_dot(q, qd),
            mass: self.mass(q),
            coriolis: self.coriolis(q, qd),
            gravity: self.gravity(q),
        }
    }

    /// (M(q), J(q)), each bit for bit what its own method returns: where
    /// only these two are needed (away from the cycle's q). The default
    /// calls both methods; override it to share their kinematics.
    fn mass_and_jacobian(&self, q: &SVector<f64, N>) -> (SMatrix<f64, N, N>, SMatrix<f64, D, N>) {
        (self.mass(q), self.jacobian(q))
    }
}

/// An arm's dynamics at one (q, q̇), from one pass ([`ArmDynamics::terms`]):
/// what a controller and the servo around it read in a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmTerms<const N: usize, const D: usize> {
    /// End-effector position.
    pub x: SVector<f64, D>,
    /// Jacobian J(q): ẋ = J q̇.
    pub jacobian: SMatrix<f64, D, N>,
    /// J̇ along q̇.
    pub jacobian_dot: SMatrix<f64, D, N>,
    /// Mass matrix M(q).
    pub mass: SMatrix<f64, N, N>,
    /// Coriolis matrix C(q, q̇).
    pub coriolis: SMatrix<f64, N, N>,
    /// Gravity torques g(q).
    pub gravity: SVector<f64, N>,
}

/// Physical parameters of a two-link planar arm in a horizontal plane.
///
/// This is also the `[arm]` section of the configuration (with the `serde`
/// feature), so the parameters are defined once; their values live in the
/// configuration's defaults (`config/sim.toml`), not here.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PlanarArmParams {
    /// Upper-arm length l1 (m).
    pub l1: f64,
    /// Forearm length l2 (m).
    pub l2: f64,
    /// Link 1 mass, kg.
    pub m1: f64,
    /// Link 1's centre-of-mass distance from joint 1, m.
    pub lc1: f64,
    /// Link 1's inertia about its centre of mass, kg m².
    pub i1: f64,
    /// Point mass at the elbow (the elbow actuator), kg.
    pub m_elbow: f64,
    /// Link 2 mass (including sensor and tip), kg.
    pub m2: f64,
    /// Link 2's centre-of-mass distance from joint 2, m.
    pub lc2: f64,
    /// Link 2's inertia about its centre of mass, kg m².
    pub i2: f64,
    /// Gear ratio N: N² Jm adds to each joint's diagonal.
    pub gear_ratio: f64,
    /// Rotor inertia Jm on the motor side, kg m².
    pub rotor_inertia: f64,
    /// The inverse-kinematics branch the arm works on (q2 > 0, see
    /// [`PlanarArm2::inverse_kinematics`]): where start poses are solved.
    pub elbow_up: bool,
}

impl PlanarArmParams {
    /// The dynamics of these parameters.
    pub fn arm(&self) -> PlanarArm2 {
        PlanarArm2::from_params(self)
    }
}

/// Two-link planar arm; q1 from +x, q2 relative to link 1.
///
/// M11 = a1 + 2 a2 cos q2 + Jr, M12 = a3 + a2 cos q2, M22 = a3 + Jr.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarArm2 {
    /// Upper-arm length l1, m.
    pub l1: f64,
    /// Forearm length l2, m.
    pub l2: f64,
    /// a1 = i1 + m1 lc1² + m_elbow l1² + i2 + m2 (l1² + lc2²), kg m².
    pub a1: f64,
    /// a2 = m2 l1 lc2, kg m².
    pub a2: f64,
    /// a3 = i2 + m2 lc2², kg m².
    pub a3: f64,
    /// Reflected rotor inertia on each joint.
    pub jr: f64,
}

/// Why inverse kinematics has no answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IkError {
    /// The point is farther than l1 + l2 or nearer than |l1 − l2|.
    OutOfReach {
        /// Distance of the point from the base, m.
        reach: f64,
        /// The nearest reach, |l1 − l2|, m.
        min: f64,
        /// The farthest reach, l1 + l2, m.
        max: f64,
    },
    /// The point is NaN or infinite.
    NotFinite,
}

impl std::fmt::Display for IkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IkError::OutOfReach { reach, min, max } => write!(
                f,
                "out of reach: distance {reach:.4} m from the base, the arm reaches {min:.4}..{max:.4} m"
            ),
            IkError::NotFinite => write!(f, "position is not finite"),
        }
    }
}

impl std::error::Error for IkError {}

impl PlanarArm2 {
    /// The arm's dynamic constants from its physical parameters.
    pub fn from_params(p: &PlanarArmParams) -> Self {
        let a1 = p.i1
            + p.m1 * p.lc1 * p.lc1
            + p.m_elbow * p.l1 * p.l1
            + p.i2
            + p.m2 * (p.l1 * p.l1 + p.lc2 * p.lc2);
        let a2 = p.m2 * p.l1 * p.lc2;
        let a3 = p.i2 + p.m2 * p.lc2 * p.lc2;
        let jr = p.gear_ratio * p.gear_ratio * p.rotor_inertia;
        PlanarArm2 {
            l1: p.l1,
            l2: p.l2,
            a1,
            a2,
            a3,
            jr,
        }
    }

    /// Joint angles that put the end effector at `x`.
    ///
    /// ```
    /// use mbfc_control::{ArmDynamics, IkError, PlanarArmParams, Vector2};
    ///
    /// let arm = PlanarArmParams {
    ///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
    ///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
    ///     elbow_up: true,
    /// }
    /// .arm();
    /// let target = Vector2::new(0.25, 0.40);
    /// let q = arm.inverse_kinematics(&target, true).unwrap();
    /// assert!(q[1] > 0.0, "elbow up");
    /// assert!((arm.forward_kinematics(&q) - target).norm() < 1e-12);
    /// // 0.8 m is beyond l1 + l2 = 0.7 m.
    /// assert!(matches!(
    ///     arm.inverse_kinematics(&Vector2::new(0.8, 0.0), true),
    ///     Err(IkError::OutOfReach { .. })
    /// ));
    /// ```
    ///
    /// `elbow_up` picks q2 > 0. The plane is horizontal, so "up" is a label,
    /// not gravity: it is the branch PLANT.md's results are stated for (with
    /// q2 < 0 the P controller's steady error and the point-mass path's
    /// straightness do not come out as the paper reports).
    pub fn inverse_kinematics(
        &self,
        x: &Vector2<f64>,
        elbow_up: bool,
    ) -> Result<Vector2<f64>, IkError> {
        if !x.iter().all(|v| v.is_finite()) {
            return Err(IkError::NotFinite);
        }
        let r2 = x.norm_squared();
        let (min, max) = ((self.l1 - self.l2).abs(), self.l1 + self.l2);
        let c2 = (r2 - self.l1 * self.l1 - self.l2 * self.l2) / (2.0 * self.l1 * self.l2);
        // Strict: at |c2| = 1 the arm is singular and no controller can act along the radius.
        if !(c2 > -1.0 && c2 < 1.0) {
            return Err(IkError::OutOfReach {
                reach: r2.sqrt(),
                min,
                max,
            });
        }
        let s2 = (1.0 - c2 * c2).sqrt() * if elbow_up { 1.0 } else { -1.0 };
        let q2 = s2.atan2(c2);
        let q1 = x.y.atan2(x.x) - (self.l2 * s2).atan2(self.l1 + self.l2 * c2);
        Ok(Vector2::new(q1, q2))
    }

    /// Joint angle q2 (elbow-up sign) for a given distance of the tip from the base.
    pub fn elbow_angle_for_reach(&self, reach: f64) -> Option<f64> {
        let c2 =
            (reach * reach - self.l1 * self.l1 - self.l2 * self.l2) / (2.0 * self.l1 * self.l2);
        (c2 > -1.0 && c2 < 1.0).then(|| c2.acos())
    }
}

/// The sines and cosines of two joint angles, carried along a small step by
/// the angle-addition formulas: the plant's substeps move the joints by
/// 1e-3 rad or less, where a short series is exact to rounding and much
/// cheaper than `sin_cos` (which was a fifth of an offline experiment).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointAngles {
    /// (sin, cos) of each joint.
    pub sin_cos: [(f64, f64); 2],
}

impl JointAngles {
    /// Above this step the series is not used (its error grows as δ⁷/5040:
    /// 2e-24 here, far below the 1.1e-16 of rounding).
    const SERIES_STEP: f64 = 1e-3;

    /// The sines and cosines of `q`, evaluated exactly.
    pub fn new(q: &Vector2<f64>) -> JointAngles {
        JointAngles {
            sin_cos: [q[0].sin_cos(), q[1].sin_cos()],
        }
    }

    /// The angles moved from `from` to `to` (this value is at `from`).
    pub fn advance(&mut self, from: &Vector2<f64>, to: &Vector2<f64>) {
        for (i, (s, c)) in self.sin_cos.iter_mut().enumerate() {
            let d = to[i] - from[i];
            if d.abs() > Self::SERIES_STEP || !d.is_finite() {
                (*s, *c) = to[i].sin_cos();
                continue;
            }
            let d2 = d * d;
            let sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0));
            let cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0));
            (*s, *c) = (*s * cd + *c * sd, *c * cd - *s * sd);
        }
    }
}

/// Everything the dynamics need at one configuration, from three sin/cos
/// evaluations (the simulator's inner loop calls this once per substep).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarTerms {
    /// End-effector position, m.
    pub x: Vector2<f64>,
    /// Jacobian J(q).
    pub jacobian: Matrix2<f64>,
    /// Mass matrix M(q) (with the reflected rotor inertia).
    pub mass: Matrix2<f64>,
    /// a2 sin q2, the factor of C.
    pub h: f64,
}

impl PlanarTerms {
    /// The Coriolis matrix C(q, q̇).
    pub fn coriolis(&self, qd: &Vector2<f64>) -> Matrix2<f64> {
        let h = self.h;
        Matrix2::new(-h * qd[1], -h * (qd[0] + qd[1]), h * qd[0], 0.0)
    }

    /// M⁻¹ in closed form (M is positive definite, so det > 0).
    pub fn mass_inverse(&self) -> Matrix2<f64> {
        let m = &self.mass;
        let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
        Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det
    }
}

impl PlanarArm2 {
    /// Everything the dynamics need at `q`.
    pub fn terms(&self, q: &Vector2<f64>) -> PlanarTerms {
        self.terms_at(&JointAngles::new(q))
    }

    /// [`PlanarArm2::terms`] from the joints' sines and cosines.
    pub fn terms_at(&self, angles: &JointAngles) -> PlanarTerms {
        let [(s1, c1), (s2, c2)] = angles.sin_cos;
        // Angle addition saves a third sin/cos.
        let (s12, c12) = (s1 * c2 + c1 * s2, c1 * c2 - s1 * s2);
        let m11 = self.a1 + 2.0 * self.a2 * c2 + self.jr;
        let m12 = self.a3 + self.a2 * c2;
        PlanarTerms {
            x: Vector2::new(self.l1 * c1 + self.l2 * c12, self.l1 * s1 + self.l2 * s12),
            jacobian: Matrix2::new(
                -self.l1 * s1 - self.l2 * s12,
                -self.l2 * s12,
                self.l1 * c1 + self.l2 * c12,
                self.l2 * c12,
            ),
            mass: Matrix2::new(m11, m12, m12, self.a3 + self.jr),
            h: self.a2 * s2,
        }
    }
}

/// The per-term formulas of [`PlanarArm2`]'s [`ArmDynamics`], from the
/// sines and cosines they read, so [`ArmDynamics::terms`] shares those and
/// stays bit for bit what each method returns.
impl PlanarArm2 {
    #[inline(always)]
    fn mass_from(&self, c2: f64) -> Matrix2<f64> {
        let m11 = self.a1 + 2.0 * self.a2 * c2 + self.jr;
        let m12 = self.a3 + self.a2 * c2;
        let m22 = self.a3 + self.jr;
        Matrix2::new(m11, m12, m12, m22)
    }

    #[inline(always)]
    fn coriolis_from(&self, s2: f64, qd: &Vector2<f64>) -> Matrix2<f64> {
        let h = self.a2 * s2;
        Matrix2::new(-h * qd[1], -h * (qd[0] + qd[1]), h * qd[0], 0.0)
    }

    #[inline(always)]
    fn jacobian_from(&self, (s1, c1): (f64, f64), (s12, c12): (f64, f64)) -> Matrix2<f64> {
        Matrix2::new(
            -self.l1 * s1 - self.l2 * s12,
            -self.l2 * s12,
            self.l1 * c1 + self.l2 * c12,
            self.l2 * c12,
        )
    }

    #[inline(always)]
    fn jacobian_dot_from(
        &self,
        (s1, c1): (f64, f64),
        (s12, c12): (f64, f64),
        qd: &Vector2<f64>,
    ) -> Matrix2<f64> {
        let w1 = qd[0];
        let w12 = qd[0] + qd[1];
        Matrix2::new(
            -self.l1 * c1 * w1 - self.l2 * c12 * w12,
            -self.l2 * c12 * w12,
            -self.l1 * s1 * w1 - self.l2 * s12 * w12,
            -self.l2 * s12 * w12,
        )
    }

    #[inline(always)]
    fn forward_kinematics_from(
        &self,
        (s1, c1): (f64, f64),
        (s12, c12): (f64, f64),
    ) -> Vector2<f64> {
        Vector2::new(self.l1 * c1 + self.l2 * c12, self.l1 * s1 + self.l2 * s12)
    }
}

impl ArmDynamics<2, 2> for PlanarArm2 {
    fn mass(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        self.mass_from(q[1].cos())
    }

    fn coriolis(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> Matrix2<f64> {
        self.coriolis_from(q[1].sin(), qd)
    }

    fn jacobian(&self, q: &Vector2<f64>) -> Matrix2<f64> {
        self.jacobian_from(q[0].sin_cos(), (q[0] + q[1]).sin_cos())
    }

    fn jacobian_dot(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> Matrix2<f64> {
        self.jacobian_dot_from(q[0].sin_cos(), (q[0] + q[1]).sin_cos(), qd)
    }

    fn forward_kinematics(&self, q: &Vector2<f64>) -> Vector2<f64> {
        self.forward_kinematics_from(q[0].sin_cos(), (q[0] + q[1]).sin_cos())
    }

    fn terms(&self, q: &Vector2<f64>, qd: &Vector2<f64>) -> ArmTerms<2, 2> {
        // Three sin/cos for the lot (std's `sin_cos` is `(sin, cos)`, so
        // each term has the bits of its own method).
        let a1 = q[0].sin_cos();
        let a12 = (q[0] + q[1]).sin_cos();
        let (s2, c2) = q[1].sin_cos();
        ArmTerms {
            x: self.forward_kinematics_from(a1, a12),
            jacobian: self.jacobian_from(a1, a12),
            jacobian_dot: self.jacobian_dot_from(a1, a12, qd),
            mass: self.mass_from(c2),
            coriolis: self.coriolis_from(s2, qd),
            gravity: Vector2::zeros(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_carried_by_small_steps_stay_the_sin_cos_of_the_angles() {
        let mut q = Vector2::new(0.3, -2.9);
        let mut angles = JointAngles::new(&q);
        let mut worst: f64 = 0.0;
        // 10 000 steps of up to the series' limit each way, and one past it.
        for i in 0..10_000 {
            let step = Vector2::new(9e-4 * ((i as f64) * 0.37).sin(), -1e-3 * (i % 3) as f64);
            let next = q + if i == 5000 {
                Vector2::new(0.5, 0.0)
            } else {
                step
            };
            angles.advance(&q, &next);
            q = next;
            for (j, (s, c)) in angles.sin_cos.iter().enumerate() {
                let (se, ce) = q[j].sin_cos();
                worst = worst.max((s - se).abs()).max((c - ce).abs());
            }
        }
        // The plant re-anchors each tick (10 steps); 10 000 still drift little.
        assert!(worst < 1e-12, "worst {worst:e}");
        let arm = PlanarArm2::from_params(&params());
        let exact = arm.terms(&q);
        let carried = arm.terms_at(&angles);
        assert!((exact.x - carried.x).norm() < 1e-12);
        assert!((exact.mass - carried.mass).norm() < 1e-12);
    }

    /// An arm of round numbers (the project's arm is the configuration's
    /// default, which `mbfc-config` tests against PLANT.md).
    fn params() -> PlanarArmParams {
        PlanarArmParams {
            l1: 0.4,
            l2: 0.3,
            m1: 1.0,
            lc1: 0.2,
            i1: 0.01,
            m_elbow: 0.5,
            m2: 1.0,
            lc2: 0.15,
            i2: 0.01,
            gear_ratio: 100.0,
            rotor_inertia: 1e-5,
            elbow_up: true,
        }
    }

    fn arm() -> PlanarArm2 {
        params().arm()
    }

    #[test]
    fn terms_are_each_method_bit_for_bit() {
        let a = arm();
        let bits = |m: &Matrix2<f64>| m.map(f64::to_bits);
        for k in 0..2000 {
            let t = k as f64;
            let q = Vector2::new(3.1 * (0.37 * t).sin(), 3.1 * (0.71 * t + 1.0).cos());
            let qd = Vector2::new(2.0 * (0.13 * t).cos(), -1.5 * (0.29 * t).sin());
            let terms = ArmDynamics::terms(&a, &q, &qd);
            assert_eq!(
                terms.x.map(f64::to_bits),
                a.forward_kinematics(&q).map(f64::to_bits)
            );
            assert_eq!(bits(&terms.jacobian), bits(&a.jacobian(&q)));
            assert_eq!(bits(&terms.jacobian_dot), bits(&a.jacobian_dot(&q, &qd)));
            assert_eq!(bits(&terms.mass), bits(&a.mass(&q)));
            assert_eq!(bits(&terms.coriolis), bits(&a.coriolis(&q, &qd)));
            assert_eq!(terms.gravity, a.gravity(&q));
        }
    }

    #[test]
    fn derived_constants_follow_the_parameters() {
        let a = arm();
        // a1 = i1 + m1 lc1² + m_elbow l1² + i2 + m2 (l1² + lc2²)
        assert!((a.a1 - (0.01 + 0.04 + 0.08 + 0.01 + 0.1825)).abs() < 1e-12);
        assert!((a.a2 - 0.06).abs() < 1e-12, "a2 = m2 l1 lc2");
        assert!((a.a3 - 0.0325).abs() < 1e-12, "a3 = i2 + m2 lc2²");
        assert!((a.jr - 0.1).abs() < 1e-12, "jr = N² Jm");
    }

    #[test]
    fn inverse_kinematics_round_trips_both_elbows() {
        let a = arm();
        for &(x, y) in &[
            (0.25, 0.40),
            (0.215, 0.40),
            (0.015, 0.40),
            (-0.2, 0.3),
            (0.5, -0.1),
            (0.65, 0.1),
        ] {
            for elbow_up in [true, false] {
                let target = Vector2::new(x, y);
                let q = a.inverse_kinematics(&target, elbow_up).unwrap();
                assert!((a.forward_kinematics(&q) - target).norm() < 1e-12);
                assert_eq!(q[1] > 0.0, elbow_up);
            }
        }
    }

    #[test]
    fn inverse_kinematics_refuses_unreachable_points() {
        let a = arm();
        assert!(matches!(
            a.inverse_kinematics(&Vector2::new(0.8, 0.0), true),
            Err(IkError::OutOfReach { .. })
        ));
        assert_eq!(
            a.inverse_kinematics(&Vector2::new(f64::NAN, 0.0), true),
            Err(IkError::NotFinite)
        );
    }
}
