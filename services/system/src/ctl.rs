//! `mbfc ctl`: one operator request to a running supervisor, and the state
//! it leads to.

use crate::{Monitor, SystemError};
use mbfc_protocol::{ModeRequest, SystemState};
use std::time::{Duration, Instant};

/// What the supervisor did with a request.
#[derive(Debug, Clone)]
pub struct CtlOutcome {
    /// Its state before the request.
    pub before: Option<SystemState>,
    /// Its state half a second after.
    pub after: Option<SystemState>,
    /// The reason it gives for that state.
    pub reason: String,
}

/// Send `request` (with `controller` for a controller change) to the
/// supervisor of `domain`, waiting at most 2 s for it to be seen.
pub fn send(domain: &str, request: ModeRequest, controller: u8) -> Result<CtlOutcome, SystemError> {
    let mut monitor = Monitor::new(domain)?;
    let t0 = Instant::now();
    while monitor.system_state().is_none() {
        monitor.poll();
        if t0.elapsed() > Duration::from_secs(2) {
            return Err(SystemError::NoSupervisor {
                domain: domain.to_string(),
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let before = monitor.system_state();
    monitor.operator(request, controller);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(500) {
        monitor.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(CtlOutcome {
        before,
        after: monitor.system_state(),
        reason: monitor.reason(),
    })
}
