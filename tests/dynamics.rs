//! Identities of the arm dynamics and the reference models.

use mbfc_control::passivity::{
    min_eig_mr_minus_m, point_mass_passive_reach, symmetric_min_eigenvalue,
};
use mbfc_control::{
    ArmDynamics, ForceController, ForceInput, Matrix2, ModelBasedController, PlanarArm2,
    PointMassModel, Vector2,
};

fn arm() -> PlanarArm2 {
    mbfc_config::Config::default().arm.arm()
}

/// Joint configurations over the whole circle of both joints.
fn grid() -> impl Iterator<Item = Vector2<f64>> {
    (0..12).flat_map(|i| {
        (0..12).map(move |j| Vector2::new(-3.0 + 0.5 * i as f64, -2.9 + 0.5 * j as f64))
    })
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_everywhere() {
    let a = arm();
    for q in grid() {
        let m = a.mass(&q);
        assert_eq!(m, m.transpose());
        let eig = m.symmetric_eigen().eigenvalues;
        assert!(eig.min() > 0.1, "M not positive definite at {q}: {eig}");
    }
}

#[test]
fn mdot_minus_two_c_is_skew_symmetric() {
    let a = arm();
    let h = 1e-6;
    for q in grid() {
        for qd in [
            Vector2::new(0.7, -1.3),
            Vector2::new(-2.0, 0.4),
            Vector2::new(0.0, 1.0),
        ] {
            // Ṁ along q̇ by central differences.
            let m_dot = (a.mass(&(q + qd * h)) - a.mass(&(q - qd * h))) / (2.0 * h);
            let n = m_dot - a.coriolis(&q, &qd) * 2.0;
            assert!(
                (n + n.transpose()).norm() < 1e-7,
                "Ṁ − 2C not skew at q = {q}, q̇ = {qd}: {n}"
            );
        }
    }
}

#[test]
fn jacobian_and_its_derivative_match_finite_differences() {
    let a = arm();
    let h = 1e-6;
    for q in grid() {
        let mut j_fd = Matrix2::zeros();
        for i in 0..2 {
            let mut dq = Vector2::zeros();
            dq[i] = h;
            j_fd.set_column(
                i,
                &((a.forward_kinematics(&(q + dq)) - a.forward_kinematics(&(q - dq))) / (2.0 * h)),
            );
        }
        assert!((a.jacobian(&q) - j_fd).norm() < 1e-8, "J at {q}");
        let qd = Vector2::new(0.9, -1.7);
        let jd_fd = (a.jacobian(&(q + qd * h)) - a.jacobian(&(q - qd * h))) / (2.0 * h);
        assert!((a.jacobian_dot(&q, &qd) - jd_fd).norm() < 1e-7, "J̇ at {q}");
    }
}

#[test]
fn point_mass_model_moves_like_a_point_mass() {
    // Let the robot follow the model exactly (q̇ = q̇m): then m ẍ = Fd − Fe in
    // Cartesian space, so under a constant net force the tip speeds up linearly
    // along it, however the joints turn.
    let a = arm();
    let m = 5.5;
    let dt = 1e-4;
    let mut c = ModelBasedController::<_, _, 2, 2>::new(
        a,
        PointMassModel { mass: m },
        Vector2::repeat(30.0),
    );
    let mut q = a
        .inverse_kinematics(&Vector2::new(0.215, 0.40), true)
        .unwrap();
    let mut qd = Vector2::zeros();
    let fd = Vector2::new(-1.0, 0.3);
    let fe = Vector2::new(0.0, 0.2);
    let steps = 5000;
    for k in 0..steps {
        let out = c.step(&ForceInput {
            t: k as f64 * dt,
            dt,
            q,
            qd,
            fd,
            fe,
        });
        qd = out.qm_dot;
        q += qd * dt;
    }
    let v = a.jacobian(&q) * qd;
    let expected = (fd - fe) / m * (steps as f64 * dt);
    assert!(
        (v - expected).norm() < 1e-3 * expected.norm(),
        "tip velocity {v}, expected {expected}"
    );
}

#[test]
fn effective_cartesian_mass_on_the_teleop_path_is_below_the_point_mass_model() {
    let a = arm();
    let mut largest = 0.0f64;
    for i in 0..=50 {
        let x = Vector2::new(0.25 - 0.235 * i as f64 / 50.0, 0.40);
        let q = a.inverse_kinematics(&x, true).unwrap();
        let lambda = a.cartesian_mass(&q).unwrap();
        largest = largest.max(-symmetric_min_eigenvalue(-lambda));
    }
    assert!(
        (4.0..=4.2).contains(&largest),
        "largest eigenvalue of Λ on the path: {largest}"
    );
    assert!(largest < 5.5);
}

#[test]
fn point_mass_of_5_5_kg_is_passive_only_between_0_27_and_0_56_m() {
    let (lo, hi) = point_mass_passive_reach(&arm(), 5.5).expect("passive somewhere");
    assert!((0.26..=0.28).contains(&lo), "inner edge {lo}");
    assert!((0.55..=0.57).contains(&hi), "outer edge {hi}");
    // Inside the interval the check agrees; outside it fails.
    let model = PointMassModel { mass: 5.5 };
    for (reach, passive) in [(0.40, true), (0.20, false), (0.65, false)] {
        let q2 = arm().elbow_angle_for_reach(reach).unwrap();
        let eig = min_eig_mr_minus_m(&arm(), &model, &Vector2::new(0.3, q2));
        assert_eq!(eig >= 0.0, passive, "reach {reach}: eigenvalue {eig}");
    }
}

#[test]
fn jacobi_eigenvalue_agrees_with_nalgebra() {
    for (a, b, c) in [
        (1.0, 0.3, 2.0),
        (-1.0, 2.0, 0.5),
        (3.0, 0.0, -1.0),
        (1e-3, 5.0, 1e-3),
    ] {
        let m = Matrix2::new(a, b, b, c);
        let reference = m.symmetric_eigen().eigenvalues.min();
        assert!((symmetric_min_eigenvalue(m) - reference).abs() < 1e-12);
    }
}
