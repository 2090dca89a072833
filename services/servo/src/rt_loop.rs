//! The real-time thread.

use crate::core::{ServoCore, ServoEvent};
use crate::housekeeping::SharedCounters;
use crate::settings::{CoreSettings, LateWakeupSettings, ServoSettings};
use crate::timing_json::RtOutcome;
use crate::{ServoError, ServoOptions};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use mbfc_control::ArmDynamics;
use mbfc_io::{Cycle, RobotIo};
use mbfc_protocol as proto;
use mbfc_protocol::{ForceCommand, ModeCommand, ServoMode, ServoState, SupervisorStatus};
use mbfc_rt::alloc::{
    WatchedThread, pool_allocations, thread_major_faults, thread_minor_faults, watched_allocations,
};
use mbfc_rt::ring::Producer;
use mbfc_rt::{PeriodicTimer, TimingWriter, now_ns};
use std::sync::atomic::{AtomicBool, Ordering};

/// `faults.servo_late_wakeup_at_s`: the thread oversleeps its deadline by
/// `faults.servo_late_wakeup_ms` once at each of these times, as a stalled
/// thread would. Off (nothing checked but an index) unless configured.
struct LateWakeups {
    /// Times since the start, ns, in order.
    at_ns: [u64; MAX_LATE_WAKEUPS],
    len: usize,
    next: usize,
    start_ns: u64,
    extra_ns: u64,
}

/// More late wake-ups than this in one run are ignored.
const MAX_LATE_WAKEUPS: usize = 64;

impl LateWakeups {
    fn new(f: &LateWakeupSettings, start_ns: u64) -> Self {
        let mut at_ns = [u64::MAX; MAX_LATE_WAKEUPS];
        let len = f.at_s.len().min(MAX_LATE_WAKEUPS);
        for (slot, t) in at_ns.iter_mut().zip(&f.at_s) {
            *slot = (t * 1e9) as u64;
        }
        at_ns[..len].sort_unstable();
        LateWakeups {
            at_ns,
            len,
            next: 0,
            start_ns,
            extra_ns: f.extra_ns,
        }
    }

    /// Before the timer's wait for `deadline_ns`: oversleep it if one is due.
    fn before_wait(&mut self, deadline_ns: u64) {
        if self.next < self.len
            && deadline_ns.saturating_sub(self.start_ns) >= self.at_ns[self.next]
        {
            self.next += 1;
            mbfc_rt::clock::sleep_until(deadline_ns + self.extra_ns);
        }
    }
}

/// A log event stamped with its cycle's time.
#[derive(Debug, Clone, Copy)]
pub struct LogRecord {
    pub t_ns: u64,
    pub event: ServoEvent,
}

/// Cycles run before the allocation and page-fault counters start: the first
/// sends and receives map shared memory and warm caches.
const WARMUP_CYCLES: u64 = 500;
/// Hand a timing window to housekeeping this often (cycles).
const WINDOW_CYCLES: u64 = 1000;

struct Ports {
    // Kept alive for the ports' lifetime.
    _node: Node<ipc::Service>,
    state: proto::Publisher<ServoState>,
    notifier: Notifier<ipc::Service>,
    force: proto::Subscriber<ForceCommand>,
    mode: proto::Subscriber<ModeCommand>,
    status: proto::Subscriber<SupervisorStatus>,
}

fn open_ports(domain: &str) -> Result<Ports, ServoError> {
    use proto::Reading::{Every, Newest};
    let ipc = |e: proto::ProtocolError| ServoError::Ipc(e.to_string());
    let cfg = proto::ipc_config(domain).map_err(ipc)?;
    let node = proto::create_node(&cfg, proto::node::SERVO).map_err(ipc)?;
    Ok(Ports {
        state: proto::publisher(&node, &proto::SERVO_STATE).map_err(ipc)?,
        notifier: proto::servo_event_notifier(&node).map_err(ipc)?,
        // The newest command wins; every mode command counts, in order.
        force: proto::subscriber(&node, &proto::FORCE_COMMAND, Newest).map_err(ipc)?,
        mode: proto::subscriber(&node, &proto::MODE_COMMAND, Every).map_err(ipc)?,
        status: proto::subscriber(&node, &proto::SUPERVISOR_STATUS, Newest).map_err(ipc)?,
        _node: node,
    })
}

