//! `mbfc`: the command a person types. Each subcommand is thin wiring around
//! the shared crates and the service libraries.

mod cli;
mod experiment;
mod figures;

use std::process::ExitCode;

/// Exit status for bad input (usage, configuration): nothing was started.
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit status for a failure while running.
pub const EXIT_FAILURE: u8 = 1;

fn main() -> ExitCode {
    let cli = <cli::Cli as clap::Parser>::parse();
    match cli.command {
        cli::Command::Experiment(args) => experiment::run(args),
    }
}
