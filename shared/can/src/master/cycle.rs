//! The cyclic exchange: SYNC, the TPDOs until a deadline, fault
//! detection, then the RPDOs. Allocation-free.

use super::fault::{CanFault, FaultList};
use super::watch::HeartbeatNews;
use super::{CanopenMaster, MAX_AXES, MAX_SENSORS};
use crate::canopen::{CobKind, Emergency, NmtCommand, NodeId, classify};
use crate::cia402::{DriveState, Goal};
use crate::frame::CanFrame;
use crate::pdo::{self, FeedbackLayout};
use crate::time::MonoTime;
use crate::transport::{CanBus, CanError};

/// Frames read before SYNC at most (stale frames from the previous cycle).
const MAX_DRAIN: usize = 64;

/// Feedback and command of one axis after a cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisFeedback {
    /// The node.
    pub node: NodeId,
    /// Latest statusword (0 before the first TPDO).
    pub statusword: u16,
    /// The CiA 402 state the statusword says (`None` before the first TPDO).
    pub state: Option<DriveState>,
    /// Joint angle (rad).
    pub position_rad: f64,
    /// Joint velocity (rad/s), with [`FeedbackLayout::Velocity`].
    pub velocity_rad_s: Option<f64>,
    /// Joint torque actual (N·m), with [`FeedbackLayout::Torque`].
    pub torque_nm: Option<f64>,
    /// All TPDOs of this axis arrived in this cycle.
    pub fresh: bool,
    /// Consecutive cycles without a complete TPDO set.
    pub missed_cycles: u16,
    /// This axis' TPDOs that arrived after the previous cycle's deadline
    /// (read before this cycle's SYNC). After such a cycle the first TPDO
    /// that follows a SYNC may still be the answer to an earlier SYNC.
    pub late_tpdos: u16,
    /// Controlword sent this cycle.
    pub controlword: u16,
    /// Target torque sent this cycle (‰ of rated torque).
    pub target_torque_permille: i16,
}

/// The latest TPDO1 of a sensor node after a cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorFeedback {
    /// The node.
    pub node: NodeId,
    /// Payload of the latest TPDO1 (zeros before the first).
    pub data: [u8; 8],
    /// The TPDO1 arrived in this cycle.
    pub fresh: bool,
    /// Consecutive cycles without it.
    pub missed_cycles: u16,
}

/// Controlwords and target torques one [`CanopenMaster::end_cycle`] sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Commands {
    /// Controlword per axis, in axis order.
    pub controlwords: [u16; MAX_AXES],
    /// Target torque per axis, ‰ of rated torque.
    pub target_torque_permille: [i16; MAX_AXES],
    /// A send or flush that failed (the first of the cycle).
    pub fault: Option<CanFault>,
}

/// What one cycle saw and did.
#[derive(Clone, Copy, Debug)]
pub struct CycleResult {
    axes: [AxisFeedback; MAX_AXES],
    n_axes: usize,
    sensors: [SensorFeedback; MAX_SENSORS],
    n_sensors: usize,
    /// Faults detected in this cycle (each reported once, on detection).
    pub faults: FaultList,
    /// Frames received in this cycle.
    pub frames_received: u16,
    /// TPDOs that arrived after the previous cycle's deadline.
    pub late_tpdos: u16,
    /// A rebooted node whose configuration was completed in this cycle
    /// (NMT start sent): it is back in the exchange.
    pub reconfigured: Option<NodeId>,
}

impl CycleResult {
    /// Per-axis feedback, in configuration order.
    pub fn axes(&self) -> &[AxisFeedback] {
        &self.axes[..self.n_axes]
    }

    /// Per-sensor-node feedback, in configuration order.
    pub fn sensors(&self) -> &[SensorFeedback] {
        &self.sensors[..self.n_sensors]
    }

    /// All axes delivered fresh TPDOs.
    pub fn all_fresh(&self) -> bool {
        self.axes().iter().all(|a| a.fresh)
    }

