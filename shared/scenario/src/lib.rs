//! The paper's system assembled from a [`Config`]: the controllers by name,
//! the master's motion profiles, the plant, the offline experiments, and the
//! force-tracking figures computed from any trace (offline or logged).

#![deny(missing_docs)]

pub mod controllers;
pub mod experiment;
pub mod figures;
pub mod master;
pub mod network;
pub mod plant;
pub mod robot;
pub mod slave;
pub mod sweep;
pub mod teleop;

pub use controllers::ArmController;
pub use experiment::{
    OneDofResult, Trace, TraceSample, run_passivity_1dof, run_push, run_with_desired_force,
};
pub use figures::{
    ChannelAccumulator, ChannelFigures, OnlineChannelFigures, PortReport, TrackingAccumulator,
    TrackingFigures, WallGeometry,
};
pub use master::PaperProfile;
pub use slave::{ExperimentError, Payload};
pub use sweep::{ROUND_TRIPS_MS, SweepRow, delay_sweep, sweep_config, sweep_run};
pub use teleop::{ChannelSample, run_telerobotic};

pub use mbfc_config::{Config, ControllerKind};
