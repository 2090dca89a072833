//! The emulated bus in one process: a [`CanBus`] whose other end is a
//! [`DriveSim`] that answers every frame at once. No sockets, no waiting:
//! the servo side ([`mbfc_io::CanRobotIo`]) runs cycle by cycle as fast as
//! the CPU goes, deterministic apart from the heartbeats (which follow the
//! wall clock on both sides). For tests and benchmarks of the CAN logic
//! without the scheduling noise of two processes.

use crate::DriveSim;
use mbfc_can::frame::BusError;
use mbfc_can::transport::{BusName, CanBus, CanError};
use mbfc_can::{CanFrame, MonoTime};
use std::collections::VecDeque;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

/// The servo's end of an in-process bus to a shared [`DriveSim`].
pub struct LoopbackBus {
    sim: Arc<Mutex<DriveSim>>,
    rx: VecDeque<CanFrame>,
    stall: Arc<AtomicU32>,
    held: VecDeque<CanFrame>,
    holding: bool,
}

impl LoopbackBus {
    /// A bus to `sim` (powered on here); keep a clone of the `Arc` to
    /// inject faults or look at the plant.
    pub fn new(sim: Arc<Mutex<DriveSim>>) -> LoopbackBus {
        sim.lock()
            .unwrap_or_else(|e| e.into_inner())
            .power_on(MonoTime::now());
        let mut b = LoopbackBus {
            sim,
            rx: VecDeque::with_capacity(1024),
            stall: Arc::new(AtomicU32::new(0)),
            held: VecDeque::with_capacity(1024),
            holding: false,
        };
        b.pump(None);
        b
    }

    fn pump(&mut self, f: Option<&CanFrame>) {
        let now = MonoTime::now();
        let sim = self.sim.clone();
        let mut s = sim.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(f) = f {
            s.on_frame(f, now);
        }
        s.poll(now);
        self.rx.extend(s.outbox().iter().copied());
        s.clear_outbox();
    }

    fn next(&mut self) -> Result<Option<CanFrame>, CanError> {
        let Some(f) = self.rx.pop_front() else {
            return Ok(None);
        };
        let bus = BusName::Other("loopback");
        match BusError::from_frame(&f) {
            Some(BusError::BusOff) => Err(CanError::BusOff { bus, frame: f }),
            Some(BusError::ErrorPassive { .. }) => Err(CanError::ErrorPassive { bus, frame: f }),
            Some(BusError::NoAck) => Err(CanError::NoAck { bus, frame: f }),
            _ => Ok(Some(f)),
        }
    }

    /// Emulates a drive-sim descheduled over SYNCs: storing `n` into the
    /// returned counter holds the next `n` SYNCs (and every frame after
    /// them) unanswered until one more SYNC arrives; then the whole backlog
    /// is answered at once, in order, *without* discarding the TPDOs whose
    /// synchronous window is over. The servo then receives the answer to
    /// an old SYNC while it waits for the answer to the newest.
    pub fn stall_handle(&self) -> Arc<AtomicU32> {
        self.stall.clone()
    }

    /// Frames waiting for the servo side.
    pub fn queued(&self) -> usize {
        self.rx.len()
    }
}

impl CanBus for LoopbackBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        let sync = f.std_id() == Some(mbfc_can::canopen::cob::SYNC);
        let stall = self.stall.load(Ordering::Relaxed);
        if stall > 0 || self.holding {
            self.held.push_back(*f);
            if sync && stall > 0 {
                self.stall.store(stall - 1, Ordering::Relaxed);
                self.holding = true;
            } else if sync {
                self.holding = false;
                while let Some(g) = self.held.pop_front() {
                    self.pump(Some(&g));
                }
            }
            return Ok(());
        }
        self.pump(Some(f));
        Ok(())
    }

    /// Waits (in 50 µs naps) only while nothing is queued: the answers to
    /// SYNCs, SDOs and NMT commands are queued at once, heartbeats follow the
    /// wall clock.
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        loop {
            if self.rx.is_empty() {
                self.pump(None);
            }
            if !self.rx.is_empty() {
                return self.next();
            }
            let now = MonoTime::now();
            if now >= deadline {
                return Ok(None);
            }
            std::thread::sleep((deadline - now).min(std::time::Duration::from_micros(50)));
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        if self.rx.is_empty() {
            self.pump(None);
        }
        self.next()
    }

    fn as_raw_fd(&self) -> RawFd {
        -1
    }
}
