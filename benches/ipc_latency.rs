//! One-way latency of a 256-byte message between two processes, in one run:
//! iceoryx2 with the subscriber busy-polling, iceoryx2 with an event wake-up,
//! and a Unix domain datagram socket, busy-polled and blocking. The socket
//! is measured in its best form, connected once (`connect` + `send`, as a
//! user picking a socket would write it), and for reference as
//! `send_to(path)` from an unbound socket, which resolves the path on every
//! send. Also what sending costs the sender: iceoryx2's loan + write + send
//! (what the servo pays every cycle) and the connected socket's `send`.
//!
//! The transports are measured in rounds, each with a share of the
//! messages, in an order rotated from round to round, so that a host whose
//! load drifts does not favour the one measured in its quiet minute; each
//! ratio is taken within a round and reported as median and range.
//!
//! `cargo bench --bench ipc_latency`: MBFC_BENCH_MESSAGES per transport
//! (default 50 000), MBFC_BENCH_ROUNDS (default 20), MBFC_BENCH_FIFO=PRIO to
//! run both sides at SCHED_FIFO PRIO (default: SCHED_OTHER). On a host busy
//! with other work, a SCHED_OTHER receiver measures the scheduler's time
//! slices rather than the transport; at SCHED_FIFO a busy-polling receiver
//! keeps its CPU for the length of its window, and a window longer than
//! about 0.7 s (3500 messages) runs into the kernel's RT throttling (0.95 s
//! of every second), which stalls the receiver for 50 ms: iceoryx2's
//! 64-sample buffer then overflows (counted as lost). Hence many short
//! rounds.
//! Targets on the lab VM: iceoryx2 busy-poll p50 ≤ 0.6× the connected Unix
//! socket's; publish p50 ≤ 2 µs.

#[path = "support/stats.rs"]
mod stats;

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
use stats::{cell, median_range};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::Duration;

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("mbfc::bench::Message256.v1")]
#[repr(C)]
struct Message256 {
    t_ns: u64,
    seq: u64,
    payload: [u8; 240],
}

const TOPIC: proto::Topic = proto::Topic {
    service: "mbfc/bench/latency",
    log_topic: "/bench/latency",
    qos: proto::Qos {
        history: 0,
        buffer: 64,
        newest_buffer: 16,
        max_subscribers: 2,
        max_publishers: 2,
        max_nodes: 4,
        safe_overflow: true,
    },
};
const EVENT: &str = "mbfc/bench/latency_event";

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 1_000_000_000, 3).unwrap()
}

/// The figures of a histogram in µs: p50, p99, p99.9, max.
fn figures(h: &Histogram<u64>) -> [f64; 4] {
    [
        h.value_at_quantile(0.5),
        h.value_at_quantile(0.99),
        h.value_at_quantile(0.999),
        h.max(),
    ]
    .map(|ns| ns as f64 / 1000.0)
}

/// A histogram as one line of `value:count` pairs (the receiver's answer to
/// the parent, which merges the rounds).
fn encode(h: &Histogram<u64>) -> String {
    h.iter_recorded()
        .map(|v| format!("{}:{}", v.value_iterated_to(), v.count_at_value()))
        .collect::<Vec<_>>()
        .join(" ")
}

fn decode(line: &str) -> Histogram<u64> {
    let mut h = histogram();
    for pair in line.split_whitespace() {
        let (v, n) = pair.split_once(':').expect("value:count");
        h.record_n(v.parse().expect("a value"), n.parse().expect("a count"))
            .expect("a value within the histogram's bounds");
    }
    h
}

/// Pin to `cpu`, at SCHED_FIFO MBFC_BENCH_FIFO if that is set.
fn pin(cpu: usize) {
    mbfc_rt::setup::pin_current_thread(cpu);
    if let Some(priority) = fifo_priority() {
        let settings = mbfc_rt::RtSettings {
            policy: mbfc_rt::SchedPolicy::Fifo,
            priority,
            cpu: Some(cpu),
            lock_memory: true,
            prefault_stack_kib: 64,
            prefault_heap_kib: 0,
            require: true,
        };
        mbfc_rt::setup::apply_to_current_thread(&settings).expect("SCHED_FIFO (MBFC_BENCH_FIFO)");
    }
}

fn fifo_priority() -> Option<u8> {
    std::env::var("MBFC_BENCH_FIFO").ok()?.parse().ok()
}

