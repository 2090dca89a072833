//! `mbfc replay LOG.mcap`: step the servo's core over the inputs a log
//! recorded and compare every output with the logged one, to the bit.
//!
//! The log carries what `ServoCore` read each cycle (ServoState.v4: the
//! readings as the robot I/O read them, f32s that a log's floats hold
//! whole; the cycle's period; the core's time zero; the ForceCommand
//! received, by stream and seq, with the commands exact on
//! their own channel; the ModeCommands handled; the heartbeat; the robot
//! I/O's fault) and, once, the effective configuration (the `mbfc.config`
//! metadata record). The core is built from that configuration and stepped
//! in the real-time loop's order: parent lost, force command, mode
//! commands, heartbeat, step.
//!
//! Floats the log keeps at `logger.floats = "f32"` (the outputs: torque,
//! model velocity, the port's energies, …) are compared as the log keeps
//! them: the replayed value rounded to f32 against the logged one, bit for
//! bit. Integers, flags and the exact fields are compared whole.
//!
//! With `--set`, the same inputs go through a core with changed settings:
//! open loop (the plant does not answer the new torques), so the outputs
//! differ where the change acts; a new MCAP holds both.

use crate::cli::ReplayArgs;
use mbfc_config::{Config, FloatWidth};
use mbfc_io::{Cycle, RobotIo, Sensors, SimRobotIo};
use mbfc_logformat::Logged;
use mbfc_logformat::read::{self, Integrity};
use mbfc_logformat::typed::Decoder;
use mbfc_protocol::{
    self as proto, ForceCommand, ModeCommand, ServoMode, ServoState, SupervisorStatus, flag, input,
};
use mbfc_scenario::{TraceSample, TrackingAccumulator, TrackingFigures, WallGeometry};
use mbfc_servo::core::io_fault_from_code;
use mbfc_servo::settings::sim_faults;
use mbfc_servo::{CoreSettings, ServoCore};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Exit status: the replay differs from the log (a controller divergence).
pub const EXIT_DIVERGED: u8 = 1;
/// Exit status: the log is damaged (a chunk fails its CRC): nothing is
/// compared, whatever the rest says.
pub const EXIT_DAMAGED: u8 = 3;
/// Exit status: the log lacks what a replay needs (its configuration, its
/// first cycles, a state or a command in the middle).
pub const EXIT_INCOMPLETE: u8 = 4;

/// What a log holds for a replay.
struct Logged_ {
    config_toml: String,
    /// The logger's run record ("mbfc"): among others the offset that
    /// turns a message's CLOCK_MONOTONIC t_ns into its Unix log time.
    run_metadata: BTreeMap<String, String>,
    states: Vec<ServoState>,
    commands: HashMap<(u64, u64), ForceCommand>,
    modes: Vec<ModeCommand>,
    integrity: Integrity,
}

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("mbfc replay: {msg}");
    ExitCode::from(code)
}

pub fn run(args: ReplayArgs) -> ExitCode {
    match run_steps(&args) {
        Ok(code) | Err(code) => code,
    }
}

/// `run`'s steps; `Err` is an early exit (its message already printed).
fn run_steps(args: &ReplayArgs) -> Result<ExitCode, ExitCode> {
    let started = std::time::Instant::now();
    let log = read_log(args)?;
    let (logged_config, config) = configs(args, &log)?;
    let loaded = started.elapsed();
    let what_if = !args.set.is_empty();
    // How the log wrote its floats: what a replayed value is rounded to
    // before it is compared with the logged one.
    let floats = logged_config.logger.floats;
    // Closed loop with a change, one site, the master's hand the profile
    // itself: the master's coupling is re-run on the replayed states.
    let master = (args.closed_loop
        && what_if
        && !config.coupling_at_servo()
        && config.master.hand == mbfc_config::HandModel::Position)
        .then_some(Recouple {
            logged: (logged_config.teleop.kp, logged_config.teleop.kd),
            new: (config.teleop.kp, config.teleop.kd),
        });
    let outcome = if args.closed_loop && config.arm.is_present() {
        Some(closed_loop_planar(&config, &log, floats, what_if, master))
    } else {
        let replay = Replay {
            log: &log,
            floats,
            what_if,
            closed_loop: args.closed_loop,
            master,
        };
        mbfc_scenario::robot::dispatch(&config, replay)
    };
    let outcome = match outcome {
        Some(Ok(o)) => o,
        Some(Err(e)) => return Err(fail(EXIT_INCOMPLETE, e)),
        None => {
            return Err(fail(
                crate::EXIT_BAD_INPUT,
                "the configuration has no robot",
            ));
        }
    };
    if log.integrity.cut_short.is_some() && !args.check {
        eprintln!(
            "mbfc replay: note: the log was cut short (the logger did not finish it): replayed \
             up to its last complete chunk"
        );
    }
    let stepped = started.elapsed() - loaded;
    if !args.check {
        let logged_s = outcome.cycles as f64 * logged_config.control.period_s;
        eprintln!(
            "mbfc replay: read and decoded the log and loaded its configuration in {:.1} ms; built \
             the core and stepped {} cycles ({logged_s:.1} s of run) in {:.1} ms: {:.0}× real time",
            loaded.as_secs_f64() * 1e3,
            outcome.cycles,
            stepped.as_secs_f64() * 1e3,
            logged_s / stepped.as_secs_f64().max(1e-9)
        );
    }
    if !what_if {
        return Ok(verdict(args, &outcome));
    }
    Ok(report_what_if(
        args,
        &log,
        &logged_config,
        &outcome,
        master.is_some(),
    ))
}

