//! Reading a log back, record by record, with every CRC checked: each
//! chunk's (of its decompressed records), the data section's and the
//! summary's. A chunk that fails its check is corruption: its messages are
//! skipped, never read as data, and the reader goes on with the next chunk
//! (through the summary's chunk index when a damaged length hides it). A
//! file that just stops (a killed logger) is cut short, not corrupt.

use crate::decode::{self, Message};
use crate::schema::{self, MessageDesc};
use std::collections::BTreeMap;

const OP_HEADER: u8 = 0x01;
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;

/// The most a chunk may claim to hold once decompressed (a corrupted size
/// must not make the reader allocate gigabytes).
const MAX_CHUNK: u64 = 1 << 30;

/// A channel of the log.
#[derive(Debug, Clone)]
pub struct Channel {
    /// The channel's id in the file.
    pub id: u16,
    /// The topic, e.g. `/servo/state`.
    pub topic: String,
    /// The schema's name, e.g. `mbfc.v2.ServoState`.
    pub schema_name: String,
    /// The schema's encoding (`protobuf` for mbfc's).
    pub schema_encoding: String,
    /// The messages' encoding (`protobuf` for mbfc's).
    pub message_encoding: String,
    /// The message's schema when it is protobuf this crate can decode.
    pub desc: Option<MessageDesc>,
}

impl Channel {
    /// Decode a message of this channel with the schema the file carries.
    pub fn decode(&self, data: &[u8]) -> Option<Message> {
        decode::decode(self.desc.as_ref()?, data).ok()
    }
}

/// One message as read.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'a> {
    /// When the logger received it, ns.
    pub log_time: u64,
    /// When it was published (the message's own t_ns), ns.
    pub publish_time: u64,
    /// The channel's per-message sequence number.
    pub sequence: u32,
    /// The encoded message.
    pub data: &'a [u8],
}

/// Damage found in the file.
/// Why the records of a chunk could not be read (a chunk "with" this).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
enum RecordError {
    #[error("a record header is cut")]
    HeaderCut,
    #[error("a record length overflows")]
    LengthOverflows,
    #[error("a record runs past the end of its chunk")]
    PastTheEnd,
    #[error("a malformed record (opcode {0:#04x})")]
    Malformed(u8),
}

/// Damage found in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Corruption {
    /// Byte offset of the damaged record.
    pub offset: u64,
    /// What is damaged.
    pub what: String,
    /// The log-time span of messages lost with it, when the file says.
    pub lost: Option<(u64, u64)>,
}

/// What reading the whole file found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Integrity {
    /// Summary and footer present, with valid CRCs (the logger finished the file).
    pub complete: bool,
    /// The file ends inside or right after a record: the logger did not finish it.
    pub cut_short: Option<String>,
    /// Damage found, in file order.
    pub corrupt: Vec<Corruption>,
    /// Chunks in the file.
    pub chunks: u64,
    /// Chunks that could not be read (their messages are lost).
    pub chunks_lost: u64,
    /// Log-time spans of the chunks read intact, merged where they touch.
    pub readable: Vec<(u64, u64)>,
}

impl Integrity {
    /// Any damage found.
    pub fn is_corrupt(&self) -> bool {
        !self.corrupt.is_empty()
    }

    fn readable_chunk(&mut self, start: u64, end: u64, follows_last: bool) {
        match self.readable.last_mut() {
            Some(last) if follows_last => last.1 = last.1.max(end),
            _ => self.readable.push((start, end)),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
/// Why a file could not be read at all.
pub enum ReadError {
    /// Not MCAP: the magic bytes are missing.
    NotMcap,
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::NotMcap => f.write_str("it does not start with the MCAP magic bytes"),
        }
    }
}

impl std::error::Error for ReadError {}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// A length-prefixed (u32) string at `at`: (string, offset after it).
fn str_at(b: &[u8], at: usize) -> Option<(String, usize)> {
    let n = u32_at(b, at)? as usize;
    let s = b.get(at + 4..(at + 4).checked_add(n)?)?;
    Some((String::from_utf8_lossy(s).to_string(), at + 4 + n))
}

/// A length-prefixed (u32) byte string at `at`.
fn bytes_at(b: &[u8], at: usize) -> Option<(&[u8], usize)> {
    let n = u32_at(b, at)? as usize;
    let s = b.get(at + 4..(at + 4).checked_add(n)?)?;
    Some((s, at + 4 + n))
}

struct Walker<'f, F> {
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    channels: BTreeMap<u16, Channel>,
    on_message: &'f mut F,
    integrity: Integrity,
    /// The last chunk visited was intact (so the next intact one extends its span).
    last_chunk_good: bool,
}