    /// All axes report Operation enabled.
    pub fn all_enabled(&self) -> bool {
        self.axes()
            .iter()
            .all(|a| a.state == Some(DriveState::OperationEnabled))
    }
}

impl CycleResult {
    fn new(n_axes: usize, n_sensors: usize) -> CycleResult {
        CycleResult {
            axes: [empty_feedback(); MAX_AXES],
            n_axes,
            sensors: [empty_sensor_feedback(); MAX_SENSORS],
            n_sensors,
            faults: FaultList::default(),
            frames_received: 0,
            late_tpdos: 0,
            reconfigured: None,
        }
    }

    /// A receive error: reported; `true` if the socket itself failed (stop
    /// reading this cycle).
    fn receive_error(&mut self, e: &CanError) -> bool {
        self.faults.push(CanFault::from_can_error(e));
        matches!(e, CanError::Io { .. })
    }
}

impl CanopenMaster {
    /// One servo cycle with the torques known in advance: [`begin_cycle`]
    /// then [`end_cycle`] (see the [module docs](super)). `now` is the cycle
    /// start (SYNC time), `deadline` the latest time to wait for TPDOs;
    /// `torques[i]` is the joint torque (N·m) for axis `i` (ignored unless
    /// the axis is enabled). Allocation-free.
    ///
    /// [`begin_cycle`]: Self::begin_cycle
    /// [`end_cycle`]: Self::end_cycle
    pub fn cycle(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
        torques: &[f64; MAX_AXES],
    ) -> CycleResult {
        let mut res = self.begin_cycle(bus, now, deadline);
        let cmd = self.end_cycle(bus, torques);
        for (i, a) in res.axes[..res.n_axes].iter_mut().enumerate() {
            a.controlword = cmd.controlwords[i];
            a.target_torque_permille = cmd.target_torque_permille[i];
        }
        if let Some(f) = cmd.fault {
            res.faults.push(f);
        }
        res
    }

    /// The first half of a cycle: drain late frames, send SYNC, collect
    /// TPDOs until all are in or `deadline` passes, and detect faults.
    /// Each axis' `controlword` and `target_torque_permille` are those sent
    /// in the previous [`end_cycle`](Self::end_cycle). Allocation-free.
    pub fn begin_cycle(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
    ) -> CycleResult {
        let mut res = self.send_sync(bus, now);
        self.collect_cycle(bus, now, deadline, &mut res);
        res
    }

    /// [`begin_cycle`](Self::begin_cycle) in two halves, for a master of
    /// several buses: this one drains late frames and sends SYNC (call it
    /// on every bus first, so that every bus' SYNC goes out at once),
    /// [`collect_cycle`](Self::collect_cycle) then takes the TPDOs until
    /// `deadline`. Allocation-free.
    pub fn send_sync(&mut self, bus: &mut impl CanBus, now: MonoTime) -> CycleResult {
        let mut res = CycleResult::new(self.n, self.n_sensors);
        self.cycles += 1;
        for w in self.watches_mut() {
            w.late = 0;
        }
        self.read_late_frames(bus, now, &mut res);
        for w in self.watches_mut() {
            w.new_cycle();
        }
        let sync = self.sync.next_frame();
        if let Err(e) = bus.send(&sync).and_then(|()| bus.flush()) {
            res.faults.push(CanFault::from_can_error(&e));
        }
        res
    }

    /// The second half of [`begin_cycle`](Self::begin_cycle) after
    /// [`send_sync`](Self::send_sync): TPDOs until all are in or `deadline`
    /// passes, then the fault detection. Allocation-free.
    pub fn collect_cycle(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
        res: &mut CycleResult,
    ) {
        self.collect_tpdos(bus, now, deadline, res);
        self.check_reconfig(bus, now, res);
        self.account(now, res);
    }

    /// Frames that arrived since the last deadline: TPDOs among them are
    /// late (they belong to the previous SYNC).
    fn read_late_frames(&mut self, bus: &mut impl CanBus, now: MonoTime, res: &mut CycleResult) {
        for _ in 0..MAX_DRAIN {
            match bus.try_recv() {
                Ok(Some(f)) => self.on_cycle_frame(&f, now, true, res),
                Ok(None) => break,
                Err(e) if res.receive_error(&e) => break,
                Err(_) => {}
            }
        }
    }

