//! One-way latency of a 1 kHz ServoState from one site's iceoryx2 domain to
//! the other's: iceoryx2 → bridge → Zenoh → bridge → iceoryx2, over the
//! shipped transport between two sites on one PC (a Unix socket in the
//! private runtime directory) and over loopback TCP (`allow_insecure`, for
//! comparison), against the floors of a raw echo over each between two
//! processes (half its round trip) and against the iceoryx2-only path;
//! loss, and each bridge's CPU. Both ends are in this process, so one clock
//! times them. A Zenoh echo between two processes with the bridges' own
//! session configuration and publisher QoS (half its round trip) shows what
//! Zenoh itself costs, without iceoryx2 or the bridges.
//!
//! `cargo bench --bench bridge_latency` (MBFC_BENCH_SECONDS sets the
//! length, default 20). Target: added p50 (bridged − iceoryx2 only) within
//! 2× the raw floor's one-way p50, zero loss at 1 kHz on a quiet machine.

use hdrhistogram::Histogram;
use mbfc_protocol as proto;
use mbfc_protocol::ServoState;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

const PERIOD_NS: u64 = 1_000_000;
/// The CPUs of sim.toml's `rt.cpu` and `rt.housekeeping_cpu`: the paced
/// publisher stands in for the servo, the receiver for the master, and the
/// bridges (and the TCP floor's two ends) share the housekeeping CPU, as
/// deployed. A wake-up across CPUs costs this VM tens of µs, so an unpinned
/// run measures mostly where the scheduler put the threads.
const SERVO_CPU: usize = 1;
const HOUSEKEEPING_CPU: usize = 0;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap()
}

fn row(name: &str, h: &Histogram<u64>, sent: u64) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    format!(
        "{name:<50} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7}",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1e3,
        sent.saturating_sub(h.len())
    )
}

/// The `mbfc` binary whose bridges are timed (MBFC_BENCH_MBFC: another
/// build's, to compare two builds interleaved on a noisy machine).
fn mbfc_bin() -> PathBuf {
    std::env::var_os("MBFC_BENCH_MBFC")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_mbfc")))
}

/// CPU time (user + system) of a process so far, s.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name's closing parenthesis; utime, stime are 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (ticks(11) + ticks(12)) / hz
}

/// Publish a ServoState every 1 ms in `domain` (and notify the servo's
/// event, as the servo does) for `seconds`; `received` is polled by the caller.
fn paced_publisher(
    domain: &str,
    seconds: f64,
    sent_at: Arc<Vec<std::sync::atomic::AtomicU64>>,
) -> u64 {
    let cfg = proto::ipc_config(domain).unwrap();
    let node = proto::create_node(&cfg, "bench-servo").unwrap();
    let publisher = proto::open_topic::<ServoState>(&node, &proto::SERVO_STATE)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let notifier = proto::open_servo_event(&node)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    // Where the servo publishes from (rt.cpu).
    mbfc_rt::setup::pin_current_thread(SERVO_CPU);
    let n = (seconds * 1e3) as u64;
    let mut timer = mbfc_rt::PeriodicTimer::new(PERIOD_NS);
    for seq in 1..=n {
        timer.wait();
        let now = mbfc_rt::now_ns();
        sent_at[seq as usize].store(now, Ordering::Relaxed);
        let st = ServoState {
            seq,
            t_ns: now,
            ..ServoState::default()
        };
        publisher.send_copy(st).unwrap();
        notifier.notify().unwrap();
    }
    n
}

/// Receive ServoStates in `domain` on the servo's event until `stop`.
fn receiver(
    domain: String,
    sent_at: Arc<Vec<std::sync::atomic::AtomicU64>>,
    stop: Arc<AtomicBool>,
) -> Histogram<u64> {
    let cfg = proto::ipc_config(&domain).unwrap();
    let node = proto::create_node(&cfg, "bench-rx").unwrap();
    let sub = proto::open_topic::<ServoState>(&node, &proto::SERVO_STATE)
        .unwrap()
        .subscriber_builder()
        .buffer_size(1024)
        .create()
        .unwrap();
    let listener = proto::open_servo_event(&node)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    // Where the master and the bridges run (rt.housekeeping_cpu).
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let mut h = histogram();
    let mut last = 0;
    while !stop.load(Ordering::Relaxed) {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
        while let Ok(Some(s)) = sub.receive() {
            let now = mbfc_rt::now_ns();
            // Judged by what this process sent at that seq (the bridge restamps t_ns).
            // A seq not sent yet is the service's history from an earlier
            // run: it must not raise `last`, or this run's seqs (from 1) are
            // all refused.
            let t = sent_at
                .get(s.seq as usize)
                .map_or(0, |t| t.load(Ordering::Relaxed));
            if s.seq > last && t > 0 {
                last = s.seq;
                h.saturating_record(now.saturating_sub(t));
            }
        }
    }
    h
}

