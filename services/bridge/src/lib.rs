//! `mbfc bridge`: forwards between this site's iceoryx2 domain and Zenoh.
//!
//! The slave site's bridge publishes what the master needs (ServoState,
//! SupervisorStatus) and subscribes to what the master sends (ForceCommand,
//! OperatorCommand); the master site's does the reverse. The servo never
//! touches the network. Messages travel in the versioned wire encoding of
//! [`mbfc_protocol::wire`]; a message of another version is refused, naming
//! both. What arrives is judged by [`link::StreamGate`] on this PC's clock
//! (a stalled link's flushed messages are refused; the rest are restamped in
//! local time, so the servo's own staleness rules apply), optionally through
//! the network emulation of [`link::Emulator`]. The bridges measure the round
//! trip with an echo and publish a [`LinkStatus`] on their domain.
//!
//! Two threads: `tx` waits on the local events and sends; `rx` waits on
//! Zenoh's queue, the emulation's next release and its timers, and publishes
//! into the domain. Zenoh's own threads inherit the bridge's CPU.

pub mod keys;
pub mod link;
mod ports;
mod zenoh_setup;

use iceoryx2::prelude::*;
use link::{Admit, Emulator, LinkClock, RttMeter};
use mbfc_config::{BridgeRole, Config};
use mbfc_protocol as proto;
use mbfc_protocol::wire::{self, Envelope, WireError};
use mbfc_protocol::{BridgeEcho, LinkStatus, PeerState, SiteRole};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use zenoh::Wait;

pub use zenoh_setup::zenoh_config;

#[derive(Debug, Clone, clap::Args)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub config: mbfc_config::cli::ConfigArgs,
    /// For compatibility tests only: send every message under its next
    /// version's name, as a bridge built from a newer tree would.
    #[arg(long, hide = true)]
    pub wire_next_version: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("bridge.role is \"off\": set \"slave\" or \"master\" (the site this PC is)")]
    RoleOff,
    #[error("{0}")]
    Ipc(String),
    #[error("zenoh: {what}: {message}")]
    Zenoh { what: String, message: String },
    #[error("{field} = {path:?}: {message}")]
    Tls {
        field: &'static str,
        path: String,
        message: String,
    },
    #[error("cannot start the {0} thread")]
    Thread(&'static str),
}

fn ipc_err(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Ipc(e.to_string())
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |e| BridgeError::Zenoh {
        what,
        message: e.to_string(),
    }
}

pub fn main(args: BridgeArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let faults = Faults::default();
    let _ = signal_hook::flag::register(signal_hook::consts::SIGUSR1, faults.partition.clone());
    let _ = signal_hook::flag::register(signal_hook::consts::SIGUSR2, faults.stall.clone());
    let options = Options {
        wire_next_version: args.wire_next_version,
    };
    match run(&config, &options, &faults, &stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mbfc bridge: {e}");
            ExitCode::from(match e {
                BridgeError::RoleOff | BridgeError::Tls { .. } => mbfc_config::cli::EXIT_BAD_INPUT,
                _ => 1,
            })
        }
    }
}

/// How the bridge was asked to run besides its configuration.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub wire_next_version: bool,
}

/// Fault injection of the emulation, set by signals.
#[derive(Debug, Clone, Default)]
pub struct Faults {
    pub partition: Arc<AtomicBool>,
    pub stall: Arc<AtomicBool>,
}

/// Counters shared by the two threads, for the link status.
#[derive(Debug, Default)]
pub struct Stats {
    pub sent: AtomicU64,
    pub forwarded: AtomicU64,
    pub late: AtomicU64,
    pub out_of_order: AtomicU64,
    pub lost: AtomicU64,
    pub refused: AtomicU64,
    pub emulated_drops: AtomicU64,
}

fn site(role: BridgeRole) -> Result<SiteRole, BridgeError> {
    match role {
        BridgeRole::Slave => Ok(SiteRole::Slave),
        BridgeRole::Master => Ok(SiteRole::Master),
        BridgeRole::Off => Err(BridgeError::RoleOff),
    }
}

/// The name a newer build would give a message: `….vN` → `….v(N+1)`.
pub fn next_version(name: &str) -> String {
    match name.rsplit_once(".v") {
        Some((base, n)) if n.parse::<u32>().is_ok() => {
            format!("{base}.v{}", n.parse::<u32>().unwrap_or(0) + 1)
        }
        _ => format!("{name}.v2"),
    }
}

