//! The configuration's types. Defaults are the values of PLANT.md.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub arm: ArmConfig,
    pub friction: FrictionConfig,
    pub actuator: ActuatorConfig,
    pub wall: WallConfig,
    pub sensor: SensorConfig,
    pub sim: SimConfig,
    pub control: ControlConfig,
    pub teleop: TeleopConfig,
    pub master: MasterConfig,
    pub telerobotic: TeleroboticConfig,
    pub push: PushConfig,
    pub passivity_1dof: OneDofConfig,
    pub rt: RtConfig,
    pub ipc: IpcConfig,
    pub servo: ServoConfig,
    pub supervisor: crate::SupervisorConfig,
    pub run: crate::RunConfig,
    pub faults: crate::FaultsConfig,
    pub logger: crate::LoggerConfig,
    pub live: crate::LiveConfig,
    pub can: crate::CanConfig,
    pub network: crate::NetworkConfig,
}

/// Rigid-body parameters of the 2-DOF planar arm (horizontal plane).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Link lengths (m).
    pub l1: f64,
    pub l2: f64,
    /// Link 1: mass (kg), centre of mass from joint 1 (m), inertia about it (kg m²).
    pub m1: f64,
    pub lc1: f64,
    pub i1: f64,
    /// Elbow actuator as a point mass at the elbow (kg).
    pub m_elbow: f64,
    /// Link 2 with sensor and tip.
    pub m2: f64,
    pub lc2: f64,
    pub i2: f64,
    pub gear_ratio: f64,
    /// Motor rotor inertia (kg m²), reflected as gear_ratio² · rotor_inertia.
    pub rotor_inertia: f64,
    /// Start poses on the elbow-up branch (q2 > 0; see `PlanarArm2::inverse_kinematics`).
    pub elbow_up: bool,
}

impl Default for ArmConfig {
    fn default() -> Self {
        let p = mbfc_control::PlanarArmParams::PAPER;
        ArmConfig {
            l1: p.l1,
            l2: p.l2,
            m1: p.m1,
            lc1: p.lc1,
            i1: p.i1,
            m_elbow: p.m_elbow,
            m2: p.m2,
            lc2: p.lc2,
            i2: p.i2,
            gear_ratio: p.gear_ratio,
            rotor_inertia: p.rotor_inertia,
            elbow_up: true,
        }
    }
}

impl ArmConfig {
    pub fn params(&self) -> mbfc_control::PlanarArmParams {
        mbfc_control::PlanarArmParams {
            l1: self.l1,
            l2: self.l2,
            m1: self.m1,
            lc1: self.lc1,
            i1: self.i1,
            m_elbow: self.m_elbow,
            m2: self.m2,
            lc2: self.lc2,
            i2: self.i2,
            gear_ratio: self.gear_ratio,
            rotor_inertia: self.rotor_inertia,
        }
    }

    pub fn arm(&self) -> mbfc_control::PlanarArm2 {
        mbfc_control::PlanarArm2::from_params(&self.params())
    }
}

/// Gear friction per joint, output side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrictionConfig {
    /// N m s/rad.
    pub viscous: f64,
    /// Coulomb = static level, N m.
    pub coulomb: f64,
    /// Limit = coulomb + load_coefficient · |τ_motor| (gear mesh, ~75 % efficiency).
    pub load_coefficient: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        FrictionConfig {
            viscous: 0.5,
            coulomb: 0.30,
            load_coefficient: 0.25,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorConfig {
    /// Symmetric joint torque limit, N m.
    pub torque_limit: f64,
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        ActuatorConfig { torque_limit: 30.0 }
    }
}

/// A unilateral, frictionless spring–damper wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WallConfig {
    pub enabled: bool,
    /// A point on the wall's surface (m).
    pub point: [f64; 2],
    /// Unit normal pointing out of the wall into free space.
    pub normal: [f64; 2],
    /// N/m.
    pub stiffness: f64,
    /// N s/m.
    pub damping: f64,
}

impl Default for WallConfig {
    fn default() -> Self {
        // 0.235 m in −x from the telerobotic start (0.25, 0.40).
        WallConfig {
            enabled: true,
            point: [0.015, 0.40],
            normal: [1.0, 0.0],
            stiffness: 7e4,
            damping: 10.0,
        }
    }
}

