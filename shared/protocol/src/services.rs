//! Service names, their quality of service, and opening them in a domain.

use iceoryx2::config::Config as IpcConfig;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{
    event as event_factory, publish_subscribe as pubsub_factory,
};
use std::fmt::Debug;

/// Queueing of one publish–subscribe service. The first process to create a
/// service fixes these; every process opens with the same values from here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late-joining subscriber receives.
    pub history: usize,
    /// The most a subscriber may queue; recorders ([`Reading::Every`]) use all of it.
    pub buffer: usize,
    /// What a reader of only the newest sample ([`Reading::Newest`]) queues:
    /// enough to count what it overtook after a late cycle, no more.
    pub newest_buffer: usize,
    /// The most subscribers at once (logger, monitors, tools, a restart).
    pub max_subscribers: usize,
    /// More than one, so a restarted process can publish before the dead one is cleaned up.
    pub max_publishers: usize,
    /// The most nodes (processes) that may hold the service open at once.
    pub max_nodes: usize,
    /// Overwrite a full subscriber's oldest sample instead of waiting: a
    /// stopped subscriber can never block a publisher (above all the servo).
    pub safe_overflow: bool,
}

/// One publish–subscribe service: its iceoryx2 name and the topic it is logged under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// The iceoryx2 service name (`mbfc/<process>/<what>`).
    pub service: &'static str,
    /// The topic name in the logger's MCAP (`/<process>/<what>`).
    pub log_topic: &'static str,
    /// Its queueing, the same in every process.
    pub qos: Qos,
}

const fn qos(buffer: usize) -> Qos {
    Qos {
        history: 1,
        buffer,
        newest_buffer: if buffer < 16 { buffer } else { 16 },
        max_subscribers: 8,
        max_publishers: 2,
        max_nodes: 16,
        safe_overflow: true,
    }
}

/// ServoState at 1 kHz; a 1 s buffer lets the logger be descheduled for 250 ms and more.
pub const SERVO_STATE: Topic = Topic {
    service: "mbfc/servo/state",
    log_topic: "/servo/state",
    qos: qos(1024),
};
/// The servo's [`crate::TimingReport`]s: wake-up lateness, compute time and
/// overruns over a window of cycles; its readers want the newest.
pub const SERVO_TIMING: Topic = Topic {
    service: "mbfc/servo/timing",
    log_topic: "/servo/timing",
    qos: qos(16),
};
/// ForceCommand at 1 kHz from the master.
pub const FORCE_COMMAND: Topic = Topic {
    service: "mbfc/master/force_command",
    log_topic: "/master/force_command",
    qos: qos(1024),
};
/// The supervisor's mode commands to the servo (enable, disable, controller);
/// sent on change, so a short buffer.
pub const MODE_COMMAND: Topic = Topic {
    service: "mbfc/supervisor/mode_command",
    log_topic: "/supervisor/mode_command",
    qos: qos(64),
};
/// SupervisorStatus at ≥ 100 Hz.
pub const SUPERVISOR_STATUS: Topic = Topic {
    service: "mbfc/supervisor/status",
    log_topic: "/supervisor/status",
    qos: qos(256),
};
/// Operator requests to the supervisor (enable, disable, reset, controller).
pub const OPERATOR_COMMAND: Topic = Topic {
    service: "mbfc/operator/command",
    log_topic: "/operator/command",
    // mbfc run, mbfc ctl, a bridge forwarding the remote operator, and a restart.
    qos: Qos {
        max_publishers: 4,
        ..qos(64)
    },
};
/// A bridge's view of the link to the other site (LinkStatus, ~10 Hz).
pub const LINK_STATUS: Topic = Topic {
    service: "mbfc/bridge/link",
    log_topic: "/bridge/link",
    qos: qos(64),
};
/// A haptic device's driver → the master: the hand it measures
/// ([`crate::HandState`], `source = Device`, ~1 kHz); the master reads the
/// newest. 1 s of buffer for the logger, as for the other 1 kHz topics.
pub const HAND_DEVICE: Topic = Topic {
    service: "mbfc/master/hand_device",
    log_topic: "/master/hand_device",
    qos: qos(1024),
};
/// The master → a device: once a cycle, the hand it used and the force to
/// display on it ([`crate::HandState`]), whatever moves the master (1 kHz;
/// 1 s of buffer for the logger, which records it with `master.hand =
/// "device"`).
pub const MASTER_HAND: Topic = Topic {
    service: "mbfc/master/hand",
    log_topic: "/master/hand",
    qos: qos(1024),
};
/// Every topic the logger records.
pub const ALL_TOPICS: [Topic; 8] = [
    SERVO_STATE,
    SERVO_TIMING,
    FORCE_COMMAND,
    MODE_COMMAND,
    SUPERVISOR_STATUS,
    LINK_STATUS,
    HAND_DEVICE,
    MASTER_HAND,
];

