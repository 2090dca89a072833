//! `mbfc`: the command a person types. Each subcommand is thin wiring around
//! the shared crates and the service libraries.

mod cli;
mod experiment;
mod replay;
mod robot_cmd;
mod servo_cmd;
mod system_cmd;
mod topic;

/// Counts the real-time thread's allocations (zero after warm-up, or the
/// timing JSON says how many).
#[global_allocator]
static ALLOCATOR: mbfc_rt::alloc::CountingAllocator = mbfc_rt::alloc::CountingAllocator;

use std::process::ExitCode;

/// Exit status for bad input (usage, configuration): nothing was started.
pub const EXIT_BAD_INPUT: u8 = mbfc_config::cli::EXIT_BAD_INPUT;
/// Exit status for a failure while running.
pub const EXIT_FAILURE: u8 = 1;

fn main() -> ExitCode {
    let cli = <cli::Cli as clap::Parser>::parse();
    match cli.command {
        cli::Command::Experiment(args) => experiment::run(args),
        cli::Command::Servo(args) => servo_cmd::servo(args),
        cli::Command::Bench(cli::BenchCommand::LoopBaseline(args)) => {
            servo_cmd::loop_baseline(args)
        }
        cli::Command::Topic(cli::TopicCommand::Echo(args)) => topic::echo(args),
        cli::Command::Supervisor(args) => mbfc_supervisor::main(args),
        cli::Command::Master(args) => mbfc_master::main(args),
        cli::Command::Bridge(args) => mbfc_bridge::main(args),
        cli::Command::Run(args) => system_cmd::run(args),
        cli::Command::Ctl(args) => system_cmd::ctl(args),
        cli::Command::Faults(args) => system_cmd::faults(args),
        cli::Command::Logger(args) => mbfc_logger::run(args),
        cli::Command::Report(args) => mbfc_report::run(args),
        cli::Command::DriveSim(args) => mbfc_drive_sim::command(args),
        cli::Command::CanLoad(args) => mbfc_drive_sim::can_load_command(args),
        cli::Command::Config(cli::ConfigCommand::Show(args)) => mbfc_config::cli::show(&args),
        cli::Command::Config(cli::ConfigCommand::Check(args)) => mbfc_config::cli::check(&args),
        cli::Command::CanScan(args) => mbfc_drive_sim::can_scan_command(args),
        cli::Command::HandSim(args) => cli::haptic_device::main_with(&args),
        cli::Command::Robot(cmd) => robot_cmd::run(cmd),
        cli::Command::Replay(args) => replay::run(args),
    }
}