impl<'f, F: FnMut(&Channel, &RawMessage<'_>)> Walker<'f, F> {
    fn schema(&mut self, body: &[u8]) -> Option<()> {
        let id = u16_at(body, 0)?;
        let (name, at) = str_at(body, 2)?;
        let (encoding, at) = str_at(body, at)?;
        let (data, _) = bytes_at(body, at)?;
        self.schemas.insert(id, (name, encoding, data.to_vec()));
        Some(())
    }

    fn channel(&mut self, body: &[u8]) -> Option<()> {
        let id = u16_at(body, 0)?;
        let schema_id = u16_at(body, 2)?;
        let (topic, at) = str_at(body, 4)?;
        let (message_encoding, _) = str_at(body, at)?;
        if self.channels.contains_key(&id) {
            return Some(());
        }
        let (schema_name, schema_encoding, data) =
            self.schemas.get(&schema_id).cloned().unwrap_or_default();
        let desc = (schema_encoding == schema::SCHEMA_ENCODING
            && message_encoding == schema::MESSAGE_ENCODING)
            .then(|| schema::parse_descriptor_set(&data, &schema_name).ok())
            .flatten();
        self.channels.insert(
            id,
            Channel {
                id,
                topic,
                schema_name,
                schema_encoding,
                message_encoding,
                desc,
            },
        );
        Some(())
    }

    fn message(&mut self, body: &[u8]) -> Option<()> {
        let id = u16_at(body, 0)?;
        let msg = RawMessage {
            sequence: u32_at(body, 2)?,
            log_time: u64_at(body, 6)?,
            publish_time: u64_at(body, 14)?,
            data: body.get(22..)?,
        };
        if let Some(ch) = self.channels.get(&id) {
            (self.on_message)(ch, &msg);
        }
        Some(())
    }

    /// Records inside a decompressed chunk (or at the top level).
    fn records(&mut self, mut b: &[u8]) -> Result<(), RecordError> {
        while !b.is_empty() {
            let op = b[0];
            let len = u64_at(b, 1).ok_or(RecordError::HeaderCut)? as usize;
            let body = b
                .get(
                    9..9usize
                        .checked_add(len)
                        .ok_or(RecordError::LengthOverflows)?,
                )
                .ok_or(RecordError::PastTheEnd)?;
            let ok = match op {
                OP_SCHEMA => self.schema(body),
                OP_CHANNEL => self.channel(body),
                OP_MESSAGE => self.message(body),
                _ => Some(()),
            };
            ok.ok_or(RecordError::Malformed(op))?;
            b = &b[9 + len..];
        }
        Ok(())
    }

    /// A chunk record's body at `offset`: checked, then its records read.
    fn chunk(&mut self, offset: u64, body: &[u8]) {
        self.integrity.chunks += 1;
        let start = u64_at(body, 0).unwrap_or(0);
        let end = u64_at(body, 8).unwrap_or(0);
        let bad = |w: &mut Self, what: String| {
            w.integrity.chunks_lost += 1;
            w.integrity.corrupt.push(Corruption {
                offset,
                what,
                lost: (start <= end && start > 0).then_some((start, end)),
            });
            w.last_chunk_good = false;
        };
        let parsed = (|| {
            let size = u64_at(body, 16)?;
            let crc = u32_at(body, 24)?;
            let (compression, at) = str_at(body, 28)?;
            let n = u64_at(body, at)? as usize;
            let records = body.get(at + 8..(at + 8).checked_add(n)?)?;
            Some((size, crc, compression, records))
        })();
        let Some((size, crc, compression, records)) = parsed else {
            return bad(self, "a chunk whose header is damaged".to_string());
        };
        if size > MAX_CHUNK {
            return bad(
                self,
                format!("a chunk claiming {size} bytes (damaged header)"),
            );
        }
        let data = match compression.as_str() {
            "" => records.to_vec(),
            "zstd" => match zstd::bulk::decompress(records, size as usize) {
                Ok(d) => d,
                Err(e) => return bad(self, format!("a chunk that does not decompress ({e})")),
            },
            other => return bad(self, format!("a chunk in an unknown compression {other:?}")),
        };
        if data.len() as u64 != size {
            return bad(
                self,
                format!(
                    "a chunk of {} bytes where its header says {size}",
                    data.len()
                ),
            );
        }
        if crc != 0 && crc32fast::hash(&data) != crc {
            return bad(self, "a chunk whose CRC does not match".to_string());
        }
        if let Err(e) = self.records(&data) {
            return bad(self, format!("a chunk with {e}"));
        }
        // A chunk without messages (the schemas, at the start) spans no time.
        if end > 0 {
            let follows = self.last_chunk_good;
            self.integrity.readable_chunk(start, end, follows);
        }
        self.last_chunk_good = true;
    }
}

