//! The robot as a description: a URDF read once, at start-up, into an
//! immutable [`RobotModel`]; its chain as a [`FixedModel`] for the cycle.

use crate::MAX_JOINTS;
use crate::error::DescriptionError;
use crate::fixed::{Attachment, Data, FixedModel, JointConst, Motion1};
use crate::scan;
use crate::spatial::{rpy_matrix, z_to};
use nalgebra::{Matrix3, SVector, Vector3};
use std::collections::HashMap;
use std::path::Path;

/// What to build from a URDF.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    /// The link fixed to the world; the URDF's root link if `None`.
    pub base_link: Option<String>,
    /// The link whose point the task space and Jacobians are about; if
    /// `None`, the link that ends the longest chain from the base (most
    /// moving joints, at most [`MAX_JOINTS`], none of them mimic; then most
    /// joints; ties go to the link last in the file).
    pub tool_link: Option<String>,
    /// A translation of the tool point in the tool link's frame, m.
    pub tool_offset: [f64; 3],
    /// Positions for joints off the chain (others are locked at 0), by URDF name.
    pub locked: Vec<(String, f64)>,
}

/// A URDF joint type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// A hinge with limits.
    Revolute,
    /// A hinge without limits.
    Continuous,
    /// A slider.
    Prismatic,
    /// Rigid.
    Fixed,
    /// Six degrees of freedom.
    Floating,
    /// Three in a plane.
    Planar,
    /// Three rotational (urdf-rs reads it; URDF does not define it).
    Spherical,
}

impl JointKind {
    /// Its URDF name.
    pub fn name(self) -> &'static str {
        match self {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
            JointKind::Fixed => "fixed",
            JointKind::Floating => "floating",
            JointKind::Planar => "planar",
            JointKind::Spherical => "spherical",
        }
    }

    /// Revolute, continuous or prismatic: one coordinate.
    pub fn is_one_dof(self) -> bool {
        matches!(
            self,
            JointKind::Revolute | JointKind::Continuous | JointKind::Prismatic
        )
    }

    fn from_urdf(t: &urdf_rs::JointType) -> JointKind {
        match t {
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            urdf_rs::JointType::Floating => JointKind::Floating,
            urdf_rs::JointType::Planar => JointKind::Planar,
            urdf_rs::JointType::Spherical => JointKind::Spherical,
        }
    }
}

/// A URDF `<origin>`: translation and roll-pitch-yaw in the parent frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Origin {
    /// Translation, m.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f64; 3],
}

/// A joint's `<limit>`. Continuous joints have ±∞ positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Lower position limit (rad or m).
    pub lower: f64,
    /// Upper position limit.
    pub upper: f64,
    /// Effort limit (N m or N).
    pub effort: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
}

/// A joint of the chain, as the URDF gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct JointInfo {
    /// The URDF name.
    pub name: String,
    /// Revolute, continuous or prismatic.
    pub kind: JointKind,
    /// The unit axis in the joint's frame.
    pub axis: [f64; 3],
    /// Where the joint frame is in the parent link's frame.
    pub origin: Origin,
    /// The parent link.
    pub parent: String,
    /// The child link.
    pub child: String,
    /// Position, velocity and effort limits.
    pub limits: Limits,
    /// URDF `<dynamics damping>` (viscous, N m s/rad), 0 if absent.
    pub damping: f64,
    /// URDF `<dynamics friction>` (Coulomb, N m), 0 if absent.
    pub friction: f64,
}

/// A joint off the chain, locked where it is, its child merged into the
/// body it hangs from.
#[derive(Debug, Clone, PartialEq)]
pub struct LockedJoint {
    /// The URDF name.
    pub name: String,
    /// Its type.
    pub kind: JointKind,
    /// Where it is locked (rad or m; 0 unless given).
    pub position: f64,
    /// The body it was merged into (0 = base).
    pub body: usize,
    /// The joint it mimics in the URDF, if any (not followed: locked as given).
    pub mimics: Option<String>,
}

/// One rigid body of the chain: the links merged into it and their inertia.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyInfo {
    /// The joint that moves it (`None` for the base).
    pub joint: Option<String>,
    /// The links merged into it, the joint's child first.
    pub links: Vec<String>,
    /// Total mass, kg.
    pub mass: f64,
    /// Centre of mass in the joint's frame (z along the axis).
    pub com: [f64; 3],
    /// Rotational inertia about the centre of mass, same frame.
    pub inertia: Matrix3<f64>,
}

/// A shape of a link's `<visual>`, for a view (never loaded).
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// Sizes along x, y, z.
    Box {
        /// Edge lengths, m.
        size: [f64; 3],
    },
    /// Along z.
    Cylinder {
        /// m.
        radius: f64,
        /// m.
        length: f64,
    },
    /// Along z.
    Capsule {
        /// m.
        radius: f64,
        /// m.
        length: f64,
    },
    /// A ball.
    Sphere {
        /// m.
        radius: f64,
    },
    /// A mesh file (`package://…` or a path), as written; never opened here.
    Mesh {
        /// As in the URDF.
        filename: String,
        /// Per-axis scale, if given.
        scale: Option<[f64; 3]>,
    },
}

/// A link's `<visual>`.
#[derive(Debug, Clone, PartialEq)]
pub struct Visual {
    /// Pose in the link's frame.
    pub origin: Origin,
    /// The shape.
    pub geometry: Geometry,
}

