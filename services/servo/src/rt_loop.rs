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
use mbfc_rt::{PeriodicTimer, RtReport, Stops, Tick, TimingWriter, now_ns};
use std::sync::atomic::Ordering;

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
    let cfg = proto::ipc_config(domain)?;
    let node = proto::create_node(&cfg, proto::node::SERVO)?;
    Ok(Ports {
        state: proto::publisher(&node, &proto::SERVO_STATE)?,
        notifier: proto::servo_event_notifier(&node)?,
        // The newest command wins; every mode command counts, in order.
        force: proto::subscriber(&node, &proto::FORCE_COMMAND, Newest)?,
        mode: proto::subscriber(&node, &proto::MODE_COMMAND, Every)?,
        status: proto::subscriber(&node, &proto::SUPERVISOR_STATUS, Newest)?,
        _node: node,
    })
}

/// The allocation and page-fault counters of the real-time thread at one instant.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    allocations: u64,
    pool: u64,
    minor: u64,
    major: u64,
}

impl Counts {
    #[inline]
    fn now() -> Counts {
        Counts {
            allocations: watched_allocations(),
            pool: pool_allocations(),
            minor: thread_minor_faults(),
            major: thread_major_faults(),
        }
    }

    /// What the thread took since `self` (the end of warm-up), into `out`.
    fn since(self, out: &mut RtOutcome) {
        out.allocations_after_start = watched_allocations() - self.allocations;
        out.pool_allocations_after_start = pool_allocations() - self.pool;
        out.minor_faults_after_start = thread_minor_faults() - self.minor;
        out.major_faults_after_start = thread_major_faults() - self.major;
    }
}

/// What the ports brought the core this cycle.
#[derive(Debug, Clone, Copy, Default)]
struct Received {
    /// The newest force command (the ones it overtook are counted, not used).
    newest: Option<ForceCommand>,
    /// Mode commands handled, in order.
    mode_commands: u32,
    /// [`proto::input`]'s bits of what else reached the core (the
    /// heartbeat, a lost parent).
    inputs: u32,
}

/// The loop's own state across cycles (beside the core's).
struct Cycles {
    seq: u64,
    at_warmup: Counts,
    parent_lost_at: Option<u64>,
    /// The newest mode command's seq (the log's link to it).
    mode_cmd_seq: u64,
}

