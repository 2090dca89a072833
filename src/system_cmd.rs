//! `mbfc run`, `mbfc faults` and `mbfc ctl`: thin wiring around the
//! orchestration library (`mbfc-system`).

use crate::cli::{CtlArgs, CtlRequest, FaultsArgs, RunArgs};
use crate::{EXIT_BAD_INPUT, EXIT_FAILURE};
use mbfc_protocol::ModeRequest;
use mbfc_system::faults::{self, FaultOptions};
use mbfc_system::{RunOptions, RunOutcome, SystemError};
use std::path::PathBuf;
use std::process::ExitCode;

/// This binary: the processes of a system are its subcommands.
fn this_exe() -> Result<PathBuf, ExitCode> {
    std::env::current_exe().map_err(|e| {
        eprintln!("mbfc: cannot find the mbfc executable: {e}");
        ExitCode::from(EXIT_FAILURE)
    })
}

fn exit_for(who: &str, e: &SystemError) -> ExitCode {
    eprintln!("{who}: {e}");
    match e {
        SystemError::BadArgument(_) => ExitCode::from(EXIT_BAD_INPUT),
        _ => ExitCode::from(EXIT_FAILURE),
    }
}

pub fn run(args: RunArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let exe = match this_exe() {
        Ok(e) => e,
        Err(code) => return code,
    };
    let stops = match mbfc_rt::Stops::on_signals() {
        Ok(s) => s,
        Err(e) => return mbfc_rt::lifecycle::exit("mbfc run", Err::<(), _>(e), EXIT_FAILURE),
    };
    let opts = RunOptions {
        exe,
        duration: args.duration,
        out: args.out,
        tui: args.tui,
        live: args.live,
        allow_nonpassive: args.config.allow_nonpassive,
    };
    match mbfc_system::run::run(&config, &opts, stops.stop_flag()) {
        Ok(RunOutcome::Completed) => ExitCode::SUCCESS,
        Ok(RunOutcome::Failed | RunOutcome::Interrupted) => ExitCode::from(EXIT_FAILURE),
        Err(e) => exit_for("mbfc run", &e),
    }
}

pub fn faults(args: FaultsArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let exe = match this_exe() {
        Ok(e) => e,
        Err(code) => return code,
    };
    let opts = FaultOptions {
        exe,
        only: args.only,
        out: args.out,
        progress: !args.json,
    };
    match faults::run(&config, &opts) {
        Ok(results) => {
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&results).unwrap_or_default()
                );
            } else {
                faults::print_table(&results);
            }
            if results.iter().all(|r| r.pass) {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(EXIT_FAILURE)
            }
        }
        Err(e) => exit_for("mbfc faults", &e),
    }
}

pub fn ctl(args: CtlArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let (request, controller) = match (args.request, &args.name) {
        (CtlRequest::Controller, Some(name)) => {
            match mbfc_config::ControllerKind::from_name(name) {
                Some(k) => (ModeRequest::SelectController, k.code()),
                None => {
                    eprintln!(
                        "mbfc ctl: unknown controller {name:?} (matched, point-mass, p1, p2)"
                    );
                    return ExitCode::from(EXIT_BAD_INPUT);
                }
            }
        }
        (CtlRequest::Controller, None) => {
            eprintln!("mbfc ctl: controller needs a NAME (matched, point-mass, p1, p2)");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
        (_, Some(name)) => {
            eprintln!("mbfc ctl: only `controller` takes a NAME (got {name:?})");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
        (CtlRequest::Enable, None) => (ModeRequest::Enable, 0),
        (CtlRequest::Disable, None) => (ModeRequest::Disable, 0),
        (CtlRequest::Reset, None) => (ModeRequest::ResetFault, 0),
        (CtlRequest::SafeStop, None) => (ModeRequest::SafeStop, 0),
    };
    match mbfc_system::ctl::send(&config.ipc.domain, request, controller) {
        Ok(o) => {
            println!(
                "mbfc ctl: {} sent; supervisor {} -> {} ({})",
                request.name(),
                o.before.map_or("?", |s| s.name()),
                o.after.map_or("?", |s| s.name()),
                o.reason
            );
            ExitCode::SUCCESS
        }
        Err(e) => exit_for("mbfc ctl", &e),
    }
}