/// The servo notifies this event after publishing each ServoState, so
/// subscribers can wait instead of polling, and detect a lost servo with a deadline.
pub const SERVO_STATE_EVENT: &str = "mbfc/servo/state_event";

/// The master notifies this event after publishing each of its commands, so
/// a bridge forwards them at once instead of polling.
pub const MASTER_EVENT: &str = "mbfc/master/event";

/// Node names, so a process can find (or refuse to duplicate) another.
pub mod node {
    /// The servo (the real-time loop next to the arm); one per domain.
    pub const SERVO: &str = "mbfc-servo";
    /// The supervisor (modes, limits, the operator's requests).
    pub const SUPERVISOR: &str = "mbfc-supervisor";
    /// The master (the operator's side of the teleoperation).
    pub const MASTER: &str = "mbfc-master";
    /// The logger (records [`ALL_TOPICS`](super::ALL_TOPICS) to MCAP).
    pub const LOGGER: &str = "mbfc-logger";
    /// A bridge to the other site.
    pub const BRIDGE: &str = "mbfc-bridge";
}

/// An iceoryx2 error kept as the source of a [`ProtocolError`]: iceoryx2
/// has one error type per builder and port, so they are boxed.
pub type IpcSource = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Opening a domain, a node, a service or a port failed. Each message names
/// what failed (the domain, the node, the service) and keeps iceoryx2's own
/// error as its [`source`](std::error::Error::source).
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The domain name cannot be used as a file-name prefix.
    #[error("invalid ipc domain {domain:?}: {reason}")]
    BadDomain {
        /// The domain as given.
        domain: String,
        /// Why it cannot be used.
        reason: String,
        /// What iceoryx2 refused of it, if it was iceoryx2.
        #[source]
        source: Option<IpcSource>,
    },
    /// iceoryx2 could not create the process's node.
    #[error("cannot create iceoryx2 node {name}: {source}")]
    Node {
        /// The node's name (one of [`node`]).
        name: String,
        /// iceoryx2's error.
        #[source]
        source: IpcSource,
    },
    /// The service exists with another message type (a different version).
    #[error(
        "incompatible message type on service {service}: this process uses {ours}, \
         the running system uses {theirs}"
    )]
    IncompatibleType {
        /// The iceoryx2 service name.
        service: String,
        /// The payload type name this process was built with.
        ours: String,
        /// The payload type name the service was created with.
        theirs: String,
    },
    /// iceoryx2 could not open or create a service.
    #[error("cannot open service {service}: {source}")]
    Service {
        /// The iceoryx2 service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: IpcSource,
    },
    /// iceoryx2 could not create a publisher, subscriber, notifier or listener.
    #[error("cannot create a port on service {service}: {source}")]
    Port {
        /// The iceoryx2 service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: IpcSource,
    },
    /// A runtime directory or file that cannot be trusted (see [`crate::runtime`]).
    #[error(transparent)]
    Runtime(#[from] crate::runtime::RuntimeError),
}

impl ProtocolError {
    /// iceoryx2 refused a port on `service`.
    pub fn port(service: &str, source: impl Into<IpcSource>) -> ProtocolError {
        ProtocolError::Port {
            service: service.to_string(),
            source: source.into(),
        }
    }
}

