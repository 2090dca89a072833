//! Protobuf schemas of the logged types, from the same `Serialize` walk as
//! the encoder ([`crate::ser`]): a template value is walked once and its
//! field names, order and types become a `FileDescriptorSet`, the schema
//! MCAP readers (Foxglove, `mcap-protobuf-support`) decode with. The walk
//! cannot see that a `u8` holds an enum code or which variants an enum has:
//! those come from [`crate::Logged::enums`], built from the protocol's own
//! names.

use crate::pb::{self, WireValue};
use crate::ser::EncodeError;
use mbfc_config::FloatWidth;
use serde::Serialize;
use serde::ser::{self, Impossible};

#[derive(Debug, Clone, PartialEq)]
/// A field's protobuf type.
pub enum Kind {
    /// `uint32`.
    Uint32,
    /// `uint64`.
    Uint64,
    /// `sint64`.
    Sint64,
    /// `bool`.
    Bool,
    /// `float`.
    Float,
    /// `double`.
    Double,
    /// `string`.
    String,
    /// A nested enum, by its name in the enclosing message.
    Enum(String),
    /// A nested message.
    Message(Box<MessageDesc>),
}

#[derive(Debug, Clone, PartialEq)]
/// One field of a message's schema.
pub struct FieldDesc {
    /// The field's name (the Rust field's).
    pub name: String,
    /// The field's number (its position, from 1).
    pub number: u32,
    /// Its type.
    pub kind: Kind,
    /// A repeated (array) field.
    pub repeated: bool,
}

#[derive(Debug, Clone, PartialEq, Eq)]
/// A protobuf enum of a message's codes.
pub struct EnumDesc {
    /// The enum's name.
    pub name: String,
    /// (value name, number); the first is 0, as proto3 wants.
    pub values: Vec<(String, i32)>,
}

impl EnumDesc {
    /// An enum from (code, name) pairs: names in protobuf style
    /// (`safe-stop` → `SAFE_STOP`), with an `UNSET = 0` when no code is 0.
    pub fn from_codes<'a>(name: &str, codes: impl IntoIterator<Item = (u8, &'a str)>) -> EnumDesc {
        let mut values: Vec<(String, i32)> = codes
            .into_iter()
            .map(|(c, n)| (n.replace(['-', ' '], "_").to_ascii_uppercase(), c as i32))
            .collect();
        values.sort_by_key(|v| v.1);
        if values.first().is_none_or(|v| v.1 != 0) {
            values.insert(0, ("UNSET".to_string(), 0));
        }
        EnumDesc {
            name: name.to_string(),
            values,
        }
    }

    /// The name of the value `number`.
    pub fn name_of(&self, number: i32) -> Option<&str> {
        self.values
            .iter()
            .find(|v| v.1 == number)
            .map(|v| v.0.as_str())
    }
}

#[derive(Debug, Clone, PartialEq)]
/// A message's schema: its fields in order.
pub struct MessageDesc {
    /// The message's name.
    pub name: String,
    /// Its fields, in wire order.
    pub fields: Vec<FieldDesc>,
    /// Enums declared in this message.
    pub enums: Vec<EnumDesc>,
}

impl MessageDesc {
    /// The field `name`.
    pub fn field(&self, name: &str) -> Option<&FieldDesc> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// The nested enum `name` (by its name in this message).
    pub fn enum_named(&self, name: &str) -> Option<&EnumDesc> {
        self.enums.iter().find(|e| e.name == name)
    }
}

/// An MCAP schema record's content.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    /// The message's full protobuf name, e.g. `mbfc.v2.ServoState`.
    pub name: String,
    /// The serialized `google.protobuf.FileDescriptorSet`.
    pub data: Vec<u8>,
    /// The message's schema, decoded.
    pub desc: MessageDesc,
}

/// MCAP schema encoding of mbfc's logs.
pub const SCHEMA_ENCODING: &str = "protobuf";
/// MCAP message encoding of mbfc's logs.
pub const MESSAGE_ENCODING: &str = "protobuf";

/// `mbfc::ServoState.v2` → (`mbfc.v2`, `ServoState`).
pub fn split_type_name(type_name: &str) -> (String, String) {
    let (path, version) = type_name.rsplit_once('.').unwrap_or((type_name, "v0"));
    let mut parts: Vec<&str> = path.split("::").collect();
    let message = parts.pop().unwrap_or("Message").to_string();
    parts.push(version);
    (parts.join("."), message)
}

