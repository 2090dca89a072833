//! The generic plant: against ArmPlant on the planar arm, and on the Panda
//! (config/robots/panda.urdf, PLANT.md's last section) under gravity:
//! holding, sticking, falling, pressing on a table, in its stops; the
//! sensor; the cost of a step.

use mbfc_config::Config;
use mbfc_control::{ArmDynamics, PlanarArm2};
use mbfc_dynamics::{LoadOptions, RobotModel, TaskArm};
use mbfc_sim::chain::{ChainPlant, ChainPlantParams, Integrator, JointParams, Plane, StopParams};
use mbfc_sim::{ArmPlant, ArmPlantParams, FrictionParams, SensorParams, Wall};
use nalgebra::{SVector, Vector2, Vector3};
use std::time::Instant;

type V7 = SVector<f64, 7>;

const PAPER_FRICTION: FrictionParams = FrictionParams {
    viscous: 0.5,
    coulomb: 0.3,
    load_coefficient: 0.25,
};

const NO_FRICTION: FrictionParams = FrictionParams {
    viscous: 0.0,
    coulomb: 0.0,
    load_coefficient: 0.0,
};

const QUIET: SensorParams = SensorParams {
    noise_std: 0.0,
    latency_ticks: 2,
    seed: 1,
};

/// PLANT.md's Panda start: the "ready" pose.
const READY: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

// ---------------------------------------------------------------- planar arm

fn planar_arm() -> PlanarArm2 {
    Config::default().arm.arm()
}

/// PLANT.md's start (0.25, 0.40), elbow up.
fn planar_start(arm: &PlanarArm2) -> Vector2<f64> {
    arm.inverse_kinematics(&Vector2::new(0.25, 0.4), true)
        .expect("reachable")
}

/// PLANT.md's wall, 0.235 m in −x from the start.
fn paper_wall() -> Wall {
    Wall {
        point: Vector2::new(0.015, 0.0),
        normal: Vector2::new(1.0, 0.0),
        stiffness: 7e4,
        damping: 10.0,
    }
}

fn planar_chain_params(
    friction: FrictionParams,
    wall: Option<Wall>,
    sensor: SensorParams,
) -> ChainPlantParams<PlanarArm2, 2, 2> {
    ChainPlantParams {
        arm: planar_arm(),
        joints: [JointParams {
            friction,
            torque_limit: 30.0,
            ..JointParams::default()
        }; 2],
        stops: StopParams::default(),
        wall: wall.map(Plane::from),
        sensor,
        dt: 1e-3,
        substeps: 10,
        integrator: Integrator::SemiImplicitEuler,
    }
}

/// The torque of tick `k` from the arm's state: breaks friction away,
/// stops and sticks, then presses on the wall with a sideways wobble that
/// makes the joints stick and slip against it.
fn planar_profile(arm: &PlanarArm2, k: usize, q: &Vector2<f64>) -> Vector2<f64> {
    let t = k as f64 * 1e-3;
    let jt = arm.jacobian(q).transpose();
    if t < 0.3 {
        jt * Vector2::new(-6.0, 0.0)
    } else if t < 1.0 {
        Vector2::new(0.1, -0.05)
    } else {
        jt * Vector2::new(-8.0, 3.0 * (std::f64::consts::TAU * 1.5 * t).sin())
    }
}

