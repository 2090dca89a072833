//! The log's format, one definition for the writer (`mbfc logger`) and the
//! readers (`mbfc report`, `mbfc faults`): which channels a log has, the
//! protobuf schema of each, derived from the protocol's Rust types by their
//! `serde::Serialize` derive (field names, order and types; the docs and
//! units are the protocol's doc comments), the encoder, and reading a log
//! back with every CRC checked.
//!
//! Log times are Unix epoch nanoseconds, as Foxglove expects; each
//! message's `t_ns` field keeps its CLOCK_MONOTONIC publish time.

#![deny(missing_docs)]

pub mod decode;
pub mod gap;
pub mod pb;
pub mod read;
pub mod schema;
pub mod ser;
pub mod typed;

pub use gap::{GapEvent, GapKind};
pub use mbfc_config::FloatWidth;
pub use schema::{EnumDesc, Kind, MessageDesc, Schema};
pub use ser::{EncodeError, Encoder};

use iceoryx2::prelude::ZeroCopySend;
use mbfc_config::ControllerKind;
use mbfc_protocol::{
    self as proto, ForceCommand, HandSource, HandState, LinkStatus, ModeCommand, ModeRequest,
    OperatorCommand, PeerState, Sequenced, ServoMode, ServoState, SiteRole, SupervisorStatus,
    SystemState, TimingReport,
};
use serde::Serialize;

/// A message type the log records.
pub trait Logged: Serialize + Sequenced {
    /// The versioned type name (`mbfc::ServoState.v2`): the schema is `mbfc.v2.ServoState`.
    fn type_name() -> &'static str;
    /// Any value: the schema is the walk of it.
    fn template() -> Self;
    /// The integer fields that hold an enum's code, and that enum.
    fn enums() -> Vec<(&'static str, EnumDesc)> {
        Vec::new()
    }
    /// The fields whose floats the log keeps exact (`double`) whatever
    /// `logger.floats` says: inputs of the servo's core computed in f64
    /// (the master's command), so `mbfc replay` can step a core over them
    /// to the bit. The robot's readings need none: the robot I/O reads
    /// them at f32 (`mbfc_io::Readings`), which a `float` holds whole.
    fn exact() -> &'static [&'static str] {
        &[]
    }
}

/// The schema of `T`'s messages.
pub fn schema<T: Logged>(floats: FloatWidth) -> Schema {
    schema::describe_exact(
        &T::template(),
        T::type_name(),
        floats,
        T::exact(),
        &T::enums(),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", T::type_name()))
}

/// `msg` as the log writes it (its exact fields as `double`).
pub fn encode<'e, T: Logged>(enc: &'e mut Encoder, msg: &T) -> Result<&'e [u8], EncodeError> {
    enc.encode_exact(msg, T::exact())
}

/// ForceCommand's fields that the servo's core reads.
pub const FORCE_COMMAND_EXACT: [&str; 4] = ["fd", "x_master", "xd_master", "e_in"];

fn servo_mode() -> EnumDesc {
    EnumDesc::from_codes(
        "ServoMode",
        (0..=u8::MAX).filter_map(|c| ServoMode::from_u8(c).map(|m| (c, m.name()))),
    )
}

fn controller() -> EnumDesc {
    EnumDesc::from_codes(
        "Controller",
        ControllerKind::ALL.iter().map(|k| (k.code(), k.name())),
    )
}

fn mode_request() -> EnumDesc {
    EnumDesc::from_codes(
        "ModeRequest",
        (0..=u8::MAX).filter_map(|c| ModeRequest::from_u8(c).map(|m| (c, m.name()))),
    )
}

fn system_state() -> EnumDesc {
    EnumDesc::from_codes(
        "SystemState",
        SystemState::ALL.iter().map(|s| (*s as u8, s.name())),
    )
}

macro_rules! protocol_type {
    ($t:ty, $template:expr, [$(($field:literal, $enum:expr)),*]) => {
        protocol_type!($t, $template, [$(($field, $enum)),*], &[]);
    };
    ($t:ty, $template:expr, [$(($field:literal, $enum:expr)),*], $exact:expr) => {
        impl Logged for $t {
            fn type_name() -> &'static str {
                // SAFETY: type_name only returns the #[type_name] string.
                unsafe { <$t as ZeroCopySend>::type_name() }
            }
            fn template() -> Self {
                $template
            }
            fn enums() -> Vec<(&'static str, EnumDesc)> {
                vec![$(($field, $enum)),*]
            }
            fn exact() -> &'static [&'static str] {
                $exact
            }
        }
    };
}

