//! The plant of any serial arm: N = 1..7 joints, a task space of D = 2 or 3
//! coordinates, under gravity, with PLANT.md's gear friction per joint,
//! joint limits as stiff stops, a stiff plane anywhere in the task space
//! and the force sensor at the tool.
//!
//! [`ChainPlant`] is [`ArmPlant`](crate::ArmPlant) generalised: with
//! [`PlanarArm2`] and [`Integrator::SemiImplicitEuler`] it integrates the
//! same equations in the same order (its states agree with `ArmPlant`'s to
//! round-off; `tests/chain.rs` measures how closely).
//!
//! Per substep of h = dt / substeps, with the torque τ held over the tick:
//!
//! ```text
//! M q̈ = τ − C q̇ − b∘q̇ − g(q) + Jᵀ F_wall + τ_stops     (+ friction impulses)
//! ```
//!
//! - Gear friction: velocity-level impulses, joint i's bounded by
//!   (Cᵢ + loadᵢ·|τᵢ|)·h, the least-kinetic-energy solution of the box
//!   (see [`solve_friction`]): a stuck joint's velocity is exactly zero and
//!   friction never adds energy.
//! - Joint limits: a unilateral spring–damper in joint space per limit
//!   ([`StopParams`]), pushing only.
//! - The wall: a frictionless unilateral spring–damper [`Plane`].
//! - Torques: clamped to each joint's limit; a non-finite torque is zeroed.
//!
//! Two integrators ([`Integrator`]): arm.rs's semi-implicit Euler, and a
//! symplectic Euler in (q, p) that does not gain energy on an arm whose
//! mass matrix depends on q (semi-implicit Euler does, slowly). Both
//! evaluate the dynamics once per substep ([`ChainModel::evaluate`]).
//!
//! The energy audit: `D(t) = ∫ (Fd − Fe)·ẋ dt − (T + ΔV + V_stops)`, with
//! T the kinetic energy, ΔV the change of gravity's potential since the start
//! (from the model when it knows it, [`ChainTerms::potential`]; otherwise
//! ∫ g·dq by the trapezoid rule over each substep) and V_stops the energy in
//! the stops' springs. [`EnergyAudit::kinetic`] holds that stored sum here;
//! [`ChainPlant::energy`] splits it.
//!
//! `step` allocates nothing (`tests/chain_no_alloc.rs`).

#![deny(missing_docs)]

use crate::arm::{FrictionParams, MAX_SENSOR_LATENCY, SensorParams, Wall};
use crate::audit::EnergyAudit;
use crate::rng::NoiseRng;
use mbfc_control::{ArmDynamics, ArmTerms, PlanarArm2};
use mbfc_dynamics::{Data, TaskArm};
use nalgebra::{SMatrix, SVector};

const HISTORY: usize = MAX_SENSOR_LATENCY + 1;

/// Everything one substep needs at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainTerms<const N: usize, const D: usize> {
    /// Tool position.
    pub x: SVector<f64, D>,
    /// Tool Jacobian, ẋ = J q̇.
    pub jacobian: SMatrix<f64, D, N>,
    /// M(q), rotor inertia (armature) included.
    pub mass: SMatrix<f64, N, N>,
    /// C(q, v) at the velocity `evaluate` was given (Ṁ − 2C skew).
    pub coriolis: SMatrix<f64, N, N>,
    /// g(q), the torque that holds the arm still.
    pub gravity: SVector<f64, N>,
    /// Gravity's potential energy V(q) (any constant offset) when the model
    /// knows it; `None` makes the audit integrate g·dq instead.
    pub potential: Option<f64>,
}

impl<const N: usize, const D: usize> Default for ChainTerms<N, D> {
    fn default() -> Self {
        ChainTerms {
            x: SVector::zeros(),
            jacobian: SMatrix::zeros(),
            mass: SMatrix::identity(),
            coriolis: SMatrix::zeros(),
            gravity: SVector::zeros(),
            potential: None,
        }
    }
}

/// An [`ArmDynamics`] that gives all of a substep's terms from one pass.
///
/// [`TaskArm`]'s separate trait methods each redo the kinematics (five
/// passes a substep); its implementation here runs
/// [`mbfc_dynamics::FixedModel::compute_all`] once into buffers kept by the
/// plant. [`PlanarArm2`] uses its closed form. Any other `ArmDynamics` gets
/// the fallback through [`ViaArmDynamics`].
pub trait ChainModel<const N: usize, const D: usize>: ArmDynamics<N, D> {
    /// Scratch space for [`ChainModel::evaluate`], kept by the plant so the
    /// substep neither allocates nor rebuilds it.
    type Buffers: Clone + std::fmt::Debug + Send;

    /// Fresh buffers.
    fn buffers(&self) -> Self::Buffers;

    /// The terms at `q`, with C at velocity `v`, into `out`. Must not allocate.
    fn evaluate(
        &self,
        buffers: &mut Self::Buffers,
        q: &SVector<f64, N>,
        v: &SVector<f64, N>,
        out: &mut ChainTerms<N, D>,
    );
}

impl ChainModel<2, 2> for PlanarArm2 {
    type Buffers = ();

    fn buffers(&self) {}

    fn evaluate(
        &self,
        _: &mut (),
        q: &SVector<f64, 2>,
        v: &SVector<f64, 2>,
        out: &mut ChainTerms<2, 2>,
    ) {
        // The terms ArmPlant integrates with, so the two agree to the bit here.
        let t = self.terms(q);
        out.x = t.x;
        out.jacobian = t.jacobian;
        out.mass = t.mass;
        out.coriolis = t.coriolis(v);
        out.gravity = SVector::zeros();
        out.potential = None;
    }
}

