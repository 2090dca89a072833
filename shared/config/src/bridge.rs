//! The bridge between a site's iceoryx2 domain and Zenoh (`[bridge]`), for
//! teleoperation across two PCs: which site this is, the Zenoh endpoints,
//! TLS, and how the bridge judges what it receives. The network itself (its
//! delay, jitter, loss; emulated by the bridges when `bridge.emulate`) is
//! `[network]`.

use crate::check::{cpu, path_text, range};
use crate::{Config, ConfigError};
use serde::{Deserialize, Serialize};

/// Which site this PC is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BridgeRole {
    /// One PC, no network: the master runs beside the servo (no bridge).
    Off,
    /// The robot's site: servo, supervisor, logger and a bridge; the master is remote.
    Slave,
    /// The operator's site: the master, a logger and a bridge; the robot is remote.
    Master,
}

impl BridgeRole {
    /// The role as written in the configuration (`off`, `slave`, `master`).
    pub fn name(self) -> &'static str {
        match self {
            BridgeRole::Off => "off",
            BridgeRole::Slave => "slave",
            BridgeRole::Master => "master",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[bridge]`: the process that carries a site's messages to the other site over Zenoh.
pub struct BridgeConfig {
    /// Which site this PC's bridge serves (`off`: one site, no bridge).
    pub role: BridgeRole,
    /// `mbfc run` only: run both sites on this PC, the slave in `ipc.domain`
    /// and the master in `master_domain`, their bridges over Zenoh (the
    /// master's connects to the slave's `listen` endpoints).
    pub both_sites: bool,
    /// With `both_sites`: the master site's iceoryx2 domain.
    pub master_domain: String,
    /// Zenoh keys start with this (two labs on one network use two prefixes).
    pub key_prefix: String,
    /// Zenoh endpoints to listen on and to connect to
    /// (`unixsock-stream/bridge.sock` between two sites on one PC, a path
    /// relative to the private runtime directory; `tls/192.0.2.10:7447`
    /// between PCs). One site listens, the other connects.
    pub listen: Vec<String>,
    /// Endpoints to connect to (the other site's `listen`).
    pub connect: Vec<String>,
    /// Zenoh's multicast scouting (finds peers by itself; off: only the endpoints above).
    pub multicast_scouting: bool,
    /// Accept a `tcp/` endpoint, loopback included: no authentication
    /// (printed as a warning at start).
    pub allow_insecure: bool,
    /// PEM files for `tls/` endpoints: the CA both sites trust, this site's
    /// certificate and key (mutual authentication: each site checks the other's).
    pub tls_root_ca: String,
    /// This site's certificate (PEM).
    pub tls_certificate: String,
    /// This site's private key (PEM).
    pub tls_private_key: String,
    /// The bridge's CPU (-1: rt.housekeeping_cpu); Zenoh's threads inherit it.
    pub cpu: i32,
    /// Zenoh's tokio runtimes (`ZENOH_RUNTIME`, RON; empty: Zenoh's own
    /// default); an environment value wins. sim.toml's: one worker per
    /// runtime, the receive and accept work handed to the application
    /// runtime, 3 workers instead of 6 (measured: the default's threads only
    /// add wake-ups at 1 kHz).
    pub zenoh_runtime: String,
    /// A message further behind its stream than this is refused as late (a
    /// stalled link flushing old messages), ms.
    pub late_ms: f64,
    /// Nothing from the peer for this long: the link status says lost, ms.
    pub peer_lost_ms: f64,
    /// The round-trip echo's period, ms.
    pub echo_interval_ms: f64,
    /// Zenoh's low-latency transport (`transport/unicast/lowlatency`): each
    /// message written to the socket by the thread that puts it, no
    /// priorities or transmit queue. Negotiated when the sites connect: set
    /// it alike on both. A link that stops draining blocks the sender
    /// instead of dropping (it has no congestion control).
    pub zenoh_lowlatency: bool,
    /// Apply `[network]`'s delay, jitter and loss to what this bridge
    /// receives from the peer, in order (each bridge takes its inbound
    /// direction): tests and benchmarks on one PC without netem.
    pub emulate: bool,
    /// Fault injection of the emulation: SIGUSR1 to the bridge drops
    /// everything it receives for this long (a partition), SIGUSR2 holds it
    /// and then releases it at once (a stall that flushes), s.
    pub partition_s: f64,
    /// How long SIGUSR2 holds everything before releasing it at once, s.
    pub stall_s: f64,
}

/// The transport of a Zenoh endpoint, as far as the security rule cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// Plain TCP: no authentication, no encryption. Anyone who can reach
    /// the port (every local user, on loopback) can open a session.
    Tcp,
    /// TLS with mutual authentication: only holders of a certificate of the
    /// lab's CA.
    Tls,
    /// A Unix socket (`unixsock-stream/<path>`) in a directory only the
    /// owner can enter: only the user running the system, on this PC.
    UnixSocket,
}

impl Transport {
    /// The endpoint's protocol as Zenoh writes it.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Tcp => "tcp",
            Transport::Tls => "tls",
            Transport::UnixSocket => "unixsock-stream",
        }
    }
}

/// A Zenoh endpoint split into what the security rule needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    /// TCP, TLS or a Unix socket.
    pub transport: Transport,
    /// TCP and TLS: the host and port; a Unix socket: its path (relative:
    /// inside the private runtime directory), port 0.
    pub host: String,
    /// TCP and TLS: the port (0 for a Unix socket).
    pub port: u16,
}

/// The longest path of a Unix socket (sun_path holds 108 bytes with its NUL).
pub const UNIX_SOCKET_PATH_MAX: usize = 107;

/// Why a text is not an endpoint this build can use.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    /// No `protocol/` before the address.
    #[error("expected protocol/address, e.g. unixsock-stream/bridge.sock or tls/192.0.2.10:7447")]
    NoProtocol,
    /// A protocol this build does not have.
    #[error("protocol {0:?}: this build has unixsock-stream, tls and tcp")]
    Protocol(String),
    /// A Unix socket without a path.
    #[error("the socket's path is empty")]
    EmptySocketPath,
    /// A Unix socket path too long, or with a NUL.
    #[error("the socket's path must be at most {UNIX_SOCKET_PATH_MAX} bytes without NUL")]
    SocketPath,
    /// TCP or TLS without `:port`.
    #[error("expected host:port after the protocol")]
    NoPort,
    /// A port that is not a number from 0 to 65535.
    #[error("port {0:?} is not a number from 0 to 65535")]
    Port(String),
    /// TCP or TLS without a host.
    #[error("the host is empty")]
    EmptyHost,
}

impl Endpoint {
    /// `tcp/host:port`, `tls/host:port` (host an IPv4 address, `[IPv6]` or a
    /// name) or `unixsock-stream/path`; Zenoh's `#metadata` or `?config` is
    /// ignored.
    pub fn parse(text: &str) -> Result<Endpoint, EndpointError> {
        let text = text.split(['#', '?']).next().unwrap_or(text);
        let (protocol, address) = text.split_once('/').ok_or(EndpointError::NoProtocol)?;
        let transport = match protocol {
            "tcp" => Transport::Tcp,
            "tls" => Transport::Tls,
            "unixsock-stream" => Transport::UnixSocket,
            _ => return Err(EndpointError::Protocol(protocol.to_string())),
        };
        if transport == Transport::UnixSocket {
            if address.is_empty() || address.ends_with('/') {
                return Err(EndpointError::EmptySocketPath);
            }
            if address.len() > UNIX_SOCKET_PATH_MAX || address.contains('\0') {
                return Err(EndpointError::SocketPath);
            }
            return Ok(Endpoint {
                transport,
                host: address.to_string(),
                port: 0,
            });
        }
        let (host, port) = address.rsplit_once(':').ok_or(EndpointError::NoPort)?;
        let port: u16 = port
            .parse()
            .map_err(|_| EndpointError::Port(port.to_string()))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err(EndpointError::EmptyHost);
        }
        Ok(Endpoint {
            transport,
            host: host.to_string(),
            port,
        })
    }

