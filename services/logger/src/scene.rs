//! The arm as a person wants to see it, in Foxglove's well-known schemas:
//! the frames base → link1 → link2 → tool (`foxglove.FrameTransforms`),
//! the links and the wall, and Fd and Fe as arrows at the tool
//! (`foxglove.SceneUpdate`). The file and the live view take them from here.

use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, Duration as FgDuration, FrameTransform, FrameTransforms,
    Log, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use mbfc_config::Config;
use mbfc_protocol::ServoState;

pub const BASE: &str = "base";
pub const LINK1: &str = "link1";
pub const LINK2: &str = "link2";
pub const TOOL: &str = "tool";

/// Arrow length per newton, m.
const ARROW_M_PER_N: f64 = 0.01;

/// What the scene needs of the configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub l1: f64,
    pub l2: f64,
    /// (a point on its surface, its outward normal).
    pub wall: Option<([f64; 2], [f64; 2])>,
}

impl Geometry {
    pub fn from_config(c: &Config) -> Geometry {
        Geometry {
            l1: c.arm.arm().l1,
            l2: c.arm.arm().l2,
            wall: c.wall.enabled.then_some((
                [c.wall.point[0], c.wall.point[1]],
                [c.wall.normal[0], c.wall.normal[1]],
            )),
        }
    }
}

pub fn stamp(epoch_ns: u64) -> Timestamp {
    Timestamp::new(
        (epoch_ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (epoch_ns % 1_000_000_000) as u32,
    )
}

fn yaw(angle: f64) -> Quaternion {
    let a = if angle.is_finite() { angle } else { 0.0 };
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (a / 2.0).sin(),
        w: (a / 2.0).cos(),
    }
}

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn transform(stamp: Timestamp, parent: &str, child: &str, x: f64, angle: f64) -> FrameTransform {
    FrameTransform {
        timestamp: Some(stamp),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(v3(x, 0.0, 0.0)),
        rotation: Some(yaw(angle)),
    }
}

/// The three joints' frames at this state (joint angles q[0], q[1]).
pub fn transforms(g: &Geometry, s: &ServoState, stamp: Timestamp) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![
            transform(stamp, BASE, LINK1, 0.0, s.q[0]),
            transform(stamp, LINK1, LINK2, g.l1, s.q[1]),
            transform(stamp, LINK2, TOOL, g.l2, 0.0),
        ],
    }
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

fn link(stamp: Timestamp, frame: &str, length: f64) -> SceneEntity {
    let grey = color(0.55, 0.6, 0.68, 1.0);
    SceneEntity {
        cubes: vec![CubePrimitive {
            pose: Some(Pose {
                position: Some(v3(length / 2.0, 0.0, 0.0)),
                orientation: Some(yaw(0.0)),
            }),
            size: Some(v3(length, 0.03, 0.03)),
            color: Some(grey),
        }],
        spheres: vec![SpherePrimitive {
            pose: Some(Pose {
                position: Some(v3(0.0, 0.0, 0.0)),
                orientation: Some(yaw(0.0)),
            }),
            size: Some(v3(0.05, 0.05, 0.05)),
            color: Some(color(0.3, 0.32, 0.36, 1.0)),
        }],
        ..entity(stamp, frame, frame)
    }
}

/// The links and the wall: what does not change while the robot runs.
pub fn arm(g: &Geometry, stamp: Timestamp) -> SceneUpdate {
    let mut entities = vec![link(stamp, LINK1, g.l1), link(stamp, LINK2, g.l2)];
    if let Some((p, n)) = g.wall {
        let thickness = 0.02;
        entities.push(SceneEntity {
            cubes: vec![CubePrimitive {
                // The slab's face is on the surface; it extends into the wall.
                pose: Some(Pose {
                    position: Some(v3(
                        p[0] - n[0] * thickness / 2.0,
                        p[1] - n[1] * thickness / 2.0,
                        0.0,
                    )),
                    orientation: Some(yaw(n[1].atan2(n[0]))),
                }),
                size: Some(v3(thickness, 0.3, 0.12)),
                color: Some(color(0.8, 0.55, 0.25, 0.8)),
            }],
            frame_locked: false,
            ..entity(stamp, BASE, "wall")
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

fn arrow(x: &[f64; 3], f: &[f64; 3], c: Color) -> ArrowPrimitive {
    let (fx, fy) = (f[0], f[1]);
    let norm = (fx * fx + fy * fy).sqrt();
    let norm = if norm.is_finite() { norm } else { 0.0 };
    ArrowPrimitive {
        pose: Some(Pose {
            position: Some(v3(x[0], x[1], 0.0)),
            orientation: Some(yaw(fy.atan2(fx))),
        }),
        shaft_length: norm * ARROW_M_PER_N,
        shaft_diameter: 0.008,
        head_length: 0.02,
        head_diameter: 0.02,
        color: Some(c),
    }
}

/// Fd (blue) and Fe (red) at the tool, 1 cm per newton.
pub fn forces(s: &ServoState, stamp: Timestamp) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            arrows: vec![
                arrow(&s.x, &s.fd, color(0.2, 0.45, 0.95, 1.0)),
                arrow(&s.x, &s.fe, color(0.9, 0.2, 0.2, 1.0)),
            ],
            frame_locked: false,
            ..entity(stamp, BASE, "forces")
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
    fn the_tool_frame_lands_on_the_end_effector() {
        let g = Geometry {
            l1: 0.4,
            l2: 0.3,
            wall: None,
        };
        let s = ServoState {
            q: [0.3, 1.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            ..ServoState::default()
        };
        let tf = transforms(&g, &s, stamp(0));
        // Compose the planar transforms by hand: each rotates then translates along x.
        let (mut x, mut y, mut a) = (0.0f64, 0.0f64, 0.0f64);
        for t in &tf.transforms {
            let tr = t.translation.as_ref().unwrap();
            let r = t.rotation.as_ref().unwrap();
            x += a.cos() * tr.x;
            y += a.sin() * tr.x;
            a += 2.0 * r.z.atan2(r.w);
        }
        let ex = 0.4 * 0.3f64.cos() + 0.3 * (1.4f64).cos();
        let ey = 0.4 * 0.3f64.sin() + 0.3 * (1.4f64).sin();
        assert!((x - ex).abs() < 1e-12 && (y - ey).abs() < 1e-12, "{x} {y}");
        let names: Vec<(&str, &str)> = tf
            .transforms
            .iter()
            .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
            .collect();
        assert_eq!(names, [(BASE, LINK1), (LINK1, LINK2), (LINK2, TOOL)]);
    }

    #[test]
    fn force_arrows_point_along_the_forces() {
        let s = ServoState {
            x: [0.2, 0.4, 0.0],
            fd: [-3.0, 0.0, 0.0],
            fe: [0.0, 2.0, 0.0],
            ..ServoState::default()
        };
        let u = forces(&s, stamp(0));
        let a = &u.entities[0].arrows;
        assert!((a[0].shaft_length - 0.03).abs() < 1e-12);
        let q = a[0].pose.as_ref().unwrap().orientation.as_ref().unwrap();
        assert!((2.0 * q.z.atan2(q.w) - std::f64::consts::PI).abs() < 1e-9);
        let p = a[1].pose.as_ref().unwrap().position.as_ref().unwrap();
        assert_eq!((p.x, p.y), (0.2, 0.4));
        let wall = arm(
            &Geometry {
                l1: 0.4,
                l2: 0.3,
                wall: Some(([0.015, 0.4], [1.0, 0.0])),
            },
            stamp(0),
        );
        assert_eq!(wall.entities.len(), 3);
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
