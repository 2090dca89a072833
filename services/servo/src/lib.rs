//! The hard-real-time servo process.
//!
//! One real-time thread (SCHED_FIFO, pinned, memory locked) runs every 1 ms:
//! wait for the absolute deadline, read the robot, take the newest commands,
//! run the controller, write torques, publish `ServoState`, notify, record
//! timing. After warm-up it never allocates, locks, logs or waits on another
//! process. A housekeeping thread publishes `TimingReport`s, prints the log
//! lines the real-time thread hands it through a lock-free ring, and cleans
//! up what dead processes left in shared memory.

pub mod baseline;
pub mod can_settings;
pub mod core;
mod housekeeping;
mod rt_loop;
pub mod settings;
pub mod timing_json;

pub use core::{CycleOutput, ServoCore, ServoEvent};
pub use settings::{BackendSettings, CoreSettings, ServoPolicy, ServoSettings};
pub use timing_json::TimingJson;

pub use mbfc_rt::Stops;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// How the servo was asked to run.
#[derive(Debug, Clone)]
pub struct ServoOptions {
    pub duration_s: Option<f64>,
    pub timing_json: Option<PathBuf>,
    /// Without a supervisor: enable at once, Fd from the config.
    pub standalone: bool,
    /// `servo.backend = "can"`: record the bus in `candump -L` format here.
    pub can_trace: Option<PathBuf>,
}

