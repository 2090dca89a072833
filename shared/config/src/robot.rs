//! `[robot]`: the robot as a description. A URDF (its chain from
//! `base_link` to `tool_link`, its inertials, its joints' axes and limits)
//! plus, per joint, the drive side a URDF does not hold or holds only in
//! part (`[robot.joints.<URDF joint name>]`: gear ratio, rotor inertia,
//! friction, limits). The URDF is read once, at load, into an immutable
//! model ([`Config::robot_model`]) beside the resolved drive table
//! ([`Config::drives`]); nothing of the parser reaches a real-time thread.
//!
//! `urdf` is relative to the file that sets it (a `--set` to the working
//! directory). The shipped descriptions (`config/robots/`) are also built
//! in, so the built-in defaults work from any directory: a relative path
//! set by the built-in defaults names one of them (`builtin:robots/…`).
//! A layer that sets `urdf` starts the joint table afresh: the tables of
//! another robot's joints do not carry over.

use crate::{Config, ConfigError};
use mbfc_control::passivity::{min_eig_mr_minus_m, symmetric_min_eigenvalue};
use mbfc_control::{ArmDynamics, MatchedModel, PointMassModel, ReferenceModel};
use mbfc_dynamics::{FixedModel, LoadOptions, RobotModel, TaskArm, WithJoints};
use nalgebra::{SVector, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The shipped descriptions, built in: (path relative to `config/`, text).
pub const BUILTIN_ROBOTS: [(&str, &str); 3] = [
    (
        "robots/planar2.urdf",
        include_str!("../../../config/robots/planar2.urdf"),
    ),
    (
        "robots/panda.urdf",
        include_str!("../../../config/robots/panda.urdf"),
    ),
    (
        "robots/ur5_robot.urdf",
        include_str!("../../../config/robots/ur5_robot.urdf"),
    ),
];

/// How `urdf` names a built-in description.
pub const BUILTIN_PREFIX: &str = "builtin:";

/// Which coordinates of the tool point the force controller works in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// x–y of the base frame (D = 2): the paper's arm in a horizontal plane.
    Planar,
    /// x, y, z of the base frame (D = 3).
    Translation,
}

impl TaskKind {
    /// The task space's dimension D.
    pub fn dim(self) -> usize {
        match self {
            TaskKind::Planar => 2,
            TaskKind::Translation => 3,
        }
    }

    /// For messages.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Planar => "planar",
            TaskKind::Translation => "translation",
        }
    }
}

/// `[robot]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// The URDF file (relative to the file that sets it), or
    /// `builtin:robots/<name>.urdf` for a shipped one.
    pub urdf: String,
    /// The link fixed to the world ("": the URDF's root link).
    pub base_link: String,
    /// The link where the force is measured and the desired force applied
    /// ("": the end of the longest chain from the base).
    pub tool_link: String,
    /// The tool point in the tool link's frame, m.
    pub tool_offset: [f64; 3],
    /// The force controller's task space.
    pub task: TaskKind,
    /// Gravity in the base frame, m/s² (zero for the paper's horizontal arm).
    pub gravity: [f64; 3],
    /// Planar two-link arms: start poses on the q2 > 0 branch.
    pub elbow_up: bool,
    /// The start pose, a position per chain joint; empty for the planar
    /// two-link arm, whose start poses are solved from `telerobotic.start`.
    pub start_q: Vec<f64>,
    /// Positions of joints off the chain (a gripper's fingers), by URDF
    /// name, rad or m; the others are locked at 0.
    pub locked: BTreeMap<String, f64>,
    /// The drive side of each chain joint, by URDF name.
    pub joints: BTreeMap<String, JointDriveConfig>,
}

/// One joint's drive side; what is not given comes from the URDF
/// (`<dynamics damping friction>`, `<limit effort lower upper velocity>`)
/// or from `[friction]` and `[actuator]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDriveConfig {
    /// Gear ratio N (default 1: direct drive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_ratio: Option<f64>,
    /// Motor rotor inertia Jm, kg m²: N² Jm adds to the joint's inertia (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotor_inertia: Option<f64>,
    /// Viscous friction at the output, N m s/rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub viscous: Option<f64>,
    /// Coulomb (= static) friction at the output, N m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coulomb: Option<f64>,
    /// The gear mesh's load term: limit = coulomb + load_coefficient · |τ|.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_coefficient: Option<f64>,
    /// Symmetric torque limit, N m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_limit: Option<f64>,
    /// Position limits, rad (or m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    /// Upper position limit, rad (or m).
    pub position_max: Option<f64>,
    /// Speed limit, rad/s (or m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_limit: Option<f64>,
}

