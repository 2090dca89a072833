//! Helpers of the crate's tests: the shipped descriptions and a seeded
//! generator (no dependency for a few random numbers).
#![allow(dead_code)]

use mbfc_dynamics::{LoadOptions, RobotModel};
use std::path::PathBuf;

pub mod mutate;
pub use mutate::Rng;

/// `config/robots/NAME` of the workspace.
pub fn robot_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/robots")
        .join(name)
}

/// A shipped description with base and tool named.
pub fn load(name: &str, tool: &str) -> RobotModel {
    let opts = LoadOptions {
        tool_link: Some(tool.to_string()),
        ..LoadOptions::default()
    };
    RobotModel::from_file(&robot_path(name), &opts).unwrap_or_else(|e| panic!("{e}"))
}

pub fn panda() -> RobotModel {
    load("panda.urdf", "panda_hand_tcp")
}

pub fn ur5() -> RobotModel {
    load("ur5_robot.urdf", "tool0")
}

pub fn planar2() -> RobotModel {
    load("planar2.urdf", "tool")
}

/// A random pose within the joint limits (continuous: [−π, π]).
pub fn random_q(model: &RobotModel, rng: &mut Rng) -> Vec<f64> {
    model
        .joints
        .iter()
        .map(|j| {
            let (lo, hi) = (j.limits.lower, j.limits.upper);
            if lo.is_finite() && hi.is_finite() {
                rng.range(lo, hi)
            } else {
                rng.range(-std::f64::consts::PI, std::f64::consts::PI)
            }
        })
        .collect()
}