/// The receiving side, in a child process; prints its histogram line.
/// Modes: "poll" and "event" (iceoryx2); "unix-poll…" (busy-polls) and
/// "unix…" (blocking) for the socket, the same on this side whichever way
/// the sender sends.
fn receiver(mode: &str, domain: &str, count: u64) {
    pin(1);
    let mut h = histogram();
    match mode {
        "poll" | "event" => {
            let cfg = proto::ipc_config(domain).unwrap();
            let node = proto::create_node(&cfg, "bench-rx").unwrap();
            let sub =
                proto::subscriber::<Message256>(&node, &TOPIC, proto::Reading::Newest).unwrap();
            let listener = (mode == "event").then(|| {
                node.service_builder(&EVENT.try_into().unwrap())
                    .event()
                    .open_or_create()
                    .unwrap()
                    .listener_builder()
                    .create()
                    .unwrap()
            });
            println!("ready");
            // Until the last message: one the receiver was too slow for
            // (the buffer overflows on a busy host: the oldest go) is counted
            // as lost, not waited for.
            let mut last = false;
            while !last {
                if let Some(l) = &listener {
                    let _ = l.blocking_wait(|_| {});
                }
                while let Ok(Some(s)) = sub.receive() {
                    h.saturating_record(mbfc_rt::now_ns().saturating_sub(s.t_ns));
                    last |= s.seq + 1 == count;
                }
            }
        }
        _ => {
            let path = format!("/tmp/mbfc-bench-{domain}.sock");
            let _ = std::fs::remove_file(&path);
            let sock = UnixDatagram::bind(&path).unwrap();
            // "unix-poll" spins on a non-blocking socket, like the iceoryx2 busy-poll.
            sock.set_nonblocking(mode.starts_with("unix-poll")).unwrap();
            println!("ready");
            let mut buf = [0u8; 256];
            for _ in 0..count {
                let n = loop {
                    match sock.recv(&mut buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::hint::spin_loop()
                        }
                        Err(e) => panic!("recv: {e}"),
                    }
                };
                assert_eq!(n, 256);
                let t = u64::from_ne_bytes(buf[..8].try_into().unwrap());
                h.saturating_record(mbfc_rt::now_ns().saturating_sub(t));
            }
            let _ = std::fs::remove_file(&path);
        }
    }
    println!("{}", encode(&h));
}

/// One transport's figures from one round.
struct ModeResult {
    latency: Histogram<u64>,
    /// What the sender paid per message.
    publish: Histogram<u64>,
    lost: u64,
}