/// The log, read and decoded, refused if damaged.
fn read_log(args: &ReplayArgs) -> Result<Logged_, ExitCode> {
    let bytes = std::fs::read(&args.log).map_err(|e| {
        fail(
            crate::EXIT_BAD_INPUT,
            format!("cannot read {}: {e}", args.log.display()),
        )
    })?;
    let log = load(&bytes).map_err(|e| {
        fail(
            crate::EXIT_BAD_INPUT,
            format!("{} is not a log: {e}", args.log.display()),
        )
    })?;
    if log.integrity.is_corrupt() {
        eprintln!(
            "mbfc replay: {}: damaged, not replayed (a damaged record is never read as data):",
            args.log.display()
        );
        for c in &log.integrity.corrupt {
            eprintln!("  at byte {}: {}", c.offset, c.what);
        }
        println!(
            "damaged: {} record(s) fail their check; not replayed",
            log.integrity.corrupt.len()
        );
        return Err(ExitCode::from(EXIT_DAMAGED));
    }
    Ok(log)
}

/// The log's configuration and the one to replay under (with `--set`).
fn configs(args: &ReplayArgs, log: &Logged_) -> Result<(Config, Config), ExitCode> {
    if log.config_toml.is_empty() {
        return Err(fail(
            EXIT_INCOMPLETE,
            format!(
                "{} has no {:?} metadata record: it was written before logs carried their \
                 configuration",
                args.log.display(),
                mbfc_logger::CONFIG_METADATA
            ),
        ));
    }
    let logged_config = config_of(&log.config_toml, &[]).map_err(|e| {
        fail(
            EXIT_INCOMPLETE,
            format!(
                "the log's configuration (its {:?} record) does not load in this mbfc: {e}; \
                     was the log written by an older one? Replay it with that commit",
                mbfc_logger::CONFIG_METADATA
            ),
        )
    })?;
    let config =
        config_of(&log.config_toml, &args.set).map_err(|e| fail(crate::EXIT_BAD_INPUT, e))?;
    if args.closed_loop && logged_config.servo.backend != mbfc_config::Backend::Sim {
        return Err(fail(
            crate::EXIT_BAD_INPUT,
            format!(
                "--closed-loop re-runs the plant simulator: this log's servo drove real I/O \
                 (servo.backend = {:?}); replay it open loop",
                logged_config.servo.backend
            ),
        ));
    }
    Ok((logged_config, config))
}

/// A plain replay's verdict: identical, or where it first differs.
fn verdict(args: &ReplayArgs, outcome: &Outcome) -> ExitCode {
    let mode = if args.closed_loop {
        ", closed loop (states included)"
    } else {
        ""
    };
    match &outcome.first_difference {
        None => {
            println!("identical, {} cycles{mode}", outcome.cycles);
            ExitCode::SUCCESS
        }
        Some(d) => {
            println!(
                "differs: first at cycle {} (t {:.3} s): {}: logged {} , replayed {}; {} of {} \
                     cycles differ",
                d.seq,
                d.t_s,
                d.field,
                d.logged,
                d.replayed,
                outcome.cycles_differing,
                outcome.cycles
            );
            ExitCode::from(EXIT_DIVERGED)
        }
    }
}

/// A what-if's report: both series in a new file, both figures.
fn report_what_if(
    args: &ReplayArgs,
    log: &Logged_,
    logged_config: &Config,
    outcome: &Outcome,
    recoupling: bool,
) -> ExitCode {
    if args.closed_loop {
        println!(
            "closed loop: the run's plant simulator (its configuration and seed) re-run under a \
             core with {}, fed the logged commands, cycle times and skipped periods",
            args.set.join(", ")
        );
    } else {
        println!(
            "open loop: the logged readings fed to a core with {}; the plant did not answer the \
             new torques (for that, replay a simulated run with --closed-loop)",
            args.set.join(", ")
        );
    }
    println!(
        "{} cycles; {} differ from the log ({})",
        outcome.cycles,
        outcome.cycles_differing,
        outcome
            .first_difference
            .as_ref()
            .map_or("none".to_string(), |d| format!(
                "first at cycle {}: {}",
                d.seq, d.field
            ))
    );
    if args.closed_loop {
        println!(
            "the master's coupling re-run on the replayed states for {} of the commands{}",
            outcome.recoupled,
            if !recoupling {
                " (only one site with master.hand = \"position\": the logged Fd is used)"
            } else {
                ""
            }
        );
    }
    let out = args.out.clone().unwrap_or_else(|| {
        let mut p = args.log.clone().into_os_string();
        p.push(".replay.mcap");
        PathBuf::from(p)
    });
    if let Err(e) = write_what_if(&out, log, &outcome.replayed, logged_config.logger.floats) {
        return fail(
            EXIT_DIVERGED,
            format!("cannot write {}: {e}", out.display()),
        );
    }
    println!(
        "wrote {}: /servo/state (logged) and /replay/servo/state (replayed)",
        out.display()
    );
    let wall = WallGeometry::from_config(logged_config);
    let (logged_fig, replayed_fig) =
        figures(&log.states, &outcome.replayed, wall, args.closed_loop);
    print_figures("logged", &logged_fig);
    print_figures("replayed", &replayed_fig);
    let (rms_logged, rms_replayed, max_diff) = torque_figures(&log.states, &outcome.replayed);
    println!(
        "  torque while enabled: RMS |τ| logged {rms_logged:.4} N m, replayed {rms_replayed:.4} N m; \
         largest |Δτ| {max_diff:.4} N m"
    );
    ExitCode::SUCCESS
}

