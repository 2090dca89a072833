//! CLOCK_MONOTONIC timestamps and absolute-deadline waits.
//!
//! The servo loop runs on absolute deadlines: every wait is "until time T",
//! never "for D", so that a late wake-up does not push every later deadline
//! back. [`wait_readable`] therefore recomputes the remaining time from
//! `CLOCK_MONOTONIC` on every (re)entry into `ppoll`, including after `EINTR`,
//! and keeps sub-millisecond resolution (socketcan's `read_frame_timeout`
//! rounds down to whole milliseconds, which turns a 500 µs wait into a busy
//! poll).

use std::io;
use std::ops::{Add, Sub};
use std::os::fd::RawFd;
use std::time::Duration;

const NS_PER_S: u64 = 1_000_000_000;

/// A `CLOCK_MONOTONIC` timestamp in nanoseconds.
///
/// A plain `u64` newtype so it is `Copy`, cheap to compare and can be passed
/// explicitly into state machines (the virtual drive and the SDO client never
/// read a clock themselves, which makes them testable with synthetic time).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MonoTime(u64);

impl MonoTime {
    /// The clock's epoch (boot time); useful as a synthetic start in tests.
    pub const ZERO: MonoTime = MonoTime(0);

    /// Reads `CLOCK_MONOTONIC`.
    pub fn now() -> MonoTime {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC exists on
        // every Linux kernel, so the call cannot fail with valid arguments.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
        MonoTime((ts.tv_sec as u64).saturating_mul(NS_PER_S) + ts.tv_nsec as u64)
    }

    /// A timestamp `ns` nanoseconds after the clock's epoch.
    pub const fn from_nanos(ns: u64) -> MonoTime {
        MonoTime(ns)
    }

    /// A timestamp `us` microseconds after the clock's epoch.
    pub const fn from_micros(us: u64) -> MonoTime {
        MonoTime(us.saturating_mul(1_000))
    }

    /// A timestamp `ms` milliseconds after the clock's epoch.
    pub const fn from_millis(ms: u64) -> MonoTime {
        MonoTime(ms.saturating_mul(1_000_000))
    }

    /// Nanoseconds since the clock's epoch.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// `self + ns` nanoseconds (saturating).
    pub const fn add_nanos(self, ns: u64) -> MonoTime {
        MonoTime(self.0.saturating_add(ns))
    }

    /// `self + us` microseconds (saturating).
    pub const fn add_micros(self, us: u64) -> MonoTime {
        self.add_nanos(us.saturating_mul(1_000))
    }

    /// `self + ms` milliseconds (saturating).
    pub const fn add_millis(self, ms: u64) -> MonoTime {
        self.add_nanos(ms.saturating_mul(1_000_000))
    }

    /// Nanoseconds elapsed from `earlier` to `self`; 0 if `earlier` is later.
    pub const fn nanos_since(self, earlier: MonoTime) -> u64 {
        self.0.saturating_sub(earlier.0)
    }

    /// `as timespec` for `ppoll` and friends.
    fn to_timespec_from_nanos(ns: u64) -> libc::timespec {
        libc::timespec {
            tv_sec: (ns / NS_PER_S) as libc::time_t,
            tv_nsec: (ns % NS_PER_S) as libc::c_long,
        }
    }
}

impl Add<Duration> for MonoTime {
    type Output = MonoTime;
    fn add(self, d: Duration) -> MonoTime {
        self.add_nanos(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }
}

impl Sub for MonoTime {
    type Output = Duration;
    /// Saturating difference (zero if `rhs` is later).
    fn sub(self, rhs: MonoTime) -> Duration {
        Duration::from_nanos(self.nanos_since(rhs))
    }
}

/// Waits until `fd` is readable or `deadline` (absolute, `CLOCK_MONOTONIC`)
/// passes. Returns `Ok(true)` when readable (or when the fd reports an error
/// condition: the following read surfaces it), `Ok(false)` at the deadline.
///
/// A deadline in the past still performs one zero-timeout poll, so a frame that
/// is already queued is never reported as a timeout.
pub fn wait_readable(fd: RawFd, deadline: MonoTime) -> io::Result<bool> {
    loop {
        let remaining = deadline.nanos_since(MonoTime::now());
        let ts = MonoTime::to_timespec_from_nanos(remaining);
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, and no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc > 0 {
            return Ok(true);
        }
        if rc == 0 {
            if remaining == 0 || MonoTime::now() >= deadline {
                return Ok(false);
            }
            // Woke early (should not happen with ppoll); wait the rest.
            continue;
        }
        let err = io::Error::last_os_error();
        if err.raw_os_error() == Some(libc::EINTR) {
            continue;
        }
        return Err(err);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic_saturates() {
        let t = MonoTime::from_millis(5);
        assert_eq!(t.as_nanos(), 5_000_000);
        assert_eq!(t.add_micros(500).as_nanos(), 5_500_000);
        assert_eq!(MonoTime::ZERO.nanos_since(t), 0);
        assert_eq!(t - MonoTime::ZERO, Duration::from_millis(5));
        assert_eq!(
            MonoTime::from_nanos(u64::MAX).add_nanos(1).as_nanos(),
            u64::MAX
        );
        assert_eq!((t + Duration::from_micros(1)).as_nanos(), 5_001_000);
    }

    /// CLOCK_MONOTONIC read directly, in nanoseconds computed without the crate's code.
    fn raw_monotonic_ns() -> i128 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        assert_eq!(
            // SAFETY: a valid, writable timespec.
            unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) },
            0
        );
        ts.tv_sec as i128 * 1_000_000_000 + ts.tv_nsec as i128
    }

    #[test]
    fn now_is_clock_monotonic_in_nanoseconds() {
        // now() lies between two direct reads of the same clock: a wrong
        // unit (µs, ms), a dropped tv_nsec or another clock falls outside.
        let before = raw_monotonic_ns();
        let now = MonoTime::now().as_nanos() as i128;
        let after = raw_monotonic_ns();
        assert!(
            before <= now && now <= after,
            "{before} <= {now} <= {after} ns"
        );
    }

    #[test]
    fn nanos_become_a_timespec_for_ppoll() {
        for (ns, sec, nsec) in [
            (0, 0, 0),
            (999_999_999, 0, 999_999_999),
            (1_000_000_000, 1, 0),
            (1_500_000_001, 1, 500_000_001),
            (86_400_123_456_789, 86_400, 123_456_789),
        ] {
            let ts = MonoTime::to_timespec_from_nanos(ns);
            assert_eq!(
                (ts.tv_sec as u64, ts.tv_nsec as u64),
                (sec, nsec),
                "{ns} ns"
            );
        }
    }

    #[test]
    fn wait_readable_times_out_on_idle_socket() {
        use std::os::fd::AsRawFd;
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let deadline = MonoTime::now().add_micros(500);
        assert!(!wait_readable(s.as_raw_fd(), deadline).unwrap());
        // A deadline in the past polls once and returns.
        assert!(!wait_readable(s.as_raw_fd(), MonoTime::ZERO).unwrap());
        s.send_to(b"x", s.local_addr().unwrap()).unwrap();
        assert!(wait_readable(s.as_raw_fd(), MonoTime::now().add_millis(50)).unwrap());
    }
}