/// A chain joint's drive side, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct JointDrive {
    /// The URDF name.
    pub name: String,
    /// Gear ratio N.
    pub gear_ratio: f64,
    /// Rotor inertia Jm, motor side, kg m².
    pub rotor_inertia: f64,
    /// Viscous friction at the output, N m s/rad.
    pub viscous: f64,
    /// Coulomb (= static) friction at the output, N m.
    pub coulomb: f64,
    /// The gear mesh's load term: limit = coulomb + load_coefficient · |τ|.
    pub load_coefficient: f64,
    /// Symmetric torque limit, N m (N for a prismatic joint).
    pub torque_limit: f64,
    /// Lower position limit, rad (or m).
    pub position_min: f64,
    /// Upper position limit, rad (or m).
    pub position_max: f64,
    /// Speed limit, rad/s (or m/s).
    pub velocity_limit: f64,
}

impl JointDrive {
    /// The rotor inertia reflected to the joint, N² Jm, kg m².
    pub fn armature(&self) -> f64 {
        self.gear_ratio * self.gear_ratio * self.rotor_inertia
    }
}

/// The description loaded at load time: the model and the drive table.
#[derive(Debug)]
pub struct LoadedRobot {
    /// The URDF as it was resolved (an absolute path or `builtin:…`).
    pub source: String,
    /// The chain's rigid-body model.
    pub model: RobotModel,
    /// One per chain joint, in chain order.
    pub drives: Vec<JointDrive>,
}

/// The loaded description, shared by the clones of a configuration.
/// Equal whenever the serialized fields are (it is made from them), so it
/// never makes two configurations differ.
#[derive(Debug, Clone, Default)]
pub struct Description(pub Option<Arc<LoadedRobot>>);