#[test]
fn the_planar_chain_is_arm_plant() {
    let sensor = SensorParams {
        noise_std: 0.05,
        latency_ticks: 2,
        seed: 7,
    };
    let arm = planar_arm();
    let q0 = planar_start(&arm);
    let mut reference = ArmPlant::new(
        ArmPlantParams {
            arm,
            friction: PAPER_FRICTION,
            torque_limit: 30.0,
            wall: Some(paper_wall()),
            sensor,
            dt: 1e-3,
            substeps: 10,
        },
        q0,
    );
    let mut chain = ChainPlant::new(
        planar_chain_params(PAPER_FRICTION, Some(paper_wall()), sensor),
        q0,
    )
    .expect("valid");
    let (mut dq, mut dqd, mut dfe, mut dsense, mut daudit) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let (mut identical, mut stuck_ticks, mut contact_ticks, mut slid_in_contact) = (0, 0, 0, 0);
    let fd = Vector2::new(-1.0, 0.5);
    let ticks = 3000;
    for k in 0..ticks {
        let (a, b) = (reference.truth(), chain.truth());
        let (sa, sb) = (reference.sense(), chain.sense());
        dq = dq.max((a.q - b.q).amax());
        dqd = dqd.max((a.qd - b.qd).amax());
        dfe = dfe.max((a.fe - b.fe).amax());
        dsense = dsense
            .max((sa.q - sb.q).amax())
            .max((sa.qd - sb.qd).amax())
            .max((sa.fe - sb.fe).amax());
        daudit = daudit.max((reference.audit().absorbed() - chain.audit().absorbed()).abs());
        if a.q == b.q && a.qd == b.qd {
            identical += 1;
        }
        let t = k as f64 * 1e-3;
        if (0.7..1.0).contains(&t) && a.qd == Vector2::zeros() {
            stuck_ticks += 1;
        }
        if a.penetration > 0.0 {
            contact_ticks += 1;
            if a.qd != Vector2::zeros() {
                slid_in_contact += 1;
            }
        }
        let tau = planar_profile(&arm, k, &a.q);
        reference.step(&tau, &fd);
        chain.step(&tau, &fd);
    }
    println!(
        "ChainPlant<PlanarArm2> vs ArmPlant over {ticks} ticks: max |Δq| {dq:.2e} rad, |Δq̇| {dqd:.2e} rad/s, |ΔFe| {dfe:.2e} N, sensors {dsense:.2e}, audit {daudit:.2e} J; bit-identical states on {identical} of {ticks} ticks"
    );
    println!(
        "  (the profile: stuck for {stuck_ticks} ticks of the 300 before 1 s after the first push, {contact_ticks} ticks in contact, sliding on {slid_in_contact} of them)"
    );
    assert!(stuck_ticks > 50, "the arm sticks after the push");
    assert!(contact_ticks > 1500, "the arm presses on the wall");
    assert!(
        slid_in_contact > 100 && slid_in_contact < contact_ticks,
        "stick-slip on the wall"
    );
    assert!(
        dq < 1e-9 && dqd < 1e-9,
        "states differ: {dq:e} rad, {dqd:e} rad/s"
    );
    assert!(dfe < 1e-4 && dsense < 1e-4 && daudit < 1e-9);
}

/// The same run on three models of the planar arm: the closed form, the
/// closed form through the ArmDynamics fallback, and config/robots/planar2.urdf
/// through mbfc-dynamics in a 2-D task (D = 2 of TaskArm, Jr as armature).
#[test]
fn the_planar_arm_from_its_urdf_runs_as_the_closed_form() {
    use mbfc_sim::chain::ViaArmDynamics;
    let arm = planar_arm();
    let q0 = planar_start(&arm);
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/planar2.urdf"
    );
    let opts = LoadOptions {
        tool_link: Some("tool".to_string()),
        ..LoadOptions::default()
    };
    let model = RobotModel::from_file(std::path::Path::new(path), &opts)
        .unwrap_or_else(|e| panic!("{e}"))
        .fixed::<2>()
        .expect("2 joints")
        .with_armature(Vector2::new(arm.jr, arm.jr))
        .with_gravity(Vector3::zeros());
    let p = planar_chain_params(PAPER_FRICTION, Some(paper_wall()), QUIET);
    let with = |integrator| {
        let mut p = p.clone();
        p.integrator = integrator;
        p
    };
    for integrator in [Integrator::SemiImplicitEuler, Integrator::SymplecticEuler] {
        let mut closed = ChainPlant::new(with(integrator), q0).expect("valid");
        let base = with(integrator);
        let mut via = ChainPlant::new(
            ChainPlantParams {
                arm: ViaArmDynamics(arm),
                joints: base.joints,
                stops: base.stops,
                wall: base.wall,
                sensor: base.sensor,
                dt: base.dt,
                substeps: base.substeps,
                integrator,
            },
            q0,
        )
        .expect("valid");
        let mut urdf = ChainPlant::new(
            ChainPlantParams {
                arm: TaskArm::<2, 2>::new(model),
                joints: base.joints,
                stops: base.stops,
                wall: base.wall,
                sensor: base.sensor,
                dt: base.dt,
                substeps: base.substeps,
                integrator,
            },
            q0,
        )
        .expect("valid");
        let (mut d_via, mut d_urdf, mut contact) = (0.0f64, 0.0f64, 0);
        for k in 0..3000 {
            let (a, b, c) = (closed.truth(), via.truth(), urdf.truth());
            d_via = d_via.max((a.q - b.q).amax()).max((a.qd - b.qd).amax());
            d_urdf = d_urdf.max((a.q - c.q).amax()).max((a.qd - c.qd).amax());
            contact += usize::from(a.penetration > 0.0);
            let tau = planar_profile(&arm, k, &a.q);
            closed.step(&tau, &Vector2::zeros());
            via.step(&tau, &Vector2::zeros());
            urdf.step(&tau, &Vector2::zeros());
        }
        println!(
            "{integrator:?}: closed form vs its fallback {d_via:.2e}, vs planar2.urdf {d_urdf:.2e} (max over q, q̇; {contact} ticks in contact)"
        );
        assert!(contact > 1000);
        assert!(d_via < 1e-9 && d_urdf < 1e-8, "{d_via:e} {d_urdf:e}");
    }
}

