//! The periodic timer and the timing histograms.
//!
//! The real-time thread records wake-up lateness, compute time and period in
//! preallocated HdrHistograms and, about once a second, hands the window it
//! filled to an ordinary thread by flipping an atomic flag (two sets of
//! histograms, no copy, no lock). The reader merges windows into totals.

use crate::clock::{now_ns, sleep_until};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};

/// One wake-up of the periodic timer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The deadline this cycle was meant to start at.
    pub deadline_ns: u64,
    /// When the thread woke, ns (CLOCK_MONOTONIC).
    pub woke_ns: u64,
    /// `woke_ns − deadline_ns`, ns.
    pub lateness_ns: u64,
    /// Later deadlines that had also passed when the thread woke: periods
    /// that get no cycle at all.
    pub skipped: u64,
}

/// Absolute CLOCK_MONOTONIC deadlines, one period apart. A late wake-up
/// never runs catch-up cycles: missed periods are skipped and counted.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
}

impl PeriodicTimer {
    /// The first deadline one period from now.
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        PeriodicTimer {
            period_ns,
            next_ns: now_ns() + period_ns,
        }
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next `wait` sleeps until.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Sleep until the next deadline; a late wake-up skips the periods it missed.
    pub fn wait(&mut self) -> Tick {
        let deadline = self.next_ns;
        sleep_until(deadline);
        let woke = now_ns();
        let lateness = woke.saturating_sub(deadline);
        let skipped = lateness / self.period_ns;
        self.next_ns = deadline + (skipped + 1) * self.period_ns;
        Tick {
            deadline_ns: deadline,
            woke_ns: woke,
            lateness_ns: lateness,
            skipped,
        }
    }
}

/// 1 ns to 10 s at 3 significant digits: large enough for any VM stall.
fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid histogram bounds")
}

#[derive(Clone)]
struct HistogramSet {
    lateness: Histogram<u64>,
    compute: Histogram<u64>,
    period: Histogram<u64>,
}

impl HistogramSet {
    fn new() -> Self {
        HistogramSet {
            lateness: new_histogram(),
            compute: new_histogram(),
            period: new_histogram(),
        }
    }

    fn reset(&mut self) {
        self.lateness.reset();
        self.compute.reset();
        self.period.reset();
    }
}

const WRITING: u8 = 0;
const READY: u8 = 1;
const FREE: u8 = 2;

/// Shared between one [`TimingWriter`] and one [`TimingReader`].
pub struct TimingExchange {
    sets: [UnsafeCell<HistogramSet>; 2],
    owner: [AtomicU8; 2],
    skipped_periods: AtomicU64,
    overruns: AtomicU64,
    cycles: AtomicU64,
}

// SAFETY: a set is touched by the writer only while its owner flag is
// WRITING, by the reader only while READY; the flags hand it over with
// Release/Acquire.
unsafe impl Sync for TimingExchange {}
// SAFETY: the histogram sets are plain owned data (no thread-bound
// state); moving the exchange moves them with their owner flags.
unsafe impl Send for TimingExchange {}

impl TimingExchange {
    /// Allocates everything up front; recording never allocates.
    pub fn pair() -> (TimingWriter, TimingReader) {
        let ex = Arc::new(TimingExchange {
            sets: [
                UnsafeCell::new(HistogramSet::new()),
                UnsafeCell::new(HistogramSet::new()),
            ],
            owner: [AtomicU8::new(WRITING), AtomicU8::new(FREE)],
            skipped_periods: AtomicU64::new(0),
            overruns: AtomicU64::new(0),
            cycles: AtomicU64::new(0),
        });
        (
            TimingWriter {
                ex: ex.clone(),
                current: 0,
                last_woke_ns: None,
            },
            TimingReader {
                ex,
                window: HistogramSet::new(),
                window_cycles: 0,
                total: HistogramSet::new(),
            },
        )
    }
}

/// The real-time side.
pub struct TimingWriter {
    ex: Arc<TimingExchange>,
    current: usize,
    last_woke_ns: Option<u64>,
}

impl TimingWriter {
    /// Record one cycle: its tick and how long its work took.
    pub fn record(&mut self, tick: &Tick, compute_ns: u64) {
        // SAFETY: the writer owns `current` (flag WRITING).
        let set = unsafe { &mut *self.ex.sets[self.current].get() };
        set.lateness.saturating_record(tick.lateness_ns.max(1));
        set.compute.saturating_record(compute_ns.max(1));
        if let Some(last) = self.last_woke_ns {
            set.period
                .saturating_record(tick.woke_ns.saturating_sub(last).max(1));
        }
        self.last_woke_ns = Some(tick.woke_ns);
        self.ex.cycles.fetch_add(1, Ordering::Relaxed);
        if tick.skipped > 0 {
            self.ex
                .skipped_periods
                .fetch_add(tick.skipped, Ordering::Relaxed);
        }
    }

    /// The cycle's work ran past the next deadline.
    pub fn record_overrun(&mut self) {
        self.ex.overruns.fetch_add(1, Ordering::Relaxed);
    }

    /// Hand the filled window to the reader if it has taken the last one;
    /// otherwise keep filling this one (the window just grows). True if handed over.
    pub fn publish_window(&mut self) -> bool {
        let other = 1 - self.current;
        if self.ex.owner[other].load(Ordering::Acquire) == FREE {
            self.ex.owner[other].store(WRITING, Ordering::Relaxed);
            self.ex.owner[self.current].store(READY, Ordering::Release);
            self.current = other;
            true
        } else {
            false
        }
    }

