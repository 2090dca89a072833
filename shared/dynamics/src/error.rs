//! Why a description does not load: each names the file, the element (link
//! or joint) and what is wrong with it.

use crate::MAX_JOINTS;

/// A number as a person reads it: plain in the usual range, else in
/// exponent form (a fuzzed 1e300 should not print 300 digits).
fn num(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) || !x.is_finite() {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

fn fmt_moments(m: &[f64; 3]) -> String {
    format!("{} {} {}", num(m[0]), num(m[1]), num(m[2]))
}

/// A robot description that cannot be used, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptionError {
    /// The file cannot be read.
    #[error("{file}: cannot read it: {reason}")]
    Read {
        /// The file.
        file: String,
        /// The operating system's reason.
        reason: String,
    },
    /// The XML is not a URDF the parser reads (missing attribute, bad number, …).
    #[error("{file}: {element}: {reason}")]
    Parse {
        /// The file.
        file: String,
        /// `link 'NAME'`, `joint 'NAME'` or `the document`.
        element: String,
        /// The parser's words.
        reason: String,
    },
    /// A joint type URDF does not have.
    #[error("{file}: joint '{joint}': unknown joint type ({reason})")]
    UnknownJointType {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
        /// The parser's words (they list the known types).
        reason: String,
    },
    /// A number that is NaN or infinite where only a finite one makes sense.
    #[error("{file}: {element}: {field} is {value}, not a finite number")]
    NotFinite {
        /// The file.
        file: String,
        /// `link 'NAME'`, `joint 'NAME'` or `tool offset`.
        element: String,
        /// Which number (e.g. `inertial mass`, `origin xyz`).
        field: String,
        /// What it is.
        value: String,
    },
    /// An inertial whose mass is not positive.
    #[error(
        "{file}: link '{link}': inertial mass {} is not positive (a link without <inertial>, or with mass 0 and a zero inertia, is a massless frame; any other inertial needs a positive mass)", num(*.mass)
    )]
    NonPositiveMass {
        /// The file.
        file: String,
        /// The link.
        link: String,
        /// Its mass.
        mass: f64,
    },
    /// An inertia tensor with a principal moment ≤ 0.
    #[error(
        "{file}: link '{link}': inertia tensor is not positive definite (principal moments {})", fmt_moments(.moments)
    )]
    InertiaNotPositiveDefinite {
        /// The file.
        file: String,
        /// The link.
        link: String,
        /// Its principal moments, ascending.
        moments: [f64; 3],
    },
    /// An inertia tensor no rigid body has: the two smaller principal moments
    /// sum to less than the largest.
    #[error(
        "{file}: link '{link}': inertia tensor breaks the triangle inequality: principal moments {} + {} < {}", num(.moments[0]), num(.moments[1]), num(.moments[2])
    )]
    InertiaTriangle {
        /// The file.
        file: String,
        /// The link.
        link: String,
        /// Its principal moments, ascending.
        moments: [f64; 3],
    },
    /// Two links or two joints with one name.
    #[error("{file}: two {kind}s are named '{name}'")]
    Duplicate {
        /// The file.
        file: String,
        /// `link` or `joint`.
        kind: &'static str,
        /// The name.
        name: String,
    },
    /// A joint names a link the URDF does not have.
    #[error("{file}: joint '{joint}': its {role} link '{link}' is not in the URDF")]
    MissingLink {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
        /// `parent` or `child`.
        role: &'static str,
        /// The link named.
        link: String,
    },
    /// A link that is the child of two joints: two chains from the base
    /// would reach it (a URDF must be a tree).
    #[error(
        "{file}: link '{link}' is the child of two joints, '{first}' and '{second}': a URDF is a tree, and this would give two chains from the base to it"
    )]
    TwoParents {
        /// The file.
        file: String,
        /// The link.
        link: String,
        /// One joint.
        first: String,
        /// The other.
        second: String,
    },
    /// Joints that lead back to where they started.
    #[error("{file}: link '{link}': its joints form a loop (a URDF must be a tree)")]
    Cycle {
        /// The file.
        file: String,
        /// A link on the loop.
        link: String,
    },
    /// No base given and the tree has several roots.
    #[error("{file}: several links have no parent ({roots}); name the base link")]
    SeveralRoots {
        /// The file.
        file: String,
        /// The roots, comma-separated.
        roots: String,
    },
    /// The base or tool link named is not in the URDF.
    #[error("{file}: {role} link '{link}' is not in the URDF")]
    UnknownLink {
        /// The file.
        file: String,
        /// `base` or `tool`.
        role: &'static str,
        /// The link named.
        link: String,
    },
    /// The tool link is not below the base link.
    #[error(
        "{file}: tool link '{tool}' is not reachable from base link '{base}' (it is not below it in the URDF's tree)"
    )]
    ToolUnreachable {
        /// The file.
        file: String,
        /// The base link.
        base: String,
        /// The tool link.
        tool: String,
    },
    /// No moving joint between base and tool.
    #[error("{file}: no moving joint between base link '{base}' and tool link '{tool}'")]
    NoMovingJoints {
        /// The file.
        file: String,
        /// The base link.
        base: String,
        /// The tool link.
        tool: String,
    },
    /// More than [`MAX_JOINTS`] moving joints on the chain.
    #[error(
        "{file}: the chain from '{base}' to '{tool}' has {count} moving joints ({joints}); at most MAX_JOINTS = {max} are supported",
        max = MAX_JOINTS
    )]
    TooManyJoints {
        /// The file.
        file: String,
        /// The base link.
        base: String,
        /// The tool link.
        tool: String,
        /// How many.
        count: usize,
        /// Their names, comma-separated.
        joints: String,
    },
    /// A floating, planar or spherical joint on the chain.
    #[error(
        "{file}: joint '{joint}': type '{kind}' is not supported on the chain from base to tool (only revolute, continuous and prismatic, and fixed ones merged)"
    )]
    UnsupportedJoint {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A mimic joint on the chain (its motion is not its own).
    #[error(
        "{file}: joint '{joint}' is on the chain and mimics '{of}': a mimic joint is supported only off the chain (locked)"
    )]
    MimicOnChain {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
        /// The joint it mimics.
        of: String,
    },
    /// A per-joint table names a joint the URDF does not have.
    #[error("{file}: joint '{joint}' (in {table}) is not in the URDF")]
    UnknownJoint {
        /// The file.
        file: String,
        /// The name given.
        joint: String,
        /// Which table named it.
        table: String,
    },
    /// A per-joint table names a joint that is not on the chain.
    #[error("{file}: joint '{joint}' (in {table}) is not on the chain from base to tool")]
    NotOnChain {
        /// The file.
        file: String,
        /// The name given.
        joint: String,
        /// Which table named it.
        table: String,
    },
    /// A joint given a locked position is on the chain.
    #[error("{file}: joint '{joint}' is on the chain from base to tool, so it cannot be locked")]
    LockedOnChain {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
    },
    /// A moving joint whose axis has no direction.
    #[error("{file}: joint '{joint}': axis is the zero vector")]
    ZeroAxis {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
    },
    /// A joint whose lower limit is above its upper one.
    #[error("{file}: joint '{joint}': lower limit {} is above the upper limit {}", num(*.lower), num(*.upper))]
    BadLimits {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
        /// The lower limit.
        lower: f64,
        /// The upper limit.
        upper: f64,
    },
    /// The mass matrix is singular at the reference pose: the bodies after
    /// this joint add no inertia the joints before it do not already have.
    #[error(
        "{file}: joint '{joint}' moves no mass of its own: the bodies after it are massless (or move only as the joints before it move them), so M(q) is singular at the reference pose"
    )]
    Massless {
        /// The file.
        file: String,
        /// The joint.
        joint: String,
    },
    /// M(q) overflows at the reference pose: a number in the description is
    /// too large for the dynamics.
    #[error(
        "{file}: joint '{joint}': M(q) is not finite at the reference pose (a mass, inertia or length in the description is too large)"
    )]
    MassNotFinite {
        /// The file.
        file: String,
        /// The first joint whose row of M is not finite.
        joint: String,
    },
    /// A code path built for one joint count asked for a model of another.
    #[error("{file}: the chain has {found} moving joints, this code path is built for {expected}")]
    JointCount {
        /// The file.
        file: String,
        /// What the code path is built for.
        expected: usize,
        /// What the chain has.
        found: usize,
    },
    /// No tool link given and no link qualifies as the default one.
    #[error(
        "{file}: no tool link given, and no link below '{base}' ends a chain of 1 to {max} moving joints without a mimic or unsupported joint; name the tool link",
        max = MAX_JOINTS
    )]
    NoDefaultTool {
        /// The file.
        file: String,
        /// The base link.
        base: String,
    },
}
