//! Command-line grammar.

use clap::{Args, Parser, Subcommand, ValueEnum};
pub use mbfc_config::cli::{ConfigArgs, DurationArg};
use std::path::PathBuf;

// The documented minimal device driver is also `mbfc hand-sim` (the tests
// run it without building examples); here, so the grammar is whole.
#[path = "../examples/haptic_device.rs"]
#[allow(dead_code)]
pub mod haptic_device;

#[derive(Debug, Parser)]
#[command(
    name = "mbfc",
    version,
    about = "Model-based force control for geared telerobotic slaves"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the paper's experiments in one process, deterministic and faster than real time.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// The hard-real-time servo process (1 kHz controller and robot I/O).
    Servo(ServoArgs),
    /// Benchmarks that need the real-time settings of a process.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Look at the live system's messages.
    #[command(subcommand)]
    Topic(TopicCommand),
    /// The supervisor process (state machine, liveness, passivity observer, limits).
    Supervisor(mbfc_supervisor::SupervisorArgs),
    /// The teleop master process (simulated master, position–position coupling).
    Master(mbfc_master::MasterArgs),
    /// A site's bridge to the other site over Zenoh (teleoperation across two PCs).
    Bridge(mbfc_bridge::BridgeArgs),
    /// The whole system as separate processes: the main job.
    Run(RunArgs),
    /// Ask the running supervisor to enable, disable, reset, safe-stop or change controller.
    Ctl(CtlArgs),
    /// Run the fault matrix against the real processes and judge each case.
    Faults(FaultsArgs),
    /// The logger process: every topic to MCAP (Foxglove, PlotJuggler), with sequence-gap records.
    Logger(mbfc_logger::LoggerArgs),
    /// A run's MCAP log as report.md with plots (forces, path, timing, states), and CSV per topic.
    Report(mbfc_report::ReportArgs),
    /// Step the servo's core over a log's inputs and compare every output with the logged one, to the bit; with --set, what a changed setting would have done (open loop).
    Replay(ReplayArgs),
    /// Virtual CiA 402 drives and the force-sensor node on the emulated CAN bus (cannelloni/UDP).
    #[command(name = "drive-sim")]
    DriveSim(mbfc_drive_sim::DriveSimArgs),
    /// The CAN bus load the configured axes and force sensor need, per frame type, and whether it fits.
    #[command(name = "can-load")]
    CanLoad(mbfc_drive_sim::CanLoadArgs),
    /// The CANopen nodes on the configured bus: NMT state, device type, identity, device name.
    #[command(name = "can-scan")]
    CanScan(mbfc_drive_sim::CanScanArgs),
    /// The effective configuration: its layers, each value and where it came from.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// A simulated haptic device for `master.hand = "device"` (examples/haptic_device.rs).
    #[command(name = "hand-sim", hide = true)]
    HandSim(haptic_device::DeviceArgs),
    /// A robot's URDF description: its chain and masses, its dynamics on JSON lines.
    #[command(subcommand)]
    Robot(RobotCommand),
}

#[derive(Debug, Subcommand)]
pub enum RobotCommand {
    /// The chain from base to tool: joints, limits, bodies and masses, locked joints, and
    /// Λ = (J M⁻¹ Jᵀ)⁻¹ at the midpoint of the joint limits (or --q).
    Show {
        #[command(flatten)]
        robot: RobotArgs,
        /// The pose for Λ, one value a joint (rad or m).
        #[arg(long, value_name = "Q1,Q2,…", allow_hyphen_values = true)]
        q: Option<String>,
    },
    /// Read {"q": […], "qd": […], "qdd": […]} lines on stdin, print one JSON line each with
    /// M, c (= C q̇), C, g, J, Jw, Jdot, tau (RNEA) and x: the URDF's rigid bodies alone.
    Eval {
        #[command(flatten)]
        robot: RobotArgs,
    },
}

#[derive(Debug, Clone, Args)]
pub struct RobotArgs {
    /// The URDF file; without it, the configuration's robot (`[robot]` of
    /// --config, --set; the built-in default without either), its drive table
    /// (rotor inertia, friction, limits) included.
    pub file: Option<PathBuf>,
    #[command(flatten)]
    pub config: mbfc_config::cli::ConfigArgs,
    /// The base link (default: the URDF's root link).
    #[arg(long, value_name = "LINK")]
    pub base: Option<String>,
    /// The tool link (default: the end of the longest chain from the base, at most 7 moving
    /// joints, none of them mimic; ties go to the link last in the file).
    #[arg(long, value_name = "LINK")]
    pub tool: Option<String>,
    /// The tool point's offset in the tool link's frame, m.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub tool_offset: Option<String>,
    /// Lock a joint off the chain at this position instead of 0 (repeatable).
    #[arg(long, value_name = "JOINT=POS", allow_hyphen_values = true)]
    pub lock: Vec<String>,
    /// Gravity in the base frame, m/s².
    #[arg(
        long,
        value_name = "X,Y,Z",
        default_value = "0,0,-9.81",
        allow_hyphen_values = true
    )]
    pub gravity: String,
}

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the effective configuration, each value with the file and line (or --set) it came from.
    Show(ConfigArgs),
    /// Load and validate the configuration: exit 0, or 2 with the reason.
    Check(ConfigArgs),
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// How long to run once enabled (default: telerobotic.duration_s).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<DurationArg>,
    /// The run folder (default: run.out_dir/<timestamp>).
    // Clap help text, where `<timestamp>` is literal, not an HTML tag.
    #[allow(rustdoc::invalid_html_tags)]
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run the supervisor's live dashboard in this terminal.
    #[arg(long)]
    pub tui: bool,
    /// Serve the live view to Foxglove from the logger (live.address, 127.0.0.1:8765 by default).
    #[arg(long)]
    pub live: bool,
}

