//! Decoding a logged message with the schema its file carries.

use crate::pb::{self, WireError, WireValue};
use crate::schema::{Kind, MessageDesc};

#[derive(Debug, Clone, PartialEq)]
/// One decoded field value.
pub enum Value {
    /// An unsigned integer.
    U(u64),
    /// A signed integer.
    I(i64),
    /// A float (f32 or f64 in the file).
    F(f64),
    /// A bool.
    B(bool),
    /// A string.
    S(String),
    /// An enum's number (its name is in the schema).
    Enum(i32),
    /// A repeated field.
    List(Vec<Value>),
    /// A nested message.
    Msg(Message),
}

impl Value {
    /// The value as a number, if it is one.
    fn number(&self) -> Option<Scalar<'static>> {
        Some(match self {
            Value::U(v) => Scalar::U(*v),
            Value::I(v) => Scalar::I(*v),
            Value::F(v) => Scalar::F(*v),
            Value::B(b) => Scalar::B(*b),
            Value::Enum(e) => Scalar::Enum(*e),
            _ => return None,
        })
    }

    /// The value as a u64: an integer or enum number ≥ 0, or a bool as 0/1.
    pub fn as_u64(&self) -> Option<u64> {
        self.number()?.as_u64()
    }

    /// The value as an f64, if it is a number.
    pub fn as_f64(&self) -> Option<f64> {
        self.number()?.as_f64()
    }
}

/// One value as the wire holds it, checked against its field's kind:
/// numbers decoded, strings and nested messages still bytes. What both
/// decoders ([`decode`] and [`crate::typed`]) read a field as.
pub(crate) enum Scalar<'a> {
    U(u64),
    I(i64),
    F(f64),
    B(bool),
    Enum(i32),
    Str(&'a [u8]),
    Msg(&'a MessageDesc, &'a [u8]),
}

impl Scalar<'_> {
    pub(crate) fn as_u64(&self) -> Option<u64> {
        match self {
            Scalar::U(v) => Some(*v),
            Scalar::I(v) => u64::try_from(*v).ok(),
            Scalar::B(b) => Some(*b as u64),
            Scalar::Enum(e) => u64::try_from(*e).ok(),
            _ => None,
        }
    }

    pub(crate) fn as_f64(&self) -> Option<f64> {
        match self {
            Scalar::F(v) => Some(*v),
            Scalar::U(v) => Some(*v as f64),
            Scalar::I(v) => Some(*v as f64),
            _ => None,
        }
    }
}

/// One decoded message: the values in the schema's field order (None: absent, proto3's default).
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// The values, one per field of the schema (`None`: absent).
    pub values: Vec<Option<Value>>,
}

impl Message {
    /// The value of the field `name` of `desc` (this message's schema).
    pub fn get<'a>(&'a self, desc: &MessageDesc, name: &str) -> Option<&'a Value> {
        let i = desc.fields.iter().position(|f| f.name == name)?;
        self.values.get(i)?.as_ref()
    }
}

/// One non-packed value of a `kind` field.
pub(crate) fn scalar<'a>(kind: &'a Kind, v: WireValue<'a>) -> Result<Scalar<'a>, WireError> {
    Ok(match (kind, v) {
        (Kind::Uint32 | Kind::Uint64, WireValue::Varint(x)) => Scalar::U(x),
        (Kind::Sint64, WireValue::Varint(x)) => Scalar::I(pb::unzigzag(x)),
        (Kind::Bool, WireValue::Varint(x)) => Scalar::B(x != 0),
        (Kind::Enum(_), WireValue::Varint(x)) => Scalar::Enum(x as i32),
        (Kind::Float, WireValue::I32(x)) => Scalar::F(f32::from_bits(x) as f64),
        (Kind::Double, WireValue::I64(x)) => Scalar::F(f64::from_bits(x)),
        (Kind::String, WireValue::Len(s)) => Scalar::Str(s),
        (Kind::Message(m), WireValue::Len(s)) => Scalar::Msg(m, s),
        (k, v) => return Err(WireError(format!("a {k:?} field holds {v:?}"))),
    })
}

fn value(s: Scalar<'_>) -> Result<Value, WireError> {
    Ok(match s {
        Scalar::U(x) => Value::U(x),
        Scalar::I(x) => Value::I(x),
        Scalar::F(x) => Value::F(x),
        Scalar::B(x) => Value::B(x),
        Scalar::Enum(x) => Value::Enum(x),
        Scalar::Str(s) => Value::S(String::from_utf8_lossy(s).to_string()),
        Scalar::Msg(m, s) => Value::Msg(decode(m, s)?),
    })
}

/// Each element of a packed repeated `kind` field, in order.
pub(crate) fn packed<'a>(
    kind: &'a Kind,
    bytes: &'a [u8],
    mut push: impl FnMut(Scalar<'a>) -> Result<(), WireError>,
) -> Result<(), WireError> {
    match kind {
        Kind::Float => {
            for c in bytes.chunks(4) {
                let c: [u8; 4] = c
                    .try_into()
                    .map_err(|_| WireError("a packed float is cut".to_string()))?;
                push(Scalar::F(f32::from_le_bytes(c) as f64))?;
            }
        }
        Kind::Double => {
            for c in bytes.chunks(8) {
                let c: [u8; 8] = c
                    .try_into()
                    .map_err(|_| WireError("a packed double is cut".to_string()))?;
                push(Scalar::F(f64::from_le_bytes(c)))?;
            }
        }
        _ => {
            let mut r = pb::Reader::new(bytes);
            while !r.peek_end() {
                push(scalar(kind, WireValue::Varint(r.varint()?))?)?;
            }
        }
    }
    Ok(())
}

/// Decode `bytes` as a `desc` message.
pub fn decode(desc: &MessageDesc, bytes: &[u8]) -> Result<Message, WireError> {
    let mut values: Vec<Option<Value>> = vec![None; desc.fields.len()];
    let mut r = pb::Reader::new(bytes);
    while let Some((number, v)) = r.field()? {
        // Fields are numbered in order from 1, so the position is a guess that is almost always right.
        let i = match desc.fields.get(number as usize - 1) {
            Some(f) if f.number == number => number as usize - 1,
            _ => match desc.fields.iter().position(|f| f.number == number) {
                Some(i) => i,
                None => continue,
            },
        };
        let f = &desc.fields[i];
        if f.repeated {
            let list = match values[i].get_or_insert_with(|| Value::List(Vec::new())) {
                Value::List(l) => l,
                _ => unreachable!("repeated fields hold lists"),
            };
            match (v, &f.kind) {
                (WireValue::Len(b), k) if !matches!(k, Kind::String | Kind::Message(_)) => {
                    packed(k, b, |s| {
                        list.push(value(s)?);
                        Ok(())
                    })?
                }
                (v, k) => list.push(value(scalar(k, v)?)?),
            }
        } else {
            values[i] = Some(value(scalar(&f.kind, v)?)?);
        }
    }
    Ok(Message { values })
}
