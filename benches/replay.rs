//! `mbfc replay`'s speed on the planar arm: the whole command (read, CRC
//! check, decode, build the core, step and compare) against its stepping
//! alone, open loop and closed loop (the plant simulator re-run), rounds
//! interleaved so the VM's noise hits each alike. The figures are the
//! medians over the rounds, in multiples of real time (cycles × period over
//! the time taken); the target is ≥ 1000× for the planar arm.
//!
//! `cargo bench --bench replay` (MBFC_BENCH_ROUNDS, default 7;
//! MBFC_BENCH_LOG, default the incident log kept in tests/data/).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

/// One replay: the command's wall time and what it reports of its parts.
struct Timed {
    whole_s: f64,
    load_ms: f64,
    step_ms: f64,
    cycles: u64,
    run_s: f64,
}

/// The numbers of the command's "read and decoded … in X ms; … stepped N
/// cycles (S s of run) in Y ms" line.
fn parse_report(stderr: &str) -> Option<(f64, u64, f64, f64)> {
    let line = stderr.lines().find(|l| l.contains("stepped"))?;
    let number_before = |marker: &str| -> Option<f64> {
        let head = &line[..line.find(marker)?];
        head.rsplit(' ')
            .next()?
            .trim_start_matches('(')
            .parse()
            .ok()
    };
    let load_ms = number_before(" ms; built")?;
    let cycles = number_before(" cycles (")? as u64;
    let run_s = number_before(" s of run)")?;
    let tail = &line[line.find("of run) in ")? + "of run) in ".len()..];
    let step_ms = tail.split(' ').next()?.parse().ok()?;
    Some((load_ms, cycles, run_s, step_ms))
}

fn replay(log: &PathBuf, closed_loop: bool) -> Timed {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_mbfc"));
    cmd.arg("replay").arg(log);
    if closed_loop {
        cmd.arg("--closed-loop");
    }
    let t0 = Instant::now();
    let out = cmd.output().expect("mbfc replay runs");
    let whole_s = t0.elapsed().as_secs_f64();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.starts_with("identical"),
        "the log must replay identically to be timed: {stdout}{stderr}"
    );
    let (load_ms, cycles, run_s, step_ms) =
        parse_report(&stderr).unwrap_or_else(|| panic!("no timing line in: {stderr}"));
    Timed {
        whole_s,
        load_ms,
        step_ms,
        cycles,
        run_s,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let rounds: usize = std::env::var("MBFC_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);
    let log = std::env::var_os("MBFC_BENCH_LOG").map_or_else(
        || {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data/incident-contact-breaks-force-limit.mcap")
        },
        PathBuf::from,
    );
    let kinds = [("open loop", false), ("closed loop", true)];
    let mut results: Vec<Vec<Timed>> = kinds.iter().map(|_| Vec::new()).collect();
    for r in 0..rounds {
        for i in 0..kinds.len() {
            let k = (i + r) % kinds.len();
            results[k].push(replay(&log, kinds[k].1));
        }
    }
    let size = std::fs::metadata(&log).map_or(0, |m| m.len());
    println!(
        "mbfc replay on {} ({size} B), median over {rounds} rounds",
        log.display()
    );
    println!(
        "{:<12} {:>8} {:>8} {:>12} {:>10} {:>10} {:>14} {:>14}",
        "kind", "cycles", "run s", "whole ms", "load ms", "step ms", "whole ×rt", "stepping ×rt"
    );
    for (k, (name, _)) in kinds.iter().enumerate() {
        let rs = &results[k];
        let run_s = rs[0].run_s;
        let whole = median(rs.iter().map(|t| t.whole_s).collect());
        let step_ms = median(rs.iter().map(|t| t.step_ms).collect());
        println!(
            "{name:<12} {:>8} {run_s:>8.2} {:>12.1} {:>10.1} {step_ms:>10.2} {:>14.0} {:>14.0}",
            rs[0].cycles,
            whole * 1e3,
            median(rs.iter().map(|t| t.load_ms).collect()),
            run_s / whole,
            run_s / (step_ms / 1e3).max(1e-9),
        );
    }
}