impl PartialEq for Description {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Where a relative `robot.urdf` is relative to.
#[derive(Debug, Clone, PartialEq)]
pub enum UrdfBase {
    /// Set by the built-in defaults: a built-in description.
    Builtin,
    /// Set in a file: its directory.
    Dir(PathBuf),
    /// Set with `--set`: the working directory.
    WorkingDir,
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::invalid(field, value, reason)
}

/// The description's text and its resolved name.
fn read_urdf(urdf: &str, base: &UrdfBase) -> Result<(String, String), ConfigError> {
    let builtin = |name: &str| {
        BUILTIN_ROBOTS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, text)| (text.to_string(), format!("{BUILTIN_PREFIX}{n}")))
            .ok_or_else(|| {
                invalid(
                    "robot.urdf",
                    urdf,
                    &format!(
                        "no such built-in description; built in: {}",
                        BUILTIN_ROBOTS
                            .iter()
                            .map(|(n, _)| format!("{BUILTIN_PREFIX}{n}"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })
    };
    if let Some(name) = urdf.strip_prefix(BUILTIN_PREFIX) {
        return builtin(name);
    }
    let given = Path::new(urdf);
    let path = if given.is_absolute() {
        given.to_path_buf()
    } else {
        match base {
            UrdfBase::Builtin => return builtin(urdf),
            UrdfBase::Dir(d) => d.join(given),
            UrdfBase::WorkingDir => given.to_path_buf(),
        }
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        invalid(
            "robot.urdf",
            path.display(),
            &format!("cannot read the description: {e}"),
        )
    })?;
    let abs = std::fs::canonicalize(&path).unwrap_or(path);
    Ok((text, abs.display().to_string()))
}

/// Load the description `c.robot` names and resolve its drive table;
/// `c.robot.urdf` becomes the resolved path, so the effective configuration
/// written to a run folder names the same file from anywhere.
pub(crate) fn resolve(c: &mut Config, base: &UrdfBase) -> Result<(), ConfigError> {
    let (text, source) = read_urdf(&c.robot.urdf, base)?;
    let r = &c.robot;
    let opts = LoadOptions {
        base_link: (!r.base_link.is_empty()).then(|| r.base_link.clone()),
        tool_link: (!r.tool_link.is_empty()).then(|| r.tool_link.clone()),
        tool_offset: r.tool_offset,
        locked: r.locked.iter().map(|(k, v)| (k.clone(), *v)).collect(),
    };
    let model = RobotModel::from_urdf_str(&text, &source, &opts).map_err(|e| {
        let field = match &e {
            mbfc_dynamics::DescriptionError::UnknownLink { .. }
            | mbfc_dynamics::DescriptionError::ToolUnreachable { .. } => "robot.tool_link",
            mbfc_dynamics::DescriptionError::LockedOnChain { .. } => "robot.locked",
            _ => "robot.urdf",
        };
        invalid(field, &source, &e.to_string())
    })?;
    model
        .check_joint_names(r.joints.keys().map(String::as_str), "robot.joints")
        .map_err(|e| {
            let joint = r
                .joints
                .keys()
                .find(|k| model.joint_index(k).is_none())
                .cloned()
                .unwrap_or_default();
            invalid(&format!("robot.joints.{joint}"), &source, &e.to_string())
        })?;
    let drives = model
        .joints
        .iter()
        .map(|j| {
            let t = r.joints.get(&j.name).cloned().unwrap_or_default();
            let urdf_or = |v: f64, default: f64| if v > 0.0 { v } else { default };
            JointDrive {
                name: j.name.clone(),
                gear_ratio: t.gear_ratio.unwrap_or(1.0),
                rotor_inertia: t.rotor_inertia.unwrap_or(0.0),
                viscous: t.viscous.unwrap_or(urdf_or(j.damping, c.friction.viscous)),
                coulomb: t.coulomb.unwrap_or(urdf_or(j.friction, c.friction.coulomb)),
                load_coefficient: t.load_coefficient.unwrap_or(c.friction.load_coefficient),
                torque_limit: t
                    .torque_limit
                    .unwrap_or(urdf_or(j.limits.effort, c.actuator.torque_limit)),
                position_min: t.position_min.unwrap_or(j.limits.lower),
                position_max: t.position_max.unwrap_or(j.limits.upper),
                velocity_limit: t
                    .velocity_limit
                    .unwrap_or(urdf_or(j.limits.velocity, f64::INFINITY)),
            }
        })
        .collect();
    c.robot.urdf = source.clone();
    c.description = Description(Some(Arc::new(LoadedRobot {
        source,
        model,
        drives,
    })));
    c.arm = closed_form(c).unwrap_or_default();
    Ok(())
}

/// The paper's planar arm in closed form, when the description is one
/// (two revolute joints about z, equal drives, a planar task, no gravity):
/// what the servo, the plant and the experiments run in this build.
fn closed_form(c: &Config) -> Option<PlanarClosedForm> {
    let loaded = c.description.0.as_ref()?;
    let d = &loaded.drives;
    if c.robot.task != TaskKind::Planar || c.robot.gravity != [0.0; 3] || d.len() != 2 {
        return None;
    }
    if d[0].armature() != d[1].armature() {
        return None;
    }
    let arm = loaded.model.planar_closed_form(d[0].armature())?;
    Some(PlanarClosedForm {
        arm,
        elbow_up: c.robot.elbow_up,
        gear_ratio: d[0].gear_ratio,
        present: true,
    })
}

/// The planar arm's closed form and what its users read of the
/// description; a validated configuration always has it. Made from
/// `robot`, so, like [`Description`], it never makes two configurations differ.
#[derive(Debug, Clone, Copy)]
pub struct PlanarClosedForm {
    arm: mbfc_control::PlanarArm2,
    /// Start poses on the q2 > 0 branch.
    pub elbow_up: bool,
    /// Both joints' gear ratio (the drives' units).
    pub gear_ratio: f64,
    present: bool,
}

impl PartialEq for PlanarClosedForm {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Default for PlanarClosedForm {
    fn default() -> Self {
        PlanarClosedForm {
            arm: mbfc_control::PlanarArm2 {
                l1: 0.0,
                l2: 0.0,
                a1: 0.0,
                a2: 0.0,
                a3: 0.0,
                jr: 0.0,
            },
            elbow_up: true,
            gear_ratio: 1.0,
            present: false,
        }
    }
}

impl PlanarClosedForm {
    /// A closed form given as it is (tools and tests comparing it with the
    /// description's).
    pub fn from_arm(arm: mbfc_control::PlanarArm2, elbow_up: bool, gear_ratio: f64) -> Self {
        PlanarClosedForm {
            arm,
            elbow_up,
            gear_ratio,
            present: true,
        }
    }

    /// The dynamics.
    pub fn arm(&self) -> mbfc_control::PlanarArm2 {
        self.arm
    }

    /// Whether the description is the planar two-link kind (else the
    /// arm runs on its chain's general dynamics).
    pub fn is_present(&self) -> bool {
        self.present
    }

    /// The link lengths, m.
    pub fn lengths(&self) -> (f64, f64) {
        (self.arm.l1, self.arm.l2)
    }
}

/// Range checks of the resolved drive table, each naming its joint's key.
pub(crate) fn validate(c: &Config) -> Result<(), ConfigError> {
    use crate::check::range;
    let Some(loaded) = &c.description.0 else {
        return Err(invalid(
            "robot.urdf",
            &c.robot.urdf,
            "the description was not loaded (a configuration must come through the Loader)",
        ));
    };
    for d in &loaded.drives {
        let key = |k: &str| format!("robot.joints.{}.{k}", d.name);
        range(&key("gear_ratio"), d.gear_ratio, 0.01, 10_000.0, "")?;
        range(&key("rotor_inertia"), d.rotor_inertia, 0.0, 1.0, "kg m²")?;
        range(&key("viscous"), d.viscous, 0.0, 1e4, "N m s/rad")?;
        range(&key("coulomb"), d.coulomb, 0.0, 1e4, "N m")?;
        range(&key("load_coefficient"), d.load_coefficient, 0.0, 0.99, "")?;
        range(&key("torque_limit"), d.torque_limit, 1e-3, 1e5, "N m")?;
        // NaN compares false both ways: refused with the reversed limits.
        let ordered = d.position_min < d.position_max;
        if !ordered {
            return Err(invalid(
                &key("position_min"),
                d.position_min,
                &format!("must be below position_max ({})", d.position_max),
            ));
        }
        let positive = d.velocity_limit > 0.0;
        if !positive {
            return Err(invalid(
                &key("velocity_limit"),
                d.velocity_limit,
                "must be positive",
            ));
        }
    }
    for (i, g) in c.robot.gravity.iter().enumerate() {
        if !g.is_finite() || g.abs() > 100.0 {
            return Err(invalid(
                &format!("robot.gravity[{i}]"),
                g,
                "must be finite, at most 100 m/s²",
            ));
        }
    }
    for (i, o) in c.robot.tool_offset.iter().enumerate() {
        if !o.is_finite() || o.abs() > 10.0 {
            return Err(invalid(
                &format!("robot.tool_offset[{i}]"),
                o,
                "must be finite, at most 10 m",
            ));
        }
    }
    let dof = loaded.model.dof();
    let d = c.robot.task.dim();
    if c.robot.task == TaskKind::Translation && dof < 3 {
        return Err(invalid(
            "robot.task",
            "\"translation\"",
            &format!(
                "the tool's x, y, z need at least 3 joints; {} has {dof}",
                c.robot.urdf
            ),
        ));
    }
    if c.robot.task == TaskKind::Planar {
        for (field, v) in [
            ("wall.normal", c.wall.normal),
            ("master.direction", c.master.direction),
        ] {
            if v[2] != 0.0 {
                return Err(invalid(
                    field,
                    format!("{v:?}"),
                    "a planar task moves in x–y: its z component must be 0",
                ));
            }
        }
    }
    if c.robot.start_q.is_empty() {
        if !c.arm.present {
            return Err(invalid(
                "robot.start_q",
                "[]",
                &format!(
                    "an arm of {dof} joints starts where robot.start_q says (one position per \
                     joint; only the planar two-link arm is solved from telerobotic.start)"
                ),
            ));
        }
    } else {
        if c.robot.start_q.len() != dof {
            return Err(invalid(
                "robot.start_q",
                format!("{:?}", c.robot.start_q),
                &format!("{} values for {dof} joints", c.robot.start_q.len()),
            ));
        }
        for (k, (q, dr)) in c.robot.start_q.iter().zip(&loaded.drives).enumerate() {
            if !q.is_finite() || *q < dr.position_min || *q > dr.position_max {
                return Err(invalid(
                    &format!("robot.start_q[{k}]"),
                    q,
                    &format!(
                        "{} must start within its limits {}..{}",
                        dr.name, dr.position_min, dr.position_max
                    ),
                ));
            }
        }
    }
    let _ = d;
    Ok(())
}

/// [`Config::require_planar`]: a robot that a command does not run yet.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{what} runs the planar two-link arm in this build (robot.urdf = {urdf}, {joints} joints, \
     task {task}); the servo and the simulated plant run it"
)]
pub struct NotPlanar {
    /// The command or part that needs the planar arm.
    pub what: String,
    /// The configured `robot.urdf`.
    pub urdf: String,
    /// Its chain's moving joints.
    pub joints: usize,
    /// Its task space (`planar`, `translation`).
    pub task: &'static str,
}