/// A link of the base's subtree, where it sits on the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkInfo {
    /// The URDF name.
    pub name: String,
    /// Its frame, on the body it belongs to.
    pub attachment: Attachment,
    /// Its own mass (0 for a frame without inertial), kg.
    pub mass: f64,
    /// Its visuals.
    pub visuals: Vec<Visual>,
}

/// A robot described by a URDF, from base link to tool link: constant after
/// loading. The algorithms run on [`RobotModel::fixed`]'s plain copy.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// The file (or label) it came from, for messages.
    pub file: String,
    /// The URDF's robot name.
    pub name: String,
    /// The base link.
    pub base_link: String,
    /// The tool link.
    pub tool_link: String,
    /// True when the tool link was chosen by default (not given).
    pub tool_defaulted: bool,
    /// The tool point's offset in the tool link's frame.
    pub tool_offset: [f64; 3],
    /// The moving joints from base to tool.
    pub joints: Vec<JointInfo>,
    /// The bodies: 0 is the base (fixed), k the one joint k moves.
    pub bodies: Vec<BodyInfo>,
    /// Every link below the base, with where it sits.
    pub links: Vec<LinkInfo>,
    /// Joints off the chain, locked.
    pub locked: Vec<LockedJoint>,
    /// Fixed joints merged (on and off the chain).
    pub merged_fixed: Vec<String>,
    /// Links not below the base (ignored: fixed to the world).
    pub outside: Vec<String>,
    /// Every joint name of the URDF (for per-joint tables).
    pub urdf_joints: Vec<String>,
    consts: Vec<JointConst>,
    tool: Attachment,
}

/// A computation for a chain of any length, run by [`RobotModel::dispatch`]
/// with the model built for the chain's own N: the one place a runtime
/// joint count becomes a type.
pub trait WithJoints {
    /// What it gives.
    type Output;
    /// Run with the model for N joints.
    fn run<const N: usize>(self, model: FixedModel<N>) -> Self::Output;
}

impl RobotModel {
    /// Load a URDF file.
    pub fn from_file(path: &Path, opts: &LoadOptions) -> Result<RobotModel, DescriptionError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DescriptionError::Read {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        Self::from_urdf_str(&text, &file, opts)
    }

    /// Load a URDF from text; `file` names it in messages.
    ///
    /// ```
    /// use mbfc_dynamics::{LoadOptions, RobotModel};
    ///
    /// const PENDULUM: &str = r#"
    /// <robot name="pendulum">
    ///   <link name="base"/>
    ///   <link name="arm">
    ///     <inertial>
    ///       <origin xyz="0.5 0 0"/>
    ///       <mass value="2.0"/>
    ///       <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/>
    ///     </inertial>
    ///   </link>
    ///   <joint name="shoulder" type="revolute">
    ///     <parent link="base"/>
    ///     <child link="arm"/>
    ///     <axis xyz="0 1 0"/>
    ///     <limit effort="50" lower="-3" upper="3" velocity="5"/>
    ///   </joint>
    /// </robot>"#;
    /// let robot = RobotModel::from_urdf_str(PENDULUM, "pendulum.urdf", &LoadOptions::default())
    ///     .unwrap();
    /// assert_eq!(robot.dof(), 1);
    /// assert_eq!(robot.total_mass(), 2.0);
    /// assert!(robot.fixed::<2>().is_err(), "a one-joint chain is not a 2-joint one");
    ///
    /// // A broken description is refused, naming the file.
    /// let err = RobotModel::from_urdf_str("<robot", "bad.urdf", &LoadOptions::default())
    ///     .unwrap_err();
    /// assert!(err.to_string().contains("bad.urdf"), "{err}");
    /// ```
    pub fn from_urdf_str(
        text: &str,
        file: &str,
        opts: &LoadOptions,
    ) -> Result<RobotModel, DescriptionError> {
        let robot = match parse(text) {
            Ok(r) => r,
            Err(e) => return Err(localize(text, file, &e.to_string())),
        };
        build(&robot, file, opts)
    }

    /// The number of moving joints (1..=[`MAX_JOINTS`]).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The chain for a code path built for `N` joints; an error if the chain
    /// has another count.
    pub fn fixed<const N: usize>(&self) -> Result<FixedModel<N>, DescriptionError> {
        if self.dof() != N {
            return Err(DescriptionError::JointCount {
                file: self.file.clone(),
                expected: N,
                found: self.dof(),
            });
        }
        Ok(self.fixed_unchecked())
    }

    /// Copies min(N, dof) joints: only called with N == dof.
    fn fixed_unchecked<const N: usize>(&self) -> FixedModel<N> {
        let mut joints = [JointConst::ZERO; N];
        for (slot, c) in joints.iter_mut().zip(&self.consts) {
            *slot = *c;
        }
        FixedModel {
            joints,
            tool: self.tool,
            armature: SVector::zeros(),
            gravity: Vector3::new(0.0, 0.0, -9.81),
        }
    }

    /// Run `v` with the model built for this chain's N (1..=7).
    pub fn dispatch<V: WithJoints>(&self, v: V) -> V::Output {
        match self.dof() {
            1 => v.run(self.fixed_unchecked::<1>()),
            2 => v.run(self.fixed_unchecked::<2>()),
            3 => v.run(self.fixed_unchecked::<3>()),
            4 => v.run(self.fixed_unchecked::<4>()),
            5 => v.run(self.fixed_unchecked::<5>()),
            6 => v.run(self.fixed_unchecked::<6>()),
            // The loader refuses more than MAX_JOINTS = 7 and fewer than 1.
            _ => v.run(self.fixed_unchecked::<7>()),
        }
    }

