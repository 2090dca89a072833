//! The configuration's types. Their defaults are `config/sim.toml` (see
//! [`crate::defaults`]): no value is written here.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// A whole configuration: one field per TOML section (`config/sim.toml` holds every default).
pub struct Config {
    /// `[robot]`: the URDF, the chain, the task space and the drive side.
    pub robot: crate::RobotConfig,
    /// `[friction]`: gear friction per joint (defaults for `[robot.joints]`).
    pub friction: FrictionConfig,
    /// `[actuator]`: the joints' torque limit.
    pub actuator: ActuatorConfig,
    /// `[wall]`: the simulated environment.
    pub wall: WallConfig,
    /// `[sensor]`: the simulated force sensor.
    pub sensor: SensorConfig,
    /// `[sim]`: the plant simulator.
    pub sim: SimConfig,
    /// `[control]`: the force controllers and their gains.
    pub control: ControlConfig,
    /// `[teleop]`: the position–position coupling.
    pub teleop: TeleopConfig,
    /// `[master]`: the master's motion and hand.
    pub master: MasterConfig,
    /// `[telerobotic]`: the telerobotic experiment.
    pub telerobotic: TeleroboticConfig,
    /// `[push]`: the unit-force push (Fig. 7).
    pub push: PushConfig,
    /// `[passivity_1dof]`: the 1-DOF passivity study.
    pub passivity_1dof: OneDofConfig,
    /// `[rt]`: real-time scheduling.
    pub rt: RtConfig,
    /// `[ipc]`: shared-memory communication.
    pub ipc: IpcConfig,
    /// `[servo]`: the servo's backend, fault policy and limits.
    pub servo: ServoConfig,
    /// `[supervisor]`: the supervisor's limits and guards.
    pub supervisor: crate::SupervisorConfig,
    /// `[run]`: `mbfc run`'s processes and run folder.
    pub run: crate::RunConfig,
    /// `[faults]`: injected faults.
    pub faults: crate::FaultsConfig,
    /// `[logger]`: the logger process.
    pub logger: crate::LoggerConfig,
    /// `[live]`: the live view.
    pub live: crate::LiveConfig,
    /// `[can]`: the CANopen backend.
    pub can: crate::CanConfig,
    /// `[network]`: the emulated or real link between two sites and its passivity control.
    pub network: crate::NetworkConfig,
    /// `[bridge]`: the bridge between two sites.
    pub bridge: crate::BridgeConfig,
    /// The description `robot` names, loaded at load (never serialized:
    /// it is made from `robot`).
    #[serde(skip)]
    pub description: crate::robot::Description,
    /// The planar arm's closed form, from the description.
    #[serde(skip)]
    pub arm: crate::robot::PlanarClosedForm,
}

/// Gear friction per joint, output side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// N m s/rad.
    pub viscous: f64,
    /// Coulomb = static level, N m.
    pub coulomb: f64,
    /// Limit = coulomb + load_coefficient · |τ_motor| (gear mesh, ~75 % efficiency).
    pub load_coefficient: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[actuator]`: the joint drives' limit.
pub struct ActuatorConfig {
    /// Symmetric joint torque limit, N m.
    pub torque_limit: f64,
}

/// A unilateral, frictionless spring–damper wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallConfig {
    /// The wall exists (off: free space).
    pub enabled: bool,
    /// A point on the wall's surface, m, in the base frame (x, y, z; a
    /// planar task uses x–y).
    pub point: [f64; 3],
    /// Unit normal pointing out of the wall into free space (planar: z = 0).
    pub normal: [f64; 3],
    /// N/m.
    pub stiffness: f64,
    /// N s/m.
    pub damping: f64,
}

/// The end-effector force sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Noise standard deviation per axis, N.
    pub noise_std: f64,
    /// The value used at tick k was true at tick k − latency_samples.
    pub latency_samples: usize,
    /// Seed of the noise generator.
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[sim]`: the plant simulator's integration.
pub struct SimConfig {
    /// Integration substeps per control tick.
    pub substeps: usize,
    /// How a substep advances: the paper's arm's semi-implicit Euler, or
    /// symplectic Euler (no energy drift under gravity; N-joint arms).
    pub integrator: SimIntegrator,
    /// An unmodelled point mass at the tool, in the plant only (kg): the
    /// controllers do not know it (the payload-error experiment).
    pub payload_kg: f64,
}

/// The plant's integrator (`sim.integrator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimIntegrator {
    /// Semi-implicit Euler (the paper's planar arm).
    SemiImplicitEuler,
    /// Symplectic Euler (no energy drift under gravity; N-joint arms).
    SymplecticEuler,
}

/// The four force controllers of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Model-based, matched model Mr = (1 + ε) M.
    Matched,
    /// Model-based, Cartesian point mass.
    PointMass,
    /// Proportional force control with control.p1_kp.
    P1,
    /// Proportional force control with control.p2_kp.
    P2,
}

