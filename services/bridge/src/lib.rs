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
//! trip with an echo and publish a [`mbfc_protocol::LinkStatus`] on their domain.
//!
//! The `tx` thread waits on the local event and sends; Zenoh's receive
//! thread publishes what arrives into the domain from its callback
//! (module `receive`); the `rx` thread sends the echo, publishes the link status
//! and releases what the emulation holds. Zenoh's own threads inherit the
//! bridge's CPU and scheduling.

pub mod keys;
pub mod link;
mod ports;
mod receive;
pub mod settings;
mod zenoh_setup;

use mbfc_protocol as proto;
use mbfc_protocol::SiteRole;
pub use mbfc_rt::Stops;
use mbfc_rt::lifecycle::flag_on_signal;
pub use settings::BridgeSettings;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use zenoh::Wait;

pub use zenoh_setup::{realtime_publisher, zenoh_config};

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
    /// iceoryx2 refused a node, service or port.
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    /// Waiting on the local event failed.
    #[error("waiting on {event}: {source}")]
    Wait {
        event: &'static str,
        #[source]
        source: iceoryx2::port::listener::ListenerWaitError,
    },
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("{field} = {path:?}: {source}")]
    Tls {
        field: &'static str,
        path: String,
        #[source]
        source: settings::TlsFileError,
    },
    #[error("{field} = {endpoint:?}: {source}")]
    Endpoint {
        field: &'static str,
        endpoint: String,
        #[source]
        source: settings::EndpointProblem,
    },
    #[error("cannot start the {0} thread")]
    Thread(&'static str),
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |source| BridgeError::Zenoh { what, source }
}

/// SIGINT and SIGTERM stop the bridge; SIGUSR1 and SIGUSR2 are the
/// emulation's partition and stall.
fn lifecycle() -> Result<(Stops, Faults), BridgeError> {
    let stops = Stops::on_signals()?;
    let faults = Faults::default();
    flag_on_signal(signal_hook::consts::SIGUSR1, &faults.partition)?;
    flag_on_signal(signal_hook::consts::SIGUSR2, &faults.stall)?;
    Ok((stops, faults))
}

pub fn main(args: BridgeArgs) -> ExitCode {
    let config = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    match lifecycle().and_then(|(stops, faults)| {
        BridgeSettings::from_config(&config, args.wire_next_version)
            .and_then(|settings| run(&settings, &faults, &stops))
    }) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mbfc bridge: {e}");
            ExitCode::from(match e {
                BridgeError::RoleOff | BridgeError::Tls { .. } | BridgeError::Endpoint { .. } => {
                    mbfc_config::cli::EXIT_BAD_INPUT
                }
                _ => 1,
            })
        }
    }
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
    /// From another bridge than the followed peer.
    pub foreign: AtomicU64,
    pub emulated_drops: AtomicU64,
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

/// Run until `stops` says so (or a thread fails).
pub fn run(s: &BridgeSettings, faults: &Faults, stops: &Stops) -> Result<(), BridgeError> {
    zenoh_setup::check_tls_files(s.tls.as_ref())?;
    // Before any thread exists: Zenoh's runtimes read it once, and its
    // threads inherit this thread's CPU and scheduling.
    zenoh_setup::set_runtime_env(s);
    mbfc_rt::lifecycle::soft_real_time("mbfc bridge", s.cpu, s.priority);
    if let Some(w) = &s.insecure_warning {
        eprintln!("mbfc bridge: {w}");
    }
    let keys = keys::Keys::new(&s.key_prefix, s.role);
    println!(
        "mbfc bridge: {} site, domain {}, listen {:?}, connect {:?}{}; sends {}/*, receives {}/*{}",
        s.role.name(),
        s.domain,
        s.listen,
        s.connect,
        if s.tls.is_some() {
            " (TLS, mutual)"
        } else {
            ""
        },
        keys.own_prefix(),
        keys.peer_prefix(),
        match &s.emulation {
            Some(e) => format!(
                "; emulating {:.1} ms inbound delay, {:.1} ms jitter, loss {}",
                e.delay_ms, e.jitter_ms, e.loss
            ),
            None => String::new(),
        }
    );
    let session = zenoh::open(zenoh_config(s)?)
        .wait()
        .map_err(zenoh_err("open a session"))?;
    let stats = Arc::new(Stats::default());
    // The peer tells a restarted bridge (perhaps on another PC) from this one.
    let sender = proto::random_id();
    let rx = {
        let settings = s.clone();
        let session = session.clone();
        let stats = stats.clone();
        let stops = stops.clone();
        let faults = faults.clone();
        std::thread::Builder::new()
            .name("mbfc-bridge-rx".to_string())
            .spawn(move || {
                let r = receive::run(&settings, &session, sender, stats, &faults, &stops);
                // Whatever ended it ends the bridge.
                stops.request_stop();
                r
            })
            .map_err(|_| BridgeError::Thread("rx"))?
    };
    let tx = send_loop(s, sender, &session, &stats, stops);
    stops.request_stop();
    let rx = rx.join().map_err(|_| BridgeError::Thread("rx"))?;
    let _ = session.close().wait();
    println!(
        "mbfc bridge: stopped; sent {}, forwarded {}, late {}, out of order {}, lost {}, refused {}, foreign {}",
        stats.sent.load(Ordering::Relaxed),
        stats.forwarded.load(Ordering::Relaxed),
        stats.late.load(Ordering::Relaxed),
        stats.out_of_order.load(Ordering::Relaxed),
        stats.lost.load(Ordering::Relaxed),
        stats.refused.load(Ordering::Relaxed),
        stats.foreign.load(Ordering::Relaxed)
    );
    tx.and(rx)
}

/// The slow topics (status, operator) have no event of their own: they
/// are forwarded at least this often, and at once with the next 1 kHz one.
const SLOW_TOPICS_POLL: Duration = Duration::from_millis(5);

/// Local → network: woken by the local event (or after
/// [`SLOW_TOPICS_POLL`]), encode everything new, put it on Zenoh.
fn send_loop(
    s: &BridgeSettings,
    sender: u64,
    session: &zenoh::Session,
    stats: &Stats,
    stops: &Stops,
) -> Result<(), BridgeError> {
    let ipc = proto::ipc_config(&s.domain)?;
    let node = proto::create_node(&ipc, proto::node::BRIDGE)?;
    let keys = keys::Keys::new(&s.key_prefix, s.role);
    let mut out = ports::outbound(&node, session, &keys, s.role)?;
    let event = match s.role {
        SiteRole::Slave => proto::SERVO_STATE_EVENT,
        SiteRole::Master => proto::MASTER_EVENT,
    };
    // The listener's own wait: one syscall between the event and the send.
    let listener = proto::open_event(&node, event)?
        .listener_builder()
        .create()
        .map_err(|e| proto::ProtocolError::port(event, e))?;
    let mut buf = Vec::with_capacity(1024);
    while !stops.stop_requested() {
        match listener.timed_wait(|_| {}, SLOW_TOPICS_POLL) {
            Ok(_) => {}
            // A signal (SIGTERM: the stop flag is set; SIGUSR1/2: the rx thread's).
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(source) => return Err(BridgeError::Wait { event, source }),
        }
        for port in out.iter_mut() {
            port.pump(sender, s.wire_next_version, &mut buf, stats)?;
        }
    }
    Ok(())
}
