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
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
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
            core: CoreSettings::from_config(c),
        }
    }
}

pub fn main(args: SupervisorArgs) -> ExitCode {
    let settings = match mbfc_config::cli::load_config(&args.config) {
        Ok(c) => SupervisorSettings::from_config(&c),
        Err(code) => return code,
    };
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    match run(&settings, args.tui, &stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mbfc supervisor: {e}");
            ExitCode::from(1)
        }
    }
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

fn open(domain: &str) -> Result<(iceoryx2::config::Config, Ports), String> {
    use proto::Reading::{Every, Newest};
    let e = |e: proto::ProtocolError| e.to_string();
    let cfg = proto::ipc_config(domain).map_err(e)?;
    let node = proto::create_node(&cfg, proto::node::SUPERVISOR).map_err(e)?;
    let ports = Ports {
        // Every state feeds the passivity observer and the limits.
        states: proto::subscriber(&node, &proto::SERVO_STATE, Every).map_err(e)?,
        forces: proto::subscriber(&node, &proto::FORCE_COMMAND, Every).map_err(e)?,
        operator: proto::subscriber(&node, &proto::OPERATOR_COMMAND, Every).map_err(e)?,
        timing: proto::subscriber(&node, &proto::SERVO_TIMING, Newest).map_err(e)?,
        link: proto::subscriber(&node, &proto::LINK_STATUS, Newest).map_err(e)?,
        listener: proto::servo_event_listener(&node).map_err(e)?,
        status: proto::publisher(&node, &proto::SUPERVISOR_STATUS).map_err(e)?,
        mode: proto::publisher(&node, &proto::MODE_COMMAND).map_err(e)?,
        node,
    };
    Ok((cfg, ports))
}

/// What the dashboard and the status line show.
#[derive(Debug, Clone, Default)]
pub struct View {
    pub fd: Vec<f64>,
    pub fe: Vec<f64>,
    pub timing: Option<TimingReport>,
    /// The bridge's view of the link to the other site (two sites only).
    pub link: Option<LinkStatus>,
}

