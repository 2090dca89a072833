//! [`CanRobotIo`]: the servo's robot on CANopen drives, one per joint, on
//! one or more buses. See the [module docs](super).

use super::io_fault;
use super::joint::{Absorbed, Clock, JointState};
use super::sensor;
use super::trace::{TraceTap, TraceThread};
use super::transport::Transport;
use crate::{Actuation, Cycle, IoFault, Readings, RobotIo, Sensors};
use mbfc_can::cia402::{DriveState, Goal};
use mbfc_can::{CanFault, CanopenMaster, CycleResult, MAX_AXES, MonoTime};
use mbfc_protocol::ServoMode;
use nalgebra::SVector;

/// Faults held for the next reads (one is returned per read).
const PENDING: usize = 16;
/// Faults kept for the report at shutdown.
const FAULT_LOG: usize = 32;
/// A drive wanted in Operation enabled that is not, for this long, is a fault.
const ENABLE_GRACE_MS: u64 = 200;
/// After an operator reset, the drives get this long to leave Fault and
/// enable before every node is watched afresh.
pub(super) const RECOVERY_MS: u64 = 300;

/// Counters of a run (printed at shutdown).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanIoStats {
    /// Cycles run.
    pub cycles: u64,
    /// Axis-cycles without a fresh TPDO.
    pub stale_axis_cycles: u64,
    /// Sensor-cycles without a fresh TPDO.
    pub stale_sensor_cycles: u64,
    /// TPDOs that arrived after their cycle's deadline.
    pub late_tpdos: u64,
    /// Axis-cycles whose velocity was held rather than differenced across
    /// a missed or late TPDO.
    pub velocity_held: u64,
    /// CAN faults detected (each once).
    pub faults: u64,
    /// Faults that did not fit the pending queue.
    pub faults_dropped: u64,
    /// Rebooted nodes configured again in the cyclic exchange.
    pub reconfigured: u64,
}

/// What the drives are asked to do, from the servo's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Phase {
    /// Standby / Enabled: drives in Operation enabled.
    Run,
    /// Fault / SafeStop: drives still enabled for the damping phase, until
    /// this servo time (ns).
    Damping { until: u64 },
    /// After the damping phase, or at shutdown: drives disabled.
    Off,
    /// After an operator reset: fault reset and enable, until this servo
    /// time (ns).
    Recovering { until: u64 },
}

/// One bus: its master, its transport and the joints of its axes.
pub(super) struct Bus {
    pub master: CanopenMaster,
    pub bus: TraceTap<Transport>,
    pub trace: Option<TraceThread>,
    /// The joint of each axis.
    pub joints: [usize; MAX_AXES],
    pub n: usize,
    /// This cycle's feedback, between `read`'s two passes.
    pub res: Option<CycleResult>,
}

impl Bus {
    /// SYNC on this bus.
    pub fn send_sync(&mut self, now: MonoTime) {
        self.res = Some(self.master.send_sync(&mut self.bus, now));
    }

    /// This bus' TPDOs until `deadline`; its cycle's result.
    pub fn collect(&mut self, now: MonoTime, deadline: MonoTime) -> Option<CycleResult> {
        let mut r = self.res.take()?;
        self.master
            .collect_cycle(&mut self.bus, now, deadline, &mut r);
        Some(r)
    }

    /// The RPDOs of this bus' axes from the joint torques.
    pub fn end_cycle<const N: usize>(&mut self, tau: Option<&SVector<f64, N>>) -> Option<CanFault> {
        let mut torques = [0.0; MAX_AXES];
        if let Some(tau) = tau {
            for (a, t) in torques.iter_mut().enumerate().take(self.n) {
                *t = tau[self.joints[a]];
            }
        }
        self.master.end_cycle(&mut self.bus, &torques).fault
    }
}