/// The longest domain name: it appears twice in every event socket's path
/// (which is checked against the runtime directory's length too).
pub const MAX_DOMAIN_LEN: usize = 24;

/// The iceoryx2 configuration of a domain: its own root path and file prefix,
/// so two systems on one PC (or tests in parallel) never see each other.
pub fn ipc_config(domain: &str) -> Result<IpcConfig, ProtocolError> {
    let bad = |reason: &str| ProtocolError::BadDomain {
        domain: domain.to_string(),
        reason: reason.to_string(),
        source: None,
    };
    let refused = |e: iceoryx2::prelude::SemanticStringError| ProtocolError::BadDomain {
        domain: domain.to_string(),
        reason: "iceoryx2 refused it".to_string(),
        source: Some(Box::new(e)),
    };
    if domain.is_empty()
        || domain.len() > MAX_DOMAIN_LEN
        || !domain
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(bad("use 1 to 24 letters, digits, '_' or '-'"));
    }
    let mut cfg = IpcConfig::default();
    let prefix = format!("mbfc.{domain}.");
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(refused)?;
    // In the user's private runtime directory, not a shared /tmp.
    let runtime = crate::runtime::runtime_dir()?;
    let root_dir = runtime.join(domain);
    crate::runtime::private_dir(&root_dir)?;
    let root = format!("{}/", root_dir.display());
    // Event sockets live at root/prefix<30 digits>.event, and a Unix
    // socket path has 108 bytes at most.
    let socket_path = root.len() + prefix.len() + 30 + ".event".len();
    if socket_path > MAX_SOCKET_PATH {
        return Err(bad(&format!(
            "its event sockets in {root} would need {socket_path} bytes of path, more than \
             {MAX_SOCKET_PATH}: use a shorter domain, or a shorter {}",
            crate::runtime::RUNTIME_DIR_ENV
        )));
    }
    let root = Path::new(root.as_bytes()).map_err(refused)?;
    cfg.global.set_root_path(&root);
    crate::runtime::secure_global_mgmt(&prefix)?;
    Ok(cfg)
}

/// The longest Unix socket path (sun_path holds 108 bytes with its NUL).
const MAX_SOCKET_PATH: usize = 107;

/// A node of `name` in the domain. Signal handling is left to the process.
pub fn create_node(cfg: &IpcConfig, name: &str) -> Result<Node<ipc::Service>, ProtocolError> {
    let node_error = |source: IpcSource| ProtocolError::Node {
        name: name.to_string(),
        source,
    };
    let node_name = NodeName::new(name).map_err(|e| node_error(Box::new(e)))?;
    NodeBuilder::new()
        .config(cfg)
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| node_error(Box::new(e)))
}

fn service_name(service: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(service).map_err(|e| ProtocolError::Service {
        service: service.to_string(),
        source: Box::new(e),
    })
}

/// Open (or create) a topic's service for payload `T`. A type mismatch (two
/// versions of a message) is reported with both type names.
pub fn open_topic<T>(
    node: &Node<ipc::Service>,
    topic: &Topic,
) -> Result<pubsub_factory::PortFactory<ipc::Service, T, ()>, ProtocolError>
where
    T: ZeroCopySend + Debug + 'static,
{
    let name = service_name(topic.service)?;
    let q = topic.qos;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .max_subscribers(q.max_subscribers)
        .max_publishers(q.max_publishers)
        .max_nodes(q.max_nodes)
        .enable_safe_overflow(q.safe_overflow)
        .open_or_create()
        .map_err(|e| match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes,
            ) => {
                ProtocolError::IncompatibleType {
                    service: topic.service.to_string(),
                    // SAFETY: type_name only returns the #[type_name] string.
                    ours: unsafe { <T as ZeroCopySend>::type_name() }.to_string(),
                    theirs: existing_type_name(node.config(), &name)
                        .unwrap_or_else(|| "an unknown type".to_string()),
                }
            }
            other => ProtocolError::Service {
                service: topic.service.to_string(),
                source: Box::new(other),
            },
        })
}

