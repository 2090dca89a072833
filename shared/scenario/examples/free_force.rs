//! The slave alone, no network: a controller drives the simulated arm with a
//! sinusoidal desired force `Fd = −A sin(2π f t)` along x from the
//! telerobotic start, and prints the energy audit's minimum D_min (J).
//!
//! It separates what the paper's controllers do under an oscillating force
//! from what the channel does (README, "What does not meet the issue's
//! bands"). Free space needs `wall.enabled=false`:
//!
//! ```text
//! cargo run --release -p mbfc-scenario --example free_force -- matched 1 1 wall.enabled=false
//! ```
//!
//! Arguments: controller, amplitude A (N), frequency f (Hz), then config
//! overrides `section.key=value`. `MBFC_SERIES=1` prints D every 50 ms.

use mbfc_config::{ControllerKind, Loader};
use mbfc_control::{ForceController, ForceInput, Vector2};
use mbfc_scenario::ArmController;
use mbfc_scenario::plant::plant_at;

const USAGE: &str = "free_force <controller> <amplitude N> <frequency Hz> [section.key=value …]";

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        eprintln!("usage: {USAGE}");
        std::process::exit(2);
    }
    let kind = ControllerKind::from_name(&args[0]).unwrap_or_else(|| {
        eprintln!("unknown controller {:?}; usage: {USAGE}", args[0]);
        std::process::exit(2)
    });
    let number = |i: usize, what: &str| -> f64 {
        args[i].parse().unwrap_or_else(|_| {
            eprintln!("{what} {:?} is not a number; usage: {USAGE}", args[i]);
            std::process::exit(2)
        })
    };
    let amplitude = number(1, "amplitude");
    let hz = number(2, "frequency");
    let c = Loader::new()
        .overrides(args[3..].iter().map(|s| s.as_str()))
        .load()
        .unwrap_or_else(|e| {
            eprintln!("{e}");
            std::process::exit(2)
        });
    let series = std::env::var_os("MBFC_SERIES").is_some();
    let mut plant = plant_at(&c, c.telerobotic.start);
    let arm = plant.params().arm;
    let mut controller = ArmController::from_config(&c, kind);
    let dt = c.control.period_s;
    let ticks = (c.telerobotic.duration_s / dt).round() as u64;
    let mut speed_max: f64 = 0.0;
    for k in 0..ticks {
        let t = k as f64 * dt;
        let s = plant.sense();
        let terms = arm.terms(&s.q);
        let xd = terms.jacobian * s.qd;
        speed_max = speed_max.max(xd.norm());
        let fd = Vector2::new(-amplitude * (std::f64::consts::TAU * hz * t).sin(), 0.0);
        let out = controller.step(&ForceInput {
            t,
            dt,
            q: s.q,
            qd: s.qd,
            fd,
            fe: s.fe,
        });
        plant.step(&out.tau, &fd);
        if series && k % 50 == 0 {
            println!(
                "t {t:.2} s  D {:+.3e} J  x ({:.3}, {:.3}) m  v ({:+.3}, {:+.3}) m/s",
                plant.audit().absorbed(),
                terms.x[0],
                terms.x[1],
                xd[0],
                xd[1]
            );
        }
    }
    println!(
        "{} A {amplitude} N f {hz} Hz: D_min {:.2e} J, peak speed {speed_max:.3} m/s",
        args[0],
        plant.audit().min_absorbed
    );
}
