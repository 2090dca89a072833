//! `candump -L` log writer (and reader, for tests and replay).
//!
//! Line format: `(1700000000.123456) can0 123#DEADBEEF`; extended ids with
//! 8 hex digits, remote frames as `123#R` (`123#R4` with a DLC), error
//! frames with the `CAN_ERR_FLAG` in the 8-digit id (`20000040#…`), exactly
//! as can-utils prints them, so `canplayer`, `cansniffer` and Wireshark read
//! the files.
//!
//! [`CandumpWriter::write_frame`] formats into a stack buffer and appends to
//! a `BufWriter`: no allocation, one `write` syscall per buffer-full. The
//! caller keeps it off the RT thread (frames reach it through a ring).

use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use crate::frame::{CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG, CanFrame};

/// Longest line: "(" + 20 + "." + 6 + ") " + 15 + " " + 8 + "#" + 16 + "\n".
pub const MAX_LINE: usize = 96;

const HEX: &[u8; 16] = b"0123456789ABCDEF";

/// Formats one line (with the trailing newline) into `buf`; returns its
/// length. `unix_ns` is wall-clock time (candump prints microseconds).
pub fn format_line(unix_ns: u64, iface: &str, frame: &CanFrame, buf: &mut [u8; MAX_LINE]) -> usize {
    let mut w = Cursor { buf, pos: 0 };
    let secs = unix_ns / 1_000_000_000;
    let micros = (unix_ns % 1_000_000_000) / 1_000;
    w.byte(b'(');
    w.decimal(secs, 1);
    w.byte(b'.');
    w.decimal(micros, 6);
    w.bytes(b") ");
    let name = iface.as_bytes();
    w.bytes(&name[..name.len().min(15)]);
    w.byte(b' ');
    if frame.is_error() || frame.is_extended() {
        let id = frame.linux_id() & !(CAN_EFF_FLAG | CAN_RTR_FLAG);
        w.hex(id, 8);
    } else {
        w.hex(frame.id(), 3);
    }
    w.byte(b'#');
    if frame.is_remote() {
        w.byte(b'R');
        if !frame.is_empty() {
            w.byte(b'0' + frame.len());
        }
    } else {
        for b in frame.data() {
            w.hex(u32::from(*b), 2);
        }
    }
    w.byte(b'\n');
    w.pos
}

struct Cursor<'a> {
    buf: &'a mut [u8; MAX_LINE],
    pos: usize,
}

impl Cursor<'_> {
    fn byte(&mut self, b: u8) {
        if self.pos < MAX_LINE {
            self.buf[self.pos] = b;
            self.pos += 1;
        }
    }
    fn bytes(&mut self, s: &[u8]) {
        for b in s {
            self.byte(*b);
        }
    }
    fn hex(&mut self, v: u32, digits: u32) {
        for i in (0..digits).rev() {
            self.byte(HEX[((v >> (4 * i)) & 0xF) as usize]);
        }
    }
    fn decimal(&mut self, v: u64, min_digits: usize) {
        let mut tmp = [0u8; 20];
        let mut n = 0;
        let mut x = v;
        loop {
            tmp[n] = b'0' + (x % 10) as u8;
            n += 1;
            x /= 10;
            if x == 0 {
                break;
            }
        }
        for _ in n..min_digits {
            self.byte(b'0');
        }
        for i in (0..n).rev() {
            self.byte(tmp[i]);
        }
    }
}

/// Buffered `candump -L` writer for one interface name.
#[derive(Debug)]
pub struct CandumpWriter<W: Write> {
    out: BufWriter<W>,
    iface: String,
    lines: u64,
}

impl CandumpWriter<File> {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path, iface: &str) -> io::Result<CandumpWriter<File>> {
        Ok(CandumpWriter::new(File::create(path)?, iface))
    }
}

impl<W: Write> CandumpWriter<W> {
    /// Wraps `inner` (64 KiB buffer); `iface` is the name printed per line.
    pub fn new(inner: W, iface: &str) -> CandumpWriter<W> {
        CandumpWriter {
            out: BufWriter::with_capacity(64 * 1024, inner),
            iface: iface.chars().take(15).collect(),
            lines: 0,
        }
    }

    /// Appends one frame stamped with `unix_ns` (wall clock).
    pub fn write_frame(&mut self, unix_ns: u64, frame: &CanFrame) -> io::Result<()> {
        let mut buf = [0u8; MAX_LINE];
        let n = format_line(unix_ns, &self.iface, frame, &mut buf);
        self.lines += 1;
        self.out.write_all(&buf[..n])
    }

    /// Appends one frame stamped with the current wall-clock time.
    pub fn write_frame_now(&mut self, frame: &CanFrame) -> io::Result<()> {
        self.write_frame(unix_now_ns(), frame)
    }

    /// Lines written.
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Flushes the buffer to the inner writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the inner writer.
    pub fn into_inner(self) -> io::Result<W> {
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// Wall-clock nanoseconds since the Unix epoch (0 if the clock is before it).
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// One parsed log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TraceRecord {
    /// Timestamp (µs resolution) in ns since the Unix epoch.
    pub unix_ns: u64,
    /// The interface name, e.g. `can0`.
    pub iface: String,
    /// The frame.
    pub frame: CanFrame,
}

/// A line that is not `candump -L` format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TraceParseError {
    /// What is wrong with the line.
    pub reason: &'static str,
}

impl fmt::Display for TraceParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "not a candump -L line: {}", self.reason)
    }
}

impl std::error::Error for TraceParseError {}

fn perr(reason: &'static str) -> TraceParseError {
    TraceParseError { reason }
}