    /// Check the names of a per-joint table (a config's drive table, say):
    /// each must be a joint of the chain. `table` names the table in the error.
    pub fn check_joint_names<'a>(
        &self,
        names: impl IntoIterator<Item = &'a str>,
        table: &str,
    ) -> Result<(), DescriptionError> {
        for name in names {
            if !self.urdf_joints.iter().any(|j| j == name) {
                return Err(DescriptionError::UnknownJoint {
                    file: self.file.clone(),
                    joint: name.to_string(),
                    table: table.to_string(),
                });
            }
            if self.joint_index(name).is_none() {
                return Err(DescriptionError::NotOnChain {
                    file: self.file.clone(),
                    joint: name.to_string(),
                    table: table.to_string(),
                });
            }
        }
        Ok(())
    }

    /// The chain index (0-based) of the joint with this URDF name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The pose `show` evaluates at: each joint at the middle of its
    /// position limits where both are finite, else 0.
    pub fn reference_pose(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| {
                let (lo, hi) = (j.limits.lower, j.limits.upper);
                if lo.is_finite() && hi.is_finite() {
                    0.5 * (lo + hi)
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Mass of the moving bodies (1..N), kg.
    pub fn moving_mass(&self) -> f64 {
        self.bodies.iter().skip(1).fold(0.0, |acc, b| acc + b.mass)
    }

    /// Mass of everything below the base, the base's own body included, kg.
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().fold(0.0, |acc, b| acc + b.mass)
    }
}

// ---------------------------------------------------------------------------
// Loading.

/// urdf-rs on `text`. A panic in the parser (none is known) becomes an
/// error too: a description must never take the process down.
fn parse(text: &str) -> Result<urdf_rs::Robot, ParseFailure> {
    match std::panic::catch_unwind(|| urdf_rs::read_from_string(text)) {
        Ok(Ok(r)) => Ok(r),
        Ok(Err(e)) => Err(ParseFailure::Urdf(e)),
        Err(_) => Err(ParseFailure::Panicked),
    }
}

/// What urdf-rs said of a text (localized by [`localize`] before a user sees it).
#[derive(Debug, thiserror::Error)]
enum ParseFailure {
    #[error(transparent)]
    Urdf(urdf_rs::UrdfError),
    #[error("the URDF parser failed on it")]
    Panicked,
}

/// A parse error, with the element it is in when one can be found.
fn localize(text: &str, file: &str, reason: &str) -> DescriptionError {
    let (root, elements) = scan::top_level(text);
    let open = root
        .map(|r| r.trim_end_matches('>').trim_end_matches('/').to_string() + ">")
        .unwrap_or_else(|| "<robot>".to_string());
    for el in elements
        .iter()
        .filter(|e| e.tag == "link" || e.tag == "joint")
    {
        let alone = format!("{open}{}</robot>", el.text);
        if let Err(e) = parse(&alone) {
            let name = el.name.unwrap_or("(no name)").to_string();
            // serde's "custom: " says nothing to a reader.
            let reason = e.to_string().trim_start_matches("custom: ").to_string();
            if el.tag == "joint" && reason.contains("unknown variant") {
                return DescriptionError::UnknownJointType {
                    file: file.to_string(),
                    joint: name,
                    reason,
                };
            }
            return DescriptionError::Parse {
                file: file.to_string(),
                element: format!("{} '{name}'", el.tag),
                reason,
            };
        }
    }
    DescriptionError::Parse {
        file: file.to_string(),
        element: "the document".to_string(),
        reason: format!(
            "not a URDF this parser reads (cut short, or not well-formed XML?): {}",
            reason.trim_start_matches("custom: ")
        ),
    }
}

/// A rigid transform (rotation, translation).
#[derive(Debug, Clone, Copy)]
struct Frame {
    rot: Matrix3<f64>,
    trans: Vector3<f64>,
}

impl Frame {
    const IDENTITY: Frame = Frame {
        rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        trans: Vector3::new(0.0, 0.0, 0.0),
    };

    fn of(o: &urdf_rs::Pose) -> Frame {
        Frame {
            rot: rpy_matrix(&o.rpy.0),
            trans: Vector3::from(o.xyz.0),
        }
    }

    fn then(&self, f: &Frame) -> Frame {
        Frame {
            rot: self.rot * f.rot,
            trans: self.trans + self.rot * f.trans,
        }
    }
}

fn check_finite(
    file: &str,
    element: &str,
    field: &str,
    values: &[f64],
) -> Result<(), DescriptionError> {
    match values.iter().find(|v| !v.is_finite()) {
        None => Ok(()),
        Some(v) => Err(DescriptionError::NotFinite {
            file: file.to_string(),
            element: element.to_string(),
            field: field.to_string(),
            value: v.to_string(),
        }),
    }
}

fn check_not_nan(
    file: &str,
    element: &str,
    field: &str,
    values: &[f64],
) -> Result<(), DescriptionError> {
    match values.iter().find(|v| v.is_nan()) {
        None => Ok(()),
        Some(v) => Err(DescriptionError::NotFinite {
            file: file.to_string(),
            element: element.to_string(),
            field: field.to_string(),
            value: v.to_string(),
        }),
    }
}

/// A link's inertial in its own frame: `None` for a massless frame.
struct LinkInertia {
    mass: f64,
    com: Vector3<f64>,
    /// About the centre of mass, in the link's frame.
    inertia: Matrix3<f64>,
}

/// Principal moments, ascending, of a finite symmetric 3×3 (scaled first, so
/// huge or tiny entries neither overflow nor stall the iteration).
fn principal_moments(i: &Matrix3<f64>) -> Option<[f64; 3]> {
    let scale = i.amax();
    if scale == 0.0 {
        return Some([0.0; 3]);
    }
    let e = (i / scale).try_symmetric_eigen(1e-15, 200)?;
    let mut m = [
        e.eigenvalues[0] * scale,
        e.eigenvalues[1] * scale,
        e.eigenvalues[2] * scale,
    ];
    m.sort_by(f64::total_cmp);
    Some(m)
}

fn link_inertia(file: &str, link: &urdf_rs::Link) -> Result<Option<LinkInertia>, DescriptionError> {
    let el = format!("link '{}'", link.name);
    let inl = &link.inertial;
    let t = &inl.inertia;
    check_finite(file, &el, "inertial origin xyz", &inl.origin.xyz.0)?;
    check_finite(file, &el, "inertial origin rpy", &inl.origin.rpy.0)?;
    check_finite(file, &el, "inertial mass", &[inl.mass.value])?;
    check_finite(
        file,
        &el,
        "inertia",
        &[t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz],
    )?;
    let local = Matrix3::new(
        t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
    );
    let m = inl.mass.value;
    if m == 0.0 && local.iter().all(|&x| x == 0.0) {
        // No <inertial>, or an explicit empty one: a massless frame.
        return Ok(None);
    }
    if m.is_nan() || m <= 0.0 {
        return Err(DescriptionError::NonPositiveMass {
            file: file.to_string(),
            link: link.name.clone(),
            mass: m,
        });
    }
    let Some(moments) = principal_moments(&local) else {
        return Err(DescriptionError::InertiaNotPositiveDefinite {
            file: file.to_string(),
            link: link.name.clone(),
            moments: [f64::NAN; 3],
        });
    };
    if moments[0].is_nan() || moments[0] <= 0.0 {
        return Err(DescriptionError::InertiaNotPositiveDefinite {
            file: file.to_string(),
            link: link.name.clone(),
            moments,
        });
    }
    // Rounding in published tensors: allow a relative 1e-9 of the largest moment.
    if moments[0] + moments[1] < moments[2] * (1.0 - 1e-9) {
        return Err(DescriptionError::InertiaTriangle {
            file: file.to_string(),
            link: link.name.clone(),
            moments,
        });
    }
    let r = rpy_matrix(&inl.origin.rpy.0);
    Ok(Some(LinkInertia {
        mass: m,
        com: Vector3::from(inl.origin.xyz.0),
        inertia: r * local * r.transpose(),
    }))
}

/// Per-joint checks that do not depend on the chain.
fn check_joint(file: &str, j: &urdf_rs::Joint) -> Result<(), DescriptionError> {
    let el = format!("joint '{}'", j.name);
    check_finite(file, &el, "origin xyz", &j.origin.xyz.0)?;
    check_finite(file, &el, "origin rpy", &j.origin.rpy.0)?;
    let l = &j.limit;
    // ±∞ is URDF 1.2's "no limit"; NaN is never a limit.
    check_not_nan(
        file,
        &el,
        "limit",
        &[l.lower, l.upper, l.effort, l.velocity],
    )?;
    if let Some(d) = &j.dynamics {
        check_finite(
            file,
            &el,
            "dynamics damping/friction",
            &[d.damping, d.friction],
        )?;
    }
    if let Some(m) = &j.mimic {
        check_finite(
            file,
            &el,
            "mimic multiplier/offset",
            &[m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0)],
        )?;
    }
    if JointKind::from_urdf(&j.joint_type).is_one_dof() {
        check_finite(file, &el, "axis", &j.axis.xyz.0)?;
        if Vector3::from(j.axis.xyz.0).norm() == 0.0 {
            return Err(DescriptionError::ZeroAxis {
                file: file.to_string(),
                joint: j.name.clone(),
            });
        }
    }
    Ok(())
}

