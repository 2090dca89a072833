//! One description per message type, walked by visitors: the JSON encoder,
//! the JSON Schema and the CSV columns all come from the same walk, so a
//! schema can never disagree with the messages written under it.
//!
//! JSON has no NaN or infinity. A float field that is not finite is left out
//! of the message and its name listed in `nonfinite` (the field is optional
//! in the schema). Foxglove's JSON Schema reader takes one `type` per field
//! (`["number", "null"]` is refused), so writing `null` is not an option.

use std::io::Write;

/// The shapes a message field can take.
pub trait Visitor {
    /// An unsigned integer (sequence numbers, nanoseconds, enum codes, bit sets).
    fn uint(&mut self, name: &'static str, doc: &'static str, v: u64);
    /// A float; left out when not finite.
    fn float(&mut self, name: &'static str, doc: &'static str, v: f64);
    /// A fixed-size float array; left out whole when any element is not finite.
    fn floats(&mut self, name: &'static str, doc: &'static str, v: &[f64]);
    fn text(&mut self, name: &'static str, doc: &'static str, v: &str);
    /// A variable-length list of names (e.g. the fault bits set).
    fn texts(&mut self, name: &'static str, doc: &'static str, v: &[&str]);
    /// A nested object until [`Visitor::end`].
    fn begin(&mut self, name: &'static str, doc: &'static str);
    fn end(&mut self);

    /// A CLOCK_MONOTONIC time in Foxglove's `{sec, nsec}` form.
    fn stamp(&mut self, name: &'static str, doc: &'static str, t_ns: u64) {
        self.begin(name, doc);
        self.uint("sec", "Whole seconds.", t_ns / 1_000_000_000);
        self.uint(
            "nsec",
            "Nanoseconds within the second, 0..999999999.",
            t_ns % 1_000_000_000,
        );
        self.end();
    }
}

/// A message type the logger records.
pub trait LogRecord {
    /// The MCAP schema name (the iceoryx2 type name, with its version).
    const SCHEMA_NAME: &'static str;
    /// What the message is, for the schema's description.
    const DOC: &'static str;
    fn visit<V: Visitor>(&self, v: &mut V);
    /// Any value of the type: the schema and the columns are taken from its walk.
    fn template() -> Self;
}

/// Append `s` as a JSON string literal.
pub fn write_json_string(out: &mut Vec<u8>, s: &str) {
    out.push(b'"');
    let bytes = s.as_bytes();
    let mut start = 0;
    for (i, &b) in bytes.iter().enumerate() {
        let escape: Option<&[u8]> = match b {
            b'"' => Some(b"\\\""),
            b'\\' => Some(b"\\\\"),
            b'\n' => Some(b"\\n"),
            b'\r' => Some(b"\\r"),
            b'\t' => Some(b"\\t"),
            0..=0x1f => None,
            _ => continue,
        };
        out.extend_from_slice(&bytes[start..i]);
        match escape {
            Some(e) => out.extend_from_slice(e),
            None => {
                let _ = write!(out, "\\u{b:04x}");
            }
        }
        start = i + 1;
    }
    out.extend_from_slice(&bytes[start..]);
    out.push(b'"');
}

/// The most non-finite fields one message can report (more are still left
/// out, just not named).
const MAX_NONFINITE: usize = 16;

/// Encodes one message as a JSON object into a reused buffer (no allocation
/// once the buffer has grown to the largest message).
pub struct JsonWriter {
    buf: Vec<u8>,
    /// Significant digits of floats; 0: exact (the shortest text that reads back to the same f64).
    float_digits: usize,
    comma: bool,
    nonfinite: [&'static str; MAX_NONFINITE],
    n_nonfinite: usize,
}

impl Default for JsonWriter {
    fn default() -> Self {
        JsonWriter {
            buf: Vec::with_capacity(2048),
            float_digits: 0,
            comma: false,
            nonfinite: [""; MAX_NONFINITE],
            n_nonfinite: 0,
        }
    }
}

impl JsonWriter {
    /// Floats written exactly.
    pub fn new() -> Self {
        Self::default()
    }

    /// Floats rounded to `digits` significant digits (0: exact).
    pub fn with_float_digits(digits: u32) -> Self {
        JsonWriter {
            float_digits: digits.min(17) as usize,
            ..Self::default()
        }
    }

    /// The JSON text of `record`, valid until the next call.
    pub fn encode<R: LogRecord>(&mut self, record: &R) -> &[u8] {
        self.buf.clear();
        self.n_nonfinite = 0;
        self.buf.push(b'{');
        self.comma = false;
        record.visit(self);
        if self.n_nonfinite > 0 {
            self.key("nonfinite");
            self.buf.push(b'[');
            for i in 0..self.n_nonfinite {
                if i > 0 {
                    self.buf.push(b',');
                }
                let name = self.nonfinite[i];
                write_json_string(&mut self.buf, name);
            }
            self.buf.push(b']');
        }
        self.buf.push(b'}');
        &self.buf
    }

