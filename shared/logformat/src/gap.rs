//! The logger's own record of a break in a topic's sequence numbers.

use crate::{EnumDesc, Logged};
use mbfc_protocol::Sequenced;
use serde::Serialize;

/// What a sequence check found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum GapKind {
    /// Messages are missing: overwritten in the shared-memory buffer while the
    /// logger was not draining, or dropped by the logger's own full queue.
    Gap,
    /// The publisher started again (its seq went back): not a loss.
    Restart,
}

impl GapKind {
    /// The kind's name in the log (`gap`, `restart`).
    pub fn name(self) -> &'static str {
        match self {
            GapKind::Gap => "gap",
            GapKind::Restart => "restart",
        }
    }

    /// The kind of a logged code.
    pub fn from_code(code: u64) -> Option<GapKind> {
        match code {
            0 => Some(GapKind::Gap),
            1 => Some(GapKind::Restart),
            _ => None,
        }
    }
}

/// A message of `/logger/gaps`: a gap (messages missing from the log) or a
/// publisher restart (seq went back; nothing lost).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct GapEvent {
    /// The logger's count of these events, from 1.
    pub seq: u64,
    /// t_ns of the message that revealed the break (the first after it), CLOCK_MONOTONIC ns.
    pub t_ns: u64,
    /// A gap or a restart.
    pub kind: GapKind,
    /// The topic's channel, e.g. /servo/state.
    pub topic: &'static str,
    /// The seq that should have come next…
    pub expected_seq: u64,
    /// …and the one that came (after a gap: the first one logged again).
    pub got_seq: u64,
    /// Messages absent from the topic's channel because of this break (a
    /// gap: got_seq − expected_seq; a restart: only what the logger dropped itself).
    pub missing: u64,
    /// How many of those the logger itself dropped (its write queue was full).
    pub logger_dropped: u64,
    /// When the logger noticed, CLOCK_MONOTONIC ns.
    pub detected_ns: u64,
}

impl Sequenced for GapEvent {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t_ns(&self) -> u64 {
        self.t_ns
    }
}

impl Logged for GapEvent {
    fn type_name() -> &'static str {
        "mbfc::LoggerGap.v1"
    }
    fn template() -> Self {
        GapEvent {
            seq: 0,
            t_ns: 0,
            kind: GapKind::Gap,
            topic: "",
            expected_seq: 0,
            got_seq: 0,
            missing: 0,
            logger_dropped: 0,
            detected_ns: 0,
        }
    }
    fn enums() -> Vec<(&'static str, EnumDesc)> {
        vec![(
            "kind",
            EnumDesc::from_codes(
                "GapKind",
                [GapKind::Gap, GapKind::Restart]
                    .into_iter()
                    .map(|k| (k as u8, k.name())),
            ),
        )]
    }
}
