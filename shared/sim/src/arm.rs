//! The geared 2-DOF planar arm of PLANT.md in contact with a stiff wall.

use crate::audit::EnergyAudit;
use crate::rng::NoiseRng;
use mbfc_control::{JointAngles, PlanarArm2, PlanarTerms};
use nalgebra::{Matrix2, Vector2};

/// Gear friction per joint, output side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionParams {
    /// Viscous coefficient b (N m s/rad).
    pub viscous: f64,
    /// Coulomb (= static) level C (N m).
    pub coulomb: f64,
    /// Load-dependent part: the friction limit is C + this · |τ_motor| (gear mesh losses).
    pub load_coefficient: f64,
}

/// A frictionless unilateral spring–damper half-plane. `normal` points out of
/// the wall into free space; the wall surface passes through `point`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    /// A point on the wall's surface, m.
    pub point: Vector2<f64>,
    /// Unit normal, out of the wall into free space.
    pub normal: Vector2<f64>,
    /// Stiffness, N/m.
    pub stiffness: f64,
    /// Damping, N s/m (pushes only: the force is clamped at zero).
    pub damping: f64,
}

impl Wall {
    /// Depth of `x` inside the wall (negative: in free space).
    pub fn penetration(&self, x: &Vector2<f64>) -> f64 {
        (self.point - x).dot(&self.normal)
    }

    /// Force of the wall on the robot; pushes only (never pulls).
    pub fn force_on_robot(&self, x: &Vector2<f64>, xd: &Vector2<f64>) -> Vector2<f64> {
        let depth = self.penetration(x);
        if depth <= 0.0 {
            return Vector2::zeros();
        }
        let push = (self.stiffness * depth - self.damping * xd.dot(&self.normal)).max(0.0);
        self.normal * push
    }
}

/// The end-effector force sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// Standard deviation of the noise on each axis (N).
    pub noise_std: f64,
    /// The value read at tick k was true at tick k − latency.
    pub latency_ticks: usize,
    /// Seed of the noise generator.
    pub seed: u64,
}

/// The longest sensor latency the plant can model, in ticks.
pub const MAX_SENSOR_LATENCY: usize = 15;
const HISTORY: usize = MAX_SENSOR_LATENCY + 1;

#[derive(Debug, Clone, Copy, PartialEq)]
/// The simulated two-link arm's settings.
pub struct ArmPlantParams {
    /// The arm's dynamics.
    pub arm: PlanarArm2,
    /// Joint friction.
    pub friction: FrictionParams,
    /// Symmetric torque limit per joint (N m).
    pub torque_limit: f64,
    /// The wall the arm presses on (`None`: free space).
    pub wall: Option<Wall>,
    /// The force sensor.
    pub sensor: SensorParams,
    /// Control tick (s) and integration substeps per tick.
    pub dt: f64,
    /// Integration substeps per tick (the plant runs at `dt / substeps`).
    pub substeps: usize,
}

/// What the controller can measure at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSensors {
    /// Encoder positions, rad.
    pub q: Vector2<f64>,
    /// Backward difference of the encoder positions.
    pub qd: Vector2<f64>,
    /// Force the robot applies to the environment, delayed and noisy.
    pub fe: Vector2<f64>,
}

/// The simulator's ground truth, for audits and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmTruth {
    /// Time, s.
    pub t: f64,
    /// Joint positions, rad.
    pub q: Vector2<f64>,
    /// Joint velocities, rad/s.
    pub qd: Vector2<f64>,
    /// End-effector position, m.
    pub x: Vector2<f64>,
    /// End-effector velocity, m/s.
    pub xd: Vector2<f64>,
    /// True force the robot applies to the wall now.
    pub fe: Vector2<f64>,
    /// Depth of the end effector inside the wall, m (negative: free space).
    pub penetration: f64,
    /// Torque actually applied after the limit.
    pub tau_applied: Vector2<f64>,
}