protocol_type!(
    ServoState,
    ServoState::default(),
    [("mode", servo_mode()), ("controller", controller())]
);
protocol_type!(TimingReport, TimingReport::default(), []);
protocol_type!(
    ForceCommand,
    ForceCommand::default(),
    [],
    &FORCE_COMMAND_EXACT
);
protocol_type!(
    ModeCommand,
    ModeCommand::default(),
    [("request", mode_request()), ("controller", controller())]
);
protocol_type!(
    OperatorCommand,
    OperatorCommand::default(),
    [("request", mode_request()), ("controller", controller())]
);
protocol_type!(
    SupervisorStatus,
    SupervisorStatus::default(),
    [("state", system_state())]
);

protocol_type!(
    LinkStatus,
    LinkStatus::default(),
    [("site", site_role()), ("peer", peer_state())]
);

protocol_type!(HandState, HandState::default(), [("source", hand_source())]);

fn hand_source() -> EnumDesc {
    EnumDesc::from_codes(
        "HandSource",
        HandSource::ALL.iter().map(|s| (*s as u8, s.name())),
    )
}

fn site_role() -> EnumDesc {
    EnumDesc::from_codes(
        "SiteRole",
        (0..=u8::MAX).filter_map(|c| SiteRole::from_u8(c).map(|s| (c, s.name()))),
    )
}

fn peer_state() -> EnumDesc {
    EnumDesc::from_codes(
        "PeerState",
        (0..=u8::MAX).filter_map(|c| PeerState::from_u8(c).map(|s| (c, s.name()))),
    )
}

/// The logger's own channel: one message per gap or publisher restart.
pub const GAPS_TOPIC: &str = "/logger/gaps";
/// The arm's frames: base → link1 → link2 → tool (`foxglove.FrameTransforms`).
pub const TF_TOPIC: &str = "/tf";
/// The links and the wall (`foxglove.SceneUpdate`), re-sent every second.
pub const SCENE_ARM_TOPIC: &str = "/scene/arm";
/// Fd and Fe as arrows at the tool (`foxglove.SceneUpdate`).
pub const SCENE_FORCES_TOPIC: &str = "/scene/forces";
/// The processes' log lines (`foxglove.Log`).
pub const LOG_TOPIC: &str = "/log";

/// How many data channels a log has.
pub const N_DATA_CHANNELS: usize = 10;

/// The data channels in the order the logger registers them: the topics,
/// then the logger's gap records.
pub const DATA_TOPICS: [&str; N_DATA_CHANNELS] = [
    proto::SERVO_STATE.log_topic,
    proto::SERVO_TIMING.log_topic,
    proto::FORCE_COMMAND.log_topic,
    proto::MODE_COMMAND.log_topic,
    proto::SUPERVISOR_STATUS.log_topic,
    proto::OPERATOR_COMMAND.log_topic,
    proto::LINK_STATUS.log_topic,
    proto::HAND_DEVICE.log_topic,
    proto::MASTER_HAND.log_topic,
    GAPS_TOPIC,
];

/// The iceoryx2 service of each data channel (none for the gap records).
pub const DATA_SERVICES: [Option<&str>; N_DATA_CHANNELS] = [
    Some(proto::SERVO_STATE.service),
    Some(proto::SERVO_TIMING.service),
    Some(proto::FORCE_COMMAND.service),
    Some(proto::MODE_COMMAND.service),
    Some(proto::SUPERVISOR_STATUS.service),
    Some(proto::OPERATOR_COMMAND.service),
    Some(proto::LINK_STATUS.service),
    Some(proto::HAND_DEVICE.service),
    Some(proto::MASTER_HAND.service),
    None,
];

/// The views for people (Foxglove's well-known schemas), in the file and the live view.
pub const VIEW_TOPICS: [&str; 4] = [TF_TOPIC, SCENE_ARM_TOPIC, SCENE_FORCES_TOPIC, LOG_TOPIC];

/// The schemas of [`DATA_TOPICS`], in that order.
pub fn data_schemas(floats: FloatWidth) -> [Schema; N_DATA_CHANNELS] {
    [
        schema::<ServoState>(floats),
        schema::<TimingReport>(floats),
        schema::<ForceCommand>(floats),
        schema::<ModeCommand>(floats),
        schema::<SupervisorStatus>(floats),
        schema::<OperatorCommand>(floats),
        schema::<LinkStatus>(floats),
        schema::<HandState>(floats),
        schema::<HandState>(floats),
        schema::<GapEvent>(floats),
    ]
}

/// Names of the codes in the messages, for people (unknown codes say so).
pub fn mode_name(code: u8) -> &'static str {
    ServoMode::from_u8(code).map_or("unknown", ServoMode::name)
}

/// The name of a controller code (`ServoState::controller`).
pub fn controller_name(code: u8) -> &'static str {
    ControllerKind::from_code(code).map_or("unknown", ControllerKind::name)
}

/// The name of a system state code (`SupervisorStatus::state`).
pub fn state_name(code: u8) -> &'static str {
    SystemState::from_u8(code).map_or("unknown", SystemState::name)
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod typed_tests;
