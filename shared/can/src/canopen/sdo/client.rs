//! The non-blocking SDO client.

use std::time::Duration;

use super::{
    SDO_BUFFER, SdoAbortCode, SdoBuffer, SdoData, SdoError, SdoReply, SdoResponse, SdoValue,
    client_abort, decode_reply, download_request, download_segment, segmented_download_request,
    upload_request, upload_segment_request,
};
use crate::canopen::NodeId;
use crate::frame::CanFrame;
use crate::time::MonoTime;

const TOGGLE: &str = "toggle bit not alternated";

/// Where a transfer stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Expedited download, or the initiation of a segmented one.
    Download { segmented: bool },
    /// Segments sent up to `pos`; `toggle` of the one awaiting its
    /// confirmation, which is the `last`.
    DownloadSegments {
        pos: usize,
        toggle: bool,
        last: bool,
    },
    /// Upload initiated.
    Upload,
    /// Segments asked for with `toggle`; `size` as the server indicated.
    UploadSegments { toggle: bool, size: Option<u32> },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Pending {
    index: u16,
    sub: u8,
    deadline: MonoTime,
    phase: Phase,
}

/// Non-blocking SDO client for one server node.
///
/// Start a transfer (`download`/`download_bytes`/`upload` return the
/// request frame to send), feed every received frame to
/// [`on_frame`](Self::on_frame), send whatever
/// [`next_request`](Self::next_request) then has (the segments of a
/// segmented transfer, or an abort), and call [`poll`](Self::poll) with
/// the current time to detect timeouts (each exchange of a segmented
/// transfer gets the full timeout). One transfer at a time, as CiA 301
/// allows per SDO channel. Expedited transfers never touch the buffer;
/// nothing allocates.
#[derive(Clone, Copy, Debug)]
pub struct SdoClient {
    node: NodeId,
    timeout_ns: u64,
    pending: Option<Pending>,
    /// The data of a segmented download, or of the last upload.
    buf: SdoBuffer,
    outgoing: Option<CanFrame>,
}