#[test]
fn the_planar_chain_sticks_like_arm_plant_and_limits_torque() {
    let q0 = Vector2::new(0.5, -1.0);
    for integrator in [Integrator::SemiImplicitEuler, Integrator::SymplecticEuler] {
        let mut p = planar_chain_params(PAPER_FRICTION, None, QUIET);
        p.integrator = integrator;
        // 0.35 N m on joint 1: the limit is 0.3 + 0.25·0.35 = 0.3875, so it sticks.
        let mut plant = ChainPlant::new(p.clone(), q0).expect("valid");
        for _ in 0..500 {
            plant.step(&Vector2::new(0.35, -0.2), &Vector2::zeros());
        }
        assert_eq!(plant.truth().qd, Vector2::zeros());
        assert_eq!(plant.truth().q, q0);
        let mut plant = ChainPlant::new(p, q0).expect("valid");
        plant.step(&Vector2::new(f64::NAN, 100.0), &Vector2::zeros());
        assert_eq!(plant.truth().tau_applied, Vector2::new(0.0, 30.0));
        plant.set_joint_torque_limit(1, 5.0);
        plant.step(&Vector2::new(-100.0, 100.0), &Vector2::zeros());
        assert_eq!(plant.truth().tau_applied, Vector2::new(-30.0, 5.0));
        plant.set_torque_limit(2.0);
        plant.step(&Vector2::new(-100.0, f64::INFINITY), &Vector2::zeros());
        assert_eq!(plant.truth().tau_applied, Vector2::new(-2.0, 0.0));
        // A nonsense limit is no torque, not a panic.
        plant.set_torque_limit(f64::NAN);
        plant.set_joint_torque_limit(1, -3.0);
        plant.step(&Vector2::new(1.0, 1.0), &Vector2::zeros());
        assert_eq!(plant.truth().tau_applied, Vector2::zeros());
        assert!(plant.truth().q.iter().all(|v| v.is_finite()));
    }
}

// ------------------------------------------------------------------- Panda

fn panda_model() -> RobotModel {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/panda.urdf"
    );
    let opts = LoadOptions {
        tool_link: Some("panda_hand_tcp".to_string()),
        ..LoadOptions::default()
    };
    RobotModel::from_file(std::path::Path::new(path), &opts).unwrap_or_else(|e| panic!("{e}"))
}

/// PLANT.md's Panda: fingers locked at 0 (the loader's default), armature
/// 0.3 on joints 1–4 and 0.1 on 5–7, gravity −z.
fn panda() -> (TaskArm<7, 3>, [JointParams; 7]) {
    let model = panda_model();
    let fixed = model
        .fixed::<7>()
        .expect("7 joints")
        .with_armature(V7::from_row_slice(&[0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1]))
        .with_gravity(Vector3::new(0.0, 0.0, -9.81));
    let mut joints = [JointParams::default(); 7];
    for (j, info) in joints.iter_mut().zip(&model.joints) {
        j.torque_limit = info.limits.effort;
        j.lower = info.limits.lower;
        j.upper = info.limits.upper;
    }
    (TaskArm::new(fixed), joints)
}

