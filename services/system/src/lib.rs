//! Orchestration of an mbfc system: its processes started in order as
//! subcommands of the `mbfc` binary, watched through a monitoring
//! subscriber, stopped in order; `mbfc run`'s run folder and summary; the
//! fault matrix; operator requests. The `mbfc` command and the top-level
//! tests use the same code.

pub mod ctl;
mod error;
pub mod faults;
pub mod monitor;
mod process;
pub mod run;
pub mod system;
mod terminal;

pub use error::SystemError;
pub use monitor::Monitor;
pub use process::{Proc, SpawnOptions};
pub use run::{RunOptions, RunOutcome};
pub use system::{StartOptions, System};
