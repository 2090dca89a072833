//! Soak: `mbfc run` for a long time with the other core loaded by
//! `stress-ng --cpu 1`, against the bare loop's floor under the same load.
//! Reports lost log samples (target 0), servo lateness percentiles and
//! skipped periods against `mbfc bench loop-baseline`, and every process's
//! memory (VmRSS, VmHWM) near the start and at the end (no growth).
//!
//! `cargo bench --bench soak` (MBFC_SOAK_SECONDS, default 600; needs stress-ng).

#[path = "../tests/common/mod.rs"]
mod common;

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

fn memory(marker: &str) -> BTreeMap<String, (u64, u64)> {
    children(marker)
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
    let mut stress = Command::new("stress-ng")
        .args([
            "--cpu",
            "1",
            "--taskset",
            "0",
            "--timeout",
            &format!("{}s", (2.0 * seconds + 120.0) as u64),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("stress-ng (apt-get install stress-ng) loads the other core");
    std::thread::sleep(Duration::from_secs(2));

    let base = Command::new(bin)
        .args([
            "bench",
            "loop-baseline",
            "--duration",
            &seconds.to_string(),
            "--json",
        ])
        .current_dir(root)
        .output()
        .expect("loop-baseline");
    let base: Value = serde_json::from_slice(&base.stdout).expect("baseline JSON");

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
    // The children, and the mbfc run parent itself (its own summary's figures).
    let parent = run.id().to_string();
    let all = || {
        let mut m = memory(&marker);
        if let (Some(rss), Some(hwm)) =
            (status_kib(&parent, "VmRSS:"), status_kib(&parent, "VmHWM:"))
        {
            m.insert("mbfc run".to_string(), (rss, hwm));
        }
        m
    };
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(10));
    let mem_start = all();
    while t0.elapsed().as_secs_f64() < seconds - 2.0 {
        std::thread::sleep(Duration::from_millis(500));
    }
    let mem_end = all();
    let status = run.wait().expect("mbfc run finishes");
    let _ = stress.kill();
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
    println!(
        "{:<18} {:>12} {:>12} {:>8}",
        "(µs)", "baseline", "servo", "ratio"
    );
    for p in ["p50", "p90", "p99", "p999", "max"] {
        let (b, s) = (us(&base["lateness_ns"][p]), us(&srv["lateness_ns"][p]));
        println!(
            "{:<18} {:>12.1} {:>12.1} {:>8.2}",
            format!("lateness {p}"),
            b,
            s,
            s / b
        );
    }
    println!(
        "skipped periods: baseline {} of {} cycles, servo {} of {}",
        base["skipped_periods"], base["cycles"], srv["skipped_periods"], srv["cycles"]
    );
    println!("memory (KiB): process, RSS at 10 s → RSS at end (high-water mark)");
    for (name, (rss0, _)) in &mem_start {
        let (rss1, hwm) = mem_end.get(name).copied().unwrap_or((0, 0));
        println!(
            "  {name:<11} {rss0:>8} → {rss1:>8}  (hwm {hwm}){}",
            if rss1 > rss0 + 1024 { "  GREW" } else { "" }
        );
    }
}
