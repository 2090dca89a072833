//! The protocol's types to protobuf through their `serde::Serialize`
//! derive: field names and order come from the Rust struct, so the encoder
//! and the schema ([`crate::schema()`]) are one walk of the same definition.
//!
//! Field numbers are the field's position, from 1. Integers are varints
//! (signed ones zigzag), floats `float` or `double` by [`FloatWidth`],
//! fixed arrays packed, strings and nested structs length-delimited, unit
//! enum variants their index. Every field is written, zeros too: a reader
//! sees the whole struct in every message.

use crate::pb::{self, I32, I64, LEN, VARINT};
use mbfc_config::FloatWidth;
use serde::Serialize;
use serde::ser::{self, Impossible};

#[derive(Debug, Clone, PartialEq, Eq)]
/// Why a value could not be encoded (a type protobuf here does not carry).
pub struct EncodeError(pub String);

impl std::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for EncodeError {}

impl ser::Error for EncodeError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        EncodeError(msg.to_string())
    }
}

fn unsupported<T>(what: &str) -> Result<T, EncodeError> {
    Err(EncodeError(format!("{what} cannot be logged as protobuf")))
}

/// Encodes messages into a reused buffer.
pub struct Encoder {
    buf: Vec<u8>,
    floats: FloatWidth,
}

impl Encoder {
    /// An encoder writing floats as `floats`.
    pub fn new(floats: FloatWidth) -> Self {
        Encoder {
            buf: Vec::with_capacity(1024),
            floats,
        }
    }

    /// How it writes floats.
    pub fn floats(&self) -> FloatWidth {
        self.floats
    }

    /// The protobuf bytes of `msg` (a struct), valid until the next call.
    pub fn encode<T: Serialize>(&mut self, msg: &T) -> Result<&[u8], EncodeError> {
        self.encode_exact(msg, &[])
    }

    /// As [`Encoder::encode`], the floats of the top-level fields named in
    /// `exact` always as `double` (what `mbfc replay` needs to the bit).
    pub fn encode_exact<T: Serialize>(
        &mut self,
        msg: &T,
        exact: &'static [&'static str],
    ) -> Result<&[u8], EncodeError> {
        self.buf.clear();
        msg.serialize(Top {
            out: &mut self.buf,
            floats: self.floats,
            exact,
        })?;
        Ok(&self.buf)
    }
}

/// The top level: only a struct is a message.
struct Top<'a> {
    out: &'a mut Vec<u8>,
    floats: FloatWidth,
    exact: &'static [&'static str],
}

/// The fields of one (nested) message.
pub(crate) struct Fields<'a> {
    out: &'a mut Vec<u8>,
    floats: FloatWidth,
    /// Fields whose floats are `double` whatever `floats` says.
    exact: &'static [&'static str],
    next: u32,
    /// For a nested message: where its body starts (its length is fixed at the end).
    body_start: Option<usize>,
}

impl ser::SerializeStruct for Fields<'_> {
    type Ok = ();
    type Error = EncodeError;

    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), EncodeError> {
        self.next += 1;
        value.serialize(Field {
            out: self.out,
            floats: if self.exact.contains(&key) {
                FloatWidth::F64
            } else {
                self.floats
            },
            number: self.next,
        })
    }

    fn end(self) -> Result<(), EncodeError> {
        if let Some(start) = self.body_start {
            pb::end_len(self.out, start);
        }
        Ok(())
    }
}

/// One field's value, with its number.
struct Field<'a> {
    out: &'a mut Vec<u8>,
    floats: FloatWidth,
    number: u32,
}

/// A repeated field: numbers packed into one length-delimited field,
/// strings and messages one tagged field each.
struct Repeated<'a> {
    out: &'a mut Vec<u8>,
    floats: FloatWidth,
    number: u32,
    packed_start: Option<usize>,
}

