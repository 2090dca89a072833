//! One-way latency of a 256-byte message between two processes, in one run:
//! iceoryx2 with the subscriber busy-polling, iceoryx2 with an event wake-up,
//! and a Unix domain datagram socket, busy-polled and blocking. The socket
//! is measured in its best form, connected once (`connect` + `send`, as a
//! user picking a socket would write it), and for reference as
//! `send_to(path)` from an unbound socket, which resolves the path on every
//! send. Also what sending costs the sender: iceoryx2's loan + write + send
//! (what the servo pays every cycle) and the connected socket's `send`.
//!
//! `cargo bench --bench ipc_latency` (MBFC_BENCH_MESSAGES sets the count).
//! Targets on the lab VM: iceoryx2 busy-poll p50 ≤ 0.6× the connected Unix
//! socket's; publish p50 ≤ 2 µs.

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use mbfc_protocol as proto;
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

fn report(name: &str, h: &Histogram<u64>) -> String {
    format!(
        "{name}\t{}\t{:.2}\t{:.2}\t{:.2}\t{:.2}",
        h.len(),
        h.value_at_quantile(0.5) as f64 / 1000.0,
        h.value_at_quantile(0.99) as f64 / 1000.0,
        h.value_at_quantile(0.999) as f64 / 1000.0,
        h.max() as f64 / 1000.0
    )
}

fn pin(cpu: usize) {
    mbfc_rt::setup::pin_current_thread(cpu);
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
    let lost = count.saturating_sub(h.len());
    let lost = if lost > 0 {
        format!("\t(lost {lost})")
    } else {
        String::new()
    };
    println!("{}{lost}", report(mode, &h));
}

fn spin_until(t: u64) {
    while mbfc_rt::now_ns() < t {
        std::hint::spin_loop();
    }
}

fn run_mode(mode: &str, count: u64) -> (String, Option<String>) {
    let domain = format!("bench{}{mode}", std::process::id());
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
                spin_until(next);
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
                spin_until(next);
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
    child.wait().unwrap();
    let publish = match mode {
        "poll" => Some(report("publish (loan+write+send)", &publish)),
        "unix-poll-connected" => Some(report("send (connected socket)", &publish)),
        _ => None,
    };
    (result.trim().to_string(), publish)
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
    let count: u64 = std::env::var("MBFC_BENCH_MESSAGES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50_000);
    println!(
        "one-way latency, 256-byte messages, sender on CPU 0, receiver on CPU 1, {count} messages each (µs)"
    );
    println!("transport\tn\tp50\tp99\tp99.9\tmax");
    let mut p50 = std::collections::HashMap::new();
    for mode in [
        "poll",
        "event",
        "unix-poll-connected",
        "unix-poll-send-to",
        "unix-connected",
        "unix-send-to",
    ] {
        let (line, publish) = run_mode(mode, count);
        println!("{line}");
        if let Some(p) = publish {
            println!("{p}");
        }
        if let Some(v) = line.split('\t').nth(2).and_then(|v| v.parse::<f64>().ok()) {
            p50.insert(mode, v);
        }
    }
    let ratio = |a: &str, b: &str| match (p50.get(a), p50.get(b)) {
        (Some(a), Some(b)) => format!("{:.2}", a / b),
        _ => "-".to_string(),
    };
    println!(
        "iceoryx2 busy-poll p50 / Unix socket busy-poll p50: {} against the connected socket \
         (the best form; target ≤ 0.6), {} against send_to(path)",
        ratio("poll", "unix-poll-connected"),
        ratio("poll", "unix-poll-send-to")
    );
    println!(
        "iceoryx2 event wake-up p50 / Unix socket blocking p50: {} connected, {} send_to(path)",
        ratio("event", "unix-connected"),
        ratio("event", "unix-send-to")
    );
}