fn panda_params(
    friction: FrictionParams,
    wall: Option<Plane<3>>,
    integrator: Integrator,
) -> ChainPlantParams<TaskArm<7, 3>, 7, 3> {
    let (arm, mut joints) = panda();
    for j in joints.iter_mut() {
        j.friction = friction;
    }
    ChainPlantParams {
        arm,
        joints,
        stops: StopParams::default(),
        wall,
        sensor: QUIET,
        dt: 1e-3,
        substeps: 10,
        integrator,
    }
}

fn ready() -> V7 {
    V7::from_row_slice(&READY)
}

#[test]
fn the_panda_held_by_its_gravity_torque_stays_put() {
    let q0 = ready();
    for integrator in [Integrator::SymplecticEuler, Integrator::SemiImplicitEuler] {
        let p = panda_params(NO_FRICTION, None, integrator);
        let g = p.arm.gravity(&q0);
        let mut plant = ChainPlant::new(p, q0).expect("valid");
        let mut drift = 0.0f64;
        for _ in 0..1000 {
            plant.step(&g, &Vector3::zeros());
            drift = drift.max((plant.truth().q - q0).amax());
        }
        println!("{integrator:?}: τ = g(q0) held 1 s without friction: drift {drift:.2e} rad");
        assert!(drift < 1e-6, "drift {drift:e} rad");
    }
}

#[test]
fn the_panda_sticks_exactly_under_a_torque_below_its_friction() {
    let q0 = ready();
    let p = panda_params(PAPER_FRICTION, None, Integrator::SymplecticEuler);
    let g = p.arm.gravity(&q0);
    // 0.25 N m off gravity on every joint, alternating: under the 0.3 N m Coulomb level alone.
    let small = V7::from_fn(|i, _| if i % 2 == 0 { 0.25 } else { -0.25 });
    let mut plant = ChainPlant::new(p, q0).expect("valid");
    for _ in 0..1000 {
        plant.step(&(g + small), &Vector3::zeros());
        assert_eq!(plant.truth().qd, V7::zeros());
    }
    assert_eq!(plant.truth().q, q0);
    assert_eq!(plant.friction_unconverged(), 0);
    // Above the limit (0.3 + 0.25·|τ|) it breaks away.
    let p = panda_params(PAPER_FRICTION, None, Integrator::SymplecticEuler);
    let mut plant = ChainPlant::new(p, q0).expect("valid");
    let push = V7::from_fn(|i, _| if i == 0 { 1.0 } else { 0.0 });
    for _ in 0..200 {
        plant.step(&(g + push), &Vector3::zeros());
    }
    assert!(
        plant.truth().qd[0] > 0.01,
        "joint 1 moves: {}",
        plant.truth().qd
    );
}

struct Fall {
    max_err: f64,
    final_err: f64,
    peak_kinetic: f64,
    /// Least-squares slope of E − E0 over the run, times its duration.
    trend: f64,
}

/// Released from the ready pose, no friction, no stops, no torque: the
/// stored energy (kinetic + potential) against its start.
fn fall(integrator: Integrator, secs: f64) -> Fall {
    let mut p = panda_params(NO_FRICTION, None, integrator);
    for j in p.joints.iter_mut() {
        j.lower = f64::NEG_INFINITY;
        j.upper = f64::INFINITY;
    }
    let mut plant = ChainPlant::new(p, ready()).expect("valid");
    let ticks = (secs * 1e3).round() as usize;
    let (mut max_err, mut peak_kinetic) = (0.0f64, 0.0f64);
    let (mut st, mut se, mut stt, mut ste) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..ticks {
        plant.step(&V7::zeros(), &Vector3::zeros());
        let e = plant.energy();
        let err = e.kinetic + e.potential;
        max_err = max_err.max(err.abs());
        peak_kinetic = peak_kinetic.max(e.kinetic);
        let t = (k + 1) as f64 * 1e-3;
        st += t;
        se += err;
        stt += t * t;
        ste += t * err;
        // No work through the ports: the audit is minus the stored energy.
        assert!((plant.audit().absorbed() + err).abs() < 1e-9);
    }
    let n = ticks as f64;
    let e = plant.energy();
    Fall {
        max_err,
        final_err: e.kinetic + e.potential,
        peak_kinetic,
        trend: (n * ste - st * se) / (n * stt - st * st) * secs,
    }
}

