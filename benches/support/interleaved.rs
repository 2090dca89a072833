//! The servo against the machine's floor in alternating short windows.
//!
//! This host's noise drifts over tens of seconds (cyclictest's own p99 at
//! 1 kHz: 163 µs in one 30 s window, 1619 µs in the next), so a floor
//! measured in one long window and the servo in the next compare two
//! different machines. Instead each round runs, back to back and in an
//! order rotated from round to round, one short window of each of:
//!
//! - `mbfc bench loop-baseline`: a bare clock_nanosleep loop with the
//!   servo's exact RT settings (the floor this machine gives);
//! - `mbfc servo --standalone` with a subscriber attached (the servo);
//! - `cyclictest` (Debian's rt-tests), when installed: an independent floor
//!   at the same priority, CPU, interval (1000 µs) and with mlockall.
//!
//! Each round gives one servo/floor ratio per figure; the report is each
//! ratio's median and range over the rounds.
// Each benchmark that includes this uses only part of it.
#![allow(dead_code)]

#[path = "stats.rs"]
mod stats;

use crate::common::{mbfc_bin, scratch_dir, spawn, unique_domain, workspace_root};
use mbfc_rt::timing::Percentiles;
use mbfc_servo::TimingJson;
use stats::cell;
pub use stats::median_range;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// What to run: rounds × windows, with these configuration arguments for
/// both the baseline and the servo.
pub struct Plan {
    pub rounds: usize,
    pub window_s: u64,
    pub config_args: Vec<String>,
    /// Where the windows' files go.
    pub tag: &'static str,
}

impl Plan {
    /// `MBFC_BENCH_ROUNDS` and `MBFC_BENCH_WINDOW_S`, else these defaults.
    pub fn from_env(rounds: usize, window_s: u64, config_args: &[&str], tag: &'static str) -> Plan {
        fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
            std::env::var(name).ok().and_then(|v| v.parse().ok())
        }
        Plan {
            rounds: env("MBFC_BENCH_ROUNDS").unwrap_or(rounds).max(1),
            window_s: env("MBFC_BENCH_WINDOW_S").unwrap_or(window_s).max(1),
            config_args: config_args.iter().map(|s| s.to_string()).collect(),
            tag,
        }
    }
}

/// One window's wake-up figures (µs), the same for the three kinds.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    pub lateness: [f64; 5],
    pub cycles: u64,
    pub skipped: u64,
}

pub const FIGURES: [&str; 5] = ["p50", "p90", "p99", "p99.9", "max"];

fn us(p: &Percentiles) -> [f64; 5] {
    [p.p50, p.p90, p.p99, p.p999, p.max].map(|ns| ns as f64 / 1000.0)
}

impl Window {
    fn of(t: &TimingJson) -> Window {
        Window {
            lateness: us(&t.timing.lateness_ns),
            cycles: t.timing.cycles,
            skipped: t.timing.skipped_periods,
        }
    }

    fn skipped_per_1e5(&self) -> f64 {
        self.skipped as f64 * 1e5 / self.cycles.max(1) as f64
    }
}

/// One round: the three windows, and the servo's own extra figures.
pub struct Round {
    pub order: String,
    pub floor: Window,
    pub servo: Window,
    pub cyclictest: Option<Window>,
    pub servo_compute: [f64; 5],
    pub servo_allocations: u64,
    pub servo_pool_blocks: u64,
    pub servo_minor_faults: u64,
}

#[derive(Clone, Copy)]
enum Kind {
    Floor,
    Servo,
    Cyclictest,
}

/// The RT settings the servo and the baseline use (for cyclictest).
struct Rt {
    priority: u8,
    cpu: Option<usize>,
    housekeeping_cpu: Option<usize>,
    mlock: bool,
}