/// The thread's ports, its right to the real-time pool, and its real-time
/// setup (after the ports exist, so their shared memory is locked and
/// faulted in too).
fn set_up(settings: &ServoSettings) -> Result<(Ports, WatchedThread, RtReport), ServoError> {
    let ports = open_ports(&settings.domain)?;
    // Small allocations iceoryx2 makes per loan come from here once watched
    // (see mbfc_rt::alloc), for this thread alone.
    mbfc_rt::alloc::reserve_rt_pool();
    let watched = WatchedThread::claim()?;
    let report = mbfc_rt::setup::apply_to_current_thread(&settings.rt)?;
    Ok((ports, watched, report))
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
    let (ports, watched, report) = set_up(settings)?;
    // Last, right before the first cycle: enabled drives watch their SYNC,
    // and the set-up takes tens of milliseconds.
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
    let mut cycles = Cycles {
        seq: 0,
        at_warmup: Counts::default(),
        parent_lost_at: None,
        mode_cmd_seq: 0,
    };

    loop {
        late_wakeups.before_wait(timer.next_deadline_ns());
        let tick = timer.wait();
        let now = tick.woke_ns;
        // The periods that passed since the previous cycle, skipped ones included.
        let cycle = Cycle {
            now_ns: now,
            period_ns: (1 + tick.skipped) * period_ns,
        };
        if stops.stop_requested() || end_ns.is_some_and(|e| now >= e) {
            break;
        }
        // The safe stop for a lost parent is over: torque off below.
        if cycles
            .parent_lost_at
            .is_some_and(|at| now.saturating_sub(at) >= core.safe_stop_ns())
        {
            break;
        }
        if cycles.seq == WARMUP_CYCLES {
            cycles.at_warmup = Counts::now();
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
        let parent_lost = cycles.parent_lost_at.is_none() && stops.parent_lost();
        if parent_lost {
            cycles.parent_lost_at = Some(now);
            core.on_parent_lost(now, &mut events);
        }

        let sensors = io.read(&cycle).map(|r| r.widen());
        if let Ok(s) = &sensors {
            out.sample_lag.record(now, s.sampled_ns);
        }
        let mut received = receive(&ports, &mut core, now, &mut events, &mut out, &mut cycles);
        if parent_lost {
            received.inputs |= proto::input::PARENT_LOST;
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

        let stamp = Stamp {
            seq: cycles.seq,
            skipped_before: timing.skipped_periods(),
            simulated,
            mode_cmd_seq: cycles.mode_cmd_seq,
            io_fault,
        };
        stamp.apply(&mut decided.state, &tick, &received);
        publish(&ports, decided.state, &mut out);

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
        cycles.seq += 1;
        if cycles.seq.is_multiple_of(WINDOW_CYCLES) {
            let _ = timing.publish_window();
        }
    }
    drop(watched);
    if cycles.seq > WARMUP_CYCLES {
        cycles.at_warmup.since(&mut out);
    }
    shut_down(&mut io, &ports, &core, cycles.seq, &mut out);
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

/// What the loop adds to the core's state: its place in the run, its
/// timing, and what reached the core (for the log and `mbfc replay`).
struct Stamp {
    seq: u64,
    /// Periods skipped before this cycle.
    skipped_before: u64,
    simulated: bool,
    mode_cmd_seq: u64,
    io_fault: u32,
}

impl Stamp {
    #[inline]
    fn apply(&self, state: &mut ServoState, tick: &Tick, received: &Received) {
        let now = tick.woke_ns;
        state.seq = self.seq;
        state.t_ns = now;
        state.lateness_ns = tick.lateness_ns;
        state.skipped_periods = self.skipped_before + tick.skipped;
        if self.simulated {
            state.flags |= proto::flag::SIMULATED;
        }
        if let Some(cmd) = &received.newest {
            state.rx_cmd_stream = cmd.stream;
            state.rx_cmd_seq = cmd.seq;
        }
        state.mode_cmd_seq = self.mode_cmd_seq;
        state.inputs = proto::input::with_mode_commands(received.inputs, received.mode_commands);
        state.io_fault = self.io_fault;
        state.compute_ns = now_ns().saturating_sub(now);
    }
}

/// Everything queued for the core: the newest force command, every mode
/// command in order, the supervisor's heartbeat. Receive errors are counted.
#[inline]
fn receive<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize>(
    ports: &Ports,
    core: &mut ServoCore<A, N, D>,
    now: u64,
    events: &mut impl FnMut(ServoEvent),
    out: &mut RtOutcome,
    cycles: &mut Cycles,
) -> Received {
    let mut received = Received::default();
    // Newest command wins; the ones it overtook are counted, not used.
    loop {
        match ports.force.receive() {
            Ok(Some(sample)) => {
                if received.newest.is_some() {
                    out.commands_skipped += 1;
                }
                received.newest = Some(*sample);
            }
            Ok(None) => break,
            Err(_) => {
                out.receive_errors += 1;
                break;
            }
        }
    }
    if let Some(cmd) = &received.newest {
        core.on_force_command(cmd, now, events);
    }
    loop {
        match ports.mode.receive() {
            // Every mode command counts, in order.
            Ok(Some(sample)) => {
                core.on_mode_command(&sample, now, events);
                received.mode_commands += 1;
                cycles.mode_cmd_seq = sample.seq;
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
                received.inputs |= proto::input::HEARTBEAT;
            }
            Ok(None) => break,
            Err(_) => {
                out.receive_errors += 1;
                break;
            }
        }
    }
    received
}

/// The cycle's state to its subscribers, and the event that wakes them.
#[inline]
fn publish(ports: &Ports, state: ServoState, out: &mut RtOutcome) {
    match ports.state.loan_uninit() {
        Ok(sample) => {
            if sample.write_payload(state).send().is_err() {
                out.publish_errors += 1;
            }
        }
        Err(_) => out.publish_errors += 1,
    }
    if ports.notifier.notify().is_err() {
        out.publish_errors += 1;
    }
}

/// Shutdown: torque off, and tell subscribers the servo is off.
fn shut_down<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize, Io: RobotIo<N, D>>(
    io: &mut Io,
    ports: &Ports,
    core: &ServoCore<A, N, D>,
    seq: u64,
    out: &mut RtOutcome,
) {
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
}