/// Read every record of `bytes` (a whole MCAP file), calling `on_message`
/// for each message of an intact chunk in file order.
pub fn read<F: FnMut(&Channel, &RawMessage<'_>)>(
    bytes: &[u8],
    mut on_message: F,
) -> Result<Integrity, ReadError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(ReadError::NotMcap);
    }
    let ends_with_magic = bytes.len() >= 16 && bytes.ends_with(mcap::MAGIC);
    let mut w = Walker {
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        on_message: &mut on_message,
        integrity: Integrity::default(),
        last_chunk_good: true,
    };
    let mut pos = mcap::MAGIC.len();
    let mut data_end = false;
    let mut footer = false;
    let mut summary_ok = true;
    let mut broken_at = None;
    loop {
        if pos == bytes.len() {
            if !footer {
                w.integrity.cut_short =
                    Some("the file ends after its last complete record, without a summary".into());
            }
            break;
        }
        let Some(len) = u64_at(bytes, pos + 1) else {
            w.integrity.cut_short = Some(format!(
                "the file ends inside a record header at byte {pos}"
            ));
            break;
        };
        let end = (pos as u64 + 9)
            .checked_add(len)
            .filter(|e| *e <= bytes.len() as u64);
        let Some(end) = end.map(|e| e as usize) else {
            if ends_with_magic {
                broken_at = Some(pos);
            } else {
                w.integrity.cut_short = Some(format!(
                    "the file ends inside a record of {len} bytes at byte {pos}"
                ));
            }
            break;
        };
        let op = bytes[pos];
        let body = &bytes[pos + 9..end];
        match op {
            OP_CHUNK => w.chunk(pos as u64, body),
            // Read in the guard; only a failure needs the arm.
            OP_SCHEMA | OP_CHANNEL | OP_MESSAGE if w.records(&bytes[pos..end]).is_err() => {
                w.integrity.corrupt.push(Corruption {
                    offset: pos as u64,
                    what: format!("a malformed record (opcode {op:#04x})"),
                    lost: None,
                });
            }
            OP_DATA_END => {
                data_end = true;
                let saved = u32_at(body, 0).unwrap_or(0);
                if saved != 0 && crc32fast::hash(&bytes[..pos]) != saved {
                    let chunks_bad = w.integrity.chunks_lost > 0;
                    w.integrity.corrupt.push(Corruption {
                        offset: pos as u64,
                        what: if chunks_bad {
                            "the data section's CRC does not match (the damaged chunks above)"
                                .to_string()
                        } else {
                            "the data section's CRC does not match: damage outside the chunks \
                             (a message index or a record header); every chunk read intact"
                                .to_string()
                        },
                        lost: None,
                    });
                }
            }
            OP_FOOTER => {
                footer = true;
                let summary_start = u64_at(body, 0).unwrap_or(0) as usize;
                let saved = u32_at(body, 16).unwrap_or(0);
                if summary_start > 0 && saved != 0 {
                    let covered = bytes.get(summary_start..pos + 25);
                    if covered.is_none_or(|c| crc32fast::hash(c) != saved) {
                        summary_ok = false;
                        w.integrity.corrupt.push(Corruption {
                            offset: summary_start as u64,
                            what: "the summary's CRC does not match: its index and counts cannot \
                                   be trusted (the data was read without them)"
                                .to_string(),
                            lost: None,
                        });
                    }
                }
            }
            OP_HEADER => {}
            // Indexes, statistics, metadata: the summary's parts; not data.
            _ => {}
        }
        pos = end;
        if footer {
            break;
        }
    }
    if let Some(at) = broken_at {
        // A damaged length hides where the next record starts: go on from
        // the summary's chunk index, if it is intact.
        w.integrity.corrupt.push(Corruption {
            offset: at as u64,
            what: "a record whose length runs past the end of the file (damaged)".to_string(),
            lost: None,
        });
        w.last_chunk_good = false;
        match mcap::Summary::read(bytes) {
            Ok(Some(summary)) => {
                for ci in summary
                    .chunk_indexes
                    .iter()
                    .filter(|ci| ci.chunk_start_offset as usize > at)
                {
                    let start = ci.chunk_start_offset as usize;
                    let body = start
                        .checked_add(9)
                        .and_then(|s| bytes.get(s..s + ci.chunk_length as usize - 9));
                    match body {
                        Some(b) if bytes[start] == OP_CHUNK => w.chunk(start as u64, b),
                        _ => w.integrity.corrupt.push(Corruption {
                            offset: start as u64,
                            what: "a chunk the index points at is not there".to_string(),
                            lost: Some((ci.message_start_time, ci.message_end_time)),
                        }),
                    }
                }
                footer = true;
            }
            _ => {
                w.integrity.corrupt.push(Corruption {
                    offset: at as u64,
                    what: "no intact summary to find the chunks after it: the rest of the file \
                           is unread"
                        .to_string(),
                    lost: None,
                });
            }
        }
    }
    w.integrity.complete = footer && data_end && summary_ok && ends_with_magic;
    Ok(w.integrity)
}

