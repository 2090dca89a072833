//! config/robots/planar2.urdf with Jr = 0.12769 on each joint is today's
//! closed form (mbfc_control::PlanarArm2 with PLANT.md's parameters): M, C,
//! J, J̇ and the tip position to 1e-12 at many random states.

mod common;
use common::*;
use mbfc_control::{ArmDynamics, PlanarArmParams};
use mbfc_dynamics::TaskArm;
use nalgebra::{SMatrix, Vector2};

/// PLANT.md's "Arm" table, as `config/sim.toml` gives it (and the control
/// crate's tests build their parameters).
fn plant_md() -> PlanarArmParams {
    PlanarArmParams {
        l1: 0.35,
        l2: 0.35,
        m1: 1.0,
        lc1: 0.175,
        i1: 0.010208,
        m_elbow: 0.7,
        m2: 0.85,
        lc2: 0.2265,
        i2: 0.01153,
        gear_ratio: 113.0,
        rotor_inertia: 1.0e-5,
        elbow_up: true,
    }
}

fn close<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    what: &str,
) {
    let err = (a - b).amax();
    assert!(err < 1e-12, "{what}: {a} vs {b} (max error {err:e})");
}

#[test]
fn planar2_urdf_is_the_closed_form() {
    let closed = plant_md().arm();
    assert!((closed.jr - 0.12769).abs() < 1e-12);
    let model = planar2()
        .fixed::<2>()
        .unwrap()
        .with_armature(Vector2::new(0.12769, 0.12769))
        .with_gravity(nalgebra::Vector3::zeros());
    let arm: TaskArm<2, 2> = TaskArm::new(model);
    let mut rng = Rng(22);
    let mut worst = 0.0f64;
    for _ in 0..10_000 {
        let q = Vector2::new(rng.range(-3.2, 3.2), rng.range(-3.2, 3.2));
        let qd = Vector2::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0));
        close(&arm.mass(&q), &closed.mass(&q), "M");
        close(&arm.coriolis(&q, &qd), &closed.coriolis(&q, &qd), "C");
        close(&arm.jacobian(&q), &closed.jacobian(&q), "J");
        close(
            &arm.jacobian_dot(&q, &qd),
            &closed.jacobian_dot(&q, &qd),
            "J̇",
        );
        close(
            &arm.forward_kinematics(&q),
            &closed.forward_kinematics(&q),
            "x",
        );
        worst = worst.max((arm.mass(&q) - closed.mass(&q)).amax());
        worst = worst.max((arm.coriolis(&q, &qd) - closed.coriolis(&q, &qd)).amax());
    }
    println!("planar2.urdf vs PlanarArm2: worst M/C entry error {worst:e}");
}

#[test]
fn the_closed_form_is_read_off_the_description() {
    let want = plant_md().arm();
    let got = planar2()
        .planar_closed_form(want.jr)
        .expect("planar2.urdf is a planar arm");
    for (name, a, b) in [
        ("l1", got.l1, want.l1),
        ("l2", got.l2, want.l2),
        ("a1", got.a1, want.a1),
        ("a2", got.a2, want.a2),
        ("a3", got.a3, want.a3),
        ("jr", got.jr, want.jr),
    ] {
        assert!((a - b).abs() < 1e-12, "{name}: {a} vs {b}");
    }
    // PLANT.md's derived constants, as it rounds them (5 decimals).
    assert!((got.a1 - 0.28585).abs() < 6e-6 && (got.a2 - 0.06738).abs() < 6e-6);
    assert!((got.a3 - 0.05514).abs() < 6e-6);
    // Not for an arm that is not one.
    assert!(panda().planar_closed_form(0.0).is_none());
    assert!(ur5().planar_closed_form(0.0).is_none());
}
