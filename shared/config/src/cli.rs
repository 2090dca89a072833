//! The command-line options every mbfc command that loads a configuration
//! takes, loading them the same way everywhere (exit status 2 on error),
//! `mbfc config show|check`, and the one `--duration` argument type.

use crate::check::{MAX_RUN_S, num};
use crate::{Config, Loader};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit status for bad input (usage, configuration): nothing was started.
pub const EXIT_BAD_INPUT: u8 = 2;

#[derive(Debug, Clone, Default, clap::Args)]
// No doc comment: clap would print it as the command's help.
#[allow(missing_docs)]
pub struct ConfigArgs {
    /// Configuration file (TOML), layered over the built-in defaults
    /// (config/sim.toml). Repeatable: later files override earlier ones.
    #[arg(long, value_name = "FILE")]
    pub config: Vec<PathBuf>,
    /// Override a parameter: --set section.key=value (repeatable, after the files).
    #[arg(long = "set", value_name = "K=V")]
    pub set: Vec<String>,
    /// Accept a reference model that is not passive over the configured path.
    #[arg(long)]
    pub allow_nonpassive: bool,
}

impl ConfigArgs {
    /// The same options as arguments, to pass on to a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        for c in &self.config {
            out.push("--config".to_string());
            out.push(c.display().to_string());
        }
        for s in &self.set {
            out.push("--set".to_string());
            out.push(s.clone());
        }
        if self.allow_nonpassive {
            out.push("--allow-nonpassive".to_string());
        }
        out
    }

    /// A loader for these options.
    pub fn loader(&self) -> Loader {
        Loader::new()
            .files(&self.config)
            .overrides(self.set.iter().cloned())
            .allow_nonpassive(self.allow_nonpassive)
    }
}

fn refuse(e: impl std::fmt::Display) -> ExitCode {
    eprintln!("mbfc: {e}");
    ExitCode::from(EXIT_BAD_INPUT)
}

/// Load the configuration or print why not (the caller exits with the code).
pub fn load_config(args: &ConfigArgs) -> Result<Config, ExitCode> {
    args.loader().load().map_err(refuse)
}

/// `mbfc config show`: the effective configuration, each value with the
/// layer (file and line, or `--set`) it came from.
pub fn show(args: &ConfigArgs) -> ExitCode {
    match args.loader().load_layered() {
        Ok((config, layered)) => {
            let mut out = String::from(
                "# The effective configuration. Layers, each over the ones above it:\n",
            );
            for origin in layered.origins() {
                let name = match origin {
                    crate::Origin::Builtin => {
                        format!("built-in {} (the defaults)", crate::defaults::BUILTIN_PATH)
                    }
                    crate::Origin::File { path, .. } => path.display().to_string(),
                    crate::Origin::Set(arg) => format!("--set {arg}"),
                };
                out.push_str(&format!("#   {name}\n"));
            }
            out.push_str("# After each value: the layer that set it.\n\n");
            out.push_str(&layered.annotate(&config));
            print!("{out}");
            ExitCode::SUCCESS
        }
        Err(e) => refuse(e),
    }
}

/// `mbfc config check`: load and validate, exit 0 or 2.
pub fn check(args: &ConfigArgs) -> ExitCode {
    match args.loader().load_layered() {
        Ok((_, layered)) => {
            let layers = layered.origins().count();
            println!("mbfc config: valid ({layers} layers)");
            ExitCode::SUCCESS
        }
        Err(e) => refuse(e),
    }
}

/// A `--duration` in seconds: finite, more than zero and at most a week
/// ([`MAX_RUN_S`]), so it converts to a `Duration` and a nanosecond
/// deadline without overflow. Every command that takes `--duration` uses it.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct DurationArg(f64);

/// A `--duration` that is not one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DurationError {
    /// Not more than 0 and at most [`MAX_RUN_S`] seconds.
    #[error("{} s: must be more than 0 and at most {} s (7 days)", num(*.0), num(MAX_RUN_S))]
    OutOfRange(f64),
    /// Not a number.
    #[error("{0:?} is not a number of seconds")]
    NotANumber(String),
}

impl DurationArg {
    /// A duration of `secs` seconds, or why it is refused.
    pub fn new(secs: f64) -> Result<DurationArg, DurationError> {
        if secs > 0.0 && secs <= MAX_RUN_S {
            Ok(DurationArg(secs))
        } else {
            Err(DurationError::OutOfRange(secs))
        }
    }

    /// The duration, s.
    pub fn secs(self) -> f64 {
        self.0
    }

    /// The duration as a `Duration`.
    pub fn duration(self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.0)
    }
}

impl std::str::FromStr for DurationArg {
    type Err = DurationError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let secs: f64 = s
            .trim()
            .parse()
            .map_err(|_| DurationError::NotANumber(s.to_string()))?;
        DurationArg::new(secs)
    }
}

impl std::fmt::Display for DurationArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", num(self.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_are_bounded() {
        for bad in ["1e308", "inf", "nan", "0", "-1", "604801", "abc", ""] {
            assert!(bad.parse::<DurationArg>().is_err(), "{bad}");
        }
        let d: DurationArg = "2.5".parse().unwrap();
        assert_eq!(d.secs(), 2.5);
        assert_eq!(d.duration(), std::time::Duration::from_millis(2500));
        assert!("604800".parse::<DurationArg>().is_ok());
    }

    #[test]
    fn options_pass_on_in_order() {
        let a = ConfigArgs {
            config: vec!["a.toml".into(), "b.toml".into()],
            set: vec!["control.kv=3".into()],
            allow_nonpassive: true,
        };
        assert_eq!(
            a.to_args(),
            [
                "--config",
                "a.toml",
                "--config",
                "b.toml",
                "--set",
                "control.kv=3",
                "--allow-nonpassive"
            ]
        );
    }
}
