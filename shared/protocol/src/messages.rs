use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

/// Joint arrays hold up to this many joints; `dof` says how many are used.
pub const MAX_JOINTS: usize = 6;
/// Task-space arrays hold up to this many axes; `task_dim` says how many are used.
pub const TASK_DIM: usize = 3;

/// The servo's operating mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ServoMode {
    /// Torque off (zero), robot back-drivable, waiting for enable.
    Standby = 0,
    /// Force control running.
    Enabled = 1,
    /// Zero Fd, damping, then torque off.
    SafeStop = 2,
    /// Latched fault: torque off until a reset.
    Fault = 3,
    /// The process is shutting down; torque off.
    Off = 4,
}

impl ServoMode {
    pub fn from_u8(v: u8) -> Option<ServoMode> {
        Some(match v {
            0 => ServoMode::Standby,
            1 => ServoMode::Enabled,
            2 => ServoMode::SafeStop,
            3 => ServoMode::Fault,
            4 => ServoMode::Off,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            ServoMode::Standby => "standby",
            ServoMode::Enabled => "enabled",
            ServoMode::SafeStop => "safe-stop",
            ServoMode::Fault => "fault",
            ServoMode::Off => "off",
        }
    }
}

/// Fault bits of [`ServoState::faults`]: why the servo stopped.
pub mod fault {
    /// Measured end-effector force over the limit.
    pub const FORCE_LIMIT: u32 = 1 << 0;
    /// A joint faster than the limit.
    pub const JOINT_SPEED: u32 = 1 << 1;
    /// No supervisor heartbeat within its timeout.
    pub const HEARTBEAT_LOST: u32 = 1 << 2;
    /// A sensor reading that is NaN or infinite.
    pub const SENSOR_INVALID: u32 = 1 << 3;
    /// The supervisor asked for a safe stop.
    pub const SUPERVISOR_STOP: u32 = 1 << 4;
    /// Robot I/O: a drive's process data missing for several cycles.
    pub const IO_MISSED_FEEDBACK: u32 = 1 << 5;
    /// Robot I/O: a drive reported an emergency (EMCY) or fault state.
    pub const IO_DRIVE_FAULT: u32 = 1 << 6;
    /// Robot I/O: a drive's heartbeat stopped, or it rebooted unexpectedly.
    pub const IO_HEARTBEAT: u32 = 1 << 7;
    /// Robot I/O: the bus is off or error passive.
    pub const IO_BUS: u32 = 1 << 8;
    /// Robot I/O: any other failure of the backend.
    pub const IO_OTHER: u32 = 1 << 9;
    /// The end effector left the configured workspace.
    pub const WORKSPACE: u32 = 1 << 10;
    /// A sensor reading that did not change for too long (stuck or dropped out).
    pub const SENSOR_STALE: u32 = 1 << 11;
    /// The process that started the servo (`mbfc run`) died: SIGHUP.
    pub const PARENT_LOST: u32 = 1 << 12;
    /// The servo's cycle came longer than `servo.max_period_ms` after the
    /// previous one (the thread stalled): too long a step to integrate.
    pub const PERIOD_TOO_LONG: u32 = 1 << 13;

    pub const NAMES: [(u32, &str); 14] = [
        (FORCE_LIMIT, "force-limit"),
        (JOINT_SPEED, "joint-speed"),
        (HEARTBEAT_LOST, "heartbeat-lost"),
        (SENSOR_INVALID, "sensor-invalid"),
        (SUPERVISOR_STOP, "supervisor-stop"),
        (IO_MISSED_FEEDBACK, "io-missed-feedback"),
        (IO_DRIVE_FAULT, "io-drive-fault"),
        (IO_HEARTBEAT, "io-heartbeat"),
        (IO_BUS, "io-bus"),
        (IO_OTHER, "io-other"),
        (WORKSPACE, "workspace"),
        (SENSOR_STALE, "sensor-stale"),
        (PARENT_LOST, "parent-lost"),
        (PERIOD_TOO_LONG, "period-too-long"),
    ];

