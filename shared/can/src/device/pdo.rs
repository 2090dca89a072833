//! A device's PDOs (CiA 301 §7.2.2), as its communication objects
//! configure them. TPDO transmission types:
//! - 1..=240: on every n-th SYNC (from the SYNC start value, sub 6, when
//!   the SYNC carries a counter), sampled at the SYNC;
//! - 0: on a SYNC after the data changed (acyclic synchronous);
//! - 252: sampled at each SYNC, sent on a remote request;
//! - 253: sampled and sent on a remote request;
//! - 254, 255: event-driven: when the mapped data change, and at least
//!   every event timer (sub 5), never closer than the inhibit time (sub 3).
//!
//! Remote requests are answered for TPDOs whose COB-ID allows them (bit
//! 30 clear). RPDOs of types 0..=240 are applied at the next SYNC, others
//! at once. Synchronous TPDOs that would leave after the synchronous
//! window (0x1007) are discarded.

use super::Outbox;
use super::comm::PDOS;
use super::node::{Application, Node, TpdoSent};
use crate::canopen::sdo::SdoData;
use crate::frame::CanFrame;
use crate::od;
use crate::time::MonoTime;

/// EMCY: a SYNC whose length does not match 0x1019.
const EMCY_SYNC_LENGTH: u16 = 0x8240;
/// EMCY: an RPDO shorter than its mapping.
const EMCY_PDO_LENGTH: u16 = 0x8210;

impl<A: Application> Node<A> {
    /// Every PDO's run-time state back to the start (boot-up).
    pub(super) fn reset_pdo_runtime(&mut self) {
        let c = &mut self.core;
        c.rpdo_latch = [None; PDOS];
        c.tpdo_sync_count = [0; PDOS];
        c.tpdo_started = [false; PDOS];
        c.tpdo_last = [None; PDOS];
        c.tpdo_sampled = [None; PDOS];
    }

    /// PDO `i`'s run-time state after its COB-ID was written.
    pub(super) fn reset_pdo(&mut self, rx: bool, i: usize) {
        let c = &mut self.core;
        if rx {
            c.rpdo_latch[i] = None;
        } else {
            c.tpdo_sync_count[i] = 0;
            c.tpdo_started[i] = false;
            c.tpdo_last[i] = None;
            c.tpdo_sampled[i] = None;
        }
    }

    pub(super) fn on_sync(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        self.core.sync_count += 1;
        let counter = self.check_sync_length(frame, out);
        let operational = self.core.operational();
        if operational {
            for i in 0..PDOS {
                if let Some(data) = self.core.rpdo_latch[i].take() {
                    self.apply_rpdo(i, &data, out);
                }
            }
        }
        self.app.on_sync(&mut self.core, now, out);
        if operational {
            self.send_sync_tpdos(counter, now, out);
        }
    }

    /// The SYNC counter, if 0x1019 asks for one; a SYNC of the wrong length
    /// is reported once (EMCY 0x8240) until a right one comes.
    fn check_sync_length(&mut self, frame: &CanFrame, out: &mut Outbox) -> Option<u8> {
        let with_counter = self.core.comm.sync_overflow >= 2;
        let expected = u8::from(with_counter);
        if frame.len() != expected {
            if !self.core.sync_length_reported {
                self.core.sync_length_reported = true;
                self.core.emergency(EMCY_SYNC_LENGTH, out);
            }
            return None;
        }
        self.core.sync_length_reported = false;
        with_counter.then(|| frame.data()[0])
    }

    /// The TPDOs a SYNC triggers.
    fn send_sync_tpdos(&mut self, counter: Option<u8>, now: MonoTime, out: &mut Outbox) {
        let drop = self.core.drop_tpdo_syncs > 0;
        if drop {
            self.core.drop_tpdo_syncs -= 1;
        }
        let mut sent = false;
        for i in 0..PDOS {
            let c = self.core.comm.tpdo_comm[i];
            if !c.valid() {
                continue;
            }
            let f = match c.transmission {
                0 => {
                    let f = self.build_tpdo(i);
                    if self.core.tpdo_last[i].is_some_and(|l| l.frame == f) {
                        continue;
                    }
                    f
                }
                n @ 1..=240 => {
                    if !self.counting(i, c.sync_start, counter) {
                        continue;
                    }
                    let count = &mut self.core.tpdo_sync_count[i];
                    *count = count.saturating_add(1);
                    if *count < n {
                        continue;
                    }
                    *count = 0;
                    self.build_tpdo(i)
                }
                252 => {
                    self.core.tpdo_sampled[i] = Some(self.build_tpdo(i));
                    continue;
                }
                _ => continue,
            };
            if drop {
                continue;
            }
            self.core.tpdo_last[i] = Some(TpdoSent { frame: f, at: now });
            self.send_tpdo(f, true, now, out);
            sent = true;
        }
        if sent {
            self.count_delayed_sync();
        }
    }

    /// A cyclic TPDO with a SYNC start value starts counting at the SYNC
    /// that carries it (when SYNCs carry a counter).
    fn counting(&mut self, i: usize, start: u8, counter: Option<u8>) -> bool {
        let c = &mut self.core;
        if start == 0 || c.tpdo_started[i] {
            return true;
        }
        match counter {
            None => true,
            Some(n) => {
                c.tpdo_started[i] = n == start;
                c.tpdo_started[i]
            }
        }
    }