/// The schema of `template`'s type, whose versioned type name is `type_name`.
pub fn describe<T: Serialize>(
    template: &T,
    type_name: &str,
    floats: FloatWidth,
    enums: &[(&str, EnumDesc)],
) -> Result<Schema, EncodeError> {
    describe_exact(template, type_name, floats, &[], enums)
}

/// As [`describe`], the floats of the top-level fields named in `exact`
/// always `double` (as [`crate::Encoder::encode_exact`] writes them).
pub fn describe_exact<T: Serialize>(
    template: &T,
    type_name: &str,
    floats: FloatWidth,
    exact: &'static [&'static str],
    enums: &[(&str, EnumDesc)],
) -> Result<Schema, EncodeError> {
    let (package, message) = split_type_name(type_name);
    let mut desc = template
        .serialize(Describe { floats, exact })?
        .into_message()?;
    desc.name = message;
    for (field, e) in enums {
        let f = desc
            .fields
            .iter_mut()
            .find(|f| f.name == *field)
            .ok_or_else(|| EncodeError(format!("{type_name} has no field {field}")))?;
        if !matches!(f.kind, Kind::Uint32 | Kind::Uint64 | Kind::Enum(_)) {
            return Err(EncodeError(format!(
                "{type_name}.{field} is not an integer code"
            )));
        }
        f.kind = Kind::Enum(e.name.clone());
        if desc.enum_named(&e.name).is_none() {
            desc.enums.push(e.clone());
        }
    }
    if let Some(f) = desc
        .fields
        .iter()
        .find(|f| matches!(&f.kind, Kind::Enum(n) if desc.enum_named(n).is_none()))
    {
        return Err(EncodeError(format!(
            "{type_name}.{}: its enum's values are not given",
            f.name
        )));
    }
    let data = file_descriptor_set(&package, &desc);
    Ok(Schema {
        name: format!("{package}.{}", desc.name),
        data,
        desc,
    })
}

/// What the walk found for one value.
enum Found {
    Kind(Kind),
    Repeated(Kind),
    Message(MessageDesc),
}

impl Found {
    fn into_message(self) -> Result<MessageDesc, EncodeError> {
        match self {
            Found::Message(m) => Ok(m),
            _ => Err(EncodeError("a log message must be a struct".to_string())),
        }
    }
}

struct Describe {
    floats: FloatWidth,
    exact: &'static [&'static str],
}

struct DescribeStruct {
    floats: FloatWidth,
    exact: &'static [&'static str],
    desc: MessageDesc,
}

struct DescribeSeq {
    floats: FloatWidth,
    element: Option<Kind>,
}

fn float_kind(floats: FloatWidth) -> Kind {
    match floats {
        FloatWidth::F32 => Kind::Float,
        FloatWidth::F64 => Kind::Double,
    }
}

fn no<T>(what: &str) -> Result<T, EncodeError> {
    Err(EncodeError(format!("{what} cannot be logged as protobuf")))
}

impl ser::Serializer for Describe {
    type Ok = Found;
    type Error = EncodeError;
    type SerializeSeq = DescribeSeq;
    type SerializeTuple = DescribeSeq;
    type SerializeTupleStruct = Impossible<Found, EncodeError>;
    type SerializeTupleVariant = Impossible<Found, EncodeError>;
    type SerializeMap = Impossible<Found, EncodeError>;
    type SerializeStruct = DescribeStruct;
    type SerializeStructVariant = Impossible<Found, EncodeError>;

