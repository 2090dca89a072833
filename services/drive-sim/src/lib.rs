//! `mbfc drive-sim`: the robot at the other end of the emulated CAN bus.
//!
//! Virtual CiA 402 drives (one node per joint, `can.joint_nodes`) and the
//! force-sensor node (`can.force_sensor_node`) around the same plant
//! simulator the `sim` backend uses, on a cannelloni v2 / UDP endpoint per
//! bus (`can.udp_drive_sim`, peer `can.udp_servo`; or each of
//! `[[can.buses]]`). The servo with
//! `servo.backend = "can"` is the CANopen master: it configures the nodes by
//! SDO, sends SYNC every cycle and the torques in RPDOs. See [`sim`] for what
//! happens on a SYNC. Faults from `[can.drive_sim_faults]` are injected on
//! schedule. Runs on `rt.housekeeping_cpu` at `rt.soft_priority`
//! (SCHED_FIFO, below the servo) when the servo is SCHED_FIFO: it stands in
//! for drive firmware, which a build or any other normal-priority load on the
//! PC never delays. Exits cleanly on SIGTERM/SIGINT.
//!
//! `mbfc can-load` prints the bus load the configuration needs.

pub mod error;
pub mod loopback;
pub mod sim;

pub use error::{DriveSimError, PlantError, RunError, SettingsError, VirtualEdsError};
pub use loopback::LoopbackBus;
pub use sim::{DriveSim, DriveSimSettings, FaultKind, Injected};

use mbfc_can::device::node::{Application, Node};
use mbfc_can::eds::EdsHeader;
use mbfc_can::transport::{CanBus, CanError, UdpCanBus};
use mbfc_can::{CanFrame, MonoTime};
use mbfc_config::Config;
use mbfc_config::cli::{ConfigArgs, load_config};
use mbfc_rt::lifecycle::Stops;
use std::net::SocketAddr;
use std::process::ExitCode;

/// Exit status for a failure while running.
const EXIT_FAILURE: u8 = 1;

/// The fair-scheduler slice the drive-sim asks for (see [`latency_hint`]).
const LATENCY_SLICE_NS: u64 = 100_000;
/// Frames taken from the socket at once.
const BATCH: usize = 256;

fn is_sync(f: &CanFrame) -> bool {
    f.std_id() == Some(mbfc_can::canopen::cob::SYNC)
}

/// `mbfc drive-sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct DriveSimArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<mbfc_config::cli::DurationArg>,
    /// At exit, write the counts (SYNCs, frames, foreign datagrams…) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub summary_json: Option<std::path::PathBuf>,
    /// Print the EDS (CiA 306) of the virtual device at this node id and
    /// exit (a joint's drive or the force sensor).
    #[arg(long, value_name = "NODE")]
    pub eds: Option<u8>,
}

/// `mbfc can-load`.
#[derive(Debug, Clone, clap::Args)]
pub struct CanLoadArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `mbfc can-scan`.
#[derive(Debug, Clone, clap::Args)]
pub struct CanScanArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Per-SDO timeout (ms).
    #[arg(long, default_value_t = 100, value_name = "MS")]
    pub timeout_ms: u64,
}

/// What the drive-sim process uses of the configuration, built once at the
/// edge from the validated [`Config`].
#[derive(Debug, Clone)]
pub struct ProcessSettings {
    /// `can.drive_sim_cpu`, else `rt.housekeeping_cpu`.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (`rt.soft_priority` under `rt.policy = "fifo"`).
    pub priority: Option<u8>,
    /// Each bus' cannelloni endpoint and the servo's.
    pub buses: Vec<(SocketAddr, SocketAddr)>,
    /// After SIGHUP, the longest the drives serve a servo still sending
    /// SYNC: its safe stop (`servo.safe_stop_ms`) and [`PARENT_LOST_GRACE_MS`].
    pub parent_lost_wait_ns: u64,
    pub sim: DriveSimSettings,
}

impl ProcessSettings {
    pub fn from_config(c: &Config) -> Result<ProcessSettings, SettingsError> {
        Ok(ProcessSettings {
            cpu: usize::try_from(c.can.drive_sim_cpu)
                .ok()
                .or(c.rt.other_cpu()),
            priority: c.rt.soft_rt_priority(),
            buses: c
                .can
                .bus_layout()
                .iter()
                .map(|b| (b.udp_drive_sim, b.udp_servo))
                .collect(),
            parent_lost_wait_ns: ((c.servo.safe_stop_ms + PARENT_LOST_GRACE_MS) * 1e6) as u64,
            sim: DriveSimSettings::from_config(c)?,
        })
    }
}