#[test]
fn the_falling_panda_keeps_its_energy() {
    for secs in [1.0, 10.0] {
        for integrator in [Integrator::SymplecticEuler, Integrator::SemiImplicitEuler] {
            let f = fall(integrator, secs);
            println!(
                "{integrator:?}, free fall {secs} s at 0.1 ms: peak kinetic {:.2} J, max |ΔE| {:.3e} J ({:.2e} of it), ΔE at the end {:+.3e} J, trend {:+.3e} J",
                f.peak_kinetic,
                f.max_err,
                f.max_err / f.peak_kinetic,
                f.final_err,
                f.trend
            );
            // The arm really falls.
            assert!(f.peak_kinetic > 20.0, "peak kinetic {}", f.peak_kinetic);
            if integrator == Integrator::SymplecticEuler {
                assert!(
                    f.max_err < 1e-3 * f.peak_kinetic,
                    "energy error {:e} J",
                    f.max_err
                );
                if secs > 5.0 {
                    // Bounded, no drift: the trend is small beside the band.
                    assert!(
                        f.trend.abs() < 0.5 * f.max_err,
                        "drift {:e} J, band {:e} J",
                        f.trend,
                        f.max_err
                    );
                }
            } else if secs > 5.0 {
                // For the record: semi-implicit Euler gains energy.
                assert!(f.final_err > 0.0 && f.trend > 0.0);
            }
        }
    }
}

/// A table 0.235 m below the tool's start, normal +z.
fn table(arm: &TaskArm<7, 3>) -> Plane<3> {
    let x0 = arm.forward_kinematics(&ready());
    Plane {
        point: x0 - Vector3::new(0.0, 0.0, 0.235),
        normal: Vector3::new(0.0, 0.0, 1.0),
        stiffness: 7e4,
        damping: 10.0,
    }
}

#[test]
fn the_panda_pressed_on_a_table_settles_at_the_commanded_force() {
    // Viscous friction only: with PLANT.md's Coulomb and load terms the
    // 10 N command (a few N m at the joints) would not overcome the
    // friction of gravity's load (0.25·|g| ≈ 7 N m at joint 2).
    let friction = FrictionParams {
        viscous: 0.5,
        coulomb: 0.0,
        load_coefficient: 0.0,
    };
    let (arm, _) = panda();
    let mut plant = ChainPlant::new(
        panda_params(friction, Some(table(&arm)), Integrator::SymplecticEuler),
        ready(),
    )
    .expect("valid");
    let f = Vector3::new(0.0, 0.0, -10.0);
    // A joint damper in the "controller" (passive) settles the bounces and the null space.
    let kd = 5.0;
    let (mut first_contact, mut peak) = (None, 0.0f64);
    let (mut fe_sum, mut pen_sum, mut n) = (Vector3::zeros(), 0.0, 0.0);
    let ticks = 6000;
    for k in 0..ticks {
        let s = plant.sense();
        let tau = arm.gravity(&s.q) + arm.jacobian(&s.q).transpose() * f - s.qd * kd;
        plant.step(&tau, &f);
        let t = plant.truth();
        if t.penetration > 0.0 && first_contact.is_none() {
            first_contact = Some(k);
        }
        peak = peak.max(t.fe.norm());
        if k >= ticks - 1000 {
            fe_sum += t.fe;
            pen_sum += t.penetration;
            n += 1.0;
        }
    }
    let (fe, pen) = (fe_sum / n, pen_sum / n);
    println!(
        "table: contact at {:.3} s, peak {peak:.1} N; last 1 s: Fe = ({:.4}, {:.4}, {:.4}) N, penetration {:.4e} m (10/7e4 = {:.4e})",
        first_contact.unwrap_or(0) as f64 * 1e-3,
        fe.x,
        fe.y,
        fe.z,
        pen,
        10.0 / 7e4
    );
    assert!(first_contact.is_some());
    assert!((fe.z + 10.0).abs() < 0.3, "Fe {fe}");
    assert!(fe.x.abs() < 0.1 && fe.y.abs() < 0.1, "frictionless: {fe}");
    assert!(
        (pen - 10.0 / 7e4).abs() < 0.03 * 10.0 / 7e4,
        "penetration {pen:e}"
    );
    // The audit of this passive loop stays non-negative.
    assert_eq!(plant.friction_unconverged(), 0);
    let d = plant.audit();
    println!(
        "  audit: min D {:.3e} J, D now {:.3} J",
        d.min_absorbed,
        d.absorbed()
    );
    assert!(d.min_absorbed > -1e-3);
}