/// The servo's robot on CANopen drives, N joints and a D-dimensional
/// force sensor. See the [module docs](super).
pub struct CanRobotIo<const N: usize, const D: usize> {
    pub(super) buses: Vec<Bus>,
    pub(super) simulated: bool,
    /// The nominal period, for the blocking phases outside the servo's cycles.
    pub(super) period_ns: u64,
    pub(super) wait_ns: u64,
    pub(super) velocity_feedback: bool,
    pub(super) safe_stop_ns: u64,
    pub(super) cycle: u64,
    /// The servo's time in whole periods: the sum of the cycles' periods.
    pub(super) servo_ns: u64,
    pub(super) joints: [JointState; N],
    pub(super) fe: SVector<f64, D>,
    pub(super) sync_ticked_drives: bool,
    pub(super) mode: ServoMode,
    pub(super) phase: Phase,
    pub(super) pending: [Option<IoFault>; PENDING],
    pub(super) pending_len: usize,
    pub(super) fault_log: [Option<(u64, CanFault)>; FAULT_LOG],
    pub(super) fault_log_len: usize,
    pub(super) stats: CanIoStats,
    /// Start-up and enable went through.
    pub(super) started: bool,
    pub(super) torqued_off: bool,
}

pub(super) fn ns_of_ms(ms: f64) -> u64 {
    (ms * 1e6).max(0.0) as u64
}

impl<const N: usize, const D: usize> CanRobotIo<N, D> {
    /// Fresh state around opened buses (nothing started yet).
    pub(super) fn around(buses: Vec<Bus>, s: &super::CanIoSettings, simulated: bool) -> Self {
        CanRobotIo {
            buses,
            simulated,
            period_ns: s.period_ns,
            wait_ns: s.tpdo_wait_ns,
            velocity_feedback: s.velocity_feedback,
            safe_stop_ns: s.safe_stop_ns,
            cycle: 0,
            servo_ns: 0,
            joints: [JointState::default(); N],
            fe: SVector::zeros(),
            sync_ticked_drives: s.sync_ticked_drives,
            mode: ServoMode::Standby,
            phase: Phase::Run,
            pending: [None; PENDING],
            pending_len: 0,
            fault_log: [None; FAULT_LOG],
            fault_log_len: 0,
            stats: CanIoStats::default(),
            started: false,
            torqued_off: false,
        }
    }

    /// One cycle's first half on every bus: SYNC on all of them, then the
    /// TPDOs of each until the deadline; the feedback taken in, the faults
    /// handed to `on_fault`.
    pub(super) fn exchange(
        &mut self,
        now: MonoTime,
        mut on_fault: impl FnMut(&mut Self, usize, &CanFault),
    ) -> bool {
        let deadline = now.add_nanos(self.wait_ns);
        for b in &mut self.buses {
            b.send_sync(now);
        }
        self.cycle += 1;
        self.stats.cycles += 1;
        let clock = Clock {
            servo_ns: self.servo_ns,
            cycle: self.cycle,
            period_ns: self.period_ns,
            sync_ticked: self.sync_ticked_drives,
            velocity_feedback: self.velocity_feedback,
        };
        let mut ready = true;
        for i in 0..self.buses.len() {
            let Some(r) = self.buses[i].collect(now, deadline) else {
                continue;
            };
            for f in r.faults.iter() {
                on_fault(self, i, f);
            }
            ready &= r.all_enabled() && r.all_fresh() && r.sensors().iter().all(|s| s.fresh);
            self.absorb(i, &r, &clock);
        }
        ready
    }

    /// Takes one bus' feedback of a cycle into the sensor values.
    fn absorb(&mut self, bus: usize, r: &CycleResult, clock: &Clock) {
        self.stats.late_tpdos += u64::from(r.late_tpdos);
        if r.reconfigured.is_some() {
            self.stats.reconfigured += 1;
        }
        let b = &self.buses[bus];
        for (a, fb) in r.axes().iter().enumerate().take(b.n) {
            match self.joints[b.joints[a]].absorb(fb, clock) {
                Absorbed::Stale => self.stats.stale_axis_cycles += 1,
                Absorbed::Held => self.stats.velocity_held += 1,
                Absorbed::Fresh => {}
            }
        }
        match r.sensors().first() {
            Some(s) if s.fresh => self.fe = sensor::decode_force::<D>(&s.data),
            Some(_) => self.stats.stale_sensor_cycles += 1,
            None => {}
        }
    }

