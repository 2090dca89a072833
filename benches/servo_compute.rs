//! What the servo computes per cycle, for the Panda (7 joints, 3-D task,
//! gravity, its chain's general dynamics) against the paper's planar arm
//! (its closed form), interleaved in one run: the controller's part (the
//! servo core's step: staleness, limits, the model-based controller) and the
//! simulated plant's (10 substeps of the arm's dynamics, friction, contact),
//! each cycle of the telerobotic start's free motion and contact timed
//! alone, p50/p99/p99.9, and the allocations the timed loop made (counted
//! by the servo's own allocator, as in its RT thread).
//!
//! `cargo bench --bench servo_compute` (MBFC_BENCH_ROUNDS, default 6;
//! MBFC_BENCH_CYCLES per round, default 4000). Targets (issue 23): the
//! controller's part ≤ 5 µs at p50 for the Panda (each model-based
//! controller); the whole cycle with the simulated Panda ≤ 40 µs at p50; 0
//! allocations.

use hdrhistogram::Histogram;
use mbfc_config::{Config, Loader};
use mbfc_io::{Cycle, RobotIo};
use mbfc_protocol::ServoMode;
use mbfc_rt::alloc::{CountingAllocator, WatchedThread, watched_allocations};
use mbfc_scenario::robot::{WithArm, chain_plant, dispatch, start_q};
use mbfc_servo::{CoreSettings, ServoCore};
use std::path::Path;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

const PERIOD_NS: u64 = 1_000_000;

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 1_000_000_000, 3).expect("bounds")
}

/// One round's histograms: the controller's part, the plant's, the whole.
struct Round {
    controller: Histogram<u64>,
    plant: Histogram<u64>,
    whole: Histogram<u64>,
    allocations: u64,
    cycles_not_enabled: u64,
}

struct Time {
    cycles: u64,
}

impl WithArm for Time {
    type Output = Round;

    fn run<A, const N: usize, const D: usize>(self, c: &Config, arm: A) -> Round
    where
        A: mbfc_sim::ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static,
    {
        let settings = CoreSettings::from_config(c, arm);
        // Standalone: enabled at once, a constant Fd into the wall.
        let mut core = ServoCore::new(&settings, true, 0);
        let plant = chain_plant(c, arm, start_q::<A, N, D>(c)).expect("the plant");
        let mut io = mbfc_io::SimRobotIo::new(plant);
        // As the RT loop does: the I/O follows the core's mode, or the
        // simulated brakes hold the arm and the plant's figure means nothing.
        let mut io_mode = core.mode();
        io.set_mode(io_mode);
        let mut cycles_not_enabled = 0u64;
        let (mut controller, mut plant_h, mut whole) = (histogram(), histogram(), histogram());
        let watched = WatchedThread::claim().expect("one watched thread");
        let before = watched_allocations();
        watched.watch(true);
        for k in 0..self.cycles {
            let cycle = Cycle {
                now_ns: (k + 1) * PERIOD_NS,
                period_ns: PERIOD_NS,
            };
            let t0 = mbfc_rt::now_ns();
            let sensors = io.read(&cycle).map(|r| r.widen());
            let t1 = mbfc_rt::now_ns();
            let out = core.step(&cycle, sensors, &mut |_| {});
            let t2 = mbfc_rt::now_ns();
            if core.mode() != io_mode {
                io_mode = core.mode();
                io.set_mode(io_mode);
            }
            cycles_not_enabled += u64::from(io_mode != ServoMode::Enabled);
            let _ = io.write(&cycle, &out.actuation);
            std::hint::black_box(&out.state);
            // The plant advances inside the next read: that read is its part.
            plant_h.saturating_record(t1 - t0);
            controller.saturating_record(t2 - t1);
            whole.saturating_record(t2 - t0);
        }
        watched.watch(false);
        Round {
            controller,
            plant: plant_h,
            whole,
            allocations: watched_allocations() - before,
            cycles_not_enabled,
        }
    }
}

fn load(file: &str, sets: &[&str]) -> Config {
    Loader::new()
        .file(Path::new(env!("CARGO_MANIFEST_DIR")).join(file))
        .overrides(sets.iter().copied())
        .load()
        .unwrap_or_else(|e| panic!("{file}: {e}"))
}

fn main() {
    let rounds = env("MBFC_BENCH_ROUNDS", 6);
    let cycles = env("MBFC_BENCH_CYCLES", 4000);
    // Constant Fd pressing toward the wall from the start: free motion,
    // impact, contact. A step of Fd from rest hits the wall harder than the
    // master's ramp does, so the force limit is lifted: at the run's limit
    // the core trips to Fault within 0.4 s and the rest would time an idle
    // servo and a braked plant ("not enabled" counts such cycles). The
    // Panda's step also outruns its 2 rad/s joint speed limit.
    let arms = [
        (
            "planar arm (closed form)",
            load(
                "config/sim.toml",
                &[
                    "servo.standalone_fd=[-5.0, 0.0, 0.0]",
                    "servo.force_limit_n=1e4",
                ],
            ),
        ),
        (
            "Panda (7 joints, gravity)",
            load(
                "config/panda.toml",
                &[
                    "servo.standalone_fd=[0.0, 0.0, -10.0]",
                    "servo.force_limit_n=1e4",
                    "servo.joint_speed_limit_rad_s=50.0",
                ],
            ),
        ),
        (
            "Panda, point-mass model",
            // Its null-space inertia Pᵀ M P and that term's Coriolis part
            // (two more evaluations of M and J) make it the dearer model.
            load(
                "config/panda.toml",
                &[
                    "control.controller=\"point-mass\"",
                    "servo.standalone_fd=[0.0, 0.0, -10.0]",
                    "servo.force_limit_n=1e4",
                    "servo.joint_speed_limit_rad_s=50.0",
                ],
            ),
        ),
    ];
    mbfc_rt::alloc::reserve_rt_pool();
    let mut results: Vec<Vec<Round>> = arms.iter().map(|_| Vec::new()).collect();
    for r in 0..rounds {
        // Interleaved, the order turned each round: the VM's noise hits both.
        for i in 0..arms.len() {
            let k = (i + r as usize) % arms.len();
            let round = dispatch(&arms[k].1, Time { cycles }).expect("a robot");
            results[k].push(round);
        }
    }
    println!("servo compute per cycle, ns, median over {rounds} rounds of {cycles} cycles");
    println!(
        "{:<28} {:>24} {:>24} {:>24} {:>7} {:>12}",
        "arm",
        "controller p50/p99/p99.9",
        "plant p50/p99/p99.9",
        "whole p50/p99/p99.9",
        "allocs",
        "not enabled"
    );
    for (k, (name, _)) in arms.iter().enumerate() {
        let rs = &results[k];
        let cell = |pick: &dyn Fn(&Round) -> &Histogram<u64>| {
            let q = |p: f64| {
                let mut v: Vec<u64> = rs.iter().map(|r| pick(r).value_at_quantile(p)).collect();
                v.sort_unstable();
                v[v.len() / 2]
            };
            format!("{}/{}/{}", q(0.5), q(0.99), q(0.999))
        };
        println!(
            "{name:<28} {:>24} {:>24} {:>24} {:>7} {:>12}",
            cell(&|r| &r.controller),
            cell(&|r| &r.plant),
            cell(&|r| &r.whole),
            rs.iter().map(|r| r.allocations).sum::<u64>(),
            rs.iter().map(|r| r.cycles_not_enabled).sum::<u64>()
        );
    }
}
