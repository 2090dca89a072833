//! Typed mbfc configuration, validated at load so the inside never re-checks.
//!
//! A configuration is layers merged by key: the built-in defaults
//! (`config/sim.toml`, see [`defaults`]), then each file given (a file may
//! say `extends = "base.toml"`, relative to itself, and holds only what
//! differs), then each `--set section.key=value`. Each layer is TOML with
//! unknown fields refused, checked alone, so an error names the layer it
//! stands in. Every value is range-checked at load ([`check`]).
//! [`Loader`] is the one entry point; [`Layered`] says where each value
//! came from (`mbfc config show`).

#![deny(missing_docs)]

mod bridge;
mod can;
pub mod check;
pub mod defaults;
mod error;
mod faults;
mod layers;
mod logger;
mod model;
mod network;
mod overrides;
pub mod robot;
mod system;
pub mod validate;

pub use faults::FaultsConfig;
pub use system::{RunConfig, SupervisorConfig};

pub use bridge::{
    BridgeConfig, BridgeRole, Endpoint, EndpointError, Transport, UNIX_SOCKET_PATH_MAX,
};
pub use can::*;
pub use error::ConfigError;
pub use layers::{Layered, Origin};
pub use logger::*;
pub use model::*;
pub use network::{CouplingSite, HandModel, MAX_DELAY_MS, NetworkConfig, TdpaPort};
pub use overrides::apply_override;
pub use robot::{JointDrive, JointDriveConfig, NotPlanar, RobotConfig, TaskKind};

pub mod cli;

use std::path::{Path, PathBuf};

/// Builder for loading a configuration: files, overrides, passivity policy.
///
/// ```
/// use mbfc_config::Loader;
///
/// // The built-in defaults alone (`config/sim.toml`).
/// let defaults = Loader::new().load().unwrap();
/// assert_eq!(defaults.control.kv, 30.0);
///
/// // A file holds only what differs; a `--set` applies after the files.
/// let dir = std::env::temp_dir().join(format!("mbfc-config-doctest-{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let file = dir.join("gentle.toml");
/// std::fs::write(&file, "[control]\nkv = 20.0\npoint_mass_kg = 6.0\n").unwrap();
/// let (config, layered) = Loader::new()
///     .file(&file)
///     .overrides(["control.kv=15"])
///     .load_layered()
///     .unwrap();
/// assert_eq!(config.control.kv, 15.0, "the --set wins over the file");
/// assert_eq!(config.control.point_mass_kg, 6.0, "the file over the defaults");
/// assert_eq!(config.control.matched_eps, defaults.control.matched_eps);
/// // Where each value came from.
/// assert_eq!(layered.source("control.kv").as_deref(), Some("--set control.kv=15"));
/// assert!(layered.source("control.point_mass_kg").unwrap().ends_with("gentle.toml:3"));
/// assert!(layered.source("control.matched_eps").unwrap().starts_with("built-in"));
///
/// // An unknown key is refused, naming the layer it stands in.
/// let err = Loader::new().overrides(["control.kvv=15"]).load().unwrap_err();
/// assert!(err.to_string().contains("control.kvv"), "{err}");
/// std::fs::remove_dir_all(&dir).unwrap();
/// ```
#[derive(Debug, Clone, Default)]
pub struct Loader {
    files: Vec<PathBuf>,
    overrides: Vec<String>,
    allow_nonpassive: bool,
}

impl Loader {
    /// Nothing but the built-in defaults, passivity checked.
    pub fn new() -> Self {
        Self::default()
    }

    /// Layer this TOML file (and what it extends) over what is there;
    /// files apply in the order given. Without any, the defaults are used.
    pub fn file(mut self, path: impl AsRef<Path>) -> Self {
        self.files.push(path.as_ref().to_path_buf());
        self
    }

    /// `file` for each of `paths`, in order.
    pub fn files<I, P>(mut self, paths: I) -> Self
    where
        I: IntoIterator<Item = P>,
        P: AsRef<Path>,
    {
        self.files
            .extend(paths.into_iter().map(|p| p.as_ref().to_path_buf()));
        self
    }

    /// `section.key=value` overrides, applied in order after the files.
    pub fn overrides<I, S>(mut self, overrides: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.overrides.extend(overrides.into_iter().map(Into::into));
        self
    }

    /// Accept reference models that are not passive over the configured path.
    pub fn allow_nonpassive(mut self, allow: bool) -> Self {
        self.allow_nonpassive = allow;
        self
    }

    /// The validated configuration.
    pub fn load(&self) -> Result<Config, ConfigError> {
        self.load_layered().map(|(config, _)| config)
    }

    /// The validated configuration and its layers (where each value came from).
    pub fn load_layered(&self) -> Result<(Config, Layered), ConfigError> {
        let layered = Layered::load(&self.files, &self.overrides)?;
        let mut config = layered.config()?;
        let named = |mut e: ConfigError| {
            if let ConfigError::Invalid { field, origin, .. } = &mut e {
                *origin = layered.origin_of(field);
            }
            e
        };
        robot::resolve(&mut config, &layered.base_of("robot.urdf")).map_err(named)?;
        validate::validate(&config, self.allow_nonpassive).map_err(named)?;
        Ok((config, layered))
    }
}

impl Config {
    /// Two sites (this site has a bridge) with the coupling at the slave
    /// site: the master sends its motion, the servo couples to it in its own
    /// cycle with its port's passivity controller, and the force comes back.
    /// One PC, or `network.coupling = "master-site"`: the master sends Fd.
    pub fn coupling_at_servo(&self) -> bool {
        (self.bridge.role != BridgeRole::Off || self.bridge.both_sites)
            && self.network.coupling == CouplingSite::SlaveSite
    }

    /// The whole configuration as TOML, as it was used (for run folders): a
    /// complete, standalone file that extends nothing.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}
