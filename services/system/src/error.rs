//! What can go wrong while a system is prepared, started, watched or stopped.

use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

/// Every failure of the orchestration, each naming what it was about.
#[derive(Debug, thiserror::Error)]
pub enum SystemError {
    /// Another `mbfc run` holds the domain's lock.
    #[error(
        "another `mbfc run` is already running in ipc domain {domain:?} ({}); \
         stop it first, or give this one its own domain with --set ipc.domain=NAME",
        path.display()
    )]
    DomainLocked { domain: String, path: PathBuf },
    /// A servo node is alive in the domain (started by hand or by systemd).
    #[error(
        "a servo is already running in ipc domain {domain:?}; stop it, or use --set ipc.domain=NAME"
    )]
    ServoRunning { domain: String },
    /// A file or folder could not be created, opened, read or written.
    #[error("cannot {what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An iceoryx2 node, service or port could not be created.
    #[error("iceoryx2: cannot {what}: {source}")]
    Ipc {
        what: String,
        #[source]
        source: mbfc_protocol::ProtocolError,
    },
    /// The process could not be spawned at all.
    #[error("cannot start {name}: {source}")]
    Spawn {
        name: String,
        #[source]
        source: std::io::Error,
    },
    /// The process exited while starting.
    #[error("{name} failed to start ({status}); its log ends with:\n{log_tail}")]
    StartFailed {
        name: String,
        status: ExitStatus,
        log_tail: String,
    },
    /// The process did not show it was up in time.
    #[error("{name} did not come up within {timeout:?}")]
    StartTimeout { name: String, timeout: Duration },
    /// The supervisor did not reach the wanted state in time.
    #[error("the supervisor did not reach {want} (state {state}: {reason})")]
    StateTimeout {
        want: &'static str,
        state: String,
        reason: String,
    },
    /// A process was asked for that is not running.
    #[error("no {name} is running")]
    NotRunning { name: String },
    /// The process ignored SIGTERM and had to be killed.
    #[error("{name} did not stop within {timeout:?} of SIGTERM; killed")]
    StopTimeout { name: String, timeout: Duration },
    /// A run's log could not be read back.
    #[error("cannot read the log {}: {source}", path.display())]
    Log {
        path: PathBuf,
        #[source]
        source: mbfc_report::ReportError,
    },
    /// An argument out of its range (the message names it).
    #[error("{0}")]
    BadArgument(String),
    /// A runtime directory or file (the run lock, iceoryx2's files) that
    /// another user owns or that is not what it must be.
    #[error("{0}")]
    Runtime(#[from] mbfc_protocol::runtime::RuntimeError),
    /// No supervisor answered in the domain.
    #[error("no supervisor is running in ipc domain {domain:?}")]
    NoSupervisor { domain: String },
}

impl SystemError {
    /// An iceoryx2 failure while doing `what`.
    pub fn ipc(what: impl Into<String>, source: mbfc_protocol::ProtocolError) -> Self {
        SystemError::Ipc {
            what: what.into(),
            source,
        }
    }

    /// An I/O failure on `path` while doing `what`.
    pub fn io(what: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SystemError::Io {
            what,
            path: path.into(),
            source,
        }
    }
}
