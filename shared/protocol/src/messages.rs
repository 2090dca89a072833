use crate::wire::wire;
use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

/// Joint arrays hold up to this many joints; `dof` says how many are used.
pub const MAX_JOINTS: usize = 7;
/// Task-space arrays hold up to this many axes; `task_dim` says how many are used.
pub const TASK_DIM: usize = 3;

/// An enum carried in messages as a `u8`: its variants, codes and names in
/// one list, and `ALL`, `from_u8` and `name` made from it.
macro_rules! code_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $($(#[$vmeta:meta])* $variant:ident = $code:literal => $text:literal,)+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(u8)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $code,)+
        }

        impl $name {
            /// Every value, in the order of their codes.
            pub const ALL: [$name; [$($code),+].len()] = [$($name::$variant),+];

            /// The value of a message's code; `None` for a code of no value.
            pub fn from_u8(code: u8) -> Option<$name> {
                match code {
                    $($code => Some($name::$variant),)+
                    _ => None,
                }
            }

            /// For logs and summaries.
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }
        }
    };
}

/// A set of bits carried in messages: the constants and their names in
/// one list, and `NAMES` and `describe` made from it.
macro_rules! bit_set {
    (
        $(#[$meta:meta])*
        pub mod $name:ident: $ty:ty {
            $($(#[$bmeta:meta])* $bit:ident = 1 << $shift:literal => $text:literal,)+
        }
    ) => {
        $(#[$meta])*
        pub mod $name {
            $($(#[$bmeta])* pub const $bit: $ty = 1 << $shift;)+

            /// Every bit with its name, in bit order.
            pub const NAMES: [($ty, &str); [$($shift),+].len()] = [$(($bit, $text)),+];

            /// Names of the bits set, for logs.
            pub fn describe(bits: $ty) -> impl Iterator<Item = &'static str> {
                NAMES
                    .iter()
                    .filter(move |(b, _)| bits & b != 0)
                    .map(|(_, n)| *n)
            }
        }
    };
}

code_enum! {
    /// The servo's operating mode.
    pub enum ServoMode {
        /// Torque off (zero), robot back-drivable, waiting for enable.
        Standby = 0 => "standby",
        /// Force control running.
        Enabled = 1 => "enabled",
        /// Zero Fd, damping, then torque off.
        SafeStop = 2 => "safe-stop",
        /// Latched fault: torque off until a reset.
        Fault = 3 => "fault",
        /// The process is shutting down; torque off.
        Off = 4 => "off",
    }
}

bit_set! {
    /// Fault bits of [`ServoState::faults`]: why the servo stopped.
    pub mod fault: u32 {
        /// Measured end-effector force over the limit.
        FORCE_LIMIT = 1 << 0 => "force-limit",
        /// A joint faster than the limit.
        JOINT_SPEED = 1 << 1 => "joint-speed",
        /// No supervisor heartbeat within its timeout.
        HEARTBEAT_LOST = 1 << 2 => "heartbeat-lost",
        /// A sensor reading that is NaN or infinite.
        SENSOR_INVALID = 1 << 3 => "sensor-invalid",
        /// The supervisor asked for a safe stop.
        SUPERVISOR_STOP = 1 << 4 => "supervisor-stop",
        /// Robot I/O: a drive's process data missing for several cycles.
        IO_MISSED_FEEDBACK = 1 << 5 => "io-missed-feedback",
        /// Robot I/O: a drive reported an emergency (EMCY) or fault state.
        IO_DRIVE_FAULT = 1 << 6 => "io-drive-fault",
        /// Robot I/O: a drive's heartbeat stopped, or it rebooted unexpectedly.
        IO_HEARTBEAT = 1 << 7 => "io-heartbeat",
        /// Robot I/O: the bus is off or error passive.
        IO_BUS = 1 << 8 => "io-bus",
        /// Robot I/O: any other failure of the backend.
        IO_OTHER = 1 << 9 => "io-other",
        /// The end effector left the configured workspace.
        WORKSPACE = 1 << 10 => "workspace",
        /// A sensor reading that did not change for too long (stuck or dropped out).
        SENSOR_STALE = 1 << 11 => "sensor-stale",
        /// The process that started the servo (`mbfc run`) died: SIGHUP.
        PARENT_LOST = 1 << 12 => "parent-lost",
        /// The servo's cycle came longer than `servo.max_period_ms` after the
        /// previous one (the thread stalled): too long a step to integrate.
        PERIOD_TOO_LONG = 1 << 13 => "period-too-long",
        /// The remote master's port claimed more input energy than the
        /// channel can carry (`network.max_channel_power_w`), repeatedly:
        /// its commands are refused until a reset.
        CHANNEL_ENERGY = 1 << 14 => "channel-energy",
    }
}

bit_set! {
    /// Condition bits of [`ServoState::flags`]: not faults, but what the servo is doing.
    pub mod flag: u32 {
        /// No fresh valid ForceCommand: Fd is ramping (or has ramped) to zero.
        COMMAND_STALE = 1 << 0 => "command-stale",
        /// Running without a supervisor (benchmarks).
        STANDALONE = 1 << 1 => "standalone",
        /// The I/O backend is a simulator.
        SIMULATED = 1 << 2 => "simulated",
        /// This cycle's ForceCommand was rejected (NaN, Inf or out of range).
        COMMAND_REJECTED = 1 << 3 => "command-rejected",
    }
}

/// The servo's state, published every cycle.
///
/// ```
/// use mbfc_protocol::{ServoMode, ServoState, fault, flag};
///
/// let state = ServoState::default();
/// assert_eq!(ServoMode::from_u8(state.mode), Some(ServoMode::Standby));
/// assert!(state.cmd_age_ms.is_infinite(), "no command yet");
/// assert!(state.energy_j.is_nan(), "no simulator audit");
///
/// // Faults and flags are bit sets with names for logs.
/// let state = ServoState {
///     faults: fault::FORCE_LIMIT | fault::HEARTBEAT_LOST,
///     flags: flag::SIMULATED,
///     ..state
/// };
/// let why: Vec<_> = fault::describe(state.faults).collect();
/// assert_eq!(why, ["force-limit", "heartbeat-lost"]);
/// assert_eq!(flag::describe(state.flags).collect::<Vec<_>>(), ["simulated"]);
/// ```
///
/// Units and frames: joint arrays are in joint space, ordered base to tool
/// (rad, rad/s and N m for a revolute joint, m, m/s and N for a prismatic
/// one; torques on the output side of the gears); task arrays are in the
/// robot's base frame, its first `task_dim` axes (x, y for the planar task,
/// x, y, z for the translational one), in m, m/s and N. Entries past `dof`
/// or `task_dim` are zero. Times are CLOCK_MONOTONIC of the servo's PC, ns.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::ServoState.v4")]
#[repr(C)]
pub struct ServoState {
    /// This state's sequence number: 0 for the first cycle, + 1 each cycle.
    pub seq: u64,
    /// CLOCK_MONOTONIC at the start of this cycle's work (the wake-up), ns.
    pub t_ns: u64,
    /// The `seq` of the [`ForceCommand`] used this cycle (0: none yet).
    pub cmd_seq: u64,
    /// Wake-up lateness against the intended deadline, ns.
    pub lateness_ns: u64,
    /// This cycle's compute time, from the wake-up until the state is filled in, ns.
    pub compute_ns: u64,
    /// Periods skipped since start (cycles whose deadline passed unserved).
    pub skipped_periods: u64,
    /// ForceCommands rejected since start (NaN, Inf, out of range, out of stream).
    pub commands_rejected: u64,
    /// Times since start the command went stale (no fresh valid ForceCommand).
    pub commands_stale: u64,
    /// Of the rejected: from a second command stream while the first was
    /// fresh, or with a sequence number not above the stream's last.
    pub commands_out_of_stream: u64,
    /// Of the rejected: the remote master's E_in fell, was not finite, or
    /// rose faster than the channel's power bound allows.
    pub energy_claims_refused: u64,
    /// [`fault`] bits, latched until a reset.
    pub faults: u32,
    /// [`flag`] bits: this cycle's conditions.
    pub flags: u32,
    /// [`ServoMode`] as u8.
    pub mode: u8,
    /// Controller index (matched 0, point-mass 1, p1 2, p2 3).
    pub controller: u8,
    /// Joints used in the joint arrays (N ≤ [`MAX_JOINTS`]).
    pub dof: u8,
    /// Axes used in the task arrays (D ≤ [`TASK_DIM`]).
    pub task_dim: u8,
    /// Age of the command used, ms, on this PC's clock (infinite when none).
    pub cmd_age_ms: f64,
    /// Simulator energy audit D(t), J (NaN on real hardware).
    pub energy_j: f64,
    /// Measured joint positions q, rad (m for a prismatic joint).
    pub q: [f64; MAX_JOINTS],
    /// Measured joint velocities q̇, rad/s (m/s for a prismatic joint).
    pub qd: [f64; MAX_JOINTS],
    /// The reference model's joint velocity q̇m, rad/s (m/s for a prismatic
    /// joint); zero for a controller without a model.
    pub qm_dot: [f64; MAX_JOINTS],
    /// Commanded joint torques τ, N m (N for a prismatic joint), output side
    /// of the gears.
    pub tau: [f64; MAX_JOINTS],
    /// End-effector (tool point) position x, m, base frame.
    pub x: [f64; TASK_DIM],
    /// End-effector velocity ẋ = J q̇, m/s, base frame.
    pub xd: [f64; TASK_DIM],
    /// Measured force Fe, N, base frame: what the robot applies to the
    /// environment.
    pub fe: [f64; TASK_DIM],
    /// The desired force Fd applied this cycle, N, base frame: the
    /// command's, or with the coupling at the servo the coupling force after
    /// the passivity damper; ramped toward zero while the command is stale,
    /// zero unless enabled.
    pub fd: [f64; TASK_DIM],
    /// Coupling at the servo ([`CommandKind::Motion`], the master at
    /// another site): the coupling force before the passivity damper, N,
    /// base frame (the master's hand feels its reverse). Zero when the
    /// master sends Fd, as are the other coupling and port fields below.
    pub coupling_force: [f64; TASK_DIM],
    /// The distance of the command the robot is pulled to from the
    /// master's newest position received, m (the drift while the
    /// passivity controller holds motion back).
    pub coupling_drift_m: f64,
    /// The servo's port of the channel: energy in (from this site into
    /// the channel) so far, J, non-decreasing.
    pub port_e_in: f64,
    /// The servo's port: energy the channel delivered here so far, before
    /// the damper, J, non-decreasing.
    pub port_e_out: f64,
    /// The servo's port: energy its damper dissipated so far, J, non-decreasing.
    pub port_e_diss: f64,
    /// The master port's input energy, the largest received so far, J.
    pub port_peer_e_in: f64,
    /// For `mbfc replay`, which steps the core again over a log: this
    /// cycle's period, ns (skipped periods included). The robot's readings
    /// the core read are `q`, `qd`, `fe` and `energy_j` above (as read,
    /// before any filtering).
    pub period_ns: u64,
    /// For `mbfc replay`: the core's time zero (CLOCK_MONOTONIC when it was
    /// made), ns.
    pub core_start_ns: u64,
    /// The stream of the newest ForceCommand received this cycle, taken or
    /// rejected (0: none received).
    pub rx_cmd_stream: u64,
    /// The `seq` of the newest ForceCommand received this cycle, taken or
    /// rejected (0: none received).
    pub rx_cmd_seq: u64,
    /// The last ModeCommand handled (its seq; 0: none yet).
    pub mode_cmd_seq: u64,
    /// [`input`] bits, and the count of ModeCommands handled this cycle
    /// ([`input::mode_commands`]).
    pub inputs: u32,
    /// The robot I/O's read failed this cycle: [`input::encode_io_fault`]'s
    /// code (0: the read succeeded).
    pub io_fault: u32,
}

/// [`ServoState::inputs`]: what reached the core this cycle besides the
/// robot's readings and the commands.
pub mod input {
    /// A SupervisorStatus (heartbeat) was received.
    pub const HEARTBEAT: u32 = 1 << 0;
    /// The parent was found lost (SIGHUP) this cycle.
    pub const PARENT_LOST: u32 = 1 << 1;
    /// ModeCommands handled this cycle: `(inputs >> MODE_COMMANDS_SHIFT) & 0xff`.
    pub const MODE_COMMANDS_SHIFT: u32 = 8;

    /// The count of ModeCommands handled in a cycle, from `inputs`.
    pub fn mode_commands(inputs: u32) -> u32 {
        (inputs >> MODE_COMMANDS_SHIFT) & 0xff
    }

    /// `inputs` with the count of ModeCommands (saturating at 255).
    pub fn with_mode_commands(inputs: u32, n: u32) -> u32 {
        (inputs & !(0xff << MODE_COMMANDS_SHIFT)) | (n.min(0xff) << MODE_COMMANDS_SHIFT)
    }

    /// A robot I/O fault as a code: kind (1..=5) in bits 0..8, a node in
    /// 8..16, a drive's error code in 16..32. The kinds: 1 missed feedback,
    /// 2 drive fault, 3 heartbeat, 4 bus, 5 other.
    pub fn encode_io_fault(kind: u8, node: u8, code: u16) -> u32 {
        kind as u32 | (node as u32) << 8 | (code as u32) << 16
    }

    /// The (kind, node, code) of [`encode_io_fault`]'s code.
    pub fn decode_io_fault(v: u32) -> (u8, u8, u16) {
        (v as u8, (v >> 8) as u8, (v >> 16) as u16)
    }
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
            commands_out_of_stream: 0,
            energy_claims_refused: 0,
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
            coupling_force: [0.0; TASK_DIM],
            coupling_drift_m: 0.0,
            port_e_in: 0.0,
            port_e_out: 0.0,
            port_e_diss: 0.0,
            port_peer_e_in: 0.0,
            period_ns: 0,
            core_start_ns: 0,
            rx_cmd_stream: 0,
            rx_cmd_seq: 0,
            mode_cmd_seq: 0,
            inputs: 0,
            io_fault: 0,
        }
    }
}

wire!(ServoState = "mbfc::ServoState.v4" {
    seq: u64,
    t_ns: u64,
    cmd_seq: u64,
    lateness_ns: u64,
    compute_ns: u64,
    skipped_periods: u64,
    commands_rejected: u64,
    commands_stale: u64,
    commands_out_of_stream: u64,
    energy_claims_refused: u64,
    faults: u32,
    flags: u32,
    mode: u8,
    controller: u8,
    dof: u8,
    task_dim: u8,
    cmd_age_ms: f64,
    energy_j: f64,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    qm_dot: [f64; MAX_JOINTS],
    tau: [f64; MAX_JOINTS],
    x: [f64; TASK_DIM],
    xd: [f64; TASK_DIM],
    fe: [f64; TASK_DIM],
    fd: [f64; TASK_DIM],
    coupling_force: [f64; TASK_DIM],
    coupling_drift_m: f64,
    port_e_in: f64,
    port_e_out: f64,
    port_e_diss: f64,
    port_peer_e_in: f64,
    period_ns: u64,
    core_start_ns: u64,
    rx_cmd_stream: u64,
    rx_cmd_seq: u64,
    mode_cmd_seq: u64,
    inputs: u32,
    io_fault: u32,
});

code_enum! {
    /// What a [`ForceCommand`] asks of the servo.
    pub enum CommandKind {
        /// Apply `fd`: the master computed the coupling (one PC, or the
        /// master-site baseline across a network).
        Force = 0 => "force",
        /// Couple to the master's motion `x_master`/`xd_master` in the
        /// servo's own cycle (the master at another site); `fd` is unused and
        /// `e_in` is the master port's input energy for the servo's
        /// passivity controller.
        Motion = 1 => "motion",
    }
}

/// The teleop master's desired force for the slave, or its motion to couple
/// to ([`CommandKind`]), with the master's own motion.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::ForceCommand.v3")]
#[repr(C)]
pub struct ForceCommand {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the master sent it, ns (a bridge restamps it
    /// onto the receiving PC's clock, less the link's delay).
    pub t_ns: u64,
    /// The master process's stream: a random id drawn at its start. The
    /// servo follows one stream at a time, and a new one only once the
    /// old one has gone stale.
    pub stream: u64,
    /// The ServoState this command answers (0: none).
    pub state_seq: u64,
    /// Axes used in the task arrays (D ≤ [`TASK_DIM`]); the rest are zero.
    pub task_dim: u8,
    /// [`CommandKind`] as u8.
    pub kind: u8,
    /// Desired force Fd the robot should apply to the environment, N, the
    /// slave's base frame ([`CommandKind::Force`]; unused for `Motion`).
    pub fd: [f64; TASK_DIM],
    /// The master's position, mapped onto the slave's task frame (its base
    /// frame), m.
    pub x_master: [f64; TASK_DIM],
    /// The master's velocity, mapped onto the slave's task frame, m/s.
    pub xd_master: [f64; TASK_DIM],
    /// The master port's input energy so far, J, non-decreasing: what the
    /// servo's port bounds its output with.
    pub e_in: f64,
    /// The master port's output energy so far (before its damper), J; for
    /// logs and the run's figures.
    pub e_out: f64,
    /// The energy the master port's damper dissipated so far, J; for logs.
    pub e_diss: f64,
    /// The servo port's input energy as the master received it, J; for logs.
    pub peer_e_in: f64,
    /// The force on the operator's hand (after the master port's damper),
    /// N, the slave's task frame, for logs and a haptic device; for a
    /// position source, what it would feel.
    pub hand_force: [f64; TASK_DIM],
}

code_enum! {
    /// Who produced a [`HandState`].
    pub enum HandSource {
        /// The master process's simulated hand (`master.hand = "impedance"`) or
        /// position-source profile.
        Simulated = 0 => "simulated",
        /// A real haptic device's driver.
        Device = 1 => "device",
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
/// A device driver publishes one per servo cycle (1 kHz) on
/// [`crate::HAND_DEVICE`] of the master site's domain, with its measured
/// `x`/`xd` and `source = Device` (`force`: what it is rendering, for logs).
/// The master (`master.hand = "device"`) moves with the newest sample and
/// answers every cycle on [`crate::MASTER_HAND`] with the force to display,
/// `force_seq` the ServoState it answers; it holds the hand's last position
/// when samples stop (`master.device_lost_ms`) and refuses samples that are
/// not finite or not from a device. A minimal driver loop
/// (`examples/haptic_device.rs` is a runnable one):
///
/// ```text
/// loop every 1 ms:
///     (x, xd) = device.read()                      // handle position, velocity
///     state = HandState { seq: seq += 1, t_ns: now(), source: Device as u8,
///                         task_dim: 2, x, xd, force: last_force, ..Default }
///     publisher.send(state)                        // mbfc/master/hand_device
///     if let Some(answer) = subscriber.receive_newest():   // mbfc/master/hand
///         last_force = answer.force                // render it, saturated by the device
///     device.render(last_force)
/// ```
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::HandState.v1")]
#[repr(C)]
pub struct HandState {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC of the sample at the publisher (only its own site's clock).
    pub t_ns: u64,
    /// The slave-site sample whose force this carries (0: none yet).
    pub force_seq: u64,
    /// Axes used in the task arrays (D ≤ [`TASK_DIM`]); the rest are zero.
    pub task_dim: u8,
    /// [`HandSource`] as u8.
    pub source: u8,
    /// The hand's (the device handle's) position, m, the slave's task frame.
    pub x: [f64; TASK_DIM],
    /// The hand's velocity, m/s, the slave's task frame.
    pub xd: [f64; TASK_DIM],
    /// The force the teleoperator applies to the hand, N, the slave's task
    /// frame (after the master port's damper; a device's sample: what it renders).
    pub force: [f64; TASK_DIM],
    /// The master port's input energy so far, J, non-decreasing.
    pub e_in: f64,
    /// The master port's output energy so far (before its damper), J.
    pub e_out: f64,
    /// The energy the master port's damper dissipated so far, J.
    pub e_diss: f64,
    /// The slave port's input energy, the largest received so far, J.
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

wire!(HandState = "mbfc::HandState.v1" {
    seq: u64,
    t_ns: u64,
    force_seq: u64,
    task_dim: u8,
    source: u8,
    x: [f64; TASK_DIM],
    xd: [f64; TASK_DIM],
    force: [f64; TASK_DIM],
    e_in: f64,
    e_out: f64,
    e_diss: f64,
    peer_e_in: f64,
});

wire!(ForceCommand = "mbfc::ForceCommand.v3" {
    seq: u64,
    t_ns: u64,
    stream: u64,
    state_seq: u64,
    task_dim: u8,
    kind: u8,
    fd: [f64; TASK_DIM],
    x_master: [f64; TASK_DIM],
    xd_master: [f64; TASK_DIM],
    e_in: f64,
    e_out: f64,
    e_diss: f64,
    peer_e_in: f64,
    hand_force: [f64; TASK_DIM],
});

code_enum! {
    /// What the supervisor asks of the servo.
    pub enum ModeRequest {
        /// Start force control (from standby).
        Enable = 1 => "enable",
        /// Torque off, back to standby.
        Disable = 2 => "disable",
        /// Zero Fd, damping, then torque off.
        SafeStop = 3 => "safe-stop",
        /// Clear a latched fault (back to standby).
        ResetFault = 4 => "reset-fault",
        /// Switch to the controller given with the request.
        SelectController = 5 => "select-controller",
    }
}

/// What the supervisor asks of the servo: a mode change or a controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::ModeCommand.v1")]
#[repr(C)]
pub struct ModeCommand {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the supervisor sent it, ns.
    pub t_ns: u64,
    /// [`ModeRequest`] as u8.
    pub request: u8,
    /// Controller index for `SelectController`.
    pub controller: u8,
}

// On shared memory only (no wire encoding), but logged: its fields for the
// log's readers.
crate::wire::fields!(ModeCommand {
    seq,
    t_ns,
    request,
    controller
});

/// What an operator (or `mbfc run`, or `mbfc ctl`) asks of the supervisor;
/// the supervisor decides and passes it on to the servo as a ModeCommand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::OperatorCommand.v1")]
#[repr(C)]
pub struct OperatorCommand {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when it was sent, ns.
    pub t_ns: u64,
    /// [`ModeRequest`] as u8.
    pub request: u8,
    /// Controller index for `SelectController`.
    pub controller: u8,
}

wire!(OperatorCommand = "mbfc::OperatorCommand.v1" {
    seq: u64,
    t_ns: u64,
    request: u8,
    controller: u8,
});

code_enum! {
    /// The system state the supervisor owns.
    pub enum SystemState {
        /// Starting: no state from the servo yet (or it shut down).
        Init = 0 => "Init",
        /// Ready, torque off, waiting for enable.
        Standby = 1 => "Standby",
        /// Force control running.
        Enabled = 2 => "Enabled",
        /// A fault latched: torque off until a reset.
        Fault = 3 => "Fault",
        /// Stopping safely: Fd to zero, damping, then torque off.
        SafeStop = 4 => "SafeStop",
    }
}

bit_set! {
    /// Liveness bits of [`SupervisorStatus::alive`].
    pub mod alive: u8 {
        /// The servo's states arrive (within its timeout).
        SERVO = 1 << 0 => "servo",
        /// The master's commands arrive.
        MASTER = 1 << 1 => "master",
        /// The logger is alive.
        LOGGER = 1 << 2 => "logger",
    }
}

/// Length of the reason text in [`SupervisorStatus`].
pub const REASON_LEN: usize = 64;

/// The supervisor's state, published at ≥ 100 Hz; it is also the servo's heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::SupervisorStatus.v1")]
#[repr(C)]
pub struct SupervisorStatus {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the supervisor published it, ns.
    pub t_ns: u64,
    /// Passivity observer energy, J.
    pub passivity_energy_j: f64,
    /// [`SystemState`] as u8.
    pub state: u8,
    /// [`alive`] bits.
    pub alive: u8,
    /// Bytes of `reason` used (≤ [`REASON_LEN`]).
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

    /// The reason as text (empty if it is not UTF-8).
    pub fn reason(&self) -> &str {
        let len = (self.reason_len as usize).min(REASON_LEN);
        std::str::from_utf8(&self.reason[..len]).unwrap_or("")
    }
}

wire!(SupervisorStatus = "mbfc::SupervisorStatus.v1" {
    seq: u64,
    t_ns: u64,
    passivity_energy_j: f64,
    state: u8,
    alive: u8,
    reason_len: u8,
    reason: [u8; REASON_LEN],
});

/// Percentiles of a timing histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
pub struct Percentiles {
    /// Median, ns.
    pub p50: u64,
    /// 90th percentile, ns.
    pub p90: u64,
    /// 99th percentile, ns.
    pub p99: u64,
    /// 99.9th percentile, ns.
    pub p999: u64,
    /// Largest value, ns.
    pub max: u64,
}

/// The servo's timing over the last window (about 1 s), published by its
/// housekeeping thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[type_name("mbfc::TimingReport.v1")]
#[repr(C)]
pub struct TimingReport {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the report was published, ns.
    pub t_ns: u64,
    /// Servo cycles in this window.
    pub window_cycles: u64,
    /// Servo cycles since start.
    pub total_cycles: u64,
    /// Wake-up lateness against the deadline over the window, ns.
    pub lateness: Percentiles,
    /// Compute time per cycle over the window, ns.
    pub compute: Percentiles,
    /// Time between successive wake-ups over the window, ns.
    pub period: Percentiles,
    /// Periods skipped since start.
    pub skipped_periods: u64,
    /// Cycles since start whose work ended after the next deadline.
    pub overruns: u64,
    /// ForceCommands rejected since start.
    pub commands_rejected: u64,
    /// Times since start the command went stale.
    pub commands_stale: u64,
}

/// Which site a bridge serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SiteRole {
    /// The robot's site: servo, supervisor, logger.
    Slave = 0,
    /// The operator's site: the master.
    Master = 1,
}

impl SiteRole {
    /// The role of a message's code; `None` for a code of no role.
    pub fn from_u8(v: u8) -> Option<SiteRole> {
        match v {
            0 => Some(SiteRole::Slave),
            1 => Some(SiteRole::Master),
            _ => None,
        }
    }

    /// For logs and summaries.
    pub fn name(self) -> &'static str {
        match self {
            SiteRole::Slave => "slave",
            SiteRole::Master => "master",
        }
    }

    /// The site at the other end of the link.
    pub fn other(self) -> SiteRole {
        match self {
            SiteRole::Slave => SiteRole::Master,
            SiteRole::Master => SiteRole::Slave,
        }
    }
}

/// The state of the peer site in [`LinkStatus::peer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum PeerState {
    /// Nothing received from the other site yet.
    NotSeen = 0,
    /// Messages arrive.
    Up = 1,
    /// Nothing for longer than the bridge's `peer_lost_ms`.
    Lost = 2,
    /// The peer sends another version of a message: refused (see the note).
    Refused = 3,
}

impl PeerState {
    /// The state of a message's code; `None` for a code of no state.
    pub fn from_u8(v: u8) -> Option<PeerState> {
        Some(match v {
            0 => PeerState::NotSeen,
            1 => PeerState::Up,
            2 => PeerState::Lost,
            3 => PeerState::Refused,
            _ => return None,
        })
    }

    /// For status displays.
    pub fn name(self) -> &'static str {
        match self {
            PeerState::NotSeen => "not seen",
            PeerState::Up => "up",
            PeerState::Lost => "LOST",
            PeerState::Refused => "REFUSED",
        }
    }
}

/// Length of the note in [`LinkStatus`].
pub const LINK_NOTE_LEN: usize = 96;

/// A bridge's view of the link to the other site, published on its own
/// domain about ten times a second. Everything in it is measured on this
/// PC's clock: the round trip by an echo the bridge sends and gets back,
/// the peer's age from local receive times.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[type_name("mbfc::LinkStatus.v2")]
#[repr(C)]
pub struct LinkStatus {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the bridge published it, ns.
    pub t_ns: u64,
    /// The newest round trip, ns (0: none measured yet).
    pub rtt_ns: u64,
    /// The largest round trip so far, ns.
    pub rtt_max_ns: u64,
    /// Round trips measured so far.
    pub rtt_samples: u64,
    /// Since the last message from the peer (ns; u64::MAX: never).
    pub rx_age_ns: u64,
    /// Messages sent to the peer.
    pub sent: u64,
    /// Messages received from the peer and forwarded on this site's domain.
    pub forwarded: u64,
    /// Refused: behind their stream by more than `bridge.late_ms` (a stalled
    /// link flushing).
    pub late: u64,
    /// Refused: not newer than the last one forwarded of their stream.
    pub out_of_order: u64,
    /// Gaps in the streams' sequence numbers (lost on the way).
    pub lost: u64,
    /// Refused: another version of a message (the note names both).
    pub refused: u64,
    /// Dropped by the network emulation (`network.loss`, partitions).
    pub emulated_drops: u64,
    /// Refused: sent by another bridge than the peer this one follows (a
    /// second master, or anyone else on the keys).
    pub foreign: u64,
    /// How many such foreign senders there were.
    pub foreign_senders: u64,
    /// The peer bridge this one follows (its sender id; 0: none yet).
    pub peer_sender: u64,
    /// [`SiteRole`] of this bridge, as u8.
    pub site: u8,
    /// [`PeerState`] of the other site, as u8.
    pub peer: u8,
    /// Bytes of `note` used (≤ [`LINK_NOTE_LEN`]).
    #[serde(skip)]
    pub note_len: u8,
    /// Why the peer is refused (UTF-8, `note_len` bytes; logged as text).
    #[serde(serialize_with = "note_text")]
    pub note: [u8; LINK_NOTE_LEN],
}

fn note_text<S: serde::Serializer>(bytes: &[u8; LINK_NOTE_LEN], s: S) -> Result<S::Ok, S::Error> {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(LINK_NOTE_LEN);
    s.serialize_str(&String::from_utf8_lossy(&bytes[..end]))
}

impl Default for LinkStatus {
    fn default() -> Self {
        LinkStatus {
            seq: 0,
            t_ns: 0,
            rtt_ns: 0,
            rtt_max_ns: 0,
            rtt_samples: 0,
            rx_age_ns: u64::MAX,
            sent: 0,
            forwarded: 0,
            late: 0,
            out_of_order: 0,
            lost: 0,
            refused: 0,
            emulated_drops: 0,
            foreign: 0,
            foreign_senders: 0,
            peer_sender: 0,
            site: SiteRole::Slave as u8,
            peer: PeerState::NotSeen as u8,
            note_len: 0,
            note: [0; LINK_NOTE_LEN],
        }
    }
}

impl LinkStatus {
    /// Set the note, cut at a character boundary to fit.
    pub fn set_note(&mut self, text: &str) {
        let mut end = text.len().min(LINK_NOTE_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.note = [0; LINK_NOTE_LEN];
        self.note[..end].copy_from_slice(&text.as_bytes()[..end]);
        self.note_len = end as u8;
    }

    /// The note as text (empty if it is not UTF-8).
    pub fn note(&self) -> &str {
        let len = (self.note_len as usize).min(LINK_NOTE_LEN);
        std::str::from_utf8(&self.note[..len]).unwrap_or("")
    }

    /// [`LinkStatus::peer`] decoded (an unknown code reads as not seen).
    pub fn peer_state(&self) -> PeerState {
        PeerState::from_u8(self.peer).unwrap_or(PeerState::NotSeen)
    }

    /// One line for status displays.
    pub fn describe(&self) -> String {
        let rtt = if self.rtt_samples == 0 {
            "rtt —".to_string()
        } else {
            format!("rtt {:.1} ms", self.rtt_ns as f64 * 1e-6)
        };
        let mut s = format!(
            "link {} {rtt}, late {} lost {} refused {}",
            self.peer_state().name(),
            self.late,
            self.lost,
            self.refused
        );
        if self.foreign > 0 {
            s.push_str(&format!(
                ", foreign {} from {} sender(s)",
                self.foreign, self.foreign_senders
            ));
        }
        if self.note_len > 0 {
            s.push_str(": ");
            s.push_str(self.note());
        }
        s
    }
}

/// The bridges' round-trip probe, on the network only: a bridge sends a
/// request with its own clock's time, the peer sends it back unchanged, and
/// the requester subtracts on its own clock. No clock is compared with
/// another PC's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("mbfc::BridgeEcho.v1")]
#[repr(C)]
pub struct BridgeEcho {
    /// Sequence number, + 1 per message of the sender's stream.
    pub seq: u64,
    /// The requester's CLOCK_MONOTONIC when it sent the request.
    pub t_ns: u64,
    /// 0: a request; 1: the answer to one.
    pub reply: u8,
}

wire!(BridgeEcho = "mbfc::BridgeEcho.v1" {
    seq: u64,
    t_ns: u64,
    reply: u8,
});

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
                LinkStatus::type_name(),
                BridgeEcho::type_name(),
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
    fn codes_round_trip_and_unknown_codes_are_none() {
        for m in ServoMode::ALL {
            assert_eq!(ServoMode::from_u8(m as u8), Some(m));
        }
        for r in ModeRequest::ALL {
            assert_eq!(ModeRequest::from_u8(r as u8), Some(r));
        }
        for s in SystemState::ALL {
            assert_eq!(SystemState::from_u8(s as u8), Some(s));
        }
        assert_eq!(ModeRequest::from_u8(0), None);
        assert_eq!(ServoMode::from_u8(5), None);
        assert_eq!(ServoMode::SafeStop.name(), "safe-stop");
        assert_eq!(ModeRequest::ALL.len(), 5);
    }

    #[test]
    fn bit_names_cover_every_bit_once() {
        let all = fault::NAMES.iter().fold(0, |acc, (b, _)| {
            assert_eq!(acc & b, 0, "bit {b:#x} twice");
            acc | b
        });
        assert_eq!(all, (1 << fault::NAMES.len()) - 1, "no gaps");
        let names: Vec<_> = fault::describe(fault::IO_BUS | fault::FORCE_LIMIT).collect();
        assert_eq!(names, ["force-limit", "io-bus"]);
        assert_eq!(
            alive::describe(alive::LOGGER).collect::<Vec<_>>(),
            ["logger"]
        );
        assert_eq!(flag::NAMES.len(), 4);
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
    /// The message's sequence number.
    fn seq(&self) -> u64;
    /// The message's CLOCK_MONOTONIC publish time, ns.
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
    HandState,
    LinkStatus,
    BridgeEcho
);

/// For compatibility tests only: the ServoState layout under the next
/// version's name, as a process built from a newer tree would carry it.
#[doc(hidden)]
pub mod testing {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
    #[type_name("mbfc::ServoState.v5")]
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