fn print_figures(who: &str, f: &TrackingFigures) {
    let o = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    println!(
        "  {who:<9} controller {}: Fd steady {} N, Fe steady {} N, steady error {} %, Fd free \
         motion {} N, Fd peak {} N, contact breaks {}",
        f.controller,
        o(f.fd_steady_n),
        o(f.fe_steady_n),
        o(f.steady_error_pct),
        o(f.fd_free_motion_n),
        o(f.fd_peak_accel_n),
        f.contact_breaks_after_1s
    );
}

/// The force-tracking figures of the logged states and of the replayed
/// ones (open loop: the logged motion and Fe, the replayed Fd).
fn figures(
    logged: &[ServoState],
    replayed: &[ServoState],
    wall: WallGeometry,
    closed_loop: bool,
) -> (TrackingFigures, TrackingFigures) {
    let mut a = TrackingAccumulator::new(wall);
    let mut b = TrackingAccumulator::new(wall);
    let by_seq: HashMap<u64, &ServoState> = logged.iter().map(|s| (s.seq, s)).collect();
    let mut t0 = None;
    for r in replayed {
        let Some(l) = by_seq.get(&r.seq) else {
            continue;
        };
        if l.mode != ServoMode::Enabled as u8 {
            continue;
        }
        let t0 = *t0.get_or_insert(l.t_ns);
        // Open loop: the logged motion and Fe with the replayed Fd.
        let sample = |s: &ServoState| {
            let m = if closed_loop { s } else { l };
            TraceSample {
                t: l.t_ns.saturating_sub(t0) as f64 * 1e-9,
                x: m.x,
                xd: m.xd,
                fd: s.fd,
                fe: m.fe,
                energy_j: m.energy_j,
                port_work_j: f64::NAN,
            }
        };
        a.push(&sample(l));
        b.push(&sample(r));
    }
    let name = |s: Option<&ServoState>| {
        s.map_or("-", |s| mbfc_logformat::controller_name(s.controller))
            .to_string()
    };
    (
        a.figures(&name(logged.last())),
        b.figures(&name(replayed.last())),
    )
}

/// RMS of |τ| over the enabled cycles, logged and replayed, and the largest
/// |τ_replayed − τ_logged| (N m).
fn torque_figures(logged: &[ServoState], replayed: &[ServoState]) -> (f64, f64, f64) {
    let by_seq: HashMap<u64, &ServoState> = logged.iter().map(|s| (s.seq, s)).collect();
    let norm = |t: &[f64]| t.iter().map(|v| v * v).sum::<f64>();
    let (mut a, mut b, mut max, mut n) = (0.0, 0.0, 0.0f64, 0u64);
    for r in replayed {
        let Some(l) = by_seq.get(&r.seq) else {
            continue;
        };
        if l.mode != ServoMode::Enabled as u8 {
            continue;
        }
        let d: Vec<f64> = l.tau.iter().zip(&r.tau).map(|(x, y)| y - x).collect();
        a += norm(&l.tau);
        b += norm(&r.tau);
        max = max.max(norm(&d).sqrt());
        n += 1;
    }
    let rms = |s: f64| if n == 0 { 0.0 } else { (s / n as f64).sqrt() };
    (rms(a), rms(b), max)
}