macro_rules! task_arm_chain {
    ($d:literal) => {
        impl<const N: usize> ChainModel<N, $d> for TaskArm<N, $d> {
            type Buffers = Box<Data<N>>;

            fn buffers(&self) -> Box<Data<N>> {
                // Boxed once at construction: Data<7> is ~5 kB, and the plant moves.
                Box::new(Data::new())
            }

            fn evaluate(
                &self,
                d: &mut Box<Data<N>>,
                q: &SVector<f64, N>,
                v: &SVector<f64, N>,
                out: &mut ChainTerms<N, $d>,
            ) {
                let d: &mut Data<N> = d;
                self.model.compute_all(d, q, v);
                out.x = d.tool_pos.fixed_rows::<$d>(0).into_owned();
                out.jacobian = d.jac.fixed_rows::<$d>(0).into_owned();
                out.mass = d.mass;
                out.coriolis = d.coriolis;
                out.gravity = d.gravity;
                out.potential = Some(self.model.potential_energy(d));
            }
        }
    };
}

task_arm_chain!(2);
task_arm_chain!(3);

/// Any [`ArmDynamics`] as a [`ChainModel`], through its separate methods
/// (the fallback; no potential energy, so the audit integrates g·dq).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViaArmDynamics<A>(pub A);

impl<A: ArmDynamics<N, D>, const N: usize, const D: usize> ArmDynamics<N, D> for ViaArmDynamics<A> {
    fn mass(&self, q: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        self.0.mass(q)
    }
    fn coriolis(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        self.0.coriolis(q, qd)
    }
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        self.0.jacobian(q)
    }
    fn jacobian_dot(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        self.0.jacobian_dot(q, qd)
    }
    fn forward_kinematics(&self, q: &SVector<f64, N>) -> SVector<f64, D> {
        self.0.forward_kinematics(q)
    }
    fn gravity(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        self.0.gravity(q)
    }
    fn terms(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> ArmTerms<N, D> {
        self.0.terms(q, qd)
    }
    fn mass_and_jacobian(&self, q: &SVector<f64, N>) -> (SMatrix<f64, N, N>, SMatrix<f64, D, N>) {
        self.0.mass_and_jacobian(q)
    }
}

impl<A: ArmDynamics<N, D>, const N: usize, const D: usize> ChainModel<N, D> for ViaArmDynamics<A> {
    type Buffers = ();

    fn buffers(&self) {}

    fn evaluate(
        &self,
        _: &mut (),
        q: &SVector<f64, N>,
        v: &SVector<f64, N>,
        out: &mut ChainTerms<N, D>,
    ) {
        out.x = self.0.forward_kinematics(q);
        out.jacobian = self.0.jacobian(q);
        out.mass = self.0.mass(q);
        out.coriolis = self.0.coriolis(q, v);
        out.gravity = self.0.gravity(q);
        out.potential = None;
    }
}

/// A frictionless unilateral spring–damper plane in the task space: the
/// surface passes through `point`, `normal` (unit; normalised by
/// [`ChainPlant::new`]) points out of the wall into free space. For D = 2 a
/// line in the x–y plane, as [`Wall`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane<const D: usize> {
    /// A point of the surface.
    pub point: SVector<f64, D>,
    /// Unit normal, out of the wall.
    pub normal: SVector<f64, D>,
    /// Stiffness (N/m).
    pub stiffness: f64,
    /// Damping (N s/m), acting only while in contact; the force never pulls.
    pub damping: f64,
}

impl<const D: usize> Plane<D> {
    /// Depth of `x` inside the wall (negative: in free space).
    pub fn penetration(&self, x: &SVector<f64, D>) -> f64 {
        (self.point - x).dot(&self.normal)
    }

    /// Force of the wall on the robot; pushes only (never pulls).
    pub fn force_on_robot(&self, x: &SVector<f64, D>, xd: &SVector<f64, D>) -> SVector<f64, D> {
        let depth = self.penetration(x);
        if depth <= 0.0 {
            return SVector::zeros();
        }
        let push = (self.stiffness * depth - self.damping * xd.dot(&self.normal)).max(0.0);
        self.normal * push
    }
}

impl From<Wall> for Plane<2> {
    fn from(w: Wall) -> Self {
        Plane {
            point: w.point,
            normal: w.normal,
            stiffness: w.stiffness,
            damping: w.damping,
        }
    }
}

/// One joint's gear, drive and travel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointParams {
    /// Viscous, Coulomb (= static) and load-dependent friction, output side.
    pub friction: FrictionParams,
    /// Symmetric torque limit (N m; `f64::INFINITY` for none).
    pub torque_limit: f64,
    /// Lower joint limit (rad or m; `f64::NEG_INFINITY` for none).
    pub lower: f64,
    /// Upper joint limit (`f64::INFINITY` for none).
    pub upper: f64,
}

impl Default for JointParams {
    /// Frictionless, unlimited torque and travel.
    fn default() -> Self {
        JointParams {
            friction: FrictionParams {
                viscous: 0.0,
                coulomb: 0.0,
                load_coefficient: 0.0,
            },
            torque_limit: f64::INFINITY,
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
        }
    }
}

/// The joint stops: past a limit by d > 0 a joint feels
/// `max(0, k·d − b·(velocity into the stop))` back out.
///
/// The defaults, k = 1e5 N m/rad and b = 20 N m s/rad, hold a joint within
/// 1 mrad of its limit against 87 N m (the Panda's largest torque). Explicit
/// in the substep, they are stable while `h²k/m + 2hb/m < 4` for the
/// joint's effective inertia m: at h = 0.1 ms (1 kHz, 10 substeps) for any
/// m above 1.3e-3 kg m², two orders below a geared joint's rotor inertia
/// (the Panda's armature is 0.1–0.3 kg m²). A stop bounces (damping ratio
/// 0.03 at 0.1 kg m²), as a hard stop does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopParams {
    /// Stiffness k (N m/rad, or N/m for a prismatic joint).
    pub stiffness: f64,
    /// Damping b (N m s/rad), only while in the stop; the stop never pulls.
    pub damping: f64,
}

impl StopParams {
    /// The documented defaults.
    pub const DEFAULT: StopParams = StopParams {
        stiffness: 1e5,
        damping: 20.0,
    };
}

