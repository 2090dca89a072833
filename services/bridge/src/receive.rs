//! Network → local, in Zenoh's own receive thread: each sample goes through
//! the emulation and the freshness gate and, if due and fresh, straight
//! into the domain from Zenoh's callback, with no queue or thread hand-off
//! in between (measured: the hop to a thread of ours cost ~10–15 µs at
//! p50). The bridge's `rx` thread only sends the echo, publishes the link
//! status and releases what the emulation holds back (a delay, a stall).

use crate::link::{Admit, Emulator, LinkClock, PeerLock, PeerVerdict, RttMeter};
use crate::ports::{self, Inbound};
use crate::settings::BridgeSettings;
use crate::{BridgeError, Faults, Stats, keys, next_version, zenoh_err};
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
use mbfc_protocol::wire::{self, Envelope, WireError};
use mbfc_protocol::{BridgeEcho, LinkStatus, PeerState, SiteRole};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use zenoh::Wait;

/// How often the link status is published (ns).
const STATUS_NS: u64 = 100_000_000;
/// How often the link is described on stdout (ns).
const LINE_NS: u64 = 5_000_000_000;
/// The rx thread's longest sleep: it notices a fault signal or a stop this soon.
const MAX_SLEEP: Duration = Duration::from_millis(20);

/// What the receive path keeps about the peer.
struct Peer {
    last_rx_ns: Option<u64>,
    refused_at_ns: Option<u64>,
    note: String,
    state: PeerState,
}

/// Everything the receive path touches, iceoryx2 ports included.
struct Receiver {
    inbound: Vec<Box<dyn Inbound>>,
    link: proto::Publisher<LinkStatus>,
    echo_out: zenoh::pubsub::Publisher<'static>,
    keys: keys::Keys,
    emulator: Emulator<(&'static str, Vec<u8>)>,
    clock: LinkClock,
    rtt: RttMeter,
    peer: Peer,
    lock: PeerLock,
    stats: Arc<Stats>,
    sender: u64,
    echo_name: String,
    buf: Vec<u8>,
    echo_seq: u64,
    link_seq: u64,
    /// Last: the ports above are made from it and go before it.
    _node: Node<ipc::Service>,
}

/// The receive path's state, made `Send` to live in the one `Mutex` both of
/// its threads share, and confined to it: owned by whichever thread holds
/// the lock, Zenoh's receive thread (a sample) or the bridge's rx thread
/// (timers). Made only inside `Arc::new(Mutex::new(..))`.
struct MutexConfinedReceiver(Receiver);

// SAFETY: the iceoryx2 ports of `ipc::Service` are !Send because they share
// their node's state through `Rc`. `Receiver` owns its node and every port
// made from it, and no `Rc` of theirs is held outside it; it is only ever
// reached through the one `Mutex` around it, so no two threads touch those
// reference counts at once, and the mutex orders every access.
unsafe impl Send for MutexConfinedReceiver {}

fn lock(shared: &Mutex<MutexConfinedReceiver>) -> MutexGuard<'_, MutexConfinedReceiver> {
    // A panic in the other thread ends the bridge anyway; the state stays usable.
    shared.lock().unwrap_or_else(|e| e.into_inner())
}

impl Receiver {
    /// A sample from the peer under `key`, received at `now` (this PC's
    /// clock). Whether the emulation now holds back one message, this one
    /// (the rx thread's wake-up knows of the others: they are due earlier).
    fn arrived(&mut self, key: &str, bytes: &[u8], now: u64) -> bool {
        // Keys this site does not take (a newer peer's extra topic) are ignored.
        if let Some(suffix) = self.keys.suffix_of(key)
            && self.emulator.push(now, (suffix, bytes.to_vec())) != Admit::Queued
        {
            self.stats.emulated_drops.fetch_add(1, Ordering::Relaxed);
        }
        self.release(now);
        self.emulator.queued() == 1
    }

    /// Everything the emulation has due at `now`, in order.
    fn release(&mut self, now: u64) {
        while let Some((_, (suffix, bytes))) = self.emulator.pop_due(now) {
            // Received when the (emulated) network delivers it.
            self.handle(suffix, &bytes, now);
        }
    }

