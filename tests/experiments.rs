//! The paper's results, as PLANT.md states them with their accept bands, on
//! the default configuration `config/sim.toml`.

mod common;

use mbfc_config::{Config, ControllerKind, Loader};
use mbfc_control::{PassivityObserver, PortAlignment, Vector2};
use mbfc_scenario::{
    Trace, TrackingFigures, WallGeometry, run_passivity_1dof, run_push, run_telerobotic,
};
use std::collections::HashMap;
use std::sync::OnceLock;

fn config() -> Config {
    Loader::new()
        .file(common::workspace_root().join("config/sim.toml"))
        .load()
        .expect("default config loads")
}

fn telerobotic() -> &'static HashMap<ControllerKind, (Trace, TrackingFigures)> {
    static RUNS: OnceLock<HashMap<ControllerKind, (Trace, TrackingFigures)>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let c = config();
        let wall = WallGeometry::from_config(&c);
        ControllerKind::ALL
            .into_iter()
            .map(|k| {
                let t = run_telerobotic(&c, k).unwrap();
                let f = t.figures(&wall);
                (k, (t, f))
            })
            .collect()
    })
}

fn fig(k: ControllerKind) -> &'static TrackingFigures {
    &telerobotic()[&k].1
}

use ControllerKind::{Matched, P1, P2, PointMass};

/// The arm from config/robots/planar2.urdf and its drive table gives the
/// figures of PLANT.md's parameters written out by hand (the closed form the
/// system ran before it took a description) to 4 significant digits, for
/// every controller of both experiments.
#[test]
fn the_arm_from_its_description_gives_the_hand_written_arms_figures() {
    let from_urdf = config();
    assert!(from_urdf.robot.urdf.ends_with("planar2.urdf"));
    let by_hand = mbfc_control::PlanarArmParams {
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
    };
    let mut written = from_urdf.clone();
    written.arm = mbfc_config::robot::PlanarClosedForm::from_arm(by_hand.arm(), true, 113.0);
    let wall = WallGeometry::from_config(&from_urdf);
    let same = |a: &serde_json::Value, b: &serde_json::Value, what: &str| {
        for (k, v) in a.as_object().unwrap() {
            let w = &b[k];
            match (v.as_f64(), w.as_f64()) {
                (Some(x), Some(y)) => assert!(
                    (x - y).abs() <= 5e-5 * x.abs().max(y.abs()).max(1e-9),
                    "{what} {k}: {x} from the URDF, {y} written out"
                ),
                _ => assert_eq!(v, w, "{what} {k}"),
            }
        }
    };
    for k in ControllerKind::ALL {
        let a =
            serde_json::to_value(run_telerobotic(&from_urdf, k).unwrap().figures(&wall)).unwrap();
        let b = serde_json::to_value(run_telerobotic(&written, k).unwrap().figures(&wall)).unwrap();
        same(&a, &b, &format!("telerobotic {k}"));
        let a = serde_json::to_value(run_push(&from_urdf, k).unwrap().figures(&wall)).unwrap();
        let b = serde_json::to_value(run_push(&written, k).unwrap().figures(&wall)).unwrap();
        same(&a, &b, &format!("push {k}"));
    }
}

#[test]
fn impact_spike_is_40_to_90_n_for_all_four() {
    for k in ControllerKind::ALL {
        let f = fig(k);
        assert!(f.impact_time_s.is_some(), "{k} never reached the wall");
        assert!(
            (40.0..=90.0).contains(&f.impact_peak_n.unwrap()),
            "{k}: impact peak {} N",
            f.impact_peak_n.unwrap()
        );
    }
}

#[test]
fn steady_desired_force_is_6_to_7_n() {
    for k in ControllerKind::ALL {
        let f = fig(k);
        assert!(
            (6.0..=7.0).contains(&f.fd_steady_n.unwrap()),
            "{k}: steady Fd {} N",
            f.fd_steady_n.unwrap()
        );
    }
}

#[test]
fn model_based_controllers_track_force_within_2_percent() {
    for k in [Matched, PointMass] {
        let f = fig(k);
        assert!(
            f.steady_error_pct.unwrap().abs() < 2.0,
            "{k}: steady error {} %",
            f.steady_error_pct.unwrap()
        );
        assert_eq!(f.contact_breaks_after_1s, 0, "{k} must stay in contact");
    }
}

#[test]
fn model_based_controllers_hide_friction_in_free_motion() {
    assert!(
        fig(Matched).fd_free_motion_n.unwrap() < 0.3,
        "matched: {}",
        fig(Matched).fd_free_motion_n.unwrap()
    );
    assert!(
        fig(PointMass).fd_free_motion_n.unwrap() < 0.5,
        "point mass: {}",
        fig(PointMass).fd_free_motion_n.unwrap()
    );
    for k in [P1, P2] {
        assert!(
            fig(k).fd_free_motion_n.unwrap() >= 2.0 * fig(Matched).fd_free_motion_n.unwrap(),
            "{k} should leave friction to the operator: {} vs matched {}",
            fig(k).fd_free_motion_n.unwrap(),
            fig(Matched).fd_free_motion_n.unwrap()
        );
    }
}

#[test]
fn proportional_kp1_is_stable_with_10_to_25_percent_error() {
    let f = fig(P1);
    assert!(
        (10.0..=25.0).contains(&f.steady_error_pct.unwrap().abs()),
        "p1: steady error {} %",
        f.steady_error_pct.unwrap()
    );
    assert_eq!(f.contact_breaks_after_1s, 0, "p1 must be stable in contact");
}

