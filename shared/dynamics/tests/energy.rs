//! A plant on these dynamics keeps its energy: the Panda (config/robots,
//! fingers locked), no gears, friction or torque, falling from the ready
//! pose under gravity for 10 s at the servo's substep of 0.1 ms
//! (Störmer–Verlet in (q, p), `sim::RigidPlant::step_verlet`):
//!
//! - kinetic + potential energy within 1e-3 of the energy that moves
//!   (the kinetic energy's peak; about E0 here),
//! - no drift: the least-squares trend of E − E0 over the run is a small
//!   part of the error band,
//! - the error shrinks at least in proportion to the step (second order:
//!   about 4× for half the step).
//!
//! And, for the record, what the servo's present integrator (semi-implicit
//! Euler, `step`) does on the same run.

mod common;
use mbfc_dynamics::sim::RigidPlant;
use nalgebra::SVector;

/// PLANT.md's Panda start: the "ready" pose.
const READY: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

struct Run {
    e0: f64,
    max_err: f64,
    max_ke: f64,
    /// Least-squares slope of E − E0 over time, times the duration.
    trend: f64,
    secs: f64,
}

fn run(dt: f64, secs: f64, verlet: bool) -> Run {
    let m = common::panda().fixed::<7>().expect("7 joints");
    let mut p = RigidPlant::new(m, SVector::from_row_slice(&READY), SVector::zeros());
    let e0 = p.energy();
    let steps = (secs / dt).round() as usize;
    let tau = SVector::zeros();
    let (mut max_err, mut max_ke) = (0.0f64, 0.0f64);
    // Sums for the regression of err on t.
    let (mut st, mut se, mut stt, mut ste) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..steps {
        let ok = if verlet {
            p.step_verlet(&tau, dt)
        } else {
            p.step(&tau, dt)
        };
        assert!(ok, "the step failed at {k}");
        let err = p.energy() - e0;
        max_ke = max_ke.max(m.kinetic_energy(p.data(), &p.qd));
        max_err = max_err.max(err.abs());
        let t = (k + 1) as f64 * dt;
        st += t;
        se += err;
        stt += t * t;
        ste += t * err;
    }
    let n = steps as f64;
    let slope = (n * ste - st * se) / (n * stt - st * st);
    Run {
        e0,
        max_err,
        max_ke,
        trend: slope * secs,
        secs,
    }
}

#[test]
fn the_panda_keeps_its_energy_and_the_error_is_second_order() {
    let a = run(1e-4, 10.0, true);
    let b = run(5e-5, 10.0, true);
    for (dt, r) in [(1e-4, &a), (5e-5, &b)] {
        println!(
            "Störmer–Verlet, dt {dt} s, {} s: E0 {:.4} J, peak kinetic {:.3} J, max |E − E0| {:.3e} J ({:.2e} of the peak kinetic, {:.2e} of E0), trend over the run {:.2e} J",
            r.secs,
            r.e0,
            r.max_ke,
            r.max_err,
            r.max_err / r.max_ke,
            r.max_err / r.e0.abs(),
            r.trend
        );
    }
    // The arm really falls: most of its potential energy becomes motion.
    assert!(a.max_ke > 0.5 * a.e0, "peak kinetic {}", a.max_ke);
    assert!(
        a.max_err < 1e-3 * a.max_ke,
        "energy error {:e} J",
        a.max_err
    );
    assert!(
        a.max_err < 1e-3 * a.e0.abs(),
        "energy error {:e} J",
        a.max_err
    );
    // No drift: the trend is small beside the band it moves in.
    for r in [&a, &b] {
        assert!(
            r.trend.abs() < 0.5 * r.max_err,
            "drift {:e} J over the run, error band {:e} J",
            r.trend,
            r.max_err
        );
    }
    // At least in proportion to the step (second order gives about 4×).
    assert!(
        b.max_err <= 0.5 * a.max_err,
        "half the step: {:e} J, was {:e} J",
        b.max_err,
        a.max_err
    );
}

/// Not a requirement: the servo's semi-implicit Euler on the same fall,
/// measured so the plant's move onto these dynamics knows what it inherits.
#[test]
fn semi_implicit_euler_for_the_record() {
    for dt in [1e-4, 5e-5] {
        let r = run(dt, 10.0, false);
        println!(
            "semi-implicit Euler, dt {dt} s: max |E − E0| {:.3e} J ({:.2e} of E0), trend {:.2e} J",
            r.max_err,
            r.max_err / r.e0.abs(),
            r.trend
        );
    }
}
