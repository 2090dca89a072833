//! The supervisor process: owns the system state
//! (`Init → Standby → Enabled → Fault → SafeStop`, reset back to Standby),
//! watches every process, runs the two-port passivity observer and the
//! limits, commands the servo with ModeCommands and publishes
//! SupervisorStatus at ≥ 100 Hz — the servo's heartbeat. It also cleans up
//! what crashed processes left in shared memory.

pub mod core;
mod tui;

pub use crate::core::{Action, CoreSettings, Limits, SupervisorCore, Transition};

use iceoryx2::prelude::*;
use mbfc_config::Config;
use mbfc_protocol as proto;
use mbfc_protocol::{
    ForceCommand, LinkStatus, ModeCommand, OperatorCommand, ServoState, SupervisorStatus,
    TimingReport,
};
pub use mbfc_rt::Stops;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Clone, clap::Args)]
pub struct SupervisorArgs {
    #[command(flatten)]
    pub config: mbfc_config::cli::ConfigArgs,
    /// A live dashboard in the terminal (keys: e enable, d disable, s safe stop, r reset, q quit).
    #[arg(long)]
    pub tui: bool,
}

/// What the supervisor process uses of the configuration, built once at
/// the edge from the validated [`Config`].
#[derive(Debug, Clone, PartialEq)]
pub struct SupervisorSettings {
    /// The iceoryx2 domain.
    pub domain: String,
    /// The CPU of the soft-real-time processes.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of its loop (`rt.soft_priority`), if any.
    pub priority: Option<u8>,
    /// SupervisorStatus interval: the servo's heartbeat.
    pub status_interval: Duration,
    /// No ServoState event for this long: the servo is lost (an alarm).
    pub servo_lost: Duration,
    /// Dead iceoryx2 nodes are cleaned up this often.
    pub cleanup_interval: Duration,
    /// The wall's normal (out of it, unit, base frame): the dashboard and
    /// the status line show the forces pressing along its reverse, the
    /// paper's −x on the planar arm, −z on an arm pressing on a table.
    pub press_axis: [f64; 3],
    pub core: CoreSettings,
}

impl SupervisorSettings {
    pub fn from_config(c: &Config) -> Self {
        let s = &c.supervisor;
        SupervisorSettings {
            domain: c.ipc.domain.clone(),
            cpu: c.rt.other_cpu(),
            priority: c.rt.soft_rt_priority(),
            status_interval: Duration::from_secs_f64(1.0 / s.status_rate_hz),
            servo_lost: Duration::from_secs_f64(s.servo_lost_ms * 1e-3),
            cleanup_interval: Duration::from_secs_f64(s.cleanup_interval_s),
            press_axis: c.wall.normal,
            core: CoreSettings::from_config(c),
        }
    }
}

pub fn main(args: SupervisorArgs) -> ExitCode {
    let settings = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => SupervisorSettings::from_config(&c),
        Err(code) => return code,
    };
    let result = Stops::on_signals()
        .map_err(SupervisorError::from)
        .and_then(|stops| run(&settings, args.tui, &stops));
    mbfc_rt::lifecycle::exit("mbfc supervisor", result, 1)
}