/// Why a log cannot be replayed; each message names the cycle or the file.
#[derive(Debug, thiserror::Error)]
enum ReplayError {
    #[error("cannot {verb} {}: {source}", path.display())]
    File {
        verb: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Config(#[from] mbfc_config::ConfigError),
    #[error(transparent)]
    Read(#[from] read::ReadError),
    #[error("the simulated plant: {0}")]
    Plant(#[source] mbfc_sim::chain::ChainParamsError),
    #[error("the log holds no ServoState")]
    NoStates,
    #[error(
        "the log's first ServoState is seq {0}: a replay starts at the servo's first cycle \
         (seq 0); was the logger started after the servo?"
    )]
    LateStart(u64),
    #[error("the log's ServoStates carry no period: written by a servo before ServoState.v4")]
    NoPeriod,
    #[error(
        "the log is of a {dof}-joint arm in {task_dim} task coordinates, its configuration \
         builds {n} in {d}"
    )]
    Shape {
        dof: u8,
        task_dim: u8,
        n: usize,
        d: usize,
    },
    #[error(
        "the log lacks ServoState seq {seq} (it goes on at {next}): cannot replay past it \
         ({cycles} cycles replayed, {})",
        if *differing { "with differences" } else { "identical so far" }
    )]
    MissingState {
        seq: u64,
        next: u64,
        cycles: u64,
        differing: bool,
    },
    #[error("cycle {seq}: an unknown I/O fault code {code:#x}")]
    IoFaultCode { seq: u64, code: u32 },
    #[error(
        "cycle {seq}: the servo received ForceCommand seq {cmd_seq} (stream {stream:#x}), which \
         the log lacks (the logger dropped it?)"
    )]
    MissingCommand { seq: u64, cmd_seq: u64, stream: u64 },
    #[error("cycle {seq}: the servo handled ModeCommand seq {mode_seq}, which the log lacks")]
    MissingMode { seq: u64, mode_seq: u64 },
}

/// What failed writing the what-if MCAP.
#[derive(Debug, thiserror::Error)]
enum WhatIfError {
    #[error(transparent)]
    File(#[from] std::io::Error),
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
    #[error(transparent)]
    Encode(#[from] mbfc_logformat::EncodeError),
}

/// The configuration the log carries, with `sets` over it.
fn config_of(toml: &str, sets: &[String]) -> Result<Config, ReplayError> {
    let dir = std::env::temp_dir().join(format!("mbfc-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|source| ReplayError::File {
        verb: "create",
        path: dir.clone(),
        source,
    })?;
    let path = dir.join("config.toml");
    std::fs::write(&path, toml).map_err(|source| ReplayError::File {
        verb: "write",
        path: path.clone(),
        source,
    })?;
    let loaded = mbfc_config::Loader::new()
        .file(&path)
        .overrides(sets.iter().cloned())
        // The run was started with it or refused: replaying is not running.
        .allow_nonpassive(true)
        .load();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(loaded?)
}

fn load(bytes: &[u8]) -> Result<Logged_, ReplayError> {
    let mut states = Vec::new();
    let mut commands = HashMap::new();
    let mut modes = Vec::new();
    // Straight into the structs (a plan per channel from its schema); the
    // lookups by name gave the same values, absent floats 0.
    let mut state = Decoder::<ServoState>::new(0.0);
    let mut command = Decoder::<ForceCommand>::new(0.0);
    let mut mode = Decoder::<ModeCommand>::new(0.0);
    let integrity = read::read(bytes, |ch, msg| match ch.topic.as_str() {
        t if t == proto::SERVO_STATE.log_topic => {
            states.extend(state.decode(ch, msg.data));
        }
        t if t == proto::FORCE_COMMAND.log_topic => {
            if let Some(c) = command.decode(ch, msg.data) {
                commands.insert((c.stream, c.seq), c);
            }
        }
        t if t == proto::MODE_COMMAND.log_topic => {
            modes.extend(mode.decode(ch, msg.data));
        }
        _ => {}
    })?;
    let config_toml = read::metadata(bytes)
        .into_iter()
        .find(|(name, _)| name == mbfc_logger::CONFIG_METADATA)
        .and_then(|(_, mut m)| m.remove(mbfc_logger::CONFIG_METADATA_KEY))
        .unwrap_or_default();
    let run_metadata = read::metadata(bytes)
        .into_iter()
        .find(|(name, _)| name == RUN_METADATA)
        .map(|(_, m)| m)
        .unwrap_or_default();
    Ok(Logged_ {
        config_toml,
        run_metadata,
        states,
        commands,
        modes,
        integrity,
    })
}

/// The first output that differs.
struct Difference {
    seq: u64,
    t_s: f64,
    field: String,
    logged: String,
    replayed: String,
}

struct Outcome {
    /// Commands whose Fd was coupled again to the replayed state.
    recoupled: u64,
    cycles: u64,
    cycles_differing: u64,
    first_difference: Option<Difference>,
    replayed: Vec<ServoState>,
}

struct Replay<'a> {
    log: &'a Logged_,
    floats: FloatWidth,
    what_if: bool,
    closed_loop: bool,
    master: Option<Recouple>,
}

/// A closed-loop what-if of a one-site run: the master computed Fd from the
/// state it answered (`ForceCommand.state_seq`) and its own motion, which
/// the command carries. The replay computes it again from the *replayed*
/// state, for each command whose logged Fd is, to the bit, the coupling of
/// the logged state (so the master's part is re-run where it is known to be
/// that coupling, and left as logged elsewhere).
#[derive(Debug, Clone, Copy)]
struct Recouple {
    /// The run's teleop gains (kp, kd), and the replay's.
    logged: (f64, f64),
    new: (f64, f64),
}

impl Recouple {
    /// The Fd of `cmd` coupled again to the replayed state it answered, if
    /// its logged Fd is, to the bit, the coupling of the logged state.
    fn recoupled_fd<A: mbfc_control::ArmDynamics<N, D> + Copy, const N: usize, const D: usize>(
        self,
        settings: &CoreSettings<A, N, D>,
        cmd: &ForceCommand,
        states: &[&ServoState],
        replayed: &[ServoState],
    ) -> Option<[f64; 3]> {
        if cmd.kind != proto::CommandKind::Force as u8 {
            return None;
        }
        let answered = states.get(cmd.state_seq as usize)?;
        if answered.seq != cmd.state_seq {
            return None;
        }
        let replayed = replayed.get(cmd.state_seq as usize)?;
        (Recouple::force(self.logged, cmd, &exact_motion(settings, answered)).map(f64::to_bits)
            == cmd.fd.map(f64::to_bits))
        .then(|| Recouple::force(self.new, cmd, replayed))
    }

