//! The forwarded topics, each typed on its iceoryx2 side and encoded on the
//! Zenoh side.

use crate::link::{LinkClock, StreamGate, Verdict};
use crate::{BridgeError, Stats, keys, next_version, zenoh_err};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
use mbfc_protocol::wire::{self, Envelope, Wire, WireError};
use mbfc_protocol::{
    ForceCommand, OperatorCommand, Sequenced, ServoState, SiteRole, SupervisorStatus,
};
use std::fmt::Debug;
use std::sync::atomic::Ordering;
use zenoh::Wait;

/// A message the bridge forwards: encodable, sequenced, restampable.
pub trait Forwarded: Wire + Sequenced + ZeroCopySend + Copy + Debug + 'static {
    fn set_t_ns(&mut self, t_ns: u64);
}

macro_rules! forwarded {
    ($($t:ty),*) => {$(
        impl Forwarded for $t {
            fn set_t_ns(&mut self, t_ns: u64) {
                self.t_ns = t_ns;
            }
        }
    )*};
}
forwarded!(ServoState, SupervisorStatus, ForceCommand, OperatorCommand);

/// A local topic put on the network.
pub trait Outbound {
    fn pump(
        &mut self,
        sender: u64,
        next_version_names: bool,
        buf: &mut Vec<u8>,
        stats: &Stats,
    ) -> Result<(), BridgeError>;
}

struct Out<T: Forwarded> {
    subscriber: proto::Subscriber<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    last_seq: Option<u64>,
    epoch: u32,
    /// This bridge's start (this PC's clock, like the messages'): a sample
    /// older than that is the service's history (an operator's last
    /// enable, say), never news for the other site.
    started_ns: u64,
}

