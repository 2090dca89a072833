//! Identities every model must satisfy, checked by finite differences and
//! against each other, for the shipped arms and a synthetic chain with
//! prismatic joints, oblique axes and a locked branch:
//! Ṁ − 2C skew (Ṁ by central differences) to 1e-8, C q̇ + g + M q̈ = RNEA,
//! J = ∂x/∂q, J̇ = dJ/dt, Jw the rotation's rate, g = ∂V/∂q.

mod common;
use common::*;
use mbfc_dynamics::{Data, FixedModel, LoadOptions, RobotModel, WithJoints};
use nalgebra::{Matrix3, SVector};

/// A chain that exercises what the arms do not: prismatic joints, axes off
/// the coordinate axes (and negative), rpy origins, a fixed link between
/// moving ones, a massless intermediate link, and a branch off the chain
/// with a revolute joint locked at 0.4 rad.
pub const SYNTHETIC: &str = r#"<robot name="synthetic">
  <link name="ground"/>
  <link name="a"><inertial><origin xyz="0.1 0.02 -0.03" rpy="0.1 0.2 0.3"/><mass value="2.0"/>
    <inertia ixx="0.02" ixy="0.001" ixz="-0.002" iyy="0.03" iyz="0.0015" izz="0.025"/></inertial></link>
  <link name="b"/>
  <link name="c"><inertial><origin xyz="0 0.2 0.05" rpy="0 0 0"/><mass value="1.2"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.008"/></inertial></link>
  <link name="c_plate"><inertial><origin xyz="0.05 0 0" rpy="0.3 0 0"/><mass value="0.3"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0015"/></inertial></link>
  <link name="d"><inertial><origin xyz="0.03 -0.01 0.12" rpy="0 0.5 0"/><mass value="0.9"/>
    <inertia ixx="0.004" ixy="0.0002" ixz="0" iyy="0.005" iyz="0" izz="0.003"/></inertial></link>
  <link name="branch"><inertial><origin xyz="0.04 0.04 0" rpy="0 0 0"/><mass value="0.4"/>
    <inertia ixx="0.0006" ixy="0" ixz="0" iyy="0.0007" iyz="0" izz="0.0009"/></inertial></link>
  <link name="e"><inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="0.5"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial></link>
  <link name="tip"/>
  <joint name="slide" type="prismatic"><parent link="ground"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0 0 0.4"/><axis xyz="0.6 0 0.8"/><limit lower="-0.3" upper="0.3" effort="100" velocity="1"/></joint>
  <joint name="hinge1" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.2 0.05 0" rpy="0.3 -0.2 0.1"/><axis xyz="0 -1 0"/><limit lower="-2" upper="2" effort="50" velocity="2"/></joint>
  <joint name="hinge2" type="continuous"><parent link="b"/><child link="c"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="1 1 1"/></joint>
  <joint name="plate" type="fixed"><parent link="c"/><child link="c_plate"/>
    <origin xyz="0.1 0 0.1" rpy="0 0.7 0"/></joint>
  <joint name="hinge3" type="revolute"><parent link="c_plate"/><child link="d"/>
    <origin xyz="0 0.3 0" rpy="-0.5 0 0"/><axis xyz="0 0 -1"/><limit lower="-3" upper="3" effort="20" velocity="3"/></joint>
  <joint name="side" type="revolute"><parent link="c"/><child link="branch"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="5" velocity="1"/></joint>
  <joint name="slide2" type="prismatic"><parent link="d"/><child link="e"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="0" upper="0.1" effort="10" velocity="1"/></joint>
  <joint name="tipj" type="fixed"><parent link="e"/><child link="tip"/>
    <origin xyz="0.02 0 0.08" rpy="0 0 0"/></joint>
</robot>"#;

pub fn synthetic() -> RobotModel {
    let opts = LoadOptions {
        tool_link: Some("tip".into()),
        tool_offset: [0.01, -0.02, 0.03],
        locked: vec![("side".into(), 0.4)],
        ..LoadOptions::default()
    };
    RobotModel::from_urdf_str(SYNTHETIC, "synthetic", &opts).unwrap_or_else(|e| panic!("{e}"))
}

struct Check {
    seed: u64,
    states: usize,
    pose: Vec<Vec<f64>>,
}

