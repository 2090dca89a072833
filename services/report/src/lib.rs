//! Figures and reports for people: the paper's figures from traces, and (with
//! `mbfc report`) a run read back from its MCAP log.

mod error;
pub mod figures;
pub mod log;
mod run_report;

pub use error::ReportError;
pub use run_report::{ReportSummary, TimingFigures, find_log, read_log, write_report};

use mbfc_config::cli::{ConfigArgs, EXIT_BAD_INPUT};

/// Exit status of `mbfc report` on a damaged log (the report of what was readable is written).
pub const EXIT_CORRUPT: u8 = 3;
use mbfc_config::{Config, ConfigError, Loader};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `mbfc report`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// A run folder (its log.mcap, or its only .mcap file) or an MCAP file. Without --config
    /// the folder's config.toml is used if there is one, else the defaults.
    #[arg(value_name = "RUN_DIR|FILE.mcap")]
    pub input: PathBuf,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Also write one CSV file per topic into DIR (header: the field names).
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Where report.md and the plots go (default: the run folder, or the MCAP file's folder).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The configuration a report uses: `--config` if given, else the run
/// folder's `config.toml`, else the defaults; `--set` on top. The
/// passivity check is off: a report runs nothing.
fn report_config(args: &ConfigArgs, run_dir: &Path) -> Result<(Config, String), ConfigError> {
    let run_config = run_dir.join("config.toml");
    let (files, source) = if !args.config.is_empty() {
        let names: Vec<String> = args
            .config
            .iter()
            .map(|f| f.display().to_string())
            .collect();
        (args.config.clone(), names.join(" + "))
    } else if run_config.is_file() {
        (vec![run_config.clone()], run_config.display().to_string())
    } else {
        (Vec::new(), "defaults".to_string())
    };
    Loader::new()
        .files(&files)
        .overrides(args.set.iter().cloned())
        .allow_nonpassive(true)
        .load()
        .map(|c| (c, source))
}

/// `mbfc report RUN_DIR|FILE.mcap [--csv DIR] [--out DIR]`.
pub fn run(args: ReportArgs) -> ExitCode {
    let (mcap, run_dir) = if args.input.is_dir() {
        match find_log(&args.input) {
            Ok(m) => (m, args.input.clone()),
            Err(e) => {
                eprintln!("mbfc report: {e}");
                return ExitCode::from(EXIT_BAD_INPUT);
            }
        }
    } else if args.input.is_file() {
        let dir = args
            .input
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        (args.input.clone(), dir)
    } else {
        eprintln!(
            "mbfc report: {}: no such run folder or MCAP file",
            args.input.display()
        );
        return ExitCode::from(EXIT_BAD_INPUT);
    };
    let (config, source) = match report_config(&args.config, &run_dir) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("mbfc report: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let out = args.out.clone().unwrap_or_else(|| run_dir.clone());
    match write_report(&mcap, &out, args.csv.as_deref(), &config) {
        Ok(s) => {
            eprintln!(
                "mbfc report: {} ({} plots{}) from {} ({}, {:.1} s, {} gaps, {} missing); config: {source}",
                s.report.display(),
                s.plots.len(),
                if s.csv_files.is_empty() {
                    String::new()
                } else {
                    format!(", {} CSV files", s.csv_files.len())
                },
                mcap.display(),
                if !s.corruption.is_empty() {
                    "CORRUPTED"
                } else if s.complete {
                    "complete"
                } else {
                    "cut short"
                },
                s.duration_s,
                s.gaps,
                s.missing,
            );
            for n in &s.notes {
                eprintln!("mbfc report: note: {n}");
            }
            if !s.corruption.is_empty() {
                for c in &s.corruption {
                    eprintln!("mbfc report: error: {} is damaged {c}", mcap.display());
                }
                let spans: Vec<String> = s
                    .readable_s
                    .iter()
                    .map(|(a, b)| format!("{a:.3}–{b:.3} s"))
                    .collect();
                eprintln!(
                    "mbfc report: error: the report covers only what was read intact: {}",
                    if spans.is_empty() {
                        "nothing".to_string()
                    } else {
                        spans.join(", ")
                    }
                );
                return ExitCode::from(EXIT_CORRUPT);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mbfc report: {e}");
            ExitCode::FAILURE
        }
    }
}