impl Repeated<'_> {
    fn packed(&mut self) -> &mut Vec<u8> {
        if self.packed_start.is_none() {
            pb::put_tag(self.out, self.number, LEN);
            self.packed_start = Some(pb::begin_len(self.out));
        }
        self.out
    }
}

fn put_float(out: &mut Vec<u8>, floats: FloatWidth, v: f64) {
    match floats {
        FloatWidth::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
        FloatWidth::F64 => out.extend_from_slice(&v.to_le_bytes()),
    }
}

fn float_wire(floats: FloatWidth) -> u8 {
    match floats {
        FloatWidth::F32 => I32,
        FloatWidth::F64 => I64,
    }
}

macro_rules! no_compound {
    () => {
        type SerializeSeq = Impossible<(), EncodeError>;
        type SerializeTuple = Impossible<(), EncodeError>;
        type SerializeTupleStruct = Impossible<(), EncodeError>;
        type SerializeTupleVariant = Impossible<(), EncodeError>;
        type SerializeMap = Impossible<(), EncodeError>;
        type SerializeStructVariant = Impossible<(), EncodeError>;
    };
}

/// The methods every value serializer here refuses the same way.
macro_rules! refuse_rest {
    () => {
        fn serialize_char(self, _v: char) -> Result<(), EncodeError> {
            unsupported("a char")
        }
        fn serialize_bytes(self, _v: &[u8]) -> Result<(), EncodeError> {
            unsupported("a byte slice")
        }
        fn serialize_unit(self) -> Result<(), EncodeError> {
            unsupported("()")
        }
        fn serialize_unit_struct(self, name: &'static str) -> Result<(), EncodeError> {
            unsupported(name)
        }
        fn serialize_newtype_variant<T: ?Sized + Serialize>(
            self,
            name: &'static str,
            _i: u32,
            _v: &'static str,
            _value: &T,
        ) -> Result<(), EncodeError> {
            unsupported(name)
        }
        fn serialize_tuple_struct(
            self,
            name: &'static str,
            _len: usize,
        ) -> Result<Self::SerializeTupleStruct, EncodeError> {
            unsupported(name)
        }
        fn serialize_tuple_variant(
            self,
            name: &'static str,
            _i: u32,
            _v: &'static str,
            _len: usize,
        ) -> Result<Self::SerializeTupleVariant, EncodeError> {
            unsupported(name)
        }
        fn serialize_map(self, _len: Option<usize>) -> Result<Self::SerializeMap, EncodeError> {
            unsupported("a map")
        }
        fn serialize_struct_variant(
            self,
            name: &'static str,
            _i: u32,
            _v: &'static str,
            _len: usize,
        ) -> Result<Self::SerializeStructVariant, EncodeError> {
            unsupported(name)
        }
    };
}

/// Every integer (and bool) as protobuf writes it: a u64 varint, signed
/// ones zigzagged first; each serializer writes `serialize_u64` itself.
macro_rules! widen_integers {
    () => {
        fn serialize_bool(self, v: bool) -> Result<(), EncodeError> {
            self.serialize_u64(v as u64)
        }
        fn serialize_i8(self, v: i8) -> Result<(), EncodeError> {
            self.serialize_i64(v as i64)
        }
        fn serialize_i16(self, v: i16) -> Result<(), EncodeError> {
            self.serialize_i64(v as i64)
        }
        fn serialize_i32(self, v: i32) -> Result<(), EncodeError> {
            self.serialize_i64(v as i64)
        }
        fn serialize_i64(self, v: i64) -> Result<(), EncodeError> {
            self.serialize_u64(pb::zigzag(v))
        }
        fn serialize_u8(self, v: u8) -> Result<(), EncodeError> {
            self.serialize_u64(v as u64)
        }
        fn serialize_u16(self, v: u16) -> Result<(), EncodeError> {
            self.serialize_u64(v as u64)
        }
        fn serialize_u32(self, v: u32) -> Result<(), EncodeError> {
            self.serialize_u64(v as u64)
        }
    };
}

