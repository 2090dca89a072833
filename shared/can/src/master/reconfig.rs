//! A node that rebooted unasked lost its configuration: the master runs
//! its start-up plan again inside the cyclic exchange (what CiA 302 calls
//! booting a slave), one SDO per cycle, then NMT start. Fixed size and
//! allocation-free, so the RT loop can run it.

use super::fault::CanFault;
use super::startup::{IdentityMismatch, SdoStep, StartupError, StartupPlan, check_read};
use super::{CanopenMaster, CycleResult};
use crate::canopen::{NmtCommand, NodeId, SdoClient, SdoError, SdoResponse};
use crate::frame::CanFrame;
use crate::time::MonoTime;
use crate::transport::{CanBus, CanError};

/// Where a node stands with its configuration after a reboot nobody asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum ConfigState {
    /// Configured (by the start-up, or again after its reboot).
    Done,
    /// Rebooted unasked: to be configured again in the cyclic exchange.
    Pending,
    /// Being configured again now (the master's `reconfig`).
    Running,
    /// That configuration failed: tried again on the next fault reset.
    Failed,
}

impl ConfigState {
    /// Rebooted and not configured yet: its NMT state and heartbeat are not
    /// faults of their own meanwhile.
    pub fn in_progress(self) -> bool {
        matches!(self, ConfigState::Pending | ConfigState::Running)
    }
}

/// The configuration of one rebooted node in progress.
#[derive(Clone, Copy, Debug)]
pub(super) struct Reconfigure {
    client: SdoClient,
    plan: StartupPlan,
    next: usize,
    /// A failure seen in the frame handler, reported by the bookkeeping.
    failed: Option<Failure>,
}

/// Why a reconfiguration stopped.
#[derive(Clone, Copy, Debug)]
enum Failure {
    Sdo(SdoError),
    WrongDevice(IdentityMismatch),
}

impl CanopenMaster {
    /// `node` rebooted unasked: configure it again.
    pub(super) fn mark_for_config(&mut self, node: NodeId) {
        self.set_config(node, ConfigState::Pending);
        if let Some(a) = self.axis_by_node(node) {
            // Its state before the reboot is gone: no torque, and the
            // enable sequence starts from its new statusword.
            a.statusword = 0;
        }
        // A node that reboots in the middle of its configuration starts over.
        if self.reconfig.is_some_and(|r| r.client.node() == node) {
            self.reconfig = None;
        }
    }

    /// True while a rebooted node is being configured again.
    pub fn is_reconfiguring(&self) -> bool {
        self.watches().any(|w| w.config.in_progress())
    }

    fn set_config(&mut self, node: NodeId, state: ConfigState) {
        if let Some(w) = self.watch_mut(node) {
            w.config = state;
        }
    }

    /// The start-up plan of `node`, axis or sensor.
    fn plan_of(&self, node: NodeId) -> Option<StartupPlan> {
        if let Some(i) = (0..self.n).find(|&i| self.node(i) == Some(node)) {
            return self.startup_plan(i);
        }
        let i = (0..self.n_sensors).find(|&i| self.sensor_node(i) == Some(node))?;
        self.sensor_startup_plan(i)
    }

    /// Picks the next rebooted node (axes first) if none is in progress.
    fn pick_reconfig(&mut self) {
        if self.reconfig.is_some() {
            return;
        }
        let Some(node) = self
            .watches()
            .find(|w| w.config == ConfigState::Pending)
            .map(|w| w.node)
        else {
            return;
        };
        let Some(plan) = self.plan_of(node) else {
            return;
        };
        self.set_config(node, ConfigState::Running);
        self.reconfig = Some(Reconfigure {
            client: SdoClient::new(node, self.sdo_timeout),
            plan,
            next: 0,
            failed: None,
        });
    }

    /// Sends the next SDO of a rebooted node's configuration; picks the
    /// next rebooted node. (Its NMT start is sent by
    /// [`check_reconfig`](Self::check_reconfig) once the plan is through.)
    pub(super) fn advance_reconfig(&mut self, bus: &mut impl CanBus) -> Result<(), CanError> {
        self.pick_reconfig();
        let Some(r) = self.reconfig.as_mut() else {
            return Ok(());
        };
        if r.client.is_busy() || r.failed.is_some() {
            return Ok(());
        }
        let now = MonoTime::now();
        let req = match r.plan.step(r.next) {
            Some(SdoStep::Write { index, sub, value }) => r.client.download(index, sub, value, now),
            Some(SdoStep::Read { index, sub, .. }) => r.client.upload(index, sub, now),
            None => return Ok(()),
        };
        match req {
            Ok(frame) => bus.send(&frame),
            Err(e) => {
                r.failed = Some(Failure::Sdo(e));
                Ok(())
            }
        }
    }

    /// An SDO response in the cyclic exchange.
    pub(super) fn on_reconfig_frame(&mut self, node: NodeId, f: &CanFrame) {
        if let Some(r) = self.reconfig.as_mut()
            && r.client.node() == node
            && let Some(outcome) = r.client.on_frame(f)
        {
            let checked = outcome
                .map_err(Failure::Sdo)
                .and_then(|o| check_step(node, r.plan.step(r.next), o));
            match checked {
                Ok(()) => r.next += 1,
                Err(e) => r.failed = Some(e),
            }
        }
    }

    /// Bookkeeping of a reconfiguration at the end of `begin_cycle`:
    /// timeouts, failures, and the NMT start when the plan is through.
    pub(super) fn check_reconfig(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        res: &mut CycleResult,
    ) {
        let Some(r) = self.reconfig.as_mut() else {
            return;
        };
        let node = r.client.node();
        // Only an abort of a transfer gone wrong: the plan is expedited.
        if let Some(f) = r.client.next_request() {
            let _ = bus.send(&f);
        }
        if let Some((e, abort)) = r.client.poll(now) {
            let _ = bus.send(&abort);
            r.failed = Some(Failure::Sdo(e));
        }
        if let Some(failure) = r.failed {
            res.faults.push(match failure {
                Failure::Sdo(error) => CanFault::ReconfigureFailed { node, error },
                Failure::WrongDevice(m) => CanFault::WrongDevice(m),
            });
            self.reconfig = None;
            self.set_config(node, ConfigState::Failed);
            return;
        }
        if r.client.is_busy() || r.next < r.plan.len() {
            return;
        }
        self.reconfig = None;
        self.set_config(node, ConfigState::Done);
        if let Err(e) = bus.send(&NmtCommand::Start.frame(Some(node))) {
            res.faults.push(CanFault::from_can_error(&e));
            return;
        }
        // It comes back with a new heartbeat and TPDOs; watch it afresh.
        if let Some(w) = self.watch_mut(node) {
            w.watch_afresh(now);
        }
        if let Some(a) = self.axis_by_node(node) {
            a.fault_reported = false;
        }
        res.reconfigured = Some(node);
    }
}

/// A reconfiguration step's outcome, with the start-up's read checks.
fn check_step(node: NodeId, step: Option<SdoStep>, outcome: SdoResponse) -> Result<(), Failure> {
    let (Some(SdoStep::Read { index, sub, check }), SdoResponse::Uploaded { data, .. }) =
        (step, outcome)
    else {
        return Ok(());
    };
    check_read(node, check, data).map_err(|e| match e {
        StartupError::WrongDevice(m) => Failure::WrongDevice(m),
        _ => Failure::Sdo(SdoError::Protocol {
            node,
            index,
            sub,
            reason: check.failure(),
        }),
    })
}
