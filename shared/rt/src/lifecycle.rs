//! The process lifecycle every mbfc process shares: the signals it answers,
//! the flags they set, and the exit path.
//!
//! - SIGINT and SIGTERM ask for a stop: [`Stops::stop_requested`]. Each
//!   process ends its loop, flushes what it writes and returns.
//! - SIGHUP, for the processes that take it ([`Stops::with_parent_lost`]),
//!   says the parent is gone (`mbfc run` sets it as the child's
//!   parent-death signal) or the terminal closed: [`Stops::parent_lost`].
//!   The servo makes its safe stop first, the logger records until the servo
//!   has stopped. A process that does not take it keeps SIGHUP's default
//!   action.
//! - [`exit`]: the result of the process's run, as its exit status, the
//!   error printed once, prefixed by the process's name.
//!
//! The flags are set from the signal handler (async-signal-safe: a store to
//! an atomic) and read with one relaxed load, so the servo's real-time thread
//! reads them every cycle without allocating or locking.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A signal's handler could not be installed.
#[derive(Debug, thiserror::Error)]
#[error("cannot handle signal {signal}")]
pub struct LifecycleError {
    /// The signal's number.
    pub signal: i32,
    /// What the OS (or signal-hook) refused.
    #[source]
    pub source: std::io::Error,
}

/// What ends a process: `stop` at once (SIGINT, SIGTERM), `parent_lost`
/// after the process's own orderly end (SIGHUP). Cloning shares the flags.
#[derive(Debug, Clone, Default)]
pub struct Stops {
    stop: Arc<AtomicBool>,
    parent_lost: Arc<AtomicBool>,
}

impl Stops {
    /// Flags no signal sets (tests, a process run inside another): only
    /// [`Stops::request_stop`] sets them.
    pub fn new() -> Stops {
        Stops::default()
    }

    /// SIGINT and SIGTERM set the stop flag. SIGHUP keeps its default action.
    pub fn on_signals() -> Result<Stops, LifecycleError> {
        let stops = Stops::new();
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            flag_on_signal(sig, &stops.stop)?;
        }
        Ok(stops)
    }

    /// SIGHUP sets the parent-lost flag too, instead of ending the process.
    pub fn with_parent_lost(self) -> Result<Stops, LifecycleError> {
        flag_on_signal(signal_hook::consts::SIGHUP, &self.parent_lost)?;
        Ok(self)
    }

    /// A stop was asked for (SIGINT, SIGTERM, [`Stops::request_stop`]).
    #[inline]
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The parent is gone (SIGHUP, with [`Stops::with_parent_lost`]).
    #[inline]
    pub fn parent_lost(&self) -> bool {
        self.parent_lost.load(Ordering::Relaxed)
    }

    /// Ask for a stop, as SIGTERM does.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// The stop flag itself, for a loop that takes a plain `&AtomicBool`.
    pub fn stop_flag(&self) -> &Arc<AtomicBool> {
        &self.stop
    }
}

/// A soft-real-time process's start: pin the calling thread to `cpu` and
/// put it at SCHED_FIFO `priority` (`rt.soft_priority`), each if given. A
/// refused priority is a warning (`<process>: warning: …`), not an error.
pub fn soft_real_time(process: &str, cpu: Option<usize>, priority: Option<u8>) {
    if let Some(cpu) = cpu {
        crate::setup::pin_current_thread(cpu);
    }
    if let Some(priority) = priority
        && let Err(e) = crate::setup::set_fifo_priority(priority)
    {
        eprintln!("{process}: warning: {e}; running at normal scheduling");
    }
}

/// `signal` sets `flag` (async-signal-safe), beside whatever else it does.
/// For the signals a process takes beyond the lifecycle's (the bridge's
/// fault injection on SIGUSR1 and SIGUSR2).
pub fn flag_on_signal(signal: i32, flag: &Arc<AtomicBool>) -> Result<(), LifecycleError> {
    signal_hook::flag::register(signal, flag.clone())
        .map(|_| ())
        .map_err(|source| LifecycleError { signal, source })
}

/// The exit path: `Ok` is success; an error is printed once as
/// `<process>: <error>` (with its sources, `: ` between them) and exits with
/// `failure`.
pub fn exit<T, E: std::error::Error>(process: &str, result: Result<T, E>, failure: u8) -> ExitCode {
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{process}: {}", chain(&e));
            ExitCode::from(failure)
        }
    }
}

/// An error and its sources, `: ` between them, each once: a message that
/// already ends with its source's text does not repeat it.
pub fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let next = s.to_string();
        if !text.ends_with(&next) {
            text.push_str(": ");
            text.push_str(&next);
        }
        source = s.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_requested_stop_is_seen_by_every_clone() {
        let stops = Stops::new();
        let seen = stops.clone();
        assert!(!seen.stop_requested());
        stops.request_stop();
        assert!(seen.stop_requested());
        assert!(!seen.parent_lost());
    }

    #[test]
    fn sigterm_sets_the_stop_flag() {
        let stops = Stops::on_signals().unwrap();
        // SAFETY: raise only delivers the signal to this process, whose
        // handler (installed above) stores to an atomic.
        assert_eq!(unsafe { libc::raise(libc::SIGTERM) }, 0);
        assert!(stops.stop_requested());
    }

    #[derive(Debug, thiserror::Error)]
    #[error("outer")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn the_chain_names_each_source_once() {
        let e = Outer(std::io::Error::other("inner"));
        assert_eq!(chain(&e), "outer: inner");
        let io = std::io::Error::other("x");
        assert_eq!(chain(&io), "x");
    }
}
