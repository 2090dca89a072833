//! The slave alone, no network: a controller drives the simulated arm with a
//! sinusoidal desired force `Fd = −A sin(2π f t)` along x from the
//! telerobotic start, and prints the energy audit's minimum D_min (J).
//!
//! It separates what the paper's controllers do under an oscillating force
//! from what the channel does (README, "Why the master damps the hand").
//! Free space needs `wall.enabled=false`:
//!
//! ```text
//! cargo run --release -p mbfc-scenario --example free_force -- matched 1 1 wall.enabled=false
//! ```
//!
//! Arguments: controller, amplitude A (N), frequency f (Hz), then config
//! overrides `section.key=value`. `MBFC_SERIES=1` prints D every 50 ms.

use mbfc_config::{ControllerKind, Loader};
use mbfc_control::Vector3;
use mbfc_scenario::run_with_desired_force;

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
    let trace = run_with_desired_force(
        &c,
        kind,
        c.telerobotic.start,
        c.telerobotic.duration_s,
        |t, _, _| {
            Vector3::new(
                -amplitude * (std::f64::consts::TAU * hz * t).sin(),
                0.0,
                0.0,
            )
        },
    )
    .unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let speed = |s: &mbfc_scenario::TraceSample| s.xd[0].hypot(s.xd[1]);
    if std::env::var_os("MBFC_SERIES").is_some() {
        for s in trace.samples.iter().step_by(50) {
            println!(
                "t {:.2} s  D {:+.3e} J  x ({:.3}, {:.3}) m  v ({:+.3}, {:+.3}) m/s",
                s.t, s.energy_j, s.x[0], s.x[1], s.xd[0], s.xd[1]
            );
        }
    }
    let speed_max = trace.samples.iter().map(speed).fold(0.0, f64::max);
    println!(
        "{} A {amplitude} N f {hz} Hz: D_min {:.2e} J, peak speed {speed_max:.3} m/s",
        args[0], trace.energy_min_j
    );
}
