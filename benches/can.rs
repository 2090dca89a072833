//! The CAN path's timing: SYNC → TPDOs in → RPDOs out, the exchange the
//! servo runs every cycle (`CanRobotIo::read` then `write`, no controller in
//! between), at 1 kHz against
//! 1. `mbfc drive-sim` as a separate process on the emulated bus
//!    (cannelloni over UDP on loopback), with the servo's RT settings on
//!    this thread (SCHED_FIFO, pinned, locked) when the OS allows them;
//! 2. the drive-sim in this process (loopback bus, no sockets): the CPU cost
//!    of the CANopen master, PDO codecs and the virtual drives alone;
//!
//! then what `mbfc can-load` reports for the configurations.
//!
//! `cargo bench --bench can` (MBFC_BENCH_SECONDS, default 20).

#[path = "../tests/common/mod.rs"]
mod common;

use common::{scratch_dir, spawn, unique_domain};
use mbfc_config::{Config, Loader};
use mbfc_drive_sim::{DriveSim, DriveSimSettings, LoopbackBus};
use mbfc_io::can::{CanIoOptions, CanRobotIo, Transport};
use mbfc_io::{Actuation, Cycle, RobotIo};
use mbfc_rt::{PeriodicTimer, RtSettings, SchedPolicy};
use mbfc_servo::can_settings;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Samples {
    tpdo_in: Vec<u64>,
    rpdo_out: Vec<u64>,
}

fn pct(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v[i] as f64 / 1000.0
}

fn line(name: &str, v: &mut [u64]) {
    println!(
        "  {name:<28} p50 {:7.1} µs  p99 {:7.1} µs  p99.9 {:7.1} µs  max {:7.1} µs",
        pct(v, 0.5),
        pct(v, 0.99),
        pct(v, 0.999),
        pct(v, 1.0)
    );
}

fn exchange(
    io: &mut CanRobotIo<2, 2>,
    cycles: usize,
    timer: Option<&mut PeriodicTimer>,
) -> Samples {
    let mut s = Samples {
        tpdo_in: Vec::with_capacity(cycles),
        rpdo_out: Vec::with_capacity(cycles),
    };
    let zero = Actuation::zero();
    let mut timer = timer;
    // Without a timer (in-process, as fast as it goes): one nominal period a cycle.
    let period_ns = timer.as_deref().map_or(1_000_000, PeriodicTimer::period_ns);
    for _ in 0..cycles {
        let skipped = timer.as_deref_mut().map_or(0, |t| t.wait().skipped);
        let cycle = Cycle {
            now_ns: mbfc_rt::now_ns(),
            period_ns: (1 + skipped) * period_ns,
        };
        let t0 = Instant::now();
        let r = io.read(&cycle);
        let t1 = Instant::now();
        let _ = io.write(&cycle, &zero);
        let t2 = Instant::now();
        if r.is_ok() {
            s.tpdo_in.push((t1 - t0).as_nanos() as u64);
            s.rpdo_out.push((t2 - t0).as_nanos() as u64);
        }
    }
    s
}

fn report(title: &str, io: &CanRobotIo<2, 2>, s: &mut Samples) {
    let st = io.stats();
    println!("{title}");
    line("SYNC -> all TPDOs in", &mut s.tpdo_in);
    line("SYNC -> TPDOs -> RPDOs out", &mut s.rpdo_out);
    println!(
        "  {} cycles; feedback missing in {} axis-cycles, {} sensor-cycles ({:.2} %); {} late TPDOs; {} faults",
        st.cycles,
        st.stale_axis_cycles,
        st.stale_sensor_cycles,
        100.0 * st.stale_sensor_cycles as f64 / st.cycles.max(1) as f64,
        st.late_tpdos,
        st.faults
    );
}