    fn serialize_bool(self, _v: bool) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Bool))
    }
    fn serialize_i8(self, _v: i8) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Sint64))
    }
    fn serialize_i16(self, _v: i16) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Sint64))
    }
    fn serialize_i32(self, _v: i32) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Sint64))
    }
    fn serialize_i64(self, _v: i64) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Sint64))
    }
    fn serialize_u8(self, _v: u8) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Uint32))
    }
    fn serialize_u16(self, _v: u16) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Uint32))
    }
    fn serialize_u32(self, _v: u32) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Uint32))
    }
    fn serialize_u64(self, _v: u64) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Uint64))
    }
    fn serialize_f32(self, _v: f32) -> Result<Found, EncodeError> {
        Ok(Found::Kind(float_kind(self.floats)))
    }
    fn serialize_f64(self, _v: f64) -> Result<Found, EncodeError> {
        Ok(Found::Kind(float_kind(self.floats)))
    }
    fn serialize_char(self, _v: char) -> Result<Found, EncodeError> {
        no("a char")
    }
    fn serialize_str(self, _v: &str) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::String))
    }
    fn serialize_bytes(self, _v: &[u8]) -> Result<Found, EncodeError> {
        no("a byte slice")
    }
    fn serialize_none(self) -> Result<Found, EncodeError> {
        no("an empty Option in a template")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, v: &T) -> Result<Found, EncodeError> {
        v.serialize(self)
    }
    fn serialize_unit(self) -> Result<Found, EncodeError> {
        no("()")
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<Found, EncodeError> {
        no(name)
    }
    fn serialize_unit_variant(
        self,
        name: &'static str,
        _i: u32,
        _v: &'static str,
    ) -> Result<Found, EncodeError> {
        Ok(Found::Kind(Kind::Enum(name.to_string())))
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _name: &'static str,
        v: &T,
    ) -> Result<Found, EncodeError> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        name: &'static str,
        _i: u32,
        _v: &'static str,
        _value: &T,
    ) -> Result<Found, EncodeError> {
        no(name)
    }
    fn serialize_seq(self, _len: Option<usize>) -> Result<DescribeSeq, EncodeError> {
        Ok(DescribeSeq {
            floats: self.floats,
            element: None,
        })
    }
    fn serialize_tuple(self, len: usize) -> Result<DescribeSeq, EncodeError> {
        self.serialize_seq(Some(len))
    }
    fn serialize_tuple_struct(
        self,
        name: &'static str,
        _len: usize,
    ) -> Result<Self::SerializeTupleStruct, EncodeError> {
        no(name)
    }
    fn serialize_tuple_variant(
        self,
        name: &'static str,
        _i: u32,
        _v: &'static str,
        _len: usize,
    ) -> Result<Self::SerializeTupleVariant, EncodeError> {
        no(name)
    }
    fn serialize_map(self, _len: Option<usize>) -> Result<Self::SerializeMap, EncodeError> {
        no("a map")
    }
    fn serialize_struct(
        self,
        name: &'static str,
        _len: usize,
    ) -> Result<DescribeStruct, EncodeError> {
        Ok(DescribeStruct {
            floats: self.floats,
            exact: self.exact,
            desc: MessageDesc {
                name: name.to_string(),
                fields: Vec::new(),
                enums: Vec::new(),
            },
        })
    }
    fn serialize_struct_variant(
        self,
        name: &'static str,
        _i: u32,
        _v: &'static str,
        _len: usize,
    ) -> Result<Self::SerializeStructVariant, EncodeError> {
        no(name)
    }
}

impl ser::SerializeStruct for DescribeStruct {
    type Ok = Found;
    type Error = EncodeError;
    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), EncodeError> {
        let floats = if self.exact.contains(&key) {
            FloatWidth::F64
        } else {
            self.floats
        };
        let (kind, repeated) = match value.serialize(Describe { floats, exact: &[] })? {
            Found::Kind(k) => (k, false),
            Found::Repeated(k) => (k, true),
            Found::Message(m) => (Kind::Message(Box::new(m)), false),
        };
        self.desc.fields.push(FieldDesc {
            name: key.to_string(),
            number: self.desc.fields.len() as u32 + 1,
            kind,
            repeated,
        });
        Ok(())
    }
    fn end(self) -> Result<Found, EncodeError> {
        Ok(Found::Message(self.desc))
    }
}

impl DescribeSeq {
    fn element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        let kind = match value.serialize(Describe {
            floats: self.floats,
            exact: &[],
        })? {
            Found::Kind(k) => k,
            Found::Message(m) => Kind::Message(Box::new(m)),
            Found::Repeated(_) => return no("a nested array"),
        };
        if self.element.get_or_insert_with(|| kind.clone()) != &kind {
            return no("an array of mixed types");
        }
        Ok(())
    }
    fn finish(self) -> Result<Found, EncodeError> {
        self.element
            .map(Found::Repeated)
            .ok_or_else(|| EncodeError("an empty array in a template".to_string()))
    }
}

impl ser::SerializeSeq for DescribeSeq {
    type Ok = Found;
    type Error = EncodeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        self.element(value)
    }
    fn end(self) -> Result<Found, EncodeError> {
        self.finish()
    }
}