    fn key(&mut self, name: &str) {
        if self.comma {
            self.buf.push(b',');
        }
        self.comma = true;
        self.buf.push(b'"');
        // Field names are Rust identifiers: nothing to escape.
        self.buf.extend_from_slice(name.as_bytes());
        self.buf.extend_from_slice(b"\":");
    }

    fn left_out(&mut self, name: &'static str) {
        if self.n_nonfinite < MAX_NONFINITE {
            self.nonfinite[self.n_nonfinite] = name;
            self.n_nonfinite += 1;
        }
    }

    fn number(&mut self, v: f64) {
        // Debug prints the shortest text that reads back to the same f64,
        // with an exponent for very large or small values: valid JSON for
        // every finite value.
        if self.float_digits == 0 || v == 0.0 {
            let _ = write!(self.buf, "{v:?}");
            return;
        }
        // Rounded to N significant digits, then the shortest text of the
        // rounded value: "0.180815689", not "1.80815689e-1". The digits past
        // the ninth of a measured quantity are noise that zstd cannot
        // compress, and they dominate the file.
        let mut tmp = [0u8; 40];
        let mut cursor = std::io::Cursor::new(&mut tmp[..]);
        let _ = write!(cursor, "{:.*e}", self.float_digits - 1, v);
        let len = cursor.position() as usize;
        let rounded = std::str::from_utf8(&tmp[..len])
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|r| r.is_finite())
            .unwrap_or(v);
        let _ = write!(self.buf, "{rounded:?}");
    }
}

impl Visitor for JsonWriter {
    fn uint(&mut self, name: &'static str, _doc: &'static str, v: u64) {
        self.key(name);
        let _ = write!(self.buf, "{v}");
    }

    fn float(&mut self, name: &'static str, _doc: &'static str, v: f64) {
        if v.is_finite() {
            self.key(name);
            self.number(v);
        } else {
            self.left_out(name);
        }
    }

    fn floats(&mut self, name: &'static str, _doc: &'static str, v: &[f64]) {
        if !v.iter().all(|x| x.is_finite()) {
            self.left_out(name);
            return;
        }
        self.key(name);
        self.buf.push(b'[');
        for (i, x) in v.iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            self.number(*x);
        }
        self.buf.push(b']');
    }

    fn text(&mut self, name: &'static str, _doc: &'static str, v: &str) {
        self.key(name);
        write_json_string(&mut self.buf, v);
    }

    fn texts(&mut self, name: &'static str, _doc: &'static str, v: &[&str]) {
        self.key(name);
        self.buf.push(b'[');
        for (i, s) in v.iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            write_json_string(&mut self.buf, s);
        }
        self.buf.push(b']');
    }

    fn begin(&mut self, name: &'static str, _doc: &'static str) {
        self.key(name);
        self.buf.push(b'{');
        self.comma = false;
    }

    fn end(&mut self) {
        self.buf.push(b'}');
        self.comma = true;
    }
}

/// Builds the JSON Schema (draft 2020-12) of a record type.
struct SchemaBuilder {
    /// One frame per open object: its name and description, its properties
    /// so far, and the names of the required ones.
    frames: Vec<Frame>,
}

struct Frame {
    name: &'static str,
    doc: &'static str,
    properties: Vec<u8>,
    required: Vec<&'static str>,
}

impl Frame {
    fn new(name: &'static str, doc: &'static str) -> Frame {
        Frame {
            name,
            doc,
            properties: Vec::new(),
            required: Vec::new(),
        }
    }
}

impl SchemaBuilder {
    fn top(&mut self) -> &mut Frame {
        self.frames.last_mut().expect("an open object")
    }

    fn property(&mut self, name: &'static str, required: bool, body: &str, doc: &str) {
        let frame = self.top();
        if !frame.properties.is_empty() {
            frame.properties.push(b',');
        }
        write_json_string(&mut frame.properties, name);
        frame.properties.extend_from_slice(b":{");
        frame.properties.extend_from_slice(body.as_bytes());
        frame.properties.extend_from_slice(b",\"description\":");
        write_json_string(&mut frame.properties, doc);
        frame.properties.push(b'}');
        if required {
            frame.required.push(name);
        }
    }

    /// `"type":"object","properties":{…},"required":[…],"additionalProperties":false`
    fn object_body(frame: &Frame) -> Vec<u8> {
        let mut out = b"\"type\":\"object\",\"properties\":{".to_vec();
        out.extend_from_slice(&frame.properties);
        out.extend_from_slice(b"},\"required\":[");
        for (i, r) in frame.required.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            write_json_string(&mut out, r);
        }
        out.extend_from_slice(b"],\"additionalProperties\":false");
        out
    }
}