#[test]
fn the_stops_hold_a_joint_driven_past_its_limit() {
    let q0 = ready();
    let friction = FrictionParams {
        viscous: 0.5,
        coulomb: 0.0,
        load_coefficient: 0.0,
    };
    let (arm, joints) = panda();
    // Joint 4 up into its upper limit (−0.0698) and joint 6 down into its
    // lower (−0.0175), with 80 and 11 N m beyond gravity (near their torque limits).
    let extra = V7::from_row_slice(&[0.0, 0.0, 0.0, 80.0 - 40.0, 0.0, -11.0 + 1.5, 0.0]);
    let mut plant = ChainPlant::new(
        panda_params(friction, None, Integrator::SymplecticEuler),
        q0,
    )
    .expect("valid");
    let mut deepest = V7::zeros();
    // A joint damper (passive) settles the other joints, which the impacts set moving.
    let kd = V7::from_row_slice(&[20.0, 20.0, 20.0, 20.0, 2.0, 2.0, 2.0]);
    for _ in 0..3000 {
        let s = plant.sense();
        plant.step(
            &(arm.gravity(&s.q) + extra - s.qd.component_mul(&kd)),
            &Vector3::zeros(),
        );
        let t = plant.truth();
        assert!(t.q.iter().chain(t.qd.iter()).all(|v| v.is_finite()));
        deepest = deepest.sup(&t.stop_depth);
    }
    let t = plant.truth();
    println!(
        "stops: joint 4 at {:.5} (limit {}), joint 6 at {:.5} (limit {}); deepest {:.2e} / {:.2e} rad, at rest {:.2e} / {:.2e} rad; speed now {:.1e} rad/s",
        t.q[3],
        joints[3].upper,
        t.q[5],
        joints[5].lower,
        deepest[3],
        deepest[5],
        t.stop_depth[3],
        t.stop_depth[5],
        t.qd.amax()
    );
    for i in [3usize, 5] {
        let tau = extra[i];
        assert!(deepest[i] > 0.0, "joint {} reached its stop", i + 1);
        // The impact's overshoot, about v·√(m/k): bounded, a few degrees at most.
        assert!(deepest[i] < 0.05, "joint {} {} rad deep", i + 1, deepest[i]);
        // At rest on the stop: its spring carries the torque beyond gravity.
        let expect = tau.abs() / StopParams::DEFAULT.stiffness;
        assert!(
            (t.stop_depth[i] - expect).abs() < 0.05 * expect,
            "joint {}: {} rad, expected {expect}",
            i + 1,
            t.stop_depth[i]
        );
    }
    assert!(t.qd.amax() < 1e-3);
    // Everything stays within its limit but for the two joints pushed.
    for i in [0usize, 1, 2, 4, 6] {
        assert_eq!(t.stop_depth[i], 0.0);
    }
}

#[test]
fn the_panda_dropped_into_its_stops_stays_bounded_and_gains_no_energy() {
    // No torque, no friction: it falls onto several stops and rattles in them.
    let mut plant = ChainPlant::new(
        panda_params(NO_FRICTION, None, Integrator::SymplecticEuler),
        ready(),
    )
    .expect("valid");
    let (mut deepest, mut peak_kinetic, mut max_stored) = (V7::zeros(), 0.0f64, f64::NEG_INFINITY);
    let mut in_stops = [false; 7];
    for _ in 0..5000 {
        plant.step(&V7::zeros(), &Vector3::zeros());
        let t = plant.truth();
        assert!(t.q.iter().chain(t.qd.iter()).all(|v| v.is_finite()));
        deepest = deepest.sup(&t.stop_depth);
        for (i, hit) in in_stops.iter_mut().enumerate() {
            *hit |= t.stop_depth[i] > 0.0;
        }
        let e = plant.energy();
        peak_kinetic = peak_kinetic.max(e.kinetic);
        max_stored = max_stored.max(e.kinetic + e.potential + e.stops);
    }
    let hits = in_stops.iter().filter(|&&h| h).count();
    println!(
        "dropped into its stops: {hits} joints hit them, deepest {:.2e} rad, peak kinetic {peak_kinetic:.1} J, stored energy at most {max_stored:+.2e} J over its start, {:+.2} J after 5 s",
        deepest.amax(),
        -plant.audit().absorbed()
    );
    assert!(hits >= 2, "the fall reaches the stops");
    assert!(deepest.amax() < 0.1, "{deepest}");
    assert!(max_stored < 1e-3 * peak_kinetic, "gained {max_stored} J");
}