/// Why the supervisor stopped before it was asked to.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// iceoryx2 refused a node, service or port.
    #[error(transparent)]
    Ipc(#[from] proto::ProtocolError),
    #[error("cannot create a WaitSet: {0}")]
    WaitSet(#[source] iceoryx2::waitset::WaitSetCreateError),
    #[error("cannot attach the {what}: {source}")]
    Attach {
        what: &'static str,
        #[source]
        source: iceoryx2::waitset::WaitSetAttachmentError,
    },
    #[error("WaitSet failed: {0}")]
    Wait(#[source] iceoryx2::waitset::WaitSetRunError),
    #[error("cannot start the TUI: {0}")]
    TuiStart(#[source] std::io::Error),
    #[error("TUI: {0}")]
    Tui(#[source] std::io::Error),
    #[error(transparent)]
    Lifecycle(#[from] mbfc_rt::lifecycle::LifecycleError),
}

struct Ports {
    node: Node<ipc::Service>,
    states: proto::Subscriber<ServoState>,
    forces: proto::Subscriber<ForceCommand>,
    operator: proto::Subscriber<OperatorCommand>,
    timing: proto::Subscriber<TimingReport>,
    link: proto::Subscriber<LinkStatus>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    status: proto::Publisher<SupervisorStatus>,
    mode: proto::Publisher<ModeCommand>,
}

fn open(domain: &str) -> Result<(iceoryx2::config::Config, Ports), proto::ProtocolError> {
    use proto::Reading::{Every, Newest};
    let cfg = proto::ipc_config(domain)?;
    let node = proto::create_node(&cfg, proto::node::SUPERVISOR)?;
    let ports = Ports {
        // Every state feeds the passivity observer and the limits.
        states: proto::subscriber(&node, &proto::SERVO_STATE, Every)?,
        forces: proto::subscriber(&node, &proto::FORCE_COMMAND, Every)?,
        operator: proto::subscriber(&node, &proto::OPERATOR_COMMAND, Every)?,
        timing: proto::subscriber(&node, &proto::SERVO_TIMING, Newest)?,
        link: proto::subscriber(&node, &proto::LINK_STATUS, Newest)?,
        listener: proto::servo_event_listener(&node)?,
        status: proto::publisher(&node, &proto::SUPERVISOR_STATUS)?,
        mode: proto::publisher(&node, &proto::MODE_COMMAND)?,
        node,
    };
    Ok((cfg, ports))
}

/// What the dashboard and the status line show.
#[derive(Debug, Clone, Default)]
pub struct View {
    /// Fd and Fe into the wall (along the reverse of `press_axis`), N.
    pub fd: Vec<f64>,
    pub fe: Vec<f64>,
    /// The wall's normal: see [`SupervisorSettings::press_axis`].
    pub press_axis: [f64; 3],
    pub timing: Option<TimingReport>,
    /// The bridge's view of the link to the other site (two sites only).
    pub link: Option<LinkStatus>,
}

/// What woke the supervisor.
#[derive(Debug, Clone, Copy, Default)]
struct Wake {
    servo_event: bool,
    servo_missed: bool,
    tick: bool,
}

/// Supervise until `stops` says so (or the dashboard's q): the state
/// machine fed by every message, the status published each interval.
pub fn run(settings: &SupervisorSettings, tui: bool, stops: &Stops) -> Result<(), SupervisorError> {
    mbfc_rt::lifecycle::soft_real_time("mbfc supervisor", settings.cpu, settings.priority);
    let (ipc_cfg, ports) = open(&settings.domain)?;
    let core = SupervisorCore::new(&settings.core);
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(SupervisorError::WaitSet)?;
    let attach = |what| move |source| SupervisorError::Attach { what, source };
    let servo_guard = waitset
        .attach_deadline(&ports.listener, settings.servo_lost)
        .map_err(attach("servo event"))?;
    let tick_guard = waitset
        .attach_interval(settings.status_interval)
        .map_err(attach("status interval"))?;
    let dashboard = if tui {
        Some(tui::Dashboard::start().map_err(SupervisorError::TuiStart)?)
    } else {
        None
    };
    let mut s = Supervision {
        settings,
        ipc_cfg: &ipc_cfg,
        ports: &ports,
        core,
        dashboard,
        view: View {
            press_axis: settings.press_axis,
            ..View::default()
        },
        status_seq: 0,
        mode_seq: 0,
        last_line: 0,
        last_cleanup: 0,
        last_logger_check: 0,
        last_draw: 0,
        quit: false,
    };
    while !stops.stop_requested() && !s.quit {
        let mut wake = Wake::default();
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&servo_guard) {
                        wake.servo_event = true;
                    } else if id.has_missed_deadline(&servo_guard) {
                        wake.servo_missed = true;
                    } else if id.has_event_from(&tick_guard) {
                        wake.tick = true;
                    }
                    CallbackProgression::Continue
                },
                Duration::from_millis(20),
            )
            .map_err(SupervisorError::Wait)?;
        let now = mbfc_rt::now_ns();
        s.on_wake(wake, now);
        s.slow_work(now);
        s.print_transitions();
        s.show(now)?;
    }
    Ok(())
}

/// The supervisor's loop: its core, its ports, what it shows.
struct Supervision<'a> {
    settings: &'a SupervisorSettings,
    ipc_cfg: &'a iceoryx2::config::Config,
    ports: &'a Ports,
    core: SupervisorCore,
    dashboard: Option<tui::Dashboard>,
    view: View,
    status_seq: u64,
    mode_seq: u64,
    last_line: u64,
    last_cleanup: u64,
    last_logger_check: u64,
    last_draw: u64,
    quit: bool,
}

impl Supervision<'_> {
    /// The core's actions, as ModeCommands to the servo.
    fn send(&mut self, actions: Vec<Action>) {
        for a in actions {
            self.mode_seq += 1;
            let cmd = ModeCommand {
                seq: self.mode_seq,
                t_ns: mbfc_rt::now_ns(),
                request: a.request as u8,
                controller: a.controller,
            };
            let _ = self.ports.mode.send_copy(cmd);
        }
    }

    /// Drain every queue, whatever woke us, into the core; the status when due.
    fn on_wake(&mut self, wake: Wake, now: u64) {
        let ports = self.ports;
        if wake.servo_event {
            let _ = ports.listener.try_wait(|_| {});
        }
        while let Ok(Some(s)) = ports.states.receive() {
            let st = *s;
            let actions = self.core.on_servo_state(&st, now);
            self.send(actions);
            let view = &mut self.view;
            if view.fd.len() >= 2000 {
                view.fd.drain(..1000);
                view.fe.drain(..1000);
            }
            if st.seq % 20 == 0 {
                view.fd.push(pressing(&st.fd, view.press_axis));
                view.fe.push(pressing(&st.fe, view.press_axis));
            }
        }
        let mut forces = 0;
        while let Ok(Some(_)) = ports.forces.receive() {
            forces += 1;
        }
        if forces > 0 {
            self.core.on_force_command(now);
        }
        while let Ok(Some(t)) = ports.timing.receive() {
            self.view.timing = Some(*t);
        }
        while let Ok(Some(l)) = ports.link.receive() {
            self.view.link = Some(*l);
        }
        if wake.servo_missed {
            self.core.on_servo_deadline_missed();
        }
        while let Ok(Some(cmd)) = ports.operator.receive() {
            let actions = self.core.on_operator(&cmd, now);
            self.send(actions);
        }
        let actions = self.core.tick(now);
        self.send(actions);
        if wake.tick || wake.servo_missed || wake.servo_event {
            self.status_seq += 1;
            let _ = ports
                .status
                .send_copy(self.core.status(self.status_seq, now));
        }
    }

    /// Slow work, never more than once a second: node scans and cleanup cost milliseconds.
    fn slow_work(&mut self, now: u64) {
        if now.saturating_sub(self.last_logger_check) > 1_000_000_000 {
            self.last_logger_check = now;
            self.core
                .set_logger_alive(proto::live_node_exists(self.ipc_cfg, proto::node::LOGGER));
        }
        if now.saturating_sub(self.last_cleanup) > self.settings.cleanup_interval.as_nanos() as u64
        {
            self.last_cleanup = now;
            let cleaned = proto::cleanup_dead_nodes(&self.ports.node);
            if cleaned > 0 && self.dashboard.is_none() {
                eprintln!("mbfc supervisor: cleaned up {cleaned} dead iceoryx2 node(s)");
            }
        }
    }

    /// Each state transition, one line (not under the dashboard).
    fn print_transitions(&mut self) {
        let (transitions, dropped) = self.core.take_transitions();
        if dropped > 0 && self.dashboard.is_none() {
            println!("mbfc supervisor: {dropped} transitions not logged (too many at once)");
        }
        for t in transitions {
            if self.dashboard.is_none() {
                println!(
                    "mbfc supervisor: {} -> {}: {}",
                    t.from.name(),
                    t.to.name(),
                    t.reason
                );
            }
        }
    }

    /// The dashboard (and its keys) every 100 ms, or a status line each second.
    fn show(&mut self, now: u64) -> Result<(), SupervisorError> {
        let Some(d) = self.dashboard.as_mut() else {
            if now.saturating_sub(self.last_line) > 1_000_000_000 {
                self.last_line = now;
                println!("{}", status_line(&self.core, &self.view));
            }
            return Ok(());
        };
        if now.saturating_sub(self.last_draw) <= 100_000_000 {
            return Ok(());
        }
        self.last_draw = now;
        match d
            .draw(&self.core, &self.view)
            .map_err(SupervisorError::Tui)?
        {
            Some(tui::Key::Quit) => self.quit = true,
            Some(key) => {
                if let Some(request) = key.request() {
                    let cmd = OperatorCommand {
                        seq: 0,
                        t_ns: now,
                        request: request as u8,
                        controller: 0,
                    };
                    let actions = self.core.on_operator(&cmd, now);
                    self.send(actions);
                }
            }
            None => {}
        }
        Ok(())
    }
}