    /// Names of the bits set, for logs.
    pub fn describe(bits: u32) -> impl Iterator<Item = &'static str> {
        NAMES
            .iter()
            .filter(move |(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
    }
}

/// Condition bits of [`ServoState::flags`]: not faults, but what the servo is doing.
pub mod flag {
    /// No fresh valid ForceCommand: Fd is ramping (or has ramped) to zero.
    pub const COMMAND_STALE: u32 = 1 << 0;
    /// Running without a supervisor (benchmarks).
    pub const STANDALONE: u32 = 1 << 1;
    /// The I/O backend is a simulator.
    pub const SIMULATED: u32 = 1 << 2;
    /// This cycle's ForceCommand was rejected (NaN, Inf or out of range).
    pub const COMMAND_REJECTED: u32 = 1 << 3;
}

/// The servo's state, published every cycle.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::ServoState.v1")]
#[repr(C)]
pub struct ServoState {
    pub seq: u64,
    /// CLOCK_MONOTONIC at the start of this cycle's work (the wake-up).
    pub t_ns: u64,
    /// The ForceCommand used this cycle (0: none yet).
    pub cmd_seq: u64,
    /// Wake-up lateness against the intended deadline, and this cycle's compute time.
    pub lateness_ns: u64,
    pub compute_ns: u64,
    /// Totals since start.
    pub skipped_periods: u64,
    pub commands_rejected: u64,
    pub commands_stale: u64,
    /// [`fault`] bits (latched until reset) and [`flag`] bits.
    pub faults: u32,
    pub flags: u32,
    /// [`ServoMode`] as u8.
    pub mode: u8,
    /// Controller index (matched 0, point-mass 1, p1 2, p2 3).
    pub controller: u8,
    pub dof: u8,
    pub task_dim: u8,
    /// Age of the command used, ms (infinite when none).
    pub cmd_age_ms: f64,
    /// Simulator energy audit D(t), J (NaN on real hardware).
    pub energy_j: f64,
    /// Joint positions, velocities, the model's velocity, commanded torques.
    pub q: [f64; MAX_JOINTS],
    pub qd: [f64; MAX_JOINTS],
    pub qm_dot: [f64; MAX_JOINTS],
    pub tau: [f64; MAX_JOINTS],
    /// End-effector position and velocity, measured force (what the robot
    /// applies to the environment), applied desired force.
    pub x: [f64; TASK_DIM],
    pub xd: [f64; TASK_DIM],
    pub fe: [f64; TASK_DIM],
    pub fd: [f64; TASK_DIM],
}

impl Default for ServoState {
    fn default() -> Self {
        ServoState {
            seq: 0,
            t_ns: 0,
            cmd_seq: 0,
            lateness_ns: 0,
            compute_ns: 0,
            skipped_periods: 0,
            commands_rejected: 0,
            commands_stale: 0,
            faults: 0,
            flags: 0,
            mode: ServoMode::Standby as u8,
            controller: 0,
            dof: 0,
            task_dim: 0,
            cmd_age_ms: f64::INFINITY,
            energy_j: f64::NAN,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            qm_dot: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            x: [0.0; TASK_DIM],
            xd: [0.0; TASK_DIM],
            fe: [0.0; TASK_DIM],
            fd: [0.0; TASK_DIM],
        }
    }
}

/// The teleop master's desired force for the slave, with the master's own motion.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::ForceCommand.v1")]
#[repr(C)]
pub struct ForceCommand {
    pub seq: u64,
    pub t_ns: u64,
    /// The ServoState this command answers (0: none).
    pub state_seq: u64,
    pub task_dim: u8,
    pub fd: [f64; TASK_DIM],
    pub x_master: [f64; TASK_DIM],
    pub xd_master: [f64; TASK_DIM],
}

/// Who produced a [`HandState`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum HandSource {
    /// The master process's simulated hand (`master.hand = "impedance"`) or
    /// position-source profile.
    Simulated = 0,
    /// A real haptic device's driver.
    Device = 1,
}

impl HandSource {
    pub fn from_u8(v: u8) -> Option<HandSource> {
        match v {
            0 => Some(HandSource::Simulated),
            1 => Some(HandSource::Device),
            _ => None,
        }
    }
}

/// The operator's hand at the master site, one sample: where the hand (the
/// haptic device's handle) is, how fast it moves, and the force to display
/// on it.
///
/// Frames and units: the slave's task frame (the master's workspace mapped
/// onto it), metres, m/s, newtons. `force` is the force the teleoperator
/// applies *to the hand*: the coupling force fed back from the slave,
/// reversed, after the master site's passivity controller (so a device that
/// renders exactly this force keeps the channel passive). The energies are
/// those of the master's port of the channel (see `mbfc_control::tdpa`):
/// `e_in` is what the slave site needs to bound its own output, the others
/// are for logs and the supervisor.
///
/// A device driver publishes one per servo cycle (1 kHz) with its measured
/// `x`/`xd`, `source = Device`, and the force it is rendering; the master
/// site answers with the force to display. A minimal driver loop:
///
/// ```text
/// loop every 1 ms:
///     (x, xd) = device.read()                      // handle position, velocity
///     state = HandState { seq: seq += 1, t_ns: now(), source: Device as u8,
///                         task_dim: 2, x, xd, force: last_force, ..Default }
///     publisher.send(state)                        // /master/hand (or its Zenoh key)
///     if let Some(answer) = subscriber.receive_newest():   // the master site's HandState
///         last_force = answer.force                // render it, saturated by the device
///     device.render(last_force)
/// ```
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("mbfc::HandState.v1")]
#[repr(C)]
pub struct HandState {
    pub seq: u64,
    /// CLOCK_MONOTONIC of the sample at the publisher (only its own site's clock).
    pub t_ns: u64,
    /// The slave-site sample whose force this carries (0: none yet).
    pub force_seq: u64,
    pub task_dim: u8,
    /// [`HandSource`] as u8.
    pub source: u8,
    pub x: [f64; TASK_DIM],
    pub xd: [f64; TASK_DIM],
    pub force: [f64; TASK_DIM],
    /// The master port's input, output (before the damper) and dissipated
    /// energy, and the slave port's input energy received, J.
    pub e_in: f64,
    pub e_out: f64,
    pub e_diss: f64,
    pub peer_e_in: f64,
}

