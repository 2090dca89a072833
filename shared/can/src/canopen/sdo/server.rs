//! The SDO server of a device: expedited and segmented transfers on the
//! device's objects, one transfer at a time (CiA 301 §7.2.4.3).

use super::{
    SdoAbortCode, SdoBuffer, SdoData, SdoRequest, download_response, download_segment_response,
    segmented_upload_response, server_abort, upload_response, upload_segment_response,
};
use crate::canopen::NodeId;
use crate::frame::CanFrame;

/// How the server reaches the device's objects.
pub trait ObjectAccess {
    /// The whole value of an object, or the abort for it.
    fn read(&mut self, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode>;
    /// Whether a segmented download of `size` bytes (if indicated) may
    /// start: the object exists, is writable and takes that size.
    fn check_write(&mut self, index: u16, sub: u8, size: Option<u32>) -> Result<(), SdoAbortCode>;
    /// Writes an object.
    fn write(&mut self, index: u16, sub: u8, data: &SdoBuffer) -> Result<(), SdoAbortCode>;
}

/// A transfer the server completed or refused (for logs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServedTransfer {
    /// Download (write) or upload (read).
    pub write: bool,
    /// The object's index.
    pub index: u16,
    /// The object's sub-index.
    pub sub: u8,
    /// The first (up to) four bytes written or read.
    pub data: SdoData,
    /// The abort code if it was refused.
    pub abort: Option<SdoAbortCode>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Idle,
    Download {
        index: u16,
        sub: u8,
        size: Option<u32>,
        toggle: bool,
        buf: SdoBuffer,
    },
    Upload {
        index: u16,
        sub: u8,
        toggle: bool,
        buf: SdoBuffer,
        pos: usize,
    },
}

/// The server side of one SDO channel. Fixed size; allocates nothing.
#[derive(Clone, Copy, Debug)]
pub struct SdoServer {
    node: NodeId,
    state: State,
}

/// What one request led to: the reply to send, and the transfer it ended.
pub type Served = (Option<CanFrame>, Option<ServedTransfer>);

impl SdoServer {
    /// The server of `node`.
    pub fn new(node: NodeId) -> SdoServer {
        SdoServer {
            node,
            state: State::Idle,
        }
    }

    /// Drops a transfer in progress (NMT reset, boot-up).
    pub fn reset(&mut self) {
        self.state = State::Idle;
    }

    /// True while a segmented transfer is in progress.
    pub fn is_busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Serves one request on `od`.
    pub fn on_request(&mut self, req: SdoRequest, od: &mut impl ObjectAccess) -> Served {
        let node = self.node;
        match req {
            SdoRequest::Download { index, sub, data } => {
                self.state = State::Idle;
                let r = od.write(index, sub, &SdoBuffer::from(data));
                let reply = match r {
                    Ok(()) => download_response(node, index, sub),
                    Err(code) => server_abort(node, index, sub, code),
                };
                (Some(reply), Some(served(true, index, sub, data, r.err())))
            }
            SdoRequest::SegmentedDownload { index, sub, size } => {
                self.state = State::Idle;
                if let Err(code) = od.check_write(index, sub, size) {
                    let rec = served(true, index, sub, SdoData::default(), Some(code));
                    return (Some(server_abort(node, index, sub, code)), Some(rec));
                }
                self.state = State::Download {
                    index,
                    sub,
                    size,
                    toggle: false,
                    buf: SdoBuffer::new(),
                };
                (Some(download_response(node, index, sub)), None)
            }
            SdoRequest::DownloadSegment(seg) => self.download_segment(seg, od),
            SdoRequest::Upload { index, sub } => {
                self.state = State::Idle;
                let buf = match od.read(index, sub) {
                    Ok(b) => b,
                    Err(code) => {
                        let rec = served(false, index, sub, SdoData::default(), Some(code));
                        return (Some(server_abort(node, index, sub, code)), Some(rec));
                    }
                };
                if (1..=4).contains(&buf.len()) {
                    let d = buf.head();
                    let rec = served(false, index, sub, d, None);
                    return (Some(upload_response(node, index, sub, d)), Some(rec));
                }
                self.state = State::Upload {
                    index,
                    sub,
                    toggle: false,
                    buf,
                    pos: 0,
                };
                let size = buf.len() as u32;
                (
                    Some(segmented_upload_response(node, index, sub, size)),
                    None,
                )
            }
            SdoRequest::UploadSegment { toggle } => self.upload_segment(toggle),
            SdoRequest::Abort { .. } => {
                self.state = State::Idle;
                (None, None)
            }
            SdoRequest::Unsupported { index, sub, .. } => {
                self.state = State::Idle;
                let code = SdoAbortCode::BAD_COMMAND;
                let rec = served(true, index, sub, SdoData::default(), Some(code));
                (Some(server_abort(node, index, sub, code)), Some(rec))
            }
        }
    }