    fn handle(&mut self, suffix: &'static str, bytes: &[u8], rx_ns: u64) {
        let env = match Envelope::parse(bytes) {
            Ok(env) => env,
            Err(e) => return self.refuse(rx_ns, suffix, &e),
        };
        match self.lock.judge(env.sender, rx_ns) {
            PeerVerdict::Peer => {}
            PeerVerdict::NewPeer { replaced } => {
                println!(
                    "mbfc bridge: following the peer bridge {:016x}{}",
                    env.sender,
                    match replaced {
                        Some(old) => format!(" (bridge {old:016x} was lost)"),
                        None => String::new(),
                    }
                );
            }
            PeerVerdict::Foreign { log } => {
                self.stats.foreign.fetch_add(1, Ordering::Relaxed);
                if let Some(n) = log {
                    eprintln!(
                        "mbfc bridge: refused {n} message(s) from bridge {:016x} on {}: \
                         this site follows bridge {:016x}, which is alive (one peer at a \
                         time; {} refused so far)",
                        env.sender,
                        self.keys.peer(suffix),
                        self.lock.peer().unwrap_or(0),
                        self.lock.refused()
                    );
                }
                return;
            }
        }
        self.peer.last_rx_ns = Some(rx_ns);
        if suffix == keys::ECHO {
            match env.decode::<BridgeEcho>() {
                Ok(echo) if echo.reply == 0 => {
                    let answer = BridgeEcho { reply: 1, ..echo };
                    wire::encode_as(&answer, &self.echo_name, self.sender, 0, &mut self.buf);
                    let _ = self.echo_out.put(self.buf.as_slice()).wait();
                }
                Ok(echo) => {
                    self.rtt.reply(echo.t_ns, rx_ns);
                }
                Err(e) => self.refuse(rx_ns, suffix, &e),
            }
            return;
        }
        if let Some(port) = self.inbound.iter_mut().find(|p| p.suffix() == suffix)
            && let Err(e) = port.deliver(&env, &mut self.clock, rx_ns, &self.stats)
        {
            self.refuse(rx_ns, suffix, &e);
        }
    }

    fn refuse(&mut self, now: u64, suffix: &str, e: &WireError) {
        self.stats.refused.fetch_add(1, Ordering::Relaxed);
        // The reason first: the LinkStatus note is short, and both versions must fit.
        let note = format!("{e} ({suffix})");
        if self.peer.note != note {
            eprintln!(
                "mbfc bridge: refused the peer's message on {}: {e}",
                self.keys.peer(suffix)
            );
            self.peer.note = note;
        }
        self.peer.refused_at_ns = Some(now);
    }

    fn send_echo(&mut self, now: u64) {
        self.echo_seq += 1;
        let echo = BridgeEcho {
            seq: self.echo_seq,
            t_ns: now,
            reply: 0,
        };
        wire::encode_as(&echo, &self.echo_name, self.sender, 0, &mut self.buf);
        if self.echo_out.put(self.buf.as_slice()).wait().is_ok() {
            self.stats.sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn publish_status(&mut self, now: u64, role: SiteRole, peer_lost_ns: u64) -> LinkStatus {
        self.link_seq += 1;
        let mut status = link_status(
            self.link_seq,
            now,
            role,
            &self.rtt,
            &mut self.peer,
            &self.stats,
            peer_lost_ns,
        );
        status.foreign = self.lock.refused();
        status.foreign_senders = self.lock.refused_senders();
        status.peer_sender = self.lock.peer().unwrap_or(0);
        let _ = self.link.send_copy(status);
        status
    }
}

/// Run the receive path until `stops` says so.
pub fn run(
    s: &BridgeSettings,
    session: &zenoh::Session,
    sender: u64,
    stats: Arc<Stats>,
    faults: &Faults,
    stops: &mbfc_rt::Stops,
) -> Result<(), BridgeError> {
    let ipc = proto::ipc_config(&s.domain)?;
    let node = proto::create_node(&ipc, "mbfc-bridge-rx")?;
    let keys = keys::Keys::new(&s.key_prefix, s.role);
    let echo_out = crate::realtime_publisher(session, keys.own(keys::ECHO))
        .map_err(zenoh_err("declare the echo publisher"))?;
    let emulator = match &s.emulation {
        Some(e) => Emulator::new(e.delay_ms, e.jitter_ms, e.loss, e.seed),
        None => Emulator::new(0.0, 0.0, 0.0, 0),
    };
    let receiver = Receiver {
        inbound: ports::inbound(&node, s.role, s.late_ns)?,
        link: proto::publisher::<LinkStatus>(&node, &proto::LINK_STATUS)?,
        echo_out,
        keys: keys.clone(),
        emulator,
        clock: LinkClock::default(),
        rtt: RttMeter::default(),
        lock: PeerLock::new(s.peer_lost_ns),
        peer: Peer {
            last_rx_ns: None,
            refused_at_ns: None,
            note: String::new(),
            state: PeerState::NotSeen,
        },
        stats,
        sender,
        echo_name: if s.wire_next_version {
            next_version(<BridgeEcho as wire::Wire>::TYPE_NAME)
        } else {
            <BridgeEcho as wire::Wire>::TYPE_NAME.to_string()
        },
        buf: Vec::with_capacity(64),
        echo_seq: 0,
        link_seq: 0,
        _node: node,
    };
    let shared = Arc::new(Mutex::new(MutexConfinedReceiver(receiver)));
    let subscriber = {
        let shared = shared.clone();
        let rx_thread = std::thread::current();
        session
            .declare_subscriber(keys.peer_wildcard())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let mut guard = lock(&shared);
                // Read under the lock: what the gate and the emulation see is in order.
                let now = mbfc_rt::now_ns();
                let held = guard.0.arrived(sample.key_expr().as_str(), &bytes, now);
                drop(guard);
                // Held back: the rx thread releases it when due.
                if held {
                    rx_thread.unpark();
                }
            })
            .wait()
            .map_err(zenoh_err(format!("subscribe to {}", keys.peer_wildcard())))?
    };
    let mut next_echo = mbfc_rt::now_ns();
    let mut next_status = next_echo;
    let mut next_line = next_echo + LINE_NS;
    while !stops.stop_requested() {
        let now = mbfc_rt::now_ns();
        let next_due = {
            let mut guard = lock(&shared);
            let r = &mut guard.0;
            let emulation = s.emulation.as_ref();
            if faults.partition.swap(false, Ordering::Relaxed)
                && let Some(d) = fault("partition", emulation.map(|e| e.partition))
            {
                r.emulator.partition(now, d);
            }
            if faults.stall.swap(false, Ordering::Relaxed)
                && let Some(d) = fault("stall", emulation.map(|e| e.stall))
            {
                r.emulator.stall(now, d);
            }
            r.release(now);
            if now >= next_echo {
                next_echo = now + s.echo_interval_ns;
                r.send_echo(now);
            }
            if now >= next_status {
                next_status = now + STATUS_NS;
                let status = r.publish_status(now, s.role, s.peer_lost_ns);
                if now >= next_line {
                    next_line = now + LINE_NS;
                    println!("mbfc bridge: {}", status.describe());
                }
            }
            r.emulator.next_due_ns()
        };
        let wake = next_due.map_or(next_echo.min(next_status), |d| {
            d.min(next_echo).min(next_status)
        });
        let now = mbfc_rt::now_ns();
        std::thread::park_timeout(Duration::from_nanos(wake.saturating_sub(now)).min(MAX_SLEEP));
    }
    subscriber
        .undeclare()
        .wait()
        .map_err(zenoh_err("undeclare the subscriber"))?;
    Ok(())
}

