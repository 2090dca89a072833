//! Soak: `mbfc run` for a long time with the other core loaded by
//! `stress-ng --cpu 1`. First, under the same load, the floor: interleaved
//! rounds of short windows of `mbfc bench loop-baseline`, a standalone
//! servo and cyclictest (benches/support/interleaved.rs), since the host's
//! noise drifts too much for one long floor window to stand for another
//! long window. Then the long run: lost log samples (target 0), the servo's
//! lateness and skipped periods over the whole run next to the floor
//! windows' median and range, and every process's memory (VmRSS, VmHWM),
//! the `mbfc run` parent included, soon after the start and at the end.
//!
//! `cargo bench --bench soak` (MBFC_SOAK_SECONDS, default 600; needs
//! stress-ng; the floor: MBFC_BENCH_ROUNDS, default 10, MBFC_BENCH_WINDOW_S,
//! default 10).

#[path = "../tests/common/mod.rs"]
mod common;
#[path = "support/interleaved.rs"]
mod interleaved;

use common::{mbfc_bin, scratch_dir, unique_domain};
use serde_json::Value;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn status_kib(pid: &str, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// pid → process name, for the children of this run (found by their config path).
fn children(marker: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let pid = e.file_name().to_string_lossy().to_string();
        if !pid.chars().all(|c| c.is_ascii_digit()) {
            continue;
        }
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).to_string())
            .collect();
        if args.iter().any(|a| a.contains(marker)) && args.len() > 1 {
            out.insert(pid, args[1].clone());
        }
    }
    out
}

/// Name → (VmRSS, VmHWM) in KiB of the `mbfc run` parent and its children.
fn memory(marker: &str, parent: &str) -> BTreeMap<String, (u64, u64)> {
    let mut procs = children(marker);
    procs.insert(parent.to_string(), "mbfc run".to_string());
    procs
        .into_iter()
        .filter_map(|(pid, name)| {
            Some((
                name,
                (status_kib(&pid, "VmRSS:")?, status_kib(&pid, "VmHWM:")?),
            ))
        })
        .collect()
}

fn us(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN) / 1000.0
}

fn main() {
    let seconds: f64 = std::env::var("MBFC_SOAK_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600.0);
    let bin = mbfc_bin();
    let root = common::workspace_root();
    let floor_plan = interleaved::Plan::from_env(10, 10, &[], "soak-floor");
    // Long enough for the floor's windows (each with its start-up) and the run.
    let floor_s = floor_plan.rounds as f64 * 3.0 * (floor_plan.window_s as f64 + 10.0);
    let mut stress = Command::new("stress-ng")
        .args([
            "--cpu",
            "1",
            "--taskset",
            "0",
            "--timeout",
            &format!("{}s", (floor_s + seconds + 120.0) as u64),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("stress-ng (apt-get install stress-ng) loads the other core");
    std::thread::sleep(Duration::from_secs(2));

    println!("soak floor: interleaved windows with stress-ng --cpu 1 on CPU 0");
    let rounds = interleaved::run(&floor_plan);
    interleaved::report(&rounds);
    println!();

    let dir = scratch_dir("soak");
    let domain = unique_domain("soak");
    let set = format!("ipc.domain={domain}");
    let mut run = Command::new(bin)
        .args([
            "run",
            "--set",
            &set,
            "--duration",
            &seconds.to_string(),
            "--out",
            &dir.to_string_lossy(),
        ])
        .current_dir(root)
        .stdout(Stdio::null())
        .spawn()
        .expect("mbfc run");
    let marker = dir.join("config.toml").to_string_lossy().to_string();
    let parent = run.id().to_string();
    let t0 = Instant::now();
    // Soon after start-up (every process up, buffers filled), and at the end.
    let first_s = (seconds / 4.0).min(10.0);
    std::thread::sleep(Duration::from_secs_f64(first_s));
    let mem_start = memory(&marker, &parent);
    let t_start = t0.elapsed().as_secs_f64();
    while t0.elapsed().as_secs_f64() < seconds - 2.0 {
        std::thread::sleep(Duration::from_millis(500));
    }
    let mem_end = memory(&marker, &parent);
    let t_end = t0.elapsed().as_secs_f64();
    let status = run.wait().expect("mbfc run finishes");
    // SIGTERM: stress-ng stops its workers too (SIGKILL would orphan them).
    // SAFETY: kill(2) takes plain integers; the pid is our own child's.
    unsafe { libc::kill(stress.id() as i32, libc::SIGTERM) };
    let _ = stress.wait();

    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let logger: Value = std::fs::read_to_string(dir.join("log.mcap.summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let srv = &summary["timing"];
    println!(
        "soak: mbfc run for {seconds} s with stress-ng --cpu 1 on CPU 0; run {status}, ok = {}",
        summary["ok"]
    );
    println!(
        "lost log samples: {} (logger summary: {})",
        summary["states_missing"], logger
    );
    let floor_over =
        |k: usize| interleaved::median_range(rounds.iter().map(|r| r.floor.lateness[k]).collect());
    println!(
        "{:<18} {:>12} {:>28} {:>10}",
        "lateness (µs)", "servo, run", "floor windows: median [range]", "ratio"
    );
    for (k, p) in ["p50", "p90", "p99", "p999", "max"].iter().enumerate() {
        let s = us(&srv["lateness_ns"][p]);
        let (median, lo, hi) = floor_over(k);
        println!(
            "{:<18} {:>12.1} {:>28} {:>10.2}",
            interleaved::FIGURES[k],
            s,
            format!("{median:.1} [{lo:.1}, {hi:.1}]"),
            s / median
        );
    }
    let (fs, fc) = rounds.iter().fold((0, 0), |(s, c), r| {
        (s + r.floor.skipped, c + r.floor.cycles)
    });
    let (ss, sc) = (
        srv["skipped_periods"].as_u64().unwrap_or(0),
        srv["cycles"].as_u64().unwrap_or(0),
    );
    println!(
        "skipped periods per 10^5 cycles: servo (run) {:.1} ({ss} of {sc}), floor windows {:.1} ({fs} of {fc})",
        ss as f64 * 1e5 / sc.max(1) as f64,
        fs as f64 * 1e5 / fc.max(1) as f64,
    );
    println!(
        "memory (KiB): process, RSS at {t_start:.0} s → RSS at {t_end:.0} s (high-water mark), growth per hour"
    );
    let hours = (t_end - t_start) / 3600.0;
    if t_end - t_start < 300.0 {
        println!(
            "  (a short run: the growth per hour is extrapolated from start-up, not a measurement)"
        );
    }
    for (name, (rss0, _)) in &mem_start {
        let Some(&(rss1, hwm)) = mem_end.get(name) else {
            println!("  {name:<13} {rss0:>8} → gone before the end");
            continue;
        };
        let per_hour = (rss1 as f64 - *rss0 as f64) / hours;
        println!(
            "  {name:<13} {rss0:>8} → {rss1:>8}  (hwm {hwm:>8})  {per_hour:>+10.0} KiB/h{}",
            if per_hour > 1024.0 {
                "  GREW (target < 1 MiB/h)"
            } else {
                ""
            }
        );
    }
}