#[test]
fn proportional_kp2_limit_cycles() {
    let f = fig(P2);
    assert!(
        f.contact_breaks_after_1s >= 5,
        "p2 should bounce repeatedly: {} breaks",
        f.contact_breaks_after_1s
    );
}

#[test]
fn point_mass_needs_the_largest_force_to_accelerate() {
    let pm = fig(PointMass).fd_peak_accel_n.unwrap();
    for k in [Matched, P1, P2] {
        assert!(
            pm > fig(k).fd_peak_accel_n.unwrap(),
            "point mass {pm} N vs {k} {} N",
            fig(k).fd_peak_accel_n.unwrap()
        );
    }
}

#[test]
fn energy_audit_signs() {
    for k in [Matched, PointMass, P1] {
        assert!(
            fig(k).energy_min_j.unwrap() >= -1e-3,
            "{k} should be passive: D_min = {} J",
            fig(k).energy_min_j.unwrap()
        );
    }
    assert!(
        fig(P2).energy_min_j.unwrap() < -0.1,
        "p2 should generate energy: D_min = {} J",
        fig(P2).energy_min_j.unwrap()
    );
    let mut c = config();
    c.control.matched_eps = -0.5; // Mr = 0.5 M
    let f = run_telerobotic(&c, Matched)
        .unwrap()
        .figures(&WallGeometry::from_config(&c));
    assert!(
        f.energy_min_j.unwrap() < -0.1,
        "Mr = 0.5 M should generate energy: D_min = {} J",
        f.energy_min_j.unwrap()
    );
}

#[test]
fn unit_force_push_point_mass_goes_straight_matched_curves() {
    let c = config();
    let wall = WallGeometry::from_config(&c);
    let dev = |k| {
        let t = run_push(&c, k).unwrap();
        let f = t.figures(&wall).with_push(&t.samples, &wall);
        assert!(f.impact_time_s.is_some(), "{k} never reached the wall");
        f.y_deviation_mm.unwrap()
    };
    let (pm, m, p1) = (dev(PointMass), dev(Matched), dev(P1));
    assert!(pm < 2.0, "point mass deviates {pm} mm");
    assert!(m > 20.0, "matched deviates only {m} mm");
    assert!(
        pm < p1 && p1 < m,
        "p1 ({p1} mm) should lie between point mass ({pm}) and matched ({m})"
    );
}

#[test]
fn one_dof_loop_decays_above_the_robot_mass_and_grows_below() {
    let c = config();
    let heavy = run_passivity_1dof(&c, 1.2);
    let light = run_passivity_1dof(&c, 0.7);
    assert!(
        heavy.amplitude_growth < 0.5,
        "Mr = 1.2 M: growth {}",
        heavy.amplitude_growth
    );
    assert!(
        light.amplitude_growth > 2.0,
        "Mr = 0.7 M: growth {}",
        light.amplitude_growth
    );
    assert!(
        heavy.energy_min_j > -1e-3,
        "Mr = 1.2 M: D_min {}",
        heavy.energy_min_j
    );
    assert!(
        light.energy_min_j < -0.1,
        "Mr = 0.7 M: D_min {}",
        light.energy_min_j
    );
}

#[test]
fn experiments_are_deterministic_for_a_seed_and_noise_follows_the_seed() {
    let c = config();
    let a = run_telerobotic(&c, Matched).unwrap();
    let b = run_telerobotic(&c, Matched).unwrap();
    assert_eq!(a.samples, b.samples);
    let mut c2 = c.clone();
    c2.sensor.seed = 2;
    assert_ne!(run_telerobotic(&c2, Matched).unwrap().samples, a.samples);
}

/// Hannaford–Ryu on the logged samples agrees with the simulator's port work
/// only when force and velocity are paired by the instant they describe.
#[test]
fn passivity_observer_matches_the_audit_only_when_aligned() {
    let latency = config().sensor.latency_samples;
    let dt = config().control.period_s;
    let run = |trace: &Trace, fd_align: PortAlignment, fe_align: PortAlignment| {
        let mut obs = PassivityObserver::<2, 2>::new(dt, [fd_align, fe_align]);
        let mut worst = 0.0f64;
        for (k, s) in trace.samples.iter().enumerate() {
            let planar = |a: [f64; 3]| Vector2::new(a[0], a[1]);
            let v = planar(s.xd);
            let e = obs.observe(&[(planar(s.fd), v), (-planar(s.fe), v)]);
            // Aligned, the observer at tick k has the work up to instant k − latency;
            // sample j holds the audit's work up to instant j + 1.
            let reference = if k > latency {
                trace.samples[k - latency - 1].port_work_j
            } else {
                0.0
            };
            worst = worst.max((e - reference).abs());
        }
        worst
    };
    let (aligned_fd, aligned_fe) = PortAlignment::for_latency(latency);
    let naive = PortAlignment::default();
    for k in [Matched, P2] {
        let trace = &telerobotic()[&k].0;
        let aligned = run(trace, aligned_fd, aligned_fe);
        let misaligned = run(trace, naive, naive);
        eprintln!("{k}: aligned {aligned:.5} J, misaligned {misaligned:.5} J");
        assert!(
            aligned < 0.01,
            "{k}: aligned observer is off by {aligned} J"
        );
        assert!(
            misaligned > 5.0 * aligned,
            "{k}: misaligned {misaligned} J vs aligned {aligned} J"
        );
    }
}