fn path(domain_in: &str, domain_out: &str, seconds: f64) -> (Histogram<u64>, u64) {
    let n = (seconds * 1e3) as usize + 2;
    let sent_at: Arc<Vec<std::sync::atomic::AtomicU64>> = Arc::new(
        (0..n)
            .map(|_| std::sync::atomic::AtomicU64::new(0))
            .collect(),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let rx = {
        let (d, s, st) = (domain_out.to_string(), sent_at.clone(), stop.clone());
        std::thread::spawn(move || receiver(d, s, st))
    };
    std::thread::sleep(Duration::from_millis(300));
    let sent = paced_publisher(domain_in, seconds, sent_at);
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Relaxed);
    (rx.join().unwrap(), sent)
}

/// This bench as the echoing end (`var` says which), once it says it is ready.
fn echo_child(var: &str, value: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .env(var, value)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut ready = [0u8; 1];
    child
        .stdout
        .as_mut()
        .unwrap()
        .read_exact(&mut ready)
        .unwrap();
    child
}

/// A raw stream between this process and its echoing child.
trait Echo: Read + Write {}
impl Echo for TcpStream {}
impl Echo for UnixStream {}

/// The floor: a raw echo (TCP on loopback, or a Unix socket) between this
/// process and a child, paced at 1 kHz with the same bytes as a ServoState
/// on the wire; half the round trip.
fn raw_floor(seconds: f64, unix: bool) -> Histogram<u64> {
    let (var, address) = if unix {
        let path = std::env::temp_dir().join(format!("mbfc-bench-{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&path);
        ("MBFC_BENCH_UNIX_ECHO", path.to_string_lossy().to_string())
    } else {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        ("MBFC_BENCH_TCP_ECHO", port.to_string())
    };
    let mut child = echo_child(var, &address);
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let mut s: Box<dyn Echo> = if unix {
        Box::new(UnixStream::connect(&address).unwrap())
    } else {
        let s = TcpStream::connect(("127.0.0.1", address.parse::<u16>().unwrap())).unwrap();
        s.set_nodelay(true).unwrap();
        Box::new(s)
    };
    let size = proto::wire::encoded_len::<ServoState>(<ServoState as proto::wire::Wire>::TYPE_NAME);
    let mut buf = vec![0u8; size];
    let mut h = histogram();
    let mut timer = mbfc_rt::PeriodicTimer::new(PERIOD_NS);
    for _ in 0..(seconds * 1e3) as u64 {
        timer.wait();
        let t = mbfc_rt::now_ns();
        s.write_all(&buf).unwrap();
        s.read_exact(&mut buf).unwrap();
        h.saturating_record((mbfc_rt::now_ns() - t) / 2);
    }
    drop(s);
    let _ = child.wait();
    if unix {
        let _ = std::fs::remove_file(&address);
    }
    h
}

/// The bridges' Zenoh configuration for one end of a loopback link.
fn zenoh_session(role: &str, endpoint: &str, prefix: &str) -> zenoh::Session {
    let (listen, connect) = if role == "slave" {
        (format!("[\"{endpoint}\"]"), "[]".to_string())
    } else {
        ("[]".to_string(), format!("[\"{endpoint}\"]"))
    };
    let c = mbfc_config::Loader::new()
        .overrides([
            format!("bridge.role=\"{role}\""),
            format!("bridge.listen={listen}"),
            format!("bridge.connect={connect}"),
            format!("bridge.key_prefix=\"{prefix}\""),
            format!("bridge.allow_insecure={}", endpoint.starts_with("tcp/")),
        ])
        .load()
        .unwrap();
    let settings = mbfc_bridge::BridgeSettings::from_config(&c, false).unwrap();
    zenoh::open(mbfc_bridge::zenoh_config(&settings).unwrap())
        .wait()
        .unwrap()
}

/// Zenoh alone: an echo between this process and a child, both on the
/// housekeeping CPU, paced at 1 kHz with a ServoState's bytes; the reply is
/// taken from the subscriber's callback as the bridge takes it; half the
/// round trip.
fn zenoh_floor(seconds: f64, endpoint: &str, prefix: &str) -> Histogram<u64> {
    let mut child = echo_child("MBFC_BENCH_ZENOH_ECHO", &format!("{endpoint} {prefix}"));
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let session = zenoh_session("master", endpoint, prefix);
    let (tx, rx) = std::sync::mpsc::sync_channel::<u64>(16);
    let _pong = session
        .declare_subscriber(format!("{prefix}/pong"))
        .callback(move |_| {
            let _ = tx.try_send(mbfc_rt::now_ns());
        })
        .wait()
        .unwrap();
    let ping = mbfc_bridge::realtime_publisher(&session, format!("{prefix}/ping")).unwrap();
    let size = proto::wire::encoded_len::<ServoState>(<ServoState as proto::wire::Wire>::TYPE_NAME);
    let payload = vec![0u8; size];
    // Until the link is up, pings go nowhere.
    let up = Instant::now();
    while up.elapsed() < Duration::from_secs(10) {
        ping.put(payload.clone()).wait().unwrap();
        if rx.recv_timeout(Duration::from_millis(10)).is_ok() {
            break;
        }
    }
    while rx.try_recv().is_ok() {}
    let mut h = histogram();
    let mut timer = mbfc_rt::PeriodicTimer::new(PERIOD_NS);
    for _ in 0..(seconds * 1e3) as u64 {
        timer.wait();
        let t = mbfc_rt::now_ns();
        ping.put(payload.clone()).wait().unwrap();
        if let Ok(back) = rx.recv_timeout(Duration::from_millis(20)) {
            h.saturating_record((back - t) / 2);
        }
    }
    drop(ping);
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    h
}

fn zenoh_echo_server(args: &str) {
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let (endpoint, prefix) = args.split_once(' ').unwrap();
    let session = zenoh_session("slave", endpoint, prefix);
    let pong = mbfc_bridge::realtime_publisher(&session, format!("{prefix}/pong")).unwrap();
    let _ping = session
        .declare_subscriber(format!("{prefix}/ping"))
        .callback(move |sample| {
            let _ = pong.put(sample.payload().to_bytes().into_owned()).wait();
        })
        .wait()
        .unwrap();
    print!("r");
    std::io::stdout().flush().unwrap();
    // Until the parent's SIGTERM.
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

fn echo_server(mut s: impl Read + Write) {
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => s.write_all(&buf[..n]).unwrap(),
        }
    }
}

fn tcp_echo_server(port: u16) {
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let l = TcpListener::bind(("127.0.0.1", port)).unwrap();
    print!("r");
    std::io::stdout().flush().unwrap();
    let (s, _) = l.accept().unwrap();
    s.set_nodelay(true).unwrap();
    echo_server(s);
}

fn unix_echo_server(path: &str) {
    mbfc_rt::setup::pin_current_thread(HOUSEKEEPING_CPU);
    let l = UnixListener::bind(path).unwrap();
    print!("r");
    std::io::stdout().flush().unwrap();
    let (s, _) = l.accept().unwrap();
    echo_server(s);
}

fn bridge(role: &str, domain: &str, endpoint: &str, prefix: &str, log: &str) -> Child {
    let (listen, connect) = if role == "slave" {
        (format!("[\"{endpoint}\"]"), "[]".to_string())
    } else {
        ("[]".to_string(), format!("[\"{endpoint}\"]"))
    };
    // Extra settings for both bridges, to compare configurations:
    // MBFC_BENCH_BRIDGE_SET="bridge.x=1;rt.soft_priority=5".
    let extra: Vec<String> = std::env::var("MBFC_BENCH_BRIDGE_SET")
        .unwrap_or_default()
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .flat_map(|s| ["--set".to_string(), s.trim().to_string()])
        .collect();
    Command::new(mbfc_bin())
        .args([
            "bridge",
            "--set",
            &format!("ipc.domain={domain}"),
            "--set",
            &format!("bridge.role=\"{role}\""),
            "--set",
            &format!("bridge.listen={listen}"),
            "--set",
            &format!("bridge.connect={connect}"),
            "--set",
            &format!("bridge.key_prefix=\"{prefix}\""),
            "--set",
            &format!("bridge.allow_insecure={}", endpoint.starts_with("tcp/")),
        ])
        .args(extra)
        .stdout(std::fs::File::create(log).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

/// The bridged path over one transport: both bridges started on it, timed,
/// stopped; the latency and each bridge's CPU share of one core.
fn bridged(
    endpoint: &str,
    (a, b): (&str, &str),
    prefix: &str,
    seconds: f64,
) -> (Histogram<u64>, u64, f64, f64) {
    let pid = std::process::id();
    let log = |n: &str| {
        std::env::temp_dir()
            .join(format!("mbfc-bench-bridge-{pid}-{n}.log"))
            .to_string_lossy()
            .to_string()
    };
    let mut slave = bridge("slave", a, endpoint, prefix, &log("slave"));
    let mut master = bridge("master", b, endpoint, prefix, &log("master"));
    // Let them connect (the master's bridge retries until the slave's listens).
    std::thread::sleep(Duration::from_secs(2));
    let cpu0 = (cpu_seconds(slave.id()), cpu_seconds(master.id()));
    let t0 = Instant::now();
    let (h, sent) = path(a, b, seconds);
    let wall = t0.elapsed().as_secs_f64();
    let cpu1 = (cpu_seconds(slave.id()), cpu_seconds(master.id()));
    for c in [&mut slave, &mut master] {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        let _ = c.wait();
    }
    (
        h,
        sent,
        100.0 * (cpu1.0 - cpu0.0) / wall,
        100.0 * (cpu1.1 - cpu0.1) / wall,
    )
}

fn main() {
    if let Ok(port) = std::env::var("MBFC_BENCH_TCP_ECHO") {
        tcp_echo_server(port.parse().unwrap());
        return;
    }
    if let Ok(path) = std::env::var("MBFC_BENCH_UNIX_ECHO") {
        unix_echo_server(&path);
        return;
    }
    if let Ok(args) = std::env::var("MBFC_BENCH_ZENOH_ECHO") {
        zenoh_echo_server(&args);
        return;
    }
    let seconds: f64 = std::env::var("MBFC_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20.0);
    let pid = std::process::id();
    // The iceoryx2-only row has a domain of its own: in the slave site's
    // domain the bridges would carry it too (loading the baseline, and
    // leaving its last state as the master domain's history).
    let local_domain = format!("bb{pid}l");
    let free_port = || {
        TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let prefix = format!("mbfc/bench{pid}");
    println!(
        "one-way latency at 1 kHz, ServoState ({} B on the wire), {seconds} s each, µs",
        proto::wire::encoded_len::<ServoState>(<ServoState as proto::wire::Wire>::TYPE_NAME)
    );
    println!(
        "{:<50} {:>7} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "path", "n", "p50", "p99", "p99.9", "max", "lost"
    );
    let (local, sent_local) = path(&local_domain, &local_domain, seconds);
    println!(
        "{}",
        row("iceoryx2 only (event wake-up)", &local, sent_local)
    );
    let transports = [
        (
            "Unix socket (shipped)",
            format!("unixsock-stream/bench-{pid}.sock"),
            true,
        ),
        (
            "TCP loopback (allow_insecure)",
            format!("tcp/127.0.0.1:{}", free_port()),
            false,
        ),
    ];
    let local50 = local.value_at_quantile(0.5) as f64;
    for (k, (name, endpoint, unix)) in transports.iter().enumerate() {
        let domains = (format!("bb{pid}s{k}"), format!("bb{pid}m{k}"));
        let (h, sent, cpu_slave, cpu_master) = bridged(
            endpoint,
            (&domains.0, &domains.1),
            &format!("{prefix}/{k}"),
            seconds,
        );
        println!("{}", row(&format!("bridged, {name}"), &h, sent));
        let floor = raw_floor(seconds, *unix);
        let kind = if *unix { "Unix socket" } else { "TCP" };
        println!(
            "{}",
            row(
                &format!("raw {kind} echo, half the round trip"),
                &floor,
                (seconds * 1e3) as u64
            )
        );
        let zenoh_endpoint = if *unix {
            format!("unixsock-stream/bench-{pid}-echo.sock")
        } else {
            format!("tcp/127.0.0.1:{}", free_port())
        };
        let zenoh_alone = zenoh_floor(seconds, &zenoh_endpoint, &format!("{prefix}/echo{k}"));
        println!(
            "{}",
            row(
                &format!("Zenoh echo alone over {kind}, half the round trip"),
                &zenoh_alone,
                (seconds * 1e3) as u64
            )
        );
        let added = h.value_at_quantile(0.5) as f64 - local50;
        let floor50 = floor.value_at_quantile(0.5) as f64;
        println!(
            "  {name}: added p50 {:.1} µs = {:.2} × the raw {kind} floor's p50 ({:.1} µs), \
             target ≤ 2 ×; Zenoh alone {:.2} ×; bridge CPU slave site {cpu_slave:.1} %, \
             master site {cpu_master:.1} % of one core",
            added / 1e3,
            added / floor50,
            floor50 / 1e3,
            zenoh_alone.value_at_quantile(0.5) as f64 / floor50,
        );
    }
}
