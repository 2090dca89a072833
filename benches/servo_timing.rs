//! The servo's timing against the machine's floor, interleaved: rounds of
//! short windows of `mbfc bench loop-baseline` (a bare clock_nanosleep loop
//! with the servo's exact RT settings), `mbfc servo --standalone` with a
//! subscriber attached, and cyclictest when it is installed, in an order
//! rotated each round (benches/support/interleaved.rs). Prints each
//! figure's and each servo/floor ratio's median and range over the rounds.
//!
//! `cargo bench --bench servo_timing` (MBFC_BENCH_ROUNDS, default 10;
//! MBFC_BENCH_WINDOW_S, default 3).
//! Targets: servo lateness p99 ≤ 1.1× the floor's; skipped periods ≤ the
//! floor's + 1 per 10⁵ cycles; compute p99.9 ≤ 20 µs with the sim plant.

#[path = "../tests/common/mod.rs"]
mod common;
#[path = "support/interleaved.rs"]
mod interleaved;

fn main() {
    let plan = interleaved::Plan::from_env(
        10,
        3,
        &["--config", "config/sim.toml"],
        "bench-servo-timing",
    );
    println!("servo_timing: the servo against the floor at 1 kHz, config/sim.toml");
    let rounds = interleaved::run(&plan);
    interleaved::report(&rounds);
    println!(
        "servo/floor lateness p99, median over rounds = {:.2} (target ≤ 1.1); load at the end {}",
        interleaved::median_ratio(&rounds, 2),
        interleaved::loadavg()
    );
}
