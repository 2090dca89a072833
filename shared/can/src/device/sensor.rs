//! A virtual CANopen sensor node: a device that is not a drive (a force
//! sensor, an I/O module) and sends one TPDO per SYNC.
//!
//! [`VirtualSensorNode`] is the device side that the master's sensor nodes
//! ([`crate::master::SensorNodeConfig`]) talk to. Besides what every
//! device does (see [`super::node`]) it has its process data: the objects
//! of its [`SensorProfile`], mapped into TPDO1 by a fixed mapping, whose
//! values the caller sets ([`VirtualSensorNode::set_payload`]) and TPDO1
//! samples on SYNC.

use super::Outbox;
use super::comm::{self, CommObjects, PdoMap};
use super::dictionary::{Dictionary, Object, ObjectKind};
use super::node::{Application, DeviceInfo, HARDWARE_VERSION, Node, NodeCore, SOFTWARE_VERSION};
use crate::canopen::sdo::{SdoAbortCode, SdoBuffer, SdoData};
use crate::canopen::{Identity, NodeId};
use crate::od;

/// What kind of sensor it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorProfile {
    /// Object 0x1000.
    pub device_type: u32,
    /// Object 0x1008.
    pub name: &'static str,
    /// Its process-data objects (0x2000 and up).
    pub objects: &'static [Object],
    /// TPDO1's fixed mapping (entries as in [`od::mapping`]); what does
    /// not fit 64 bits is left out.
    pub tpdo1: &'static [u32],
}

impl SensorProfile {
    /// The mapping, cut at 64 bits.
    fn mapping(&self) -> PdoMap {
        let mut bits = 0u32;
        let n = self
            .tpdo1
            .iter()
            .take_while(|e| {
                bits += u32::from(od::unmap(**e).2);
                bits <= 64
            })
            .count();
        PdoMap::of(&self.tpdo1[..n])
    }
}

/// The sensor's application: its process data.
#[derive(Clone, Debug)]
pub struct SensorApp {
    profile: &'static SensorProfile,
    payload: [u8; 8],
}

/// A simulated sensor node. See the [module docs](self).
pub type VirtualSensorNode = Node<SensorApp>;

impl Application for SensorApp {
    fn dictionary(&self) -> Dictionary {
        Dictionary::new(&[
            comm::COMMON_OBJECTS,
            comm::SENSOR_OBJECTS,
            self.profile.objects,
        ])
    }

    /// TPDO1 invalid (the master validates it) with the fixed mapping.
    fn pdo_defaults(&self, comm: &mut CommObjects) {
        comm.tpdo_map[0] = self.profile.mapping();
    }

    /// A process value: its bytes in the TPDO1 payload.
    fn read(&self, _core: &NodeCore, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
        if sub == 0
            && let Some(o) = self.profile.objects.iter().find(|o| o.index == index)
            && o.kind != ObjectKind::Var
        {
            let highest = o.entries().iter().map(|e| e.sub).max().unwrap_or(0);
            return Ok(SdoData::from_slice(&[highest]).into());
        }
        let mut pos = 0usize;
        for e in self.profile.mapping().mapped() {
            let (i, s, bits) = od::unmap(*e);
            let n = usize::from(bits / 8);
            if (i, s) == (index, sub) {
                return Ok(SdoData::from_slice(&self.payload[pos..pos + n]).into());
            }
            pos += n;
        }
        Err(SdoAbortCode::NO_OBJECT)
    }

    fn write(
        &mut self,
        _core: &mut NodeCore,
        _index: u16,
        _sub: u8,
        _data: &SdoBuffer,
        _out: &mut Outbox,
    ) -> Result<(), SdoAbortCode> {
        Err(SdoAbortCode::READ_ONLY)
    }
}

impl Node<SensorApp> {
    /// A powered-off node of `profile` that answers `identity` in 0x1018.
    pub fn new(
        node: NodeId,
        profile: &'static SensorProfile,
        identity: Identity,
    ) -> VirtualSensorNode {
        let app = SensorApp {
            profile,
            payload: [0; 8],
        };
        let info = DeviceInfo {
            device_type: profile.device_type,
            identity,
            name: profile.name,
            hardware_version: HARDWARE_VERSION,
            software_version: SOFTWARE_VERSION,
        };
        Node::with_app(node, info, app)
    }

    /// Payload bytes of TPDO1 (from the mapping).
    pub fn payload_len(&self) -> u8 {
        self.app.profile.mapping().bytes() as u8
    }

    /// The process values of the next TPDO1s, as TPDO1 carries them (the
    /// first [`payload_len`] bytes count).
    ///
    /// [`payload_len`]: Self::payload_len
    pub fn set_payload(&mut self, data: [u8; 8]) {
        self.app.payload = data;
    }

    /// Sends an EMCY with `code` (and sets the error register).
    pub fn inject_emergency(&mut self, code: u16, out: &mut Outbox) {
        self.core.emergency(code, out);
    }
}