/// A task force's component into the wall: −f·n over the task's axes
/// (a planar task's third is 0).
fn pressing(f: &[f64], normal: [f64; 3]) -> f64 {
    -f.iter().zip(normal).map(|(f, n)| f * n).sum::<f64>()
}

pub fn status_line(core: &SupervisorCore, view: &View) -> String {
    let yes = |b: bool| if b { "up" } else { "LOST" };
    let master = if core.master_alive() {
        "up"
    } else if core.master_seen() {
        "LOST"
    } else {
        "not seen"
    };
    let (fd, fe) = core.last_state().map_or((f64::NAN, f64::NAN), |s| {
        (
            pressing(&s.fd, view.press_axis),
            pressing(&s.fe, view.press_axis),
        )
    });
    let timing = view.timing.map_or(String::new(), |t| {
        format!(
            " | lateness p50 {:.0} p99 {:.0} p99.9 {:.0} µs, skipped {}",
            t.lateness.p50 as f64 / 1e3,
            t.lateness.p99 as f64 / 1e3,
            t.lateness.p999 as f64 / 1e3,
            t.skipped_periods
        )
    });
    let link = view
        .link
        .map_or(String::new(), |l| format!(" | {}", l.describe()));
    format!(
        "mbfc supervisor: {} ({}) | servo {} master {} logger {} | Fd {:.2} N Fe {:.2} N | passivity {:+.4} J{}{link}",
        core.state().name(),
        core.reason(),
        yes(core.servo_alive()),
        master,
        if core.logger_alive() { "up" } else { "down" },
        fd,
        fe,
        core.passivity_energy(),
        timing
    )
}