    /// Receives until every TPDO of this SYNC is in or `deadline` passes.
    fn collect_tpdos(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
        res: &mut CycleResult,
    ) {
        while !self.watches().all(|w| w.fresh()) {
            match bus.recv_until(deadline) {
                Ok(Some(f)) => self.on_cycle_frame(&f, now, false, res),
                Ok(None) => break,
                Err(e) if res.receive_error(&e) => break,
                Err(_) => {}
            }
        }
    }

    /// The cycle's bookkeeping: missing TPDOs, heartbeats, drive faults,
    /// and the feedback handed out.
    fn account(&mut self, now: MonoTime, res: &mut CycleResult) {
        let miss_limit = self.miss_limit;
        for i in 0..self.n {
            let Some(a) = self.axes[i].as_mut() else {
                continue;
            };
            let fresh = a.watch.account(miss_limit, now, &mut res.faults);
            let state = DriveState::decode(a.statusword);
            let in_fault = state.is_some_and(|s| s.is_fault());
            if in_fault && !a.fault_reported {
                res.faults.push(CanFault::DriveFault {
                    node: a.cfg.node,
                    statusword: a.statusword,
                });
            }
            a.fault_reported = in_fault;
            let s = &a.cfg.scaling;
            res.axes[i] = AxisFeedback {
                node: a.cfg.node,
                statusword: a.statusword,
                state,
                position_rad: s.counts_to_joint_rad(a.position),
                velocity_rad_s: (a.cfg.feedback == FeedbackLayout::Velocity)
                    .then(|| s.counts_per_s_to_joint_rad_s(a.velocity)),
                torque_nm: (a.cfg.feedback == FeedbackLayout::Torque)
                    .then(|| s.permille_to_joint_torque(a.torque)),
                fresh,
                missed_cycles: a.watch.missed,
                late_tpdos: a.watch.late,
                controlword: a.cw,
                target_torque_permille: a.target,
            };
        }
        for i in 0..self.n_sensors {
            let Some(s) = self.sensors[i].as_mut() else {
                continue;
            };
            let fresh = s.watch.account(miss_limit, now, &mut res.faults);
            res.sensors[i] = SensorFeedback {
                node: s.cfg.node,
                data: s.data,
                fresh,
                missed_cycles: s.watch.missed,
            };
        }
    }

    /// The second half of a cycle: the next controlword of each axis and
    /// its RPDO with `torques[i]` (joint N·m; zero unless the axis is
    /// enabled and its feedback is not missing). Allocation-free.
    pub fn end_cycle(&mut self, bus: &mut impl CanBus, torques: &[f64; MAX_AXES]) -> Commands {
        let mut out = Commands::default();
        let mut send_err = None;
        for (i, torque) in torques.iter().enumerate().take(self.n) {
            let Some(a) = self.axes[i].as_mut() else {
                continue;
            };
            a.cw = a.seq.next_controlword(a.statusword);
            a.target = if a.seq.torque_allowed(a.statusword) && !a.watch.miss_reported() {
                a.cfg.scaling.joint_torque_to_permille(*torque)
            } else {
                0
            };
            out.controlwords[i] = a.cw;
            out.target_torque_permille[i] = a.target;
            if let Err(e) = bus.send(&pdo::rpdo1_frame(a.cfg.node, a.cw, a.target)) {
                send_err.get_or_insert(e);
            }
        }
        if let Err(e) = self.advance_reconfig(bus) {
            send_err.get_or_insert(e);
        }
        if let Err(e) = bus.flush() {
            send_err.get_or_insert(e);
        }
        out.fault = send_err.as_ref().map(CanFault::from_can_error);
        out
    }

