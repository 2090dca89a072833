//! Typed mbfc configuration, validated at load so the inside never re-checks.
//!
//! A file is TOML with every section optional (defaults are the values of
//! PLANT.md) and unknown fields refused. `--set section.key=value` overrides
//! any parameter; an override of a key that does not exist is an error that
//! names it. [`Loader`] is the one entry point.

mod can;
mod error;
mod faults;
mod logger;
mod model;
mod network;
mod overrides;
mod system;
pub mod validate;

pub use faults::FaultsConfig;
pub use system::{RunConfig, SupervisorConfig};

pub use can::*;
pub use error::ConfigError;
pub use logger::*;
pub use model::*;
pub use network::{CouplingSite, HandModel, MAX_DELAY_MS, NetworkConfig, TdpaPort};
pub use overrides::apply_override;

pub mod cli;

use std::path::{Path, PathBuf};

/// Builder for loading a configuration: file, overrides, passivity policy.
#[derive(Debug, Clone, Default)]
pub struct Loader {
    file: Option<PathBuf>,
    overrides: Vec<String>,
    allow_nonpassive: bool,
}

impl Loader {
    pub fn new() -> Self {
        Self::default()
    }

    /// Read this TOML file (without one, the defaults are used).
    pub fn file(mut self, path: impl AsRef<Path>) -> Self {
        self.file = Some(path.as_ref().to_path_buf());
        self
    }

    pub fn file_opt(mut self, path: Option<impl AsRef<Path>>) -> Self {
        self.file = path.map(|p| p.as_ref().to_path_buf());
        self
    }

    /// `section.key=value` overrides, applied in order after the file.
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

    pub fn load(&self) -> Result<Config, ConfigError> {
        let (mut table, source) = match &self.file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
                let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
                    source_name: path.display().to_string(),
                    message: e.to_string(),
                })?;
                (table, path.display().to_string())
            }
            None => (toml::Table::new(), "defaults".to_string()),
        };
        // Parse the file alone first, so an unknown field is blamed on the file.
        Config::deserialize_table(&table).map_err(|e| ConfigError::Parse {
            source_name: source.clone(),
            message: e.to_string(),
        })?;
        for arg in &self.overrides {
            apply_override(&mut table, arg)?;
            // Check each override on its own so an unknown key is named.
            if let Err(e) = Config::deserialize_table(&table) {
                let key = arg
                    .split_once('=')
                    .map_or(arg.as_str(), |(k, _)| k)
                    .trim()
                    .to_string();
                return Err(if e.message().contains("unknown field") {
                    ConfigError::UnknownKey { key }
                } else {
                    ConfigError::BadOverride {
                        arg: arg.clone(),
                        reason: format!("`{key}`: {}", e.message()),
                    }
                });
            }
        }
        let config = Config::deserialize_table(&table).map_err(|e| ConfigError::Parse {
            source_name: source,
            message: e.to_string(),
        })?;
        validate::validate(&config, self.allow_nonpassive)?;
        Ok(config)
    }
}

impl Config {
    fn deserialize_table(table: &toml::Table) -> Result<Config, toml::de::Error> {
        // A table always serializes; re-reading it gives serde's field-level errors.
        let text = toml::to_string(table).unwrap_or_default();
        toml::from_str(&text)
    }

    /// The whole configuration as TOML, as it was used (for run folders).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}