#[derive(Debug, Clone, Args)]
pub struct FaultsArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run one case only (e.g. master-kill).
    #[arg(long, value_name = "NAME")]
    pub only: Option<String>,
    /// Print one JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Where the cases' run folders go (default: run.out_dir/faults-<timestamp>).
    // Clap help text, where `<timestamp>` is literal, not an HTML tag.
    #[allow(rustdoc::invalid_html_tags)]
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `mbfc ctl REQUEST [NAME] [options]`: the request is a positional value, not
/// a subcommand, so the options go before or after it (`mbfc ctl enable
/// --config FILE`, as an operator types it).
#[derive(Debug, Clone, Args)]
pub struct CtlArgs {
    /// What to ask the supervisor.
    #[arg(value_enum)]
    pub request: CtlRequest,
    /// With `controller`: matched, point-mass, p1, p2 (selected in Standby).
    #[arg(value_name = "NAME", required_if_eq("request", "controller"))]
    pub name: Option<String>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CtlRequest {
    Enable,
    Disable,
    Reset,
    SafeStop,
    /// Select a controller (in Standby): NAME is matched, point-mass, p1 or p2.
    Controller,
}

#[derive(Debug, Clone, Args)]
pub struct ServoArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<DurationArg>,
    /// Write the timing figures as JSON when the servo stops.
    #[arg(long, value_name = "FILE")]
    pub timing_json: Option<PathBuf>,
    /// Run without a supervisor (benchmarks): enable at once, Fd from servo.standalone_fd.
    #[arg(long)]
    pub standalone: bool,
    /// servo.backend = "can": record every CAN frame in candump -L format (off the RT thread).
    #[arg(long, value_name = "FILE")]
    pub can_trace: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// A bare clock_nanosleep loop with exactly the servo's RT settings: the machine's floor.
    #[command(name = "loop-baseline")]
    LoopBaseline(BaselineArgs),
}

#[derive(Debug, Clone, Args)]
pub struct BaselineArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[arg(long, value_name = "SECONDS", default_value = "10")]
    pub duration: DurationArg,
    /// Print the timing JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// Print the messages of a topic (/servo/state, /servo/timing, /master/force_command,
    /// /supervisor/mode_command, /supervisor/status).
    Echo(EchoArgs),
}

#[derive(Debug, Clone, Args)]
pub struct EchoArgs {
    pub topic: String,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Stop after this many messages.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<DurationArg>,
    /// Give up (exit 1) if no message has arrived after this many seconds:
    /// nothing runs in the domain, or nothing publishes the topic. 0 waits forever.
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub wait: f64,
    /// Print nothing per message; at the end print one JSON object with counts and sequence gaps.
    #[arg(long)]
    pub summary: bool,
    /// Subscribe as a process built with the next message version would (compatibility tests).
    #[arg(long, hide = true)]
    pub next_version: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerChoice {
    Matched,
    PointMass,
    P1,
    P2,
    /// matched and point-mass.
    ModelBased,
    All,
}

#[derive(Debug, Clone, Args)]
pub struct ArmExperimentArgs {
    /// Which controller to run.
    #[arg(long, value_enum, default_value = "all")]
    pub controller: ControllerChoice,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print one JSON array (one object per controller) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw the paper's figure (Fig. 6 for telerobotic, Fig. 7 for push) as PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Write every tick of every controller as CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct DelaySweepArgs {
    /// Which controllers to run.
    #[arg(long, value_enum, default_value = "model-based")]
    pub controller: ControllerChoice,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print one JSON array (one object per run) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw Fd and Fe at 100 ms round trip, TDPA off and on, as PNG (Fig. 6 style).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Telerobotic force tracking (Fig. 6): the paper's master profile against the wall.
    Telerobotic(ArmExperimentArgs),
    /// Unit-force push (Fig. 7): Fd = 1 N in −x from rest.
    Push(ArmExperimentArgs),
    /// Telerobotic force tracking across the network at round trips 0–1000 ms,
    /// time-domain passivity control off and on.
    #[command(name = "delay-sweep")]
    DelaySweep(DelaySweepArgs),
    /// 1-DOF passivity study: a frictionless mass on a spring, a force pulse, Mr = R·M.
    #[command(name = "passivity-1dof")]
    Passivity1Dof {
        /// Mr / M.
        #[arg(long, value_name = "R")]
        mass_ratio: f64,
        #[command(flatten)]
        config: ConfigArgs,
        #[arg(long)]
        json: bool,
    },
}

/// `mbfc replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run's log (`log.mcap` in the run folder).
    pub log: std::path::PathBuf,
    /// Change a setting of the replayed core: --set section.key=value
    /// (repeatable). Open loop: the logged readings are fed as they were.
    #[arg(long = "set", value_name = "K=V")]
    pub set: Vec<String>,
    /// Only the verdict line (for tests and scripts); the exit status says it.
    #[arg(long)]
    pub check: bool,
    /// A simulated run: re-run its plant simulator (the run's config and
    /// seed) with the core, fed the logged commands, cycle times and skipped
    /// periods; the states are compared too. With --set: what the change
    /// would have done, the plant answering.
    #[arg(long)]
    pub closed_loop: bool,
    /// With --set: the MCAP to write the replayed states to, beside the
    /// logged ones (default: LOG's name with `.replay.mcap`).
    #[arg(long, value_name = "FILE")]
    pub out: Option<std::path::PathBuf>,
}