impl ControllerKind {
    /// Every controller, in the order of their codes.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Matched,
        ControllerKind::PointMass,
        ControllerKind::P1,
        ControllerKind::P2,
    ];

    /// The name as written in the configuration (`matched`, `point-mass`, `p1`, `p2`).
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Matched => "matched",
            ControllerKind::PointMass => "point-mass",
            ControllerKind::P1 => "p1",
            ControllerKind::P2 => "p2",
        }
    }

    /// The controller of a configuration name.
    pub fn from_name(name: &str) -> Option<ControllerKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The index carried in messages (`ServoState::controller`).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The controller of a message's code.
    pub fn from_code(code: u8) -> Option<ControllerKind> {
        Self::ALL.get(code as usize).copied()
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[control]`: the force controllers and their gains.
pub struct ControlConfig {
    /// Servo period T, s.
    pub period_s: f64,
    /// The controller the servo starts with.
    pub controller: ControllerKind,
    /// Velocity gain Kv of the model-based controllers, N m s/rad.
    pub kv: f64,
    /// ε of the matched model Mr = (1 + ε) M.
    pub matched_eps: f64,
    /// Mass of the point-mass model, kg.
    pub point_mass_kg: f64,
    /// Proportional gains of the controllers p1 and p2.
    pub p1_kp: f64,
    /// Proportional gain of p2 (dimensionless).
    pub p2_kp: f64,
    /// A redundant arm's null-space posture spring toward `robot.start_q`,
    /// N m/rad (0: none; an arm with as many joints as task coordinates has
    /// no null space and ignores it).
    pub null_space_stiffness: f64,
    /// Its damper, N m s/rad.
    pub null_space_damping: f64,
    /// Where the posture acts: on the robot, outside the reference model
    /// (the default), or on the reference model as a desired torque.
    pub null_space_posture: PostureSiteConfig,
}

/// Where a redundant arm's null-space posture acts (`control.null_space_posture`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PostureSiteConfig {
    /// Added to the robot's torque; the reference model does not know it.
    Robot,
    /// A desired torque on the reference model (spring on the measured q,
    /// damper on the model's velocity); the robot follows the model.
    Model,
}

impl ControlConfig {
    /// The servo period T in whole nanoseconds, as the timers count it.
    pub fn period_ns(&self) -> u64 {
        (self.period_s * 1e9).round() as u64
    }
}

/// Position–position coupling between master and slave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeleopConfig {
    /// N/m.
    pub kp: f64,
    /// N s/m.
    pub kd: f64,
}

/// The simulated master trajectory of the paper: a cosine velocity ramp up,
/// a cruise at constant speed, a cosine ramp down, along `direction`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MasterConfig {
    /// Unit direction of motion in the base frame (planar: z = 0).
    pub direction: [f64; 3],
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Duration of each ramp and of the cruise, s.
    pub ramp_s: f64,
    /// Duration of the cruise, s.
    pub cruise_s: f64,
    /// Time at rest before the master starts moving, s.
    pub start_delay_s: f64,
    /// The master process's motion: "paper", "hold", "sine" or "csv:FILE".
    pub profile: String,
    /// The "sine" profile: amplitude along `direction` (m) and frequency (Hz).
    pub sine_amplitude_m: f64,
    /// The "sine" profile's frequency, Hz.
    pub sine_hz: f64,
    /// No ServoState for this long: servo lost, the master holds.
    pub servo_lost_ms: f64,
    /// What moves the master: "position" (the profile exactly, the default),
    /// "impedance" (a hand pulled along the profile, pushed by the force fed
    /// back) or "device" (a haptic device's driver publishes the hand).
    pub hand: crate::HandModel,
    /// With "device": no device sample for this long, the master holds the
    /// hand's last position (the slave stays put) until the device returns.
    pub device_lost_ms: f64,
    /// The hand as a mass–damper–spring about the profile: kg, N s/m, N/m.
    /// The mass also bounds the master site's passivity damper.
    pub hand_mass_kg: f64,
    /// The hand's damping, N s/m.
    pub hand_damping: f64,
    /// The hand's stiffness, N/m.
    pub hand_stiffness: f64,
}

impl MasterConfig {
    /// Distance the master travels: half speed over each ramp, full speed cruising.
    pub fn travel(&self) -> f64 {
        self.speed * (self.ramp_s + self.cruise_s)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[telerobotic]`: the telerobotic experiment (the master drives the slave into the wall).
pub struct TeleroboticConfig {
    /// Slave (and master) start, m.
    pub start: [f64; 2],
    /// How long it runs, s.
    pub duration_s: f64,
}

/// The unit-force push of the paper's Fig. 7.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushConfig {
    /// Start position of the end effector, m (base frame x, y).
    pub start: [f64; 2],
    /// Constant desired force, N.
    pub force: [f64; 2],
    /// How long the push lasts, s.
    pub duration_s: f64,
    /// How far along the force the reference models are checked for
    /// passivity at load (the paper's push travels about 20 cm to the wall).
    pub travel_m: f64,
}