impl Default for HandState {
    fn default() -> Self {
        HandState {
            seq: 0,
            t_ns: 0,
            force_seq: 0,
            task_dim: 0,
            source: HandSource::Simulated as u8,
            x: [0.0; TASK_DIM],
            xd: [0.0; TASK_DIM],
            force: [0.0; TASK_DIM],
            e_in: 0.0,
            e_out: 0.0,
            e_diss: 0.0,
            peer_e_in: 0.0,
        }
    }
}

/// What the supervisor asks of the servo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ModeRequest {
    Enable = 1,
    Disable = 2,
    SafeStop = 3,
    ResetFault = 4,
    SelectController = 5,
}

impl ModeRequest {
    pub fn from_u8(v: u8) -> Option<ModeRequest> {
        Some(match v {
            1 => ModeRequest::Enable,
            2 => ModeRequest::Disable,
            3 => ModeRequest::SafeStop,
            4 => ModeRequest::ResetFault,
            5 => ModeRequest::SelectController,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            ModeRequest::Enable => "enable",
            ModeRequest::Disable => "disable",
            ModeRequest::SafeStop => "safe-stop",
            ModeRequest::ResetFault => "reset-fault",
            ModeRequest::SelectController => "select-controller",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::ModeCommand.v1")]
#[repr(C)]
pub struct ModeCommand {
    pub seq: u64,
    pub t_ns: u64,
    /// [`ModeRequest`] as u8.
    pub request: u8,
    /// Controller index for `SelectController`.
    pub controller: u8,
}

/// What an operator (or `mbfc run`, or `mbfc ctl`) asks of the supervisor;
/// the supervisor decides and passes it on to the servo as a ModeCommand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::OperatorCommand.v1")]
#[repr(C)]
pub struct OperatorCommand {
    pub seq: u64,
    pub t_ns: u64,
    /// [`ModeRequest`] as u8.
    pub request: u8,
    /// Controller index for `SelectController`.
    pub controller: u8,
}

/// The system state the supervisor owns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SystemState {
    Init = 0,
    Standby = 1,
    Enabled = 2,
    Fault = 3,
    SafeStop = 4,
}

impl SystemState {
    pub const ALL: [SystemState; 5] = [
        SystemState::Init,
        SystemState::Standby,
        SystemState::Enabled,
        SystemState::Fault,
        SystemState::SafeStop,
    ];

    pub fn from_u8(v: u8) -> Option<SystemState> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            SystemState::Init => "Init",
            SystemState::Standby => "Standby",
            SystemState::Enabled => "Enabled",
            SystemState::Fault => "Fault",
            SystemState::SafeStop => "SafeStop",
        }
    }
}

/// Liveness bits of [`SupervisorStatus::alive`].
pub mod alive {
    pub const SERVO: u8 = 1 << 0;
    pub const MASTER: u8 = 1 << 1;
    pub const LOGGER: u8 = 1 << 2;
}

/// Length of the reason text in [`SupervisorStatus`].
pub const REASON_LEN: usize = 64;

/// The supervisor's state, published at ≥ 100 Hz; it is also the servo's heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::SupervisorStatus.v1")]
#[repr(C)]
pub struct SupervisorStatus {
    pub seq: u64,
    pub t_ns: u64,
    /// Passivity observer energy, J.
    pub passivity_energy_j: f64,
    /// [`SystemState`] as u8.
    pub state: u8,
    /// [`alive`] bits.
    pub alive: u8,
    #[serde(skip)]
    pub reason_len: u8,
    /// Why the state is what it is (UTF-8, `reason_len` bytes; logged as text).
    #[serde(serialize_with = "reason_text")]
    pub reason: [u8; REASON_LEN],
}

/// The reason as text: the bytes before the first NUL (`set_reason` zeroes the rest).
fn reason_text<S: serde::Serializer>(bytes: &[u8; REASON_LEN], s: S) -> Result<S::Ok, S::Error> {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(REASON_LEN);
    s.serialize_str(&String::from_utf8_lossy(&bytes[..end]))
}

impl Default for SupervisorStatus {
    fn default() -> Self {
        SupervisorStatus {
            seq: 0,
            t_ns: 0,
            passivity_energy_j: 0.0,
            state: SystemState::Init as u8,
            alive: 0,
            reason_len: 0,
            reason: [0; REASON_LEN],
        }
    }
}

impl SupervisorStatus {
    /// Set the reason, cut at a character boundary to fit.
    pub fn set_reason(&mut self, text: &str) {
        let mut end = text.len().min(REASON_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.reason = [0; REASON_LEN];
        self.reason[..end].copy_from_slice(&text.as_bytes()[..end]);
        self.reason_len = end as u8;
    }

    pub fn reason(&self) -> &str {
        let len = (self.reason_len as usize).min(REASON_LEN);
        std::str::from_utf8(&self.reason[..len]).unwrap_or("")
    }
}

/// Percentiles of a timing histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
pub struct Percentiles {
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

/// The servo's timing over the last window (about 1 s), published by its
/// housekeeping thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::TimingReport.v1")]
#[repr(C)]
pub struct TimingReport {
    pub seq: u64,
    pub t_ns: u64,
    pub window_cycles: u64,
    pub total_cycles: u64,
    pub lateness: Percentiles,
    pub compute: Percentiles,
    pub period: Percentiles,
    /// Totals since start.
    pub skipped_periods: u64,
    pub overruns: u64,
    pub commands_rejected: u64,
    pub commands_stale: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_are_versioned() {
        // SAFETY: type_name only returns the attribute string.
        let names = unsafe {
            [
                ServoState::type_name(),
                ForceCommand::type_name(),
                ModeCommand::type_name(),
                SupervisorStatus::type_name(),
                TimingReport::type_name(),
                HandState::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("mbfc::") && n.contains(".v"), "{n}");
        }
    }