/// What a drive-sim run did.
#[derive(Debug, Clone)]
pub struct DriveSimSummary {
    pub syncs: u64,
    pub frames_received: u64,
    pub frames_sent: u64,
    /// TPDOs of SYNCs whose synchronous window was over (the drive-sim was
    /// descheduled past the next SYNC).
    pub discarded_tpdos: u64,
    /// Datagrams from anyone but the servo's address (the peer), ignored.
    pub foreign_datagrams: u64,
    pub injected: Vec<Injected>,
}

/// `mbfc drive-sim` as a command.
pub fn command(args: DriveSimArgs) -> ExitCode {
    let settings = match load_config(&args.config) {
        Ok(c) => match ProcessSettings::from_config(&c) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("mbfc drive-sim: {e}");
                return ExitCode::from(mbfc_config::cli::EXIT_BAD_INPUT);
            }
        },
        Err(code) => return code,
    };
    if let Some(node) = args.eds {
        return match eds(&settings.sim, node) {
            Ok(text) => {
                print!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("mbfc drive-sim --eds: {e}");
                ExitCode::from(EXIT_FAILURE)
            }
        };
    }
    // SIGINT, SIGTERM: stop at once. SIGHUP (the parent-death signal under
    // `mbfc run`): serve on until the servo's SYNC has stopped, so the
    // servo makes its safe stop through these drives.
    let stops = match Stops::on_signals().and_then(Stops::with_parent_lost) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("mbfc drive-sim: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    match run(&settings, args.duration.map(|d| d.secs()), &stops) {
        Ok(s) => {
            eprintln!(
                "mbfc drive-sim: {} SYNCs, {} frames received, {} sent, {} TPDOs discarded \
                 (synchronous window over), {} faults injected, {} datagrams from addresses \
                 other than the servo's ignored",
                s.syncs,
                s.frames_received,
                s.frames_sent,
                s.discarded_tpdos,
                s.injected.len(),
                s.foreign_datagrams
            );
            if let Some(path) = &args.summary_json {
                let json = serde_json::json!({
                    "syncs": s.syncs,
                    "frames_received": s.frames_received,
                    "frames_sent": s.frames_sent,
                    "discarded_tpdos": s.discarded_tpdos,
                    "faults_injected": s.injected.len(),
                    "foreign_datagrams": s.foreign_datagrams,
                });
                if let Err(e) = std::fs::write(path, format!("{json:#}\n")) {
                    eprintln!("mbfc drive-sim: cannot write {}: {e}", path.display());
                    return ExitCode::from(EXIT_FAILURE);
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mbfc drive-sim: {e}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

/// The silence on the bus that means the servo has gone.
const SYNC_GONE_MS: u64 = 50;
/// How long past the servo's safe stop the drives wait for its SYNC to stop.
pub const PARENT_LOST_GRACE_MS: f64 = 400.0;

/// Serves the emulated bus until `stops` says so or the duration ends: a
/// stop at once; the parent lost, once the servo's SYNC has stopped or at
/// the latest `servo.safe_stop_ms` + [`PARENT_LOST_GRACE_MS`].
pub fn run(
    settings: &ProcessSettings,
    duration_s: Option<f64>,
    stops: &Stops,
) -> Result<DriveSimSummary, RunError> {
    if let Some(cpu) = settings.cpu {
        mbfc_rt::setup::pin_current_thread(cpu);
    }
    let scheduling = scheduling(settings.priority);
    let mut buses = Vec::new();
    for &(local, peer) in &settings.buses {
        let mut bus = UdpCanBus::bind(local, peer).map_err(RunError::Bind)?;
        // The TPDOs of one SYNC go out in one datagram.
        bus.set_batching(true);
        buses.push(bus);
    }
    let mut sim = DriveSim::new(&settings.sim)?;
    let drives: Vec<u8> = settings.sim.drives.iter().map(|d| d.node.get()).collect();
    let endpoints: Vec<String> = buses
        .iter()
        .map(|b| format!("{} -> {}", b.local_addr(), b.peer_addr()))
        .collect();
    eprintln!(
        "mbfc drive-sim: drives {:?}, force sensor {} on cannelloni udp {} ({scheduling})",
        drives,
        settings.sim.sensor.get(),
        endpoints.join(", "),
    );
    let start = MonoTime::now();
    let end = duration_s.map(|d| start.add_nanos((d * 1e9) as u64));
    sim.power_on(start);
    let mut summary = DriveSimSummary {
        syncs: 0,
        frames_received: 0,
        frames_sent: 0,
        discarded_tpdos: 0,
        foreign_datagrams: 0,
        injected: Vec::new(),
    };
    let foreign = |buses: &[UdpCanBus]| buses.iter().map(|b| b.stats().rx_foreign).sum::<u64>();
    let mut foreign_logged = (0u64, start);
    let mut reported = 0;
    let mut last_sync = start;
    let mut parent_lost_at: Option<MonoTime> = None;
    let parent_lost_wait_ns = settings.parent_lost_wait_ns;
    let mut batches: Vec<Vec<CanFrame>> = buses.iter().map(|_| Vec::with_capacity(BATCH)).collect();
    while !stops.stop_requested() && end.is_none_or(|e| MonoTime::now() < e) {
        if parent_lost_at.is_none() && stops.parent_lost() {
            eprintln!("mbfc drive-sim: parent lost (SIGHUP): serving until the servo's SYNC stops");
            parent_lost_at = Some(MonoTime::now());
        }
        if let Some(at) = parent_lost_at {
            let now = MonoTime::now();
            if now.nanos_since(last_sync) > SYNC_GONE_MS * 1_000_000
                || now.nanos_since(at) > parent_lost_wait_ns
            {
                break;
            }
        }
        send_outboxes(&mut sim, &mut buses, &mut summary.frames_sent);
        // Everything queued on every bus, so that a SYNC with a later one
        // behind it is known to be past its synchronous window.
        receive(&mut buses, &mut batches).map_err(RunError::Receive)?;
        let now = MonoTime::now();
        for (b, batch) in batches.iter().enumerate() {
            let newest_sync = batch.iter().rposition(is_sync);
            if newest_sync.is_some() {
                last_sync = now;
            }
            for (i, f) in batch.iter().enumerate() {
                summary.frames_received += 1;
                if is_sync(f) && newest_sync.is_some_and(|l| i < l) {
                    sim.on_bus_superseded_sync(b, f, now);
                } else {
                    sim.on_bus_frame(b, f, now);
                }
            }
        }
        sim.poll(now);
        for n in sim.take_notices() {
            eprintln!("mbfc drive-sim: {n}");
        }
        for i in &sim.injected()[reported..] {
            eprintln!("mbfc drive-sim: t = {:.3} s: {}", i.t_s, i.what);
        }
        reported = sim.injected().len();
        // Anyone on the host can send here: say so, once a second at most.
        let foreign = foreign(&buses);
        if foreign > foreign_logged.0 && now.nanos_since(foreign_logged.1) >= 1_000_000_000 {
            eprintln!(
                "mbfc drive-sim: {} datagrams from addresses other than the servo's ignored \
                 ({foreign} in all)",
                foreign - foreign_logged.0
            );
            foreign_logged = (foreign, now);
        }
    }
    let mut sent = 0;
    send_outboxes(&mut sim, &mut buses, &mut sent);
    summary.syncs = sim.syncs();
    summary.discarded_tpdos = sim.discarded_tpdos();
    summary.foreign_datagrams = foreign(&buses);
    summary.injected = sim.injected().to_vec();
    Ok(summary)
}

/// Sends every bus' outbox on its bus.
fn send_outboxes(sim: &mut DriveSim, buses: &mut [UdpCanBus], sent: &mut u64) {
    for (b, bus) in buses.iter_mut().enumerate() {
        for f in sim.bus_outbox(b) {
            // A servo that is not up yet misses frames, as on a real bus.
            if bus.send(f).is_ok() {
                *sent += 1;
            }
        }
        let _ = bus.flush();
    }
    sim.clear_outbox();
}

/// Waits up to 1 ms for a frame on any bus, then takes everything queued
/// on every bus (at most [`BATCH`] frames each).
fn receive(buses: &mut [UdpCanBus], batches: &mut [Vec<CanFrame>]) -> Result<(), CanError> {
    for b in batches.iter_mut() {
        b.clear();
    }
    if buses.len() == 1 {
        // One bus: block on it (the socket's own wait).
        let mut deadline = MonoTime::now().add_millis(1);
        while batches[0].len() < BATCH {
            match buses[0].recv_until(deadline) {
                Ok(Some(f)) => {
                    batches[0].push(f);
                    deadline = MonoTime::ZERO;
                }
                Ok(None) => break,
                Err(e) if tolerated(&e) => deadline = MonoTime::ZERO,
                Err(e) => return Err(e),
            }
        }
        return Ok(());
    }
    let mut fds: Vec<libc::pollfd> = buses
        .iter()
        .map(|b| libc::pollfd {
            fd: b.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    // SAFETY: poll(2) on an array of valid pollfd structs of its length.
    unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, 1) };
    for (bus, batch) in buses.iter_mut().zip(batches.iter_mut()) {
        while batch.len() < BATCH {
            match bus.try_recv() {
                Ok(Some(f)) => batch.push(f),
                Ok(None) => break,
                Err(e) if tolerated(&e) => {}
                Err(e) => return Err(e),
            }
        }
    }
    Ok(())
}

/// Error frames on the bus are the master's business.
fn tolerated(e: &CanError) -> bool {
    matches!(
        e,
        CanError::BusOff { .. } | CanError::ErrorPassive { .. } | CanError::NoAck { .. }
    )
}

/// The EDS file name of each kind of virtual device (as in `config/eds/`).
pub const DRIVE_EDS: &str = "mbfc-virtual-drive.eds";
pub const FORCE_SENSOR_EDS: &str = "mbfc-virtual-force-sensor.eds";
/// The 3-D task's sensor (Fx, Fy, Fz in 10 mN, TPDO 0x2101): another
/// product, so another file.
pub const FORCE_SENSOR_3D_EDS: &str = "mbfc-virtual-3d-force-sensor.eds";

/// The EDS of the virtual device at `node`, as it powers on.
pub fn eds(settings: &DriveSimSettings, node: u8) -> Result<String, VirtualEdsError> {
    let mut sim = DriveSim::new(settings)?;
    sim.power_on(MonoTime::ZERO);
    if let Some(d) = sim.drives().iter().find(|d| d.node().get() == node) {
        let header = EdsHeader {
            file_name: DRIVE_EDS,
            vendor_name: "mbfc (virtual devices)",
            description: "mbfc drive-sim: CiA 402 servo drive, cyclic synchronous torque",
            info: d.info(),
            rx_pdos: 4,
            tx_pdos: 4,
        };
        return Ok(eds_text(&header, d));
    }
    let s = sim.sensor_node();
    if s.node().get() == node {
        let (file_name, description) = if settings.force_dims == 3 {
            (
                FORCE_SENSOR_3D_EDS,
                "mbfc drive-sim: 3-D force sensor, Fx, Fy and Fz (10 mN) in TPDO1",
            )
        } else {
            (
                FORCE_SENSOR_EDS,
                "mbfc drive-sim: force sensor, Fx and Fy (mN) in TPDO1",
            )
        };
        let header = EdsHeader {
            file_name,
            vendor_name: "mbfc (virtual devices)",
            description,
            info: s.info(),
            rx_pdos: 0,
            tx_pdos: 1,
        };
        return Ok(eds_text(&header, s));
    }
    Err(VirtualEdsError::NoDevice {
        node,
        drives: settings.drives.iter().map(|d| d.node.get()).collect(),
        sensor: settings.sensor.get(),
    })
}

fn eds_text<A: Application>(header: &EdsHeader<'_>, n: &Node<A>) -> String {
    // The serial number is the unit's own, not the device type's.
    let unit_specific = [(mbfc_can::od::IDENTITY, 4)];
    mbfc_can::eds::write(
        header,
        n.dictionary(),
        n.node(),
        |index, sub| n.read_object(index, sub),
        &unit_specific,
    )
}

/// `mbfc can-load` as a command: exit status 0 if the load fits the bus.
pub fn can_load_command(args: CanLoadArgs) -> ExitCode {
    // The [can] section's load whatever servo.backend says: a
    // configuration the servo would refuse for its load is shown too.
    let mut loader = args.config.loader();
    loader = loader.overrides(["servo.backend=\"sim\"".to_string()]);
    let config = match loader.load() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("mbfc: {e}");
            return ExitCode::from(mbfc_config::cli::EXIT_BAD_INPUT);
        }
    };
    let r = can_load_of(&config);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
    } else {
        println!("{r}");
    }
    if r.fits {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILURE)
    }
}