/// Why the servo could not run, or could not finish writing its outcome.
#[derive(Debug, thiserror::Error)]
pub enum ServoError {
    /// iceoryx2 refused a node, service or port (type mismatches name both types).
    #[error(transparent)]
    Ipc(#[from] mbfc_protocol::ProtocolError),
    #[error(transparent)]
    Rt(#[from] mbfc_rt::RtError),
    /// The CAN backend could not start (the bus, start-up, a drive).
    #[error("robot I/O: {0}")]
    Io(#[source] mbfc_io::CanIoError),
    /// The configuration describes no robot the servo can run.
    #[error("robot I/O: the configuration has no robot")]
    NoRobot,
    /// The CAN backend refused a value of the configuration.
    #[error("robot I/O: {0}")]
    CanSettings(#[from] can_settings::CanSettingsError),
    /// The simulated plant could not be built from the configuration.
    #[error("robot I/O: the simulated plant: {0}")]
    Plant(#[source] mbfc_sim::chain::ChainParamsError),
    /// The timing JSON could not be written or read back.
    #[error("cannot {verb} {}: {source}", path.display())]
    Output {
        verb: &'static str,
        path: PathBuf,
        #[source]
        source: OutputError,
    },
    /// A thread of the servo could not start.
    #[error("cannot start the {thread} thread: {source}")]
    Spawn {
        thread: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A thread of the servo panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// The real-time pool serves another thread.
    #[error(transparent)]
    PoolInUse(#[from] mbfc_rt::alloc::PoolInUse),
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

/// What failed writing or reading a timing JSON file.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error(transparent)]
    File(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// The real-time thread for the robot's own arm: its core and backend built
/// for its N and D, once, here.
struct RunArm<'a> {
    settings: &'a ServoSettings,
    options: &'a ServoOptions,
    timing: mbfc_rt::TimingWriter,
    log: mbfc_rt::ring::Producer<rt_loop::LogRecord, 1024>,
    stops: &'a Stops,
    counters: &'a housekeeping::SharedCounters,
}

impl mbfc_scenario::robot::WithArm for RunArm<'_> {
    type Output = Result<timing_json::RtOutcome, ServoError>;

    fn run<A, const N: usize, const D: usize>(self, c: &mbfc_config::Config, arm: A) -> Self::Output
    where
        A: mbfc_sim::ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static,
    {
        let s = self.settings;
        let core = CoreSettings::from_config(c, arm);
        match &s.backend {
            BackendSettings::Sim { faults } => {
                let open_sim = || {
                    let q0 = mbfc_scenario::robot::start_q::<A, N, D>(c);
                    // sim.payload_kg: a mass at the tool the controllers do not know.
                    let arm = mbfc_scenario::Payload::from_config(c, arm);
                    let plant =
                        mbfc_scenario::robot::chain_plant(c, arm, q0).map_err(ServoError::Plant)?;
                    Ok(mbfc_io::SimRobotIo::with_faults(plant, *faults))
                };
                rt_loop::run(
                    s,
                    &core,
                    self.options,
                    open_sim,
                    self.timing,
                    self.log,
                    self.stops,
                    self.counters,
                )
            }
            // CANopen drives, one per joint, on one bus or several (the
            // planar arm's own path is below).
            BackendSettings::Can(can) => {
                let open_can = || {
                    mbfc_io::CanRobotIo::<N, D>::open(
                        can,
                        &mbfc_io::CanIoOptions {
                            trace: self.options.can_trace.clone(),
                        },
                    )
                    .map_err(ServoError::Io)
                };
                rt_loop::run(
                    s,
                    &core,
                    self.options,
                    open_can,
                    self.timing,
                    self.log,
                    self.stops,
                    self.counters,
                )
            }
        }
    }
}

/// Run the servo until SIGINT/SIGTERM or the duration ends; then torque off,
/// write the timing JSON, return it.
///
/// SIGHUP (the parent-death signal under `mbfc run`) is a safe stop first:
/// damping for `servo.safe_stop_ms`, then torque off, then the same exit.
pub fn run(settings: ServoSettings, options: ServoOptions) -> Result<TimingJson, ServoError> {
    let stops = Stops::on_signals()?.with_parent_lost()?;
    if options.standalone {
        eprintln!(
            "mbfc servo: standalone: no supervisor heartbeat is required; Fd comes from servo.standalone_fd{}",
            if settings.policy.standalone_fd_script.is_empty() {
                ""
            } else {
                "_script"
            }
        );
    }
    let timing_path = options.timing_json.clone();
    let settings = Arc::new(settings);
    let (writer, reader) = mbfc_rt::TimingExchange::pair();
    let (log_tx, log_rx) = mbfc_rt::ring::spsc_ring::<rt_loop::LogRecord, 1024>();

    let counters = Arc::new(housekeeping::SharedCounters::default());
    // Housekeeping outlives the real-time thread: it takes its last window after the loop ends.
    let hk_stop = Arc::new(AtomicBool::new(false));
    let hk = housekeeping::spawn(
        settings.clone(),
        reader,
        log_rx,
        hk_stop.clone(),
        counters.clone(),
    )?;
    let rt_settings = settings.clone();
    let rt_stop = stops;
    let rt_counters = counters.clone();
    let rt = std::thread::Builder::new()
        .name("mbfc-servo-rt".to_string())
        .stack_size(4 << 20)
        .spawn(move || {
            let s = &*rt_settings;
            let config = s.config.clone();
            if let BackendSettings::Can(can) = &s.backend
                && config.arm.is_present()
            {
                // The paper's arm on its drives. CANopen start-up and
                // enable: blocking, before the loop starts.
                let open_can = || {
                    mbfc_io::CanRobotIo::<2, 2>::open(
                        can,
                        &mbfc_io::CanIoOptions {
                            trace: options.can_trace.clone(),
                        },
                    )
                    .map_err(ServoError::Io)
                };
                return rt_loop::run(
                    s,
                    &CoreSettings::planar(&config),
                    &options,
                    open_can,
                    writer,
                    log_tx,
                    &rt_stop,
                    &rt_counters,
                );
            }
            if let BackendSettings::Sim { faults } = &s.backend
                && config.arm.is_present()
            {
                // The paper's arm on its own plant, as the offline experiments run it.
                let open_sim = || {
                    let plant = mbfc_scenario::plant::plant_at(&config, config.telerobotic.start);
                    Ok(mbfc_io::SimRobotIo::with_faults(plant, *faults))
                };
                return rt_loop::run(
                    s,
                    &CoreSettings::planar(&config),
                    &options,
                    open_sim,
                    writer,
                    log_tx,
                    &rt_stop,
                    &rt_counters,
                );
            }
            mbfc_scenario::robot::dispatch(
                &config,
                RunArm {
                    settings: s,
                    options: &options,
                    timing: writer,
                    log: log_tx,
                    stops: &rt_stop,
                    counters: &rt_counters,
                },
            )
            .unwrap_or(Err(ServoError::NoRobot))
        })
        .map_err(|source| ServoError::Spawn {
            thread: "real-time",
            source,
        })?;
    let outcome = rt.join().map_err(|_| ServoError::Panicked("real-time"));
    // Whatever happened, let housekeeping finish its last report and log lines.
    hk_stop.store(true, Ordering::SeqCst);
    let hk_out = hk
        .join()
        .map_err(|_| ServoError::Panicked("housekeeping"))?;
    let rt_out = outcome??;
    let json = TimingJson::new(hk_out.total, rt_out);
    if let Some(path) = &timing_path {
        json.write(path)?;
    }
    Ok(json)
}