impl Default for StopParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How a substep advances (both evaluate the dynamics once per substep).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Integrator {
    /// ArmPlant's semi-implicit Euler: `M v⁺ = M v + h (τ − C(q, v) v − …)`,
    /// then `q⁺ = q + h v⁺`. First order and not symplectic when M depends
    /// on q: it gains energy slowly. Measured on the Panda falling freely
    /// from the ready pose at h = 0.1 ms, no friction: +0.016 J after 1 s
    /// (the peak kinetic energy is 76 J), +0.71 J after 10 s, still rising.
    /// Use it to reproduce `ArmPlant`.
    SemiImplicitEuler,
    /// Symplectic Euler in (q, p = M v): `p⁺ = p + h (τ − g(q) + Cᵀ(q, v̂) v̂
    /// − …)`, `v⁺ = M(q)⁻¹ p⁺` (with the friction impulses), `q⁺ = q + h v⁺`.
    /// `Cᵀ v v = ½ ∂(vᵀ M v)/∂q` is the momentum's rate (Ṁ = C + Cᵀ), taken
    /// at v̂ = 2v⁺ₖ₋₁ − v⁺ₖ₋₂, an extrapolation of the step's own v⁺; exact
    /// symplectic Euler would iterate on v̂ = v⁺, which changes the result by
    /// O(h³) per step (measured: the same energy curve). Its energy error
    /// is bounded, with no drift: on the same fall, max |ΔE| 0.013 J over
    /// 1 s (1.8e-4 of the peak kinetic energy), 0.046 J over 10 s.
    #[default]
    SymplecticEuler,
}

/// A [`ChainPlant`]'s parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainPlantParams<A, const N: usize, const D: usize> {
    /// The arm's dynamics (M including the rotor inertia, gravity).
    pub arm: A,
    /// Per joint, base to tool.
    pub joints: [JointParams; N],
    /// The joint stops, for every joint with a finite limit.
    pub stops: StopParams,
    /// The wall, if any.
    pub wall: Option<Plane<D>>,
    /// The force sensor at the tool (σ per axis, latency, seed).
    pub sensor: SensorParams,
    /// Control tick (s).
    pub dt: f64,
    /// Integration substeps per tick (at least 1).
    pub substeps: usize,
    /// How a substep advances.
    pub integrator: Integrator,
}

/// Why [`ChainPlant::new`] refused its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChainParamsError {
    /// `dt` is not a positive finite number.
    Step(f64),
    /// A joint's parameter is negative, NaN, or (but for the torque limit
    /// and the joint limits) infinite.
    Joint {
        /// 0-based.
        joint: usize,
        /// Which parameter.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A joint's lower limit is above its upper limit.
    LimitsReversed {
        /// 0-based.
        joint: usize,
    },
    /// The stops' stiffness or damping is negative or not finite.
    Stops,
    /// The wall's normal is zero or not finite, or its point, stiffness or
    /// damping is not a finite number (negative, for the last two).
    Wall,
    /// The start pose is not finite.
    StartNotFinite,
    /// The start pose is outside a joint's limits.
    StartOutsideLimits {
        /// 0-based.
        joint: usize,
    },
    /// M(q0) is not positive definite.
    MassNotPositiveDefinite,
}

impl std::fmt::Display for ChainParamsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ChainParamsError::Step(dt) => write!(f, "dt = {dt} s is not a positive time step"),
            ChainParamsError::Joint {
                joint,
                field,
                value,
            } => write!(
                f,
                "joint {}: {field} = {value} must be ≥ 0{}",
                joint + 1,
                if *field == "torque_limit" {
                    ""
                } else {
                    " and finite"
                }
            ),
            ChainParamsError::LimitsReversed { joint } => {
                write!(f, "joint {}: lower limit above upper limit", joint + 1)
            }
            ChainParamsError::Stops => {
                write!(
                    f,
                    "joint stops: stiffness and damping must be finite and ≥ 0"
                )
            }
            ChainParamsError::Wall => write!(
                f,
                "wall: needs a finite point, a nonzero finite normal, finite stiffness and damping ≥ 0"
            ),
            ChainParamsError::StartNotFinite => write!(f, "the start pose is not finite"),
            ChainParamsError::StartOutsideLimits { joint } => {
                write!(
                    f,
                    "joint {}: the start pose is outside its limits",
                    joint + 1
                )
            }
            ChainParamsError::MassNotPositiveDefinite => {
                write!(
                    f,
                    "the mass matrix at the start pose is not positive definite"
                )
            }
        }
    }
}

impl std::error::Error for ChainParamsError {}

/// What the controller can measure at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainSensors<const N: usize, const D: usize> {
    /// Encoder positions (ideal).
    pub q: SVector<f64, N>,
    /// Backward difference of the encoder positions over the tick.
    pub qd: SVector<f64, N>,
    /// Force the robot applies to the environment, delayed and noisy.
    pub fe: SVector<f64, D>,
}

/// The simulator's ground truth, for audits and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainTruth<const N: usize, const D: usize> {
    /// Time (s).
    pub t: f64,
    /// Joint positions.
    pub q: SVector<f64, N>,
    /// Joint velocities: the last substep's q̇ (a stuck joint's is exactly 0).
    pub qd: SVector<f64, N>,
    /// Tool position.
    pub x: SVector<f64, D>,
    /// Tool velocity J q̇.
    pub xd: SVector<f64, D>,
    /// True force the robot applies to the wall now.
    pub fe: SVector<f64, D>,
    /// Depth in the wall (−∞ without one; negative in free space).
    pub penetration: f64,
    /// Torque actually applied after the limits.
    pub tau_applied: SVector<f64, N>,
    /// Depth of each joint in its stop (0 between the limits).
    pub stop_depth: SVector<f64, N>,
}

/// The stored energy the audit subtracts, split (J).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainEnergy {
    /// Kinetic energy (for [`Integrator::SymplecticEuler`] the integrator's
    /// own, ½ pᵀ M⁻¹ p).
    pub kinetic: f64,
    /// Gravity's potential energy relative to the start pose.
    pub potential: f64,
    /// Energy in the joint stops' springs.
    pub stops: f64,
}