/// Run until `stop` is set.
pub fn run(
    config: &Config,
    options: &Options,
    faults: &Faults,
    stop: &Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let role = site(config.bridge.role)?;
    let b = &config.bridge;
    zenoh_setup::check_tls_files(b)?;
    // Before any thread exists: Zenoh's runtimes read it once, and its
    // threads inherit this thread's CPU.
    zenoh_setup::set_runtime_env(b);
    let cpu = usize::try_from(b.cpu).ok().or(config.rt.other_cpu());
    if let Some(cpu) = cpu {
        mbfc_rt::setup::pin_current_thread(cpu);
    }
    if let Some(w) = b.insecure_warning() {
        eprintln!("mbfc bridge: {w}");
    }
    let keys = keys::Keys::new(&b.key_prefix, role);
    println!(
        "mbfc bridge: {} site, domain {}, listen {:?}, connect {:?}{}; sends {}/*, receives {}/*{}",
        role.name(),
        config.ipc.domain,
        b.listen,
        b.connect,
        if b.uses_tls() { " (TLS, mutual)" } else { "" },
        keys.own_prefix(),
        keys.peer_prefix(),
        if b.emulate {
            format!(
                "; emulating {:.1} ms inbound delay, {:.1} ms jitter, loss {}",
                inbound_delay_ms(config, role),
                config.network.jitter_ms,
                config.network.loss
            )
        } else {
            String::new()
        }
    );
    let session = zenoh::open(zenoh_config(config)?)
        .wait()
        .map_err(zenoh_err("open a session"))?;
    let stats = Arc::new(Stats::default());
    let rx = {
        let config = config.clone();
        let session = session.clone();
        let stats = stats.clone();
        let stop = stop.clone();
        let faults = faults.clone();
        let options = options.clone();
        std::thread::Builder::new()
            .name("mbfc-bridge-rx".to_string())
            .spawn(move || {
                let r = receive_loop(&config, &options, role, &session, &stats, &faults, &stop);
                // Whatever ended it ends the bridge.
                stop.store(true, Ordering::SeqCst);
                r
            })
            .map_err(|_| BridgeError::Thread("rx"))?
    };
    let tx = send_loop(config, options, role, &session, &stats, stop);
    stop.store(true, Ordering::SeqCst);
    let rx = rx.join().map_err(|_| BridgeError::Thread("rx"))?;
    let _ = session.close().wait();
    println!(
        "mbfc bridge: stopped; sent {}, forwarded {}, late {}, out of order {}, lost {}, refused {}",
        stats.sent.load(Ordering::Relaxed),
        stats.forwarded.load(Ordering::Relaxed),
        stats.late.load(Ordering::Relaxed),
        stats.out_of_order.load(Ordering::Relaxed),
        stats.lost.load(Ordering::Relaxed),
        stats.refused.load(Ordering::Relaxed)
    );
    tx.and(rx)
}

/// The emulated one-way delay of what this site receives (ms).
pub fn inbound_delay_ms(config: &Config, role: SiteRole) -> f64 {
    match role {
        SiteRole::Slave => config.network.forward_delay_ms(),
        SiteRole::Master => config.network.backward_delay_ms(),
    }
}

/// Local → network: wake on the local event (or every few ms for the
/// slow topics), encode everything new, put it on Zenoh.
fn send_loop(
    config: &Config,
    options: &Options,
    role: SiteRole,
    session: &zenoh::Session,
    stats: &Stats,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let ipc = proto::ipc_config(&config.ipc.domain).map_err(ipc_err)?;
    let node = proto::create_node(&ipc, proto::node::BRIDGE).map_err(ipc_err)?;
    let keys = keys::Keys::new(&config.bridge.key_prefix, role);
    let sender_id = sender_id();
    let mut out = ports::outbound(&node, session, &keys, role, config.bridge.subscriber_buffer)?;
    let event = match role {
        SiteRole::Slave => proto::SERVO_STATE_EVENT,
        SiteRole::Master => proto::MASTER_EVENT,
    };
    let listener = proto::open_event(&node, event)
        .map_err(ipc_err)?
        .listener_builder()
        .create()
        .map_err(ipc_err)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| BridgeError::Ipc(format!("cannot create a WaitSet: {e:?}")))?;
    let _event_guard = waitset
        .attach_notification(&listener)
        .map_err(|e| BridgeError::Ipc(format!("cannot attach {event}: {e:?}")))?;
    // The slow topics (status, operator) without an event of their own.
    let _tick = waitset
        .attach_interval(Duration::from_millis(5))
        .map_err(|e| BridgeError::Ipc(format!("cannot attach an interval: {e:?}")))?;
    let mut buf = Vec::with_capacity(1024);
    while !stop.load(Ordering::Relaxed) {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(50),
            )
            .map_err(|e| BridgeError::Ipc(format!("WaitSet failed: {e:?}")))?;
        let _ = listener.try_wait(|_| {});
        for port in out.iter_mut() {
            port.pump(sender_id, options.wire_next_version, &mut buf, stats)?;
        }
    }
    Ok(())
}

