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

use crate::decode::{self, Scalar};
use crate::pb::{self, WireError, WireValue};
use crate::read::Channel;
use crate::schema::{Kind, MessageDesc};
use mbfc_protocol::wire::{FieldAccess, FieldMut, Fields};

/// A protocol struct the log can be decoded into: any message that lists
/// its fields ([`Fields`], declared with the message).
pub trait Typed: Fields + Copy + Default {
    /// A value with every integer 0 and every float `fill`.
    fn blank(fill: f64) -> Self {
        let mut t = Self::default();
        for (_, access) in Self::FIELDS_MUT {
            match access(&mut t) {
                FieldMut::U8(v) => *v = 0,
                FieldMut::U32(v) => *v = 0,
                FieldMut::U64(v) => *v = 0,
                FieldMut::F64(v) => *v = fill,
                FieldMut::U8s(a) => a.fill(0),
                FieldMut::U32s(a) => a.fill(0),
                FieldMut::U64s(a) => a.fill(0),
                FieldMut::F64s(a) => a.fill(fill),
            }
        }
        t
    }
}

impl<T: Fields + Copy + Default> Typed for T {}

/// Writes a scalar's value into `field` as a lookup by name would: an
/// integer field its `as_u64` (else 0) cast to its type, a float its
/// `as_f64` (else `fill`); an array is left as it is.
fn set_scalar(field: FieldMut<'_>, value: &Scalar<'_>, fill: f64) {
    let int = || value.as_u64().unwrap_or(0);
    match field {
        FieldMut::U8(v) => *v = int() as u8,
        FieldMut::U32(v) => *v = int() as u32,
        FieldMut::U64(v) => *v = int(),
        FieldMut::F64(v) => *v = value.as_f64().unwrap_or(fill),
        FieldMut::U8s(_) | FieldMut::U32s(_) | FieldMut::U64s(_) | FieldMut::F64s(_) => {}
    }
}

/// One field of the file's schema: its type and where it goes.
struct Slot<T> {
    kind: Kind,
    repeated: bool,
    target: Option<FieldAccess<T>>,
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

/// A scalar checked as the generic decoder checks it: a nested message
/// must decode (no struct field is one).
fn checked<'a>(kind: &'a Kind, v: WireValue<'a>) -> Result<Scalar<'a>, WireError> {
    let s = decode::scalar(kind, v)?;
    if let Scalar::Msg(m, bytes) = s {
        decode::decode(m, bytes)?;
    }
    Ok(s)
}

impl<T: Typed> Plan<T> {
    /// The plan for messages of the schema `desc`; absent floats are `fill`
    /// (0.0 as a lookup `unwrap_or(0.0)`, NaN to tell them apart).
    pub fn new(desc: &MessageDesc, fill: f64) -> Plan<T> {
        let mut targets: Vec<Option<(&str, FieldAccess<T>)>> =
            T::FIELDS_MUT.iter().copied().map(Some).collect();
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
                let value = checked(&slot.kind, v)?;
                if let Some(access) = slot.target {
                    set_scalar(access(&mut out), &value, fill);
                }
                continue;
            }
            // A list: only a float array takes its elements; a scalar, or
            // an integer array, stays blank.
            let mut array = match slot.target.map(|access| access(&mut out)) {
                Some(FieldMut::F64s(a)) => Some(a),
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
            let mut push = |value: Scalar<'_>| {
                if let Some(a) = array.as_deref_mut()
                    && let Some(o) = a.get_mut(*count)
                {
                    *o = value.as_f64().unwrap_or(fill);
                }
                *count += 1;
                Ok(())
            };
            match (v, &slot.kind) {
                (WireValue::Len(b), k) if !matches!(k, Kind::String | Kind::Message(_)) => {
                    decode::packed(k, b, &mut push)?
                }
                (v, k) => push(checked(k, v)?)?,
            }
        }
        Ok(out)
    }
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