/// The 1-DOF passivity study: a frictionless mass on a spring, a force pulse.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OneDofConfig {
    /// Robot mass M, kg.
    pub mass: f64,
    /// Environment spring, N/m.
    pub stiffness: f64,
    /// Velocity gain Kv, N s/m.
    pub kv: f64,
    /// Desired-force pulse: amplitude (N) and length (s).
    pub pulse_n: f64,
    /// Length of the pulse, s.
    pub pulse_s: f64,
    /// How long the study runs, s.
    pub duration_s: f64,
    /// Force-sensor latency for this study, samples.
    pub latency_samples: usize,
}

/// Scheduling of the real-time thread (servo and `mbfc bench loop-baseline`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    /// "fifo" (SCHED_FIFO) or "other".
    pub policy: RtPolicy,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// CPU the real-time thread is pinned to; -1 leaves it unpinned.
    pub cpu: i32,
    /// CPU for the servo's housekeeping thread and the soft-real-time processes; -1: any.
    pub housekeeping_cpu: i32,
    /// SCHED_FIFO priority of the soft-real-time loops (supervisor, master),
    /// below the servo's; 0 leaves them at normal scheduling.
    pub soft_priority: u8,
    /// mlockall the process's memory.
    pub lock_memory: bool,
    /// Stack to touch at start, KiB.
    pub prefault_stack_kib: usize,
    /// Heap to touch and keep at start, KiB.
    pub prefault_heap_kib: usize,
    /// Refuse to run when any of the above is refused by the OS (else warn).
    pub require: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
/// The real-time thread's scheduling policy.
pub enum RtPolicy {
    /// SCHED_FIFO at `rt.priority`.
    Fifo,
    /// Normal scheduling (SCHED_OTHER).
    Other,
}

impl RtConfig {
    /// The real-time thread's CPU (`None`: unpinned).
    pub fn rt_cpu(&self) -> Option<usize> {
        usize::try_from(self.cpu).ok()
    }

    /// The housekeeping thread's CPU (`None`: any).
    pub fn other_cpu(&self) -> Option<usize> {
        usize::try_from(self.housekeeping_cpu).ok()
    }

    /// The soft-real-time loops' SCHED_FIFO priority, if they get one: a
    /// loaded housekeeping CPU (the logger's compression, a build) must not
    /// starve the servo's heartbeat or the master's commands.
    pub fn soft_rt_priority(&self) -> Option<u8> {
        (self.policy == RtPolicy::Fifo && self.soft_priority > 0).then_some(self.soft_priority)
    }
}

/// Shared-memory communication.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// The iceoryx2 domain (root path and prefix): systems in different
    /// domains never see each other.
    pub domain: String,
}

/// Which robot the servo drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The plant simulator, in the servo process.
    Sim,
    /// CANopen CiA 402 drives (see the `[can]` section, [`crate::CanConfig`]).
    Can,
}

/// The servo's fault policy and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoConfig {
    /// The robot the servo drives: the simulator or CANopen drives.
    pub backend: Backend,
    /// A ForceCommand older than this is stale…
    pub command_stale_ms: f64,
    /// …and Fd then ramps to zero over this long.
    pub command_ramp_ms: f64,
    /// No SupervisorStatus for this long while enabled: safe stop.
    pub heartbeat_timeout_ms: f64,
    /// Commands with |Fd| above this are rejected (N).
    pub max_command_force_n: f64,
    /// Measured |Fe| above this: fault (N).
    pub force_limit_n: f64,
    /// Any joint faster than this: fault (rad/s).
    pub joint_speed_limit_rad_s: f64,
    /// A force reading that does not change at all for this long is a stuck
    /// or dropped-out sensor: fault (a live sensor always has noise). 0 turns
    /// the check off; it is off by itself for a noise-free simulated sensor.
    pub sensor_stale_ms: f64,
    /// The longest time between two cycles the controller integrates, ms. A
    /// cycle that starts later than this after the previous one (the real-time
    /// thread stalled) is a fault while enabled (`period-too-long`), not one
    /// giant step of the reference model.
    pub max_period_ms: f64,
    /// Safe stop: joint damping (N m s/rad) for safe_stop_ms, then torque off.
    pub safe_stop_damping: f64,
    /// How long the safe stop damps before torque off, ms.
    pub safe_stop_ms: f64,
    /// `--standalone`: constant Fd (N)…
    pub standalone_fd: [f64; 3],
    /// …or piecewise-constant steps [t_s, fx, fy], in time order.
    pub standalone_fd_script: Vec<[f64; 3]>,
}
