//! What can go wrong while a run's log is read back and its report written.

use std::path::{Path, PathBuf};

/// A report that could not be written, naming the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or folder that could not be read, created or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not MCAP (or not even its start is readable).
    #[error("{} is not a readable MCAP file: {source}", path.display())]
    Mcap {
        path: PathBuf,
        #[source]
        source: mbfc_logformat::read::ReadError,
    },
    /// A run folder without an MCAP log.
    #[error("{}: no .mcap log in this folder (was the run's logger off?)", dir.display())]
    NoLog { dir: PathBuf },
    /// A run folder with several MCAP logs and none named log.mcap.
    #[error(
        "{}: several .mcap files and none named log.mcap: {}; name one",
        dir.display(),
        names(found)
    )]
    SeveralLogs { dir: PathBuf, found: Vec<PathBuf> },
}

impl ReportError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> ReportError {
        ReportError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

fn names(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
