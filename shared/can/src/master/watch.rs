//! What the master watches on every node, drive or sensor alike: its
//! heartbeat and boot-ups, whether its TPDOs came in each cycle, and
//! where it stands with its configuration after a reboot.

use super::fault::{CanFault, FaultList};
use super::reconfig::ConfigState;
use crate::canopen::{HeartbeatConsumer, HeartbeatEvent, NmtState, NodeId};
use crate::frame::CanFrame;
use crate::time::MonoTime;

/// The watch over one node. Faults are reported once, on detection, and
/// again only after [`rearm`](Self::rearm) or [`watch_afresh`](Self::watch_afresh).
#[derive(Clone, Copy, Debug)]
pub(super) struct NodeWatch {
    pub node: NodeId,
    pub hb: HeartbeatConsumer,
    /// The TPDOs expected per cycle (bit n-1: TPDO n) and those that came.
    need: u8,
    got: u8,
    /// Consecutive cycles without the complete set.
    pub missed: u16,
    /// TPDOs of this node that came after the previous cycle's deadline.
    pub late: u16,
    miss_reported: bool,
    /// The boot-up the start-up waits for came.
    pub booted: bool,
    pub config: ConfigState,
}

/// What a heartbeat frame meant for the node's place in the exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum HeartbeatNews {
    Nothing,
    /// It rebooted unasked: it lost its configuration.
    Rebooted,
}

impl NodeWatch {
    /// A node whose TPDOs `need` (bit mask) make a complete set.
    pub fn new(node: NodeId, need: u8, heartbeat_timeout_ms: u16) -> NodeWatch {
        NodeWatch {
            node,
            hb: HeartbeatConsumer::new(node, heartbeat_timeout_ms),
            need,
            got: 0,
            missed: 0,
            late: 0,
            miss_reported: false,
            booted: false,
            config: ConfigState::Done,
        }
    }

    /// Before the start-up's NMT reset: nothing seen yet, nothing watched.
    pub fn before_start_up(&mut self) {
        self.booted = false;
        self.config = ConfigState::Done;
        self.hb.disarm();
    }

    /// The node (re)entered the exchange at `now`: heartbeat timeout from
    /// now, missed TPDOs counted from zero.
    pub fn watch_afresh(&mut self, now: MonoTime) {
        self.hb.arm(now);
        self.missed = 0;
        self.miss_reported = false;
    }

    /// After a fault reset: report again what persists (a lost heartbeat's
    /// timeout restarts at `now`).
    pub fn rearm(&mut self, now: MonoTime) {
        if self.hb.is_lost() {
            self.hb.arm(now);
        }
        self.miss_reported = false;
    }

    /// A new SYNC: no TPDO of it yet.
    pub fn new_cycle(&mut self) {
        self.got = 0;
    }

    /// TPDO `bit` came; `late` ones belong to the previous SYNC.
    pub fn tpdo(&mut self, bit: u8, late: bool) {
        if late {
            self.late = self.late.saturating_add(1);
        } else {
            self.got |= bit;
        }
    }

    /// Every expected TPDO of this cycle came.
    pub fn fresh(&self) -> bool {
        self.got & self.need == self.need
    }

    /// The end of a cycle: counts a missing TPDO set and checks the
    /// heartbeat, each fault reported once. Returns [`fresh`](Self::fresh).
    pub fn account(&mut self, miss_limit: u16, now: MonoTime, faults: &mut FaultList) -> bool {
        let fresh = self.fresh();
        if fresh {
            self.missed = 0;
            self.miss_reported = false;
        } else {
            self.missed = self.missed.saturating_add(1);
            if self.missed >= miss_limit && !self.miss_reported {
                self.miss_reported = true;
                faults.push(CanFault::TpdoMissing {
                    node: self.node,
                    cycles: self.missed,
                });
            }
        }
        // A rebooted node has no heartbeat until it is configured again.
        if let Some(HeartbeatEvent::Lost) = self.hb.poll(now)
            && !self.config.in_progress()
        {
            faults.push(CanFault::HeartbeatLost { node: self.node });
        }
        fresh
    }

    /// Its missing TPDOs were reported (its commands are held at zero).
    pub fn miss_reported(&self) -> bool {
        self.miss_reported
    }

    /// A heartbeat or boot-up of this node in the cyclic exchange.
    pub fn on_heartbeat(
        &mut self,
        f: &CanFrame,
        now: MonoTime,
        faults: &mut FaultList,
    ) -> HeartbeatNews {
        let node = self.node;
        match self.hb.on_frame(f, now) {
            Some(HeartbeatEvent::BootUp { expected: false }) => {
                faults.push(CanFault::UnexpectedBootUp { node });
                HeartbeatNews::Rebooted
            }
            Some(HeartbeatEvent::StateChanged { to, .. } | HeartbeatEvent::Recovered(to))
                if to != NmtState::Operational
                    && to != NmtState::BootUp
                    && !self.config.in_progress() =>
            {
                faults.push(CanFault::NotOperational { node, state: to });
                HeartbeatNews::Nothing
            }
            _ => HeartbeatNews::Nothing,
        }
    }

    /// A heartbeat during the start-up: notes the boot-up it waits for.
    pub fn on_startup_heartbeat(&mut self, f: &CanFrame, now: MonoTime) {
        if let Some(HeartbeatEvent::BootUp { .. }) = self.hb.on_frame(f, now) {
            self.booted = true;
        }
    }
}