    /// Event-driven TPDOs (types 254, 255) whose data changed or whose
    /// event timer ran out, unless the inhibit time holds them back.
    pub(super) fn send_event_tpdos(&mut self, now: MonoTime, out: &mut Outbox) {
        if !self.core.operational() {
            return;
        }
        for i in 0..PDOS {
            let c = self.core.comm.tpdo_comm[i];
            if !c.valid() || c.transmission < 254 {
                continue;
            }
            let f = self.build_tpdo(i);
            let last = self.core.tpdo_last[i];
            let since = |l: TpdoSent| now.nanos_since(l.at);
            let changed = last.is_none_or(|l| l.frame != f);
            let timer = u64::from(c.event_timer_ms) * 1_000_000;
            let timer_due = timer > 0 && last.is_some_and(|l| since(l) >= timer);
            let inhibit = u64::from(c.inhibit_100us) * 100_000;
            let inhibited = last.is_some_and(|l| since(l) < inhibit);
            if (changed || timer_due) && !inhibited {
                self.core.tpdo_last[i] = Some(TpdoSent { frame: f, at: now });
                self.send_tpdo(f, false, now, out);
            }
        }
    }

    /// A remote request for the TPDO on `id`.
    pub(super) fn on_tpdo_request(&mut self, id: u16, now: MonoTime, out: &mut Outbox) {
        if !self.core.operational() {
            return;
        }
        let Some(i) = (0..PDOS).find(|&i| {
            let c = self.core.comm.tpdo_comm[i];
            c.valid() && c.id() == id
        }) else {
            return;
        };
        let c = self.core.comm.tpdo_comm[i];
        if !c.rtr_allowed() {
            return;
        }
        // Synchronous ones answer with what the last SYNC sampled.
        let sampled = match c.transmission {
            252 => self.core.tpdo_sampled[i],
            0..=240 => self.core.tpdo_last[i].map(|l| l.frame),
            _ => None,
        };
        let f = sampled.unwrap_or_else(|| self.build_tpdo(i));
        self.core.tpdos_sent += 1;
        if c.transmission >= 253 {
            self.core.tpdo_last[i] = Some(TpdoSent { frame: f, at: now });
        }
        out.push(f);
    }

    /// TPDO `i` from its mapping and the objects' current values.
    fn build_tpdo(&self, i: usize) -> CanFrame {
        let map = &self.core.comm.tpdo_map[i];
        let mut data = [0u8; 8];
        let mut pos = 0usize;
        for e in map.mapped() {
            let (index, sub, bits) = od::unmap(*e);
            let n = usize::from(bits / 8);
            if let Ok(v) = self.read_object(index, sub)
                && pos + n <= 8
            {
                let v = v.as_slice();
                let k = n.min(v.len());
                data[pos..pos + k].copy_from_slice(&v[..k]);
            }
            pos += n;
        }
        let id = self.core.comm.tpdo_comm[i].id();
        CanFrame::from_array(id, pos.min(8) as u8, data)
    }

    /// Queues a TPDO, or holds it for an injected delay. A synchronous
    /// one that would leave after the synchronous window is discarded.
    fn send_tpdo(&mut self, f: CanFrame, synchronous: bool, now: MonoTime, out: &mut Outbox) {
        let c = &mut self.core;
        let window_ns = u64::from(c.comm.sync_window_us) * 1000;
        if synchronous && window_ns > 0 && c.tpdo_delay_ns > window_ns {
            c.window_discarded += 1;
            return;
        }
        c.tpdos_sent += 1;
        if c.tpdo_delay_ns == 0 {
            out.push(f);
        } else if let Some(slot) = c.delayed.iter_mut().find(|s| s.is_none()) {
            *slot = Some((now.add_nanos(c.tpdo_delay_ns), f));
        }
    }

    /// One SYNC's worth of a delay injection is used up.
    fn count_delayed_sync(&mut self) {
        let c = &mut self.core;
        if c.tpdo_delay_ns == 0 {
            return;
        }
        if let Some(left) = c.delay_syncs.as_mut() {
            *left = left.saturating_sub(1);
            if *left == 0 {
                c.tpdo_delay_ns = 0;
                c.delay_syncs = None;
            }
        }
    }

    pub(super) fn on_pdo(&mut self, frame: &CanFrame, out: &mut Outbox) {
        if !self.core.operational() {
            return;
        }
        let id = frame.id();
        for i in 0..PDOS {
            let c = self.core.comm.rpdo_comm[i];
            if !c.valid() || u32::from(c.id()) != id {
                continue;
            }
            if usize::from(frame.len()) < self.core.comm.rpdo_map[i].bytes() {
                self.core.send_emcy(EMCY_PDO_LENGTH, out);
                return;
            }
            if c.transmission <= 240 {
                self.core.rpdo_latch[i] = Some(frame.data_array());
            } else {
                self.apply_rpdo(i, &frame.data_array(), out);
            }
            return;
        }
    }

    fn apply_rpdo(&mut self, i: usize, data: &[u8; 8], out: &mut Outbox) {
        let map = self.core.comm.rpdo_map[i];
        let mut pos = 0usize;
        for e in map.mapped() {
            let (index, sub, bits) = od::unmap(*e);
            let n = usize::from(bits / 8);
            if pos + n > 8 {
                break;
            }
            let d = SdoData::from_slice(&data[pos..pos + n]).into();
            // Mapping was validated on write, so this cannot be refused.
            let _ = self.write_object(index, sub, &d, out);
            pos += n;
        }
    }
}