impl<T: Forwarded> Outbound for Out<T> {
    fn pump(
        &mut self,
        sender: u64,
        next_version_names: bool,
        buf: &mut Vec<u8>,
        stats: &Stats,
    ) -> Result<(), BridgeError> {
        while let Ok(Some(sample)) = self.subscriber.receive() {
            let msg = *sample;
            if msg.t_ns() < self.started_ns {
                continue;
            }
            // The source restarted (its sequence began again): a new epoch,
            // so the peer's gate starts the stream afresh.
            if self.last_seq.is_some_and(|last| msg.seq() <= last) {
                self.epoch = self.epoch.wrapping_add(1);
            }
            self.last_seq = Some(msg.seq());
            if next_version_names {
                wire::encode_as(&msg, &next_version(T::TYPE_NAME), sender, self.epoch, buf);
            } else {
                wire::encode(&msg, sender, self.epoch, buf);
            }
            // A congested link drops (CongestionControl::Drop): never blocks here.
            if self.publisher.put(buf.as_slice()).wait().is_ok() {
                stats.sent.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }
}

fn out<T: Forwarded>(
    node: &Node<ipc::Service>,
    session: &zenoh::Session,
    topic: &proto::Topic,
    key: String,
) -> Result<Box<dyn Outbound>, BridgeError> {
    // Every sample goes to the peer, whose gate judges it.
    let subscriber = proto::subscriber::<T>(node, topic, proto::Reading::Every)?;
    let publisher = crate::realtime_publisher(session, key.clone())
        .map_err(zenoh_err(format!("declare a publisher on {key}")))?;
    Ok(Box::new(Out::<T> {
        subscriber,
        publisher,
        last_seq: None,
        epoch: 0,
        started_ns: mbfc_rt::now_ns(),
    }))
}

/// What this site puts on the network.
pub fn outbound(
    node: &Node<ipc::Service>,
    session: &zenoh::Session,
    keys: &keys::Keys,
    role: SiteRole,
) -> Result<Vec<Box<dyn Outbound>>, BridgeError> {
    Ok(match role {
        SiteRole::Slave => vec![
            out::<ServoState>(
                node,
                session,
                &proto::SERVO_STATE,
                keys.own(keys::SERVO_STATE),
            )?,
            out::<SupervisorStatus>(
                node,
                session,
                &proto::SUPERVISOR_STATUS,
                keys.own(keys::SUPERVISOR_STATUS),
            )?,
        ],
        SiteRole::Master => vec![
            out::<ForceCommand>(
                node,
                session,
                &proto::FORCE_COMMAND,
                keys.own(keys::FORCE_COMMAND),
            )?,
            out::<OperatorCommand>(
                node,
                session,
                &proto::OPERATOR_COMMAND,
                keys.own(keys::OPERATOR_COMMAND),
            )?,
        ],
    })
}

/// A peer's topic published into the local domain.
pub trait Inbound {
    fn suffix(&self) -> &'static str;
    /// Decode, judge and (if fresh) publish one message received at `rx_ns`.
    fn deliver(
        &mut self,
        env: &Envelope<'_>,
        clock: &mut LinkClock,
        rx_ns: u64,
        stats: &Stats,
    ) -> Result<(), WireError>;
}

struct In<T: Forwarded> {
    suffix: &'static str,
    publisher: proto::Publisher<T>,
    /// Notified after each message (the servo's state event on the master site).
    notifier: Option<Notifier<ipc::Service>>,
    gate: StreamGate,
}

impl<T: Forwarded> Inbound for In<T> {
    fn suffix(&self) -> &'static str {
        self.suffix
    }

    fn deliver(
        &mut self,
        env: &Envelope<'_>,
        clock: &mut LinkClock,
        rx_ns: u64,
        stats: &Stats,
    ) -> Result<(), WireError> {
        let mut msg = env.decode::<T>()?;
        match self
            .gate
            .judge(clock, env.sender, env.epoch, msg.seq(), msg.t_ns(), rx_ns)
        {
            Verdict::Fresh {
                local_t_ns,
                lost,
                restarted,
            } => {
                if restarted {
                    println!(
                        "mbfc bridge: {} from the peer (bridge {:016x}, epoch {}) starts at seq {}",
                        T::TYPE_NAME,
                        env.sender,
                        env.epoch,
                        msg.seq()
                    );
                }
                stats.lost.fetch_add(lost, Ordering::Relaxed);
                msg.set_t_ns(local_t_ns);
                if self.publisher.send_copy(msg).is_ok() {
                    stats.forwarded.fetch_add(1, Ordering::Relaxed);
                }
                if let Some(n) = &self.notifier {
                    let _ = n.notify();
                }
            }
            Verdict::Late { .. } => {
                stats.late.fetch_add(1, Ordering::Relaxed);
            }
            Verdict::OutOfOrder => {
                stats.out_of_order.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }
}

fn input<T: Forwarded>(
    node: &Node<ipc::Service>,
    topic: &proto::Topic,
    suffix: &'static str,
    late_ns: u64,
    servo_event: bool,
) -> Result<Box<dyn Inbound>, BridgeError> {
    let publisher = proto::publisher::<T>(node, topic)?;
    let notifier = if servo_event {
        Some(proto::servo_event_notifier(node)?)
    } else {
        None
    };
    Ok(Box::new(In::<T> {
        suffix,
        publisher,
        notifier,
        gate: StreamGate::new(late_ns),
    }))
}

/// What this site takes from the network.
pub fn inbound(
    node: &Node<ipc::Service>,
    role: SiteRole,
    late_ns: u64,
) -> Result<Vec<Box<dyn Inbound>>, BridgeError> {
    Ok(match role {
        SiteRole::Slave => vec![
            input::<ForceCommand>(
                node,
                &proto::FORCE_COMMAND,
                keys::FORCE_COMMAND,
                late_ns,
                false,
            )?,
            input::<OperatorCommand>(
                node,
                &proto::OPERATOR_COMMAND,
                keys::OPERATOR_COMMAND,
                late_ns,
                false,
            )?,
        ],
        SiteRole::Master => vec![
            // The master wakes on the servo's event, as beside a local servo.
            input::<ServoState>(node, &proto::SERVO_STATE, keys::SERVO_STATE, late_ns, true)?,
            input::<SupervisorStatus>(
                node,
                &proto::SUPERVISOR_STATUS,
                keys::SUPERVISOR_STATUS,
                late_ns,
                false,
            )?,
        ],
    })
}
