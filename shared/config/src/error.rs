use std::path::PathBuf;

/// Everything that can be wrong with a configuration. Each message names the
/// file, key or field at fault.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// A file that cannot be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        message: String,
    },
    /// TOML syntax, a type mismatch or an unknown field (toml's message has
    /// the line, column and field name).
    Parse {
        /// The file (or `--set`, or the built-in defaults) the text came from.
        source_name: String,
        /// toml's message.
        message: String,
    },
    /// `extends`: a base that cannot be read, a cycle, a value that is not a
    /// path. `chain` is the files from the one given first to the one at fault.
    Extends {
        /// The files from the one given first to the one at fault.
        chain: Vec<PathBuf>,
        /// What is wrong.
        reason: String,
    },
    /// `--set` that is not of the form `section.key=value`.
    BadOverride {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        reason: String,
    },
    /// `--set` of a key the configuration does not have.
    UnknownKey {
        /// The dotted key.
        key: String,
    },
    /// A value out of its range. `origin` is the layer that set it (a file
    /// and line, or `--set`), when it was not a default.
    Invalid {
        /// The dotted field (`control.kv`).
        field: String,
        /// The value, as written.
        value: String,
        /// The range it must be in, or what is wrong.
        reason: String,
        /// The layer that set it (file and line, or `--set`); `None`: a default.
        origin: Option<String>,
    },
    /// A reference model that is not passive somewhere on the configured path.
    NonPassive {
        /// The model's field (`control.point_mass_kg`).
        field: String,
        /// Where on the path and by how much it is not passive.
        detail: String,
    },
}

impl ConfigError {
    /// A value out of its range (the loader adds where it was set).
    pub fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
        ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
            origin: None,
        }
    }
}

fn chain_text(chain: &[PathBuf]) -> String {
    chain
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(" → ")
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigError::Io { path, message } => {
                write!(f, "cannot read config file {}: {message}", path.display())
            }
            ConfigError::Parse {
                source_name,
                message,
            } => {
                write!(f, "invalid config ({source_name}): {}", message.trim_end())
            }
            ConfigError::Extends { chain, reason } => {
                write!(f, "invalid config ({}): {reason}", chain_text(chain))
            }
            ConfigError::BadOverride { arg, reason } => {
                write!(f, "invalid --set {arg:?}: {reason}")
            }
            ConfigError::UnknownKey { key } => {
                write!(f, "invalid --set: unknown config key `{key}`")
            }
            ConfigError::Invalid {
                field,
                value,
                reason,
                origin,
            } => {
                write!(f, "invalid config: `{field}` = {value}: {reason}")?;
                if let Some(origin) = origin {
                    write!(f, " (set in {origin})")?;
                }
                Ok(())
            }
            ConfigError::NonPassive { field, detail } => write!(
                f,
                "refusing a non-passive reference model (`{field}`): {detail}; \
                 pass --allow-nonpassive to run it anyway"
            ),
        }
    }
}

impl std::error::Error for ConfigError {}
