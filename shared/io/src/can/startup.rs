//! Start-up of the CAN robot: open every bus, run each master's CANopen
//! start-up, enable the drives; and the report at shutdown.

use super::error::CanIoError;
use super::robot_io::{Bus, CanIoStats, CanRobotIo};
use super::settings::{CanIoOptions, CanIoSettings, check_eds};
use super::trace::TraceTap;
use super::transport::Transport;
use mbfc_can::cia402::DriveState;
use mbfc_can::{CanFault, CanopenMaster, MAX_AXES, MonoTime};
use nalgebra::SVector;

impl<const N: usize, const D: usize> CanRobotIo<N, D> {
    /// Opens every bus' transport, runs the CANopen start-up and enables
    /// the drives. Blocking; call before the real-time loop.
    pub fn open(s: &CanIoSettings, options: &CanIoOptions) -> Result<Self, CanIoError> {
        let mut transports = Vec::new();
        for b in &s.buses {
            transports.push(Transport::open(&b.transport).map_err(CanIoError::Transport)?);
        }
        Self::with_transports(s, transports, options)
    }

    /// As [`open`](Self::open), on the one bus of `s`, opened by the caller.
    pub fn with_transport(
        s: &CanIoSettings,
        transport: Transport,
        options: &CanIoOptions,
    ) -> Result<Self, CanIoError> {
        Self::with_transports(s, vec![transport], options)
    }

    /// As [`open`](Self::open), on buses the caller opened (one per bus of
    /// `s`, in order).
    pub fn with_transports(
        s: &CanIoSettings,
        transports: Vec<Transport>,
        options: &CanIoOptions,
    ) -> Result<Self, CanIoError> {
        s.check(N)?;
        if transports.len() != s.buses.len() {
            return Err(CanIoError::Settings(format!(
                "{} transports for {} buses",
                transports.len(),
                s.buses.len()
            )));
        }
        let simulated = !transports
            .iter()
            .any(|t| matches!(t, Transport::SocketCan(_)));
        let mut buses = Vec::new();
        for (i, (b, transport)) in s.buses.iter().zip(transports).enumerate() {
            let iface = match transport {
                Transport::SocketCan(_) => b.interface.clone(),
                // The emulated bus traces as a virtual interface.
                _ if s.buses.len() == 1 => "vcan0".to_string(),
                _ => format!("vcan{i}"),
            };
            let (bus, trace) = match options.trace_path(i) {
                None => (TraceTap::off(transport), None),
                Some(path) => {
                    let (tap, thread) = TraceTap::to_file(transport, &path, &iface, s.trace_cpu)
                        .map_err(|error| CanIoError::Trace { path, error })?;
                    (tap, Some(thread))
                }
            };
            check_eds(s.drive_eds.as_deref(), &b.master)?;
            let master =
                CanopenMaster::new(&b.master).map_err(|e| CanIoError::Config(e.to_string()))?;
            let mut joints = [0; MAX_AXES];
            joints[..b.joints.len()].copy_from_slice(&b.joints);
            buses.push(Bus {
                master,
                bus,
                trace,
                joints,
                n: b.joints.len(),
                res: None,
            });
        }
        let mut io = Self::around(buses, s, simulated);
        for b in &mut io.buses {
            b.master.start_up(&mut b.bus).map_err(CanIoError::Startup)?;
        }
        io.enable_blocking(s.startup_timeout_ms)?;
        io.started = true;
        Ok(io)
    }