impl Config {
    /// Refuse, naming what, a robot that `what` does not run yet (only the
    /// planar two-link arm): an error for the user, not a panic.
    pub fn require_planar(&self, what: &str) -> Result<(), NotPlanar> {
        if self.arm.present {
            return Ok(());
        }
        Err(NotPlanar {
            what: what.to_string(),
            urdf: self.robot.urdf.clone(),
            joints: self.robot_model().map_or(0, |m| m.dof()),
            task: self.robot.task.name(),
        })
    }

    /// The robot's model, loaded at load.
    pub fn robot_model(&self) -> Option<&RobotModel> {
        self.description.0.as_ref().map(|l| &l.model)
    }

    /// The chain joints' drive side, in chain order.
    pub fn drives(&self) -> &[JointDrive] {
        self.description.0.as_ref().map_or(&[], |l| &l.drives)
    }
}

/// Around the start pose, the region the passivity check samples: each
/// joint this far either side (within its limits), rad or m. Not the whole
/// joint box: the Cartesian mass grows without bound near the singular
/// poses every box holds, so a point-mass model is never passive over all
/// of it; the task works near its start.
pub const PASSIVITY_REGION: f64 = 0.3;
/// Poses sampled in it, the start pose first.
pub const PASSIVITY_SAMPLES: usize = 512;