    /// Every bus' second half: the RPDOs (`tau` or zero torque).
    pub(super) fn end_cycles(&mut self, tau: Option<&SVector<f64, N>>) -> Option<CanFault> {
        let mut first = None;
        for b in &mut self.buses {
            if let Some(f) = b.end_cycle(tau) {
                first.get_or_insert(f);
            }
        }
        first
    }

    /// A fault reset ends with the axis' goal Disabled: enable each such
    /// axis again once it is out of Fault.
    pub(super) fn enable_reset_axes(&mut self) {
        for b in &mut self.buses {
            for a in 0..b.n {
                if b.master.goal(a) == Some(Goal::Disabled)
                    && !self.joints[b.joints[a]].state.is_some_and(|s| s.is_fault())
                {
                    b.master.set_goal(a, Goal::Enabled);
                }
            }
        }
    }

    pub(super) fn each_master(&mut self, f: impl Fn(&mut CanopenMaster)) {
        for b in &mut self.buses {
            f(&mut b.master);
        }
    }

    fn push_fault(&mut self, f: CanFault) {
        self.stats.faults += 1;
        if self.fault_log_len < FAULT_LOG {
            self.fault_log[self.fault_log_len] = Some((self.cycle, f));
            self.fault_log_len += 1;
        }
        self.push_io_fault(io_fault(&f));
    }

    fn push_io_fault(&mut self, f: IoFault) {
        if self.pending[..self.pending_len].contains(&Some(f)) {
            return;
        }
        if self.pending_len < PENDING {
            self.pending[self.pending_len] = Some(f);
            self.pending_len += 1;
        } else {
            self.stats.faults_dropped += 1;
        }
    }

    fn pop_fault(&mut self) -> Option<IoFault> {
        if self.pending_len == 0 {
            return None;
        }
        let f = self.pending[0];
        self.pending.copy_within(1..self.pending_len, 0);
        self.pending_len -= 1;
        self.pending[self.pending_len] = None;
        f
    }

    /// The node of joint `j`'s drive.
    fn node_of(&self, j: usize) -> Option<u8> {
        self.buses.iter().find_map(|b| {
            (0..b.n)
                .find(|a| b.joints[*a] == j)
                .and_then(|a| b.master.node(a))
                .map(|n| n.get())
        })
    }