fn rt_settings(config_args: &[String]) -> Rt {
    let mut loader = mbfc_config::Loader::new();
    let mut args = config_args.iter();
    while let Some(a) = args.next() {
        match (a.as_str(), args.next()) {
            ("--config", Some(f)) => loader = loader.file(workspace_root().join(f)),
            ("--set", Some(s)) => loader = loader.overrides([s.clone()]),
            _ => {}
        }
    }
    let rt = loader.load().expect("the benchmark's configuration").rt;
    Rt {
        priority: rt.priority,
        cpu: rt.rt_cpu(),
        housekeeping_cpu: rt.other_cpu(),
        mlock: rt.lock_memory,
    }
}

/// The cyclictest on PATH, if any.
pub fn cyclictest_available() -> bool {
    Command::new("cyclictest")
        .arg("--help")
        .output()
        .is_ok_and(|o| !o.stdout.is_empty() || !o.stderr.is_empty())
}

pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// Runs the plan, printing a line per round as it goes.
pub fn run(plan: &Plan) -> Vec<Round> {
    let rt = rt_settings(&plan.config_args);
    let with_cyclictest = cyclictest_available();
    let dir = scratch_dir(plan.tag);
    let mut kinds = vec![Kind::Floor, Kind::Servo];
    if with_cyclictest {
        kinds.push(Kind::Cyclictest);
    } else {
        println!("(cyclictest not found: apt-get install rt-tests adds it as a third floor)");
    }
    println!(
        "{} rounds of {} s windows, order rotated each round; RT: SCHED_FIFO {} on CPU {}, mlock {}; load {}",
        plan.rounds,
        plan.window_s,
        rt.priority,
        rt.cpu.map_or("any".to_string(), |c| c.to_string()),
        rt.mlock,
        loadavg()
    );
    println!(
        "{:<6} {:<6} {:>10} {:>10} {:>10}   {:>7} {:>7} {:>7}",
        "round", "order", "floor p99", "servo p99", "cyclic p99", "skip F", "skip S", "skip C"
    );
    let mut rounds = Vec::new();
    for i in 0..plan.rounds {
        let n = kinds.len();
        let order: Vec<Kind> = (0..n).map(|k| kinds[(i + k) % n]).collect();
        let (mut floor, mut servo, mut cyclic) = (None, None, None);
        for kind in &order {
            match kind {
                Kind::Floor => floor = Some(floor_window(plan)),
                Kind::Servo => servo = Some(servo_window(plan, &dir, i)),
                Kind::Cyclictest => cyclic = Some(cyclictest_window(plan, &rt, &dir, i)),
            }
        }
        let floor = floor.expect("the floor ran");
        let servo_json = servo.expect("the servo ran");
        let servo_w = Window::of(&servo_json);
        let outcome = servo_json.servo.unwrap_or_default();
        let round = Round {
            order: order
                .iter()
                .map(|k| match k {
                    Kind::Floor => 'F',
                    Kind::Servo => 'S',
                    Kind::Cyclictest => 'C',
                })
                .collect(),
            floor,
            servo: servo_w,
            cyclictest: cyclic,
            servo_compute: us(&servo_json.timing.compute_ns),
            servo_allocations: outcome.allocations_after_start,
            servo_pool_blocks: outcome.pool_allocations_after_start,
            servo_minor_faults: outcome.minor_faults_after_start,
        };
        let c = |f: fn(&Window) -> String| round.cyclictest.as_ref().map_or("-".to_string(), f);
        println!(
            "{:<6} {:<6} {:>10.1} {:>10.1} {:>10}   {:>7} {:>7} {:>7}",
            i + 1,
            round.order,
            round.floor.lateness[2],
            round.servo.lateness[2],
            c(|w| format!("{:.1}", w.lateness[2])),
            round.floor.skipped,
            round.servo.skipped,
            c(|w| w.skipped.to_string()),
        );
        rounds.push(round);
    }
    rounds
}