/// The load-time checks of an arm on its chain's dynamics (the planar
/// closed form has its own, along its configured path): the tool starts
/// outside the wall and can reach it, and each guarded reference model is
/// passive (Mr − M ⪰ 0) over the region around the start pose.
pub(crate) fn chain_checks(c: &Config, allow_nonpassive: bool) -> Result<(), ConfigError> {
    let Some(loaded) = &c.description.0 else {
        return Ok(());
    };
    loaded.model.dispatch(ChainChecks {
        c,
        loaded,
        allow_nonpassive,
    })
}

struct ChainChecks<'a> {
    c: &'a Config,
    loaded: &'a LoadedRobot,
    allow_nonpassive: bool,
}

impl WithJoints for ChainChecks<'_> {
    type Output = Result<(), ConfigError>;

    fn run<const N: usize>(self, model: FixedModel<N>) -> Self::Output {
        let c = self.c;
        let armature = SVector::<f64, N>::from_fn(|i, _| self.loaded.drives[i].armature());
        let model = model
            .with_armature(armature)
            .with_gravity(Vector3::from(c.robot.gravity));
        let q0 = SVector::<f64, N>::from_fn(|i, _| c.robot.start_q.get(i).copied().unwrap_or(0.0));
        let arm3: TaskArm<N, 3> = TaskArm::new(model);
        if c.wall.enabled {
            let x0 = arm3.forward_kinematics(&q0);
            let (p, n) = (Vector3::from(c.wall.point), Vector3::from(c.wall.normal));
            let gap = (x0 - p).dot(&n);
            if gap <= 0.0 {
                return Err(invalid(
                    "wall.point",
                    format!("{:?}", c.wall.point),
                    &format!(
                        "the tool starts {:.4} m inside the wall (at ({:.4}, {:.4}, {:.4}) m)",
                        -gap, x0.x, x0.y, x0.z
                    ),
                ));
            }
            // However the arm moves, its tool stays within the sum of its
            // links' lengths of the first joint.
            let reach = reach_bound(&model, &q0);
            let first = first_joint_origin(&model, &q0);
            let plane_from_first = (first - p).dot(&n);
            if plane_from_first > reach {
                return Err(invalid(
                    "wall.point",
                    format!("{:?}", c.wall.point),
                    &format!(
                        "the tool can never reach the wall: it is {plane_from_first:.3} m from \
                         the first joint, the arm reaches {reach:.3} m"
                    ),
                ));
            }
        }
        if self.allow_nonpassive {
            return Ok(());
        }
        match c.robot.task {
            TaskKind::Planar => passive_near_start::<N, 2>(c, TaskArm::new(model), &q0),
            TaskKind::Translation => passive_near_start::<N, 3>(c, TaskArm::new(model), &q0),
        }
    }
}

