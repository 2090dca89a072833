//! What the servo uses of the configuration, built once at the edge from the
//! validated [`Config`] ([`ServoSettings::from_config`]): the process, its
//! core and its backends never see the whole configuration, and the loop
//! works in its own units (ns, radians, newtons) without converting again.

use crate::ServoError;
use mbfc_config::{Backend, Config, ControllerKind, RtPolicy};
use mbfc_control::{ArmDynamics, CouplingPortParams, PlanarArm2};
use mbfc_io::can::CanIoSettings;
use mbfc_io::sim::SimFaults;
use mbfc_rt::{RtSettings, SchedPolicy};
use mbfc_scenario::ArmController;

fn ns_of_ms(ms: f64) -> u64 {
    (ms * 1e6).max(0.0) as u64
}

/// The servo's fault policy and limits (`servo.*`), in the loop's units.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoPolicy {
    /// A command older than this is stale…
    pub stale_ns: u64,
    /// …and Fd then ramps to zero over this long.
    pub ramp_ns: u64,
    /// No supervisor heartbeat for this long while enabled: safe stop.
    pub heartbeat_ns: u64,
    /// Commands with |Fd| above this are rejected, N.
    pub max_command_force_n: f64,
    /// Measured |Fe| above this: fault, N.
    pub force_limit_n: f64,
    /// Any joint faster than this: fault, rad/s.
    pub joint_speed_limit_rad_s: f64,
    /// Safe stop: joint damping, N m s/rad, for `safe_stop_ns`, then torque off.
    pub damping: f64,
    pub safe_stop_ns: u64,
    /// A force reading unchanged this long is a fault; 0: no check.
    pub sensor_stale_ns: u64,
    /// A cycle this long after the previous one is a fault while enabled.
    pub max_period_ns: u64,
    /// The servo's period: what a cycle covers beyond it, the servo was stalled.
    pub period_ns: u64,
    /// A remote master's E_in may rise no faster than this, W…
    pub max_channel_power_w: f64,
    /// …and this many refused claims within a second fault the link.
    pub refused_claims_fault: usize,
    /// `--standalone`: constant Fd, N…
    pub standalone_fd: [f64; 3],
    /// …or piecewise-constant steps [t_s, fx, fy], in time order.
    pub standalone_fd_script: Vec<[f64; 3]>,
}

impl ServoPolicy {
    pub fn from_config(c: &Config) -> Self {
        let s = &c.servo;
        ServoPolicy {
            stale_ns: ns_of_ms(s.command_stale_ms),
            ramp_ns: ns_of_ms(s.command_ramp_ms),
            heartbeat_ns: ns_of_ms(s.heartbeat_timeout_ms),
            max_command_force_n: s.max_command_force_n,
            force_limit_n: s.force_limit_n,
            joint_speed_limit_rad_s: s.joint_speed_limit_rad_s,
            damping: s.safe_stop_damping,
            safe_stop_ns: ns_of_ms(s.safe_stop_ms),
            // A noise-free simulated sensor legitimately repeats itself.
            sensor_stale_ns: if s.backend == Backend::Sim && c.sensor.noise_std == 0.0 {
                0
            } else {
                ns_of_ms(s.sensor_stale_ms)
            },
            max_period_ns: ns_of_ms(s.max_period_ms),
            period_ns: c.control.period_ns(),
            max_channel_power_w: c.network.max_channel_power_w,
            refused_claims_fault: c.network.refused_claims_fault as usize,
            standalone_fd: s.standalone_fd,
            standalone_fd_script: s.standalone_fd_script.clone(),
        }
    }
}

/// What [`ServoCore`](crate::ServoCore) runs: the policy, the arm and the
/// four controllers (switched on command, without allocating).
#[derive(Debug, Clone)]
pub struct CoreSettings<A, const N: usize, const D: usize> {
    pub policy: ServoPolicy,
    pub arm: A,
    /// Indexed by [`ControllerKind`] as u8.
    pub controllers: [ArmController<A, N, D>; 4],
    /// The controller the servo starts with.
    pub initial: ControllerKind,
    /// The master at another site sends its motion and the servo computes
    /// the coupling, with its port's passivity controller
    /// ([`Config::coupling_at_servo`]); `None`: the master sends Fd.
    pub coupling: Option<CouplingPortParams>,
}

impl CoreSettings<PlanarArm2, 2, 2> {
    /// For the configuration's planar arm (its closed form).
    pub fn planar(c: &Config) -> Self {
        Self::from_config(c, c.arm.arm())
    }
}