fn main() {
    let seconds: f64 = std::env::var("MBFC_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20.0);
    let a = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let sets = vec![
        format!("ipc.domain={}", unique_domain("benchcan")),
        format!("can.udp_servo=\"{}\"", a.local_addr().unwrap()),
        format!("can.udp_drive_sim=\"{}\"", b.local_addr().unwrap()),
        // Measure every cycle; no fault stops the run.
        "can.missed_tpdo_limit=1000".to_string(),
    ];
    drop((a, b));
    let config: Config = Loader::new()
        .file("config/can-emulated.toml")
        .overrides(sets.iter().cloned())
        .load()
        .expect("config");
    let cycles = (seconds / config.control.period_s) as usize;

    // 1. Against the drive-sim process.
    let dir = scratch_dir("bench-can");
    let mut args = vec![
        "drive-sim".to_string(),
        "--config".into(),
        "config/can-emulated.toml".into(),
        "--duration".into(),
        format!("{}", seconds + 30.0),
    ];
    for s in &sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut ds = spawn(&argv, &dir.join("drive-sim.log"));
    let start = Instant::now();
    while !ds.log_text().contains("on cannelloni udp") {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{}",
            ds.log_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let rt = RtSettings {
        policy: SchedPolicy::Fifo,
        priority: config.rt.priority,
        cpu: config.rt.rt_cpu(),
        lock_memory: config.rt.lock_memory,
        prefault_stack_kib: config.rt.prefault_stack_kib,
        prefault_heap_kib: config.rt.prefault_heap_kib,
        require: false,
    };
    let bench = std::thread::Builder::new()
        .name("bench-can".into())
        .spawn(move || {
            let mut io = CanRobotIo::open(
                &can_settings::from_config(&config).unwrap(),
                &CanIoOptions::default(),
            )
            .expect("start-up");
            let rep = mbfc_rt::setup::apply_to_current_thread(&rt);
            let mut timer = PeriodicTimer::new(config.control.period_ns());
            // Warm-up, then measure.
            exchange(&mut io, 1000, Some(&mut timer));
            let s = exchange(&mut io, cycles, Some(&mut timer));
            (io, rep.map(|r| r.warnings), s)
        })
        .unwrap();
    let (mut io, warnings, mut s) = bench.join().expect("bench thread");
    let n = s.tpdo_in.len();
    println!(
        "CAN exchange against `mbfc drive-sim` (cannelloni/UDP loopback), {n} cycles at 1 kHz{}",
        match &warnings {
            Ok(w) if w.is_empty() => " (SCHED_FIFO, pinned, locked)".to_string(),
            Ok(w) => format!(" (RT settings refused: {})", w.join("; ")),
            Err(e) => format!(" (RT setup failed: {e})"),
        }
    );
    report("", &io, &mut s);
    io.torque_off();
    drop(io);
    ds.signal(libc::SIGTERM);
    let _ = ds.wait_timeout(Duration::from_secs(5));

    // 2. In-process loopback: the CPU cost of the CAN logic.
    let c = Config::default();
    let sim = Arc::new(Mutex::new(
        DriveSim::new(&DriveSimSettings::from_config(&c).unwrap()).unwrap(),
    ));
    let mut io = CanRobotIo::with_transport(
        &can_settings::from_config(&c).unwrap(),
        Transport::Custom(Box::new(LoopbackBus::new(sim))),
        &CanIoOptions::default(),
    )
    .expect("loopback start-up");
    exchange(&mut io, 1000, None);
    let mut s = exchange(&mut io, 20_000, None);
    println!(
        "CAN exchange over the in-process loopback bus (drive-sim work included), 20000 cycles back to back"
    );
    report("", &io, &mut s);
    drop(io);

    // 3. Bus load.
    for file in [
        "config/sim.toml",
        "config/can-emulated.toml",
        "config/lab-can.toml",
    ] {
        let c = Loader::new().file(file).load().expect(file);
        println!("\n{file}:\n{}", mbfc_drive_sim::can_load_of(&c));
    }
}
