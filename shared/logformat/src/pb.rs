//! The protobuf wire format, both ways: just what the log needs (varints,
//! fixed 32/64-bit values, length-delimited fields).

/// Wire types.
pub const VARINT: u8 = 0;
/// Wire type of a fixed 64-bit field (double).
pub const I64: u8 = 1;
/// Wire type of a length-delimited field (string, bytes, message, packed).
pub const LEN: u8 = 2;
/// Wire type of a fixed 32-bit field (float).
pub const I32: u8 = 5;

/// Append `v` as a varint.
pub fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Append a field's tag: its number and wire type.
pub fn put_tag(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, ((field as u64) << 3) | wire as u64);
}

/// Zigzag-encode a signed integer (sint64).
pub fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

/// Undo [`zigzag`].
pub fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

/// Starts a length-delimited field whose length is not known yet: one byte
/// is reserved; [`end_len`] fixes it (moving the body when it needs more).
pub fn begin_len(out: &mut Vec<u8>) -> usize {
    out.push(0);
    out.len()
}

/// Fix the length reserved by [`begin_len`] for the body that starts at `body_start`.
pub fn end_len(out: &mut Vec<u8>, body_start: usize) {
    let n = out.len() - body_start;
    if n < 0x80 {
        out[body_start - 1] = n as u8;
        return;
    }
    let mut prefix = Vec::with_capacity(10);
    put_varint(&mut prefix, n as u64);
    out.splice(body_start - 1..body_start, prefix);
}

/// Append a whole length-delimited field.
pub fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_tag(out, field, LEN);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

#[derive(Debug, Clone, PartialEq, Eq)]
/// Bytes that are not the protobuf they should be; the message says where.
pub struct WireError(pub String);

impl std::fmt::Display for WireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for WireError {}

/// One field as read from the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WireValue<'a> {
    /// A varint.
    Varint(u64),
    /// A fixed 64-bit value.
    I64(u64),
    /// A length-delimited field's bytes.
    Len(&'a [u8]),
    /// A fixed 32-bit value.
    I32(u32),
}

/// Reads the fields of one message, in wire order.
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `buf`.
    pub fn new(buf: &'a [u8]) -> Self {
        Reader { buf, pos: 0 }
    }

    /// No bytes left.
    pub fn peek_end(&self) -> bool {
        self.pos >= self.buf.len()
    }

    /// Read a varint.
    pub fn varint(&mut self) -> Result<u64, WireError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self
                .buf
                .get(self.pos)
                .ok_or_else(|| WireError("varint runs past the end".to_string()))?;
            self.pos += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b < 0x80 {
                return Ok(v);
            }
        }
        Err(WireError("varint longer than 10 bytes".to_string()))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or_else(|| WireError(format!("a field of {n} bytes runs past the end")))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    /// The next field (number, value), or None at the end.
    pub fn field(&mut self) -> Result<Option<(u32, WireValue<'a>)>, WireError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let number = (key >> 3) as u32;
        let value = match (key & 7) as u8 {
            VARINT => WireValue::Varint(self.varint()?),
            I64 => WireValue::I64(u64::from_le_bytes(self.take(8)?.try_into().expect("8"))),
            LEN => {
                let n = self.varint()? as usize;
                WireValue::Len(self.take(n)?)
            }
            I32 => WireValue::I32(u32::from_le_bytes(self.take(4)?.try_into().expect("4"))),
            w => return Err(WireError(format!("field {number}: unknown wire type {w}"))),
        };
        Ok(Some((number, value)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_and_long_lengths_round_trip() {
        let mut out = Vec::new();
        for v in [0u64, 1, 127, 128, 300, u32::MAX as u64, u64::MAX] {
            put_varint(&mut out, v);
        }
        let mut r = Reader::new(&out);
        for v in [0u64, 1, 127, 128, 300, u32::MAX as u64, u64::MAX] {
            assert_eq!(r.varint().unwrap(), v);
        }
        for n in [0usize, 5, 127, 128, 1000, 20000] {
            let mut out = vec![9u8];
            put_tag(&mut out, 3, LEN);
            let start = begin_len(&mut out);
            out.extend(std::iter::repeat_n(7u8, n));
            end_len(&mut out, start);
            let mut r = Reader::new(&out[1..]);
            match r.field().unwrap() {
                Some((3, WireValue::Len(b))) => assert_eq!(b.len(), n),
                other => panic!("{other:?}"),
            }
            assert!(r.field().unwrap().is_none());
        }
        for v in [0i64, -1, 1, i64::MIN, i64::MAX] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
    }

    #[test]
    fn a_truncated_field_is_an_error() {
        let mut out = Vec::new();
        put_bytes(&mut out, 1, b"hello");
        out.truncate(4);
        assert!(Reader::new(&out).field().is_err());
    }
}