    /// Cycles at the servo period (ordinary sleep) until every drive is in
    /// Operation enabled and every node's feedback is fresh.
    ///
    /// A drive found in Fault is reset once: a servo that died left its
    /// drives faulted (their SYNC watchdog), and the new one comes up in
    /// Standby, so nothing moves before an explicit enable. A fault that
    /// comes back after that one reset is an error.
    fn enable_blocking(&mut self, timeout_ms: u32) -> Result<(), CanIoError> {
        self.each_master(|m| m.enable());
        let period = std::time::Duration::from_nanos(self.period_ns);
        let start = std::time::Instant::now();
        let mut next = start;
        let mut reset_tried = false;
        loop {
            let now = MonoTime::now();
            self.servo_ns += self.period_ns;
            let mut fatal: Option<CanFault> = None;
            let mut to_reset = false;
            let ready = self.exchange(now, |_, _, f| {
                if !reset_tried && matches!(f, CanFault::DriveFault { .. }) {
                    eprintln!("mbfc servo: CAN start-up: {f}: found in Fault, reset once");
                    to_reset = true;
                } else if fatal.is_none() {
                    fatal = Some(*f);
                }
            });
            if let Some(f) = fatal {
                return Err(CanIoError::Fault(f));
            }
            if to_reset {
                reset_tried = true;
                self.each_master(|m| m.fault_reset());
            }
            self.enable_reset_axes();
            if let Some(f) = self.end_cycles(None::<&SVector<f64, N>>) {
                return Err(CanIoError::Fault(f));
            }
            if ready && !to_reset {
                for j in &mut self.joints {
                    j.qd = 0.0;
                }
                self.stats = CanIoStats::default();
                return Ok(());
            }
            if start.elapsed().as_millis() > u128::from(timeout_ms) {
                return Err(self.not_ready());
            }
            next += period;
            if let Some(d) = next.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(d);
            }
        }
    }

    /// Which node is not ready, and why.
    fn not_ready(&self) -> CanIoError {
        for b in &self.buses {
            for a in 0..b.n {
                let j = &self.joints[b.joints[a]];
                if j.state != Some(DriveState::OperationEnabled)
                    && let Some(node) = b.master.node(a)
                {
                    let detail = match j.state {
                        Some(s) => format!("still {s}"),
                        None => "no feedback (TPDO1)".to_string(),
                    };
                    return CanIoError::Enable { node, detail };
                }
            }
        }
        for b in &self.buses {
            for i in 0..b.master.sensor_count() {
                if let Some(node) = b.master.sensor_node(i) {
                    return CanIoError::Enable {
                        node,
                        detail: "no force-sensor TPDO1, or a drive's feedback missing".to_string(),
                    };
                }
            }
        }
        CanIoError::Settings("not ready".to_string())
    }

    pub(super) fn report(&mut self) {
        let s = self.stats;
        if self.started {
            self.report_stats(s);
        }
        for b in &mut self.buses {
            if let Some(t) = b.trace.take()
                && let Some(sum) = t.finish()
            {
                eprintln!(
                    "mbfc servo: CAN trace: {} frames written to {}, {} dropped{}",
                    sum.frames,
                    sum.path.display(),
                    sum.dropped,
                    sum.error
                        .map(|e| format!(" (write error: {e})"))
                        .unwrap_or_default()
                );
            }
        }
    }

    fn report_stats(&self, s: CanIoStats) {
        eprintln!(
            "mbfc servo: CAN: {} cycles on {} bus(es); feedback missing in {} axis-cycles and {} \
             sensor-cycles; {} late TPDOs; velocity held in {} axis-cycles; {} faults; \
             rebooted nodes configured again: {}",
            s.cycles,
            self.buses.len(),
            s.stale_axis_cycles,
            s.stale_sensor_cycles,
            s.late_tpdos,
            s.velocity_held,
            s.faults,
            s.reconfigured
        );
        for b in &self.buses {
            if let Transport::Udp(u) = b.bus.inner() {
                eprintln!(
                    "mbfc servo: CAN: {} datagrams from addresses other than the peer {} ignored",
                    u.stats().rx_foreign,
                    u.peer_addr()
                );
            }
        }
        for (cycle, f) in self.fault_log() {
            eprintln!("mbfc servo: CAN: cycle {cycle}: {f}");
        }
    }
}