/// The generic plant (module docs).
#[derive(Debug, Clone)]
pub struct ChainPlant<A: ChainModel<N, D>, const N: usize, const D: usize> {
    params: ChainPlantParams<A, N, D>,
    buffers: A::Buffers,
    /// The terms at the current q (C at the velocity the next substep needs).
    terms: ChainTerms<N, D>,
    q: SVector<f64, N>,
    qd: SVector<f64, N>,
    /// Momentum for the symplectic integrator (M at the previous substep's q times qd).
    p: SVector<f64, N>,
    /// The velocity `terms.coriolis` was evaluated at (symplectic: the
    /// extrapolated velocity of the next substep).
    v_hat: SVector<f64, N>,
    q_last_tick: SVector<f64, N>,
    tick: u64,
    fe_readings: [SVector<f64, D>; HISTORY],
    tau_applied: SVector<f64, N>,
    /// Holding brakes engaged: the joints do not move.
    braked: bool,
    rng: NoiseRng,
    audit: EnergyAudit,
    energy: ChainEnergy,
    /// Potential from the model at the start, when the model gives it.
    v0: Option<f64>,
    unconverged: u64,
}

/// A torque limit `f64::clamp` accepts (it panics on NaN or a negative one).
fn sane_limit(limit: f64) -> f64 {
    if limit >= 0.0 { limit } else { 0.0 }
}

fn check_coefficient(
    joint: usize,
    field: &'static str,
    value: f64,
) -> Result<(), ChainParamsError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ChainParamsError::Joint {
            joint,
            field,
            value,
        })
    }
}

impl<A: ChainModel<N, D>, const N: usize, const D: usize> ChainPlant<A, N, D> {
    /// A plant at rest at joint position `q0`. Latencies above
    /// [`MAX_SENSOR_LATENCY`] are clamped to it, substeps to at least 1, and
    /// the wall's normal is normalised.
    pub fn new(
        mut params: ChainPlantParams<A, N, D>,
        q0: SVector<f64, N>,
    ) -> Result<Self, ChainParamsError> {
        if !(params.dt.is_finite() && params.dt > 0.0) {
            return Err(ChainParamsError::Step(params.dt));
        }
        for (i, j) in params.joints.iter().enumerate() {
            check_coefficient(i, "viscous", j.friction.viscous)?;
            check_coefficient(i, "coulomb", j.friction.coulomb)?;
            check_coefficient(i, "load_coefficient", j.friction.load_coefficient)?;
            if j.torque_limit.is_nan() || j.torque_limit < 0.0 {
                return Err(ChainParamsError::Joint {
                    joint: i,
                    field: "torque_limit",
                    value: j.torque_limit,
                });
            }
            if j.lower.is_nan() || j.upper.is_nan() || j.lower > j.upper {
                return Err(ChainParamsError::LimitsReversed { joint: i });
            }
        }
        let s = params.stops;
        let valid = |v: f64| v.is_finite() && v >= 0.0;
        if !(valid(s.stiffness) && valid(s.damping)) {
            return Err(ChainParamsError::Stops);
        }
        if let Some(w) = params.wall.as_mut() {
            let n = w.normal.norm();
            let ok = n.is_finite()
                && n > 0.0
                && w.point.iter().all(|v| v.is_finite())
                && w.stiffness.is_finite()
                && w.stiffness >= 0.0
                && w.damping.is_finite()
                && w.damping >= 0.0;
            if !ok {
                return Err(ChainParamsError::Wall);
            }
            w.normal /= n;
        }
        if !q0.iter().all(|v| v.is_finite()) {
            return Err(ChainParamsError::StartNotFinite);
        }
        if let Some(joint) =
            (0..N).find(|&i| q0[i] < params.joints[i].lower || q0[i] > params.joints[i].upper)
        {
            return Err(ChainParamsError::StartOutsideLimits { joint });
        }
        params.sensor.latency_ticks = params.sensor.latency_ticks.min(MAX_SENSOR_LATENCY);
        params.substeps = params.substeps.max(1);
        let mut buffers = params.arm.buffers();
        let mut terms = ChainTerms::default();
        params
            .arm
            .evaluate(&mut buffers, &q0, &SVector::zeros(), &mut terms);
        if solve_masked(&terms.mass, &SVector::zeros(), &[true; N]).is_none() {
            return Err(ChainParamsError::MassNotPositiveDefinite);
        }
        let rng = NoiseRng::new(params.sensor.seed);
        let mut plant = ChainPlant {
            v0: terms.potential,
            params,
            buffers,
            terms,
            q: q0,
            qd: SVector::zeros(),
            p: SVector::zeros(),
            v_hat: SVector::zeros(),
            q_last_tick: q0,
            tick: 0,
            fe_readings: [SVector::zeros(); HISTORY],
            tau_applied: SVector::zeros(),
            braked: false,
            rng,
            audit: EnergyAudit::default(),
            energy: ChainEnergy {
                kinetic: 0.0,
                potential: 0.0,
                stops: 0.0,
            },
            unconverged: 0,
        };
        plant.record_sensor_reading();
        Ok(plant)
    }

    /// The parameters in use (after `new`'s clamping).
    pub fn params(&self) -> &ChainPlantParams<A, N, D> {
        &self.params
    }