/// The bus load of every bus of `c` (`mbfc can-load`).
pub fn can_load_of(c: &Config) -> mbfc_io::can::CanLoadReport {
    let buses: Vec<_> = c
        .can
        .bus_layout()
        .iter()
        .map(|b| {
            let name = if c.can.buses.is_empty() {
                c.can.interface.clone()
            } else {
                b.interface.clone()
            };
            (name, c.can_bus_traffic(b))
        })
        .collect();
    mbfc_io::can::can_load(&buses)
}

/// `mbfc can-scan` as a command: the nodes of `can.scan_nodes` on every
/// configured bus (with `[[can.buses]]`, each bus' table under a line
/// naming it); exit status 1 if a bus cannot be opened or scanned (the
/// other buses are still scanned).
pub fn can_scan_command(args: CanScanArgs) -> ExitCode {
    let config = match load_config(&args.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let layout = config.can.bus_layout();
    if layout.is_empty() {
        eprintln!("mbfc can-scan: no bus configured");
        return ExitCode::from(EXIT_FAILURE);
    }
    let named = !config.can.buses.is_empty();
    let [first, last] = config.can.scan_nodes;
    let timeout = std::time::Duration::from_millis(args.timeout_ms);
    let mut failed = false;
    let mut found = 0;
    for (i, b) in layout.into_iter().enumerate() {
        let (transport, at) = match config.can.transport {
            mbfc_config::CanTransport::Socketcan => (
                mbfc_io::can::TransportSettings::SocketCan {
                    interface: b.interface.clone(),
                },
                "socketcan".to_string(),
            ),
            mbfc_config::CanTransport::Udp => (
                mbfc_io::can::TransportSettings::Udp {
                    local: b.udp_servo,
                    peer: b.udp_drive_sim,
                },
                format!("cannelloni udp {} -> {}", b.udp_servo, b.udp_drive_sim),
            ),
        };
        // Which bus each table is of: `bus 1 (can1, …): …`.
        let bus = format!("bus {i} ({}, {at})", b.interface);
        if named {
            if i > 0 {
                println!();
            }
            println!("{bus}:");
        }
        let who = if named {
            format!("mbfc can-scan: {bus}")
        } else {
            "mbfc can-scan".to_string()
        };
        let mut can = match mbfc_io::can::Transport::open(&transport) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("{who}: {e}");
                failed = true;
                continue;
            }
        };
        match mbfc_can::scan::scan(&mut can, first, last, timeout) {
            Ok(nodes) => {
                found += nodes.len();
                println!("{}", mbfc_can::scan::ScanTable(&nodes));
            }
            Err(e) => {
                eprintln!("{who}: {e}");
                failed = true;
            }
        }
    }
    if named {
        println!("\n{found} node(s) on {} bus(es)", config.can.buses.len());
    }
    if failed {
        ExitCode::from(EXIT_FAILURE)
    } else {
        ExitCode::SUCCESS
    }
}