impl<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize> CoreSettings<A, N, D> {
    pub fn from_config(c: &Config, arm: A) -> Self {
        CoreSettings {
            policy: ServoPolicy::from_config(c),
            arm,
            controllers: ControllerKind::ALL.map(|k| ArmController::new(c, k, arm)),
            initial: c.control.controller,
            // The damper is bounded by the arm's smallest Cartesian mass at
            // the start, as offline.
            coupling: c.coupling_at_servo().then(|| {
                mbfc_scenario::teleop::coupling_port_params(
                    c,
                    mbfc_scenario::robot::min_cartesian_mass(
                        &arm,
                        &mbfc_scenario::robot::start_q::<A, N, D>(c),
                    ),
                )
            }),
        }
    }
}

/// The robot the servo drives.
#[derive(Debug, Clone)]
pub enum BackendSettings {
    /// The plant simulator in the servo process, at rest at the start pose,
    /// built for the arm at start-up ([`mbfc_scenario::robot::chain_plant`]).
    Sim { faults: SimFaults },
    /// CANopen drives.
    Can(CanIoSettings),
}

/// `faults.servo_late_wakeup_*`: the real-time thread oversleeps its
/// deadline by `extra_ns` once at each of these times.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LateWakeupSettings {
    /// Seconds since the servo started.
    pub at_s: Vec<f64>,
    pub extra_ns: u64,
}

/// Everything the servo process uses. The arm-specific part (the core's
/// controllers and the simulated plant) is built from `config` once, at
/// start-up, for the robot's own N and D.
#[derive(Debug, Clone)]
pub struct ServoSettings {
    /// The iceoryx2 domain.
    pub domain: String,
    pub period_ns: u64,
    /// The real-time thread's scheduling, memory locking and prefaulting.
    pub rt: RtSettings,
    /// The housekeeping thread's CPU.
    pub housekeeping_cpu: Option<usize>,
    pub policy: ServoPolicy,
    /// The servo couples to a remote master's motion (it takes motion commands).
    pub couples: bool,
    pub backend: BackendSettings,
    pub late_wakeups: LateWakeupSettings,
    /// The validated configuration, for the arm's code path.
    pub config: std::sync::Arc<Config>,
}

impl ServoSettings {
    /// From the validated configuration. Fails only where a backend refuses
    /// a value the loader let through (a CAN node id that is none).
    pub fn from_config(c: &Config) -> Result<Self, ServoError> {
        let backend = match c.servo.backend {
            Backend::Sim => BackendSettings::Sim {
                faults: sim_faults(c),
            },
            Backend::Can => BackendSettings::Can(crate::can_settings::from_config(c)?),
        };
        Ok(ServoSettings {
            domain: c.ipc.domain.clone(),
            period_ns: c.control.period_ns(),
            rt: rt_settings(c),
            housekeeping_cpu: c.rt.other_cpu(),
            policy: ServoPolicy::from_config(c),
            couples: c.coupling_at_servo(),
            backend,
            late_wakeups: LateWakeupSettings {
                at_s: c.faults.servo_late_wakeup_at_s.clone(),
                extra_ns: ns_of_ms(c.faults.servo_late_wakeup_ms),
            },
            config: std::sync::Arc::new(c.clone()),
        })
    }
}

/// The configured fault injection, in plant ticks.
pub fn sim_faults(c: &Config) -> SimFaults {
    let f = &c.faults;
    let tick = |t: f64| (t / c.control.period_s).round() as u64;
    SimFaults {
        force_spike: f.force_spike_at_s.map(|t| (tick(t), f.force_spike_n)),
        force_nan: f.force_nan_at_s.map(tick),
        force_dropout: f
            .force_dropout_at_s
            .map(|t| (tick(t), tick(t + f.force_dropout_s))),
        force_stuck: f.force_stuck_at_s.map(tick),
        encoder_glitch: f
            .encoder_glitch_at_s
            .map(|t| (tick(t), f.encoder_glitch_rad)),
        torque_saturation: f
            .torque_saturation_at_s
            .map(|t| (tick(t), f.torque_saturation_nm)),
        wall_stiffness: f
            .wall_stiffness_at_s
            .map(|t| (tick(t), f.wall_stiffness_n_per_m)),
    }
}

/// `rt.*` as the real-time set-up takes it.
pub fn rt_settings(c: &Config) -> RtSettings {
    RtSettings {
        policy: match c.rt.policy {
            RtPolicy::Fifo => SchedPolicy::Fifo,
            RtPolicy::Other => SchedPolicy::Other,
        },
        priority: c.rt.priority,
        cpu: c.rt.rt_cpu(),
        lock_memory: c.rt.lock_memory,
        prefault_stack_kib: c.rt.prefault_stack_kib,
        prefault_heap_kib: c.rt.prefault_heap_kib,
        require: c.rt.require,
    }
}