/// Where joint 1's axis passes (the base of the reach).
fn first_joint_origin<const N: usize>(model: &FixedModel<N>, q: &SVector<f64, N>) -> Vector3<f64> {
    let mut d = mbfc_dynamics::Data::new();
    model.kinematics(&mut d, q);
    d.pos[0]
}

/// The sum of the distances between consecutive joint origins and on to
/// the tool: no pose puts the tool farther from the first joint.
fn reach_bound<const N: usize>(model: &FixedModel<N>, q: &SVector<f64, N>) -> f64 {
    let mut d = mbfc_dynamics::Data::new();
    model.kinematics(&mut d, q);
    let mut sum = 0.0;
    for k in 1..N {
        sum += (d.pos[k] - d.pos[k - 1]).norm();
    }
    sum + (d.tool_pos - d.pos[N - 1]).norm()
}

fn passive_near_start<const N: usize, const D: usize>(
    c: &Config,
    arm: TaskArm<N, D>,
    q0: &SVector<f64, N>,
) -> Result<(), ConfigError>
where
    TaskArm<N, D>: ArmDynamics<N, D>,
{
    let matched = MatchedModel {
        eps: c.control.matched_eps,
    };
    let point = PointMassModel {
        mass: c.control.point_mass_kg,
    };
    let drives = c.drives();
    // A fixed, seeded spread (xorshift): the same poses every load.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut uniform = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut poses = Vec::with_capacity(PASSIVITY_SAMPLES);
    poses.push(*q0);
    while poses.len() < PASSIVITY_SAMPLES {
        poses.push(SVector::from_fn(|i, _| {
            let lo = (q0[i] - PASSIVITY_REGION).max(drives[i].position_min);
            let hi = (q0[i] + PASSIVITY_REGION).min(drives[i].position_max);
            lo + (hi - lo) * uniform()
        }));
    }
    check_model(c, "control.matched_eps", &arm, &matched, &poses)?;
    check_model(c, "control.point_mass_kg", &arm, &point, &poses)
}

fn check_model<A, R, const N: usize, const D: usize>(
    c: &Config,
    field: &str,
    arm: &A,
    model: &R,
    poses: &[SVector<f64, N>],
) -> Result<(), ConfigError>
where
    A: ArmDynamics<N, D>,
    R: ReferenceModel<N, D>,
{
    let mut worst: Option<(f64, SVector<f64, N>)> = None;
    for q in poses {
        let eig = min_eig_mr_minus_m(arm, model, q);
        // Relative to the arm's own inertia: rounding of Pᵀ M P is ~1e-15 of it.
        let scale = arm.mass(q).amax().max(1.0);
        if eig < -1e-9 * scale && worst.as_ref().is_none_or(|(w, _)| eig < *w) {
            worst = Some((eig, *q));
        }
    }
    let Some((eig, q)) = worst else {
        return Ok(());
    };
    let lambda = arm
        .cartesian_mass(&q)
        .map(|l| symmetric_min_eigenvalue(-l).abs())
        .unwrap_or(f64::INFINITY);
    let qs: Vec<String> = q.iter().map(|v| format!("{v:.4}")).collect();
    Err(ConfigError::NonPassive {
        field: field.to_string(),
        detail: format!(
            "Mr − M is not positive semidefinite at q = ({}) rad (within {PASSIVITY_REGION} rad \
             of robot.start_q, {PASSIVITY_SAMPLES} poses sampled): smallest eigenvalue {eig:.5} \
             kg m² (the arm's largest Cartesian mass there is {lambda:.3} kg; the task {})",
            qs.join(", "),
            c.robot.task.name()
        ),
    })
}
