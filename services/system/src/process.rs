//! One child process of a system: spawned with its output in a log file,
//! watched, signalled, stopped, and killed if it is dropped unreaped.

use crate::SystemError;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// One process of the system.
pub struct Proc {
    /// What it is (servo, supervisor, …), for messages and stop order.
    pub name: String,
    child: Child,
    /// Its stdout and stderr.
    pub log: PathBuf,
    /// Exit status once reaped.
    pub status: Option<ExitStatus>,
    /// Killed on purpose (a fault case): its death is not a failure.
    pub killed: bool,
}

impl Proc {
    /// Start `exe args…` with stdin closed and stdout and stderr into `log`.
    pub fn spawn<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        name: &str,
        args: &[S],
        log: &Path,
    ) -> Result<Proc, SystemError> {
        let out = File::create(log).map_err(|e| SystemError::io("create", log, e))?;
        let err = out
            .try_clone()
            .map_err(|e| SystemError::io("reopen", log, e))?;
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|source| SystemError::Spawn {
                name: name.to_string(),
                source,
            })?;
        Ok(Proc {
            name: name.to_string(),
            child,
            log: log.to_path_buf(),
            status: None,
            killed: false,
        })
    }

    /// Its process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// The exit status if it has exited (reaps it).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Send `sig` to it.
    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Wait up to `timeout` for it to exit.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            if Instant::now() >= until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGTERM, then SIGKILL if it has not exited within `timeout`.
    pub fn stop(&mut self, timeout: Duration) -> Result<ExitStatus, SystemError> {
        if let Some(s) = self.exited() {
            return Ok(s);
        }
        self.signal(libc::SIGCONT);
        self.signal(libc::SIGTERM);
        if let Some(s) = self.wait_timeout(timeout) {
            return Ok(s);
        }
        let _ = self.child.kill();
        self.status = self.child.wait().ok();
        Err(SystemError::StopTimeout {
            name: self.name.clone(),
            timeout,
        })
    }

    /// Everything it has written so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The last lines it wrote, for error messages.
    pub fn log_tail(&self) -> String {
        let text = self.log_text();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(8)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
