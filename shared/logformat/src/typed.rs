//! Decoding a logged message straight into its protocol struct, without
//! the field-by-name [`crate::decode::Message`] in between: what
//! `mbfc replay` and `mbfc report` read of the servo's state and the
//! commands.
//!
//! The file's own schema still decides which field number is which field,
//! so a log whose schema numbers its fields differently decodes by name as
//! before: a [`Plan`], made once per channel, maps each field number of the
//! file's schema to a field of the struct. The values are the ones a
//! [`crate::decode::decode`] followed by a lookup by name gives, to the
//! bit: integers as [`crate::decode::Value::as_u64`] (else 0) cast to the
//! field's type, floats as [`crate::decode::Value::as_f64`] (else the
//! chosen fill), array elements in order, a field absent from the message
//! or the schema the fill (0 for integers). Bytes the generic decoder
//! refuses, this refuses too (`None`).

use crate::decode;
use crate::pb::{self, WireError, WireValue};
use crate::read::Channel;
use crate::schema::{Kind, MessageDesc};
use mbfc_protocol::{ForceCommand, ModeCommand, ServoState};

/// Where a decoded field goes in `T`.
pub enum Target<T> {
    /// An integer field (the value cast to its type).
    Int(fn(&mut T, u64)),
    /// A float field.
    Float(fn(&mut T, f64)),
    /// A fixed array of floats (the message's first elements).
    Floats(fn(&mut T) -> &mut [f64]),
}

/// A protocol struct the log can be decoded into.
pub trait Typed: Copy + Default {
    /// Its fields by name, as the schema names them.
    fn targets() -> Vec<(&'static str, Target<Self>)>;

    /// A value with every integer 0 and every float `fill`.
    fn blank(fill: f64) -> Self {
        let mut t = Self::default();
        for (_, target) in Self::targets() {
            match target {
                Target::Int(set) => set(&mut t, 0),
                Target::Float(set) => set(&mut t, fill),
                Target::Floats(get) => get(&mut t).fill(fill),
            }
        }
        t
    }
}

macro_rules! typed {
    ($t:ty { ints: [$($i:ident: $it:ty),* $(,)?], floats: [$($f:ident),* $(,)?], arrays: [$($a:ident),* $(,)?] $(,)? }) => {
        impl Typed for $t {
            fn targets() -> Vec<(&'static str, Target<Self>)> {
                vec![
                    $((stringify!($i), Target::Int(|s: &mut $t, v: u64| s.$i = v as $it)),)*
                    $((stringify!($f), Target::Float(|s: &mut $t, v: f64| s.$f = v)),)*
                    $((stringify!($a), Target::Floats(|s: &mut $t| &mut s.$a[..])),)*
                ]
            }
        }
    };
}

typed!(ServoState {
    ints: [
        seq: u64,
        t_ns: u64,
        cmd_seq: u64,
        lateness_ns: u64,
        compute_ns: u64,
        skipped_periods: u64,
        commands_rejected: u64,
        commands_stale: u64,
        commands_out_of_stream: u64,
        energy_claims_refused: u64,
        faults: u32,
        flags: u32,
        mode: u8,
        controller: u8,
        dof: u8,
        task_dim: u8,
        period_ns: u64,
        core_start_ns: u64,
        rx_cmd_stream: u64,
        rx_cmd_seq: u64,
        mode_cmd_seq: u64,
        inputs: u32,
        io_fault: u32,
    ],
    floats: [
        cmd_age_ms,
        energy_j,
        coupling_drift_m,
        port_e_in,
        port_e_out,
        port_e_diss,
        port_peer_e_in,
    ],
    arrays: [q, qd, qm_dot, tau, x, xd, fe, fd, coupling_force],
});

typed!(ForceCommand {
    ints: [seq: u64, t_ns: u64, stream: u64, state_seq: u64, task_dim: u8, kind: u8],
    floats: [e_in, e_out, e_diss, peer_e_in],
    arrays: [fd, x_master, xd_master, hand_force],
});

typed!(ModeCommand {
    ints: [seq: u64, t_ns: u64, request: u8, controller: u8],
    floats: [],
    arrays: [],
});

/// One field of the file's schema: its type and where it goes.
struct Slot<T> {
    kind: Kind,
    repeated: bool,
    target: Option<Target<T>>,
}

/// Numbers below this are looked up directly; others by search.
const DENSE: usize = 256;

/// How to decode one schema's messages into `T`: made once per channel.
pub struct Plan<T> {
    slots: Vec<Slot<T>>,
    /// Field number → slot, for numbers below [`DENSE`].
    dense: Vec<Option<u16>>,
    /// (number, slot) for the others.
    sparse: Vec<(u32, u16)>,
    blank: T,
    fill: f64,
}

/// A value as the generic decoder would hold it, without allocating.
enum Lite {
    U(u64),
    I(i64),
    F(f64),
    B(bool),
    Enum(i32),
    /// A string or a nested message (neither a number).
    Other,
}

impl Lite {
    fn as_u64(&self) -> Option<u64> {
        match self {
            Lite::U(v) => Some(*v),
            Lite::I(v) => u64::try_from(*v).ok(),
            Lite::B(b) => Some(*b as u64),
            Lite::Enum(e) => u64::try_from(*e).ok(),
            _ => None,
        }
    }