    /// Ticks since the start.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Time since the start (s).
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.params.dt
    }

    /// The energy audit; its `kinetic` field holds the whole stored energy
    /// T + ΔV + V_stops (split by [`ChainPlant::energy`]).
    pub fn audit(&self) -> &EnergyAudit {
        &self.audit
    }

    /// The stored energy now, split.
    pub fn energy(&self) -> ChainEnergy {
        self.energy
    }

    /// Friction solves that hit their iteration cap (expected 0; see
    /// [`solve_friction`]).
    pub fn friction_unconverged(&self) -> u64 {
        self.unconverged
    }

    /// Change the wall's stiffness from now on (fault injection).
    pub fn set_wall_stiffness(&mut self, stiffness: f64) {
        if let Some(w) = self.params.wall.as_mut() {
            w.stiffness = stiffness;
        }
    }

    /// Change every joint's torque limit from now on (fault injection:
    /// saturation). A negative or NaN limit counts as 0.
    pub fn set_torque_limit(&mut self, limit: f64) {
        for j in self.params.joints.iter_mut() {
            j.torque_limit = sane_limit(limit);
        }
    }

    /// Change one joint's torque limit (0-based; ignored out of range). A
    /// negative or NaN limit counts as 0.
    pub fn set_joint_torque_limit(&mut self, joint: usize, limit: f64) {
        if let Some(j) = self.params.joints.get_mut(joint) {
            j.torque_limit = sane_limit(limit);
        }
    }

    fn wall_force(&self, x: &SVector<f64, D>, xd: &SVector<f64, D>) -> SVector<f64, D> {
        self.params
            .wall
            .as_ref()
            .map_or(SVector::zeros(), |w| w.force_on_robot(x, xd))
    }

    /// Depth of each joint in its stop.
    fn stop_depth(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        SVector::from_fn(|i, _| {
            let j = &self.params.joints[i];
            (j.lower - q[i]).max(q[i] - j.upper).max(0.0)
        })
    }

    /// The stops' torques and the energy in their springs.
    fn stops(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> (SVector<f64, N>, f64) {
        let StopParams { stiffness, damping } = self.params.stops;
        let mut tau = SVector::zeros();
        let mut energy = 0.0;
        for i in 0..N {
            let j = &self.params.joints[i];
            let below = j.lower - q[i];
            let above = q[i] - j.upper;
            if below > 0.0 {
                tau[i] = (stiffness * below - damping * qd[i]).max(0.0);
                energy += 0.5 * stiffness * below * below;
            } else if above > 0.0 {
                tau[i] = -(stiffness * above + damping * qd[i]).max(0.0);
                energy += 0.5 * stiffness * above * above;
            }
        }
        (tau, energy)
    }

    fn record_sensor_reading(&mut self) {
        let xd = self.terms.jacobian * self.qd;
        let fe_true = -self.wall_force(&self.terms.x, &xd);
        let sigma = self.params.sensor.noise_std;
        let mut noise = SVector::<f64, D>::zeros();
        for k in 0..D {
            noise[k] = self.rng.normal();
        }
        self.fe_readings[(self.tick % HISTORY as u64) as usize] = fe_true + noise * sigma;
    }

    /// The measurements available at the current tick.
    pub fn sense(&self) -> ChainSensors<N, D> {
        let latency = self.params.sensor.latency_ticks as u64;
        // Before the first reading reaches the controller, the sensor shows nothing.
        let fe = if self.tick >= latency {
            self.fe_readings[((self.tick - latency) % HISTORY as u64) as usize]
        } else {
            SVector::zeros()
        };
        ChainSensors {
            q: self.q,
            qd: (self.q - self.q_last_tick) / self.params.dt,
            fe,
        }
    }

    /// The state now.
    pub fn truth(&self) -> ChainTruth<N, D> {
        let x = self.terms.x;
        let xd = self.terms.jacobian * self.qd;
        ChainTruth {
            t: self.time(),
            q: self.q,
            qd: self.qd,
            x,
            xd,
            fe: -self.wall_force(&x, &xd),
            penetration: self
                .params
                .wall
                .map_or(f64::NEG_INFINITY, |w| w.penetration(&x)),
            tau_applied: self.tau_applied,
            stop_depth: self.stop_depth(&self.q),
        }
    }

    /// Engage or release the joints' holding brakes, as a drive does when
    /// its torque is switched off: an arm under gravity without them falls
    /// the moment the servo stops commanding (Standby, after a safe stop).
    /// Engaged, the joints stand still whatever the torque.
    pub fn set_brakes(&mut self, on: bool) {
        if on && !self.braked {
            self.qd = SVector::zeros();
            self.p = SVector::zeros();
            self.v_hat = SVector::zeros();
            let q = self.q;
            self.params
                .arm
                .evaluate(&mut self.buffers, &q, &SVector::zeros(), &mut self.terms);
        }
        self.braked = on;
    }

    /// Whether the holding brakes are engaged.
    pub fn braked(&self) -> bool {
        self.braked
    }

    /// Advance one control tick with `tau` held. `fd` is the operator's
    /// desired force over this tick; it only feeds the energy audit.
    pub fn step(&mut self, tau: &SVector<f64, N>, fd: &SVector<f64, D>) {
        // A non-finite command must not poison the state: a real drive rejects it.
        let tau = SVector::<f64, N>::from_fn(|i, _| {
            let (t, limit) = (tau[i], self.params.joints[i].torque_limit);
            if t.is_finite() {
                t.clamp(-limit, limit)
            } else {
                0.0
            }
        });
        self.tau_applied = tau;
        let fd = fd.map(|f| if f.is_finite() { f } else { 0.0 });
        self.q_last_tick = self.q;
        if self.braked {
            self.tick += 1;
            self.record_sensor_reading();
            return;
        }
        let h = self.params.dt / self.params.substeps as f64;
        let joints = &self.params.joints;
        let viscous = SVector::<f64, N>::from_fn(|i, _| joints[i].friction.viscous);
        let bound = SVector::<f64, N>::from_fn(|i, _| {
            let f = &joints[i].friction;
            (f.coulomb + f.load_coefficient * tau[i].abs()) * h
        });
        let symplectic = self.params.integrator == Integrator::SymplecticEuler;
        for _ in 0..self.params.substeps {
            let x = self.terms.x;
            let j = self.terms.jacobian;
            let g = self.terms.gravity;
            let v = self.qd;
            let f_wall = self.wall_force(&x, &(j * v));
            let (tau_stops, _) = self.stops(&self.q, &v);
            // Same order of operations as ArmPlant for the planar arm (g = τ_stops = 0).
            let rhs = if symplectic {
                let tau_net = tau + self.terms.coriolis.transpose() * self.v_hat
                    - v.component_mul(&viscous)
                    - g
                    + j.transpose() * f_wall
                    + tau_stops;
                self.p + tau_net * h
            } else {
                let tau_net = tau - self.terms.coriolis * v - v.component_mul(&viscous) - g
                    + j.transpose() * f_wall
                    + tau_stops;
                self.terms.mass * v + tau_net * h
            };
            let (v_new, converged) = solve_friction(&self.terms.mass, &rhs, &bound, &v);
            if !converged {
                self.unconverged += 1;
            }
            if symplectic {
                self.p = self.terms.mass * v_new;
            }
            self.qd = v_new;
            self.q += v_new * h;

            // The next substep's C: at its own velocity (Euler), or at the
            // extrapolated next velocity (symplectic).
            let v_eval = if symplectic { v_new * 2.0 - v } else { v_new };
            self.v_hat = v_eval;
            let q_new = self.q;
            self.params
                .arm
                .evaluate(&mut self.buffers, &q_new, &v_eval, &mut self.terms);

            let dx = self.terms.x - x;
            // Wall force at the midpoint makes the spring's work exact, so the
            // audit measures the controller and friction, not the integrator.
            let fe_mid = -self.wall_force(&((x + self.terms.x) * 0.5), &(dx / h));
            let work = (fd - fe_mid).dot(&dx);
            let kinetic = if symplectic {
                // ½ pᵀ M⁻¹ p: the energy symplectic Euler keeps (½ v̇ᵀ M v would wobble 4× more).
                solve_masked(&self.terms.mass, &self.p, &[true; N])
                    .map_or(0.0, |w| 0.5 * self.p.dot(&w))
            } else {
                0.5 * self.qd.dot(&(self.terms.mass * self.qd))
            };
            self.energy.potential = match (self.terms.potential, self.v0) {
                (Some(v1), Some(v0)) => v1 - v0,
                // Trapezoid rule for ∫ g·dq along the substep (g = ∂V/∂q).
                _ => self.energy.potential + 0.5 * (g + self.terms.gravity).dot(&(v_new * h)),
            };
            self.energy.stops = self.stops(&q_new, &v_new).1;
            self.energy.kinetic = kinetic;
            self.audit
                .record(work, kinetic + self.energy.potential + self.energy.stops);
        }
        self.tick += 1;
        self.record_sensor_reading();
    }
}