    fn force(gains: (f64, f64), cmd: &ForceCommand, st: &ServoState) -> [f64; 3] {
        use mbfc_control::SVector;
        let v = |a: &[f64; 3]| SVector::<f64, 3>::from_column_slice(a);
        let c = mbfc_control::PositionCoupling {
            kp: gains.0,
            kd: gains.1,
        };
        let f = c.force(&v(&cmd.x_master), &v(&cmd.xd_master), &v(&st.x), &v(&st.xd));
        [f[0], f[1], f[2]]
    }
}

impl mbfc_scenario::robot::WithArm for Replay<'_> {
    type Output = Result<Outcome, ReplayError>;

    fn run<A, const N: usize, const D: usize>(self, c: &Config, arm: A) -> Self::Output
    where
        A: mbfc_sim::ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static,
    {
        let settings = CoreSettings::<A, N, D>::from_config(c, arm);
        if !self.closed_loop {
            return replay(&settings, self.log, self.floats, self.what_if, None, None);
        }
        // The plant the servo builds for this arm (mbfc_servo's RunArm).
        let q0 = mbfc_scenario::robot::start_q::<A, N, D>(c);
        let plant = mbfc_scenario::robot::chain_plant(c, arm, q0).map_err(ReplayError::Plant)?;
        let mut io = SimRobotIo::with_faults(plant, sim_faults(c));
        replay(
            &settings,
            self.log,
            self.floats,
            self.what_if,
            Some(&mut io),
            self.master,
        )
    }
}

/// A closed-loop replay of the paper's arm on its own closed-form plant,
/// as the servo runs it in simulation.
fn closed_loop_planar(
    c: &Config,
    log: &Logged_,
    floats: FloatWidth,
    what_if: bool,
    master: Option<Recouple>,
) -> Result<Outcome, ReplayError> {
    let plant = mbfc_scenario::plant::plant_at(c, c.telerobotic.start);
    let mut io = SimRobotIo::with_faults(plant, sim_faults(c));
    replay(
        &CoreSettings::planar(c),
        log,
        floats,
        what_if,
        Some(&mut io),
        master,
    )
}

/// `st` with x and ẋ as the core computed them from its readings
/// (the log keeps x and ẋ as f32; the master got them whole).
fn exact_motion<A: mbfc_control::ArmDynamics<N, D> + Copy, const N: usize, const D: usize>(
    settings: &CoreSettings<A, N, D>,
    st: &ServoState,
) -> ServoState {
    let q = mbfc_control::SVector::<f64, N>::from_fn(|i, _| st.q[i]);
    let qd = mbfc_control::SVector::<f64, N>::from_fn(|i, _| st.qd[i]);
    let x = settings.arm.forward_kinematics(&q);
    let xd = settings.arm.jacobian(&q) * qd;
    let mut out = *st;
    for i in 0..D {
        out.x[i] = x[i];
        out.xd[i] = xd[i];
    }
    out
}

