//! The arm as a person wants to see it, in Foxglove's well-known schemas:
//! a frame for every link of the description (`foxglove.FrameTransforms`,
//! each link's pose in the base link's frame), the URDF's visual geometry
//! and the wall (`foxglove.SceneUpdate` on /scene/arm), and Fd and Fe as
//! arrows at the tool (/scene/forces). The file and the live view take
//! them from here.

use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, Duration as FgDuration,
    FrameTransform, FrameTransforms, Log, ModelPrimitive, Pose, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use mbfc_config::Config;
use mbfc_dynamics::nalgebra::{Matrix3, Rotation3, SVector, UnitQuaternion, Vector3 as V3};
use mbfc_dynamics::{Data, FixedModel, Geometry as Shape, RobotModel, WithJoints};
use mbfc_protocol::ServoState;
use std::sync::Arc;

/// The tool point's frame (the force arrows start there).
pub const TOOL: &str = "tool";

/// Arrow length per newton, m.
const ARROW_M_PER_N: f64 = 0.01;

/// What the scene needs of the configuration: the description, the wall.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub model: Option<Arc<RobotModel>>,
    /// The base link's frame name.
    pub base: String,
    /// (a point on its surface, its outward normal), base frame.
    pub wall: Option<([f64; 3], [f64; 3])>,
}

impl Geometry {
    pub fn from_config(c: &Config) -> Geometry {
        let model = c.robot_model().cloned();
        Geometry {
            base: model
                .as_ref()
                .map_or_else(|| "base".to_string(), |m| m.base_link.clone()),
            model: model.map(Arc::new),
            wall: c.wall.enabled.then_some((c.wall.point, c.wall.normal)),
        }
    }
}

pub fn stamp(epoch_ns: u64) -> Timestamp {
    Timestamp::new(
        (epoch_ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (epoch_ns % 1_000_000_000) as u32,
    )
}

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn quaternion(r: &Matrix3<f64>) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// The rotation that turns +x onto `dir` (identity for a zero or NaN one).
fn x_onto(dir: &V3<f64>) -> Quaternion {
    let n = dir.norm();
    if !(n.is_finite() && n > 0.0) {
        return quaternion(&Matrix3::identity());
    }
    let q = UnitQuaternion::rotation_between(&V3::x(), &(dir / n))
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&V3::z_axis(), std::f64::consts::PI));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// Each link's pose in the base frame at q, and the tool point's.
struct LinkPoses<'a> {
    model: &'a RobotModel,
    q: &'a [f64],
}

impl WithJoints for LinkPoses<'_> {
    type Output = (Vec<(Matrix3<f64>, V3<f64>)>, V3<f64>);
    fn run<const N: usize>(self, fixed: FixedModel<N>) -> Self::Output {
        let q = SVector::<f64, N>::from_fn(|i, _| {
            self.q
                .get(i)
                .copied()
                .filter(|v| v.is_finite())
                .unwrap_or(0.0)
        });
        let mut d = Data::<N>::new();
        fixed.kinematics(&mut d, &q);
        let poses = self
            .model
            .links
            .iter()
            .map(|l| d.pose_of(&l.attachment))
            .collect();
        (poses, d.tool_pos)
    }
}

/// A frame for every link of the description below the base, and the tool
/// point, at this state's joint positions.
pub fn transforms(g: &Geometry, s: &ServoState, stamp: Timestamp) -> FrameTransforms {
    let Some(model) = &g.model else {
        return FrameTransforms::default();
    };
    let (poses, tool) = model.dispatch(LinkPoses { model, q: &s.q });
    let frame = |child: &str, r: &Matrix3<f64>, p: &V3<f64>| FrameTransform {
        timestamp: Some(stamp),
        parent_frame_id: g.base.clone(),
        child_frame_id: child.to_string(),
        translation: Some(v3(p.x, p.y, p.z)),
        rotation: Some(quaternion(r)),
    };
    let mut transforms: Vec<FrameTransform> = model
        .links
        .iter()
        .zip(&poses)
        .filter(|(l, _)| l.name != g.base)
        .map(|(l, (r, p))| frame(&l.name, r, p))
        .collect();
    if !model.links.iter().any(|l| l.name == TOOL) {
        transforms.push(frame(TOOL, &Matrix3::identity(), &tool));
    }
    FrameTransforms { transforms }
}

fn entity(stamp: Timestamp, frame: &str, id: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(stamp),
        frame_id: frame.to_string(),
        id: id.to_string(),
        // Zero: until replaced.
        lifetime: Some(FgDuration::new(0, 0)),
        frame_locked: true,
        ..SceneEntity::default()
    }
}