fn vec_n<const N: usize>(v: &[f64]) -> SVector<f64, N> {
    SVector::from_fn(|i, _| v[i])
}

impl WithJoints for Check {
    type Output = ();
    fn run<const N: usize>(self, model: FixedModel<N>) {
        let mut rng = Rng(self.seed);
        let model = model.with_armature(SVector::from_fn(|i, _| 0.01 * (i + 1) as f64));
        let mut d = Data::<N>::new();
        let mut e = Data::<N>::new();
        let mut worst = [0.0f64; 6];
        for k in 0..self.states {
            let q: SVector<f64, N> = vec_n(&self.pose[k]);
            let qd = SVector::<f64, N>::from_fn(|_, _| rng.range(-2.0, 2.0));
            let qdd = SVector::<f64, N>::from_fn(|_, _| rng.range(-3.0, 3.0));
            model.compute_all(&mut d, &q, &qd);
            let scale = d.mass.amax().max(1.0);

            // Ṁ by central differences along q̇.
            let h = 1e-6;
            model.compute_all(&mut e, &(q + qd * h), &qd);
            let mp = e.mass;
            model.compute_all(&mut e, &(q - qd * h), &qd);
            let mdot = (mp - e.mass) / (2.0 * h);
            let skew = mdot - d.coriolis * 2.0;
            let err = (skew + skew.transpose()).amax() / scale;
            assert!(err < 1e-8, "Ṁ − 2C not skew ({err:e})");
            worst[0] = worst[0].max(err);
            let err = (mdot - d.coriolis - d.coriolis.transpose()).amax() / scale;
            worst[1] = worst[1].max(err);

            // RNEA = M q̈ + C q̇ + g.
            let tau = model.rnea(&mut e, &q, &qd, &qdd);
            let want = d.mass * qdd + d.coriolis * qd + d.gravity;
            let err = (tau - want).amax() / want.amax().max(1.0);
            assert!(err < 1e-12, "RNEA vs M q̈ + C q̇ + g ({err:e}): {tau} {want}");
            worst[2] = worst[2].max(err);

            // J = ∂x/∂q, Jw = rate of the tool's rotation, g = ∂V/∂q.
            let h = 1e-6;
            for i in 0..N {
                let mut dq = SVector::<f64, N>::zeros();
                dq[i] = h;
                model.compute_all(&mut e, &(q + dq), &qd);
                let (xp, rp, vp) = (e.tool_pos, e.tool_rot, model.potential_energy(&e));
                model.compute_all(&mut e, &(q - dq), &qd);
                let dx = (xp - e.tool_pos) / (2.0 * h);
                let err = (dx - d.jac.column(i)).amax();
                assert!(err < 1e-8, "J column {i} ({err:e})");
                let w: Matrix3<f64> = (rp - e.tool_rot) / (2.0 * h) * d.tool_rot.transpose();
                let w = nalgebra::Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
                let err = (w - d.jac_w.column(i)).amax();
                assert!(err < 1e-8, "Jw column {i} ({err:e})");
                let dv = (vp - model.potential_energy(&e)) / (2.0 * h);
                let err = (dv - d.gravity[i]).abs() / d.gravity.amax().max(1.0);
                assert!(err < 1e-8, "g[{i}] vs ∂V/∂q ({err:e})");
                worst[3] = worst[3].max(err);
            }
            // J̇ = dJ/dt along q̇.
            model.compute_all(&mut e, &(q + qd * h), &qd);
            let jp = e.jac;
            model.compute_all(&mut e, &(q - qd * h), &qd);
            let jdot = (jp - e.jac) / (2.0 * h);
            let err = (jdot - d.jac_dot).amax();
            assert!(err < 1e-7, "J̇ ({err:e})");
            worst[4] = worst[4].max(err);
            // The tool point's velocity is J q̇.
            let err = (d.jac * qd - d.tool_vel).amax();
            assert!(err < 1e-13);
            // M symmetric positive definite.
            assert!(d.mass == d.mass.transpose());
            assert!(d.mass.cholesky().is_some());
        }
        println!(
            "N = {N}: max |Ṁ−2C + (Ṁ−2C)ᵀ| {:.1e}, |Ṁ − C − Cᵀ| {:.1e}, RNEA {:.1e}, g {:.1e}, J̇ {:.1e}",
            worst[0], worst[1], worst[2], worst[3], worst[4]
        );
    }
}