macro_rules! refuse_scalars {
    () => {
        fn serialize_bool(self, _v: bool) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_i8(self, _v: i8) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_i16(self, _v: i16) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_i32(self, _v: i32) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_i64(self, _v: i64) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_u8(self, _v: u8) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_u16(self, _v: u16) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_u32(self, _v: u32) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_u64(self, _v: u64) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_f32(self, _v: f32) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_f64(self, _v: f64) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_str(self, _v: &str) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_none(self) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_some<T: ?Sized + Serialize>(self, _v: &T) -> Result<(), EncodeError> {
            unsupported("a bare value")
        }
        fn serialize_unit_variant(
            self,
            name: &'static str,
            _i: u32,
            _v: &'static str,
        ) -> Result<(), EncodeError> {
            unsupported(name)
        }
        fn serialize_newtype_struct<T: ?Sized + Serialize>(
            self,
            name: &'static str,
            _v: &T,
        ) -> Result<(), EncodeError> {
            unsupported(name)
        }
        fn serialize_seq(self, _len: Option<usize>) -> Result<Self::SerializeSeq, EncodeError> {
            unsupported("a bare sequence")
        }
        fn serialize_tuple(self, _len: usize) -> Result<Self::SerializeTuple, EncodeError> {
            unsupported("a bare array")
        }
    };
}

impl<'a> ser::Serializer for Top<'a> {
    type Ok = ();
    type Error = EncodeError;
    type SerializeSeq = Impossible<(), EncodeError>;
    type SerializeTuple = Impossible<(), EncodeError>;
    type SerializeTupleStruct = Impossible<(), EncodeError>;
    type SerializeTupleVariant = Impossible<(), EncodeError>;
    type SerializeMap = Impossible<(), EncodeError>;
    type SerializeStruct = Fields<'a>;
    type SerializeStructVariant = Impossible<(), EncodeError>;

    refuse_scalars!();
    refuse_rest!();

    fn serialize_struct(self, _name: &'static str, _len: usize) -> Result<Fields<'a>, EncodeError> {
        Ok(Fields {
            out: self.out,
            floats: self.floats,
            exact: self.exact,
            next: 0,
            body_start: None,
        })
    }
}

impl<'a> ser::Serializer for Field<'a> {
    type Ok = ();
    type Error = EncodeError;
    type SerializeSeq = Repeated<'a>;
    type SerializeTuple = Repeated<'a>;
    type SerializeTupleStruct = Impossible<(), EncodeError>;
    type SerializeTupleVariant = Impossible<(), EncodeError>;
    type SerializeMap = Impossible<(), EncodeError>;
    type SerializeStruct = Fields<'a>;
    type SerializeStructVariant = Impossible<(), EncodeError>;

    refuse_rest!();

    widen_integers!();
    fn serialize_u64(self, v: u64) -> Result<(), EncodeError> {
        pb::put_tag(self.out, self.number, VARINT);
        pb::put_varint(self.out, v);
        Ok(())
    }
    fn serialize_f32(self, v: f32) -> Result<(), EncodeError> {
        self.serialize_f64(v as f64)
    }
    fn serialize_f64(self, v: f64) -> Result<(), EncodeError> {
        pb::put_tag(self.out, self.number, float_wire(self.floats));
        put_float(self.out, self.floats, v);
        Ok(())
    }
    fn serialize_str(self, v: &str) -> Result<(), EncodeError> {
        pb::put_bytes(self.out, self.number, v.as_bytes());
        Ok(())
    }
    fn serialize_none(self) -> Result<(), EncodeError> {
        Ok(())
    }
    fn serialize_some<T: ?Sized + Serialize>(self, v: &T) -> Result<(), EncodeError> {
        v.serialize(self)
    }
    fn serialize_unit_variant(
        self,
        _name: &'static str,
        index: u32,
        _v: &'static str,
    ) -> Result<(), EncodeError> {
        self.serialize_u64(index as u64)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _name: &'static str,
        v: &T,
    ) -> Result<(), EncodeError> {
        v.serialize(self)
    }
    fn serialize_seq(self, _len: Option<usize>) -> Result<Repeated<'a>, EncodeError> {
        Ok(Repeated {
            out: self.out,
            floats: self.floats,
            number: self.number,
            packed_start: None,
        })
    }
    fn serialize_tuple(self, len: usize) -> Result<Repeated<'a>, EncodeError> {
        self.serialize_seq(Some(len))
    }
    fn serialize_struct(self, _name: &'static str, _len: usize) -> Result<Fields<'a>, EncodeError> {
        pb::put_tag(self.out, self.number, LEN);
        let start = pb::begin_len(self.out);
        Ok(Fields {
            out: self.out,
            floats: self.floats,
            exact: &[],
            next: 0,
            body_start: Some(start),
        })
    }
}