fn unit_axis(j: &urdf_rs::Joint) -> Vector3<f64> {
    let a = Vector3::from(j.axis.xyz.0);
    let n = a.norm();
    // Keep an exact unit axis exact (normalising 1.0 is exact anyway).
    if n == 1.0 { a } else { a / n }
}

/// The transform a locked (off-chain) joint adds at position `q`.
fn joint_motion(kind: JointKind, axis: &Vector3<f64>, q: f64) -> Frame {
    match kind {
        JointKind::Revolute | JointKind::Continuous => {
            let r = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(*axis), q);
            Frame {
                rot: *r.matrix(),
                trans: Vector3::zeros(),
            }
        }
        JointKind::Prismatic => Frame {
            rot: Matrix3::identity(),
            trans: axis * q,
        },
        // Locked at their zero: the origin alone.
        _ => Frame::IDENTITY,
    }
}

fn build(
    robot: &urdf_rs::Robot,
    file: &str,
    opts: &LoadOptions,
) -> Result<RobotModel, DescriptionError> {
    let tree = link_tree(robot, file)?;
    check_acyclic(robot, file, &tree)?;
    for j in &robot.joints {
        check_joint(file, j)?;
    }
    let inertias = robot
        .links
        .iter()
        .map(|l| link_inertia(file, l))
        .collect::<Result<Vec<_>, _>>()?;

    let base = find_base(robot, file, opts, &tree)?;
    let below = subtree_below(robot, &tree, base);
    let (tool, tool_defaulted) = find_tool(robot, file, opts, &tree, &below, base)?;
    let chain = moving_chain(robot, file, &tree, base, tool)?;
    let chain_pos: HashMap<usize, usize> = chain.iter().enumerate().map(|(i, &j)| (j, i)).collect();
    let locked_at = locked_positions(file, opts, &tree, &chain_pos)?;
    check_finite(file, "tool offset", "xyz", &opts.tool_offset)?;

    let Placement {
        owner,
        frame,
        mut consts,
        joints,
        locked,
        merged_fixed,
    } = place_links(robot, file, &tree, &below.order, &chain_pos, &locked_at)?;
    let bodies = compose_bodies(robot, &joints, &below.order, &owner, &frame, &inertias);
    for (jc, b) in consts.iter_mut().zip(bodies.iter().skip(1)) {
        jc.mass = b.mass;
        jc.com = Vector3::from(b.com);
        jc.inertia = b.inertia;
    }

    // Every link's place, and the tool point.
    let links: Vec<LinkInfo> = below
        .order
        .iter()
        .map(|&l| LinkInfo {
            name: robot.links[l].name.clone(),
            attachment: Attachment {
                body: owner[l],
                rot: frame[l].rot,
                trans: frame[l].trans,
            },
            mass: inertias[l].as_ref().map_or(0.0, |i| i.mass),
            visuals: robot.links[l].visual.iter().map(visual).collect(),
        })
        .collect();
    let tf = &frame[tool];
    let tool_att = Attachment {
        body: owner[tool],
        rot: tf.rot,
        trans: tf.trans + tf.rot * Vector3::from(opts.tool_offset),
    };
    let outside = (0..robot.links.len())
        .filter(|k| !below.paths.contains_key(k))
        .map(|k| robot.links[k].name.clone())
        .collect();

    let model = RobotModel {
        file: file.to_string(),
        name: robot.name.clone(),
        base_link: robot.links[base].name.clone(),
        tool_link: robot.links[tool].name.clone(),
        tool_defaulted,
        tool_offset: opts.tool_offset,
        joints,
        bodies,
        links,
        locked,
        merged_fixed,
        outside,
        urdf_joints: robot.joints.iter().map(|j| j.name.clone()).collect(),
        consts,
        tool: tool_att,
    };
    model.dispatch(MassCheck(&model))?;
    Ok(model)
}

