//! The command-line options every mbfc command that loads a configuration
//! takes, and loading them the same way everywhere (exit status 2 on error).

use crate::{Config, Loader};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit status for bad input (usage, configuration): nothing was started.
pub const EXIT_BAD_INPUT: u8 = 2;

#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// Configuration file (TOML). Without it, the defaults of PLANT.md.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override a parameter: --set section.key=value (repeatable).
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
        if let Some(c) = &self.config {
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
}

/// Load the configuration or print why not (the caller exits with the code).
pub fn load_config(args: &ConfigArgs) -> Result<Config, ExitCode> {
    Loader::new()
        .file_opt(args.config.as_ref())
        .overrides(args.set.iter().cloned())
        .allow_nonpassive(args.allow_nonpassive)
        .load()
        .map_err(|e| {
            eprintln!("mbfc: {e}");
            ExitCode::from(EXIT_BAD_INPUT)
        })
}
