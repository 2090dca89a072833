//! A bus scan as the usual CANopen tools do it: the device type (0x1000)
//! of every node id in a range asked for at once, then, of each node that
//! answered, its identity (0x1018) and device name (0x1008, segmented),
//! and its NMT state from its heartbeat or, if it sends none, by node
//! guarding. Blocking; for tools, not the RT loop.

use std::fmt;
use std::time::Duration;

use crate::canopen::sdo::SdoResponse;
use crate::canopen::{
    CobKind, Identity, NmtState, NodeId, SdoClient, SdoError, classify, cob, decode_heartbeat,
};
use crate::frame::CanFrame;
use crate::od;
use crate::time::MonoTime;
use crate::transport::{CanBus, CanError};

/// What a scan found out about one node.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScannedNode {
    /// The node.
    pub node: NodeId,
    /// From its heartbeat or a node-guarding answer.
    pub state: Option<NmtState>,
    /// Device type (object 0x1000).
    pub device_type: u32,
    /// Sub-indices it does not have are `None`.
    pub vendor_id: Option<u32>,
    /// Product code (0x1018 sub 2).
    pub product_code: Option<u32>,
    /// Revision number (0x1018 sub 3).
    pub revision: Option<u32>,
    /// Serial number (0x1018 sub 4).
    pub serial: Option<u32>,
    /// 0x1008, if it has one.
    pub device_name: Option<String>,
}

impl ScannedNode {
    /// Its identity, the missing parts as 0.
    pub fn identity(&self) -> Identity {
        Identity {
            vendor_id: self.vendor_id.unwrap_or(0),
            product_code: self.product_code.unwrap_or(0),
            revision: self.revision.unwrap_or(0),
            serial: self.serial.unwrap_or(0),
        }
    }
}