/// The end-effector force sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Noise standard deviation per axis, N.
    pub noise_std: f64,
    /// The value used at tick k was true at tick k − latency_samples.
    pub latency_samples: usize,
    pub seed: u64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            noise_std: 0.05,
            latency_samples: 2,
            seed: 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Semi-implicit Euler substeps per control tick.
    pub substeps: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig { substeps: 10 }
    }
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
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Matched,
        ControllerKind::PointMass,
        ControllerKind::P1,
        ControllerKind::P2,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Matched => "matched",
            ControllerKind::PointMass => "point-mass",
            ControllerKind::P1 => "p1",
            ControllerKind::P2 => "p2",
        }
    }

    pub fn is_model_based(self) -> bool {
        matches!(self, ControllerKind::Matched | ControllerKind::PointMass)
    }

    pub fn from_name(name: &str) -> Option<ControllerKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The index carried in messages (`ServoState::controller`).
    pub fn code(self) -> u8 {
        self as u8
    }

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
#[serde(deny_unknown_fields, default)]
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
    pub p2_kp: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            period_s: 0.001,
            controller: ControllerKind::Matched,
            kv: 30.0,
            matched_eps: 0.01,
            point_mass_kg: 5.5,
            p1_kp: 1.0,
            p2_kp: 2.0,
        }
    }
}

impl ControlConfig {
    pub fn proportional_gain(&self, kind: ControllerKind) -> Option<f64> {
        match kind {
            ControllerKind::P1 => Some(self.p1_kp),
            ControllerKind::P2 => Some(self.p2_kp),
            _ => None,
        }
    }
}

/// Position–position coupling between master and slave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopConfig {
    /// N/m.
    pub kp: f64,
    /// N s/m.
    pub kd: f64,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        TeleopConfig {
            kp: 100.0,
            kd: 30.0,
        }
    }
}

/// The simulated master trajectory of the paper: a cosine velocity ramp up,
/// a cruise at constant speed, a cosine ramp down, along `direction`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MasterConfig {
    /// Unit direction of motion.
    pub direction: [f64; 2],
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Duration of each ramp and of the cruise, s.
    pub ramp_s: f64,
    pub cruise_s: f64,
    /// Time at rest before the master starts moving, s.
    pub start_delay_s: f64,
    /// The master process's motion: "paper", "hold", "sine" or "csv:FILE".
    pub profile: String,
    /// The "sine" profile: amplitude along `direction` (m) and frequency (Hz).
    pub sine_amplitude_m: f64,
    pub sine_hz: f64,
    /// No ServoState for this long: servo lost, the master holds.
    pub servo_lost_ms: f64,
    /// What moves the master: "position" (the profile exactly, the default)
    /// or "impedance" (a hand pulled along the profile, pushed by the force fed back).
    pub hand: crate::HandModel,
    /// The hand as a mass–damper–spring about the profile: kg, N s/m, N/m.
    /// The mass also bounds the master site's passivity damper.
    pub hand_mass_kg: f64,
    pub hand_damping: f64,
    pub hand_stiffness: f64,
}

impl Default for MasterConfig {
    fn default() -> Self {
        MasterConfig {
            direction: [-1.0, 0.0],
            speed: 0.20,
            ramp_s: 0.5,
            cruise_s: 1.0,
            start_delay_s: 0.0,
            profile: "paper".to_string(),
            sine_amplitude_m: 0.05,
            sine_hz: 0.5,
            servo_lost_ms: 5.0,
            hand: crate::HandModel::Position,
            hand_mass_kg: 1.5,
            hand_damping: 10.0,
            hand_stiffness: 300.0,
        }
    }
}