/// Takes SCHED_FIFO at `priority`; without it (or when refused), normal
/// scheduling with the latency hint. Says which, for the start-up line.
fn scheduling(priority: Option<u8>) -> String {
    let refused = match priority.map(mbfc_rt::setup::set_fifo_priority) {
        Some(Ok(())) => return format!("SCHED_FIFO {}", priority.unwrap_or_default()),
        Some(Err(e)) => format!("{e}; "),
        None => String::new(),
    };
    // Normal priority, but answer SYNCs soon after waking (measured under a
    // concurrent build: 2.7× fewer late TPDO sets than without the hint).
    if latency_hint(LATENCY_SLICE_NS) {
        format!("{refused}normal scheduling, latency hint")
    } else {
        format!("{refused}normal scheduling, no latency hint: kernel before 6.12?")
    }
}

/// Asks the fair scheduler (EEVDF, Linux 6.12+) for a short slice
/// (`sched_setattr` with `sched_runtime`, policy SCHED_OTHER): the process
/// stays at normal priority, nice 0, but is picked sooner after it wakes.
fn latency_hint(slice_ns: u64) -> bool {
    #[repr(C)]
    struct SchedAttr {
        size: u32,
        sched_policy: u32,
        sched_flags: u64,
        sched_nice: i32,
        sched_priority: u32,
        sched_runtime: u64,
        sched_deadline: u64,
        sched_period: u64,
        sched_util_min: u32,
        sched_util_max: u32,
    }
    let attr = SchedAttr {
        size: std::mem::size_of::<SchedAttr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_flags: 0,
        sched_nice: 0,
        sched_priority: 0,
        sched_runtime: slice_ns,
        sched_deadline: 0,
        sched_period: 0,
        sched_util_min: 0,
        sched_util_max: 0,
    };
    // SAFETY: sched_setattr(2) on the calling thread with a valid, sized struct.
    let rc = unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &attr as *const SchedAttr, 0u32) };
    rc == 0
}