/// A mesh a viewer can open: a file path that exists (a `package://` URL
/// resolves only in a ROS workspace, which this machine need not have).
fn mesh_url(filename: &str) -> Option<String> {
    let path = filename.strip_prefix("file://").unwrap_or(filename);
    std::path::Path::new(path)
        .is_file()
        .then(|| format!("file://{path}"))
}

/// One link's visuals in its own frame: the URDF's boxes, cylinders and
/// spheres, its meshes as models where the files are there; a small
/// sphere for a mesh that is not, or a link without visuals (a frame).
fn link_entity(stamp: Timestamp, link: &mbfc_dynamics::LinkInfo) -> SceneEntity {
    let grey = color(0.55, 0.6, 0.68, 1.0);
    let mut e = entity(stamp, &link.name, &link.name);
    let marker = |e: &mut SceneEntity| {
        e.spheres.push(SpherePrimitive {
            pose: Some(Pose {
                position: Some(v3(0.0, 0.0, 0.0)),
                orientation: Some(quaternion(&Matrix3::identity())),
            }),
            size: Some(v3(0.02, 0.02, 0.02)),
            color: Some(color(0.3, 0.32, 0.36, 1.0)),
        })
    };
    for v in &link.visuals {
        let r = mbfc_dynamics::spatial::rpy_matrix(&v.origin.rpy);
        let pose = Some(Pose {
            position: Some(v3(v.origin.xyz[0], v.origin.xyz[1], v.origin.xyz[2])),
            orientation: Some(quaternion(&r)),
        });
        match &v.geometry {
            Shape::Box { size } => e.cubes.push(CubePrimitive {
                pose,
                size: Some(v3(size[0], size[1], size[2])),
                color: Some(grey),
            }),
            Shape::Cylinder { radius, length } | Shape::Capsule { radius, length } => {
                e.cylinders.push(CylinderPrimitive {
                    pose,
                    size: Some(v3(2.0 * radius, 2.0 * radius, *length)),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: Some(grey),
                })
            }
            Shape::Sphere { radius } => e.spheres.push(SpherePrimitive {
                pose,
                size: Some(v3(2.0 * radius, 2.0 * radius, 2.0 * radius)),
                color: Some(grey),
            }),
            Shape::Mesh { filename, scale } => match mesh_url(filename) {
                Some(url) => e.models.push(ModelPrimitive {
                    pose,
                    scale: Some(scale.map_or(v3(1.0, 1.0, 1.0), |s| v3(s[0], s[1], s[2]))),
                    color: Some(grey),
                    override_color: false,
                    url,
                    media_type: String::new(),
                    data: Default::default(),
                }),
                None => marker(&mut e),
            },
        }
    }
    if e.cubes.is_empty() && e.cylinders.is_empty() && e.spheres.is_empty() && e.models.is_empty() {
        marker(&mut e);
    }
    e
}

/// The links and the wall: what does not change while the robot runs.
pub fn arm(g: &Geometry, stamp: Timestamp) -> SceneUpdate {
    let mut entities: Vec<SceneEntity> = g
        .model
        .iter()
        .flat_map(|m| m.links.iter())
        .map(|l| link_entity(stamp, l))
        .collect();
    if let Some((p, n)) = g.wall {
        let thickness = 0.02;
        let n3 = V3::from(n);
        // The slab's face is on the surface; it extends into the wall.
        entities.push(SceneEntity {
            cubes: vec![CubePrimitive {
                pose: Some(Pose {
                    position: Some(v3(
                        p[0] - n[0] * thickness / 2.0,
                        p[1] - n[1] * thickness / 2.0,
                        p[2] - n[2] * thickness / 2.0,
                    )),
                    orientation: Some(x_onto(&n3)),
                }),
                size: Some(v3(thickness, 0.4, 0.4)),
                color: Some(color(0.8, 0.55, 0.25, 0.8)),
            }],
            frame_locked: false,
            ..entity(stamp, &g.base, "wall")
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

fn arrow(x: &[f64; 3], f: &[f64; 3], c: Color) -> ArrowPrimitive {
    let f = V3::from(*f);
    let norm = f.norm();
    let norm = if norm.is_finite() { norm } else { 0.0 };
    ArrowPrimitive {
        pose: Some(Pose {
            position: Some(v3(x[0], x[1], x[2])),
            orientation: Some(x_onto(&f)),
        }),
        shaft_length: norm * ARROW_M_PER_N,
        shaft_diameter: 0.008,
        head_length: 0.02,
        head_diameter: 0.02,
        color: Some(c),
    }
}

/// Fd (blue) and Fe (red) at the tool, 1 cm per newton.
pub fn forces(g: &Geometry, s: &ServoState, stamp: Timestamp) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            arrows: vec![
                arrow(&s.x, &s.fd, color(0.2, 0.45, 0.95, 1.0)),
                arrow(&s.x, &s.fe, color(0.9, 0.2, 0.2, 1.0)),
            ],
            frame_locked: false,
            ..entity(stamp, &g.base, "forces")
        }],
    }
}

