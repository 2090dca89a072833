//! The wire encoding between two sites (over Zenoh, by the bridges).
//!
//! Shared memory carries the `#[repr(C)]` structs as they are; between two
//! PCs that layout is not a contract (compiler, padding, endianness). On the
//! wire every message is an [envelope](Envelope) followed by its fields one
//! after the other, in the order of [`Wire::FIELDS`], each little-endian,
//! with no padding: `u8` 1 byte, `u32` 4, `u64` 8, `f64` 8 (IEEE 754
//! binary64), arrays element by element. `docs/wire.md` has a table per
//! message (a test checks it against [`markdown_table`]).
//!
//! The envelope carries the message's versioned type name (the same as its
//! iceoryx2 type name): a receiver that expects another version refuses the
//! message and names both ([`WireError::OtherVersion`]).

use std::fmt;

/// The envelope's magic bytes.
pub const MAGIC: [u8; 4] = *b"MBFC";
/// The envelope's own layout version.
pub const ENVELOPE_VERSION: u16 = 1;
/// Bytes of the envelope before the type name.
pub const ENVELOPE_FIXED: usize = 21;
/// The longest type name an envelope carries.
pub const MAX_TYPE_NAME: usize = 64;

/// What a field is on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireKind {
    /// One byte.
    U8,
    /// Four bytes, little-endian.
    U32,
    /// Eight bytes, little-endian.
    U64,
    /// An IEEE 754 double, eight bytes, little-endian.
    F64,
}

impl WireKind {
    /// Bytes of one value on the wire.
    pub const fn size(self) -> usize {
        match self {
            WireKind::U8 => 1,
            WireKind::U32 => 4,
            WireKind::U64 | WireKind::F64 => 8,
        }
    }

    /// The Rust type's name, for schemas and errors.
    pub fn name(self) -> &'static str {
        match self {
            WireKind::U8 => "u8",
            WireKind::U32 => "u32",
            WireKind::U64 => "u64",
            WireKind::F64 => "f64",
        }
    }
}

/// One field of a message on the wire: `count` values of `kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireField {
    /// The struct field's name.
    pub name: &'static str,
    /// The type of each value.
    pub kind: WireKind,
    /// 1 for a scalar, N for `[T; N]`.
    pub count: usize,
}

/// A value that can be a message field.
pub trait WireValue: Sized {
    /// The type of each value.
    const KIND: WireKind;
    /// Values of `KIND` it takes: 1 for a scalar, N for `[T; N]`.
    const COUNT: usize;
    /// Append the value's bytes.
    fn put(&self, w: &mut Writer<'_>);
    /// Read the value back (the reader holds enough bytes).
    fn take(r: &mut Reader<'_>) -> Self;
    /// The value, to be written in place.
    fn field_mut(&mut self) -> FieldMut<'_>;
    /// Consecutive values, to be written in place (an array's elements).
    fn slice_mut(values: &mut [Self]) -> FieldMut<'_>;
}

/// One field of a message, borrowed to be written in place: how a log
/// reader fills a message field by field, from the message's own field list
/// ([`Fields`]) rather than one of its own.
#[derive(Debug, PartialEq)]
pub enum FieldMut<'a> {
    /// A `u8`.
    U8(&'a mut u8),
    /// A `u32`.
    U32(&'a mut u32),
    /// A `u64`.
    U64(&'a mut u64),
    /// An `f64`.
    F64(&'a mut f64),
    /// An array of `u8` (nested arrays flattened).
    U8s(&'a mut [u8]),
    /// An array of `u32`.
    U32s(&'a mut [u32]),
    /// An array of `u64`.
    U64s(&'a mut [u64]),
    /// An array of `f64`.
    F64s(&'a mut [f64]),
}

macro_rules! scalar {
    ($($t:ty => $kind:ident, $many:ident),*) => {$(
        impl WireValue for $t {
            const KIND: WireKind = WireKind::$kind;
            const COUNT: usize = 1;
            fn put(&self, w: &mut Writer<'_>) {
                w.bytes(&self.to_le_bytes());
            }
            fn take(r: &mut Reader<'_>) -> Self {
                <$t>::from_le_bytes(r.array())
            }
            fn field_mut(&mut self) -> FieldMut<'_> {
                FieldMut::$kind(self)
            }
            fn slice_mut(values: &mut [Self]) -> FieldMut<'_> {
                FieldMut::$many(values)
            }
        }
    )*};
}
scalar!(u8 => U8, U8s, u32 => U32, U32s, u64 => U64, U64s, f64 => F64, F64s);

impl<T: WireValue + Copy + Default, const N: usize> WireValue for [T; N] {
    const KIND: WireKind = T::KIND;
    const COUNT: usize = N * T::COUNT;
    fn put(&self, w: &mut Writer<'_>) {
        for v in self {
            v.put(w);
        }
    }
    fn take(r: &mut Reader<'_>) -> Self {
        let mut out = [T::default(); N];
        for v in &mut out {
            *v = T::take(r);
        }
        out
    }
    fn field_mut(&mut self) -> FieldMut<'_> {
        T::slice_mut(self)
    }
    fn slice_mut(values: &mut [Self]) -> FieldMut<'_> {
        T::slice_mut(values.as_flattened_mut())
    }
}

/// Writes one field of a message in place.
pub type FieldAccess<T> = fn(&mut T) -> FieldMut<'_>;

/// A message's fields by name, each writable in place: declared once with
/// the message (by `wire!`, or by `fields!` for a message that has no
/// wire encoding), so no reader keeps a field list of its own.
pub trait Fields: Sized + 'static {
    /// Every field of the struct, in declaration order.
    const FIELDS_MUT: &'static [(&'static str, FieldAccess<Self>)];
}

/// [`Fields`] for `$t`: list every field of the struct (a test compares the
/// list with the message's log schema, which serde derives from the struct).
macro_rules! fields {
    ($t:ident { $($field:ident),* $(,)? }) => {
        impl $crate::wire::Fields for $t {
            const FIELDS_MUT: &'static [(&'static str, $crate::wire::FieldAccess<Self>)] = &[$(
                (stringify!($field), |m: &mut $t| {
                    $crate::wire::WireValue::field_mut(&mut m.$field)
                }),
            )*];
        }
    };
}
pub(crate) use fields;