fn run_mode(mode: &str, round: usize, count: u64) -> ModeResult {
    // A fresh domain per window: nothing left over from the one before.
    let domain = format!("bench{}r{round}{mode}", std::process::id());
    let exe = std::env::current_exe().unwrap();
    let mut child = Command::new(exe)
        .env("MBFC_BENCH_ROLE", format!("{mode}:{domain}:{count}"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert_eq!(line.trim(), "ready");
    pin(0);
    let period = 200_000; // 5 kHz: well apart, so each message is measured alone
    let mut publish = histogram();
    match mode {
        "poll" | "event" => {
            let cfg = proto::ipc_config(&domain).unwrap();
            let node = proto::create_node(&cfg, "bench-tx").unwrap();
            let publisher = proto::publisher::<Message256>(&node, &TOPIC).unwrap();
            let notifier = node
                .service_builder(&EVENT.try_into().unwrap())
                .event()
                .open_or_create()
                .unwrap()
                .notifier_builder()
                .create()
                .unwrap();
            std::thread::sleep(Duration::from_millis(200));
            let mut next = mbfc_rt::now_ns();
            for seq in 0..count {
                next += period;
                // Sleep to absolute deadlines, as the servo does between
                // cycles (so the sender does not hold its CPU).
                mbfc_rt::clock::sleep_until(next);
                let t0 = mbfc_rt::now_ns();
                let s = publisher.loan_uninit().unwrap();
                s.write_payload(Message256 {
                    t_ns: t0,
                    seq,
                    payload: [7; 240],
                })
                .send()
                .unwrap();
                publish.saturating_record(mbfc_rt::now_ns() - t0);
                if mode == "event" {
                    notifier.notify().unwrap();
                }
            }
        }
        _ => {
            let path = format!("/tmp/mbfc-bench-{domain}.sock");
            let sock = UnixDatagram::unbound().unwrap();
            // The best form: resolve the path once. The other form looks it
            // up again on every send.
            let connected = mode.ends_with("-connected");
            if connected {
                sock.connect(&path).unwrap();
            }
            let mut next = mbfc_rt::now_ns();
            for _ in 0..count {
                next += period;
                // Sleep to absolute deadlines, as the servo does between
                // cycles (so the sender does not hold its CPU).
                mbfc_rt::clock::sleep_until(next);
                let mut buf = [7u8; 256];
                let t0 = mbfc_rt::now_ns();
                buf[..8].copy_from_slice(&t0.to_ne_bytes());
                if connected {
                    sock.send(&buf).unwrap();
                } else {
                    sock.send_to(&buf, &path).unwrap();
                }
                publish.saturating_record(mbfc_rt::now_ns() - t0);
            }
        }
    }
    let mut result = String::new();
    std::io::BufRead::read_line(&mut out, &mut result).unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "the {mode} receiver failed: {status}");
    let latency = decode(&result);
    ModeResult {
        lost: count.saturating_sub(latency.len()),
        latency,
        publish,
    }
}

const MODES: [&str; 6] = [
    "poll",
    "event",
    "unix-poll-connected",
    "unix-poll-send-to",
    "unix-connected",
    "unix-send-to",
];

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

fn main() {
    if let Ok(role) = std::env::var("MBFC_BENCH_ROLE") {
        let mut parts = role.split(':');
        let (mode, domain, count) = (
            parts.next().unwrap(),
            parts.next().unwrap(),
            parts.next().unwrap(),
        );
        receiver(mode, domain, count.parse().unwrap());
        return;
    }
    // `cargo bench` passes --bench; nothing else to parse.
    let count: u64 = env("MBFC_BENCH_MESSAGES").unwrap_or(50_000);
    let rounds: usize = env("MBFC_BENCH_ROUNDS").unwrap_or(20).max(1);
    let per_round = (count / rounds as u64).max(1);
    let load = || std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "one-way latency, 256-byte messages at 5 kHz, sender on CPU 0, receiver on CPU 1, {} ({}), \
         {rounds} rounds of {per_round} messages per transport, order rotated each round; load {}",
        match fifo_priority() {
            Some(p) => format!("SCHED_FIFO {p}"),
            None => "SCHED_OTHER".to_string(),
        },
        if fifo_priority().is_some() {
            "MBFC_BENCH_FIFO"
        } else {
            "MBFC_BENCH_FIFO=PRIO for SCHED_FIFO"
        },
        load().trim()
    );
    // Per mode: the rounds' results, in round order.
    let mut results: Vec<Vec<ModeResult>> = MODES.iter().map(|_| Vec::new()).collect();
    for round in 0..rounds {
        for k in 0..MODES.len() {
            let m = (round + k) % MODES.len();
            results[m].push(run_mode(MODES[m], round, per_round));
        }
        let p50 = |m: usize| figures(&results[m][round].latency)[0];
        println!(
            "round {}: p50 (µs) {}",
            round + 1,
            (0..MODES.len())
                .map(|m| format!("{} {:.2}", MODES[m], p50(m)))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    println!();
    println!("all rounds merged (µs), and the p50's median [range] over the rounds:");
    println!(
        "{:<32} {:>7} {:>5} {:>8} {:>8} {:>8} {:>9}  {:>22}",
        "transport", "n", "lost", "p50", "p99", "p99.9", "max", "p50 over rounds"
    );
    let row = |name: &str, per_round: &[&Histogram<u64>], lost: u64| {
        let mut all = histogram();
        for h in per_round {
            all.add(*h).expect("the same bounds");
        }
        let f = figures(&all);
        println!(
            "{:<32} {:>7} {:>5} {:>8.2} {:>8.2} {:>8.2} {:>9.2}  {:>22}",
            name,
            all.len(),
            lost,
            f[0],
            f[1],
            f[2],
            f[3],
            cell(median_range(
                per_round.iter().map(|h| figures(h)[0]).collect()
            ))
        );
    };
    for (m, mode) in MODES.iter().enumerate() {
        let latency: Vec<_> = results[m].iter().map(|r| &r.latency).collect();
        row(mode, &latency, results[m].iter().map(|r| r.lost).sum());
        let publish = match *mode {
            "poll" => Some("  publish (loan+write+send)"),
            "unix-poll-connected" => Some("  send (connected socket)"),
            "unix-poll-send-to" => Some("  send_to(path)"),
            _ => None,
        };
        if let Some(name) = publish {
            let publish: Vec<_> = results[m].iter().map(|r| &r.publish).collect();
            row(name, &publish, 0);
        }
    }
    let index = |mode: &str| MODES.iter().position(|m| *m == mode).unwrap();
    // Each ratio within a round (the same minute of the host), then over rounds.
    let ratio = |a: &str, b: &str| {
        let (a, b) = (index(a), index(b));
        cell(median_range(
            (0..rounds)
                .map(|r| figures(&results[a][r].latency)[0] / figures(&results[b][r].latency)[0])
                .collect(),
        ))
    };
    println!();
    println!("ratios of p50, per round, median [range] over the rounds:");
    println!(
        "  iceoryx2 busy-poll / Unix socket busy-poll: {} against the connected socket \
         (the best form; target ≤ 0.6), {} against send_to(path)",
        ratio("poll", "unix-poll-connected"),
        ratio("poll", "unix-poll-send-to")
    );
    println!(
        "  iceoryx2 event wake-up / Unix socket blocking: {} connected, {} send_to(path)",
        ratio("event", "unix-connected"),
        ratio("event", "unix-send-to")
    );
    println!("load at the end {}", load().trim());
}