    fn as_f64(&self) -> Option<f64> {
        match self {
            Lite::F(v) => Some(*v),
            Lite::U(v) => Some(*v as f64),
            Lite::I(v) => Some(*v as f64),
            _ => None,
        }
    }
}

/// [`decode`]'s `scalar`, checked the same way.
fn scalar(kind: &Kind, v: WireValue<'_>) -> Result<Lite, WireError> {
    Ok(match (kind, v) {
        (Kind::Uint32 | Kind::Uint64, WireValue::Varint(x)) => Lite::U(x),
        (Kind::Sint64, WireValue::Varint(x)) => Lite::I(pb::unzigzag(x)),
        (Kind::Bool, WireValue::Varint(x)) => Lite::B(x != 0),
        (Kind::Enum(_), WireValue::Varint(x)) => Lite::Enum(x as i32),
        (Kind::Float, WireValue::I32(x)) => Lite::F(f32::from_bits(x) as f64),
        (Kind::Double, WireValue::I64(x)) => Lite::F(f64::from_bits(x)),
        (Kind::String, WireValue::Len(_)) => Lite::Other,
        (Kind::Message(m), WireValue::Len(s)) => {
            // Checked as the generic decoder checks it; no struct field is one.
            decode::decode(m, s)?;
            Lite::Other
        }
        (k, v) => return Err(WireError(format!("a {k:?} field holds {v:?}"))),
    })
}

impl<T: Typed> Plan<T> {
    /// The plan for messages of the schema `desc`; absent floats are `fill`
    /// (0.0 as a lookup `unwrap_or(0.0)`, NaN to tell them apart).
    pub fn new(desc: &MessageDesc, fill: f64) -> Plan<T> {
        let mut targets: Vec<Option<(&str, Target<T>)>> =
            T::targets().into_iter().map(Some).collect();
        let slots: Vec<Slot<T>> = desc
            .fields
            .iter()
            .enumerate()
            .map(|(i, f)| {
                // A lookup by name finds the first field of that name.
                let first = desc.fields.iter().position(|g| g.name == f.name) == Some(i);
                let target = first
                    .then(|| {
                        targets
                            .iter_mut()
                            .find(|t| t.as_ref().is_some_and(|(n, _)| *n == f.name))
                            .and_then(Option::take)
                            .map(|(_, t)| t)
                    })
                    .flatten();
                Slot {
                    kind: f.kind.clone(),
                    repeated: f.repeated,
                    target,
                }
            })
            .collect();
        // The slot of a number: the generic decoder's guess (position
        // number − 1) when right, else the first field with that number.
        let slot_of = |number: u32| -> Option<u16> {
            let guess = (number as usize).wrapping_sub(1);
            let i = match desc.fields.get(guess) {
                Some(f) if f.number == number => Some(guess),
                _ => desc.fields.iter().position(|f| f.number == number),
            }?;
            u16::try_from(i).ok()
        };
        let dense = (0..DENSE as u32).map(slot_of).collect();
        let mut sparse: Vec<(u32, u16)> = desc
            .fields
            .iter()
            .filter(|f| f.number as usize >= DENSE)
            .filter_map(|f| Some((f.number, slot_of(f.number)?)))
            .collect();
        sparse.sort_unstable();
        sparse.dedup();
        Plan {
            slots,
            dense,
            sparse,
            blank: T::blank(fill),
            fill,
        }
    }