    fn download_segment(&mut self, seg: super::Segment, od: &mut impl ObjectAccess) -> Served {
        let node = self.node;
        let State::Download {
            index,
            sub,
            size,
            toggle,
            mut buf,
        } = self.state
        else {
            // A segment outside a transfer.
            return (
                Some(server_abort(node, 0, 0, SdoAbortCode::BAD_COMMAND)),
                None,
            );
        };
        let fail = |s: &mut SdoServer, buf: &SdoBuffer, code: SdoAbortCode| -> Served {
            s.state = State::Idle;
            let rec = served(true, index, sub, buf.head(), Some(code));
            (Some(server_abort(node, index, sub, code)), Some(rec))
        };
        if seg.toggle != toggle {
            return fail(self, &buf, SdoAbortCode::TOGGLE_BIT);
        }
        if !buf.push(seg.data()) {
            return fail(self, &buf, SdoAbortCode::OUT_OF_MEMORY);
        }
        if !seg.last {
            self.state = State::Download {
                index,
                sub,
                size,
                toggle: !toggle,
                buf,
            };
            return (Some(download_segment_response(node, toggle)), None);
        }
        match size.map(|n| n as usize) {
            Some(n) if n < buf.len() => return fail(self, &buf, SdoAbortCode::TOO_LONG),
            Some(n) if n > buf.len() => return fail(self, &buf, SdoAbortCode::TOO_SHORT),
            _ => {}
        }
        if let Err(code) = od.write(index, sub, &buf) {
            return fail(self, &buf, code);
        }
        self.state = State::Idle;
        let rec = served(true, index, sub, buf.head(), None);
        (Some(download_segment_response(node, toggle)), Some(rec))
    }

    fn upload_segment(&mut self, toggle_asked: bool) -> Served {
        let node = self.node;
        let State::Upload {
            index,
            sub,
            toggle,
            buf,
            pos,
        } = self.state
        else {
            return (
                Some(server_abort(node, 0, 0, SdoAbortCode::BAD_COMMAND)),
                None,
            );
        };
        if toggle_asked != toggle {
            self.state = State::Idle;
            let code = SdoAbortCode::TOGGLE_BIT;
            let rec = served(false, index, sub, buf.head(), Some(code));
            return (Some(server_abort(node, index, sub, code)), Some(rec));
        }
        let data = buf.as_slice();
        let end = (pos + 7).min(data.len());
        let last = end == data.len();
        let reply = upload_segment_response(node, toggle, &data[pos..end], last);
        if last {
            self.state = State::Idle;
            return (
                Some(reply),
                Some(served(false, index, sub, buf.head(), None)),
            );
        }
        self.state = State::Upload {
            index,
            sub,
            toggle: !toggle,
            buf,
            pos: end,
        };
        (Some(reply), None)
    }
}

fn served(
    write: bool,
    index: u16,
    sub: u8,
    data: SdoData,
    abort: Option<SdoAbortCode>,
) -> ServedTransfer {
    ServedTransfer {
        write,
        index,
        sub,
        data,
        abort,
    }
}