fn check(model: &RobotModel, seed: u64) {
    let mut rng = Rng(seed);
    let states = 300;
    let pose = (0..states).map(|_| random_q(model, &mut rng)).collect();
    model.dispatch(Check { seed, states, pose });
}

#[test]
fn panda_identities() {
    check(&panda(), 1);
}

#[test]
fn ur5_identities() {
    check(&ur5(), 2);
}

#[test]
fn planar2_identities() {
    check(&planar2(), 3);
}

#[test]
fn synthetic_chain_identities() {
    let m = synthetic();
    assert_eq!(m.dof(), 5);
    assert_eq!(m.locked.len(), 1);
    assert_eq!(m.locked[0].name, "side");
    check(&m, 4);
}

/// The pose of every link, by walking the URDF's joints from the base with
/// their origins and motions: an independent forward kinematics.
fn naive_link_poses(
    text: &str,
    base: &str,
    q: &std::collections::HashMap<String, f64>,
) -> std::collections::HashMap<String, nalgebra::Isometry3<f64>> {
    use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
    let robot = urdf_rs::read_from_string(text).expect("parses");
    let mut poses = std::collections::HashMap::new();
    poses.insert(base.to_string(), Isometry3::identity());
    let mut changed = true;
    while changed {
        changed = false;
        for j in &robot.joints {
            if poses.contains_key(&j.child.link) {
                continue;
            }
            let Some(parent) = poses.get(&j.parent.link).copied() else {
                continue;
            };
            let [r, p, y] = j.origin.rpy.0;
            let origin = Isometry3::from_parts(
                Translation3::from(Vector3::from(j.origin.xyz.0)),
                UnitQuaternion::from_euler_angles(r, p, y),
            );
            let a = Unit::new_normalize(Vector3::from(j.axis.xyz.0));
            let qj = q.get(&j.name).copied().unwrap_or(0.0);
            let motion = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    Isometry3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::from_axis_angle(&a, qj),
                    )
                }
                urdf_rs::JointType::Prismatic => {
                    Isometry3::translation(a.x * qj, a.y * qj, a.z * qj)
                }
                _ => Isometry3::identity(),
            };
            poses.insert(j.child.link.clone(), parent * origin * motion);
            changed = true;
        }
    }
    poses
}

struct LinkPoses<'a> {
    model: &'a RobotModel,
    text: &'a str,
    seed: u64,
}

impl WithJoints for LinkPoses<'_> {
    type Output = ();
    fn run<const N: usize>(self, fixed: FixedModel<N>) {
        let mut rng = Rng(self.seed);
        let mut d = Data::<N>::new();
        for _ in 0..50 {
            let qv = random_q(self.model, &mut rng);
            let mut by_name: std::collections::HashMap<String, f64> = self
                .model
                .joints
                .iter()
                .zip(&qv)
                .map(|(j, &x)| (j.name.clone(), x))
                .collect();
            for l in &self.model.locked {
                by_name.insert(l.name.clone(), l.position);
            }
            let q = vec_n::<N>(&qv);
            fixed.kinematics(&mut d, &q);
            let want = naive_link_poses(self.text, &self.model.base_link, &by_name);
            for link in &self.model.links {
                let got = d.isometry_of(&link.attachment);
                let w = want[&link.name];
                let dp = (got.translation.vector - w.translation.vector).amax();
                let dr = got.rotation.angle_to(&w.rotation);
                assert!(
                    dp < 1e-12 && dr < 1e-12,
                    "link {}: {dp:e} m, {dr:e} rad",
                    link.name
                );
            }
            let tool = want[&self.model.tool_link] * nalgebra::Point3::from(self.model.tool_offset);
            assert!((d.tool_pos - tool.coords).amax() < 1e-12);
        }
    }
}

#[test]
fn every_link_is_where_the_urdf_puts_it() {
    let cases = [
        (
            panda(),
            std::fs::read_to_string(robot_path("panda.urdf")).unwrap(),
        ),
        (
            ur5(),
            std::fs::read_to_string(robot_path("ur5_robot.urdf")).unwrap(),
        ),
        (synthetic(), SYNTHETIC.to_string()),
    ];
    for (k, (model, text)) in cases.iter().enumerate() {
        model.dispatch(LinkPoses {
            model,
            text,
            seed: 10 + k as u64,
        });
    }
}
