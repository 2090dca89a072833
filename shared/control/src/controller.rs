//! Joint-space force controllers in the shape of a control callback:
//! `step(&Input) -> Output` over fixed-size types. The input carries the
//! cycle's time and the period since the previous step, as libfranka's
//! `control(state, duration)` and ros2_control's `update(time, period)` do:
//! a controller integrates the time that really passed, not a period fixed
//! at construction.

use crate::dynamics::{ArmDynamics, ArmTerms};
use crate::model::{ReferenceModel, null_space_projector};
use nalgebra::{SMatrix, SVector};

/// What a force controller reads each tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceInput<const N: usize, const D: usize> {
    /// The cycle's time, s (since the servo or the experiment started).
    pub t: f64,
    /// The period this step covers: the time since the previous step, s.
    /// The caller bounds it (the servo faults on a stalled cycle instead).
    pub dt: f64,
    /// Measured joint positions, rad (m for a prismatic joint).
    pub q: SVector<f64, N>,
    /// Measured joint velocities, rad/s (m/s for a prismatic joint).
    pub qd: SVector<f64, N>,
    /// Desired force the robot should apply to the environment, N, task
    /// space (the base frame's first D axes).
    pub fd: SVector<f64, D>,
    /// Measured force the robot applies to the environment, N, task space.
    pub fe: SVector<f64, D>,
}

/// What a force controller commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceOutput<const N: usize> {
    /// Joint torques to apply (output side of the gears).
    pub tau: SVector<f64, N>,
    /// The reference model's joint velocity (zero for controllers without one).
    pub qm_dot: SVector<f64, N>,
}

/// A force controller: called once per servo cycle with that cycle's
/// readings, it returns the joint torques to apply.
pub trait ForceController<const N: usize, const D: usize> {
    /// One control tick: the torques for this cycle's readings, integrating
    /// any internal state over `input.dt`. Does not allocate, perform I/O
    /// or panic on finite input.
    ///
    /// ```
    /// use mbfc_control::{ForceController, ForceInput, MatchedModel,
    ///     ModelBasedController, PlanarArmParams, Vector2};
    ///
    /// let arm = PlanarArmParams {
    ///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
    ///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
    ///     elbow_up: true,
    /// }
    /// .arm();
    /// let mut controller =
    ///     ModelBasedController::new(arm, MatchedModel { eps: 0.01 }, Vector2::new(30.0, 30.0));
    /// // Pressing on a wall with exactly the desired force: the model stays at
    /// // rest and the robot applies τ = Jᵀ Fd.
    /// let q = arm.inverse_kinematics(&Vector2::new(0.25, 0.40), true).unwrap();
    /// let input = ForceInput {
    ///     t: 0.0,
    ///     dt: 1e-3,
    ///     q,
    ///     qd: Vector2::zeros(),
    ///     fd: Vector2::new(5.0, 0.0),
    ///     fe: Vector2::new(5.0, 0.0),
    /// };
    /// let out = controller.step(&input);
    /// let jt = mbfc_control::ArmDynamics::jacobian(&arm, &q).transpose();
    /// assert!((out.tau - jt * input.fd).norm() < 1e-12);
    /// assert_eq!(out.qm_dot, Vector2::zeros());
    ///
    /// // Free motion (no contact force): the model accelerates, Mr q̈m = Jᵀ Fd,
    /// // and the velocity gain pulls the robot after it.
    /// let out = controller.step(&ForceInput { fe: Vector2::zeros(), ..input });
    /// let mr = mbfc_control::ArmDynamics::mass(&arm, &q) * 1.01;
    /// assert!((mr * out.qm_dot - jt * input.fd * input.dt).norm() < 1e-12);
    /// let xm_dot = mbfc_control::ArmDynamics::jacobian(&arm, &q) * out.qm_dot;
    /// assert!(xm_dot.dot(&input.fd) > 0.0, "the model moves with the force");
    /// assert!((out.tau - (jt * input.fd + out.qm_dot * 30.0)).norm() < 1e-12);
    /// ```
    fn step(&mut self, input: &ForceInput<N, D>) -> ForceOutput<N>;
    /// [`ForceController::step`] given the arm's terms at `input.q`,
    /// `input.qd` ([`ArmDynamics::terms`]), which a caller that needs them
    /// too (the servo: the tool's position and velocity) computes once a
    /// cycle. The output is bit for bit `step`'s. The default ignores
    /// `terms` and calls `step`.
    fn step_with(&mut self, input: &ForceInput<N, D>, terms: &ArmTerms<N, D>) -> ForceOutput<N> {
        let _ = terms;
        self.step(input)
    }
    /// Forget internal state (the model velocity) so the next step starts from rest.
    fn reset(&mut self);
}