/// What ends the loop: `stop` at once (SIGINT, SIGTERM), `parent_lost`
/// after a safe stop (SIGHUP).
pub struct Stops {
    pub stop: std::sync::Arc<AtomicBool>,
    pub parent_lost: std::sync::Arc<AtomicBool>,
}

#[allow(clippy::too_many_arguments)]
pub fn run<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize, Io: RobotIo<N, D>>(
    settings: &ServoSettings,
    core_settings: &CoreSettings<A, N, D>,
    options: &ServoOptions,
    open_io: impl FnOnce() -> Result<Io, ServoError>,
    mut timing: TimingWriter,
    mut log: Producer<LogRecord, 1024>,
    stops: &Stops,
    counters: &SharedCounters,
) -> Result<RtOutcome, ServoError> {
    let ports = open_ports(&settings.domain)?;
    // Small allocations iceoryx2 makes per loan come from here once watched
    // (see mbfc_rt::alloc), for this thread alone.
    mbfc_rt::alloc::reserve_rt_pool();
    let watched = WatchedThread::claim().map_err(|e| ServoError::Thread(e.to_string()))?;
    // After the ports exist, so their shared memory is locked and faulted in too.
    let report = mbfc_rt::setup::apply_to_current_thread(&settings.rt).map_err(ServoError::Rt)?;
    // Last, right before the first cycle: enabled drives watch their SYNC,
    // and the set-up above takes tens of milliseconds.
    let mut io = open_io()?;

    let period_ns = settings.period_ns;
    let mut timer = PeriodicTimer::new(period_ns);
    let start_ns = timer.next_deadline_ns();
    let end_ns = options.duration_s.map(|d| start_ns + (d * 1e9) as u64);
    let mut late_wakeups = LateWakeups::new(&settings.late_wakeups, start_ns);
    let mut core = ServoCore::new(core_settings, options.standalone, now_ns());
    // The backend follows the servo's mode (drives: reset and enable, torque off).
    let mut io_mode = core.mode();
    io.set_mode(io_mode);
    let mut out = RtOutcome {
        warmup_cycles: WARMUP_CYCLES,
        ..RtOutcome::default()
    };
    let simulated = io.simulated();
    let mut seq = 0u64;
    let mut allocations_at_start = 0;
    let mut pool_at_start = 0;
    let mut minor_at_start = 0;
    let mut major_at_start = 0;
    let mut parent_lost_at: Option<u64> = None;
    let mut mode_cmd_seq = 0u64;

    loop {
        late_wakeups.before_wait(timer.next_deadline_ns());
        let tick = timer.wait();
        let now = tick.woke_ns;
        // The periods that passed since the previous cycle, skipped ones included.
        let cycle = Cycle {
            now_ns: now,
            period_ns: (1 + tick.skipped) * period_ns,
        };
        if stops.stop.load(Ordering::Relaxed) || end_ns.is_some_and(|e| now >= e) {
            break;
        }
        // The safe stop for a lost parent is over: torque off below.
        if parent_lost_at.is_some_and(|at| now.saturating_sub(at) >= core.safe_stop_ns()) {
            break;
        }
        if seq == WARMUP_CYCLES {
            allocations_at_start = watched_allocations();
            pool_at_start = pool_allocations();
            minor_at_start = thread_minor_faults();
            major_at_start = thread_major_faults();
            watched.watch(true);
        }
        let mut events = |event| match event {
            // A flood of bad commands must not flood the ring (and crowd
            // out mode changes): housekeeping logs their count per second.
            ServoEvent::CommandRejected { seq, reason } => {
                counters.last_rejected_seq.store(seq, Ordering::Relaxed);
                counters
                    .last_rejected_reason
                    .store(reason as u8, Ordering::Relaxed);
            }
            event => {
                let _ = log.push(LogRecord { t_ns: now, event });
            }
        };

        // What reached the core this cycle besides the readings, for the
        // log (`mbfc replay` steps a core over them).
        let mut inputs = 0u32;
        if parent_lost_at.is_none() && stops.parent_lost.load(Ordering::Relaxed) {
            parent_lost_at = Some(now);
            core.on_parent_lost(now, &mut events);
            inputs |= proto::input::PARENT_LOST;
        }

        let sensors = io.read(&cycle);
        if let Ok(s) = &sensors {
            out.sample_lag.record(now, s.sampled_ns);
        }

        // Newest command wins; the ones it overtook are counted, not used.
        let mut newest: Option<ForceCommand> = None;
        loop {
            match ports.force.receive() {
                Ok(Some(sample)) => {
                    if newest.is_some() {
                        out.commands_skipped += 1;
                    }
                    newest = Some(*sample);
                }
                Ok(None) => break,
                Err(_) => {
                    out.receive_errors += 1;
                    break;
                }
            }
        }
        if let Some(cmd) = &newest {
            core.on_force_command(cmd, now, &mut events);
        }
        let mut mode_commands = 0u32;
        loop {
            match ports.mode.receive() {
                // Every mode command counts, in order.
                Ok(Some(sample)) => {
                    core.on_mode_command(&sample, now, &mut events);
                    mode_commands += 1;
                    mode_cmd_seq = sample.seq;
                }
                Ok(None) => break,
                Err(_) => {
                    out.receive_errors += 1;
                    break;
                }
            }
        }
        loop {
            match ports.status.receive() {
                Ok(Some(sample)) => {
                    core.on_heartbeat(&sample, now);
                    inputs |= proto::input::HEARTBEAT;
                }
                Ok(None) => break,
                Err(_) => {
                    out.receive_errors += 1;
                    break;
                }
            }
        }

        let io_fault = match &sensors {
            Ok(_) => 0,
            Err(e) => crate::core::io_fault_code(e),
        };
        let mut decided = core.step(&cycle, sensors, &mut events);
        if core.mode() != io_mode {
            io_mode = core.mode();
            io.set_mode(io_mode);
        }
        let write = io.write(&cycle, &decided.actuation);
        if let Err(e) = write {
            events(ServoEvent::IoFault(e));
        }

        let state = &mut decided.state;
        state.seq = seq;
        state.t_ns = now;
        state.lateness_ns = tick.lateness_ns;
        state.skipped_periods = timing.skipped_periods() + tick.skipped;
        if simulated {
            state.flags |= proto::flag::SIMULATED;
        }
        if let Some(cmd) = &newest {
            state.rx_cmd_stream = cmd.stream;
            state.rx_cmd_seq = cmd.seq;
        }
        state.mode_cmd_seq = mode_cmd_seq;
        state.inputs = proto::input::with_mode_commands(inputs, mode_commands);
        state.io_fault = io_fault;
        state.compute_ns = now_ns().saturating_sub(now);
        match ports.state.loan_uninit() {
            Ok(sample) => {
                if sample.write_payload(decided.state).send().is_err() {
                    out.publish_errors += 1;
                }
            }
            Err(_) => out.publish_errors += 1,
        }
        if ports.notifier.notify().is_err() {
            out.publish_errors += 1;
        }

        counters
            .rejected
            .store(core.commands_rejected(), Ordering::Relaxed);
        counters
            .stale
            .store(core.commands_stale(), Ordering::Relaxed);
        let done = now_ns();
        timing.record(&tick, done.saturating_sub(now));
        if done > timer.next_deadline_ns() {
            timing.record_overrun();
        }
        seq += 1;
        if seq.is_multiple_of(WINDOW_CYCLES) {
            let _ = timing.publish_window();
        }
    }
    drop(watched);
    if seq > WARMUP_CYCLES {
        out.allocations_after_start = watched_allocations() - allocations_at_start;
        out.pool_allocations_after_start = pool_allocations() - pool_at_start;
        out.minor_faults_after_start = thread_minor_faults() - minor_at_start;
        out.major_faults_after_start = thread_major_faults() - major_at_start;
    }

    // Shutdown: torque off, and tell subscribers the servo is off.
    io.torque_off();
    out.foreign_datagrams = io.foreign_datagrams();
    let mut last = ServoState {
        seq,
        t_ns: now_ns(),
        mode: ServoMode::Off as u8,
        faults: core.faults(),
        ..ServoState::default()
    };
    last.commands_rejected = core.commands_rejected();
    last.commands_stale = core.commands_stale();
    last.commands_out_of_stream = core.commands_out_of_stream();
    last.energy_claims_refused = core.energy_claims_refused();
    if let Ok(sample) = ports.state.loan_uninit() {
        let _ = sample.write_payload(last).send();
    }
    let _ = ports.notifier.notify();
    timing.flush(std::time::Duration::from_secs(2));

    out.rt = Some(report);
    out.commands_rejected = core.commands_rejected();
    out.commands_stale = core.commands_stale();
    out.final_mode = core.mode().name().to_string();
    out.faults = proto::fault::describe(core.faults())
        .map(String::from)
        .collect();
    Ok(out)
}
