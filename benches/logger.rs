//! The logger's cost: bytes on disk per 1 kHz ServoState sample and CPU per
//! second of run, with the real `mbfc servo --standalone` and `mbfc logger`
//! processes; plus the protobuf encoding time of one ServoState, in process.
//!
//!     cargo bench --bench logger              # 10 s per run
//!     MBFC_BENCH_SECONDS=30 cargo bench --bench logger

#[path = "../tests/common/mod.rs"]
mod common;

use common::{scratch_dir, spawn, unique_domain};
use mbfc_logformat::{Encoder, FloatWidth};
use mbfc_protocol::{ServoMode, ServoState};
use mbfc_system::Proc;
use std::path::Path;
use std::time::{Duration, Instant};

/// utime + stime of a process or thread, s.
fn cpu_s(stat: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(stat).ok()?;
    // The command name may hold spaces: fields count from after its ')'.
    let rest = &text[text.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// CPU per thread name of a live process, s.
fn threads(pid: i32) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    if let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in dir.flatten() {
            let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
            if let Some(cpu) = cpu_s(&t.path().join("stat")) {
                out.push((comm.trim().to_string(), cpu));
            }
        }
    }
    out
}

struct Run {
    name: String,
    seconds: f64,
    bytes: u64,
    states: u64,
    cpu_s: f64,
    wall_s: f64,
    threads: Vec<(String, f64)>,
    gaps: u64,
}

fn wait_for(p: &Proc, needle: &str) {
    let start = Instant::now();
    while !p.log_text().contains(needle) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "never said {needle:?}: {}",
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn run(name: &str, seconds: f64, servo_set: &[String], logger_set: &[&str]) -> Run {
    let d = unique_domain("benchlog");
    let dir = scratch_dir(&format!("bench-logger-{}", name.replace(' ', "-")));
    let mcap = dir.join("log.mcap");
    let domain = format!("ipc.domain={d}");
    let out = mcap.to_string_lossy().to_string();
    let mut args = vec![
        "logger",
        "--config",
        "config/sim.toml",
        "--set",
        &domain,
        "--out",
        &out,
    ];
    for s in logger_set {
        args.extend(["--set", s]);
    }
    if logger_set.iter().any(|s| s.starts_with("live.")) {
        args.push("--live");
    }
    let mut logger = spawn(&args, &dir.join("logger.log"));
    wait_for(&logger, "recording");
    let started = Instant::now();
    let duration = seconds.to_string();
    let mut args = vec![
        "servo",
        "--config",
        "config/sim.toml",
        "--set",
        &domain,
        "--standalone",
        "--duration",
        &duration,
    ];
    for s in servo_set {
        args.extend(["--set", s.as_str()]);
    }
    let mut servo = spawn(&args, &dir.join("servo.log"));
    let status = servo
        .wait_timeout(Duration::from_secs_f64(seconds + 60.0))
        .expect("servo exits");
    assert!(status.success(), "{}", servo.log_text());
    std::thread::sleep(Duration::from_millis(200));
    let pid = logger.pid();
    let threads = threads(pid);
    let cpu = cpu_s(Path::new(&format!("/proc/{pid}/stat"))).unwrap_or(f64::NAN);
    let wall_s = started.elapsed().as_secs_f64();
    logger.signal(libc::SIGTERM);
    let status = logger
        .wait_timeout(Duration::from_secs(30))
        .expect("logger exits");
    assert!(status.success(), "{}", logger.log_text());
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(mbfc_logger::LoggerSummary::path_for(&mcap)).unwrap(),
    )
    .unwrap();
    Run {
        name: name.to_string(),
        seconds,
        bytes: std::fs::metadata(&mcap).map_or(0, |m| m.len()),
        states: summary["topics"]["/servo/state"]["in_file"]
            .as_u64()
            .unwrap_or(0),
        cpu_s: cpu,
        wall_s,
        threads,
        gaps: summary["gaps"].as_u64().unwrap_or(0),
    }
}

