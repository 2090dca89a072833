//! The field walk of every message the logger records: the Rust field names,
//! in the Rust order, plus names next to the enum codes and bit sets so a
//! person reading the log in Foxglove understands them.

use crate::fields::{LogRecord, Visitor};
use mbfc_config::ControllerKind;
use mbfc_protocol::{
    ForceCommand, ModeCommand, ModeRequest, OperatorCommand, Percentiles, ServoMode, ServoState,
    SupervisorStatus, SystemState, TimingReport, alive, fault, flag,
};

const SEQ_DOC: &str =
    "Sequence number, +1 per message of this publisher; starts again when the publisher restarts.";
const T_NS_DOC: &str =
    "CLOCK_MONOTONIC publish time, ns (also this message's MCAP log and publish time).";
const STAMP_DOC: &str = "t_ns as {sec, nsec}.";

/// Names of the [`flag`] bits (the protocol names only the fault bits).
pub const FLAG_NAMES: [(u32, &str); 4] = [
    (flag::COMMAND_STALE, "command-stale"),
    (flag::STANDALONE, "standalone"),
    (flag::SIMULATED, "simulated"),
    (flag::COMMAND_REJECTED, "command-rejected"),
];

const ALIVE_NAMES: [(u8, &str); 3] = [
    (alive::SERVO, "servo"),
    (alive::MASTER, "master"),
    (alive::LOGGER, "logger"),
];

/// The field `name`: the names in `table` of the bits set in `bits`, through a
/// fixed buffer (no allocation per message).
fn bit_names<V: Visitor, B: Copy + Into<u32>, const N: usize>(
    v: &mut V,
    name: &'static str,
    doc: &'static str,
    table: &[(B, &'static str); N],
    bits: B,
) {
    let bits: u32 = bits.into();
    let mut buf = [""; N];
    let mut n = 0;
    for &(bit, bit_name) in table {
        if bits & bit.into() != 0 {
            buf[n] = bit_name;
            n += 1;
        }
    }
    v.texts(name, doc, &buf[..n]);
}

pub fn mode_name(code: u8) -> &'static str {
    ServoMode::from_u8(code).map_or("unknown", ServoMode::name)
}

pub fn controller_name(code: u8) -> &'static str {
    ControllerKind::from_code(code).map_or("unknown", ControllerKind::name)
}

pub fn request_name(code: u8) -> &'static str {
    ModeRequest::from_u8(code).map_or("unknown", ModeRequest::name)
}

pub fn state_name(code: u8) -> &'static str {
    SystemState::from_u8(code).map_or("unknown", SystemState::name)
}

fn header<V: Visitor>(v: &mut V, seq: u64, t_ns: u64) {
    v.uint("seq", SEQ_DOC, seq);
    v.uint("t_ns", T_NS_DOC, t_ns);
    v.stamp("timestamp", STAMP_DOC, t_ns);
}

/// The fields of [`ModeCommand`] and [`OperatorCommand`] (the same request).
fn mode_request<V: Visitor>(v: &mut V, seq: u64, t_ns: u64, request: u8, controller: u8) {
    header(v, seq, t_ns);
    v.uint(
        "request",
        "ModeRequest: 1 enable, 2 disable, 3 safe-stop, 4 reset-fault, 5 select-controller.",
        request as u64,
    );
    v.text("request_name", "request by name.", request_name(request));
    v.uint(
        "controller",
        "Controller index for select-controller: 0 matched, 1 point-mass, 2 p1, 3 p2.",
        controller as u64,
    );
    v.text(
        "controller_name",
        "controller by name.",
        controller_name(controller),
    );
}

fn percentiles<V: Visitor>(v: &mut V, name: &'static str, doc: &'static str, p: &Percentiles) {
    v.begin(name, doc);
    v.uint("p50", "Median, ns.", p.p50);
    v.uint("p90", "90th percentile, ns.", p.p90);
    v.uint("p99", "99th percentile, ns.", p.p99);
    v.uint("p999", "99.9th percentile, ns.", p.p999);
    v.uint("max", "Largest, ns.", p.max);
    v.end();
}