#[derive(Debug, Clone)]
/// The simulated arm: the rigid-body dynamics with friction, the torque limit, a wall and a delayed, noisy force sensor.
pub struct ArmPlant {
    params: ArmPlantParams,
    q: Vector2<f64>,
    qd: Vector2<f64>,
    q_last_tick: Vector2<f64>,
    tick: u64,
    /// Sensor readings (truth + noise) by tick, ring-indexed.
    fe_readings: [Vector2<f64>; HISTORY],
    tau_applied: Vector2<f64>,
    rng: NoiseRng,
    audit: EnergyAudit,
}

impl ArmPlant {
    /// A plant at rest at joint position `q0`. Latencies above
    /// [`MAX_SENSOR_LATENCY`] are clamped to it.
    pub fn new(mut params: ArmPlantParams, q0: Vector2<f64>) -> Self {
        params.sensor.latency_ticks = params.sensor.latency_ticks.min(MAX_SENSOR_LATENCY);
        params.substeps = params.substeps.max(1);
        let mut plant = ArmPlant {
            params,
            q: q0,
            qd: Vector2::zeros(),
            q_last_tick: q0,
            tick: 0,
            fe_readings: [Vector2::zeros(); HISTORY],
            tau_applied: Vector2::zeros(),
            rng: NoiseRng::new(params.sensor.seed),
            audit: EnergyAudit::default(),
        };
        let terms = plant.params.arm.terms(&plant.q);
        plant.record_sensor_reading(&terms);
        plant
    }

    /// The settings it was made with.
    pub fn params(&self) -> &ArmPlantParams {
        &self.params
    }

    /// Ticks stepped so far.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Simulated time, s (ticks × dt).
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.params.dt
    }

    /// The energy audit so far.
    pub fn audit(&self) -> &EnergyAudit {
        &self.audit
    }

    /// Change the wall's stiffness from now on (fault injection).
    pub fn set_wall_stiffness(&mut self, stiffness: f64) {
        if let Some(w) = self.params.wall.as_mut() {
            w.stiffness = stiffness;
        }
    }

    /// Change the torque limit from now on (fault injection: saturation).
    pub fn set_torque_limit(&mut self, limit: f64) {
        self.params.torque_limit = limit;
    }

    fn wall_force(&self, x: &Vector2<f64>, xd: &Vector2<f64>) -> Vector2<f64> {
        self.params
            .wall
            .as_ref()
            .map_or(Vector2::zeros(), |w| w.force_on_robot(x, xd))
    }

    /// The force sensor's reading at the current state (`terms` at `q`).
    fn record_sensor_reading(&mut self, terms: &PlanarTerms) {
        let x = terms.x;
        let xd = terms.jacobian * self.qd;
        let fe_true = -self.wall_force(&x, &xd);
        let sigma = self.params.sensor.noise_std;
        let noise = Vector2::new(self.rng.normal(), self.rng.normal()) * sigma;
        self.fe_readings[(self.tick % HISTORY as u64) as usize] = fe_true + noise;
    }

    /// The measurements available at the current tick.
    pub fn sense(&self) -> ArmSensors {
        let latency = self.params.sensor.latency_ticks as u64;
        // Before the first reading reaches the controller, the sensor shows nothing.
        let fe = if self.tick >= latency {
            self.fe_readings[((self.tick - latency) % HISTORY as u64) as usize]
        } else {
            Vector2::zeros()
        };
        ArmSensors {
            q: self.q,
            qd: (self.q - self.q_last_tick) / self.params.dt,
            fe,
        }
    }

    /// The ground truth now.
    pub fn truth(&self) -> ArmTruth {
        // The sensor's own kinematics, so a noiseless reading is the truth to the bit.
        let terms = self.params.arm.terms(&self.q);
        let (x, xd) = (terms.x, terms.jacobian * self.qd);
        ArmTruth {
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
        }
    }

    /// Advance one control tick with `tau` held. `fd` is the operator's desired
    /// force over this tick; it only feeds the energy audit.
    pub fn step(&mut self, tau: &Vector2<f64>, fd: &Vector2<f64>) {
        let limit = self.params.torque_limit;
        // A non-finite command must not poison the state: a real drive rejects it.
        let tau = tau.map(|t| {
            if t.is_finite() {
                t.clamp(-limit, limit)
            } else {
                0.0
            }
        });
        self.tau_applied = tau;
        let fd = fd.map(|f| if f.is_finite() { f } else { 0.0 });
        self.q_last_tick = self.q;
        let h = self.params.dt / self.params.substeps as f64;
        let fr = self.params.friction;
        let bound = tau.map(|t| (fr.coulomb + fr.load_coefficient * t.abs()) * h);
        let arm = self.params.arm;
        // Exact at the tick, carried through the substeps (`JointAngles`).
        let mut angles = JointAngles::new(&self.q);
        let mut terms = arm.terms_at(&angles);
        for _ in 0..self.params.substeps {
            let x = terms.x;
            let j = terms.jacobian;
            let f_wall = self.wall_force(&x, &(j * self.qd));
            let m_inv = terms.mass_inverse();
            let c = terms.coriolis(&self.qd);
            let tau_net = tau - c * self.qd - self.qd * fr.viscous + j.transpose() * f_wall;
            let v_free = self.qd + m_inv * tau_net * h;
            self.qd = friction_impulse(&terms.mass, &m_inv, &v_free, &bound);
            let q_before = self.q;
            self.q += self.qd * h;

            angles.advance(&q_before, &self.q);
            terms = arm.terms_at(&angles);
            let dx = terms.x - x;
            // Wall force at the midpoint makes the spring's work exact, so the
            // audit measures the controller and friction, not the integrator.
            let fe_mid = -self.wall_force(&((x + terms.x) * 0.5), &(dx / h));
            let work = (fd - fe_mid).dot(&dx);
            let kinetic = 0.5 * self.qd.dot(&(terms.mass * self.qd));
            self.audit.record(work, kinetic);
        }
        self.tick += 1;
        // The sensor reads the state exactly (two sin/cos a tick, not twenty).
        self.record_sensor_reading(&arm.terms(&self.q));
    }
}

