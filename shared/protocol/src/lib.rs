//! Every message mbfc processes exchange, the services that carry them and
//! their quality of service, defined once.
//!
//! Messages are `#[repr(C)]`, fixed-size and zero-copy over iceoryx2 shared
//! memory. Type names carry a version (`mbfc::ServoState.v2`): iceoryx2
//! matches name, size and alignment, so a layout change with the same size
//! would still connect unless the name changes. Bump the version with any
//! change of fields.

#![deny(missing_docs)]

mod messages;
pub mod runtime;
mod services;
pub mod wire;

pub use messages::*;
pub use services::*;

/// A random id for a process's run (a bridge's sender id, a master's
/// stream), so its peers tell a restarted process from the one before,
/// whatever the clocks of the PCs. Never zero.
pub fn random_id() -> u64 {
    let mut bytes = [0u8; 8];
    if std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes))
        .is_err()
    {
        // No /dev/urandom: the time and the pid differ between runs anyway.
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        bytes = (t ^ (u64::from(std::process::id()) << 32)).to_le_bytes();
    }
    u64::from_le_bytes(bytes) | 1
}