impl MasterConfig {
    /// Distance the master travels: half speed over each ramp, full speed cruising.
    pub fn travel(&self) -> f64 {
        self.speed * (self.ramp_s + self.cruise_s)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleroboticConfig {
    /// Slave (and master) start, m.
    pub start: [f64; 2],
    pub duration_s: f64,
}

impl Default for TeleroboticConfig {
    fn default() -> Self {
        TeleroboticConfig {
            start: [0.25, 0.40],
            duration_s: 8.0,
        }
    }
}

/// The unit-force push of the paper's Fig. 7.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PushConfig {
    pub start: [f64; 2],
    /// Constant desired force, N.
    pub force: [f64; 2],
    pub duration_s: f64,
    /// How far along the force the reference models are checked for
    /// passivity at load (the paper's push travels about 20 cm to the wall).
    pub travel_m: f64,
}

impl Default for PushConfig {
    fn default() -> Self {
        PushConfig {
            start: [0.215, 0.40],
            force: [-1.0, 0.0],
            duration_s: 3.0,
            travel_m: 0.20,
        }
    }
}

/// The 1-DOF passivity study: a frictionless mass on a spring, a force pulse.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OneDofConfig {
    /// Robot mass M, kg.
    pub mass: f64,
    /// Environment spring, N/m.
    pub stiffness: f64,
    /// Velocity gain Kv, N s/m.
    pub kv: f64,
    /// Desired-force pulse: amplitude (N) and length (s).
    pub pulse_n: f64,
    pub pulse_s: f64,
    pub duration_s: f64,
    /// Force-sensor latency for this study, samples.
    pub latency_samples: usize,
}

impl Default for OneDofConfig {
    fn default() -> Self {
        OneDofConfig {
            mass: 2.5,
            stiffness: 6e4,
            kv: 30.0,
            pulse_n: 5.0,
            pulse_s: 0.05,
            duration_s: 2.0,
            latency_samples: 2,
        }
    }
}

/// Scheduling of the real-time thread (servo and `mbfc bench loop-baseline`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// "fifo" (SCHED_FIFO) or "other".
    pub policy: RtPolicy,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// CPU the real-time thread is pinned to; -1 leaves it unpinned.
    pub cpu: i32,
    /// CPU for the servo's housekeeping thread and the soft-real-time processes; -1: any.
    pub housekeeping_cpu: i32,
    pub lock_memory: bool,
    pub prefault_stack_kib: usize,
    pub prefault_heap_kib: usize,
    /// Refuse to run when any of the above is refused by the OS (else warn).
    pub require: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RtPolicy {
    Fifo,
    Other,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            policy: RtPolicy::Fifo,
            priority: 80,
            cpu: 1,
            housekeeping_cpu: 0,
            lock_memory: true,
            prefault_stack_kib: 256,
            prefault_heap_kib: 4096,
            require: false,
        }
    }
}

impl RtConfig {
    pub fn rt_cpu(&self) -> Option<usize> {
        usize::try_from(self.cpu).ok()
    }

    pub fn other_cpu(&self) -> Option<usize> {
        usize::try_from(self.housekeeping_cpu).ok()
    }
}

/// Shared-memory communication.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// The iceoryx2 domain (root path and prefix): systems in different
    /// domains never see each other.
    pub domain: String,
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig {
            domain: "mbfc".to_string(),
        }
    }
}

/// Which robot the servo drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The plant simulator, in the servo process.
    Sim,
    /// CANopen CiA 402 drives (see [can]).
    Can,
}

/// The servo's fault policy and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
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
    /// Safe stop: joint damping (N m s/rad) for safe_stop_ms, then torque off.
    pub safe_stop_damping: f64,
    pub safe_stop_ms: f64,
    /// `--standalone`: constant Fd (N)…
    pub standalone_fd: [f64; 2],
    /// …or piecewise-constant steps [t_s, fx, fy], in time order.
    pub standalone_fd_script: Vec<[f64; 3]>,
}

impl Default for ServoConfig {
    fn default() -> Self {
        ServoConfig {
            backend: Backend::Sim,
            command_stale_ms: 20.0,
            command_ramp_ms: 50.0,
            heartbeat_timeout_ms: 100.0,
            max_command_force_n: 200.0,
            force_limit_n: 150.0,
            joint_speed_limit_rad_s: 5.0,
            sensor_stale_ms: 20.0,
            safe_stop_damping: 3.0,
            safe_stop_ms: 300.0,
            standalone_fd: [0.0, 0.0],
            standalone_fd_script: Vec::new(),
        }
    }
}
