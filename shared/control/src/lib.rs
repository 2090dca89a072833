//! Pure math for model-based force control (Bailey-Van Kuren / the paper in
//! `shared/seeds`): arm dynamics, reference models, the force controllers,
//! position–position teleoperation coupling, passivity tools, and time-domain
//! passivity control of a delayed channel between two sites.
//!
//! Everything here works on fixed-size nalgebra types. `step` functions do
//! not allocate, perform I/O or panic on finite input, so the servo can call
//! them from its real-time thread.

#![deny(missing_docs)]

pub mod controller;
pub mod dynamics;
pub mod model;
pub mod one_dof;
pub mod passivity;
pub mod tdpa;
pub mod teleop;

pub use controller::{
    ForceController, ForceInput, ForceOutput, ModelBasedController, NullSpacePosture, PostureSite,
    ProportionalController,
};
pub use dynamics::{
    ArmDynamics, ArmTerms, IkError, JointAngles, PlanarArm2, PlanarArmParams, PlanarTerms,
};
pub use model::{MatchedModel, PointMassModel, ReferenceModel, null_space_projector};
pub use one_dof::{ModelBased1Dof, OneDofInput, OneDofOutput};
pub use passivity::{PassivityObserver, PortAlignment};
pub use tdpa::{
    AdmittancePc, ClaimRefusal, CouplingPort, CouplingPortParams, EnergyClaims, ForcePort,
    ForcePortParams, ForceSample, ImpedancePc, MotionSample, PortEnergy, PortPlacement,
};
pub use teleop::PositionCoupling;

pub use nalgebra::{Matrix2, SMatrix, SVector, Vector2, Vector3};
