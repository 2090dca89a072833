//! `mbfc servo` and `mbfc bench loop-baseline`.

use crate::EXIT_FAILURE;
use crate::cli::{BaselineArgs, ServoArgs};
use crate::experiment::load_config;
use mbfc_servo::{ServoOptions, ServoSettings, TimingJson};
use std::process::ExitCode;

/// The servo's part of the configuration, or the exit status of bad input.
fn settings(config: &mbfc_config::cli::ConfigArgs) -> Result<ServoSettings, ExitCode> {
    let config = load_config(config)?;
    ServoSettings::from_config(&config).map_err(|e| {
        eprintln!("mbfc: {e}");
        ExitCode::from(mbfc_config::cli::EXIT_BAD_INPUT)
    })
}

pub fn servo(args: ServoArgs) -> ExitCode {
    let settings = match settings(&args.config) {
        Ok(s) => s,
        Err(code) => return code,
    };
    let options = ServoOptions {
        duration_s: args.duration.map(|d| d.secs()),
        timing_json: args.timing_json.clone(),
        standalone: args.standalone,
        can_trace: args.can_trace.clone(),
    };
    match mbfc_servo::run(settings, options) {
        Ok(json) => {
            print_summary("mbfc servo", &json);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mbfc servo: {e}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

pub fn loop_baseline(args: BaselineArgs) -> ExitCode {
    let settings = match settings(&args.config) {
        Ok(s) => s,
        Err(code) => return code,
    };
    let result = mbfc_rt::Stops::on_signals()
        .map_err(mbfc_servo::ServoError::from)
        .and_then(|stops| mbfc_servo::baseline::run(&settings, args.duration.secs(), stops));
    match result {
        Ok(json) => {
            if args.json {
                println!("{}", json.to_json());
            } else {
                print_summary("loop-baseline", &json);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mbfc bench loop-baseline: {e}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

fn print_summary(who: &str, j: &TimingJson) {
    let us = |v: u64| v as f64 / 1000.0;
    let t = &j.timing;
    eprintln!(
        "{who}: {} cycles; lateness p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; \
         compute p50 {:.1} µs, p99.9 {:.1} µs; skipped periods {}, overruns {}",
        t.cycles,
        us(t.lateness_ns.p50),
        us(t.lateness_ns.p99),
        us(t.lateness_ns.p999),
        us(t.lateness_ns.max),
        us(t.compute_ns.p50),
        us(t.compute_ns.p999),
        t.skipped_periods,
        t.overruns
    );
    if let Some(rt) = &j.rt {
        for w in &rt.warnings {
            eprintln!("{who}: warning: {w}");
        }
    }
}