impl ser::SerializeTuple for DescribeSeq {
    type Ok = Found;
    type Error = EncodeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), EncodeError> {
        self.element(value)
    }
    fn end(self) -> Result<Found, EncodeError> {
        self.finish()
    }
}

// google/protobuf/descriptor.proto, the parts used here.
const TYPE_DOUBLE: u64 = 1;
const TYPE_FLOAT: u64 = 2;
const TYPE_UINT64: u64 = 4;
const TYPE_BOOL: u64 = 8;
const TYPE_STRING: u64 = 9;
const TYPE_MESSAGE: u64 = 11;
const TYPE_UINT32: u64 = 13;
const TYPE_ENUM: u64 = 14;
const TYPE_SINT64: u64 = 18;
const LABEL_OPTIONAL: u64 = 1;
const LABEL_REPEATED: u64 = 3;

fn put_str(out: &mut Vec<u8>, field: u32, s: &str) {
    pb::put_bytes(out, field, s.as_bytes());
}

fn put_uint(out: &mut Vec<u8>, field: u32, v: u64) {
    pb::put_tag(out, field, pb::VARINT);
    pb::put_varint(out, v);
}

/// A DescriptorProto: fields, then nested messages (each once) and enums.
fn descriptor_proto(scope: &str, m: &MessageDesc) -> Vec<u8> {
    let full = format!("{scope}.{}", m.name);
    let mut out = Vec::new();
    put_str(&mut out, 1, &m.name);
    let mut nested: Vec<&MessageDesc> = Vec::new();
    for f in &m.fields {
        let mut fd = Vec::new();
        put_str(&mut fd, 1, &f.name);
        put_uint(&mut fd, 3, f.number as u64);
        put_uint(
            &mut fd,
            4,
            if f.repeated {
                LABEL_REPEATED
            } else {
                LABEL_OPTIONAL
            },
        );
        let (ty, type_name) = match &f.kind {
            Kind::Uint32 => (TYPE_UINT32, None),
            Kind::Uint64 => (TYPE_UINT64, None),
            Kind::Sint64 => (TYPE_SINT64, None),
            Kind::Bool => (TYPE_BOOL, None),
            Kind::Float => (TYPE_FLOAT, None),
            Kind::Double => (TYPE_DOUBLE, None),
            Kind::String => (TYPE_STRING, None),
            Kind::Enum(e) => (TYPE_ENUM, Some(format!("{full}.{e}"))),
            Kind::Message(n) => {
                if !nested.iter().any(|x| x.name == n.name) {
                    nested.push(n);
                }
                (TYPE_MESSAGE, Some(format!("{full}.{}", n.name)))
            }
        };
        put_uint(&mut fd, 5, ty);
        if let Some(t) = type_name {
            put_str(&mut fd, 6, &t);
        }
        pb::put_bytes(&mut out, 2, &fd);
    }
    for n in nested {
        pb::put_bytes(&mut out, 3, &descriptor_proto(&full, n));
    }
    for e in &m.enums {
        let mut ed = Vec::new();
        put_str(&mut ed, 1, &e.name);
        for (name, number) in &e.values {
            let mut vd = Vec::new();
            put_str(&mut vd, 1, name);
            put_uint(&mut vd, 2, *number as u32 as u64);
            pb::put_bytes(&mut ed, 2, &vd);
        }
        pb::put_bytes(&mut out, 4, &ed);
    }
    out
}

/// A FileDescriptorSet holding one proto3 file with `m` in `package`.
pub fn file_descriptor_set(package: &str, m: &MessageDesc) -> Vec<u8> {
    let mut file = Vec::new();
    put_str(
        &mut file,
        1,
        &format!("{}/{}.proto", package.replace('.', "/"), m.name),
    );
    put_str(&mut file, 2, package);
    pb::put_bytes(
        &mut file,
        4,
        &descriptor_proto(&format!(".{package}"), m)[..],
    );
    put_str(&mut file, 12, "proto3");
    let mut set = Vec::new();
    pb::put_bytes(&mut set, 1, &file);
    set
}