impl Repeated<'_> {
    fn element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        value.serialize(Element { rep: self })
    }
    fn finish(self) -> Result<(), EncodeError> {
        if let Some(start) = self.packed_start {
            pb::end_len(self.out, start);
        }
        Ok(())
    }
}

impl ser::SerializeSeq for Repeated<'_> {
    type Ok = ();
    type Error = EncodeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        self.element(value)
    }
    fn end(self) -> Result<(), EncodeError> {
        self.finish()
    }
}

impl ser::SerializeTuple for Repeated<'_> {
    type Ok = ();
    type Error = EncodeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        self.element(value)
    }
    fn end(self) -> Result<(), EncodeError> {
        self.finish()
    }
}

/// One element of a repeated field.
struct Element<'r, 'a> {
    rep: &'r mut Repeated<'a>,
}

impl<'r, 'a> ser::Serializer for Element<'r, 'a> {
    type Ok = ();
    type Error = EncodeError;
    no_compound!();
    type SerializeStruct = Fields<'r>;

    refuse_rest!();

    widen_integers!();
    fn serialize_u64(self, v: u64) -> Result<(), EncodeError> {
        pb::put_varint(self.rep.packed(), v);
        Ok(())
    }
    fn serialize_f32(self, v: f32) -> Result<(), EncodeError> {
        self.serialize_f64(v as f64)
    }
    fn serialize_f64(self, v: f64) -> Result<(), EncodeError> {
        let floats = self.rep.floats;
        put_float(self.rep.packed(), floats, v);
        Ok(())
    }
    fn serialize_str(self, v: &str) -> Result<(), EncodeError> {
        pb::put_bytes(self.rep.out, self.rep.number, v.as_bytes());
        Ok(())
    }
    fn serialize_none(self) -> Result<(), EncodeError> {
        unsupported("an empty element")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, v: &T) -> Result<(), EncodeError> {
        v.serialize(self)
    }
    fn serialize_unit_variant(
        self,
        _name: &'static str,
        index: u32,
        _v: &'static str,
    ) -> Result<(), EncodeError> {
        self.serialize_u64(index as u64)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _name: &'static str,
        v: &T,
    ) -> Result<(), EncodeError> {
        v.serialize(self)
    }
    fn serialize_seq(self, _len: Option<usize>) -> Result<Self::SerializeSeq, EncodeError> {
        unsupported("a nested array")
    }
    fn serialize_tuple(self, _len: usize) -> Result<Self::SerializeTuple, EncodeError> {
        unsupported("a nested array")
    }
    fn serialize_struct(self, _name: &'static str, _len: usize) -> Result<Fields<'r>, EncodeError> {
        let rep = self.rep;
        pb::put_tag(rep.out, rep.number, LEN);
        let start = pb::begin_len(rep.out);
        Ok(Fields {
            out: &mut *rep.out,
            floats: rep.floats,
            exact: &[],
            next: 0,
            body_start: Some(start),
        })
    }
}
