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
        if unsafe { libc::tcgetattr(tty.as_raw_fd(), &mut saved) } != 0 {
            return None;
        }
        Some(TerminalGuard { tty, saved })
    }

    /// Put the saved settings back and leave whatever screen mode a
    /// dashboard left behind.
    pub fn restore(&mut self) {
        // SAFETY: tcsetattr on our open terminal fd with settings it gave us.
        unsafe { libc::tcsetattr(self.tty.as_raw_fd(), libc::TCSANOW, &self.saved) };
        let _ = self.tty.write_all(RESET);
        let _ = self.tty.flush();
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        self.restore();
    }
}