/// The duration (ns) of a fault asked for by signal, if the emulation is on.
fn fault(what: &str, duration: Option<Duration>) -> Option<u64> {
    match duration {
        Some(d) => {
            println!(
                "mbfc bridge: fault injection: {what} of {} s",
                d.as_secs_f64()
            );
            Some(d.as_nanos() as u64)
        }
        None => {
            println!("mbfc bridge: ignored a {what} request: bridge.emulate is off");
            None
        }
    }
}

fn link_status(
    seq: u64,
    now: u64,
    role: SiteRole,
    rtt: &RttMeter,
    peer: &mut Peer,
    stats: &Stats,
    peer_lost_ns: u64,
) -> LinkStatus {
    let age = peer.last_rx_ns.map_or(u64::MAX, |t| now.saturating_sub(t));
    let state = if peer
        .refused_at_ns
        .is_some_and(|t| now.saturating_sub(t) < 1_000_000_000)
    {
        PeerState::Refused
    } else if peer.last_rx_ns.is_none() {
        PeerState::NotSeen
    } else if age > peer_lost_ns {
        PeerState::Lost
    } else {
        PeerState::Up
    };
    if state != peer.state {
        println!(
            "mbfc bridge: peer {} -> {}{}",
            peer.state.name(),
            state.name(),
            if state == PeerState::Refused {
                format!(" ({})", peer.note)
            } else {
                String::new()
            }
        );
        peer.state = state;
    }
    let mut s = LinkStatus {
        seq,
        t_ns: now,
        rtt_ns: rtt.last_ns,
        rtt_max_ns: rtt.max_ns,
        rtt_samples: rtt.samples,
        rx_age_ns: age,
        sent: stats.sent.load(Ordering::Relaxed),
        forwarded: stats.forwarded.load(Ordering::Relaxed),
        late: stats.late.load(Ordering::Relaxed),
        out_of_order: stats.out_of_order.load(Ordering::Relaxed),
        lost: stats.lost.load(Ordering::Relaxed),
        refused: stats.refused.load(Ordering::Relaxed),
        emulated_drops: stats.emulated_drops.load(Ordering::Relaxed),
        site: role as u8,
        peer: state as u8,
        ..LinkStatus::default()
    };
    if state == PeerState::Refused {
        s.set_note(&peer.note);
    }
    s
}