/// A redundant arm's posture in J's null space: `τn = Pᵀ (k (q_rest − q) −
/// d q̇)`, with P = I − J⁺J the dynamically consistent projector, as
/// franka_ros's impedance controllers hold the Panda's elbow. Pᵀ τn gives
/// the tool no acceleration (J M⁻¹ Pᵀ = 0), so it changes no force the
/// operator feels; without it, the joints' stick and slip walks the arm's
/// self-motion into a joint stop, and the stop's impact breaks contact.
/// [`PostureSite`] says where it acts: on the robot, or on the reference
/// model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NullSpacePosture<const N: usize> {
    /// The pose the null-space motion is pulled to, rad.
    pub rest: SVector<f64, N>,
    /// N m/rad.
    pub stiffness: f64,
    /// N m s/rad.
    pub damping: f64,
    /// Where the posture torque acts.
    pub site: PostureSite,
}

/// Where a [`NullSpacePosture`] acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PostureSite {
    /// Added to the robot's torque, outside the reference model,
    /// `τ += Pᵀ (k (q_rest − q) − d q̇)`. The model does not know it, so
    /// for the velocity loop it is one more disturbance to reject, like the
    /// gears' friction: the model's null-space motion stays a free mass
    /// (nothing acts on it there), whatever null-space velocity it gathers
    /// stays, and Kv (q̇m − q̇) stands against the spring.
    #[default]
    Robot,
    /// A desired torque on the reference model, as the coupling's Fd is:
    /// `Mr q̈m + Cr q̇m = τd − τe + Pᵀ (k (q_rest − q) − d q̇m)`, the same
    /// torque with the spring on the measured q and the damper on the
    /// model's own velocity (integrated implicitly: stable for any d and
    /// period), and the robot follows the model's null-space motion
    /// through Kv like its task motion. It gives the model's tool no
    /// acceleration (J Mr⁻¹ Pᵀ = 0 for both models), so the force the
    /// operator feels is the paper's. The model's null-space velocity is
    /// then damped and tied to the posture error, not a free mass; and the
    /// damper alone settles where Pᵀ q̇m = 0, q̇m = Jᵀ (J Jᵀ)⁻¹ ẋm: the
    /// model carries its motion (and, while the gears stick, the velocity
    /// it gathers against them) on the joints with the longest lever, not,
    /// as M⁻¹ Jᵀ does, on the light wrist, whose gear holds the least. The
    /// damper is the robot site's `−d Pᵀ q̇` on q̇m: like it, not a
    /// dissipator in every state (it gives the model's null space the
    /// energy of that redistribution); the plant's energy audit stays ≥ 0.
    Model,
}

impl<const N: usize> NullSpacePosture<N> {
    /// [`PostureSite::Robot`]'s torque at (q, q̇), `Pᵀ (k (q_rest − q) − d q̇)`,
    /// from the null-space projector P at q ([`crate::null_space_projector`]).
    pub fn torque(
        &self,
        projector: &SMatrix<f64, N, N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        projector.transpose() * ((self.rest - q) * self.stiffness - qd * self.damping)
    }