/// The URDF's links and joints as a tree, by index into `robot.links` and
/// `robot.joints`.
struct Tree<'r> {
    link_ix: HashMap<&'r str, usize>,
    joint_ix: HashMap<&'r str, usize>,
    /// Each link's parent joint (`None` for a root).
    parent_joint: Vec<Option<usize>>,
    /// Each link's child joints, in file order.
    children: Vec<Vec<usize>>,
}

impl Tree<'_> {
    /// The link a joint hangs from.
    fn parent_link(&self, robot: &urdf_rs::Robot, joint: usize) -> usize {
        self.link_ix[robot.joints[joint].parent.link.as_str()]
    }

    /// The link a joint moves.
    fn child_link(&self, robot: &urdf_rs::Robot, joint: usize) -> usize {
        self.link_ix[robot.joints[joint].child.link.as_str()]
    }
}

/// Names to indices, each unique.
fn unique_names<'r>(
    file: &str,
    kind: &'static str,
    names: impl Iterator<Item = &'r String>,
) -> Result<HashMap<&'r str, usize>, DescriptionError> {
    let mut ix: HashMap<&str, usize> = HashMap::new();
    for (k, name) in names.enumerate() {
        if ix.insert(name.as_str(), k).is_some() {
            return Err(DescriptionError::Duplicate {
                file: file.to_string(),
                kind,
                name: name.clone(),
            });
        }
    }
    Ok(ix)
}

/// The tree: names are unique, every joint's links exist, every link has at
/// most one parent.
fn link_tree<'r>(robot: &'r urdf_rs::Robot, file: &str) -> Result<Tree<'r>, DescriptionError> {
    let link_ix = unique_names(file, "link", robot.links.iter().map(|l| &l.name))?;
    let joint_ix = unique_names(file, "joint", robot.joints.iter().map(|j| &j.name))?;
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (k, j) in robot.joints.iter().enumerate() {
        let find = |name: &str, role: &'static str| {
            link_ix
                .get(name)
                .copied()
                .ok_or_else(|| DescriptionError::MissingLink {
                    file: file.to_string(),
                    joint: j.name.clone(),
                    role,
                    link: name.to_string(),
                })
        };
        let p = find(&j.parent.link, "parent")?;
        let c = find(&j.child.link, "child")?;
        if let Some(prev) = parent_joint[c] {
            return Err(DescriptionError::TwoParents {
                file: file.to_string(),
                link: j.child.link.clone(),
                first: robot.joints[prev].name.clone(),
                second: j.name.clone(),
            });
        }
        parent_joint[c] = Some(k);
        children[p].push(k);
    }
    Ok(Tree {
        link_ix,
        joint_ix,
        parent_joint,
        children,
    })
}

/// No loops: from every link, the way up ends at a root.
fn check_acyclic(robot: &urdf_rs::Robot, file: &str, tree: &Tree) -> Result<(), DescriptionError> {
    for start in 0..robot.links.len() {
        let mut at = start;
        let mut steps = 0;
        while let Some(j) = tree.parent_joint[at] {
            at = tree.parent_link(robot, j);
            steps += 1;
            if steps > robot.joints.len() {
                return Err(DescriptionError::Cycle {
                    file: file.to_string(),
                    link: robot.links[start].name.clone(),
                });
            }
        }
    }
    Ok(())
}