pub fn run(settings: &SupervisorSettings, tui: bool, stop: &AtomicBool) -> Result<(), String> {
    if let Some(cpu) = settings.cpu {
        mbfc_rt::setup::pin_current_thread(cpu);
    }
    if let Some(priority) = settings.priority
        && let Err(e) = mbfc_rt::setup::set_fifo_priority(priority)
    {
        eprintln!("mbfc supervisor: warning: {e}; running at normal scheduling");
    }
    let (ipc_cfg, ports) = open(&settings.domain)?;
    let mut core = SupervisorCore::new(&settings.core);
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create a WaitSet: {e:?}"))?;
    let servo_guard = waitset
        .attach_deadline(&ports.listener, settings.servo_lost)
        .map_err(|e| format!("cannot attach the servo event: {e:?}"))?;
    let tick_guard = waitset
        .attach_interval(settings.status_interval)
        .map_err(|e| format!("cannot attach the status interval: {e:?}"))?;

    let mut dashboard = if tui {
        Some(tui::Dashboard::start().map_err(|e| format!("cannot start the TUI: {e}"))?)
    } else {
        None
    };
    let mut view = View::default();
    let mut status_seq = 0u64;
    let mut mode_seq = 0u64;
    let mut last_line = 0u64;
    let mut last_cleanup = 0u64;
    let mut last_logger_check = 0u64;
    let mut last_draw = 0u64;
    let mut quit = false;

    let send = |ports: &Ports, actions: Vec<Action>, seq: &mut u64| {
        for a in actions {
            *seq += 1;
            let cmd = ModeCommand {
                seq: *seq,
                t_ns: mbfc_rt::now_ns(),
                request: a.request as u8,
                controller: a.controller,
            };
            let _ = ports.mode.send_copy(cmd);
        }
    };

    while !stop.load(Ordering::Relaxed) && !quit {
        let mut servo_event = false;
        let mut servo_missed = false;
        let mut tick = false;
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&servo_guard) {
                    servo_event = true;
                } else if id.has_missed_deadline(&servo_guard) {
                    servo_missed = true;
                } else if id.has_event_from(&tick_guard) {
                    tick = true;
                }
                CallbackProgression::Continue
            },
            Duration::from_millis(20),
        );
        if let Err(e) = result {
            return Err(format!("WaitSet failed: {e:?}"));
        }
        let now = mbfc_rt::now_ns();
        if servo_event {
            let _ = ports.listener.try_wait(|_| {});
        }
        // Drain every queue each wake-up, whatever woke us.
        while let Ok(Some(s)) = ports.states.receive() {
            let st = *s;
            let actions = core.on_servo_state(&st, now);
            send(&ports, actions, &mut mode_seq);
            if view.fd.len() >= 2000 {
                view.fd.drain(..1000);
                view.fe.drain(..1000);
            }
            if st.seq % 20 == 0 {
                view.fd.push(-st.fd[0]);
                view.fe.push(-st.fe[0]);
            }
        }
        let mut forces = 0;
        while let Ok(Some(_)) = ports.forces.receive() {
            forces += 1;
        }
        if forces > 0 {
            core.on_force_command(now);
        }
        while let Ok(Some(t)) = ports.timing.receive() {
            view.timing = Some(*t);
        }
        while let Ok(Some(l)) = ports.link.receive() {
            view.link = Some(*l);
        }
        if servo_missed {
            core.on_servo_deadline_missed();
        }
        while let Ok(Some(cmd)) = ports.operator.receive() {
            let actions = core.on_operator(&cmd, now);
            send(&ports, actions, &mut mode_seq);
        }
        let actions = core.tick(now);
        send(&ports, actions, &mut mode_seq);
        if tick || servo_missed || servo_event {
            status_seq += 1;
            let _ = ports.status.send_copy(core.status(status_seq, now));
        }

        // Slow work, never more than once a second: node scans and cleanup cost milliseconds.
        if now.saturating_sub(last_logger_check) > 1_000_000_000 {
            last_logger_check = now;
            core.set_logger_alive(proto::live_node_exists(&ipc_cfg, proto::node::LOGGER));
        }
        if now.saturating_sub(last_cleanup) > settings.cleanup_interval.as_nanos() as u64 {
            last_cleanup = now;
            let cleaned = proto::cleanup_dead_nodes(&ports.node);
            if cleaned > 0 && dashboard.is_none() {
                eprintln!("mbfc supervisor: cleaned up {cleaned} dead iceoryx2 node(s)");
            }
        }
        let (transitions, dropped) = core.take_transitions();
        if dropped > 0 && dashboard.is_none() {
            println!("mbfc supervisor: {dropped} transitions not logged (too many at once)");
        }
        for t in transitions {
            if dashboard.is_none() {
                println!(
                    "mbfc supervisor: {} -> {}: {}",
                    t.from.name(),
                    t.to.name(),
                    t.reason
                );
            }
        }
        if let Some(d) = dashboard.as_mut() {
            if now.saturating_sub(last_draw) > 100_000_000 {
                last_draw = now;
                match d.draw(&core, &view) {
                    Ok(Some(key)) => {
                        if key == tui::Key::Quit {
                            quit = true;
                        } else if let Some(request) = key.request() {
                            let cmd = OperatorCommand {
                                seq: 0,
                                t_ns: now,
                                request: request as u8,
                                controller: 0,
                            };
                            let actions = core.on_operator(&cmd, now);
                            send(&ports, actions, &mut mode_seq);
                        }
                    }
                    Ok(None) => {}
                    Err(e) => return Err(format!("TUI: {e}")),
                }
            }
        } else if now.saturating_sub(last_line) > 1_000_000_000 {
            last_line = now;
            println!("{}", status_line(&core, &view));
        }
    }
    drop(dashboard);
    Ok(())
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
    let (fd, fe) = core
        .last_state()
        .map_or((f64::NAN, f64::NAN), |s| (-s.fd[0], -s.fe[0]));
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