/// Step a core over the log. `plant`: closed loop (a simulated run): the
/// readings come from the plant simulator re-run under the core's torques,
/// not from the log, and are compared with the logged ones too.
fn replay<A: mbfc_control::ArmDynamics<N, D> + Copy, const N: usize, const D: usize>(
    settings: &CoreSettings<A, N, D>,
    log: &Logged_,
    floats: FloatWidth,
    what_if: bool,
    mut plant: Option<&mut dyn RobotIo<N, D>>,
    master: Option<Recouple>,
) -> Result<Outcome, ReplayError> {
    let mut recoupled = 0u64;
    let states = core_states::<N, D>(log)?;
    let first = states[0];
    let standalone = first.flags & flag::STANDALONE != 0;
    let mut core = ServoCore::new(settings, standalone, first.core_start_ns);
    let mut io_mode = core.mode();
    if let Some(io) = plant.as_deref_mut() {
        io.set_mode(io_mode);
    }
    let mut mode_pos = 0usize;
    let mut out = Outcome {
        recoupled: 0,
        cycles: 0,
        cycles_differing: 0,
        first_difference: None,
        replayed: Vec::with_capacity(if what_if { states.len() } else { 0 }),
    };
    let heartbeat = SupervisorStatus::default();
    for (k, s) in states.iter().enumerate() {
        if s.seq != k as u64 {
            return Err(ReplayError::MissingState {
                seq: k as u64,
                next: s.seq,
                cycles: out.cycles,
                differing: out.cycles_differing != 0,
            });
        }
        let now = s.t_ns;
        let cycle = Cycle {
            now_ns: now,
            period_ns: s.period_ns,
        };
        let mut events = |_| {};
        if s.inputs & input::PARENT_LOST != 0 {
            core.on_parent_lost(now, &mut events);
        }
        let sensors = read_sensors(s, &cycle, plant.as_deref_mut())?;
        if (s.rx_cmd_stream, s.rx_cmd_seq) != (0, 0) {
            let mut cmd = received_command(log, s)?;
            if let Some(m) = master
                && let Some(fd) = m.recoupled_fd(settings, &cmd, &states, &out.replayed)
            {
                cmd.fd = fd;
                recoupled += 1;
            }
            core.on_force_command(&cmd, now, &mut events);
        }
        for m in handled_modes(log, s, &mut mode_pos)? {
            core.on_mode_command(m, now, &mut events);
        }
        if s.inputs & input::HEARTBEAT != 0 {
            core.on_heartbeat(&heartbeat, now);
        }
        let decided = core.step(&cycle, sensors, &mut events);
        if let Some(io) = plant.as_deref_mut() {
            if core.mode() != io_mode {
                io_mode = core.mode();
                io.set_mode(io_mode);
            }
            // The simulator's write never fails.
            let _ = io.write(&cycle, &decided.actuation);
        }
        let closed = plant.is_some();
        let st = with_loop_fields(decided.state, s, closed);
        out.cycles += 1;
        if let Some(d) = compare::<N, D>(s, &st, floats, closed) {
            out.cycles_differing += 1;
            if out.first_difference.is_none() {
                out.first_difference = Some(Difference {
                    seq: s.seq,
                    t_s: s.t_ns.saturating_sub(first.t_ns) as f64 * 1e-9,
                    ..d
                });
            }
        }
        if what_if {
            out.replayed.push(st);
        }
    }
    out.recoupled = recoupled;
    Ok(out)
}

/// The states the core produced, in cycle order (the shutdown state, mode
/// off, is the loop's, not the core's), checked to start at the servo's
/// first cycle with a period and this arm's shape.
fn core_states<const N: usize, const D: usize>(
    log: &Logged_,
) -> Result<Vec<&ServoState>, ReplayError> {
    let mut states: Vec<&ServoState> = log
        .states
        .iter()
        .filter(|s| s.mode != ServoMode::Off as u8)
        .collect();
    states.sort_by_key(|s| s.seq);
    let first = states.first().ok_or(ReplayError::NoStates)?;
    if first.seq != 0 {
        return Err(ReplayError::LateStart(first.seq));
    }
    if first.period_ns == 0 {
        return Err(ReplayError::NoPeriod);
    }
    if first.dof as usize != N || first.task_dim as usize != D {
        return Err(ReplayError::Shape {
            dof: first.dof,
            task_dim: first.task_dim,
            n: N,
            d: D,
        });
    }
    Ok(states)
}

/// The cycle's readings: from the plant (closed loop), else as logged (or
/// the I/O fault the cycle logged).
fn read_sensors<'p, const N: usize, const D: usize>(
    s: &ServoState,
    cycle: &Cycle,
    plant: Option<&mut (dyn RobotIo<N, D> + 'p)>,
) -> Result<Result<Sensors<N, D>, mbfc_io::IoFault>, ReplayError> {
    Ok(match (s.io_fault, plant) {
        (_, Some(io)) => io.read(cycle).map(|r| r.widen()),
        // As logged: the robot I/O read f32s, which the log's floats hold whole.
        (0, None) => Ok(Sensors {
            sampled_ns: cycle.now_ns,
            q: mbfc_control::SVector::from_fn(|i, _| s.q[i]),
            qd: mbfc_control::SVector::from_fn(|i, _| s.qd[i]),
            fe: mbfc_control::SVector::from_fn(|i, _| s.fe[i]),
            energy_j: s.energy_j,
        }),
        (code, None) => {
            Err(io_fault_from_code(code).ok_or(ReplayError::IoFaultCode { seq: s.seq, code })?)
        }
    })
}

/// The ForceCommand the servo received in cycle `s`, from the log.
fn received_command(log: &Logged_, s: &ServoState) -> Result<ForceCommand, ReplayError> {
    log.commands
        .get(&(s.rx_cmd_stream, s.rx_cmd_seq))
        .copied()
        .ok_or(ReplayError::MissingCommand {
            seq: s.seq,
            cmd_seq: s.rx_cmd_seq,
            stream: s.rx_cmd_stream,
        })
}

