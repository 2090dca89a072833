//! `mbfc faults`: the fault matrix against the real processes. Each case is
//! a short run of the whole system with its fault: one runner starts it,
//! plays the case's steps (watch, kill, restart, wait for a state…) and
//! stops it; the case's judge then reads what the processes published (the
//! monitor's view, the run's MCAP log, the servo's timing JSON). The matrix
//! is a table of those descriptions.
//!
//! `cases` is the table, `runner` plays one case, `steps` the steps, and
//! `judges` (with `remote`'s for two sites) read the verdicts.

mod cases;
mod judges;
mod remote;
mod runner;
mod steps;

use crate::SystemError;
use cases::{CaseSpec, cases};
use mbfc_config::Config;
use serde::Serialize;
use std::path::PathBuf;

/// One row of the matrix.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub case: String,
    pub detected_by: String,
    pub reaction: String,
    /// From the fault to its detection (null where nothing is to detect).
    pub detection_ms: Option<f64>,
    /// Servo samples missing from the log (null where the case has no log).
    pub lost_samples: Option<u64>,
    pub pass: bool,
    /// Why it failed, or what was measured besides.
    pub notes: Vec<String>,
}

/// How to run the matrix.
#[derive(Debug, Clone)]
pub struct FaultOptions {
    /// The `mbfc` binary whose subcommands are the processes.
    pub exe: PathBuf,
    /// Run one case only.
    pub only: Option<String>,
    /// Where the cases' run folders go (default: `run.out_dir/faults-<timestamp>`).
    pub out: Option<PathBuf>,
    /// Print a line as each case starts.
    pub progress: bool,
}

/// The cases' names, in the matrix's order.
pub fn case_names() -> impl Iterator<Item = &'static str> {
    cases().into_iter().map(|c| c.name)
}

/// Run the matrix (or one case of it); every case's result, also written
/// to `faults.json` in the output folder.
pub fn run(config: &Config, opts: &FaultOptions) -> Result<Vec<CaseResult>, SystemError> {
    let all = cases();
    let selected: Vec<&CaseSpec> = match &opts.only {
        Some(name) => match all.iter().find(|c| c.name == name) {
            Some(c) => vec![c],
            None => {
                let names: Vec<&str> = case_names().collect();
                return Err(SystemError::BadArgument(format!(
                    "unknown case {name:?}; cases: {}",
                    names.join(", ")
                )));
            }
        },
        None => all.iter().collect(),
    };
    let out = opts.out.clone().unwrap_or_else(|| {
        PathBuf::from(&config.run.out_dir).join(format!("faults-{}", crate::run::timestamp()))
    });
    let mut results = Vec::new();
    for (i, spec) in selected.into_iter().enumerate() {
        let mut c = config.clone();
        // Each case in a domain of its own: a crashed case cannot leak into the next.
        let base: String = c.ipc.domain.chars().take(12).collect();
        c.ipc.domain = format!("{base}-f{i}-{}", std::process::id() % 100_000);
        if opts.progress {
            eprintln!("mbfc faults: {} …", spec.name);
        }
        let result =
            runner::run_case(spec, c, &out.join(spec.name), &opts.exe).unwrap_or_else(|e| {
                CaseResult {
                    case: spec.name.to_string(),
                    detected_by: "—".to_string(),
                    reaction: "—".to_string(),
                    detection_ms: None,
                    lost_samples: None,
                    pass: false,
                    notes: vec![format!("the case could not run: {e}")],
                }
            });
        results.push(result);
    }
    let _ = std::fs::create_dir_all(&out);
    let _ = std::fs::write(
        out.join("faults.json"),
        serde_json::to_string_pretty(&results).unwrap_or_default(),
    );
    Ok(results)
}

/// Print the results as a table, with each case's notes under it.
pub fn print_table(results: &[CaseResult]) {
    println!(
        "{:<20} {:<34} {:<44} {:>10} {:>6} {:>5}",
        "case", "detected by", "reaction", "detect ms", "lost", "pass"
    );
    for r in results {
        println!(
            "{:<20} {:<34} {:<44} {:>10} {:>6} {:>5}",
            r.case,
            r.detected_by,
            r.reaction,
            r.detection_ms
                .map_or("—".to_string(), |v| format!("{v:.1}")),
            r.lost_samples.map_or("—".to_string(), |v| v.to_string()),
            if r.pass { "yes" } else { "NO" }
        );
        for n in &r.notes {
            println!("{:<20} {n}", "");
        }
    }
}