fn floor_window(plan: &Plan) -> Window {
    let out = Command::new(mbfc_bin())
        .args(["bench", "loop-baseline", "--json", "--duration"])
        .arg(plan.window_s.to_string())
        .args(&plan.config_args)
        .current_dir(workspace_root())
        .output()
        .expect("run mbfc bench loop-baseline");
    assert!(
        out.status.success(),
        "loop-baseline: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Window::of(&serde_json::from_slice(&out.stdout).expect("loop-baseline's JSON"))
}

fn servo_window(plan: &Plan, dir: &Path, round: usize) -> TimingJson {
    let domain = unique_domain("interleave");
    let set = format!("ipc.domain={domain}");
    let secs = plan.window_s.to_string();
    let timing = dir.join(format!("servo-{round}.json"));
    let timing_s = timing.to_string_lossy().to_string();
    let mut args = vec![
        "servo",
        "--set",
        &set,
        "--standalone",
        "--duration",
        &secs,
        "--timing-json",
        &timing_s,
    ];
    args.extend(plan.config_args.iter().map(String::as_str));
    let mut servo = spawn(&args, &dir.join(format!("servo-{round}.log")));
    // A subscriber attached, as in a run (the servo publishes to someone).
    std::thread::sleep(Duration::from_millis(300));
    let _echo = spawn(
        &[
            "topic",
            "echo",
            "/servo/state",
            "--set",
            &set,
            "--summary",
            "--duration",
            &secs,
        ],
        &dir.join(format!("echo-{round}.log")),
    );
    let status = servo
        .wait_timeout(Duration::from_secs(plan.window_s + 30))
        .expect("the servo finishes its window");
    assert!(status.success(), "servo: {}", servo.log_text());
    TimingJson::read(&timing).expect("the servo's timing JSON")
}

/// Latencies above this (µs) are cyclictest's histogram overflows.
const CYCLICTEST_HISTOGRAM_US: u64 = 200_000;

fn cyclictest_window(plan: &Plan, rt: &Rt, dir: &Path, round: usize) -> Window {
    let json = dir.join(format!("cyclictest-{round}.json"));
    let mut cmd = Command::new("cyclictest");
    cmd.args(["--priority", &rt.priority.to_string(), "--policy=fifo"])
        .args(["--interval", "1000", "--quiet"])
        .arg(format!("--duration={}", plan.window_s))
        .arg(format!("--histogram={CYCLICTEST_HISTOGRAM_US}"))
        .arg("--histfile=/dev/null")
        .arg(format!("--json={}", json.display()))
        // Leave power management as the servo finds it: the servo does not
        // write /dev/cpu_dma_latency, so neither does this floor.
        .arg("--default-system");
    if let Some(cpu) = rt.cpu {
        cmd.arg(format!("--affinity={cpu}"));
    }
    if let Some(cpu) = rt.housekeeping_cpu {
        cmd.arg(format!("--mainaffinity={cpu}"));
    }
    if rt.mlock {
        cmd.arg("--mlockall");
    }
    let out = cmd.output().expect("run cyclictest");
    assert!(
        out.status.success(),
        "cyclictest: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&json).expect("cyclictest's JSON");
    parse_cyclictest(&text, 1000)
}

/// cyclictest's `--json` output: per thread a histogram of wake-up
/// latencies in 1 µs buckets (only the nonempty ones), the cycle count and
/// the maximum. Percentiles are read off the histogram; a latency L skips
/// L / interval periods, as cyclictest's loop (and the servo's timer)
/// never runs a missed period.
pub fn parse_cyclictest(text: &str, interval_us: u64) -> Window {
    let v: serde_json::Value = serde_json::from_str(text).expect("cyclictest JSON");
    let thread = &v["thread"]["0"];
    let cycles = thread["cycles"].as_u64().expect("cyclictest cycles");
    let max = thread["max"].as_u64().expect("cyclictest max");
    let mut buckets: Vec<(u64, u64)> = thread["histogram"]
        .as_object()
        .expect("cyclictest histogram (run with --histogram)")
        .iter()
        .map(|(k, n)| (k.parse().expect("a µs bucket"), n.as_u64().unwrap_or(0)))
        .collect();
    buckets.sort_unstable();
    let in_histogram: u64 = buckets.iter().map(|(_, n)| n).sum();
    // Overflows lie beyond the histogram; the largest is the maximum.
    let overflows = cycles.saturating_sub(in_histogram);
    if overflows > 0 {
        buckets.push((max.max(CYCLICTEST_HISTOGRAM_US), overflows));
    }
    let at = |q: f64| {
        let rank = (q * cycles as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for &(us, n) in &buckets {
            seen += n;
            if seen >= rank {
                return us as f64;
            }
        }
        max as f64
    };
    Window {
        lateness: [at(0.5), at(0.9), at(0.99), at(0.999), max as f64],
        cycles,
        skipped: buckets.iter().map(|&(us, n)| n * (us / interval_us)).sum(),
    }
}

/// The summary: every figure's median [range] over the rounds, and each
/// round's ratios summarised the same way.
pub fn report(rounds: &[Round]) {
    let over = |f: &dyn Fn(&Round) -> Option<f64>| -> (f64, f64, f64) {
        median_range(rounds.iter().filter_map(f).collect())
    };
    let has_c = rounds.iter().any(|r| r.cyclictest.is_some());
    println!();
    println!(
        "wake-up lateness (µs), median [range] over {} rounds; ratios are per round, then median [range]",
        rounds.len()
    );
    println!(
        "{:<8} {:>22} {:>22} {:>22} {:>20} {:>20} {:>20}",
        "", "floor", "servo", "cyclictest", "servo/floor", "servo/cyclictest", "cyclictest/floor"
    );
    for (k, name) in FIGURES.iter().enumerate() {
        let c = |r: &Round| r.cyclictest.map(|w| w.lateness[k]);
        println!(
            "{:<8} {:>22} {:>22} {:>22} {:>20} {:>20} {:>20}",
            name,
            cell(over(&|r| Some(r.floor.lateness[k]))),
            cell(over(&|r| Some(r.servo.lateness[k]))),
            if has_c { cell(over(&c)) } else { "-".into() },
            cell(over(&|r| Some(r.servo.lateness[k] / r.floor.lateness[k]))),
            cell(over(&|r| c(r).map(|cv| r.servo.lateness[k] / cv))),
            cell(over(&|r| c(r).map(|cv| cv / r.floor.lateness[k]))),
        );
    }
    let total = |f: &dyn Fn(&Round) -> Option<Window>| {
        let (mut s, mut c) = (0, 0);
        for w in rounds.iter().filter_map(f) {
            s += w.skipped;
            c += w.cycles;
        }
        (s, c)
    };
    println!(
        "skipped periods per 10^5 cycles, median [range] over rounds; total skipped of cycles"
    );
    for (name, f) in [
        (
            "floor",
            &(|r: &Round| Some(r.floor)) as &dyn Fn(&Round) -> Option<Window>,
        ),
        ("servo", &|r: &Round| Some(r.servo)),
        ("cyclic", &|r: &Round| r.cyclictest),
    ] {
        let (s, c) = total(f);
        if c == 0 {
            continue;
        }
        println!(
            "  {name:<8} {:>22}   {s} of {c}",
            cell(over(&|r| f(r).map(|w| w.skipped_per_1e5())))
        );
    }
    println!(
        "  servo − floor, per round: {}",
        cell(over(&|r| Some(
            r.servo.skipped_per_1e5() - r.floor.skipped_per_1e5()
        )))
    );
    println!("servo compute per cycle (µs), median [range] over rounds:");
    for (k, name) in FIGURES.iter().enumerate() {
        println!("  {name:<6} {}", cell(over(&|r| Some(r.servo_compute[k]))));
    }
    println!(
        "servo after warm-up, summed over rounds: allocations {}, pool blocks {}, minor faults {}",
        rounds.iter().map(|r| r.servo_allocations).sum::<u64>(),
        rounds.iter().map(|r| r.servo_pool_blocks).sum::<u64>(),
        rounds.iter().map(|r| r.servo_minor_faults).sum::<u64>(),
    );
}

/// The median over rounds of servo/floor at figure `k` (for a verdict line).
pub fn median_ratio(rounds: &[Round], k: usize) -> f64 {
    median_range(
        rounds
            .iter()
            .map(|r| r.servo.lateness[k] / r.floor.lateness[k])
            .collect(),
    )
    .0
}