const NONFINITE_NOTE: &str = " Left out when NaN or infinite (JSON has no such numbers); its name is then listed in `nonfinite`.";

impl Visitor for SchemaBuilder {
    fn uint(&mut self, name: &'static str, doc: &'static str, _v: u64) {
        self.property(name, true, "\"type\":\"integer\",\"minimum\":0", doc);
    }

    fn float(&mut self, name: &'static str, doc: &'static str, _v: f64) {
        self.property(
            name,
            false,
            "\"type\":\"number\"",
            &format!("{doc}{NONFINITE_NOTE}"),
        );
    }

    fn floats(&mut self, name: &'static str, doc: &'static str, v: &[f64]) {
        let n = v.len();
        self.property(
            name,
            false,
            &format!(
                "\"type\":\"array\",\"items\":{{\"type\":\"number\"}},\"minItems\":{n},\"maxItems\":{n}"
            ),
            &format!("{doc}{NONFINITE_NOTE}"),
        );
    }

    fn text(&mut self, name: &'static str, doc: &'static str, _v: &str) {
        self.property(name, true, "\"type\":\"string\"", doc);
    }

    fn texts(&mut self, name: &'static str, doc: &'static str, _v: &[&str]) {
        self.property(
            name,
            true,
            "\"type\":\"array\",\"items\":{\"type\":\"string\"}",
            doc,
        );
    }

    fn begin(&mut self, name: &'static str, doc: &'static str) {
        self.frames.push(Frame::new(name, doc));
    }

    fn end(&mut self) {
        let frame = self.frames.pop().expect("begin before end");
        let body = String::from_utf8(Self::object_body(&frame)).expect("UTF-8");
        self.property(frame.name, true, &body, frame.doc);
    }
}

/// The JSON Schema of `R`'s messages.
pub fn json_schema<R: LogRecord>() -> String {
    let mut b = SchemaBuilder {
        frames: vec![Frame::new("", R::DOC)],
    };
    R::template().visit(&mut b);
    b.texts(
        "nonfinite",
        "Names of the float fields left out of this message because they were NaN or \
         infinite. Present only when there are any.",
        &[],
    );
    let mut root = b.frames.pop().expect("root frame");
    // `nonfinite` is the one list that is present only when non-empty.
    root.required.retain(|r| *r != "nonfinite");
    let mut out =
        b"{\"$schema\":\"https://json-schema.org/draft/2020-12/schema\",\"title\":".to_vec();
    write_json_string(&mut out, R::SCHEMA_NAME);
    out.extend_from_slice(b",\"description\":");
    write_json_string(&mut out, root.doc);
    out.push(b',');
    out.extend_from_slice(&SchemaBuilder::object_body(&root));
    out.push(b'}');
    String::from_utf8(out).expect("UTF-8")
}

/// One step of a path into a decoded JSON message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    Key(&'static str),
    Index(usize),
}

/// One CSV column: its header (`q[0]`, `lateness.p50`, `timestamp.sec`) and
/// where its value is in the JSON message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    pub header: String,
    pub path: Vec<Step>,
}

struct ColumnCollector {
    prefix: Vec<&'static str>,
    columns: Vec<Column>,
}

impl ColumnCollector {
    fn push(&mut self, name: &'static str, index: Option<usize>) {
        let mut header = String::new();
        let mut path = Vec::new();
        for p in self.prefix.iter().copied().chain([name]) {
            if !header.is_empty() {
                header.push('.');
            }
            header.push_str(p);
            path.push(Step::Key(p));
        }
        if let Some(i) = index {
            header.push_str(&format!("[{i}]"));
            path.push(Step::Index(i));
        }
        self.columns.push(Column { header, path });
    }
}

impl Visitor for ColumnCollector {
    fn uint(&mut self, name: &'static str, _doc: &'static str, _v: u64) {
        self.push(name, None);
    }
    fn float(&mut self, name: &'static str, _doc: &'static str, _v: f64) {
        self.push(name, None);
    }
    fn floats(&mut self, name: &'static str, _doc: &'static str, v: &[f64]) {
        for i in 0..v.len() {
            self.push(name, Some(i));
        }
    }
    fn text(&mut self, name: &'static str, _doc: &'static str, _v: &str) {
        self.push(name, None);
    }
    fn texts(&mut self, name: &'static str, _doc: &'static str, _v: &[&str]) {
        self.push(name, None);
    }
    fn begin(&mut self, name: &'static str, _doc: &'static str) {
        self.prefix.push(name);
    }
    fn end(&mut self) {
        self.prefix.pop();
    }
}

/// The CSV columns of `R`'s messages, in field order (arrays one column per
/// element, nested objects as `outer.inner`, name lists as one column).
pub fn csv_columns<R: LogRecord>() -> Vec<Column> {
    let mut c = ColumnCollector {
        prefix: Vec::new(),
        columns: Vec::new(),
    };
    R::template().visit(&mut c);
    c.columns
}