/// The iceoryx2 publisher of `T`.
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
/// The iceoryx2 subscriber of `T`.
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;

/// How a subscriber reads its topic, which sets its queue from the QoS table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reading {
    /// Every sample, in order (recorders, monitors, commands that all count):
    /// the topic's whole buffer.
    Every,
    /// Only the newest sample each time (the servo's commands, the master's
    /// states): [`Qos::newest_buffer`].
    Newest,
}

/// A publisher of `T` on `topic`, its service opened (or created) with the
/// topic's QoS. A type mismatch names both types.
pub fn publisher<T>(node: &Node<ipc::Service>, topic: &Topic) -> Result<Publisher<T>, ProtocolError>
where
    T: ZeroCopySend + Debug + 'static,
{
    open_topic::<T>(node, topic)?
        .publisher_builder()
        .create()
        .map_err(|e| ProtocolError::port(topic.service, e))
}

/// A subscriber of `T` on `topic`, its queue sized for how it reads.
pub fn subscriber<T>(
    node: &Node<ipc::Service>,
    topic: &Topic,
    reading: Reading,
) -> Result<Subscriber<T>, ProtocolError>
where
    T: ZeroCopySend + Debug + 'static,
{
    let buffer = match reading {
        Reading::Every => topic.qos.buffer,
        Reading::Newest => topic.qos.newest_buffer,
    };
    open_topic::<T>(node, topic)?
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| ProtocolError::port(topic.service, e))
}

/// The payload type name a running service was created with.
pub fn existing_type_name(cfg: &IpcConfig, name: &ServiceName) -> Option<String> {
    let details = ipc::Service::details(name, cfg, MessagingPattern::PublishSubscribe).ok()??;
    let payload = &details
        .static_details
        .publish_subscribe()
        .message_type_details()
        .payload;
    Some(payload.type_name().to_string())
}

/// Open (or create) the servo's state event.
pub fn open_servo_event(
    node: &Node<ipc::Service>,
) -> Result<event_factory::PortFactory<ipc::Service>, ProtocolError> {
    open_event(node, SERVO_STATE_EVENT)
}

/// Open (or create) an event service (`SERVO_STATE_EVENT`, `MASTER_EVENT`).
pub fn open_event(
    node: &Node<ipc::Service>,
    event: &'static str,
) -> Result<event_factory::PortFactory<ipc::Service>, ProtocolError> {
    let name = service_name(event)?;
    node.service_builder(&name)
        .event()
        .max_listeners(8)
        .max_notifiers(2)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| ProtocolError::Service {
            service: event.to_string(),
            source: Box::new(e),
        })
}

/// The servo's notifier of its state event.
pub fn servo_event_notifier(
    node: &Node<ipc::Service>,
) -> Result<iceoryx2::port::notifier::Notifier<ipc::Service>, ProtocolError> {
    open_servo_event(node)?
        .notifier_builder()
        .create()
        .map_err(|e| ProtocolError::port(SERVO_STATE_EVENT, e))
}

/// A listener of the servo's state event (to wait on, with a deadline).
pub fn servo_event_listener(
    node: &Node<ipc::Service>,
) -> Result<iceoryx2::port::listener::Listener<ipc::Service>, ProtocolError> {
    open_servo_event(node)?
        .listener_builder()
        .create()
        .map_err(|e| ProtocolError::port(SERVO_STATE_EVENT, e))
}

/// Whether a live node of this name exists in the domain (e.g. a running servo).
pub fn live_node_exists(cfg: &IpcConfig, name: &str) -> bool {
    let mut found = false;
    let _ = Node::<ipc::Service>::list(cfg, |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
        {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

/// Remove what dead processes left in the domain (milliseconds: never call
/// this from a real-time thread). Returns how many dead nodes were cleaned.
pub fn cleanup_dead_nodes(node: &Node<ipc::Service>) -> usize {
    let state = node.try_cleanup_dead_nodes();
    state.cleanups as usize
}