#[test]
fn a_planar_joint_bounces_off_its_stop_and_stays_bounded() {
    // The elbow thrown at 30 N m into a limit at 1.0 rad, at 1 kHz × 10 substeps.
    let mut p = planar_chain_params(NO_FRICTION, None, QUIET);
    p.joints[1].upper = 1.0;
    let q0 = Vector2::new(0.0, 0.2);
    for integrator in [Integrator::SemiImplicitEuler, Integrator::SymplecticEuler] {
        p.integrator = integrator;
        let mut plant = ChainPlant::new(p.clone(), q0).expect("valid");
        let (mut deepest, mut speed) = (0.0f64, 0.0f64);
        for _ in 0..2000 {
            plant.step(&Vector2::new(0.0, 30.0), &Vector2::zeros());
            let t = plant.truth();
            deepest = deepest.max(t.stop_depth[1]);
            speed = speed.max(t.qd.amax());
            assert!(t.q.iter().all(|v| v.is_finite()));
        }
        println!(
            "{integrator:?}: planar elbow into its stop at up to {speed:.1} rad/s: deepest {deepest:.2e} rad"
        );
        assert!(deepest > 0.0 && deepest < 0.05, "{deepest}");
    }
}

// ------------------------------------------------------------------ sensor

#[test]
fn the_sensor_reads_the_force_of_two_ticks_ago() {
    let arm = planar_arm();
    let q0 = arm
        .inverse_kinematics(&Vector2::new(0.25, 0.4), true)
        .expect("reachable");
    // Wall right at the start, pushing in +x: contact from tick 0.
    let wall = Wall {
        point: Vector2::new(0.2501, 0.0),
        normal: Vector2::new(1.0, 0.0),
        stiffness: 7e4,
        damping: 0.0,
    };
    let mut plant =
        ChainPlant::new(planar_chain_params(NO_FRICTION, Some(wall), QUIET), q0).expect("valid");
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
fn the_panda_sensor_is_delayed_and_noisy_per_axis() {
    let (arm, _) = panda();
    let q0 = ready();
    let mut p = panda_params(NO_FRICTION, Some(table(&arm)), Integrator::SymplecticEuler);
    // The table just under the tool: contact from the start.
    if let Some(w) = p.wall.as_mut() {
        w.point = arm.forward_kinematics(&q0) + Vector3::new(0.0, 0.0, 1e-4);
        // Any nonzero normal is normalised.
        w.normal = Vector3::new(0.0, 0.0, 3.0);
    }
    p.sensor = SensorParams {
        noise_std: 0.05,
        latency_ticks: 3,
        seed: 11,
    };
    let g = arm.gravity(&q0);
    let mut plant = ChainPlant::new(p.clone(), q0).expect("valid");
    let mut twin = ChainPlant::new(p, q0).expect("valid");
    let mut truths = Vec::new();
    let (mut sum, mut sq, mut n) = (Vector3::zeros(), Vector3::zeros(), 0.0);
    for k in 0..20000 {
        let s = plant.sense();
        assert_eq!(s.fe, twin.sense().fe, "seeded: the same readings");
        truths.push(plant.truth().fe);
        if k >= 3 {
            let noise = s.fe - truths[k - 3];
            sum += noise;
            sq += noise.component_mul(&noise);
            n += 1.0;
        } else {
            assert_eq!(s.fe, Vector3::zeros());
        }
        plant.step(&g, &Vector3::zeros());
        twin.step(&g, &Vector3::zeros());
    }
    assert!(truths[0].z < -5.0, "pressing on the table: {}", truths[0]);
    let mean = sum / n;
    let std = (sq / n - mean.component_mul(&mean)).map(f64::sqrt);
    println!(
        "sensor noise over 20000 ticks: mean ({:+.1e}, {:+.1e}, {:+.1e}) N, std ({:.4}, {:.4}, {:.4}) N",
        mean.x, mean.y, mean.z, std.x, std.y, std.z
    );
    for k in 0..3 {
        assert!(mean[k].abs() < 0.002, "mean {mean}");
        assert!((std[k] - 0.05).abs() < 0.002, "std {std}");
    }
}

#[test]
fn bad_parameters_are_refused() {
    use mbfc_sim::chain::ChainParamsError as E;
    let q0 = planar_start(&planar_arm());
    let base = planar_chain_params(PAPER_FRICTION, Some(paper_wall()), QUIET);
    let mut p = base.clone();
    p.dt = 0.0;
    assert_eq!(ChainPlant::new(p, q0).err(), Some(E::Step(0.0)));
    let mut p = base.clone();
    p.joints[1].friction.coulomb = -1.0;
    assert!(matches!(
        ChainPlant::new(p, q0).err(),
        Some(E::Joint { joint: 1, .. })
    ));
    let mut p = base.clone();
    p.joints[0].lower = 1.0;
    p.joints[0].upper = 0.0;
    assert_eq!(
        ChainPlant::new(p, q0).err(),
        Some(E::LimitsReversed { joint: 0 })
    );
    let mut p = base.clone();
    p.joints[1].upper = 0.1;
    assert_eq!(
        ChainPlant::new(p, q0).err(),
        Some(E::StartOutsideLimits { joint: 1 })
    );
    let mut p = base.clone();
    if let Some(w) = p.wall.as_mut() {
        w.normal = Vector2::zeros();
    }
    assert_eq!(ChainPlant::new(p, q0).err(), Some(E::Wall));
    let mut p = base.clone();
    p.stops.damping = f64::NAN;
    assert_eq!(ChainPlant::new(p, q0).err(), Some(E::Stops));
    assert_eq!(
        ChainPlant::new(base, Vector2::new(f64::NAN, 0.0)).err(),
        Some(E::StartNotFinite)
    );
}

// -------------------------------------------------------------------- cost

#[test]
fn step_cost_for_the_record() {
    // Pressing on the table / wall with friction: contact, friction solve and all.
    let (arm, _) = panda();
    let mut panda = ChainPlant::new(
        panda_params(
            PAPER_FRICTION,
            Some(table(&arm)),
            Integrator::SymplecticEuler,
        ),
        ready(),
    )
    .expect("valid");
    let g = arm.gravity(&ready());
    let push = arm.jacobian(&ready()).transpose() * Vector3::new(0.0, 0.0, -10.0);
    let tau_of = |k: usize| g + push * (1.0 + (k as f64 * 1e-3).sin());
    let planar = planar_arm();
    let mut planar_plant = ChainPlant::new(
        planar_chain_params(PAPER_FRICTION, Some(paper_wall()), QUIET),
        planar_start(&planar),
    )
    .expect("valid");
    let mut reference = ArmPlant::new(
        ArmPlantParams {
            arm: planar,
            friction: PAPER_FRICTION,
            torque_limit: 30.0,
            wall: Some(paper_wall()),
            sensor: QUIET,
            dt: 1e-3,
            substeps: 10,
        },
        planar_start(&planar),
    );
    let tau2 = Vector2::new(-2.0, 1.0);
    let n = 5000;
    let mut best = [f64::INFINITY; 3];
    for _round in 0..3 {
        let t = Instant::now();
        for k in 0..n {
            panda.step(&tau_of(k), &Vector3::zeros());
        }
        best[0] = best[0].min(t.elapsed().as_nanos() as f64 / n as f64);
        let t = Instant::now();
        for _ in 0..n {
            planar_plant.step(&tau2, &Vector2::zeros());
        }
        best[1] = best[1].min(t.elapsed().as_nanos() as f64 / n as f64);
        let t = Instant::now();
        for _ in 0..n {
            reference.step(&tau2, &Vector2::zeros());
        }
        best[2] = best[2].min(t.elapsed().as_nanos() as f64 / n as f64);
    }
    assert_eq!(
        panda.friction_unconverged() + planar_plant.friction_unconverged(),
        0
    );
    println!(
        "one step (10 substeps), best of 3 × {n}: Panda ChainPlant {:.1} µs, planar ChainPlant {:.2} µs, planar ArmPlant {:.2} µs",
        best[0] / 1e3,
        best[1] / 1e3,
        best[2] / 1e3
    );
}