/// The ModeCommands the servo handled in cycle `s` (the last one is
/// `s.mode_cmd_seq`), searched from `*mode_pos`, which moves past them.
fn handled_modes<'a>(
    log: &'a Logged_,
    s: &ServoState,
    mode_pos: &mut usize,
) -> Result<&'a [ModeCommand], ReplayError> {
    let n = input::mode_commands(s.inputs) as usize;
    if n == 0 {
        return Ok(&[]);
    }
    let at = log.modes[*mode_pos..]
        .iter()
        .position(|m| m.seq == s.mode_cmd_seq)
        .map(|p| p + *mode_pos)
        .filter(|p| p + 1 >= n)
        .ok_or(ReplayError::MissingMode {
            seq: s.seq,
            mode_seq: s.mode_cmd_seq,
        })?;
    *mode_pos = at + 1;
    Ok(&log.modes[at + 1 - n..=at])
}

/// The core's state with what the loop, not the core, sets, as logged.
fn with_loop_fields(mut st: ServoState, s: &ServoState, closed: bool) -> ServoState {
    st.seq = s.seq;
    st.t_ns = s.t_ns;
    st.lateness_ns = s.lateness_ns;
    st.compute_ns = s.compute_ns;
    st.skipped_periods = s.skipped_periods;
    st.flags |= s.flags & flag::SIMULATED;
    st.rx_cmd_stream = s.rx_cmd_stream;
    st.rx_cmd_seq = s.rx_cmd_seq;
    st.mode_cmd_seq = s.mode_cmd_seq;
    st.inputs = s.inputs;
    st.io_fault = s.io_fault;
    if !closed {
        // The readings themselves are inputs; energy_j is passed through.
        st.energy_j = s.energy_j;
    }
    st
}

/// The first field of `replayed` that differs from `logged` as the log
/// keeps it.
fn compare<const N: usize, const D: usize>(
    logged: &ServoState,
    replayed: &ServoState,
    floats: FloatWidth,
    closed: bool,
) -> Option<Difference> {
    let diff = |field: String, l: String, r: String| {
        Some(Difference {
            seq: logged.seq,
            t_s: 0.0,
            field,
            logged: l,
            replayed: r,
        })
    };
    macro_rules! ints {
        ($($f:ident),*) => {$(
            if logged.$f != replayed.$f {
                return diff(stringify!($f).to_string(), logged.$f.to_string(), replayed.$f.to_string());
            }
        )*};
    }
    ints!(
        mode,
        controller,
        faults,
        flags,
        dof,
        task_dim,
        cmd_seq,
        commands_rejected,
        commands_stale,
        commands_out_of_stream,
        energy_claims_refused,
        period_ns,
        core_start_ns
    );
    let as_logged = |v: f64| match floats {
        FloatWidth::F32 => (v as f32) as f64,
        FloatWidth::F64 => v,
    };
    let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
    // In the order they are checked; a name is made only for a difference.
    let mut arrays: [(&str, &[f64], &[f64], usize); 9] = [
        ("q", &logged.q, &replayed.q, N),
        ("qd", &logged.qd, &replayed.qd, N),
        ("tau", &logged.tau, &replayed.tau, N),
        ("qm_dot", &logged.qm_dot, &replayed.qm_dot, N),
        ("fd", &logged.fd, &replayed.fd, D),
        ("x", &logged.x, &replayed.x, D),
        ("xd", &logged.xd, &replayed.xd, D),
        (
            "coupling_force",
            &logged.coupling_force,
            &replayed.coupling_force,
            D,
        ),
        ("fe", &logged.fe, &replayed.fe, D),
    ];
    if !closed {
        // Open loop the readings are the log's: inputs, not outputs.
        arrays[0].3 = 0;
        arrays[1].3 = 0;
    }
    let scalars: [(&str, f64, f64, bool); 7] = [
        ("energy_j", logged.energy_j, replayed.energy_j, closed),
        ("cmd_age_ms", logged.cmd_age_ms, replayed.cmd_age_ms, true),
        (
            "coupling_drift_m",
            logged.coupling_drift_m,
            replayed.coupling_drift_m,
            true,
        ),
        ("port_e_in", logged.port_e_in, replayed.port_e_in, true),
        ("port_e_out", logged.port_e_out, replayed.port_e_out, true),
        (
            "port_e_diss",
            logged.port_e_diss,
            replayed.port_e_diss,
            true,
        ),
        (
            "port_peer_e_in",
            logged.port_peer_e_in,
            replayed.port_peer_e_in,
            true,
        ),
    ];
    let check = |name: String, l: f64, r: f64| {
        let r_as_logged = as_logged(r);
        (!same(l, r_as_logged)).then(|| Difference {
            seq: logged.seq,
            t_s: 0.0,
            field: name,
            logged: format!("{l:e} ({:#018x})", l.to_bits()),
            replayed: format!("{r_as_logged:e} ({:#018x})", r_as_logged.to_bits()),
        })
    };
    for (name, l, r, used) in scalars {
        if used && !same(l, as_logged(r)) {
            return check(name.to_string(), l, r);
        }
    }
    for (name, l, r, n) in arrays {
        for i in 0..n {
            if !same(l[i], as_logged(r[i])) {
                return check(format!("{name}[{i}]"), l[i], r[i]);
            }
        }
    }
    None
}

