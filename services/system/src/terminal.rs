//! The user's terminal while a child draws a dashboard on it: its settings
//! are saved before the child starts and put back after the child is gone,
//! however it went (it quit, it was stopped, it was killed mid-draw and left
//! the terminal raw, in the alternate screen, with the cursor hidden).

use std::fs::File;
use std::io::Write;
use std::os::fd::AsRawFd;

/// Leave the alternate screen, show the cursor, reset colours.
const RESET: &[u8] = b"\x1b[?1049l\x1b[?25h\x1b[0m";

/// The controlling terminal's saved settings.
pub struct TerminalGuard {
    tty: File,
    saved: libc::termios,
    restored: bool,
}

impl TerminalGuard {
    /// Save the controlling terminal's settings (None without a terminal).
    pub fn save() -> Option<TerminalGuard> {
        let tty = File::options()
            .read(true)
            .write(true)
            .open("/dev/tty")
            .ok()?;
        // SAFETY: tcgetattr on an open terminal fd into a zeroed termios.
        let mut saved: libc::termios = unsafe { std::mem::zeroed() };
        // SAFETY: as above: `tty` is open for the call, `saved` a valid termios.
        if unsafe { libc::tcgetattr(tty.as_raw_fd(), &mut saved) } != 0 {
            return None;
        }
        Some(TerminalGuard {
            tty,
            saved,
            restored: false,
        })
    }

    /// Put the saved settings back, once the dashboard is gone. A dashboard
    /// that did not end by itself (killed) also left the alternate screen
    /// on and the cursor hidden: `crashed` resets those too. (Not always:
    /// leaving the alternate screen when not in it still moves the cursor
    /// back to where it was saved, over what was printed since.)
    pub fn restore(&mut self, crashed: bool) {
        if self.restored {
            return;
        }
        self.restored = true;
        // SAFETY: tcsetattr on our open terminal fd with settings it gave us.
        unsafe { libc::tcsetattr(self.tty.as_raw_fd(), libc::TCSANOW, &self.saved) };
        if crashed {
            let _ = self.tty.write_all(RESET);
            let _ = self.tty.flush();
        }
    }
}

impl Drop for TerminalGuard {
    /// Not restored in order (a panic, an early return): assume the worst.
    fn drop(&mut self) {
        self.restore(true);
    }
}