impl SdoClient {
    /// A client for `node` with a per-exchange `timeout`.
    pub fn new(node: NodeId, timeout: Duration) -> SdoClient {
        SdoClient {
            node,
            timeout_ns: u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX),
            pending: None,
            buf: SdoBuffer::new(),
            outgoing: None,
        }
    }

    /// The server node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// True while a transfer waits for its response.
    pub fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Starts an expedited download; returns the frame to send.
    pub fn download(
        &mut self,
        index: u16,
        sub: u8,
        value: SdoValue,
        now: MonoTime,
    ) -> Result<CanFrame, SdoError> {
        self.start(index, sub, now, Phase::Download { segmented: false })?;
        Ok(download_request(self.node, index, sub, value.data()))
    }

    /// Starts a download of `data`: expedited for 1 to 4 bytes, segmented
    /// otherwise (at most [`SDO_BUFFER`] bytes). Returns the frame to send.
    pub fn download_bytes(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        now: MonoTime,
    ) -> Result<CanFrame, SdoError> {
        if (1..=4).contains(&data.len()) {
            self.start(index, sub, now, Phase::Download { segmented: false })?;
            return Ok(download_request(
                self.node,
                index,
                sub,
                SdoData::from_slice(data),
            ));
        }
        let too_long = SdoError::TooLong {
            node: self.node,
            index,
            sub,
            size: data.len(),
        };
        let buf = SdoBuffer::from_slice(data).ok_or(too_long)?;
        self.start(index, sub, now, Phase::Download { segmented: true })?;
        self.buf = buf;
        Ok(segmented_download_request(
            self.node,
            index,
            sub,
            data.len() as u32,
        ))
    }

    /// Starts an upload; returns the frame to send. The server chooses
    /// expedited or segmented.
    pub fn upload(&mut self, index: u16, sub: u8, now: MonoTime) -> Result<CanFrame, SdoError> {
        self.start(index, sub, now, Phase::Upload)?;
        self.buf.clear();
        Ok(upload_request(self.node, index, sub))
    }

    fn start(&mut self, index: u16, sub: u8, now: MonoTime, phase: Phase) -> Result<(), SdoError> {
        if self.pending.is_some() {
            return Err(SdoError::Busy { node: self.node });
        }
        self.outgoing = None;
        self.pending = Some(Pending {
            index,
            sub,
            deadline: now.add_nanos(self.timeout_ns),
            phase,
        });
        Ok(())
    }

    /// Drops a pending transfer without notice.
    pub fn cancel(&mut self) {
        self.pending = None;
        self.outgoing = None;
    }

    /// The request to send next, once: a segment of a segmented transfer,
    /// or the abort of one that failed.
    pub fn next_request(&mut self) -> Option<CanFrame> {
        self.outgoing.take()
    }

    /// The whole value of the last completed upload.
    pub fn uploaded(&self) -> &[u8] {
        self.buf.as_slice()
    }

    /// Feeds a received frame. Returns the outcome when it completes (or
    /// fails) the pending transfer; frames for other nodes/objects and
    /// late answers to earlier requests are ignored. A segmented transfer
    /// goes on through [`next_request`](Self::next_request).
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<Result<SdoResponse, SdoError>> {
        let p = self.pending?;
        let (node, reply) = decode_reply(frame)?;
        if node != self.node {
            return None;
        }
        let (index, sub) = (p.index, p.sub);
        if is_stale(p.phase, &reply, index, sub) {
            return None;
        }
        match (p.phase, reply) {
            (_, SdoReply::Abort { code, .. }) => {
                self.pending = None;
                Some(Err(SdoError::Aborted {
                    node,
                    index,
                    sub,
                    code,
                }))
            }
            (Phase::Download { segmented: false }, SdoReply::DownloadAck { .. }) => {
                self.pending = None;
                Some(Ok(SdoResponse::Downloaded { index, sub }))
            }
            (Phase::Download { segmented: true }, SdoReply::DownloadAck { .. }) => {
                self.send_download_segment(0, false);
                None
            }
            (
                Phase::DownloadSegments { pos, toggle, last },
                SdoReply::DownloadSegmentAck { toggle: t },
            ) => {
                if t != toggle {
                    return Some(Err(self.fail(SdoAbortCode::TOGGLE_BIT, TOGGLE)));
                }
                if last {
                    self.pending = None;
                    return Some(Ok(SdoResponse::Downloaded { index, sub }));
                }
                self.send_download_segment(pos, !toggle);
                None
            }
            (Phase::Upload, SdoReply::Upload { data, .. }) => {
                self.pending = None;
                self.buf = data.into();
                Some(Ok(SdoResponse::Uploaded { index, sub, data }))
            }
            (Phase::Upload, SdoReply::SegmentedUpload { size, .. }) => {
                if let Some(n) = size.filter(|n| *n as usize > SDO_BUFFER) {
                    self.fail(SdoAbortCode::OUT_OF_MEMORY, "");
                    return Some(Err(SdoError::TooLong {
                        node,
                        index,
                        sub,
                        size: n as usize,
                    }));
                }
                self.buf.clear();
                self.ask_upload_segment(false, size);
                None
            }
            (Phase::UploadSegments { toggle, size }, SdoReply::UploadSegment(seg)) => {
                if seg.toggle != toggle {
                    return Some(Err(self.fail(SdoAbortCode::TOGGLE_BIT, TOGGLE)));
                }
                if !self.buf.push(seg.data()) {
                    let size = self.buf.len() + seg.data().len();
                    self.fail(SdoAbortCode::OUT_OF_MEMORY, "");
                    return Some(Err(SdoError::TooLong {
                        node,
                        index,
                        sub,
                        size,
                    }));
                }
                if !seg.last {
                    self.ask_upload_segment(!toggle, size);
                    return None;
                }
                self.pending = None;
                if size.is_some_and(|n| n as usize != self.buf.len()) {
                    return Some(Err(SdoError::Protocol {
                        node,
                        index,
                        sub,
                        reason: "segmented upload shorter or longer than its indicated size",
                    }));
                }
                let data = self.buf.head();
                Some(Ok(SdoResponse::Uploaded { index, sub, data }))
            }
            _ => Some(Err(self.fail(
                SdoAbortCode::BAD_COMMAND,
                "unexpected server command specifier",
            ))),
        }
    }

    /// Ends the transfer with a protocol error and queues the abort.
    fn fail(&mut self, code: SdoAbortCode, reason: &'static str) -> SdoError {
        let (index, sub) = self.pending.map_or((0, 0), |p| (p.index, p.sub));
        self.pending = None;
        self.outgoing = Some(client_abort(self.node, index, sub, code));
        SdoError::Protocol {
            node: self.node,
            index,
            sub,
            reason,
        }
    }

    /// Queues the download segment starting at `pos`.
    fn send_download_segment(&mut self, pos: usize, toggle: bool) {
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        let data = self.buf.as_slice();
        let end = (pos + 7).min(data.len());
        let last = end == data.len();
        self.outgoing = Some(download_segment(self.node, toggle, &data[pos..end], last));
        p.phase = Phase::DownloadSegments {
            pos: end,
            toggle,
            last,
        };
        p.deadline = Self::deadline_after_now(self.timeout_ns, p.deadline);
    }

    fn ask_upload_segment(&mut self, toggle: bool, size: Option<u32>) {
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        self.outgoing = Some(upload_segment_request(self.node, toggle));
        p.phase = Phase::UploadSegments { toggle, size };
        p.deadline = Self::deadline_after_now(self.timeout_ns, p.deadline);
    }

    /// The next exchange gets the full timeout again (measured from the
    /// clock, as the frame that moved the transfer on just arrived).
    fn deadline_after_now(timeout_ns: u64, old: MonoTime) -> MonoTime {
        MonoTime::now().add_nanos(timeout_ns).max(old)
    }

    /// Checks the deadline. On timeout returns the error and the abort frame
    /// (0x05040000) to send, and frees the client.
    pub fn poll(&mut self, now: MonoTime) -> Option<(SdoError, CanFrame)> {
        let p = self.pending?;
        if now < p.deadline {
            return None;
        }
        self.pending = None;
        self.outgoing = None;
        Some((
            SdoError::Timeout {
                node: self.node,
                index: p.index,
                sub: p.sub,
            },
            client_abort(self.node, p.index, p.sub, SdoAbortCode::TIMEOUT),
        ))
    }

    /// The deadline of the pending exchange.
    pub fn deadline(&self) -> Option<MonoTime> {
        self.pending.map(|p| p.deadline)
    }
}

/// A reply that belongs to an earlier, timed-out transfer (or repeats an
/// answer already taken): ignored.
fn is_stale(phase: Phase, reply: &SdoReply, index: u16, sub: u8) -> bool {
    let initiating = matches!(phase, Phase::Download { .. } | Phase::Upload);
    match *reply {
        SdoReply::Abort {
            index: i, sub: s, ..
        } => (i, s) != (index, sub),
        SdoReply::DownloadAck { index: i, sub: s }
        | SdoReply::Upload {
            index: i, sub: s, ..
        }
        | SdoReply::SegmentedUpload {
            index: i, sub: s, ..
        } => (i, s) != (index, sub) || !initiating,
        SdoReply::UploadSegment(_) | SdoReply::DownloadSegmentAck { .. } => initiating,
        SdoReply::Unsupported { .. } => false,
    }
}