    /// At shutdown (not in the loop): wait until the last window is handed over.
    pub fn flush(&mut self, timeout: std::time::Duration) {
        let until = std::time::Instant::now() + timeout;
        while !self.publish_window() && std::time::Instant::now() < until {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    /// Cycles recorded since start.
    pub fn cycles(&self) -> u64 {
        self.ex.cycles.load(Ordering::Relaxed)
    }

    /// Periods skipped since start.
    pub fn skipped_periods(&self) -> u64 {
        self.ex.skipped_periods.load(Ordering::Relaxed)
    }
}

/// Percentiles of one histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median, ns.
    pub p50: u64,
    /// 90th percentile, ns.
    pub p90: u64,
    /// 99th percentile, ns.
    pub p99: u64,
    /// 99.9th percentile, ns.
    pub p999: u64,
    /// Largest value, ns.
    pub max: u64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// The ordinary-thread side: collects windows, keeps totals.
pub struct TimingReader {
    ex: Arc<TimingExchange>,
    window: HistogramSet,
    window_cycles: u64,
    total: HistogramSet,
}

/// Timing over some span: the core of the timing JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Cycles in the span.
    pub cycles: u64,
    /// Wake-up lateness against the deadline.
    pub lateness_ns: Percentiles,
    /// Compute time per cycle.
    pub compute_ns: Percentiles,
    /// Time between successive wake-ups.
    pub period_ns: Percentiles,
    /// Periods skipped (no cycle at all).
    pub skipped_periods: u64,
    /// Cycles whose work ended after the next deadline.
    pub overruns: u64,
}

impl TimingReader {
    /// Take every window the writer has handed over. Returns true if there was one.
    pub fn collect(&mut self) -> bool {
        let mut got = false;
        self.window.reset();
        self.window_cycles = 0;
        for i in 0..2 {
            if self.ex.owner[i].load(Ordering::Acquire) == READY {
                // SAFETY: READY sets belong to the reader until marked FREE.
                let set = unsafe { &mut *self.ex.sets[i].get() };
                self.window_cycles += set.lateness.len();
                for (dst, src) in [
                    (&mut self.window.lateness, &set.lateness),
                    (&mut self.window.compute, &set.compute),
                    (&mut self.window.period, &set.period),
                ] {
                    let _ = dst.add(src);
                }
                for (dst, src) in [
                    (&mut self.total.lateness, &set.lateness),
                    (&mut self.total.compute, &set.compute),
                    (&mut self.total.period, &set.period),
                ] {
                    let _ = dst.add(src);
                }
                set.reset();
                self.ex.owner[i].store(FREE, Ordering::Release);
                got = true;
            }
        }
        got
    }

    /// The window(s) taken by the last `collect`.
    pub fn window(&self) -> TimingSummary {
        self.summary_of(&self.window, self.window_cycles)
    }

    /// Everything collected so far.
    pub fn total(&self) -> TimingSummary {
        self.summary_of(&self.total, self.total.lateness.len())
    }

    fn summary_of(&self, set: &HistogramSet, cycles: u64) -> TimingSummary {
        TimingSummary {
            cycles,
            lateness_ns: Percentiles::of(&set.lateness),
            compute_ns: Percentiles::of(&set.compute),
            period_ns: Percentiles::of(&set.period),
            skipped_periods: self.ex.skipped_periods.load(Ordering::Relaxed),
            overruns: self.ex.overruns.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(woke: u64, lateness: u64, skipped: u64) -> Tick {
        Tick {
            deadline_ns: woke - lateness,
            woke_ns: woke,
            lateness_ns: lateness,
            skipped,
        }
    }

    #[test]
    fn windows_cross_to_the_reader_and_add_up() {
        let (mut w, mut r) = TimingExchange::pair();
        for i in 0..1000u64 {
            w.record(&tick(1_000_000 * (i + 1), 20_000 + i, 0), 5_000);
        }
        assert!(!r.collect(), "nothing handed over yet");
        w.publish_window();
        assert!(r.collect());
        assert_eq!(r.window().cycles, 1000);
        let win = r.window();
        assert!((20_000..=21_100).contains(&win.lateness_ns.p50), "{win:?}");
        assert!(win.period_ns.p50.abs_diff(1_000_000) < 2_000);
        // A second window while the reader is slow: the writer keeps filling.
        for i in 0..10u64 {
            w.record(&tick(2_000_000_000 + i, 3_000_000, 2), 5_000);
        }
        w.publish_window();
        assert!(r.collect());
        assert_eq!(r.total().cycles, 1010);
        assert_eq!(r.total().skipped_periods, 20);
        assert!(r.total().lateness_ns.max >= 2_990_000);
    }

    #[test]
    fn timer_counts_skipped_periods_after_a_stall() {
        let mut t = PeriodicTimer::new(1_000_000);
        t.wait();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let tick = t.wait();
        assert!(tick.skipped >= 3, "{tick:?}");
        // The next deadline is in the future again, on the original grid.
        assert!(t.next_deadline_ns() > tick.woke_ns);
        assert_eq!((t.next_deadline_ns() - tick.deadline_ns) % 1_000_000, 0);
    }
}