impl LogRecord for ServoState {
    const SCHEMA_NAME: &'static str = "mbfc::ServoState.v1";
    const DOC: &'static str = "The servo's state, published every 1 kHz cycle. Joint arrays hold \
        6 elements of which only the first `dof` are meaningful; task-space arrays hold 3 of \
        which only the first `task_dim` are meaningful.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        header(v, self.seq, self.t_ns);
        v.uint(
            "cmd_seq",
            "seq of the ForceCommand used this cycle (0: none yet).",
            self.cmd_seq,
        );
        v.uint(
            "lateness_ns",
            "This cycle's wake-up lateness against its intended deadline, ns.",
            self.lateness_ns,
        );
        v.uint(
            "compute_ns",
            "This cycle's compute time, ns.",
            self.compute_ns,
        );
        v.uint(
            "skipped_periods",
            "Periods skipped since start (a skipped period is in no percentile).",
            self.skipped_periods,
        );
        v.uint(
            "commands_rejected",
            "ForceCommands rejected since start (NaN, Inf or out of range).",
            self.commands_rejected,
        );
        v.uint(
            "commands_stale",
            "Times the ForceCommand went stale since start.",
            self.commands_stale,
        );
        v.uint(
            "faults",
            "Fault bits, latched until reset (names in fault_names).",
            self.faults as u64,
        );
        bit_names(
            v,
            "fault_names",
            "Names of the fault bits set.",
            &fault::NAMES,
            self.faults,
        );
        v.uint(
            "flags",
            "Condition bits (names in flag_names).",
            self.flags as u64,
        );
        bit_names(
            v,
            "flag_names",
            "Names of the condition bits set.",
            &FLAG_NAMES,
            self.flags,
        );
        v.uint(
            "mode",
            "ServoMode: 0 standby, 1 enabled, 2 safe-stop, 3 fault, 4 off.",
            self.mode as u64,
        );
        v.text("mode_name", "mode by name.", mode_name(self.mode));
        v.uint(
            "controller",
            "Controller index: 0 matched, 1 point-mass, 2 p1, 3 p2.",
            self.controller as u64,
        );
        v.text(
            "controller_name",
            "controller by name.",
            controller_name(self.controller),
        );
        v.uint("dof", "Joints in use.", self.dof as u64);
        v.uint("task_dim", "Task-space axes in use.", self.task_dim as u64);
        v.float(
            "cmd_age_ms",
            "Age of the ForceCommand used, ms (infinite when there is none).",
            self.cmd_age_ms,
        );
        v.float(
            "energy_j",
            "Simulator energy audit D(t), J (NaN on real hardware).",
            self.energy_j,
        );
        v.floats(
            "q",
            "Joint positions, rad; the first `dof` are meaningful.",
            &self.q,
        );
        v.floats(
            "qd",
            "Joint velocities, rad/s; the first `dof` are meaningful.",
            &self.qd,
        );
        v.floats(
            "qm_dot",
            "The reference model's joint velocities, rad/s; the first `dof` are meaningful.",
            &self.qm_dot,
        );
        v.floats(
            "tau",
            "Commanded joint torques, N m; the first `dof` are meaningful.",
            &self.tau,
        );
        v.floats(
            "x",
            "End-effector position, m; the first `task_dim` are meaningful.",
            &self.x,
        );
        v.floats(
            "xd",
            "End-effector velocity, m/s; the first `task_dim` are meaningful.",
            &self.xd,
        );
        v.floats(
            "fe",
            "Measured force the robot applies to the environment, N; the first `task_dim` are meaningful.",
            &self.fe,
        );
        v.floats(
            "fd",
            "Desired force applied this cycle, N; the first `task_dim` are meaningful.",
            &self.fd,
        );
    }

    fn template() -> Self {
        ServoState::default()
    }
}

impl LogRecord for TimingReport {
    const SCHEMA_NAME: &'static str = "mbfc::TimingReport.v1";
    const DOC: &'static str =
        "The servo's timing over the last window (about 1 s), from its housekeeping thread.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        header(v, self.seq, self.t_ns);
        v.uint(
            "window_cycles",
            "Cycles in this window.",
            self.window_cycles,
        );
        v.uint("total_cycles", "Cycles since start.", self.total_cycles);
        percentiles(
            v,
            "lateness",
            "Wake-up lateness against the deadline over the window.",
            &self.lateness,
        );
        percentiles(
            v,
            "compute",
            "Compute time per cycle over the window.",
            &self.compute,
        );
        percentiles(
            v,
            "period",
            "Time between wake-ups over the window.",
            &self.period,
        );
        v.uint(
            "skipped_periods",
            "Periods skipped since start.",
            self.skipped_periods,
        );
        v.uint(
            "overruns",
            "Cycles whose work overran the period, since start.",
            self.overruns,
        );
        v.uint(
            "commands_rejected",
            "ForceCommands rejected since start.",
            self.commands_rejected,
        );
        v.uint(
            "commands_stale",
            "Times the ForceCommand went stale since start.",
            self.commands_stale,
        );
    }

    fn template() -> Self {
        TimingReport::default()
    }
}

impl LogRecord for ForceCommand {
    const SCHEMA_NAME: &'static str = "mbfc::ForceCommand.v1";
    const DOC: &'static str = "The teleop master's desired force for the slave, with the \
        master's own motion. Arrays hold 3 elements of which only the first `task_dim` are meaningful.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        header(v, self.seq, self.t_ns);
        v.uint(
            "state_seq",
            "The ServoState seq this command answers (0: none).",
            self.state_seq,
        );
        v.uint("task_dim", "Task-space axes in use.", self.task_dim as u64);
        v.floats(
            "fd",
            "Desired force, N; the first `task_dim` are meaningful.",
            &self.fd,
        );
        v.floats(
            "x_master",
            "Master position, m; the first `task_dim` are meaningful.",
            &self.x_master,
        );
        v.floats(
            "xd_master",
            "Master velocity, m/s; the first `task_dim` are meaningful.",
            &self.xd_master,
        );
    }

    fn template() -> Self {
        ForceCommand::default()
    }
}

