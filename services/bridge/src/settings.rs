//! What the bridge needs from the validated configuration, taken once at
//! the edge: nothing inside the bridge reads `Config`.

use crate::BridgeError;
use mbfc_config::{BridgeRole, Config};
use mbfc_config::{Endpoint, Transport, UNIX_SOCKET_PATH_MAX};
use mbfc_protocol::SiteRole;
use mbfc_protocol::runtime::RuntimeError;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The PEM files of a TLS link (mutual authentication).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The CA both sites trust.
    pub root_ca: String,
    /// This site's certificate and key.
    pub certificate: String,
    pub private_key: String,
}

/// The emulated network of what this bridge receives (one direction).
#[derive(Debug, Clone, PartialEq)]
pub struct Emulation {
    pub delay_ms: f64,
    pub jitter_ms: f64,
    pub loss: f64,
    pub seed: u64,
    /// Fault injection by signal: a partition, a stall that then flushes.
    pub partition: Duration,
    pub stall: Duration,
}

/// Everything the bridge runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeSettings {
    pub role: SiteRole,
    /// This site's iceoryx2 domain.
    pub domain: String,
    pub key_prefix: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast_scouting: bool,
    /// Some endpoint is `tls/`: these files.
    pub tls: Option<TlsFiles>,
    /// A non-loopback endpoint without TLS was allowed: printed at start.
    pub insecure_warning: Option<String>,
    /// The CPU of the bridge and of Zenoh's threads.
    pub cpu: Option<usize>,
    /// SCHED_FIFO of the bridge and of Zenoh's threads (`rt.soft_priority`), if any.
    pub priority: Option<u8>,
    /// `ZENOH_RUNTIME` (RON), empty for Zenoh's own.
    pub zenoh_runtime: String,
    /// Zenoh's low-latency transport (`bridge.zenoh_lowlatency`).
    pub zenoh_lowlatency: bool,
    /// Further behind its stream than this: refused as late.
    pub late_ns: u64,
    /// Nothing from the peer for this long: the link is lost.
    pub peer_lost_ns: u64,
    pub echo_interval_ns: u64,
    /// `bridge.emulate`: delay, jitter, loss and faults on what arrives.
    pub emulation: Option<Emulation>,
    /// Send every message under its next version's name (compatibility tests).
    pub wire_next_version: bool,
}

fn ns(ms: f64) -> u64 {
    (ms * 1e6) as u64
}

impl BridgeSettings {
    /// From a validated configuration; a bridge needs a site (`bridge.role`).
    pub fn from_config(c: &Config, wire_next_version: bool) -> Result<Self, BridgeError> {
        let b = &c.bridge;
        let role = match b.role {
            BridgeRole::Slave => SiteRole::Slave,
            BridgeRole::Master => SiteRole::Master,
            BridgeRole::Off => return Err(BridgeError::RoleOff),
        };
        let n = &c.network;
        let emulation = b.emulate.then(|| Emulation {
            delay_ms: match role {
                SiteRole::Slave => n.forward_delay_ms(),
                SiteRole::Master => n.backward_delay_ms(),
            },
            jitter_ms: n.jitter_ms,
            loss: n.loss,
            // The two directions draw differently from one seed.
            seed: n.seed.wrapping_add(role as u64),
            partition: Duration::from_secs_f64(b.partition_s),
            stall: Duration::from_secs_f64(b.stall_s),
        });
        let runtime = mbfc_protocol::runtime::runtime_dir;
        let listen = b
            .listen
            .iter()
            .map(|e| resolve_endpoint("bridge.listen", e, &runtime))
            .collect::<Result<Vec<_>, _>>()?;
        let connect = b
            .connect
            .iter()
            .map(|e| resolve_endpoint("bridge.connect", e, &runtime))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(BridgeSettings {
            role,
            domain: c.ipc.domain.clone(),
            key_prefix: b.key_prefix.clone(),
            listen,
            connect,
            multicast_scouting: b.multicast_scouting,
            tls: b.uses_tls().then(|| TlsFiles {
                root_ca: b.tls_root_ca.clone(),
                certificate: b.tls_certificate.clone(),
                private_key: b.tls_private_key.clone(),
            }),
            insecure_warning: b.insecure_warning(),
            cpu: usize::try_from(b.cpu).ok().or(c.rt.other_cpu()),
            priority: c.rt.soft_rt_priority(),
            zenoh_runtime: b.zenoh_runtime.clone(),
            zenoh_lowlatency: b.zenoh_lowlatency,
            late_ns: ns(b.late_ms),
            peer_lost_ns: ns(b.peer_lost_ms),
            echo_interval_ns: ns(b.echo_interval_ms),
            emulation,
            wire_next_version,
        })
    }
}

