//! Robots as descriptions: a URDF loaded once at start-up into an immutable
//! [`RobotModel`], and fixed-size rigid-body dynamics of its serial chain.
//!
//! Pinocchio's split: the model is constant ([`RobotModel`], and its plain
//! copy [`FixedModel<N>`] for a code path built for N joints), the per-cycle
//! buffers are preallocated beside it ([`Data<N>`]), the algorithms are
//! functions over both ([`FixedModel::compute_all`], [`FixedModel::rnea`], …).
//! The algorithms do not allocate, lock or panic; N is a type (1..=7),
//! chosen once with [`RobotModel::fixed`] or [`RobotModel::dispatch`].
//!
//! Loading (see [`LoadOptions`]):
//! - the chain is the path from the base link to the tool link; its
//!   `revolute`, `continuous` and `prismatic` joints move, its `fixed` ones
//!   are merged into the body before them; `floating`, `planar` (and
//!   urdf-rs's `spherical`) and `mimic` joints on it are refused, naming the joint;
//! - every other joint is off the chain: locked at 0 or at the position
//!   given (a mimic joint is locked as given, its relation not followed),
//!   its child merged into the body it hangs from; [`RobotModel::locked`]
//!   lists them;
//! - a URDF is a tree: a link that is the child of two joints is refused
//!   (that is the only way two chains from the base could reach the tool),
//!   and so is a loop of joints; the tool must be below the base;
//! - a link without `<inertial>`, or with mass 0 and a zero tensor, is a
//!   massless frame (a "world" link, a tool frame, an intermediate link of a
//!   wrist); any other inertial needs a positive mass and a positive
//!   definite tensor that satisfies the triangle inequality. A joint whose
//!   outboard bodies are all massless would make M(q) singular: refused,
//!   checked at the reference pose ([`RobotModel::reference_pose`]);
//! - meshes are never opened (the dynamics need only the inertials); each
//!   link's visuals are kept as written, for a view.

#![deny(missing_docs)]

mod arm;
mod error;
mod fixed;
mod model;
mod planar;
mod scan;
pub mod sim;
pub mod spatial;

pub use arm::{ArmDynamicsExt, TaskArm, tool_position};
pub use error::DescriptionError;
pub use fixed::{Attachment, Data, FixedModel, JointConst, Motion1};
pub use model::{
    BodyInfo, Geometry, JointInfo, JointKind, Limits, LinkInfo, LoadOptions, LockedJoint, Origin,
    RobotModel, Visual, WithJoints,
};

/// The linear algebra of the API (nalgebra 0.35), for users without their own dependency on it.
pub use nalgebra;

/// The most moving joints a chain may have.
pub const MAX_JOINTS: usize = 7;
