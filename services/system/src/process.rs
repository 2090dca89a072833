//! One child process of a system: spawned with its output in a log file,
//! watched, signalled, stopped, and killed if it is dropped unreaped.

use crate::SystemError;
use std::fs::File;
use std::os::unix::process::CommandExt;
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

/// How a child is started: where its output goes and how its life is tied
/// to this process.
#[derive(Debug, Clone, Copy, Default)]
pub struct SpawnOptions {
    /// The signal the child gets when this process dies, whatever kills it
    /// (`PR_SET_PDEATHSIG`, set in the child before it runs `exe`). The
    /// kernel sends it when the *thread* that spawned the child ends: spawn
    /// from a thread that lives as long as the system.
    pub death_signal: Option<i32>,
    /// A process group of its own: Ctrl-C in the terminal reaches only this
    /// process, which stops the children in order.
    pub own_group: bool,
    /// Its stdin and stdout are this process's (the terminal, for the
    /// dashboard); stderr still goes to the log.
    pub terminal: bool,
}

impl Proc {
    /// Start `exe args…` with stdin closed and stdout and stderr into `log`.
    pub fn spawn<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        name: &str,
        args: &[S],
        log: &Path,
    ) -> Result<Proc, SystemError> {
        Self::spawn_with(exe, name, args, log, SpawnOptions::default())
    }

    /// Start `exe args…` as `opts` says, its output into `log`.
    pub fn spawn_with<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        name: &str,
        args: &[S],
        log: &Path,
        opts: SpawnOptions,
    ) -> Result<Proc, SystemError> {
        let out = File::create(log).map_err(|e| SystemError::io("create", log, e))?;
        let err = out
            .try_clone()
            .map_err(|e| SystemError::io("reopen", log, e))?;
        let mut cmd = Command::new(exe);
        cmd.args(args).stderr(err);
        if opts.terminal {
            cmd.stdin(Stdio::inherit()).stdout(Stdio::inherit());
        } else {
            cmd.stdin(Stdio::null()).stdout(out);
        }
        // SAFETY: getpid before the fork; the closure runs in the child
        // between fork and exec and calls only async-signal-safe functions
        // (setpgid, prctl, getppid), allocating nothing.
        let parent = unsafe { libc::getpid() };
        // SAFETY: see above: the pre-exec closure is async-signal-safe.
        unsafe {
            cmd.pre_exec(move || {
                if opts.own_group && libc::setpgid(0, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if let Some(sig) = opts.death_signal {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, sig as libc::c_ulong) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    // The parent died between the fork and the prctl: no
                    // signal will come, so do not start at all.
                    if libc::getppid() != parent {
                        return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                    }
                }
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(|source| SystemError::Spawn {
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