/// Writes into a buffer sized by the caller ([`Wire::LEN`]).
pub struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
}

/// Reads from a payload whose length was checked against [`Wire::LEN`].
pub struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
}

/// A message with a defined wire encoding.
pub trait Wire: Sized {
    /// The versioned type name, the same as the iceoryx2 type name.
    const TYPE_NAME: &'static str;
    /// The fields in wire order.
    const FIELDS: &'static [WireField];
    /// Payload bytes.
    const LEN: usize;
    /// Append every field's bytes, in wire order.
    fn put_fields(&self, w: &mut Writer<'_>);
    /// Read every field back, in wire order (the reader holds `LEN` bytes).
    fn take_fields(r: &mut Reader<'_>) -> Self;
}

/// The wire encoding of `$t`: every field, in this order. A field of the
/// struct missing here does not compile (the struct literal is complete).
macro_rules! wire {
    ($t:ident = $name:literal { $($field:ident : $ty:ty),* $(,)? }) => {
        impl $crate::wire::Wire for $t {
            const TYPE_NAME: &'static str = $name;
            const FIELDS: &'static [$crate::wire::WireField] = &[$(
                $crate::wire::WireField {
                    name: stringify!($field),
                    kind: <$ty as $crate::wire::WireValue>::KIND,
                    count: <$ty as $crate::wire::WireValue>::COUNT,
                },
            )*];
            const LEN: usize = 0 $(+ <$ty as $crate::wire::WireValue>::KIND.size()
                * <$ty as $crate::wire::WireValue>::COUNT)*;
            fn put_fields(&self, w: &mut $crate::wire::Writer<'_>) {
                $(<$ty as $crate::wire::WireValue>::put(&self.$field, w);)*
            }
            fn take_fields(r: &mut $crate::wire::Reader<'_>) -> Self {
                $t { $($field: <$ty as $crate::wire::WireValue>::take(r),)* }
            }
        }
        $crate::wire::fields!($t { $($field),* });
    };
}
pub(crate) use wire;