/// Parses one `candump -L` line (classic CAN only).
pub fn parse_line(line: &str) -> Result<TraceRecord, TraceParseError> {
    let mut parts = line.split_ascii_whitespace();
    let ts = parts.next().ok_or(perr("empty line"))?;
    let iface = parts.next().ok_or(perr("no interface"))?;
    let body = parts.next().ok_or(perr("no frame"))?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or(perr("timestamp not in parentheses"))?;
    let (s, us) = ts.split_once('.').ok_or(perr("timestamp without '.'"))?;
    let secs: u64 = s.parse().map_err(|_| perr("bad seconds"))?;
    if us.len() != 6 {
        return Err(perr("timestamp needs 6 fractional digits"));
    }
    let micros: u64 = us.parse().map_err(|_| perr("bad microseconds"))?;
    let (id, data) = body.split_once('#').ok_or(perr("no '#'"))?;
    if data.starts_with('#') {
        return Err(perr("CAN FD frames are not supported"));
    }
    let raw_id = u32::from_str_radix(id, 16).map_err(|_| perr("bad id"))?;
    let can_id = match id.len() {
        3 => raw_id,
        8 if raw_id & CAN_ERR_FLAG != 0 => raw_id,
        8 => raw_id | CAN_EFF_FLAG,
        _ => return Err(perr("id must have 3 or 8 hex digits")),
    };
    let frame = if let Some(r) = data.strip_prefix('R') {
        let dlc = if r.is_empty() {
            0
        } else {
            r.parse::<u8>().map_err(|_| perr("bad remote DLC"))?
        };
        CanFrame::from_linux(can_id | CAN_RTR_FLAG, dlc, [0; 8])
            .map_err(|_| perr("bad remote frame"))?
    } else {
        if data.len() % 2 != 0 || data.len() > 16 {
            return Err(perr("data must be 0 to 8 hex byte pairs"));
        }
        let mut d = [0u8; 8];
        for (i, b) in d.iter_mut().enumerate().take(data.len() / 2) {
            *b = u8::from_str_radix(data.get(2 * i..2 * i + 2).ok_or(perr("bad data"))?, 16)
                .map_err(|_| perr("bad data byte"))?;
        }
        CanFrame::from_linux(can_id, (data.len() / 2) as u8, d).map_err(|_| perr("bad frame"))?
    };
    Ok(TraceRecord {
        unix_ns: secs
            .checked_mul(1_000_000_000)
            .and_then(|n| n.checked_add(micros * 1_000))
            .ok_or(perr("timestamp out of range"))?,
        iface: iface.to_string(),
        frame,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::BusError;

    fn line(ns: u64, f: &CanFrame) -> String {
        let mut buf = [0u8; MAX_LINE];
        let n = format_line(ns, "can0", f, &mut buf);
        String::from_utf8(buf[..n].to_vec()).unwrap()
    }

    #[test]
    fn formats_like_candump() {
        let ns = 1_700_000_000_123_456_789;
        let f = CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap();
        assert_eq!(line(ns, &f), "(1700000000.123456) can0 123#DEADBEEF\n");
        let e = CanFrame::new_extended(0x1ABC_DEF0, &[0]).unwrap();
        assert_eq!(line(0, &e), "(0.000000) can0 1ABCDEF0#00\n");
        let r = CanFrame::new_remote(0x701, false, 0).unwrap();
        assert_eq!(line(1_000_000, &r), "(0.001000) can0 701#R\n");
        let r4 = CanFrame::new_remote(0x701, false, 4).unwrap();
        assert_eq!(line(0, &r4), "(0.000000) can0 701#R4\n");
        let x = BusError::BusOff.to_frame();
        assert_eq!(line(0, &x), "(0.000000) can0 20000040#0000000000000000\n");
        let z = CanFrame::new(0x80, &[]).unwrap();
        assert_eq!(line(0, &z), "(0.000000) can0 080#\n");
    }

    #[test]
    fn parse_roundtrip() {
        let frames = [
            CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap(),
            CanFrame::new_extended(0x1ABC_DEF0, &[1, 2]).unwrap(),
            CanFrame::new_remote(0x701, false, 1).unwrap(),
            BusError::NoAck.to_frame(),
            CanFrame::new(0x80, &[]).unwrap(),
        ];
        for f in frames {
            let l = line(1_700_000_000_000_001_000, &f);
            let r = parse_line(&l).unwrap();
            assert_eq!(r.frame, f, "{l}");
            assert_eq!(r.iface, "can0");
            assert_eq!(r.unix_ns, 1_700_000_000_000_001_000);
        }
        assert!(parse_line("").is_err());
        assert!(parse_line("(1.5) can0 123#00").is_err());
        assert!(parse_line("(1.000000) can0 12#00").is_err());
        assert!(parse_line("(1.000000) can0 123#0").is_err());
        assert!(parse_line("(1.000000) can0 123##100").is_err());
        assert!(parse_line("(1.000000) can0 800#00").is_err());
    }

    #[test]
    fn writer_buffers_lines() {
        let mut w = CandumpWriter::new(Vec::new(), "vcan0");
        let f = CanFrame::new(0x181, &[1]).unwrap();
        w.write_frame(2_000_000_000, &f).unwrap();
        w.write_frame_now(&f).unwrap();
        assert_eq!(w.lines(), 2);
        let out = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let mut it = out.lines();
        assert_eq!(it.next(), Some("(2.000000) vcan0 181#01"));
        assert!(it.next().unwrap().ends_with(" vcan0 181#01"));
    }
}
