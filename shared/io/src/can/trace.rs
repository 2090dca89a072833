//! `--can-trace FILE`: every frame the servo sends and receives, in
//! `candump -L` format, without touching the real-time thread's timing.
//!
//! [`TraceTap`] wraps the bus: each frame (and each fault-level error frame)
//! is pushed with its `CLOCK_MONOTONIC` time into a lock-free ring
//! (`mbfc_rt::ring::spsc_ring`, preallocated); an ordinary thread pops them
//! and writes the file through `mbfc_can::trace::CandumpWriter`. A full ring
//! drops the frame and counts it; nothing in the tap allocates, locks or
//! blocks.

use mbfc_can::trace::{CandumpWriter, unix_now_ns};
use mbfc_can::transport::{CanBus, CanError};
use mbfc_can::{CanFrame, MonoTime};
use mbfc_rt::ring::{Consumer, Producer, spsc_ring};
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Frames the ring holds: about a second of a two-axis bus at 1 kHz.
pub const TRACE_RING: usize = 8192;

#[derive(Clone, Copy)]
struct Record {
    mono_ns: u64,
    frame: CanFrame,
}

/// What the trace thread wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TraceSummary {
    /// The trace file.
    pub path: PathBuf,
    /// Frames written to it.
    pub frames: u64,
    /// Frames the ring had no room for.
    pub dropped: u64,
    /// The first write error, if any (the thread stops writing then).
    pub error: Option<String>,
}

/// The writer thread.
pub struct TraceThread {
    stop: Arc<AtomicBool>,
    frames: Arc<AtomicU64>,
    thread: Option<JoinHandle<TraceSummary>>,
}

impl TraceThread {
    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }

    /// Drains the ring, flushes the file and returns what was written.
    pub fn finish(mut self) -> Option<TraceSummary> {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> Option<TraceSummary> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().and_then(|t| t.join().ok())
    }
}

impl Drop for TraceThread {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

/// A bus that hands a copy of every frame to the trace thread.
pub struct TraceTap<B> {
    inner: B,
    ring: Option<Producer<Record, TRACE_RING>>,
}

impl<B: CanBus> TraceTap<B> {
    /// No trace: frames pass straight through.
    pub fn off(inner: B) -> TraceTap<B> {
        TraceTap { inner, ring: None }
    }

    /// Traces into `path` (created now), named `iface` in each line; the
    /// writer thread runs on `cpu` if given.
    pub fn to_file(
        inner: B,
        path: &Path,
        iface: &str,
        cpu: Option<usize>,
    ) -> std::io::Result<(TraceTap<B>, TraceThread)> {
        let writer = CandumpWriter::create(path, iface)?;
        let (tx, rx) = spsc_ring::<Record, TRACE_RING>();
        let stop = Arc::new(AtomicBool::new(false));
        let frames = Arc::new(AtomicU64::new(0));
        let (stop2, frames2) = (stop.clone(), frames.clone());
        let path = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("mbfc-can-trace".to_string())
            .spawn(move || {
                if let Some(cpu) = cpu {
                    let _ = mbfc_rt::setup::pin_current_thread(cpu);
                }
                // Lowest ordinary priority: it shares its CPU with the
                // soft-real-time processes (and the drive-sim).
                // SAFETY: plain syscall on this thread's own id.
                unsafe {
                    libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 19);
                }
                write_loop(writer, rx, &stop2, &frames2, path)
            })?;
        Ok((
            TraceTap {
                inner,
                ring: Some(tx),
            },
            TraceThread {
                stop,
                frames,
                thread: Some(thread),
            },
        ))
    }

    /// The wrapped bus.
    pub fn inner(&self) -> &B {
        &self.inner
    }

    fn record(&mut self, frame: &CanFrame) {
        if let Some(r) = &mut self.ring {
            let _ = r.push(Record {
                mono_ns: MonoTime::now().as_nanos(),
                frame: *frame,
            });
        }
    }

    fn record_result(&mut self, r: &Result<Option<CanFrame>, CanError>) {
        match r {
            Ok(Some(f)) => self.record(f),
            Err(
                CanError::BusOff { frame, .. }
                | CanError::ErrorPassive { frame, .. }
                | CanError::NoAck { frame, .. },
            ) => {
                let f = *frame;
                self.record(&f)
            }
            _ => {}
        }
    }
}

impl<B: CanBus> CanBus for TraceTap<B> {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        let r = self.inner.send(f);
        if r.is_ok() {
            self.record(f);
        }
        r
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        let r = self.inner.recv_until(deadline);
        self.record_result(&r);
        r
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        let r = self.inner.try_recv();
        self.record_result(&r);
        r
    }

    fn as_raw_fd(&self) -> RawFd {
        self.inner.as_raw_fd()
    }

    fn flush(&mut self) -> Result<(), CanError> {
        self.inner.flush()
    }
}

fn write_loop(
    mut writer: CandumpWriter<std::fs::File>,
    mut rx: Consumer<Record, TRACE_RING>,
    stop: &AtomicBool,
    frames: &AtomicU64,
    path: PathBuf,
) -> TraceSummary {
    // candump stamps wall-clock time; the tap stamps CLOCK_MONOTONIC.
    let offset = unix_now_ns().saturating_sub(MonoTime::now().as_nanos());
    let mut error = None;
    loop {
        let stopping = stop.load(Ordering::SeqCst);
        let mut any = false;
        while let Some(rec) = rx.pop() {
            any = true;
            if error.is_none() {
                match writer.write_frame(rec.mono_ns + offset, &rec.frame) {
                    Ok(()) => {
                        frames.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => error = Some(e.to_string()),
                }
            }
        }
        if stopping {
            break;
        }
        if !any {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    if let Err(e) = writer.flush()
        && error.is_none()
    {
        error = Some(e.to_string());
    }
    TraceSummary {
        path,
        frames: frames.load(Ordering::Relaxed),
        dropped: rx.dropped(),
        error,
    }
}