/// The name of the logger's run metadata record.
const RUN_METADATA: &str = "mbfc";

/// The logged and the replayed states in one MCAP, the log's schema for both,
/// in time order with the log's Unix log times (Foxglove shows dates, and
/// plays the two series side by side).
fn write_what_if(
    path: &Path,
    log: &Logged_,
    replayed: &[ServoState],
    floats: FloatWidth,
) -> Result<(), WhatIfError> {
    let file = std::fs::File::create(path)?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(std::io::BufWriter::new(file))?;
    let schema = mbfc_logformat::schema::<ServoState>(floats);
    let sid = w.add_schema(
        &schema.name,
        mbfc_logformat::schema::SCHEMA_ENCODING,
        &schema.data,
    )?;
    let logged_ch = w.add_channel(
        sid,
        proto::SERVO_STATE.log_topic,
        mbfc_logformat::schema::MESSAGE_ENCODING,
        &BTreeMap::new(),
    )?;
    let replayed_ch = w.add_channel(
        sid,
        "/replay/servo/state",
        mbfc_logformat::schema::MESSAGE_ENCODING,
        &BTreeMap::new(),
    )?;
    w.write_metadata(&mcap::records::Metadata {
        name: mbfc_logger::CONFIG_METADATA.to_string(),
        metadata: BTreeMap::from([(
            mbfc_logger::CONFIG_METADATA_KEY.to_string(),
            log.config_toml.clone(),
        )]),
    })?;
    if !log.run_metadata.is_empty() {
        w.write_metadata(&mcap::records::Metadata {
            name: RUN_METADATA.to_string(),
            metadata: log.run_metadata.clone(),
        })?;
    }
    // A log written before its run record had the offset: monotonic times.
    let offset_ns: i128 = log
        .run_metadata
        .get("realtime_minus_monotonic_ns")
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let log_time = |t_ns: u64| (t_ns as i128 + offset_ns).clamp(0, u64::MAX as i128) as u64;
    // The commands too, so the file is a log that replays on its own.
    let channel_of = |w: &mut mcap::Writer<_>, schema: mbfc_logformat::Schema, topic: &str| {
        let id = w.add_schema(
            &schema.name,
            mbfc_logformat::schema::SCHEMA_ENCODING,
            &schema.data,
        )?;
        w.add_channel(
            id,
            topic,
            mbfc_logformat::schema::MESSAGE_ENCODING,
            &BTreeMap::new(),
        )
        .map_err(WhatIfError::from)
    };
    let force_ch = channel_of(
        &mut w,
        mbfc_logformat::schema::<ForceCommand>(floats),
        proto::FORCE_COMMAND.log_topic,
    )?;
    let mode_ch = channel_of(
        &mut w,
        mbfc_logformat::schema::<ModeCommand>(floats),
        proto::MODE_COMMAND.log_topic,
    )?;
    let mut enc = mbfc_logformat::Encoder::new(floats);
    fn put<T: Logged + proto::Sequenced>(
        w: &mut mcap::Writer<std::io::BufWriter<std::fs::File>>,
        enc: &mut mbfc_logformat::Encoder,
        ch: u16,
        m: &T,
        log_time: u64,
    ) -> Result<(), WhatIfError> {
        let bytes = mbfc_logformat::encode(enc, m)?;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: m.seq() as u32,
                log_time,
                publish_time: log_time,
            },
            bytes,
        )
        .map_err(WhatIfError::from)
    }
    enum Out<'a> {
        Logged(&'a ServoState),
        Replayed(&'a ServoState),
        Force(&'a ForceCommand),
        Mode(&'a ModeCommand),
    }
    // Every message in the order of its time (the sort is stable: a logged
    // state before its replayed twin).
    let mut out: Vec<(u64, Out)> = Vec::with_capacity(
        log.states.len() + replayed.len() + log.commands.len() + log.modes.len(),
    );
    out.extend(log.states.iter().map(|s| (s.t_ns, Out::Logged(s))));
    out.extend(replayed.iter().map(|s| (s.t_ns, Out::Replayed(s))));
    out.extend(log.commands.values().map(|c| (c.t_ns, Out::Force(c))));
    out.extend(log.modes.iter().map(|m| (m.t_ns, Out::Mode(m))));
    out.sort_by_key(|(t, o)| {
        let within = match o {
            Out::Logged(s) | Out::Replayed(s) => s.seq,
            Out::Force(c) => c.seq,
            Out::Mode(m) => m.seq,
        };
        (*t, within)
    });
    for (t, o) in out {
        let at = log_time(t);
        match o {
            Out::Logged(s) => put(&mut w, &mut enc, logged_ch, s, at)?,
            Out::Replayed(s) => put(&mut w, &mut enc, replayed_ch, s, at)?,
            Out::Force(c) => put(&mut w, &mut enc, force_ch, c, at)?,
            Out::Mode(m) => put(&mut w, &mut enc, mode_ch, m, at)?,
        }
    }
    w.finish()?;
    Ok(())
}