/// A random id for this bridge's run, so the peer tells a restarted bridge
/// (perhaps on another PC, with another clock) from this one.
fn sender_id() -> u64 {
    let mut bytes = [0u8; 8];
    if std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes))
        .is_err()
    {
        bytes = (mbfc_rt::now_ns() ^ (std::process::id() as u64) << 32).to_le_bytes();
    }
    u64::from_le_bytes(bytes) | 1
}

/// What the receive loop keeps about the peer.
struct Peer {
    last_rx_ns: Option<u64>,
    refused_at_ns: Option<u64>,
    note: String,
    state: PeerState,
}

/// Network → local: Zenoh's queue through the emulation and the gate into
/// the domain; the echo; the link status.
fn receive_loop(
    config: &Config,
    options: &Options,
    role: SiteRole,
    session: &zenoh::Session,
    stats: &Stats,
    faults: &Faults,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let b = &config.bridge;
    let ipc = proto::ipc_config(&config.ipc.domain).map_err(ipc_err)?;
    let node = proto::create_node(&ipc, "mbfc-bridge-rx").map_err(ipc_err)?;
    let keys = keys::Keys::new(&b.key_prefix, role);
    let mut inbound = ports::inbound(&node, &keys, role, (b.late_ms * 1e6) as u64)?;
    let link = proto::open_topic::<LinkStatus>(&node, &proto::LINK_STATUS)
        .map_err(ipc_err)?
        .publisher_builder()
        .create()
        .map_err(ipc_err)?;
    let subscriber = session
        .declare_subscriber(keys.peer_wildcard())
        .with(zenoh::handlers::FifoChannel::new(b.subscriber_buffer))
        .wait()
        .map_err(zenoh_err(format!("subscribe to {}", keys.peer_wildcard())))?;
    let echo_out = session
        .declare_publisher(keys.own(keys::ECHO))
        .express(true)
        .priority(zenoh::qos::Priority::RealTime)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(zenoh_err("declare the echo publisher"))?;
    let n = &config.network;
    let mut emulator = Emulator::<(&'static str, Vec<u8>)>::new(
        if b.emulate {
            inbound_delay_ms(config, role)
        } else {
            0.0
        },
        if b.emulate { n.jitter_ms } else { 0.0 },
        if b.emulate { n.loss } else { 0.0 },
        n.seed.wrapping_add(role as u64),
    );
    let sender = sender_id();
    let echo_name = if options.wire_next_version {
        next_version(<BridgeEcho as wire::Wire>::TYPE_NAME)
    } else {
        <BridgeEcho as wire::Wire>::TYPE_NAME.to_string()
    };
    let mut rtt = RttMeter::default();
    let mut clock = LinkClock::default();
    let mut peer = Peer {
        last_rx_ns: None,
        refused_at_ns: None,
        note: String::new(),
        state: PeerState::NotSeen,
    };
    let echo_ns = (b.echo_interval_ms * 1e6) as u64;
    let status_ns = 100_000_000u64;
    let mut next_echo = mbfc_rt::now_ns();
    let mut next_status = next_echo;
    let mut next_line = next_echo + 5_000_000_000;
    let (mut echo_seq, mut link_seq) = (0u64, 0u64);
    let mut buf = Vec::with_capacity(64);
    while !stop.load(Ordering::Relaxed) {
        let now = mbfc_rt::now_ns();
        let wake = [Some(next_echo), Some(next_status), emulator.next_due_ns()]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(now);
        let wait = Duration::from_nanos(wake.saturating_sub(now).min(20_000_000));
        let sample = subscriber
            .recv_timeout(wait)
            .map_err(zenoh_err("receive"))?;
        let now = mbfc_rt::now_ns();
        if let Some(sample) = sample {
            // Keys this site does not take (a newer peer's extra topic) are ignored.
            if let Some(suffix) = keys.suffix_of(sample.key_expr().as_str()) {
                let bytes = sample.payload().to_bytes().into_owned();
                if emulator.push(now, (suffix, bytes)) != Admit::Queued {
                    stats.emulated_drops.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        if faults.partition.swap(false, Ordering::Relaxed) {
            apply_fault(b.emulate, "partition", b.partition_s, |d| {
                emulator.partition(now, d)
            });
        }
        if faults.stall.swap(false, Ordering::Relaxed) {
            apply_fault(b.emulate, "stall", b.stall_s, |d| emulator.stall(now, d));
        }
        while let Some((_, (suffix, bytes))) = emulator.pop_due(now) {
            // Received when the (emulated) network delivers it.
            let rx_ns = now;
            peer.last_rx_ns = Some(rx_ns);
            let env = match Envelope::parse(&bytes) {
                Ok(env) => env,
                Err(e) => {
                    refuse(&mut peer, stats, rx_ns, &keys.peer(suffix), &e);
                    continue;
                }
            };
            if suffix == keys::ECHO {
                match env.decode::<BridgeEcho>() {
                    Ok(echo) if echo.reply == 0 => {
                        let answer = BridgeEcho { reply: 1, ..echo };
                        wire::encode_as(&answer, &echo_name, sender, 0, &mut buf);
                        let _ = echo_out.put(buf.clone()).wait();
                    }
                    Ok(echo) => {
                        rtt.reply(echo.t_ns, now);
                    }
                    Err(e) => refuse(&mut peer, stats, rx_ns, &keys.peer(suffix), &e),
                }
                continue;
            }
            if let Some(port) = inbound.iter_mut().find(|p| p.suffix() == suffix)
                && let Err(e) = port.deliver(&env, &mut clock, rx_ns, stats)
            {
                refuse(&mut peer, stats, rx_ns, &keys.peer(suffix), &e);
            }
        }
        if now >= next_echo {
            next_echo = now + echo_ns;
            echo_seq += 1;
            let echo = BridgeEcho {
                seq: echo_seq,
                t_ns: now,
                reply: 0,
            };
            wire::encode_as(&echo, &echo_name, sender, 0, &mut buf);
            if echo_out.put(buf.clone()).wait().is_ok() {
                stats.sent.fetch_add(1, Ordering::Relaxed);
            }
        }
        if now >= next_status {
            next_status = now + status_ns;
            link_seq += 1;
            let status = link_status(link_seq, now, role, &rtt, &mut peer, stats, b.peer_lost_ms);
            let _ = link.send_copy(status);
            if now >= next_line {
                next_line = now + 5_000_000_000;
                println!("mbfc bridge: {}", status.describe());
            }
        }
    }
    Ok(())
}

fn apply_fault(emulate: bool, what: &str, seconds: f64, apply: impl FnOnce(u64)) {
    if emulate {
        println!("mbfc bridge: fault injection: {what} of {seconds} s");
        apply((seconds * 1e9) as u64);
    } else {
        println!("mbfc bridge: ignored a {what} request: bridge.emulate is off");
    }
}

fn refuse(peer: &mut Peer, stats: &Stats, now: u64, key: &str, e: &WireError) {
    stats.refused.fetch_add(1, Ordering::Relaxed);
    // The reason first: the LinkStatus note is short, and both versions must fit.
    let topic = key.rsplit('/').next().unwrap_or(key);
    let note = format!("{e} ({topic})");
    if peer.note != note {
        eprintln!("mbfc bridge: refused the peer's message on {key}: {e}");
        peer.note = note;
    }
    peer.refused_at_ns = Some(now);
}

fn link_status(
    seq: u64,
    now: u64,
    role: SiteRole,
    rtt: &RttMeter,
    peer: &mut Peer,
    stats: &Stats,
    peer_lost_ms: f64,
) -> LinkStatus {
    let age = peer.last_rx_ns.map_or(u64::MAX, |t| now.saturating_sub(t));
    let state = if peer
        .refused_at_ns
        .is_some_and(|t| now.saturating_sub(t) < 1_000_000_000)
    {
        PeerState::Refused
    } else if peer.last_rx_ns.is_none() {
        PeerState::NotSeen
    } else if age as f64 > peer_lost_ms * 1e6 {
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