/// Coulomb friction as a velocity-level impulse p (joint space), |p_i| ≤
/// bound_i, that leaves the least kinetic energy: the box-constrained problem
/// projected Gauss–Seidel converges to, solved exactly for two joints by
/// trying each joint's stick / slide-up / slide-down case. A stuck joint's
/// velocity is exactly zero, and friction never adds energy.
pub(crate) fn friction_impulse(
    m: &Matrix2<f64>,
    m_inv: &Matrix2<f64>,
    v_free: &Vector2<f64>,
    bound: &Vector2<f64>,
) -> Vector2<f64> {
    const TOL: f64 = 1e-12;
    // Both stick.
    let p = m * v_free;
    if p[0].abs() <= bound[0] && p[1].abs() <= bound[1] {
        return Vector2::zeros();
    }
    // The common case in motion first: both slide the way they are going.
    let (s0, s1) = (v_free[0].signum(), v_free[1].signum());
    let v = v_free - m_inv * Vector2::new(s0 * bound[0], s1 * bound[1]);
    if v[0] * s0 > 0.0 && v[1] * s1 > 0.0 {
        return v;
    }
    // One sticks, the other slides with full friction opposing its motion.
    for (stick, slide) in [(0usize, 1usize), (1, 0)] {
        for sign in [1.0, -1.0] {
            let p_slide = sign * bound[slide];
            let p_stick = (v_free[stick] - m_inv[(stick, slide)] * p_slide) / m_inv[(stick, stick)];
            if p_stick.abs() > bound[stick] {
                continue;
            }
            let v_slide =
                v_free[slide] - m_inv[(slide, stick)] * p_stick - m_inv[(slide, slide)] * p_slide;
            if v_slide * sign >= -TOL {
                let mut v = Vector2::zeros();
                v[slide] = v_slide;
                return v;
            }
        }
    }
    // Both slide.
    for s0 in [1.0, -1.0] {
        for s1 in [1.0, -1.0] {
            let p = Vector2::new(s0 * bound[0], s1 * bound[1]);
            let v = v_free - m_inv * p;
            if v[0] * s0 >= -TOL && v[1] * s1 >= -TOL {
                return v;
            }
        }
    }
    // Unreachable for a positive definite M; fall back to the sign rule.
    v_free - m_inv * v_free.zip_map(bound, |v, b| b * v.signum())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_config::Config;

    fn params(friction: FrictionParams) -> ArmPlantParams {
        ArmPlantParams {
            arm: Config::default().arm.arm(),
            friction,
            torque_limit: 30.0,
            wall: None,
            sensor: SensorParams {
                noise_std: 0.0,
                latency_ticks: 2,
                seed: 1,
            },
            dt: 1e-3,
            substeps: 10,
        }
    }

    const PAPER_FRICTION: FrictionParams = FrictionParams {
        viscous: 0.5,
        coulomb: 0.3,
        load_coefficient: 0.25,
    };

    #[test]
    fn friction_holds_a_torque_below_its_limit_exactly() {
        // 0.35 N m on joint 1: limit is 0.3 + 0.25·0.35 = 0.3875, so it sticks.
        let mut plant = ArmPlant::new(params(PAPER_FRICTION), Vector2::new(0.5, -1.0));
        for _ in 0..500 {
            plant.step(&Vector2::new(0.35, -0.2), &Vector2::zeros());
        }
        assert_eq!(plant.truth().qd, Vector2::zeros());
        assert_eq!(plant.truth().q, Vector2::new(0.5, -1.0));
    }

    #[test]
    fn friction_breaks_away_above_its_limit_and_never_adds_energy() {
        let mut plant = ArmPlant::new(params(PAPER_FRICTION), Vector2::new(0.5, -1.0));
        for _ in 0..300 {
            plant.step(&Vector2::new(1.0, 0.0), &Vector2::zeros());
        }
        assert!(
            plant.truth().qd[0] > 0.1,
            "joint 1 moves: {}",
            plant.truth().qd
        );
        // Torque off: friction brings it to rest and stops it exactly.
        let mut last_ke = f64::INFINITY;
        for _ in 0..2000 {
            plant.step(&Vector2::zeros(), &Vector2::zeros());
            let ke = plant.audit().kinetic;
            assert!(ke <= last_ke + 1e-15, "friction added energy");
            last_ke = ke;
        }
        assert_eq!(plant.truth().qd, Vector2::zeros());
    }

    #[test]
    fn sensor_reads_the_force_of_two_ticks_ago() {
        let mut p = params(FrictionParams {
            viscous: 0.0,
            coulomb: 0.0,
            load_coefficient: 0.0,
        });
        let arm = p.arm;
        let q0 = arm
            .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
            .unwrap();
        // Wall right at the start, pushing in +x: contact from tick 0.
        p.wall = Some(Wall {
            point: Vector2::new(0.2501, 0.0),
            normal: Vector2::new(1.0, 0.0),
            stiffness: 7e4,
            damping: 0.0,
        });
        let mut plant = ArmPlant::new(p, q0);
        let mut truths = Vec::new();
        for k in 0..20 {
            let s = plant.sense();
            truths.push(plant.truth().fe);
            if k >= 2 {
                assert_eq!(s.fe, truths[k - 2], "tick {k}");
            } else {
                assert_eq!(s.fe, Vector2::zeros());
            }
            plant.step(&Vector2::zeros(), &Vector2::zeros());
        }
        assert!(
            truths[0].x < -5.0,
            "the robot presses on the wall: {}",
            truths[0]
        );
    }

    #[test]
    fn non_finite_torque_is_ignored_and_limit_applies() {
        let mut plant = ArmPlant::new(params(PAPER_FRICTION), Vector2::new(0.5, -1.0));
        plant.step(&Vector2::new(f64::NAN, 100.0), &Vector2::zeros());
        assert_eq!(plant.truth().tau_applied, Vector2::new(0.0, 30.0));
        assert!(plant.truth().q.iter().all(|v| v.is_finite()));
    }
}
