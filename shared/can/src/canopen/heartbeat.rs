//! Heartbeat consumer (CiA 301 §7.2.8.3.2.2, object 0x1016 on the consuming
//! side): one instance per monitored node.

use super::{NmtState, NodeId, decode_heartbeat};
use crate::frame::CanFrame;
use crate::time::MonoTime;

/// What a heartbeat (or its absence) means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// A boot-up message; `expected` after an NMT reset we asked for. An
    /// unexpected one means the node rebooted (power loss, watchdog) and
    /// lost its configuration.
    BootUp {
        /// It follows an NMT reset we asked for.
        expected: bool,
    },
    /// The reported NMT state changed (`from` is `None` on the first one).
    StateChanged {
        /// The state before (`None`: the first heartbeat).
        from: Option<NmtState>,
        /// The state now.
        to: NmtState,
    },
    /// No heartbeat within the consumer time. Reported once per loss.
    Lost,
    /// Heartbeats are back after a loss.
    Recovered(NmtState),
}

/// Monitors the heartbeat of one node.
///
/// Monitoring starts at the first heartbeat or at [`arm`](Self::arm);
/// a timeout of 0 disables loss detection (state tracking goes on).
#[derive(Clone, Copy, Debug)]
pub struct HeartbeatConsumer {
    node: NodeId,
    timeout_ns: u64,
    last: Option<MonoTime>,
    state: Option<NmtState>,
    lost: bool,
    expect_boot: bool,
}

impl HeartbeatConsumer {
    /// Consumer for `node` with a timeout in milliseconds (0 = off).
    pub fn new(node: NodeId, timeout_ms: u16) -> HeartbeatConsumer {
        HeartbeatConsumer {
            node,
            timeout_ns: u64::from(timeout_ms) * 1_000_000,
            last: None,
            state: None,
            lost: false,
            expect_boot: false,
        }
    }

    /// The monitored node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Starts loss detection now, as if a heartbeat had just arrived.
    pub fn arm(&mut self, now: MonoTime) {
        self.last = Some(now);
        self.lost = false;
    }

    /// Stops loss detection (until the next heartbeat or `arm`).
    pub fn disarm(&mut self) {
        self.last = None;
        self.lost = false;
    }

    /// The next boot-up is one we asked for (NMT reset sent).
    pub fn expect_boot_up(&mut self) {
        self.expect_boot = true;
    }

    /// Last reported NMT state.
    pub fn state(&self) -> Option<NmtState> {
        self.state
    }

    /// True between a loss and the next heartbeat.
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Feeds any frame; frames other than this node's heartbeat are ignored.
    pub fn on_frame(&mut self, frame: &CanFrame, now: MonoTime) -> Option<HeartbeatEvent> {
        let (node, state) = decode_heartbeat(frame)?;
        if node != self.node {
            return None;
        }
        self.on_state(state, now)
    }

    /// Feeds a decoded heartbeat of this node.
    pub fn on_state(&mut self, state: NmtState, now: MonoTime) -> Option<HeartbeatEvent> {
        let was_lost = self.lost;
        let from = self.state;
        self.last = Some(now);
        self.lost = false;
        self.state = Some(state);
        if state == NmtState::BootUp {
            let expected = self.expect_boot;
            self.expect_boot = false;
            return Some(HeartbeatEvent::BootUp { expected });
        }
        if was_lost {
            return Some(HeartbeatEvent::Recovered(state));
        }
        (from != Some(state)).then_some(HeartbeatEvent::StateChanged { from, to: state })
    }

    /// Checks for a timeout at `now`.
    pub fn poll(&mut self, now: MonoTime) -> Option<HeartbeatEvent> {
        if self.timeout_ns == 0 || self.lost {
            return None;
        }
        let last = self.last?;
        if now.nanos_since(last) > self.timeout_ns {
            self.lost = true;
            return Some(HeartbeatEvent::Lost);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::heartbeat_frame;

    #[test]
    fn loss_recovery_and_boot_up() {
        let n = NodeId::new(3).unwrap();
        let mut c = HeartbeatConsumer::new(n, 100);
        let t = MonoTime::from_millis(1000);
        assert_eq!(c.poll(t.add_millis(500)), None); // not armed
        c.expect_boot_up();
        assert_eq!(
            c.on_frame(&heartbeat_frame(n, NmtState::BootUp), t),
            Some(HeartbeatEvent::BootUp { expected: true })
        );
        assert_eq!(
            c.on_frame(
                &heartbeat_frame(n, NmtState::PreOperational),
                t.add_millis(50)
            ),
            Some(HeartbeatEvent::StateChanged {
                from: Some(NmtState::BootUp),
                to: NmtState::PreOperational
            })
        );
        assert_eq!(
            c.on_frame(
                &heartbeat_frame(n, NmtState::PreOperational),
                t.add_millis(100)
            ),
            None
        );
        let other = NodeId::new(4).unwrap();
        assert_eq!(
            c.on_frame(&heartbeat_frame(other, NmtState::BootUp), t.add_millis(100)),
            None
        );
        assert_eq!(c.poll(t.add_millis(200)), None);
        assert_eq!(c.poll(t.add_millis(201)), Some(HeartbeatEvent::Lost));
        assert_eq!(c.poll(t.add_millis(400)), None); // reported once
        assert!(c.is_lost());
        assert_eq!(
            c.on_state(NmtState::Operational, t.add_millis(500)),
            Some(HeartbeatEvent::Recovered(NmtState::Operational))
        );
        assert_eq!(
            c.on_state(NmtState::BootUp, t.add_millis(510)),
            Some(HeartbeatEvent::BootUp { expected: false })
        );
        c.disarm();
        assert_eq!(c.poll(t.add_millis(5000)), None);
        let mut off = HeartbeatConsumer::new(n, 0);
        off.arm(t);
        assert_eq!(off.poll(t.add_millis(100_000)), None);
    }
}