/// Scans node ids `first..=last`; `timeout` is the per-SDO timeout (and
/// how long the first broadcast of requests is answered).
pub fn scan(
    bus: &mut impl CanBus,
    first: u8,
    last: u8,
    timeout: Duration,
) -> Result<Vec<ScannedNode>, CanError> {
    let mut states = [None; 128];
    let mut clients: Vec<SdoClient> = (first..=last)
        .filter_map(NodeId::new)
        .map(|n| SdoClient::new(n, timeout))
        .collect();
    let now = MonoTime::now();
    for c in &mut clients {
        if let Ok(f) = c.upload(od::DEVICE_TYPE, 0, now) {
            bus.send(&f)?;
        }
    }
    bus.flush()?;
    let mut found = Vec::new();
    let deadline = now + timeout;
    while let Some(f) = bus.recv_until(deadline)? {
        note_state(&f, &mut states);
        for c in &mut clients {
            if let Some(Ok(SdoResponse::Uploaded { data, .. })) = c.on_frame(&f) {
                found.push((c.node(), data.as_u32()));
            }
        }
        if clients.iter().all(|c| !c.is_busy()) {
            break;
        }
    }
    found.sort_by_key(|(n, _)| *n);
    let mut nodes = Vec::new();
    for (node, device_type) in found {
        let mut read = |index: u16, sub: u8| upload(bus, node, index, sub, timeout, &mut states);
        let id = |r: Result<Option<Vec<u8>>, CanError>| -> Result<Option<u32>, CanError> {
            Ok(r?
                .filter(|b| b.len() == 4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
        };
        let vendor_id = id(read(od::IDENTITY, 1))?;
        let product_code = id(read(od::IDENTITY, 2))?;
        let revision = id(read(od::IDENTITY, 3))?;
        let serial = id(read(od::IDENTITY, 4))?;
        let device_name = read(od::DEVICE_NAME, 0)?.map(|b| {
            String::from_utf8_lossy(&b)
                .trim_end_matches('\0')
                .to_string()
        });
        nodes.push(ScannedNode {
            node,
            state: None,
            device_type,
            vendor_id,
            product_code,
            revision,
            serial,
            device_name,
        });
    }
    for n in &mut nodes {
        n.state = match states[usize::from(n.node.get())] {
            Some(s) => Some(s),
            None => guard(bus, n.node, timeout)?,
        };
    }
    Ok(nodes)
}

/// The NMT state a heartbeat reports.
fn note_state(f: &CanFrame, states: &mut [Option<NmtState>; 128]) {
    if let Some((node, state)) = decode_heartbeat(f)
        && state != NmtState::BootUp
    {
        states[usize::from(node.get())] = Some(state);
    }
}

/// One upload, waited for; `None` if the node refused it or did not answer.
fn upload(
    bus: &mut impl CanBus,
    node: NodeId,
    index: u16,
    sub: u8,
    timeout: Duration,
    states: &mut [Option<NmtState>; 128],
) -> Result<Option<Vec<u8>>, CanError> {
    let mut c = SdoClient::new(node, timeout);
    let Ok(req) = c.upload(index, sub, MonoTime::now()) else {
        return Ok(None);
    };
    bus.send(&req)?;
    bus.flush()?;
    loop {
        let Some(deadline) = c.deadline() else {
            return Ok(None);
        };
        match bus.recv_until(deadline)? {
            Some(f) => {
                note_state(&f, states);
                let outcome = c.on_frame(&f);
                if let Some(next) = c.next_request() {
                    bus.send(&next)?;
                    bus.flush()?;
                }
                match outcome {
                    Some(Ok(_)) => return Ok(Some(c.uploaded().to_vec())),
                    Some(Err(SdoError::Aborted { .. } | SdoError::Protocol { .. })) => {
                        return Ok(None);
                    }
                    Some(Err(_)) => return Ok(None),
                    None => {}
                }
            }
            None => {
                if let Some((_, abort)) = c.poll(MonoTime::now()) {
                    bus.send(&abort)?;
                    bus.flush()?;
                    return Ok(None);
                }
            }
        }
    }
}

/// Node guarding: a remote frame on the node's error-control COB-ID.
fn guard(
    bus: &mut impl CanBus,
    node: NodeId,
    timeout: Duration,
) -> Result<Option<NmtState>, CanError> {
    let Ok(rtr) = CanFrame::new_remote(u32::from(cob::heartbeat(node)), false, 1) else {
        return Ok(None);
    };
    bus.send(&rtr)?;
    bus.flush()?;
    let deadline = MonoTime::now() + timeout;
    while let Some(f) = bus.recv_until(deadline)? {
        if let Some(id) = f.std_id()
            && classify(id) == CobKind::Heartbeat(node)
            && !f.is_empty()
        {
            return Ok(NmtState::from_byte(f.data()[0]));
        }
    }
    Ok(None)
}

/// The scan as a table, in the style of the usual CANopen tools.
pub struct ScanTable<'a>(pub &'a [ScannedNode]);

impl fmt::Display for ScanTable<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:>4}  {:<15}  {:<10}  {:<11}  {:<10}  {:<10}  {:<10}  {:<10}  device name",
            "node",
            "NMT state",
            "dev. type",
            "profile",
            "vendor-ID",
            "product",
            "revision",
            "serial"
        )?;
        let hex = |v: Option<u32>| v.map_or("-".to_string(), |v| format!("{v:#010x}"));
        for n in self.0 {
            let profile = match od::device_profile(n.device_type) {
                0 => "-".to_string(),
                p => format!("CiA {p}"),
            };
            writeln!(
                f,
                "{:>4}  {:<15}  {:#010x}  {:<11}  {:<10}  {:<10}  {:<10}  {:<10}  {}",
                n.node.get(),
                n.state.map_or("?".to_string(), |s| s.to_string()),
                n.device_type,
                profile,
                hex(n.vendor_id),
                hex(n.product_code),
                hex(n.revision),
                hex(n.serial),
                n.device_name.as_deref().unwrap_or("-")
            )?;
        }
        write!(f, "{} node(s)", self.0.len())
    }
}