impl LogRecord for ModeCommand {
    const SCHEMA_NAME: &'static str = "mbfc::ModeCommand.v1";
    const DOC: &'static str = "What the supervisor asks of the servo.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        mode_request(v, self.seq, self.t_ns, self.request, self.controller);
    }

    fn template() -> Self {
        ModeCommand::default()
    }
}

impl LogRecord for OperatorCommand {
    const SCHEMA_NAME: &'static str = "mbfc::OperatorCommand.v1";
    const DOC: &'static str = "What an operator (mbfc run, mbfc ctl) asks of the supervisor; \
        the supervisor decides and passes it on to the servo as a ModeCommand.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        mode_request(v, self.seq, self.t_ns, self.request, self.controller);
    }

    fn template() -> Self {
        OperatorCommand::default()
    }
}

impl LogRecord for SupervisorStatus {
    const SCHEMA_NAME: &'static str = "mbfc::SupervisorStatus.v1";
    const DOC: &'static str =
        "The supervisor's state, published at 100 Hz or more; it is also the servo's heartbeat.";

    fn visit<V: Visitor>(&self, v: &mut V) {
        header(v, self.seq, self.t_ns);
        v.float(
            "passivity_energy_j",
            "Passivity observer energy, J.",
            self.passivity_energy_j,
        );
        v.uint(
            "state",
            "SystemState: 0 Init, 1 Standby, 2 Enabled, 3 Fault, 4 SafeStop.",
            self.state as u64,
        );
        v.text("state_name", "state by name.", state_name(self.state));
        v.uint(
            "alive",
            "Liveness bits: 1 servo, 2 master, 4 logger (names in alive_names).",
            self.alive as u64,
        );
        bit_names(
            v,
            "alive_names",
            "Names of the processes seen alive.",
            &ALIVE_NAMES,
            self.alive,
        );
        v.uint(
            "reason_len",
            "Length of reason in bytes.",
            self.reason_len as u64,
        );
        v.text("reason", "Why the state is what it is.", self.reason());
    }

    fn template() -> Self {
        SupervisorStatus::default()
    }
}

/// What a sequence check found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapKind {
    /// Messages are missing: overwritten in the shared-memory buffer while the
    /// logger was not draining, or dropped by the logger's own full queue.
    Gap,
    /// The publisher started again (its seq went back): not a loss.
    Restart,
}

impl GapKind {
    pub fn name(self) -> &'static str {
        match self {
            GapKind::Gap => "gap",
            GapKind::Restart => "restart",
        }
    }
}

/// A message of `/logger/gaps`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GapEvent {
    /// The logger's own count of these events.
    pub seq: u64,
    /// The t_ns of the message that revealed it (the first after the gap).
    pub t_ns: u64,
    pub kind: GapKind,
    pub topic: &'static str,
    /// The seq that should have come next…
    pub expected_seq: u64,
    /// …and the one that came.
    pub got_seq: u64,
    /// Messages absent from the topic's channel because of this event.
    pub missing: u64,
    /// How many of those the logger itself dropped (its write queue was full).
    pub logger_dropped: u64,
    /// When the logger noticed, CLOCK_MONOTONIC ns.
    pub detected_ns: u64,
}

impl LogRecord for GapEvent {
    const SCHEMA_NAME: &'static str = "mbfc::LoggerGap.v1";
    const DOC: &'static str = "A break in a topic's sequence numbers seen by the logger: a gap \
        (messages missing from the log) or a publisher restart (seq went back; nothing lost).";

    fn visit<V: Visitor>(&self, v: &mut V) {
        v.uint(
            "seq",
            "The logger's count of these events, from 1.",
            self.seq,
        );
        v.uint(
            "t_ns",
            "t_ns of the message that revealed the break (the first after it), CLOCK_MONOTONIC ns; also the MCAP log time.",
            self.t_ns,
        );
        v.stamp("timestamp", STAMP_DOC, self.t_ns);
        v.text("kind", "\"gap\" or \"restart\".", self.kind.name());
        v.text(
            "topic",
            "The topic's channel, e.g. /servo/state.",
            self.topic,
        );
        v.uint(
            "expected_seq",
            "The seq that should have come next.",
            self.expected_seq,
        );
        v.uint(
            "got_seq",
            "The seq that came (after a gap: the first one logged again).",
            self.got_seq,
        );
        v.uint(
            "missing",
            "Messages absent from the topic's channel because of this break (a gap: got_seq - expected_seq; a restart: only what the logger dropped itself).",
            self.missing,
        );
        v.uint(
            "logger_dropped",
            "How many of the missing the logger dropped itself because its write queue was full.",
            self.logger_dropped,
        );
        v.uint(
            "detected_ns",
            "When the logger noticed, CLOCK_MONOTONIC ns.",
            self.detected_ns,
        );
    }

    fn template() -> Self {
        GapEvent {
            seq: 0,
            t_ns: 0,
            kind: GapKind::Gap,
            topic: "",
            expected_seq: 0,
            got_seq: 0,
            missing: 0,
            logger_dropped: 0,
            detected_ns: 0,
        }
    }
}
