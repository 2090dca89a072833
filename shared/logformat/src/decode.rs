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
    /// The value as a u64: an integer or enum number ≥ 0, or a bool as 0/1.
    pub fn as_u64(&self) -> Option<u64> {
        match self {
            Value::U(v) => Some(*v),
            Value::I(v) => u64::try_from(*v).ok(),
            Value::B(b) => Some(*b as u64),
            Value::Enum(e) => u64::try_from(*e).ok(),
            _ => None,
        }
    }

    /// The value as an f64, if it is a number.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::F(v) => Some(*v),
            Value::U(v) => Some(*v as f64),
            Value::I(v) => Some(*v as f64),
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

fn scalar(kind: &Kind, v: WireValue<'_>) -> Result<Value, WireError> {
    Ok(match (kind, v) {
        (Kind::Uint32 | Kind::Uint64, WireValue::Varint(x)) => Value::U(x),
        (Kind::Sint64, WireValue::Varint(x)) => Value::I(pb::unzigzag(x)),
        (Kind::Bool, WireValue::Varint(x)) => Value::B(x != 0),
        (Kind::Enum(_), WireValue::Varint(x)) => Value::Enum(x as i32),
        (Kind::Float, WireValue::I32(x)) => Value::F(f32::from_bits(x) as f64),
        (Kind::Double, WireValue::I64(x)) => Value::F(f64::from_bits(x)),
        (Kind::String, WireValue::Len(s)) => Value::S(String::from_utf8_lossy(s).to_string()),
        (Kind::Message(m), WireValue::Len(s)) => Value::Msg(decode(m, s)?),
        (k, v) => return Err(WireError(format!("a {k:?} field holds {v:?}"))),
    })
}

fn packed(kind: &Kind, bytes: &[u8], out: &mut Vec<Value>) -> Result<(), WireError> {
    let mut r = pb::Reader::new(bytes);
    match kind {
        Kind::Float => {
            for c in bytes.chunks(4) {
                let c: [u8; 4] = c
                    .try_into()
                    .map_err(|_| WireError("a packed float is cut".to_string()))?;
                out.push(Value::F(f32::from_le_bytes(c) as f64));
            }
        }
        Kind::Double => {
            for c in bytes.chunks(8) {
                let c: [u8; 8] = c
                    .try_into()
                    .map_err(|_| WireError("a packed double is cut".to_string()))?;
                out.push(Value::F(f64::from_le_bytes(c)));
            }
        }
        _ => {
            while !r.peek_end() {
                out.push(scalar(kind, WireValue::Varint(r.varint()?))?);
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
                    packed(k, b, list)?
                }
                (v, k) => list.push(scalar(k, v)?),
            }
        } else {
            values[i] = Some(scalar(&f.kind, v)?);
        }
    }
    Ok(Message { values })
}