    #[test]
    fn hand_state_is_fixed_size_and_its_source_round_trips() {
        // 3 u64 + 2 u8 (padded to 8) + 3 arrays of TASK_DIM f64 + 4 f64.
        assert_eq!(
            std::mem::size_of::<HandState>(),
            3 * 8 + 8 + 3 * TASK_DIM * 8 + 4 * 8
        );
        for s in [HandSource::Simulated, HandSource::Device] {
            assert_eq!(HandSource::from_u8(s as u8), Some(s));
        }
        assert_eq!(HandSource::from_u8(7), None);
    }

    #[test]
    fn reason_is_cut_at_a_char_boundary() {
        let mut s = SupervisorStatus::default();
        let long = "é".repeat(40);
        s.set_reason(&long);
        assert!(s.reason().len() <= REASON_LEN);
        assert!(s.reason().chars().all(|c| c == 'é'));
        s.set_reason("servo lost");
        assert_eq!(s.reason(), "servo lost");
    }
}

/// Every message carries a sequence number and a CLOCK_MONOTONIC publish time.
pub trait Sequenced {
    fn seq(&self) -> u64;
    fn t_ns(&self) -> u64;
}

macro_rules! sequenced {
    ($($t:ty),*) => {$(
        impl Sequenced for $t {
            fn seq(&self) -> u64 {
                self.seq
            }
            fn t_ns(&self) -> u64 {
                self.t_ns
            }
        }
    )*};
}
sequenced!(
    ServoState,
    ForceCommand,
    ModeCommand,
    OperatorCommand,
    SupervisorStatus,
    TimingReport,
    HandState
);

/// For compatibility tests only: the ServoState layout under the next
/// version's name, as a process built from a newer tree would carry it.
#[doc(hidden)]
pub mod testing {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
    #[type_name("mbfc::ServoState.v2")]
    #[repr(C)]
    pub struct ServoStateNextVersion(pub ServoState);

    impl Sequenced for ServoStateNextVersion {
        fn seq(&self) -> u64 {
            self.0.seq
        }
        fn t_ns(&self) -> u64 {
            self.0.t_ns
        }
    }
}
