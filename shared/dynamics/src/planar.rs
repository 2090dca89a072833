//! The paper's arm in closed form, from its description: when a model is a
//! two-joint arm turning about the base's z axis, links along x at q = 0,
//! its dynamics are `mbfc_control::PlanarArm2` (three sin/cos a step, much
//! cheaper than the general algorithms), with constants read off the model.

use crate::arm::TaskArm;
use crate::fixed::{Data, Motion1};
use crate::model::RobotModel;
use mbfc_control::{ArmDynamics, PlanarArm2};
use nalgebra::{SMatrix, Vector2, Vector3};

impl RobotModel {
    /// This model's closed form (reflected rotor inertia `jr` on each
    /// joint), if it is a planar two-link arm: both joints revolute about the
    /// base's +z, joint 1 at the base's origin in x–y, joint 2 and the tool
    /// point on +x at q = 0, gravity not counted (a horizontal plane).
    ///
    /// The constants come from M at three elbow angles; before it is
    /// returned, the closed form is held to the general algorithms (M, C, J,
    /// J̇, x at 24 states, 1e-12 relative): `None` if anything differs.
    pub fn planar_closed_form(&self, jr: f64) -> Option<PlanarArm2> {
        let model = self
            .fixed::<2>()
            .ok()?
            .with_gravity(Vector3::zeros())
            .with_armature(Vector2::new(jr, jr));
        if model.joints.iter().any(|j| j.motion != Motion1::Revolute) {
            return None;
        }
        let mut d = Data::<2>::new();
        let zero = Vector2::zeros();
        model.kinematics(&mut d, &zero);
        let tiny = 1e-12;
        let z_up = |i: usize| (d.s[i].ang - Vector3::z()).amax() < tiny;
        if !(z_up(0) && z_up(1)) {
            return None;
        }
        let (p1, p2, tool) = (d.pos[0], d.pos[1], d.tool_pos);
        if p1.x.abs() > tiny || p1.y.abs() > tiny || p2.y.abs() > tiny || tool.y.abs() > tiny {
            return None;
        }
        let (l1, l2) = (p2.x, tool.x - p2.x);
        if l1 <= 0.0 || l2 <= 0.0 {
            return None;
        }
        let mass_at = |q2: f64| {
            let mut d = Data::<2>::new();
            model.kinematics(&mut d, &Vector2::new(0.0, q2));
            model.crba(&mut d);
            d.mass
        };
        let (m0, m90, m180) = (
            mass_at(0.0),
            mass_at(std::f64::consts::FRAC_PI_2),
            mass_at(std::f64::consts::PI),
        );
        let closed = PlanarArm2 {
            l1,
            l2,
            a1: m90[(0, 0)] - jr,
            a2: 0.5 * (m0[(0, 1)] - m180[(0, 1)]),
            a3: m0[(1, 1)] - jr,
            jr,
        };
        let arm: TaskArm<2, 2> = TaskArm::new(model);
        let same = |a: &SMatrix<f64, 2, 2>, b: &SMatrix<f64, 2, 2>| {
            (a - b).amax() <= 1e-12 * b.amax().max(1.0)
        };
        for k in 0..24 {
            let t = k as f64;
            let q = Vector2::new(-3.0 + 0.27 * t, 2.9 - 0.25 * t);
            let qd = Vector2::new((0.7 * t).sin() * 3.0, (0.3 * t).cos() * 2.0);
            let ok = same(&closed.mass(&q), &arm.mass(&q))
                && same(&closed.coriolis(&q, &qd), &arm.coriolis(&q, &qd))
                && same(&closed.jacobian(&q), &arm.jacobian(&q))
                && same(&closed.jacobian_dot(&q, &qd), &arm.jacobian_dot(&q, &qd))
                && (closed.forward_kinematics(&q) - arm.forward_kinematics(&q)).amax() <= 1e-12;
            if !ok {
                return None;
            }
        }
        Some(closed)
    }
}