/// Gauss–Seidel sweeps before [`solve_friction`] hands over to its
/// active-set method.
pub const FRICTION_SWEEPS: usize = 3;

/// Most iterations of the active-set method (each adds or drops one joint;
/// a solve needs at most a few per joint).
const ACTIVE_SET_MAX_ITER: usize = 64;

/// Coulomb friction as velocity-level impulses: the velocity `v` after the
/// substep solves
///
/// ```text
/// min ½ vᵀ M v − vᵀ r + Σᵢ bᵢ |vᵢ|      (r = M v_free, the momentum without friction)
/// ```
///
/// the dual of PLANT.md's box-constrained problem (the impulses
/// `p = r − M v`, `|pᵢ| ≤ bᵢ`, that leave the least kinetic energy). Its
/// optimality conditions are Coulomb's law: a sliding joint's impulse is
/// `bᵢ` against its motion, a stuck joint's velocity is zero and its
/// impulse inside its bound.
///
/// Projected Gauss–Seidel over the joints first: joint i's impulse that
/// would stop it given the others is `rᵢ − Σⱼ≠ᵢ Mᵢⱼ vⱼ`; projected onto
/// `[−bᵢ, bᵢ]`, what is left moves the joint (a soft threshold, which
/// leaves a stuck joint at exactly 0). Warm-started from `warm` (the
/// velocity before the substep).
///
/// Convergence check: after each sweep, the sweep's guess of which joints
/// slide (and which way) is solved exactly — `M_FF v_F = r_F − b_F sign(v_F)`,
/// `v_S = 0` — and accepted if it satisfies Coulomb's law (each sliding
/// joint still moves the way its impulse opposes, each stuck joint's
/// impulse within its bound, both to 1e-12 relative). The answer is then
/// exact, not within a tolerance: a stuck joint's velocity is exactly zero,
/// and two joints give arm.rs's case-by-case solution to round-off. With
/// the warm start the first check nearly always passes.
///
/// Gauss–Seidel converges slowly when M couples its joints strongly, so
/// after [`FRICTION_SWEEPS`] sweeps an active-set method on the box
/// (Nocedal & Wright §16.5, on the impulses) finishes from the sweeps'
/// guess: it solves the same exact subproblems, stepping to the first bound
/// it crosses or releasing the joint that violates Coulomb's law most, and
/// ends in finitely many steps for a positive definite M. Should it not
/// (a cap of 64 steps), the last sweep's velocities are returned and the
/// second value is false.
///
/// Without friction (all bounds 0) it is one Cholesky solve of `M v = r`.
pub fn solve_friction<const N: usize>(
    m: &SMatrix<f64, N, N>,
    r: &SVector<f64, N>,
    bound: &SVector<f64, N>,
    warm: &SVector<f64, N>,
) -> (SVector<f64, N>, bool) {
    if bound.iter().all(|&b| b == 0.0)
        && let Some(v) = solve_masked(m, r, &[true; N])
    {
        return (v, true);
    }
    let mut v = *warm;
    for _ in 0..FRICTION_SWEEPS {
        for i in 0..N {
            let mut stop = r[i];
            for k in 0..N {
                if k != i {
                    stop -= m[(i, k)] * v[k];
                }
            }
            v[i] = if stop > bound[i] {
                (stop - bound[i]) / m[(i, i)]
            } else if stop < -bound[i] {
                (stop + bound[i]) / m[(i, i)]
            } else {
                0.0
            };
        }
        let signs = signs_of(&v, bound);
        if let Some((exact, _)) = subproblem(m, r, bound, &signs)
            && coulomb_violation(&exact, r, m, bound, &signs).is_none()
        {
            return (exact, true);
        }
    }
    match active_set(m, r, bound, signs_of(&v, bound)) {
        Some(exact) => (exact, true),
        None => (v, false),
    }
}

/// Which way each joint slides (0: stuck). A joint without friction always
/// counts as sliding: its impulse is 0 whichever way it moves.
fn signs_of<const N: usize>(v: &SVector<f64, N>, bound: &SVector<f64, N>) -> [f64; N] {
    std::array::from_fn(|i| {
        if bound[i] == 0.0 || v[i] > 0.0 {
            1.0
        } else if v[i] < 0.0 {
            -1.0
        } else {
            0.0
        }
    })
}