    /// Only this PC can reach it (127.0.0.0/8, ::1, localhost, a Unix socket).
    pub fn is_loopback(&self) -> bool {
        if self.transport == Transport::UnixSocket || self.host == "localhost" {
            return true;
        }
        self.host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
    }

    /// Whether only authenticated peers can open a session through it.
    pub fn is_authenticated(&self) -> bool {
        self.transport != Transport::Tcp
    }
}

impl BridgeConfig {
    /// Every endpoint, as (field, text).
    fn endpoints(&self) -> impl Iterator<Item = (&'static str, &String)> {
        self.listen
            .iter()
            .map(|e| ("bridge.listen", e))
            .chain(self.connect.iter().map(|e| ("bridge.connect", e)))
    }

    /// Whether some endpoint lets anyone in (a `tcp/` one, allowed by
    /// `allow_insecure`): the warning printed at start.
    pub fn insecure_warning(&self) -> Option<String> {
        let open: Vec<(&String, Endpoint)> = self
            .endpoints()
            .filter_map(|(_, e)| Endpoint::parse(e).ok().map(|p| (e, p)))
            .filter(|(_, p)| !p.is_authenticated())
            .collect();
        (!open.is_empty()).then(|| {
            let who = if open.iter().all(|(_, p)| p.is_loopback()) {
                "every user of this PC"
            } else {
                "anyone on that network"
            };
            format!(
                "WARNING: bridge.allow_insecure: {} without authentication: {who} \
                 can open a session, read the robot's state and command it",
                open.iter()
                    .map(|(e, _)| e.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
    }

    /// Whether any endpoint is TLS.
    pub fn uses_tls(&self) -> bool {
        self.endpoints()
            .any(|(_, e)| Endpoint::parse(e).is_ok_and(|p| p.transport == Transport::Tls))
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::invalid(field, value, reason)
}

pub(crate) fn validate(c: &Config) -> Result<(), ConfigError> {
    let b = &c.bridge;
    if (b.role != BridgeRole::Off || b.both_sites)
        && c.network.tdpa
        && c.network.coupling == crate::CouplingSite::MasterSite
    {
        // Refused rather than ignored: a user asking for a passive channel
        // must not get the unprotected master-site coupling silently.
        return Err(invalid(
            "network.tdpa",
            "true",
            "with network.coupling = \"master-site\" the two-site (online) path has no \
             passivity controller (the baseline runs offline with TDPA: mbfc experiment \
             telerobotic); online TDPA runs with the coupling at the slave site",
        ));
    }
    if b.role != BridgeRole::Off || b.both_sites {
        if b.listen.is_empty() && b.connect.is_empty() {
            return Err(invalid(
                "bridge.listen",
                "[]",
                "a bridge needs an endpoint to listen on or to connect to",
            ));
        }
        if b.both_sites && b.listen.is_empty() {
            return Err(invalid(
                "bridge.listen",
                "[]",
                "both_sites: the slave site's bridge listens, the master's connects to it",
            ));
        }
    }
    for (field, text) in b.endpoints() {
        let e =
            Endpoint::parse(text).map_err(|reason| invalid(field, text, &reason.to_string()))?;
        if e.transport == Transport::Tls {
            for (f, v) in [
                ("bridge.tls_root_ca", &b.tls_root_ca),
                ("bridge.tls_certificate", &b.tls_certificate),
                ("bridge.tls_private_key", &b.tls_private_key),
            ] {
                if v.is_empty() {
                    return Err(invalid(
                        f,
                        "\"\"",
                        &format!(
                            "{text} is TLS: set the CA, this site's certificate and its key (see README, Two PCs)"
                        ),
                    ));
                }
            }
        } else if e.transport == Transport::Tcp && !b.allow_insecure {
            let reach = if e.is_loopback() {
                "every user of this PC can open a session on it (loopback is not private): \
                 between two sites on one PC use unixsock-stream/bridge.sock (in the private \
                 runtime directory)"
            } else {
                "anyone on that network can open a session on it: use a tls/ endpoint with \
                 certificates (README, Two PCs)"
            };
            return Err(invalid(
                field,
                text,
                &format!(
                    "tcp/ has no authentication: {reach}, or set bridge.allow_insecure = true"
                ),
            ));
        }
    }
    if b.both_sites {
        if b.master_domain == c.ipc.domain {
            return Err(invalid(
                "bridge.master_domain",
                &b.master_domain,
                "must differ from ipc.domain: each site has its own domain",
            ));
        }
        crate::validate::domain_name("bridge.master_domain", &b.master_domain)?;
    }
    if b.key_prefix.is_empty()
        || b.key_prefix.starts_with('/')
        || b.key_prefix.ends_with('/')
        || b.key_prefix.contains(['*', '$', '#', '?', ' '])
    {
        return Err(invalid(
            "bridge.key_prefix",
            &b.key_prefix,
            "a Zenoh key without wildcards, no leading or trailing '/'",
        ));
    }
    range("bridge.late_ms", b.late_ms, 1.0, 10_000.0, "ms")?;
    range("bridge.peer_lost_ms", b.peer_lost_ms, 1.0, 60_000.0, "ms")?;
    range(
        "bridge.echo_interval_ms",
        b.echo_interval_ms,
        10.0,
        60_000.0,
        "ms",
    )?;
    range("bridge.partition_s", b.partition_s, 0.0, 3600.0, "s")?;
    range("bridge.stall_s", b.stall_s, 0.0, 3600.0, "s")?;
    cpu("bridge.cpu", b.cpu)?;
    if b.zenoh_runtime.len() > 4096 || b.zenoh_runtime.contains('\0') {
        return Err(invalid(
            "bridge.zenoh_runtime",
            format!("{} bytes", b.zenoh_runtime.len()),
            "must be at most 4096 bytes without NUL (a RON value for ZENOH_RUNTIME)",
        ));
    }
    for (field, v) in [
        ("bridge.tls_root_ca", &b.tls_root_ca),
        ("bridge.tls_certificate", &b.tls_certificate),
        ("bridge.tls_private_key", &b.tls_private_key),
    ] {
        if !v.is_empty() {
            path_text(field, v)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Loader;

    fn refused(sets: &[&str]) -> String {
        match Loader::new().overrides(sets.iter().copied()).load() {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{sets:?} was accepted"),
        }
    }

    #[test]
    fn endpoints_parse_and_loopback_is_recognised() {
        let e = Endpoint::parse("tcp/127.0.0.1:7447").unwrap();
        assert_eq!((e.transport, e.port), (Transport::Tcp, 7447));
        assert!(e.is_loopback() && !e.is_authenticated());
        assert!(Endpoint::parse("tcp/[::1]:7447").unwrap().is_loopback());
        assert!(Endpoint::parse("tcp/localhost:1").unwrap().is_loopback());
        assert!(!Endpoint::parse("tcp/0.0.0.0:7447").unwrap().is_loopback());
        let tls = Endpoint::parse("tls/robot-lab:7447").unwrap();
        assert!(!tls.is_loopback() && tls.is_authenticated());
        let unix = Endpoint::parse("unixsock-stream/bridge.sock").unwrap();
        assert_eq!(unix.transport, Transport::UnixSocket);
        assert_eq!(unix.host, "bridge.sock");
        assert!(unix.is_loopback() && unix.is_authenticated());
        assert!(Endpoint::parse("unixsock-stream/").is_err());
        assert!(Endpoint::parse(&format!("unixsock-stream/{}", "a".repeat(200))).is_err());
        assert!(Endpoint::parse("udp/127.0.0.1:7447").is_err());
        assert!(Endpoint::parse("tcp/127.0.0.1").is_err());
        assert!(Endpoint::parse("tcp/127.0.0.1:99999").is_err());
    }

    #[test]
    fn the_default_is_a_private_socket_and_tcp_needs_a_waiver_even_on_loopback() {
        let c = Loader::new().load().unwrap();
        assert!(!c.bridge.listen.is_empty());
        for e in c.bridge.listen.iter().chain(&c.bridge.connect) {
            let e = Endpoint::parse(e).unwrap();
            assert_eq!(e.transport, Transport::UnixSocket, "{e:?}");
        }
        assert!(c.bridge.insecure_warning().is_none());
        // Loopback is not private: every local user reaches it.
        let e = refused(&["bridge.listen=[\"tcp/127.0.0.1:7447\"]"]);
        assert!(
            e.contains("bridge.listen")
                && e.contains("allow_insecure")
                && e.contains("every user of this PC"),
            "{e}"
        );
        let e = refused(&["bridge.connect=[\"tcp/0.0.0.0:7447\"]"]);
        assert!(e.contains("bridge.connect") && e.contains("tls/"), "{e}");
        let e = refused(&["bridge.connect=[\"tls/192.0.2.1:7447\"]"]);
        assert!(e.contains("bridge.tls_root_ca"), "{e}");
        for (endpoint, who) in [
            ("tcp/0.0.0.0:7447", "anyone on that network"),
            ("tcp/127.0.0.1:7447", "every user of this PC"),
        ] {
            let c = Loader::new()
                .overrides([
                    format!("bridge.listen=[\"{endpoint}\"]").as_str(),
                    "bridge.allow_insecure=true",
                ])
                .load()
                .unwrap();
            let w = c.bridge.insecure_warning().expect("a warning");
            assert!(w.contains(endpoint) && w.contains(who), "{w}");
        }
        let c = Loader::new()
            .overrides([
                "bridge.connect=[\"tls/192.0.2.1:7447\"]",
                "bridge.tls_root_ca=\"ca.pem\"",
                "bridge.tls_certificate=\"site.pem\"",
                "bridge.tls_private_key=\"site.key\"",
            ])
            .load()
            .unwrap();
        assert!(c.bridge.insecure_warning().is_none() && c.bridge.uses_tls());
    }

    #[test]
    fn bad_bridge_values_are_refused_by_name() {
        for (set, field) in [
            ("bridge.late_ms=0", "bridge.late_ms"),
            ("bridge.key_prefix=\"a/*\"", "bridge.key_prefix"),
            ("bridge.listen=[\"tcp/nowhere\"]", "bridge.listen"),
        ] {
            let e = refused(&[set]);
            assert!(e.contains(field), "{set}: {e}");
        }
        let e = refused(&["bridge.both_sites=true", "bridge.master_domain=\"mbfc\""]);
        assert!(e.contains("bridge.master_domain"), "{e}");
        let e = refused(&[
            "bridge.both_sites=true",
            "network.tdpa=true",
            "network.coupling=\"master-site\"",
        ]);
        assert!(
            e.contains("network.tdpa") && e.contains("master-site"),
            "{e}"
        );
        let e = refused(&["bridge.role=\"moon\""]);
        assert!(e.contains("bridge.role") || e.contains("moon"), "{e}");
    }
}