    /// The spring's torque `Pᵀ k (q_rest − q)` and the damper's matrix
    /// `d Pᵀ` (its torque on a velocity v is `−d Pᵀ v`) from the null-space
    /// projector P at q ([`crate::null_space_projector`]): what
    /// [`PostureSite::Model`] puts on the reference model.
    pub fn model_terms(
        &self,
        projector: &SMatrix<f64, N, N>,
        q: &SVector<f64, N>,
    ) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
        let pt = projector.transpose();
        (pt * (self.rest - q) * self.stiffness, pt * self.damping)
    }
}

/// Model-based force control (eq. 19–21): simulate the reference model driven by
/// τd − τe over each step's period and make the robot follow its velocity with
/// `τ = g(q) + τd + Kv (q̇m − q̇)` (g = 0 for the paper's horizontal arm).
#[derive(Debug, Clone, Copy)]
pub struct ModelBasedController<A, R, const N: usize, const D: usize> {
    /// The robot's dynamics (J, g and what the model needs).
    pub arm: A,
    /// The reference model the robot is made to follow.
    pub model: R,
    /// Diagonal of the velocity gain matrix Kv.
    pub kv: SVector<f64, N>,
    /// A redundant arm's null-space posture (none: its self-motion is free).
    pub posture: Option<NullSpacePosture<N>>,
    qm_dot: SVector<f64, N>,
}

impl<A, R, const N: usize, const D: usize> ModelBasedController<A, R, N, D>
where
    A: ArmDynamics<N, D>,
    R: ReferenceModel<N, D>,
{
    /// A controller whose model starts at rest, without a null-space posture.
    pub fn new(arm: A, model: R, kv: SVector<f64, N>) -> Self {
        ModelBasedController {
            arm,
            model,
            kv,
            posture: None,
            qm_dot: SVector::zeros(),
        }
    }

    /// With a null-space posture (`None` keeps the self-motion free).
    pub fn with_posture(mut self, posture: Option<NullSpacePosture<N>>) -> Self {
        self.posture = posture;
        self
    }
}

impl<A, R, const N: usize, const D: usize> ForceController<N, D>
    for ModelBasedController<A, R, N, D>
where
    A: ArmDynamics<N, D>,
    R: ReferenceModel<N, D>,
{
    fn step(&mut self, input: &ForceInput<N, D>) -> ForceOutput<N> {
        let terms = self.arm.terms(&input.q, &input.qd);
        self.step_with(input, &terms)
    }

    fn step_with(&mut self, input: &ForceInput<N, D>, terms: &ArmTerms<N, D>) -> ForceOutput<N> {
        let jt = terms.jacobian.transpose();
        let tau_d = jt * input.fd;
        let tau_e = jt * input.fe;
        // One null-space projector P a cycle for all that needs it: the
        // posture, on either site, and the point mass's null-space inertia.
        let projector = self
            .posture
            .filter(|_| N > D)
            .and_then(|_| null_space_projector(&terms.mass, &terms.jacobian));
        let (mr, cr) = match &projector {
            Some(p) => self
                .model
                .matrices_with_projector(&self.arm, terms, p, &input.q, &input.qd),
            None => self
                .model
                .matrices_with(&self.arm, terms, &input.q, &input.qd),
        };
        // The paper's eq. (20) prints +τe; eq. (19) and the 1-DOF eq. (1) make it −τe.
        let rhs = tau_d - tau_e - cr * self.qm_dot;
        let on_model = self
            .posture
            .filter(|p| p.site == PostureSite::Model)
            .zip(projector.as_ref())
            .map(|(posture, p)| posture.model_terms(p, &input.q));
        match on_model {
            // The posture on the model: its spring explicit, its damper
            // implicit, (Mr + T d Pᵀ) Δq̇m = T (rhs + τk − d Pᵀ q̇m), stable
            // for any d and T (Mr⁻¹Pᵀ = P M⁻¹ / (1 + ε) for the matched
            // model, M⁻¹Pᵀ for the point mass: symmetric, positive
            // semidefinite).
            Some((spring, damper)) => match (mr + damper * input.dt).try_inverse() {
                Some(inv) => {
                    self.qm_dot += inv * ((rhs + spring - damper * self.qm_dot) * input.dt);
                }
                None => self.qm_dot = input.qd,
            },
            None => match mr.cholesky() {
                Some(chol) => self.qm_dot += chol.solve(&rhs) * input.dt,
                // A singular model (point mass at a kinematic singularity) has no
                // defined motion: follow the robot, which makes τ = τd.
                None => self.qm_dot = input.qd,
            },
        }
        // The model is gravity-free (eq. 19); the arm's own weight is held
        // by the model's gravity torque, so the loop sees the paper's arm.
        let mut tau = terms.gravity + tau_d + self.kv.component_mul(&(self.qm_dot - input.qd));
        if let Some(posture) = self.posture.filter(|p| p.site == PostureSite::Robot) {
            // None: no null space, or a singularity: no posture torque.
            tau += projector.map_or(SVector::zeros(), |p| {
                posture.torque(&p, &input.q, &input.qd)
            });
        }
        ForceOutput {
            tau,
            qm_dot: self.qm_dot,
        }
    }

    fn reset(&mut self) {
        self.qm_dot = SVector::zeros();
    }
}

