//! Plant simulators, deterministic for a given seed.
//!
//! [`ArmPlant`] is the geared 2-DOF arm of PLANT.md; [`MassSpring1Dof`] the
//! frictionless 1-DOF plant for passivity studies. Both run semi-implicit
//! Euler substeps with the commanded force held over each control tick, and
//! keep the energy audit `D(t) = ∫ (Fd − Fe)·ẋ dt − ½ q̇ᵀ M q̇`.

#![deny(missing_docs)]

pub mod arm;
pub mod audit;
pub mod chain;
pub mod hand;
pub mod one_dof;
pub mod rng;

pub use arm::{ArmPlant, ArmPlantParams, ArmSensors, ArmTruth, FrictionParams, SensorParams, Wall};
pub use audit::EnergyAudit;
pub use chain::{
    ChainModel, ChainPlant, ChainPlantParams, ChainSensors, ChainTruth, Integrator, JointParams,
    Plane, StopParams,
};
pub use hand::{HandParams, OperatorHand};
pub use one_dof::{MassSpring1Dof, MassSpringParams, OneDofSensors};
pub use rng::NoiseRng;