/// The base link: the one given, else the URDF's only root.
fn find_base(
    robot: &urdf_rs::Robot,
    file: &str,
    opts: &LoadOptions,
    tree: &Tree,
) -> Result<usize, DescriptionError> {
    if let Some(b) = &opts.base_link {
        return tree.link_ix.get(b.as_str()).copied().ok_or_else(|| {
            DescriptionError::UnknownLink {
                file: file.to_string(),
                role: "base",
                link: b.clone(),
            }
        });
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&k| tree.parent_joint[k].is_none())
        .collect();
    match roots.as_slice() {
        [r] => Ok(*r),
        [] => Err(DescriptionError::Parse {
            file: file.to_string(),
            element: "the document".into(),
            reason: "no <link>".into(),
        }),
        many => Err(DescriptionError::SeveralRoots {
            file: file.to_string(),
            roots: many
                .iter()
                .map(|&k| robot.links[k].name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

/// The path from the base to a link, as the default tool weighs it.
#[derive(Debug, Clone, Copy)]
struct PathStats {
    /// Moving (one-coordinate) joints on it.
    moving: usize,
    /// Joints on it.
    joints: usize,
    /// Only fixed and non-mimic moving joints: usable as a chain.
    usable: bool,
}

/// The links below the base.
struct Subtree {
    /// In depth-first order, the base first.
    order: Vec<usize>,
    /// The path to each of them.
    paths: HashMap<usize, PathStats>,
}

/// The subtree below the base, in depth-first order, with path statistics
/// for the default tool.
fn subtree_below(robot: &urdf_rs::Robot, tree: &Tree, base: usize) -> Subtree {
    let mut order: Vec<usize> = Vec::new();
    let mut paths: HashMap<usize, PathStats> = HashMap::new();
    let mut stack = vec![base];
    paths.insert(
        base,
        PathStats {
            moving: 0,
            joints: 0,
            usable: true,
        },
    );
    while let Some(l) = stack.pop() {
        order.push(l);
        let up = paths[&l];
        for &j in tree.children[l].iter().rev() {
            let jt = &robot.joints[j];
            let kind = JointKind::from_urdf(&jt.joint_type);
            let c = tree.child_link(robot, j);
            let moving = kind.is_one_dof();
            let usable = up.usable
                && !(moving && jt.mimic.is_some())
                && (moving || kind == JointKind::Fixed);
            paths.insert(
                c,
                PathStats {
                    moving: up.moving + usize::from(moving),
                    joints: up.joints + 1,
                    usable,
                },
            );
            stack.push(c);
        }
    }
    Subtree { order, paths }
}

/// The tool link, and whether it was chosen by default: the one given (it
/// must be below the base), else the end of the longest usable chain.
fn find_tool(
    robot: &urdf_rs::Robot,
    file: &str,
    opts: &LoadOptions,
    tree: &Tree,
    below: &Subtree,
    base: usize,
) -> Result<(usize, bool), DescriptionError> {
    let base_name = || robot.links[base].name.clone();
    if let Some(t) = &opts.tool_link {
        let k = *tree
            .link_ix
            .get(t.as_str())
            .ok_or_else(|| DescriptionError::UnknownLink {
                file: file.to_string(),
                role: "tool",
                link: t.clone(),
            })?;
        if !below.paths.contains_key(&k) {
            return Err(DescriptionError::ToolUnreachable {
                file: file.to_string(),
                base: base_name(),
                tool: t.clone(),
            });
        }
        return Ok((k, false));
    }
    // File order, so "ties go to the last" is a plain max_by_key.
    (0..robot.links.len())
        .filter_map(|k| below.paths.get(&k).map(|s| (k, *s)))
        .filter(|(_, s)| s.usable && (1..=MAX_JOINTS).contains(&s.moving))
        .max_by_key(|(_, s)| (s.moving, s.joints))
        .map(|(k, _)| (k, true))
        .ok_or_else(|| DescriptionError::NoDefaultTool {
            file: file.to_string(),
            base: base_name(),
        })
}

/// The moving joints from base to tool, in order: up from the tool to the
/// base, then checked (no mimic, no multi-coordinate joint, 1..=MAX_JOINTS).
fn moving_chain(
    robot: &urdf_rs::Robot,
    file: &str,
    tree: &Tree,
    base: usize,
    tool: usize,
) -> Result<Vec<usize>, DescriptionError> {
    let base_name = || robot.links[base].name.clone();
    let tool_name = || robot.links[tool].name.clone();
    let mut path = Vec::new();
    let mut at = tool;
    while at != base {
        let Some(j) = tree.parent_joint[at] else {
            return Err(DescriptionError::ToolUnreachable {
                file: file.to_string(),
                base: base_name(),
                tool: tool_name(),
            });
        };
        path.push(j);
        at = tree.parent_link(robot, j);
    }
    path.reverse();
    let mut chain: Vec<usize> = Vec::new();
    for &j in &path {
        let jt = &robot.joints[j];
        match JointKind::from_urdf(&jt.joint_type) {
            JointKind::Fixed => {}
            k if k.is_one_dof() => {
                if let Some(m) = &jt.mimic {
                    return Err(DescriptionError::MimicOnChain {
                        file: file.to_string(),
                        joint: jt.name.clone(),
                        of: m.joint.clone(),
                    });
                }
                chain.push(j);
            }
            other => {
                return Err(DescriptionError::UnsupportedJoint {
                    file: file.to_string(),
                    joint: jt.name.clone(),
                    kind: other.name().to_string(),
                });
            }
        }
    }
    if chain.is_empty() {
        return Err(DescriptionError::NoMovingJoints {
            file: file.to_string(),
            base: base_name(),
            tool: tool_name(),
        });
    }
    if chain.len() > MAX_JOINTS {
        return Err(DescriptionError::TooManyJoints {
            file: file.to_string(),
            base: base_name(),
            tool: tool_name(),
            count: chain.len(),
            joints: chain
                .iter()
                .map(|&j| robot.joints[j].name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    Ok(chain)
}

/// The positions given for joints off the chain, by name, checked.
fn locked_positions<'o>(
    file: &str,
    opts: &'o LoadOptions,
    tree: &Tree,
    chain_pos: &HashMap<usize, usize>,
) -> Result<HashMap<&'o str, f64>, DescriptionError> {
    let mut locked_at: HashMap<&str, f64> = HashMap::new();
    for (name, q) in &opts.locked {
        let Some(&j) = tree.joint_ix.get(name.as_str()) else {
            return Err(DescriptionError::UnknownJoint {
                file: file.to_string(),
                joint: name.clone(),
                table: "the locked joints".into(),
            });
        };
        if chain_pos.contains_key(&j) {
            return Err(DescriptionError::LockedOnChain {
                file: file.to_string(),
                joint: name.clone(),
            });
        }
        check_finite(file, &format!("joint '{name}'"), "locked position", &[*q])?;
        locked_at.insert(name.as_str(), *q);
    }
    Ok(locked_at)
}

/// Where the links below the base sit: each one's owner body and its pose in
/// that body's joint frame; with what the walk found on the way.
struct Placement {
    /// Each link's body (0 = base), by link index.
    owner: Vec<usize>,
    /// Each link's pose in its body's joint frame, by link index.
    frame: Vec<Frame>,
    /// The chain's joints (their bodies' inertia still zero).
    consts: Vec<JointConst>,
    joints: Vec<JointInfo>,
    locked: Vec<LockedJoint>,
    merged_fixed: Vec<String>,
}

/// Walk the subtree in `order`: a chain joint starts a body, any other joint
/// (locked at its position or fixed) merges its child into its parent's.
fn place_links(
    robot: &urdf_rs::Robot,
    file: &str,
    tree: &Tree,
    order: &[usize],
    chain_pos: &HashMap<usize, usize>,
    locked_at: &HashMap<&str, f64>,
) -> Result<Placement, DescriptionError> {
    let n = chain_pos.len();
    let mut p = Placement {
        owner: vec![0; robot.links.len()],
        frame: vec![Frame::IDENTITY; robot.links.len()],
        consts: vec![JointConst::ZERO; n],
        joints: Vec::with_capacity(n),
        locked: Vec::new(),
        merged_fixed: Vec::new(),
    };
    let mut joints_info = Vec::with_capacity(n);
    for &l in order {
        for &j in &tree.children[l] {
            let jt = &robot.joints[j];
            let c = tree.child_link(robot, j);
            let kind = JointKind::from_urdf(&jt.joint_type);
            let at_joint = p.frame[l].then(&Frame::of(&jt.origin));
            if let Some(&i) = chain_pos.get(&j) {
                let axis = unit_axis(jt);
                let ra = z_to(&axis);
                p.consts[i] = JointConst {
                    rot: at_joint.rot * ra,
                    trans: at_joint.trans,
                    motion: if kind == JointKind::Prismatic {
                        Motion1::Prismatic
                    } else {
                        Motion1::Revolute
                    },
                    ..JointConst::ZERO
                };
                p.owner[c] = i + 1;
                // The child link's frame is the joint frame turned back by ra.
                p.frame[c] = Frame {
                    rot: ra.transpose(),
                    trans: Vector3::zeros(),
                };
                joints_info.push((i, chain_joint_info(jt, kind, &axis)));
                check_limits(file, jt, kind)?;
            } else {
                let q = locked_at.get(jt.name.as_str()).copied().unwrap_or(0.0);
                let motion = if kind.is_one_dof() {
                    joint_motion(kind, &unit_axis(jt), q)
                } else {
                    Frame::IDENTITY
                };
                p.owner[c] = p.owner[l];
                p.frame[c] = at_joint.then(&motion);
                if kind == JointKind::Fixed {
                    p.merged_fixed.push(jt.name.clone());
                } else {
                    p.locked.push(LockedJoint {
                        name: jt.name.clone(),
                        kind,
                        position: if kind.is_one_dof() { q } else { 0.0 },
                        body: p.owner[l],
                        mimics: jt.mimic.as_ref().map(|m| m.joint.clone()),
                    });
                }
            }
        }
    }
    joints_info.sort_by_key(|(i, _)| *i);
    p.joints = joints_info.into_iter().map(|(_, j)| j).collect();
    Ok(p)
}

/// A chain joint as the URDF gives it (a continuous joint's limits ±∞).
fn chain_joint_info(jt: &urdf_rs::Joint, kind: JointKind, axis: &Vector3<f64>) -> JointInfo {
    let l = &jt.limit;
    let continuous = kind == JointKind::Continuous;
    JointInfo {
        name: jt.name.clone(),
        kind,
        axis: (*axis).into(),
        origin: Origin {
            xyz: jt.origin.xyz.0,
            rpy: jt.origin.rpy.0,
        },
        parent: jt.parent.link.clone(),
        child: jt.child.link.clone(),
        limits: Limits {
            lower: if continuous {
                f64::NEG_INFINITY
            } else {
                l.lower
            },
            upper: if continuous { f64::INFINITY } else { l.upper },
            effort: l.effort,
            velocity: l.velocity,
        },
        damping: jt.dynamics.as_ref().map_or(0.0, |d| d.damping),
        friction: jt.dynamics.as_ref().map_or(0.0, |d| d.friction),
    }
}

/// A chain joint's position limits are in order (a continuous joint has none).
fn check_limits(file: &str, jt: &urdf_rs::Joint, kind: JointKind) -> Result<(), DescriptionError> {
    let l = &jt.limit;
    if kind != JointKind::Continuous && l.lower > l.upper {
        return Err(DescriptionError::BadLimits {
            file: file.to_string(),
            joint: jt.name.clone(),
            lower: l.lower,
            upper: l.upper,
        });
    }
    Ok(())
}

/// The bodies: the inertials of their links, in the body's joint frame.
fn compose_bodies(
    robot: &urdf_rs::Robot,
    joints: &[JointInfo],
    order: &[usize],
    owner: &[usize],
    frame: &[Frame],
    inertias: &[Option<LinkInertia>],
) -> Vec<BodyInfo> {
    let n = joints.len();
    let mut bodies: Vec<BodyInfo> = (0..=n)
        .map(|k| BodyInfo {
            joint: (k > 0).then(|| joints[k - 1].name.clone()),
            links: Vec::new(),
            mass: 0.0,
            com: [0.0; 3],
            inertia: Matrix3::zeros(),
        })
        .collect();
    let mut parts: Vec<Vec<Part>> = vec![Vec::new(); n + 1];
    for &l in order {
        let b = owner[l];
        bodies[b].links.push(robot.links[l].name.clone());
        if let Some(li) = &inertias[l] {
            let f = &frame[l];
            let c = f.trans + f.rot * li.com;
            let i = f.rot * li.inertia * f.rot.transpose();
            parts[b].push((li.mass, c, i));
        }
    }
    for (body, p) in bodies.iter_mut().zip(&parts) {
        let (m, com, ic) = combine_parts(p);
        body.mass = m;
        body.com = com.into();
        body.inertia = ic;
    }
    bodies
}

/// A body's mass, centre of mass and inertia about it, from its links'
/// parts. Pass 1: mass and first moment; pass 2: inertia about the body's
/// centre of mass (a body of one link keeps its tensor exactly).
fn combine_parts(p: &[Part]) -> (f64, Vector3<f64>, Matrix3<f64>) {
    // From +0.0: an empty f64 sum is −0.0.
    let m: f64 = p.iter().fold(0.0, |acc, x| acc + x.0);
    let com = if m > 0.0 {
        p.iter().fold(Vector3::zeros(), |acc, x| acc + x.1 * x.0) / m
    } else {
        Vector3::zeros()
    };
    let com = if p.len() == 1 { p[0].1 } else { com };
    let mut ic = Matrix3::zeros();
    for (mk, ck, ik) in p {
        let d = ck - com;
        ic += ik + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * *mk;
    }
    (m, com, ic)
}

/// One link's share of a body: mass, centre of mass and inertia about it
/// (the body's frame).
type Part = (f64, Vector3<f64>, Matrix3<f64>);

fn visual(v: &urdf_rs::Visual) -> Visual {
    let geometry = match &v.geometry {
        urdf_rs::Geometry::Box { size } => Geometry::Box { size: size.0 },
        urdf_rs::Geometry::Cylinder { radius, length } => Geometry::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Geometry::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius: *radius },
        urdf_rs::Geometry::Mesh { filename, scale } => Geometry::Mesh {
            filename: filename.clone(),
            scale: scale.map(|s| s.0),
        },
    };
    Visual {
        origin: Origin {
            xyz: v.origin.xyz.0,
            rpy: v.origin.rpy.0,
        },
        geometry,
    }
}

/// M(q) at the reference pose must factor: a pivot that is not positive
/// names the joint whose bodies add no inertia of their own.
struct MassCheck<'a>(&'a RobotModel);

impl WithJoints for MassCheck<'_> {
    type Output = Result<(), DescriptionError>;
    fn run<const N: usize>(self, model: FixedModel<N>) -> Self::Output {
        let pose = self.0.reference_pose();
        let q = SVector::<f64, N>::from_fn(|i, _| pose.get(i).copied().unwrap_or(0.0));
        let mut d = Data::new();
        model.kinematics(&mut d, &q);
        model.crba(&mut d);
        // Cholesky by hand, to know which pivot fails.
        let mut l = d.mass;
        let scale = d.mass.diagonal().amax();
        for k in 0..N {
            let mut p = l[(k, k)];
            for m in 0..k {
                p -= l[(k, m)] * l[(k, m)];
            }
            // Relative to the largest diagonal: rounding of a truly singular M.
            if !p.is_finite() || !scale.is_finite() {
                return Err(DescriptionError::MassNotFinite {
                    file: self.0.file.clone(),
                    joint: self.0.joints[k].name.clone(),
                });
            }
            if p <= scale * 1e-14 {
                return Err(DescriptionError::Massless {
                    file: self.0.file.clone(),
                    joint: self.0.joints[k].name.clone(),
                });
            }
            let p = p.sqrt();
            l[(k, k)] = p;
            for r in k + 1..N {
                let mut s = l[(r, k)];
                for m in 0..k {
                    s -= l[(r, m)] * l[(k, m)];
                }
                l[(r, k)] = s / p;
            }
        }
        Ok(())
    }
}