/// Proportional force control (eq. 25): `τ = g(q) + Jᵀ (Fd + Kp (Fd − Fe))`.
///
/// ```
/// use mbfc_control::{ArmDynamics, ForceController, ForceInput, PlanarArmParams,
///     ProportionalController, Vector2};
///
/// let arm = PlanarArmParams {
///     l1: 0.4, l2: 0.3, m1: 1.0, lc1: 0.2, i1: 0.01, m_elbow: 0.5,
///     m2: 1.0, lc2: 0.15, i2: 0.01, gear_ratio: 100.0, rotor_inertia: 1e-5,
///     elbow_up: true,
/// }
/// .arm();
/// let mut p1 = ProportionalController { arm, kp: 1.0 };
/// let q = arm.inverse_kinematics(&Vector2::new(0.25, 0.40), true).unwrap();
/// let input = ForceInput {
///     t: 0.0,
///     dt: 1e-3,
///     q,
///     qd: Vector2::zeros(),
///     fd: Vector2::new(5.0, 0.0),
///     fe: Vector2::new(4.0, 0.0),
/// };
/// let out = p1.step(&input);
/// // 1 N short of Fd with Kp = 1: the robot pushes with Fd + 1 N = 6 N.
/// let jt = arm.jacobian(&q).transpose();
/// assert!((out.tau - jt * Vector2::new(6.0, 0.0)).norm() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct ProportionalController<A> {
    /// The robot's dynamics (J and g).
    pub arm: A,
    /// The proportional force gain Kp (dimensionless).
    pub kp: f64,
}