/// A moving robot without a wall: Fd flips every second, so positions,
/// velocities and torques all change every cycle (the harder case for zstd
/// than a robot at rest, whose only changing floats are sensor noise).
fn moving(seconds: f64) -> Vec<String> {
    let steps: Vec<String> = (0..(seconds as usize + 1))
        .map(|k| {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            format!("[{k}.0,{},{}]", -1.5 * s, 0.8 * s)
        })
        .collect();
    vec![
        "wall.enabled=false".to_string(),
        format!("servo.standalone_fd_script=[{}]", steps.join(",")),
    ]
}

fn encode_ns(floats: FloatWidth) -> f64 {
    let mut w = Encoder::new(floats);
    let mut s = ServoState {
        mode: ServoMode::Enabled as u8,
        dof: 2,
        task_dim: 2,
        cmd_age_ms: 0.7,
        energy_j: -3.1e-4,
        ..ServoState::default()
    };
    let n = 200_000u64;
    let mut bytes = 0usize;
    let start = Instant::now();
    for i in 0..n {
        let x = i as f64 * 1e-3;
        s.seq = i;
        s.t_ns = 1_000_000_000 + i * 1_000_000;
        s.q[0] = 0.18 + x.sin() * 0.1;
        s.q[1] = 1.66 + x.cos() * 0.1;
        s.qd[0] = x.cos() * 0.1;
        s.qd[1] = -x.sin() * 0.1;
        s.qm_dot = s.qd;
        s.tau[0] = 0.3 * x.sin();
        s.tau[1] = 0.2 * x.cos();
        s.x[0] = 0.25 + 0.01 * x.sin();
        s.x[1] = 0.4 + 0.01 * x.cos();
        s.fe[0] = 0.01 * (i as f64 * 1.7).sin();
        bytes += std::hint::black_box(w.encode(&s).expect("encodes")).len();
    }
    let ns = start.elapsed().as_nanos() as f64 / n as f64;
    std::hint::black_box(bytes);
    ns
}

fn main() {
    // `cargo bench` passes --bench; nothing else is taken.
    let seconds: f64 = std::env::var("MBFC_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    println!("logger benchmark: real servo (--standalone) + real logger, {seconds} s per run\n");
    println!(
        "protobuf encoding of one ServoState: {:.2} µs as f32, {:.2} µs as f64",
        encode_ns(FloatWidth::F32) / 1e3,
        encode_ns(FloatWidth::F64) / 1e3
    );

    let runs = vec![
        run("at rest, defaults", seconds, &[], &[]),
        run("moving, defaults", seconds, &moving(seconds), &[]),
        run(
            "moving, exact floats (f64)",
            seconds,
            &moving(seconds),
            &["logger.floats=\"f64\""],
        ),
        run(
            "moving, zstd 3",
            seconds,
            &moving(seconds),
            &["logger.compression_level=3"],
        ),
        run(
            "moving, live view on, no client",
            seconds,
            &moving(seconds),
            &["live.address=\"127.0.0.1:0\""],
        ),
    ];
    println!(
        "\n| run | servo s | MCAP bytes | ServoState | B/sample | logger CPU | drain | writer | live | gaps |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &runs {
        let per = |name: &str| {
            r.threads
                .iter()
                .filter(|(n, _)| n == name)
                .map(|(_, c)| c)
                .sum::<f64>()
        };
        println!(
            "| {} | {:.0} | {} | {} | {:.1} | {:.2} % | {:.2} % | {:.2} % | {:.2} % | {} |",
            r.name,
            r.seconds,
            r.bytes,
            r.states,
            r.bytes as f64 / r.states.max(1) as f64,
            100.0 * r.cpu_s / r.wall_s,
            100.0 * per("mbfc") / r.wall_s,
            100.0 * per("mbfc-log-write") / r.wall_s,
            100.0 * (per("mbfc-live") + per("mbfc-live-io")) / r.wall_s + 0.0,
            r.gaps
        );
    }
    println!(
        "\nB/sample: the whole file (3D and log channels included) over its ServoState count \
         (target ≤ 110 B moving). CPU: utime + stime of the logger from /proc over the wall time \
         it ran, % of one core (drain: its main thread; writer: protobuf, the 3D channels, zstd \
         and the disk; live: the live view's threads)."
    );
}
