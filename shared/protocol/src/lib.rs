//! Every message mbfc processes exchange, the services that carry them and
//! their quality of service, defined once.
//!
//! Messages are `#[repr(C)]`, fixed-size and zero-copy over iceoryx2 shared
//! memory. Type names carry a version (`mbfc::ServoState.v2`): iceoryx2
//! matches name, size and alignment, so a layout change with the same size
//! would still connect unless the name changes. Bump the version with any
//! change of fields.

mod messages;
pub mod runtime;
mod services;
pub mod wire;

pub use messages::*;
pub use services::*;