impl<A, const N: usize, const D: usize> ForceController<N, D> for ProportionalController<A>
where
    A: ArmDynamics<N, D>,
{
    fn step(&mut self, input: &ForceInput<N, D>) -> ForceOutput<N> {
        let terms = self.arm.terms(&input.q, &input.qd);
        self.step_with(input, &terms)
    }

    fn step_with(&mut self, input: &ForceInput<N, D>, terms: &ArmTerms<N, D>) -> ForceOutput<N> {
        let jt = terms.jacobian.transpose();
        let force = input.fd + (input.fd - input.fe) * self.kp;
        ForceOutput {
            tau: terms.gravity + jt * force,
            qm_dot: SVector::zeros(),
        }
    }

    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{MatchedModel, PointMassModel};
    use nalgebra::{Matrix2x3, Matrix3, Vector2, Vector3};

    /// A redundant toy arm, 3 joints in a 2-D task: constant M, x = J q.
    #[derive(Debug, Clone, Copy)]
    struct Linear;

    const J: [f64; 6] = [0.4, 0.3, 0.1, -0.2, 0.35, 0.15];

    impl ArmDynamics<3, 2> for Linear {
        fn mass(&self, _q: &Vector3<f64>) -> Matrix3<f64> {
            Matrix3::new(1.6, 0.3, 0.05, 0.3, 0.9, 0.1, 0.05, 0.1, 0.12)
        }
        fn coriolis(&self, _q: &Vector3<f64>, _qd: &Vector3<f64>) -> Matrix3<f64> {
            Matrix3::zeros()
        }
        fn jacobian(&self, _q: &Vector3<f64>) -> Matrix2x3<f64> {
            Matrix2x3::from_row_slice(&J)
        }
        fn jacobian_dot(&self, _q: &Vector3<f64>, _qd: &Vector3<f64>) -> Matrix2x3<f64> {
            Matrix2x3::zeros()
        }
        fn forward_kinematics(&self, q: &Vector3<f64>) -> Vector2<f64> {
            Matrix2x3::from_row_slice(&J) * q
        }
    }

    fn posture(site: PostureSite) -> Option<NullSpacePosture<3>> {
        Some(NullSpacePosture {
            rest: Vector3::new(0.1, -0.2, 0.3),
            stiffness: 300.0,
            damping: 30.0,
            site,
        })
    }

    /// The tool velocity J q̇m of the model, step by step, and the last
    /// step's output, for a controller and a run of inputs.
    fn run<R: ReferenceModel<3, 2>>(
        mut c: ModelBasedController<Linear, R, 3, 2>,
    ) -> (Vec<Vector2<f64>>, Vec<ForceOutput<3>>) {
        let j = Matrix2x3::from_row_slice(&J);
        (0..200)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let out = c.step(&ForceInput {
                    t,
                    dt: 1e-3,
                    q: Vector3::new((3.0 * t).sin(), 0.2 * t, -0.1),
                    qd: Vector3::new(3.0 * (3.0 * t).cos(), 0.2, 0.05),
                    fd: Vector2::new(2.0, -1.0),
                    fe: Vector2::new(0.5 * (7.0 * t).sin(), 0.3),
                });
                (j * out.qm_dot, out)
            })
            .unzip()
    }

    /// On the model the posture moves the model's tool not at all (J Mr⁻¹
    /// Pᵀ = 0 for both models), so the force the operator feels is the
    /// paper's, and it does change the model's joint motion; on the robot
    /// it is added to τ as before and the model is the posture-free one,
    /// bit for bit.
    #[test]
    fn the_posture_on_the_model_moves_no_tool() {
        fn check<R: ReferenceModel<3, 2> + Copy>(model: R) {
            let kv = Vector3::repeat(30.0);
            let free = run(ModelBasedController::new(Linear, model, kv));
            let on_model = run(ModelBasedController::new(Linear, model, kv)
                .with_posture(posture(PostureSite::Model)));
            let on_robot = run(ModelBasedController::new(Linear, model, kv)
                .with_posture(posture(PostureSite::Robot)));
            for (a, b) in free.0.iter().zip(&on_model.0) {
                assert!((a - b).norm() < 1e-9 * (1.0 + a.norm()), "{a} vs {b}");
            }
            let (f, m) = (free.1.last().unwrap(), on_model.1.last().unwrap());
            assert!((f.qm_dot - m.qm_dot).norm() > 1e-3, "the posture acts");
            for (f, r) in free.1.iter().zip(&on_robot.1) {
                assert_eq!(f.qm_dot, r.qm_dot);
                assert!(f.tau != r.tau);
            }
        }
        check(MatchedModel { eps: 0.01 });
        check(PointMassModel { mass: 5.5 });
    }
}