const OP_METADATA: u8 = 0x0C;

/// The file's metadata records (name, key → value), in file order. They
/// sit between the chunks, outside any chunk's CRC: the data section's CRC
/// ([`read`]'s integrity) covers them. Stops at the first record whose
/// length runs past the end.
pub fn metadata(bytes: &[u8]) -> Vec<(String, BTreeMap<String, String>)> {
    let mut out = Vec::new();
    if !bytes.starts_with(mcap::MAGIC) {
        return out;
    }
    let mut pos = mcap::MAGIC.len();
    while let Some(len) = u64_at(bytes, pos + 1) {
        let Some(end) = (pos + 9)
            .checked_add(len as usize)
            .filter(|e| *e <= bytes.len())
        else {
            break;
        };
        let op = bytes[pos];
        if op == OP_FOOTER {
            break;
        }
        if op == OP_METADATA
            && let Some(record) = metadata_record(&bytes[pos + 9..end])
        {
            out.push(record);
        }
        pos = end;
    }
    out
}

fn metadata_record(body: &[u8]) -> Option<(String, BTreeMap<String, String>)> {
    let (name, at) = str_at(body, 0)?;
    let n = u32_at(body, at)? as usize;
    let map = body.get(at + 4..(at + 4).checked_add(n)?)?;
    let mut m = BTreeMap::new();
    let mut i = 0;
    while i < map.len() {
        let (k, next) = str_at(map, i)?;
        let (v, next) = str_at(map, next)?;
        m.insert(k, v);
        i = next;
    }
    Some((name, m))
}
