//! Helpers of the crate's tests: the shipped descriptions and a seeded
//! generator (no dependency for a few random numbers).
#![allow(dead_code)]

use mbfc_dynamics::{LoadOptions, RobotModel};
use std::path::PathBuf;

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

/// SplitMix64.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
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