/// One process's log line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Unix time when the logger read it, ns.
    pub epoch_ns: u64,
    /// The process (its log file's name: servo, supervisor, …).
    pub name: String,
    pub text: String,
}

impl LogLine {
    /// The level, from what the line says.
    pub fn level(&self) -> foxglove::messages::log::Level {
        use foxglove::messages::log::Level;
        let t = self.text.to_ascii_lowercase();
        if t.contains("panicked") || t.contains("error") || t.contains("failed") {
            Level::Error
        } else if t.contains("warning") || t.contains("fault") {
            Level::Warning
        } else {
            Level::Info
        }
    }

    pub fn to_log(&self) -> Log {
        Log {
            timestamp: Some(stamp(self.epoch_ns)),
            level: self.level() as i32,
            message: self.text.clone(),
            name: self.name.clone(),
            file: format!("{}.log", self.name),
            line: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_link_has_a_frame_and_the_tool_frame_lands_on_the_end_effector() {
        let g = Geometry::from_config(&Config::default());
        let s = ServoState {
            q: [0.3, 1.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            dof: 2,
            ..ServoState::default()
        };
        let tf = transforms(&g, &s, stamp(0));
        let names: Vec<(&str, &str)> = tf
            .transforms
            .iter()
            .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
            .collect();
        assert_eq!(
            names,
            [("base", "link1"), ("base", "link2"), ("base", TOOL)]
        );
        let tool = tf.transforms[2].translation.as_ref().unwrap();
        let ex = 0.35 * 0.3f64.cos() + 0.35 * (1.4f64).cos();
        let ey = 0.35 * 0.3f64.sin() + 0.35 * (1.4f64).sin();
        assert!(
            (tool.x - ex).abs() < 1e-12 && (tool.y - ey).abs() < 1e-12,
            "{tool:?}"
        );
        // link2's frame turned by q1 + q2 about z.
        let r = tf.transforms[1].rotation.as_ref().unwrap();
        assert!((2.0 * r.z.atan2(r.w) - 1.4).abs() < 1e-12);
    }

    #[test]
    fn force_arrows_point_along_the_forces_and_each_link_has_a_primitive() {
        let g = Geometry::from_config(&Config::default());
        let s = ServoState {
            x: [0.2, 0.4, 0.0],
            fd: [-3.0, 0.0, 0.0],
            fe: [0.0, 0.0, 2.0],
            ..ServoState::default()
        };
        let u = forces(&g, &s, stamp(0));
        let a = &u.entities[0].arrows;
        assert!((a[0].shaft_length - 0.03).abs() < 1e-12);
        let q = a[0].pose.as_ref().unwrap().orientation.as_ref().unwrap();
        // +x turned onto −x: half a turn.
        assert!(q.w.abs() < 1e-9, "{q:?}");
        let q = a[1].pose.as_ref().unwrap().orientation.as_ref().unwrap();
        let turned = UnitQuaternion::from_quaternion(mbfc_dynamics::nalgebra::Quaternion::new(
            q.w, q.x, q.y, q.z,
        )) * V3::x();
        assert!((turned - V3::z()).norm() < 1e-9, "{turned}");
        let scene = arm(&g, stamp(0));
        let ids: Vec<&str> = scene.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["base", "link1", "link2", "tool", "wall"]);
        assert_eq!(scene.entities[1].cubes.len(), 1, "link1's box");
        assert_eq!(scene.entities[1].cylinders.len(), 1, "the elbow's cylinder");
    }

    #[test]
    fn log_levels_come_from_the_words() {
        let line = |t: &str| LogLine {
            epoch_ns: 1,
            name: "servo".into(),
            text: t.into(),
        };
        use foxglove::messages::log::Level;
        assert_eq!(
            line("mbfc servo: warning: cannot pin").level(),
            Level::Warning
        );
        assert_eq!(line("thread 'main' panicked at x").level(), Level::Error);
        assert_eq!(line("mbfc servo: enabled").level(), Level::Info);
    }
}