/// Why a configured endpoint cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum EndpointProblem {
    #[error(transparent)]
    Parse(#[from] mbfc_config::EndpointError),
    #[error("the socket's path has no directory")]
    NoDirectory,
    #[error("the socket's directory must be private to this user (0700): {0}")]
    NotPrivate(#[source] RuntimeError),
    #[error("the private runtime directory: {0}")]
    Runtime(#[source] RuntimeError),
    #[error(
        "the socket's path {0} is {len} bytes, more than a Unix socket takes \
         ({UNIX_SOCKET_PATH_MAX}): use a shorter name or runtime directory",
        len = .0.len()
    )]
    TooLong(String),
}

/// A TLS file of the bridge that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TlsFileError {
    #[error("not a PEM file")]
    NotPem,
    #[error(transparent)]
    Read(#[from] std::io::Error),
}

/// A configured endpoint as Zenoh gets it: a Unix socket's relative path
/// placed in the private runtime directory, an absolute one's directory
/// checked (or made) private, so that no other user can reach the socket.
fn resolve_endpoint(
    field: &'static str,
    text: &str,
    runtime_dir: &dyn Fn() -> Result<PathBuf, RuntimeError>,
) -> Result<String, BridgeError> {
    let err = |source: EndpointProblem| BridgeError::Endpoint {
        field,
        endpoint: text.to_string(),
        source,
    };
    let endpoint = Endpoint::parse(text).map_err(|e| err(e.into()))?;
    if endpoint.transport != Transport::UnixSocket {
        return Ok(text.to_string());
    }
    let given = Path::new(&endpoint.host);
    let path = if given.is_absolute() {
        let dir = given
            .parent()
            .ok_or_else(|| err(EndpointProblem::NoDirectory))?;
        mbfc_protocol::runtime::private_dir(dir)
            .map_err(|e| err(EndpointProblem::NotPrivate(e)))?;
        given.to_path_buf()
    } else {
        runtime_dir()
            .map_err(|e| err(EndpointProblem::Runtime(e)))?
            .join(given)
    };
    let path = path.to_string_lossy().to_string();
    if path.len() > UNIX_SOCKET_PATH_MAX {
        return Err(err(EndpointProblem::TooLong(path)));
    }
    Ok(format!("unixsock-stream/{path}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_config::Loader;

    fn settings(sets: &[&str]) -> Result<BridgeSettings, BridgeError> {
        let c = Loader::new()
            .overrides(sets.iter().copied())
            .load()
            .expect("a valid configuration");
        BridgeSettings::from_config(&c, false)
    }

    #[test]
    fn a_bridge_needs_a_site() {
        assert!(matches!(settings(&[]), Err(BridgeError::RoleOff)));
    }

    #[test]
    fn each_site_emulates_its_inbound_direction_only_when_asked() {
        let s = settings(&["bridge.role=\"slave\""]).unwrap();
        assert_eq!(s.emulation, None);
        let sets = [
            "bridge.emulate=true",
            "network.forward_ms=30",
            "network.backward_ms=10",
        ];
        let slave = settings(&[&sets[..], &["bridge.role=\"slave\""]].concat()).unwrap();
        let master = settings(&[&sets[..], &["bridge.role=\"master\""]].concat()).unwrap();
        // The slave site receives the master's commands (forward), the master the states.
        assert_eq!(slave.emulation.as_ref().unwrap().delay_ms, 30.0);
        assert_eq!(master.emulation.as_ref().unwrap().delay_ms, 10.0);
        assert_ne!(
            slave.emulation.unwrap().seed,
            master.emulation.unwrap().seed
        );
    }

    #[test]
    fn the_bridge_runs_where_the_soft_real_time_processes_run() {
        let s = settings(&["bridge.role=\"master\""]).unwrap();
        let c = Loader::new().load().unwrap();
        assert_eq!(s.cpu, c.rt.other_cpu());
        assert_eq!(s.priority, c.rt.soft_rt_priority());
        let s = settings(&["bridge.role=\"master\"", "bridge.cpu=1"]).unwrap();
        assert_eq!(s.cpu, Some(1));
        let s = settings(&["bridge.role=\"master\"", "rt.soft_priority=0"]).unwrap();
        assert_eq!(s.priority, None);
        assert_eq!(s.late_ns, (c.bridge.late_ms * 1e6) as u64);
    }
}