/// Why bytes from the network were not a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WireError {
    /// Not an mbfc envelope (wrong magic, or cut short).
    NotAnEnvelope {
        /// Bytes received.
        len: usize,
    },
    /// An envelope layout this build does not read.
    EnvelopeVersion {
        /// The envelope version received.
        got: u16,
    },
    /// The peer sends another version of the message (or another message).
    OtherVersion {
        /// The type name this build speaks.
        expected: &'static str,
        /// The type name received.
        got: String,
    },
    /// The right name with a payload of the wrong length.
    Length {
        /// The message's type name.
        name: &'static str,
        /// Payload bytes of this build's encoding.
        expected: usize,
        /// Payload bytes received.
        got: usize,
    },
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WireError::NotAnEnvelope { len } => {
                write!(f, "{len} bytes that are not an mbfc wire envelope")
            }
            WireError::EnvelopeVersion { got } => write!(
                f,
                "wire envelope version {got}; this build reads version {ENVELOPE_VERSION}"
            ),
            WireError::OtherVersion { expected, got } => write!(
                f,
                "the peer sends {got}; this build speaks {expected}: refused"
            ),
            WireError::Length {
                name,
                expected,
                got,
            } => write!(
                f,
                "{name} with a {got}-byte payload; the encoding has {expected} bytes"
            ),
        }
    }
}

impl std::error::Error for WireError {}

/// The envelope around every message on the wire.
///
/// | offset | size | field |
/// |---|---|---|
/// | 0 | 4 | magic `MBFC` |
/// | 4 | 2 | envelope version (u16, 1) |
/// | 6 | 2 | payload length L (u16) |
/// | 8 | 8 | sender: a random id per bridge start (u64) |
/// | 16 | 4 | epoch: + 1 each time the stream's source restarted (u32) |
/// | 20 | 1 | n: type name length |
/// | 21 | n | type name, ASCII (`mbfc::ServoState.v2`) |
/// | 21 + n | L | the message's fields |
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope<'a> {
    /// The sending bridge's random id, drawn at its start.
    pub sender: u64,
    /// + 1 each time the stream's source restarted.
    pub epoch: u32,
    /// The message's versioned type name (`mbfc::ServoState.v4`).
    pub type_name: &'a str,
    /// The message's fields, [`Wire::LEN`] bytes for the right type.
    pub payload: &'a [u8],
}