    /// The drive goals of this cycle from the phase; enable watchdog.
    fn supervise(&mut self, now: MonoTime) {
        match self.phase {
            Phase::Run => {
                for j in 0..N {
                    let s = &mut self.joints[j];
                    match s.state {
                        Some(DriveState::OperationEnabled) => s.rearm(),
                        // The master reports faults itself.
                        Some(st) if st.is_fault() => {}
                        _ => {
                            let since = *s.not_enabled_since.get_or_insert(self.servo_ns);
                            if self.servo_ns - since > ns_of_ms(ENABLE_GRACE_MS as f64)
                                && !s.enable_reported
                            {
                                s.enable_reported = true;
                                if let Some(node) = self.node_of(j) {
                                    self.push_io_fault(IoFault::DriveFault { node, code: 0 });
                                }
                            }
                        }
                    }
                }
            }
            Phase::Damping { until } => {
                if self.servo_ns >= until {
                    self.each_master(|m| m.disable());
                    self.phase = Phase::Off;
                }
            }
            Phase::Off => {}
            Phase::Recovering { until } => {
                let all_enabled = self
                    .joints
                    .iter()
                    .all(|s| s.state == Some(DriveState::OperationEnabled));
                self.enable_reset_axes();
                // A rebooted drive still being configured is not late yet.
                let reconfiguring = self.buses.iter().any(|b| b.master.is_reconfiguring());
                if all_enabled || (self.servo_ns >= until && !reconfiguring) {
                    for b in &mut self.buses {
                        b.master.rearm(now);
                    }
                    for s in &mut self.joints {
                        s.rearm();
                    }
                    self.phase = Phase::Run;
                }
            }
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> CanIoStats {
        self.stats
    }

    /// The CAN faults detected so far (at most 32), with their cycle.
    pub fn fault_log(&self) -> impl Iterator<Item = &(u64, CanFault)> {
        self.fault_log[..self.fault_log_len].iter().flatten()
    }

    /// The last drive states seen, joint by joint.
    pub fn drive_states(&self) -> [Option<DriveState>; N] {
        std::array::from_fn(|j| self.joints[j].state)
    }

    /// How many buses the backend drives.
    pub fn bus_count(&self) -> usize {
        self.buses.len()
    }
}

impl<const N: usize, const D: usize> RobotIo<N, D> for CanRobotIo<N, D> {
    fn name(&self) -> &'static str {
        "can"
    }

    /// The emulated bus (and any non-SocketCAN transport) is simulation.
    fn simulated(&self) -> bool {
        self.simulated
    }

    fn read(&mut self, cycle: &Cycle) -> Result<Readings<N, D>, IoFault> {
        let now = MonoTime::from_nanos(cycle.now_ns);
        self.servo_ns += cycle.period_ns;
        self.exchange(now, |io, _, f| io.push_fault(*f));
        self.supervise(now);
        if let Some(f) = self.pop_fault() {
            return Err(f);
        }
        Ok(Sensors {
            // The drives sampled on this cycle's SYNC.
            sampled_ns: cycle.now_ns,
            q: SVector::from_fn(|j, _| self.joints[j].q),
            qd: SVector::from_fn(|j, _| self.joints[j].qd),
            fe: self.fe,
            energy_j: f64::NAN,
        }
        .round_to_readings())
    }

    fn write(&mut self, _cycle: &Cycle, cmd: &Actuation<N, D>) -> Result<(), IoFault> {
        let on = matches!(self.phase, Phase::Run | Phase::Damping { .. });
        if let Some(f) = self.end_cycles(on.then_some(&cmd.tau)) {
            self.push_fault(f);
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: ServoMode) {
        let from = self.mode;
        self.mode = mode;
        match mode {
            ServoMode::Standby | ServoMode::Enabled => {
                if matches!(from, ServoMode::Fault | ServoMode::SafeStop) {
                    // The operator reset the fault: so do the drives.
                    self.pending = [None; PENDING];
                    self.pending_len = 0;
                    self.each_master(|m| {
                        m.enable();
                        m.fault_reset();
                    });
                    self.phase = Phase::Recovering {
                        until: self.servo_ns + ns_of_ms(RECOVERY_MS as f64),
                    };
                } else if self.phase == Phase::Off {
                    self.each_master(|m| m.enable());
                    self.phase = Phase::Run;
                }
            }
            ServoMode::Fault | ServoMode::SafeStop => {
                if !matches!(self.phase, Phase::Damping { .. } | Phase::Off) {
                    self.phase = Phase::Damping {
                        until: self.servo_ns + self.safe_stop_ns,
                    };
                }
            }
            ServoMode::Off => {}
        }
    }

    fn foreign_datagrams(&self) -> Option<u64> {
        let mut any = false;
        let mut n = 0;
        for b in &self.buses {
            if let Transport::Udp(u) = b.bus.inner() {
                any = true;
                n += u.stats().rx_foreign;
            }
        }
        any.then_some(n)
    }

    fn torque_off(&mut self) {
        // After the real-time loop: blocking is fine here.
        self.torqued_off = true;
        self.phase = Phase::Off;
        self.each_master(|m| m.disable());
        let period = std::time::Duration::from_nanos(self.period_ns);
        for _ in 0..100 {
            let now = MonoTime::now();
            let deadline = now.add_nanos(self.wait_ns);
            let mut off = true;
            let mut none_fresh = true;
            for b in &mut self.buses {
                let r = b.master.begin_cycle(&mut b.bus, now, deadline);
                b.master.end_cycle(&mut b.bus, &[0.0; MAX_AXES]);
                off &= r
                    .axes()
                    .iter()
                    .all(|a| a.state != Some(DriveState::OperationEnabled));
                none_fresh &= r.axes().iter().all(|a| !a.fresh);
            }
            if off || none_fresh {
                break;
            }
            std::thread::sleep(period);
        }
        for b in &mut self.buses {
            let _ = b.master.shutdown(&mut b.bus);
        }
    }
}

impl<const N: usize, const D: usize> Drop for CanRobotIo<N, D> {
    fn drop(&mut self) {
        if self.started && !self.torqued_off {
            self.torque_off();
        }
        self.report();
    }
}