    fn slot(&self, number: u32) -> Option<usize> {
        let s = match self.dense.get(number as usize) {
            Some(s) => *s,
            None => self
                .sparse
                .binary_search_by_key(&number, |(n, _)| *n)
                .ok()
                .map(|k| self.sparse[k].1),
        };
        s.map(usize::from)
    }

    /// `bytes` decoded into a `T`, or why not (as [`decode::decode`] refuses).
    pub fn decode(&self, bytes: &[u8]) -> Result<T, WireError> {
        let mut out = self.blank;
        let fill = self.fill;
        // Elements seen so far of each repeated field (for its array).
        let mut seen = [0usize; 64];
        let mut seen_more: Vec<usize> = Vec::new();
        let mut r = pb::Reader::new(bytes);
        while let Some((number, v)) = r.field()? {
            let Some(i) = self.slot(number) else {
                continue;
            };
            let slot = &self.slots[i];
            if !slot.repeated {
                let value = scalar(&slot.kind, v)?;
                match &slot.target {
                    Some(Target::Int(set)) => set(&mut out, value.as_u64().unwrap_or(0)),
                    Some(Target::Float(set)) => set(&mut out, value.as_f64().unwrap_or(fill)),
                    // Not a list: an array is left as its fill.
                    Some(Target::Floats(_)) | None => {}
                }
                continue;
            }
            // A list: only an array takes its elements; a scalar stays blank.
            let mut array = match &slot.target {
                Some(Target::Floats(get)) => Some(get(&mut out)),
                _ => None,
            };
            let count = if i < seen.len() {
                &mut seen[i]
            } else {
                if seen_more.len() <= i - seen.len() {
                    seen_more.resize(i - seen.len() + 1, 0);
                }
                &mut seen_more[i - seen.len()]
            };
            let mut push = |value: Option<f64>| {
                if let Some(a) = array.as_deref_mut()
                    && let Some(o) = a.get_mut(*count)
                {
                    *o = value.unwrap_or(fill);
                }
                *count += 1;
            };
            match (v, &slot.kind) {
                (WireValue::Len(b), k) if !matches!(k, Kind::String | Kind::Message(_)) => {
                    packed(k, b, &mut push)?
                }
                (v, k) => push(scalar(k, v)?.as_f64()),
            }
        }
        Ok(out)
    }
}

/// [`decode`]'s `packed`: each element's value as a float, if a number.
fn packed(kind: &Kind, bytes: &[u8], push: &mut impl FnMut(Option<f64>)) -> Result<(), WireError> {
    match kind {
        Kind::Float => {
            for c in bytes.chunks(4) {
                let c: [u8; 4] = c
                    .try_into()
                    .map_err(|_| WireError("a packed float is cut".to_string()))?;
                push(Some(f32::from_le_bytes(c) as f64));
            }
        }
        Kind::Double => {
            for c in bytes.chunks(8) {
                let c: [u8; 8] = c
                    .try_into()
                    .map_err(|_| WireError("a packed double is cut".to_string()))?;
                push(Some(f64::from_le_bytes(c)));
            }
        }
        _ => {
            let mut r = pb::Reader::new(bytes);
            while !r.peek_end() {
                push(scalar(kind, WireValue::Varint(r.varint()?))?.as_f64());
            }
        }
    }
    Ok(())
}

/// Decodes one message type from a log's channels, a [`Plan`] per channel
/// made when its first message comes.
pub struct Decoder<T> {
    fill: f64,
    plans: Vec<(u16, Option<Plan<T>>)>,
}

impl<T: Typed> Decoder<T> {
    /// A decoder whose absent floats are `fill`.
    pub fn new(fill: f64) -> Decoder<T> {
        Decoder {
            fill,
            plans: Vec::new(),
        }
    }

    /// A message of `ch` as a `T`: `None` when the channel's schema is not
    /// one this crate decodes, or the bytes do not decode under it (as
    /// [`Channel::decode`]).
    pub fn decode(&mut self, ch: &Channel, data: &[u8]) -> Option<T> {
        let at = match self.plans.iter().position(|(id, _)| *id == ch.id) {
            Some(at) => at,
            None => {
                let plan = ch.desc.as_ref().map(|d| Plan::new(d, self.fill));
                self.plans.push((ch.id, plan));
                self.plans.len() - 1
            }
        };
        self.plans[at].1.as_ref()?.decode(data).ok()
    }
}
