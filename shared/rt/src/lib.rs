//! Real-time plumbing for the servo and its baseline loop.
//!
//! Nothing here allocates, locks or blocks once set up, except
//! [`PeriodicTimer::wait`], which sleeps until an absolute deadline.

#![deny(missing_docs)]

pub mod alloc;
pub mod clock;
pub mod lifecycle;
pub mod ring;
pub mod setup;
pub mod timing;

pub use clock::now_ns;
pub use lifecycle::Stops;
pub use setup::{FifoError, RtError, RtReport, RtSettings, SchedPolicy};
pub use timing::{PeriodicTimer, Tick, TimingExchange, TimingReader, TimingSummary, TimingWriter};