impl<'a> Envelope<'a> {
    /// Split bytes into the envelope's fields (not yet the message).
    pub fn parse(bytes: &'a [u8]) -> Result<Envelope<'a>, WireError> {
        let bad = WireError::NotAnEnvelope { len: bytes.len() };
        if bytes.len() < ENVELOPE_FIXED || bytes[..4] != MAGIC {
            return Err(bad);
        }
        let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
        let version = u16_at(4);
        if version != ENVELOPE_VERSION {
            return Err(WireError::EnvelopeVersion { got: version });
        }
        let len = u16_at(6) as usize;
        let sender = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        let epoch = u32::from_le_bytes(bytes[16..20].try_into().expect("4 bytes"));
        let n = bytes[20] as usize;
        let name_end = ENVELOPE_FIXED + n;
        if bytes.len() != name_end + len {
            return Err(bad);
        }
        let type_name = std::str::from_utf8(&bytes[ENVELOPE_FIXED..name_end]).map_err(|_| bad)?;
        Ok(Envelope {
            sender,
            epoch,
            type_name,
            payload: &bytes[name_end..],
        })
    }

    /// The message, if it is a `T` of this version.
    pub fn decode<T: Wire>(&self) -> Result<T, WireError> {
        if self.type_name != T::TYPE_NAME {
            return Err(WireError::OtherVersion {
                expected: T::TYPE_NAME,
                got: self.type_name.to_string(),
            });
        }
        if self.payload.len() != T::LEN {
            return Err(WireError::Length {
                name: T::TYPE_NAME,
                expected: T::LEN,
                got: self.payload.len(),
            });
        }
        Ok(T::take_fields(&mut Reader {
            buf: self.payload,
            at: 0,
        }))
    }
}

/// Bytes of `T`'s envelope and payload.
pub fn encoded_len<T: Wire>(type_name: &str) -> usize {
    ENVELOPE_FIXED + type_name.len() + T::LEN
}

/// Encode `msg` under `T::TYPE_NAME` into `out` (cleared first).
///
/// ```
/// use mbfc_protocol::wire::{Envelope, WireError, encode, encoded_len, Wire};
/// use mbfc_protocol::{ForceCommand, ServoState};
///
/// let cmd = ForceCommand { seq: 7, task_dim: 2, fd: [5.0, 0.0, 0.0], ..Default::default() };
/// let mut bytes = Vec::new();
/// encode(&cmd, 0xfeed, 1, &mut bytes);
/// assert_eq!(bytes.len(), encoded_len::<ForceCommand>(ForceCommand::TYPE_NAME));
///
/// let envelope = Envelope::parse(&bytes).unwrap();
/// assert_eq!((envelope.sender, envelope.epoch), (0xfeed, 1));
/// assert_eq!(envelope.decode::<ForceCommand>().unwrap(), cmd);
/// // Read as another message, it is refused, naming both.
/// assert!(matches!(
///     envelope.decode::<ServoState>(),
///     Err(WireError::OtherVersion { .. })
/// ));
/// assert!(Envelope::parse(&bytes[..10]).is_err(), "cut short");
/// ```
pub fn encode<T: Wire>(msg: &T, sender: u64, epoch: u32, out: &mut Vec<u8>) {
    encode_as(msg, T::TYPE_NAME, sender, epoch, out);
}

/// Encode `msg` under another type name: only for compatibility tests (a
/// peer built from a newer tree).
pub fn encode_as<T: Wire>(msg: &T, type_name: &str, sender: u64, epoch: u32, out: &mut Vec<u8>) {
    assert!(
        type_name.len() <= MAX_TYPE_NAME && T::LEN <= u16::MAX as usize,
        "type name or payload too long for an envelope"
    );
    out.clear();
    out.resize(encoded_len::<T>(type_name), 0);
    out[..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&ENVELOPE_VERSION.to_le_bytes());
    out[6..8].copy_from_slice(&(T::LEN as u16).to_le_bytes());
    out[8..16].copy_from_slice(&sender.to_le_bytes());
    out[16..20].copy_from_slice(&epoch.to_le_bytes());
    out[20] = type_name.len() as u8;
    let name_end = ENVELOPE_FIXED + type_name.len();
    out[ENVELOPE_FIXED..name_end].copy_from_slice(type_name.as_bytes());
    msg.put_fields(&mut Writer {
        buf: &mut out[name_end..],
        at: 0,
    });
}

/// The documentation table of `T`: offset, size, type and name of each field.
pub fn markdown_table<T: Wire>() -> String {
    let mut s = format!(
        "### `{}` ({} bytes)\n\n| offset | size | type | field |\n|---:|---:|---|---|\n",
        T::TYPE_NAME,
        T::LEN
    );
    let mut at = 0;
    for f in T::FIELDS {
        let size = f.kind.size() * f.count;
        let ty = if f.count == 1 {
            f.kind.name().to_string()
        } else {
            format!("{}[{}]", f.kind.name(), f.count)
        };
        s.push_str(&format!("| {at} | {size} | {ty} | {} |\n", f.name));
        at += size;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        BridgeEcho, ForceCommand, HandState, OperatorCommand, ServoState, SupervisorStatus,
    };
    use iceoryx2::prelude::ZeroCopySend;

    fn sample_state() -> ServoState {
        let mut s = ServoState {
            seq: 42,
            t_ns: 0x0102_0304_0506_0708,
            faults: 0xA5,
            mode: 1,
            cmd_age_ms: 1.5,
            // Not NaN (the default): NaN is never equal to itself.
            energy_j: -0.25,
            ..ServoState::default()
        };
        s.x = [0.25, -0.4, 0.0];
        s.fe = [-6.5, 0.125, 0.0];
        s.q[5] = 3.0;
        s
    }

    #[test]
    fn names_are_the_shared_memory_type_names() {
        // SAFETY: type_name only returns the attribute string.
        unsafe {
            assert_eq!(
                ServoState::TYPE_NAME,
                <ServoState as ZeroCopySend>::type_name()
            );
            assert_eq!(
                ForceCommand::TYPE_NAME,
                <ForceCommand as ZeroCopySend>::type_name()
            );
            assert_eq!(
                OperatorCommand::TYPE_NAME,
                <OperatorCommand as ZeroCopySend>::type_name()
            );
            assert_eq!(
                SupervisorStatus::TYPE_NAME,
                <SupervisorStatus as ZeroCopySend>::type_name()
            );
            assert_eq!(
                BridgeEcho::TYPE_NAME,
                <BridgeEcho as ZeroCopySend>::type_name()
            );
        }
    }

    #[test]
    fn every_message_comes_back_as_it_went() {
        let mut buf = Vec::new();
        let s = sample_state();
        encode(&s, 7, 3, &mut buf);
        assert_eq!(buf.len(), encoded_len::<ServoState>(ServoState::TYPE_NAME));
        let env = Envelope::parse(&buf).unwrap();
        assert_eq!(
            (env.sender, env.epoch, env.type_name),
            (7, 3, ServoState::TYPE_NAME)
        );
        assert_eq!(env.decode::<ServoState>().unwrap(), s);

        let mut status = SupervisorStatus::default();
        status.set_reason("master lost; disabled");
        encode(&status, 1, 0, &mut buf);
        let back = Envelope::parse(&buf)
            .unwrap()
            .decode::<SupervisorStatus>()
            .unwrap();
        assert_eq!(back.reason(), "master lost; disabled");
        let op = OperatorCommand {
            seq: 3,
            t_ns: 9,
            request: 1,
            controller: 2,
        };
        encode(&op, 1, 0, &mut buf);
        assert_eq!(
            Envelope::parse(&buf)
                .unwrap()
                .decode::<OperatorCommand>()
                .unwrap(),
            op
        );
        // No padding: the payload is the sum of the fields.
        assert_eq!(OperatorCommand::LEN, 18);
        assert_eq!(
            ServoState::LEN,
            10 * 8 + 4 * 2 + 4 + 8 * 2 + 8 * 7 * 4 + 8 * 3 * 4 + 8 * 3 + 8 * 5
                // v4: the replay's inputs (five u64, two u32).
                + 8 * 5
                + 4 * 2
        );
    }

    #[test]
    fn the_bytes_are_little_endian_field_by_field() {
        let cmd = ForceCommand {
            seq: 1,
            t_ns: 0x1122_3344_5566_7788,
            stream: 3,
            state_seq: 2,
            task_dim: 2,
            kind: 1,
            fd: [-1.0, 0.5, 0.0],
            x_master: [0.0; 3],
            xd_master: [0.0; 3],
            e_in: 0.25,
            hand_force: [0.0; 3],
            ..ForceCommand::default()
        };
        let mut buf = Vec::new();
        encode(&cmd, 0xAABB, 1, &mut buf);
        let name = ForceCommand::TYPE_NAME.as_bytes();
        let mut want = b"MBFC".to_vec();
        want.extend([1, 0]); // envelope version
        want.extend((ForceCommand::LEN as u16).to_le_bytes());
        want.extend([0xBB, 0xAA, 0, 0, 0, 0, 0, 0]); // sender
        want.extend([1, 0, 0, 0]); // epoch
        want.push(name.len() as u8);
        want.extend(name);
        want.extend([1, 0, 0, 0, 0, 0, 0, 0]);
        want.extend([0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11]);
        want.extend([3, 0, 0, 0, 0, 0, 0, 0]); // stream
        want.extend([2, 0, 0, 0, 0, 0, 0, 0]);
        want.push(2);
        want.push(1); // kind: motion
        want.extend([0, 0, 0, 0, 0, 0, 0xF0, 0xBF]); // -1.0
        want.extend([0, 0, 0, 0, 0, 0, 0xE0, 0x3F]); // 0.5
        want.extend([0u8; 8 * 7]);
        want.extend([0, 0, 0, 0, 0, 0, 0xD0, 0x3F]); // e_in 0.25
        want.extend([0u8; 8 * 6]);
        assert_eq!(buf, want);
    }

    #[test]
    fn another_version_is_refused_naming_both() {
        let mut buf = Vec::new();
        encode_as(
            &ForceCommand::default(),
            "mbfc::ForceCommand.v4",
            1,
            0,
            &mut buf,
        );
        let e = Envelope::parse(&buf)
            .unwrap()
            .decode::<ForceCommand>()
            .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("mbfc::ForceCommand.v4") && text.contains("mbfc::ForceCommand.v3"),
            "{text}"
        );
        // Garbage and cut envelopes are not messages.
        assert!(matches!(
            Envelope::parse(b"hello"),
            Err(WireError::NotAnEnvelope { .. })
        ));
        encode(&ForceCommand::default(), 1, 0, &mut buf);
        assert!(Envelope::parse(&buf[..buf.len() - 1]).is_err());
        let mut other = buf.clone();
        other[4] = 9;
        assert_eq!(
            Envelope::parse(&other),
            Err(WireError::EnvelopeVersion { got: 9 })
        );
    }

    #[test]
    fn the_documentation_has_every_table() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/wire.md");
        let doc = std::fs::read_to_string(path).expect("docs/wire.md");
        for table in [
            markdown_table::<ServoState>(),
            markdown_table::<ForceCommand>(),
            markdown_table::<OperatorCommand>(),
            markdown_table::<SupervisorStatus>(),
            markdown_table::<BridgeEcho>(),
            markdown_table::<HandState>(),
        ] {
            assert!(
                doc.contains(&table),
                "docs/wire.md lacks or differs from this table:\n{table}"
            );
        }
    }
}