/// The exact solution with the sliding set and directions `signs`: the
/// velocities and the impulses.
fn subproblem<const N: usize>(
    m: &SMatrix<f64, N, N>,
    r: &SVector<f64, N>,
    bound: &SVector<f64, N>,
    signs: &[f64; N],
) -> Option<(SVector<f64, N>, SVector<f64, N>)> {
    let sliding: [bool; N] = std::array::from_fn(|i| signs[i] != 0.0);
    let rhs = SVector::<f64, N>::from_fn(|i, _| {
        if sliding[i] {
            r[i] - bound[i] * signs[i]
        } else {
            0.0
        }
    });
    let v = solve_masked(m, &rhs, &sliding)?;
    let mut p = r - m * v;
    for i in 0..N {
        if sliding[i] {
            p[i] = bound[i] * signs[i];
        }
    }
    Some((v, p))
}

/// What breaks Coulomb's law in a subproblem's solution, if anything: a
/// stuck joint whose impulse is beyond its bound (`Err`), or the sliding
/// joint moving most against its impulse (`Ok`).
fn coulomb_violation<const N: usize>(
    v: &SVector<f64, N>,
    r: &SVector<f64, N>,
    m: &SMatrix<f64, N, N>,
    bound: &SVector<f64, N>,
    signs: &[f64; N],
) -> Option<Result<usize, usize>> {
    let p = r - m * v;
    let tol_p = 1e-12 * (r.amax() + bound.amax());
    let tol_v = 1e-12 * v.amax();
    let mut worst = None;
    let mut worst_v = -tol_v;
    for i in 0..N {
        if signs[i] == 0.0 {
            if p[i].abs() > bound[i] + tol_p {
                return Some(Err(i));
            }
        } else if bound[i] > 0.0 && v[i] * signs[i] < worst_v {
            worst_v = v[i] * signs[i];
            worst = Some(Ok(i));
        }
    }
    worst
}

/// The primal active-set method on the impulses' box, from a guess of the
/// sliding joints ([`solve_friction`]).
fn active_set<const N: usize>(
    m: &SMatrix<f64, N, N>,
    r: &SVector<f64, N>,
    bound: &SVector<f64, N>,
    mut signs: [f64; N],
) -> Option<SVector<f64, N>> {
    let tol_p = 1e-12 * (r.amax() + bound.amax());
    // A feasible start: the guess's impulses, clamped into the box (a
    // clamped joint joins the sliding set at that bound).
    let (_, mut p) = subproblem(m, r, bound, &signs)?;
    for i in 0..N {
        if signs[i] == 0.0 && p[i].abs() > bound[i] {
            signs[i] = p[i].signum();
            p[i] = bound[i] * signs[i];
        }
    }
    for _ in 0..ACTIVE_SET_MAX_ITER {
        let (v, target) = subproblem(m, r, bound, &signs)?;
        // Step toward the subproblem's impulses, stopping at the first bound crossed.
        let mut alpha = 1.0;
        let mut blocking = None;
        for i in 0..N {
            if signs[i] == 0.0 && target[i].abs() > bound[i] + tol_p {
                let a = (bound[i] * target[i].signum() - p[i]) / (target[i] - p[i]);
                if a < alpha {
                    alpha = a;
                    blocking = Some(i);
                }
            }
        }
        if let Some(j) = blocking {
            p += (target - p) * alpha.max(0.0);
            signs[j] = target[j].signum();
            p[j] = bound[j] * signs[j];
            continue;
        }
        p = target;
        match coulomb_violation(&v, r, m, bound, &signs) {
            None => return Some(v),
            // The joint sliding against its impulse sticks instead.
            Some(Ok(i)) => signs[i] = 0.0,
            // Not reached: the step above keeps the stuck impulses in the box.
            Some(Err(_)) => return None,
        }
    }
    None
}

