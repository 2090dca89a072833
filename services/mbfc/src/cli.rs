//! Command-line grammar.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "mbfc", version, about = "Model-based force control for geared telerobotic slaves")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the paper's experiments in one process, deterministic and faster than real time.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
}

/// Options every command that loads a configuration takes.
#[derive(Debug, Clone, Args)]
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerChoice {
    Matched,
    PointMass,
    P1,
    P2,
    All,
}

#[derive(Debug, Clone, Args)]
pub struct ArmExperimentArgs {
    /// Which controller to run.
    #[arg(long, value_enum, default_value = "all")]
    pub controller: ControllerChoice,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print one JSON array (one object per controller) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw the paper's figure (Fig. 6 for telerobotic, Fig. 7 for push) as PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Write every tick of every controller as CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Telerobotic force tracking (Fig. 6): the paper's master profile against the wall.
    Telerobotic(ArmExperimentArgs),
    /// Unit-force push (Fig. 7): Fd = 1 N in −x from rest.
    Push(ArmExperimentArgs),
    /// 1-DOF passivity study: a frictionless mass on a spring, a force pulse, Mr = R·M.
    #[command(name = "passivity-1dof")]
    Passivity1Dof {
        /// Mr / M.
        #[arg(long, value_name = "R")]
        mass_ratio: f64,
        #[command(flatten)]
        config: ConfigArgs,
        #[arg(long)]
        json: bool,
    },
}