    fn on_cycle_frame(&mut self, f: &CanFrame, now: MonoTime, late: bool, res: &mut CycleResult) {
        res.frames_received = res.frames_received.saturating_add(1);
        // Non-fault error frames (warnings, restarts) are diagnostics only.
        let Some(id) = f.std_id() else { return };
        match classify(id) {
            CobKind::Tpdo(1, node) if self.sensor_by_node(node).is_some() => {
                self.on_sensor_tpdo(node, f, late, res);
            }
            CobKind::Tpdo(n @ 1..=2, node) => self.on_axis_tpdo(n, node, f, late, res),
            CobKind::SdoTx(node) => self.on_reconfig_frame(node, f),
            CobKind::Emcy(node) => {
                let Some(emcy) = Emergency::decode(f) else {
                    return;
                };
                if !emcy.is_reset() && self.watch_mut(node).is_some() {
                    res.faults.push(CanFault::Emergency { node, emcy });
                }
            }
            CobKind::Heartbeat(node) => {
                let Some(w) = self.watch_mut(node) else {
                    return;
                };
                if w.on_heartbeat(f, now, &mut res.faults) == HeartbeatNews::Rebooted {
                    self.mark_for_config(node);
                }
            }
            _ => {}
        }
    }

    fn on_sensor_tpdo(&mut self, node: NodeId, f: &CanFrame, late: bool, res: &mut CycleResult) {
        let Some(s) = self.sensor_by_node(node) else {
            return;
        };
        if f.len() < s.cfg.tpdo1_len {
            return;
        }
        s.data = f.data_array();
        s.watch.tpdo(0b01, late);
        if late {
            res.late_tpdos = res.late_tpdos.saturating_add(1);
        }
    }

    fn on_axis_tpdo(
        &mut self,
        n: u8,
        node: NodeId,
        f: &CanFrame,
        late: bool,
        res: &mut CycleResult,
    ) {
        let Some(a) = self.axis_by_node(node) else {
            return;
        };
        let layout = a.cfg.feedback;
        let bit = if n == 1 {
            let Some((_, t)) = pdo::decode_tpdo1(f, layout) else {
                return;
            };
            a.statusword = t.statusword;
            a.position = t.position;
            if let Some(q) = t.torque {
                a.torque = q;
            }
            0b01
        } else {
            if layout != FeedbackLayout::Velocity {
                return;
            }
            let Some((_, v)) = pdo::decode_tpdo2_velocity(f) else {
                return;
            };
            a.velocity = v;
            0b10
        };
        a.watch.tpdo(bit, late);
        if late {
            res.late_tpdos = res.late_tpdos.saturating_add(1);
        }
    }

    /// Leaves the cyclic exchange: RPDOs with disable voltage and zero
    /// torque, one SYNC so the drives apply them, then NMT pre-operational.
    pub fn shutdown(&mut self, bus: &mut impl CanBus) -> Result<(), CanError> {
        for a in self.axes.iter_mut().flatten() {
            a.seq.set_goal(Goal::Disabled);
            bus.send(&pdo::rpdo1_frame(a.cfg.node, 0, 0))?;
        }
        bus.send(&self.sync.next_frame())?;
        for node in self.node_list().iter().flatten() {
            bus.send(&NmtCommand::EnterPreOperational.frame(Some(*node)))?;
        }
        bus.flush()?;
        self.started = false;
        Ok(())
    }
}

/// A placeholder for the unused slots of a [`CycleResult`].
const PLACEHOLDER_NODE: NodeId = match NodeId::new(127) {
    Some(n) => n,
    None => unreachable!(),
};

const fn empty_sensor_feedback() -> SensorFeedback {
    SensorFeedback {
        node: PLACEHOLDER_NODE,
        data: [0; 8],
        fresh: false,
        missed_cycles: 0,
    }
}

const fn empty_feedback() -> AxisFeedback {
    AxisFeedback {
        node: PLACEHOLDER_NODE,
        statusword: 0,
        state: None,
        position_rad: 0.0,
        velocity_rad_s: None,
        torque_nm: None,
        fresh: false,
        missed_cycles: 0,
        late_tpdos: 0,
        controlword: 0,
        target_torque_permille: 0,
    }
}