/// Solves `M u = b` over the joints with `free[i]`, `u = 0` elsewhere (the
/// principal submatrix by Cholesky, in place on the stack). `None` if that
/// submatrix is not positive definite.
fn solve_masked<const N: usize>(
    m: &SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
    free: &[bool; N],
) -> Option<SVector<f64, N>> {
    let mut l = SMatrix::<f64, N, N>::zeros();
    for c in 0..N {
        if !free[c] {
            continue;
        }
        let mut d = m[(c, c)];
        for k in 0..c {
            if free[k] {
                d -= l[(c, k)] * l[(c, k)];
            }
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let dc = d.sqrt();
        l[(c, c)] = dc;
        for i in c + 1..N {
            if free[i] {
                let mut s = m[(i, c)];
                for k in 0..c {
                    if free[k] {
                        s -= l[(i, k)] * l[(c, k)];
                    }
                }
                l[(i, c)] = s / dc;
            }
        }
    }
    let mut y = SVector::<f64, N>::zeros();
    for i in 0..N {
        if free[i] {
            let mut s = b[i];
            for k in 0..i {
                if free[k] {
                    s -= l[(i, k)] * y[k];
                }
            }
            y[i] = s / l[(i, i)];
        }
    }
    let mut u = SVector::<f64, N>::zeros();
    for i in (0..N).rev() {
        if free[i] {
            let mut s = y[i];
            for k in i + 1..N {
                if free[k] {
                    s -= l[(k, i)] * u[k];
                }
            }
            u[i] = s / l[(i, i)];
        }
    }
    Some(u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    /// arm.rs's exact two-joint solution: the oracle.
    use crate::arm::friction_impulse;

    /// A random SPD matrix with strong coupling, as an arm's M.
    fn spd<const N: usize>(rng: &mut NoiseRng) -> SMatrix<f64, N, N> {
        let a = SMatrix::<f64, N, N>::from_fn(|_, _| rng.normal());
        a * a.transpose() + SMatrix::identity() * 0.05
    }

    #[test]
    fn two_joints_agree_with_arm_rs_exact_solution() {
        let mut rng = NoiseRng::new(3);
        let planar = PlanarArm2 {
            l1: 0.35,
            l2: 0.35,
            a1: 0.28585,
            a2: 0.06738,
            a3: 0.05514,
            jr: 0.12769,
        };
        let (mut worst, mut stuck, mut one, mut both) = (0.0f64, 0, 0, 0);
        for case in 0..200_000 {
            let m = if case % 2 == 0 {
                spd::<2>(&mut rng)
            } else {
                planar.mass(&Vector2::new(0.0, rng.normal() * 2.0))
            };
            let m_inv = m.try_inverse().expect("SPD");
            let v_free = Vector2::new(rng.normal(), rng.normal()) * 0.1;
            let bound = Vector2::new(rng.normal().abs(), rng.normal().abs()) * 0.02;
            let warm = Vector2::new(rng.normal(), rng.normal()) * 0.1 * (case % 3) as f64;
            let exact = friction_impulse(&m, &m_inv, &v_free, &bound);
            let (v, ok) = solve_friction(&m, &(m * v_free), &bound, &warm);
            assert!(ok, "case {case}");
            worst = worst.max((v - exact).amax() / (1.0 + v_free.amax()));
            // Exactly the same joints stuck, exactly zero.
            for i in 0..2 {
                assert_eq!(v[i] == 0.0, exact[i] == 0.0, "case {case}: {v} vs {exact}");
            }
            match v.iter().filter(|&&x| x == 0.0).count() {
                2 => stuck += 1,
                1 => one += 1,
                _ => both += 1,
            }
        }
        println!(
            "PGS vs arm.rs's exact 2-joint friction: max difference {worst:.2e} (relative); {stuck} both stuck, {one} one stuck, {both} both sliding"
        );
        assert!(worst < 1e-12);
        assert!(stuck > 1000 && one > 1000 && both > 1000);
    }

    #[test]
    fn seven_joints_satisfy_coulomb_and_never_add_energy() {
        let mut rng = NoiseRng::new(5);
        let mut stuck_hist = [0usize; 3];
        for case in 0..50_000 {
            let m = spd::<7>(&mut rng);
            let v_free = SVector::<f64, 7>::from_fn(|_, _| rng.normal()) * 0.1;
            let scale = 0.3 * rng.normal().abs();
            let bound = SVector::<f64, 7>::from_fn(|_, _| rng.normal().abs()) * scale;
            let r = m * v_free;
            let (v, ok) = solve_friction(&m, &r, &bound, &SVector::zeros());
            assert!(ok, "case {case}");
            let p = r - m * v;
            for i in 0..7 {
                if v[i] == 0.0 {
                    assert!(p[i].abs() <= bound[i] * (1.0 + 1e-9) + 1e-15, "case {case}");
                } else {
                    // Full friction against the motion.
                    assert!(
                        (p[i] - bound[i] * v[i].signum()).abs() < 1e-12,
                        "case {case}"
                    );
                }
            }
            let ke = 0.5 * v.dot(&(m * v));
            let ke_free = 0.5 * v_free.dot(&r);
            assert!(
                ke <= ke_free * (1.0 + 1e-12),
                "case {case}: friction added energy"
            );
            let stuck = v.iter().filter(|&&x| x == 0.0).count();
            stuck_hist[match stuck {
                0 => 0,
                7 => 2,
                _ => 1,
            }] += 1;
        }
        println!("7 joints: none / some / all stuck in {stuck_hist:?} cases");
        assert!(stuck_hist.iter().all(|&n| n > 50), "{stuck_hist:?}");
    }

    #[test]
    fn masked_solve_is_the_principal_submatrix_solve() {
        let mut rng = NoiseRng::new(9);
        let m = spd::<5>(&mut rng);
        let b = SVector::<f64, 5>::from_fn(|_, _| rng.normal());
        let full = solve_masked(&m, &b, &[true; 5]).expect("SPD");
        assert!((m * full - b).amax() < 1e-10);
        let free = [true, false, true, true, false];
        let u = solve_masked(&m, &b, &free).expect("SPD");
        let mu = m * u;
        for i in 0..5 {
            if free[i] {
                assert!((mu[i] - b[i]).abs() < 1e-10);
            } else {
                assert_eq!(u[i], 0.0);
            }
        }
        assert!(solve_masked(&(-m), &b, &[true; 5]).is_none());
    }

    #[test]
    fn the_fallback_gives_the_closed_form_terms() {
        let arm = PlanarArm2 {
            l1: 0.35,
            l2: 0.35,
            a1: 0.28585,
            a2: 0.06738,
            a3: 0.05514,
            jr: 0.12769,
        };
        let (q, v) = (Vector2::new(0.3, 1.2), Vector2::new(-0.4, 0.7));
        let (mut a, mut b) = (ChainTerms::default(), ChainTerms::default());
        arm.evaluate(&mut (), &q, &v, &mut a);
        ViaArmDynamics(arm).evaluate(&mut (), &q, &v, &mut b);
        assert!((a.x - b.x).amax() < 1e-15);
        assert!((a.jacobian - b.jacobian).amax() < 1e-15);
        assert!((a.mass - b.mass).amax() < 1e-15);
        assert!((a.coriolis - b.coriolis).amax() < 1e-15);
        assert_eq!(b.gravity, Vector2::zeros());
    }

    #[test]
    fn a_plane_in_two_dimensions_is_the_wall() {
        let wall = Wall {
            point: Vector2::new(0.015, 0.2),
            normal: Vector2::new(0.6, 0.8),
            stiffness: 7e4,
            damping: 10.0,
        };
        let plane = Plane::from(wall);
        let mut rng = NoiseRng::new(2);
        for _ in 0..1000 {
            let x = Vector2::new(rng.normal(), rng.normal()) * 0.01 + wall.point;
            let xd = Vector2::new(rng.normal(), rng.normal());
            assert_eq!(plane.force_on_robot(&x, &xd), wall.force_on_robot(&x, &xd));
            assert_eq!(plane.penetration(&x), wall.penetration(&x));
        }
    }
}