/// Read back the message `full_name` (e.g. `mbfc.v2.ServoState`) from a
/// FileDescriptorSet: the reader decodes with the schema the file carries,
/// not with this build's types.
pub fn parse_descriptor_set(data: &[u8], full_name: &str) -> Result<MessageDesc, pb::WireError> {
    let err = |m: String| pb::WireError(m);
    let mut r = pb::Reader::new(data);
    while let Some((n, v)) = r.field()? {
        let (1, WireValue::Len(file)) = (n, v) else {
            continue;
        };
        let mut package = String::new();
        let mut messages = Vec::new();
        let mut fr = pb::Reader::new(file);
        while let Some((n, v)) = fr.field()? {
            match (n, v) {
                (2, WireValue::Len(p)) => package = String::from_utf8_lossy(p).to_string(),
                (4, WireValue::Len(m)) => messages.push(m),
                _ => {}
            }
        }
        for m in messages {
            let desc = parse_descriptor_proto(m)?;
            let name = if package.is_empty() {
                desc.name.clone()
            } else {
                format!("{package}.{}", desc.name)
            };
            if name == full_name {
                return Ok(desc);
            }
        }
    }
    Err(err(format!("no message {full_name} in the schema")))
}

fn parse_descriptor_proto(data: &[u8]) -> Result<MessageDesc, pb::WireError> {
    let mut desc = MessageDesc {
        name: String::new(),
        fields: Vec::new(),
        enums: Vec::new(),
    };
    let mut nested = Vec::new();
    // (field, type, type_name) until the nested types are known.
    let mut raw = Vec::new();
    let mut r = pb::Reader::new(data);
    while let Some((n, v)) = r.field()? {
        match (n, v) {
            (1, WireValue::Len(s)) => desc.name = String::from_utf8_lossy(s).to_string(),
            (2, WireValue::Len(f)) => {
                let mut fr = pb::Reader::new(f);
                let (mut name, mut number, mut label, mut ty, mut type_name) =
                    (String::new(), 0u32, 0u64, 0u64, String::new());
                while let Some((n, v)) = fr.field()? {
                    match (n, v) {
                        (1, WireValue::Len(s)) => name = String::from_utf8_lossy(s).to_string(),
                        (3, WireValue::Varint(x)) => number = x as u32,
                        (4, WireValue::Varint(x)) => label = x,
                        (5, WireValue::Varint(x)) => ty = x,
                        (6, WireValue::Len(s)) => {
                            type_name = String::from_utf8_lossy(s).to_string()
                        }
                        _ => {}
                    }
                }
                raw.push((name, number, label == LABEL_REPEATED, ty, type_name));
            }
            (3, WireValue::Len(m)) => nested.push(parse_descriptor_proto(m)?),
            (4, WireValue::Len(e)) => {
                let mut er = pb::Reader::new(e);
                let mut ed = EnumDesc {
                    name: String::new(),
                    values: Vec::new(),
                };
                while let Some((n, v)) = er.field()? {
                    match (n, v) {
                        (1, WireValue::Len(s)) => ed.name = String::from_utf8_lossy(s).to_string(),
                        (2, WireValue::Len(val)) => {
                            let mut vr = pb::Reader::new(val);
                            let (mut vn, mut num) = (String::new(), 0i32);
                            while let Some((n, v)) = vr.field()? {
                                match (n, v) {
                                    (1, WireValue::Len(s)) => {
                                        vn = String::from_utf8_lossy(s).to_string()
                                    }
                                    (2, WireValue::Varint(x)) => num = x as i32,
                                    _ => {}
                                }
                            }
                            ed.values.push((vn, num));
                        }
                        _ => {}
                    }
                }
                desc.enums.push(ed);
            }
            _ => {}
        }
    }
    for (name, number, repeated, ty, type_name) in raw {
        let last = type_name.rsplit('.').next().unwrap_or("").to_string();
        let kind = match ty {
            TYPE_UINT32 => Kind::Uint32,
            TYPE_UINT64 => Kind::Uint64,
            TYPE_SINT64 => Kind::Sint64,
            TYPE_BOOL => Kind::Bool,
            TYPE_FLOAT => Kind::Float,
            TYPE_DOUBLE => Kind::Double,
            TYPE_STRING => Kind::String,
            TYPE_ENUM => Kind::Enum(last),
            TYPE_MESSAGE => Kind::Message(Box::new(
                nested
                    .iter()
                    .find(|m| m.name == last)
                    .cloned()
                    .ok_or_else(|| pb::WireError(format!("{name}: unknown type {type_name}")))?,
            )),
            other => {
                return Err(pb::WireError(format!(
                    "{name}: protobuf type {other} is not one the log uses"
                )));
            }
        };
        desc.fields.push(FieldDesc {
            name,
            number,
            kind,
            repeated,
        });
    }
    Ok(desc)
}
