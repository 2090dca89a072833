//! Virtual CANopen devices for simulators and tests: a CiA 402 drive
//! ([`drive::VirtualDrive`]) and a sensor node
//! ([`sensor::VirtualSensorNode`]).
//!
//! Both are a [`node::Node`]: the behaviour every CANopen device shares
//! (NMT, heartbeat, the SDO server, PDOs as configured, EMCY, fault
//! injection) around the device's own [`node::Application`]. What objects
//! a device has, and how they may be accessed and mapped, is its
//! [`dictionary::Dictionary`]; the communication objects' values and
//! rules are in `comm`.

mod comm;
pub mod dictionary;
pub mod drive;
pub mod node;
mod pdo;
pub mod sensor;

use crate::frame::CanFrame;

/// Frames a device queued for transmission (fixed capacity, no allocation).
#[derive(Clone, Debug)]
pub struct Outbox {
    frames: [CanFrame; Outbox::CAPACITY],
    len: usize,
    dropped: u32,
}

impl Default for Outbox {
    fn default() -> Self {
        Outbox::new()
    }
}

impl Outbox {
    /// Frames held at most; further pushes are counted in [`dropped`](Self::dropped).
    pub const CAPACITY: usize = 32;

    /// An empty outbox.
    pub const fn new() -> Outbox {
        Outbox {
            frames: [CanFrame::from_array(0, 0, [0; 8]); Outbox::CAPACITY],
            len: 0,
            dropped: 0,
        }
    }

    /// Queues a frame.
    pub fn push(&mut self, f: CanFrame) {
        if self.len < Self::CAPACITY {
            self.frames[self.len] = f;
            self.len += 1;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }

    /// The queued frames, oldest first.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }

    /// Number of queued frames.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True if nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Empties the outbox.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Frames lost to a full outbox.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }
}
