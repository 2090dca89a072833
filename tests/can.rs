//! The servo's robot through CANopen drives, as real processes: `mbfc servo`
//! with `config/can-emulated.toml` (servo.backend = "can") against
//! `mbfc drive-sim` on the emulated bus (cannelloni over UDP on loopback),
//! this test standing in for supervisor and master; and the lab config on a
//! kernel without AF_CAN.
//!
//! No timing assertions (the VM is noisy; timeouts are generous): logic,
//! order, counts. The tests of this file run one at a time: each has a
//! SCHED_FIFO servo and a drive-sim on the 2-core VM.

mod common;

use common::harness::Harness;
use common::{scratch_dir, spawn, unique_domain};
use mbfc_config::{Config, ControllerKind, Loader};
use mbfc_control::PositionCoupling;
use mbfc_control::Vector2;
use mbfc_protocol::{ModeRequest, ServoMode, ServoState, fault};
use mbfc_scenario::{PaperProfile, TraceSample, TrackingFigures, WallGeometry};
use mbfc_system::Proc;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const CONFIG: &str = "config/can-emulated.toml";

/// One emulated bus: its own iceoryx2 domain and its own UDP ports.
struct Bus {
    sets: Vec<String>,
    dir: PathBuf,
}

impl Bus {
    fn new(tag: &str, extra: &[&str]) -> Bus {
        // Two ports the kernel hands out, released again for the processes.
        let a = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut sets = vec![
            format!("ipc.domain={}", unique_domain(tag)),
            format!("can.udp_servo=\"{}\"", a.local_addr().unwrap()),
            format!("can.udp_drive_sim=\"{}\"", b.local_addr().unwrap()),
        ];
        sets.extend(extra.iter().map(|s| s.to_string()));
        Bus {
            sets,
            dir: scratch_dir(&format!("can-{tag}")),
        }
    }

    fn args(&self, cmd: &str, extra: &[&str]) -> Vec<String> {
        let mut v = vec![cmd.to_string(), "--config".into(), CONFIG.into()];
        for s in &self.sets {
            v.push("--set".into());
            v.push(s.clone());
        }
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    }

    fn domain(&self) -> String {
        self.sets[0].trim_start_matches("ipc.domain=").to_string()
    }

    /// `mbfc drive-sim`, once its endpoint is bound.
    fn drive_sim(&self) -> Proc {
        let args = self.args("drive-sim", &["--duration", "60"]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let p = spawn(&args, &self.dir.join("drive-sim.log"));
        let start = Instant::now();
        while !p.log_text().contains("on cannelloni udp") {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "drive-sim did not start:\n{}",
                p.log_text()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        p
    }

    /// `mbfc servo` with the CAN backend; returns the timing JSON's path.
    fn servo(&self, extra: &[&str]) -> (Proc, PathBuf) {
        let timing = self.dir.join("timing.json");
        let t = timing.to_string_lossy().to_string();
        let mut e = vec!["--timing-json", t.as_str()];
        e.extend(extra);
        let args = self.args("servo", &e);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        (spawn(&args, &self.dir.join("servo.log")), timing)
    }
}

fn wait_for_states(h: &mut Harness, servo: &Proc) -> Vec<ServoState> {
    let start = Instant::now();
    loop {
        h.heartbeat();
        h.force(0.0, 0.0);
        let s = h.states();
        if !s.is_empty() {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "servo never published:\n{}",
            servo.log_text()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Beats, commands `fd` and collects states until `until` holds for a state
/// (or `max` passes: then it panics with the logs).
fn run_until(
    h: &mut Harness,
    fd: [f64; 2],
    max: Duration,
    procs: &[&Proc],
    mut until: impl FnMut(&ServoState) -> bool,
) -> Vec<ServoState> {
    let start = Instant::now();
    let mut out = Vec::new();
    loop {
        h.heartbeat();
        h.force(fd[0], fd[1]);
        for s in h.states() {
            let done = until(&s);
            out.push(s);
            if done {
                return out;
            }
        }
        if start.elapsed() > max {
            let logs: Vec<String> = procs.iter().map(|p| p.log_text()).collect();
            panic!(
                "condition not reached in {max:?}; last state {:?}\n{}",
                out.last(),
                logs.join("\n----\n")
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn run_for(h: &mut Harness, fd: [f64; 2], ms: u64) -> Vec<ServoState> {
    h.run_for(ms, |h, _| {
        h.heartbeat();
        h.force(fd[0], fd[1]);
    })
}

/// Enable and wait for Enabled, then command `fd` for 500 ms: every state
/// Enabled, and the arm moved more than 1 mm in -x.
fn enable_and_move(h: &mut Harness, fd: [f64; 2], procs: &[&Proc], what: &str) {
    h.request(ModeRequest::Enable, 0);
    let on = run_until(h, fd, Duration::from_secs(10), procs, enabled);
    let x0 = on.last().unwrap().x;
    let moving = run_for(h, fd, 500);
    assert!(
        moving.iter().all(enabled),
        "{:?}",
        moving.iter().find(|s| !enabled(s))
    );
    let x1 = moving.last().unwrap().x;
    assert!(x0[0] - x1[0] > 1e-3, "{what}: {x0:?} -> {x1:?}");
}

fn timing_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("timing JSON parses")
}

fn enabled(s: &ServoState) -> bool {
    s.mode == ServoMode::Enabled as u8
}

fn standby_clean(s: &ServoState) -> bool {
    s.mode == ServoMode::Standby as u8 && s.faults == 0
}

fn stopped(s: &ServoState) -> bool {
    s.mode == ServoMode::Fault as u8 || s.mode == ServoMode::SafeStop as u8
}

fn stop(p: &mut Proc) -> String {
    p.signal(libc::SIGTERM);
    let status = p
        .wait_timeout(Duration::from_secs(10))
        .expect("exits on SIGTERM");
    let log = p.log_text();
    assert!(status.success(), "{status:?}:\n{log}");
    log
}

// ---- the lab configuration on this kernel ------------------------------

#[test]
fn lab_config_fails_at_once_naming_af_can_and_the_interface() {
    let _g = serial();
    let c = Loader::new()
        .file("config/lab-can.toml")
        .load()
        .expect("lab config loads");
    assert_eq!(c.can.interface, "can0");
    for cmd in ["servo", "run"] {
        let dir = scratch_dir(&format!("can-lab-{cmd}"));
        let domain = format!("ipc.domain={}", unique_domain("lab"));
        let out_dir = format!("run.out_dir=\"{}\"", dir.display());
        let mut args = vec![cmd, "--config", "config/lab-can.toml", "--set", &domain];
        if cmd == "run" {
            args.extend(["--set", &out_dir]);
        }
        let mut p = spawn(&args, &dir.join("out.log"));
        let start = Instant::now();
        let status = p.wait_timeout(Duration::from_secs(15)).unwrap_or_else(|| {
            panic!(
                "mbfc {cmd} with the lab config did not exit:\n{}",
                p.log_text()
            )
        });
        let log = p.log_text();
        eprintln!(
            "mbfc {cmd} --config config/lab-can.toml: {status:?} after {:?}",
            start.elapsed()
        );
        assert!(!status.success(), "mbfc {cmd}: {status:?}\n{log}");
        assert!(
            log.contains("SocketCAN unavailable") && log.contains("AF_CAN") && log.contains("can0"),
            "mbfc {cmd}: {log}"
        );
    }
}

#[test]
fn a_drive_of_another_vendor_is_refused_at_start_up_and_never_enabled() {
    let _g = serial();
    // The drive-sim's drives report vendor 0x1234; the servo expects the
    // configured one.
    let bus = Bus::new("wrong-vendor", &[]);
    let sim_args = bus.args(
        "drive-sim",
        &[
            "--duration",
            "30",
            "--set",
            "can.identity.drives.vendor_id=0x1234",
        ],
    );
    let sim_args: Vec<&str> = sim_args.iter().map(String::as_str).collect();
    let mut sim = spawn(&sim_args, &bus.dir.join("drive-sim.log"));
    let start = Instant::now();
    while !sim.log_text().contains("on cannelloni udp") {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{}",
            sim.log_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let (mut servo, _) = bus.servo(&[]);
    let status = servo
        .wait_timeout(Duration::from_secs(20))
        .unwrap_or_else(|| panic!("the servo did not give up:\n{}", servo.log_text()));
    let log = servo.log_text();
    assert!(!status.success(), "{log}");
    assert!(log.contains("node 1: wrong device: vendor-ID"), "{log}");
    assert!(
        log.contains("0x00001234") && log.contains("0x4d424643"),
        "{log}"
    );
    // Asked who it is, and nothing else: no NMT start, no enable.
    let drive_log = stop(&mut sim);
    assert!(drive_log.contains("0 SYNCs"), "{drive_log}");
}

#[test]
fn can_scan_lists_every_node_with_state_identity_and_name() {
    let _g = serial();
    let bus = Bus::new("scan", &[]);
    let mut sim = bus.drive_sim();
    let args = bus.args("can-scan", &[]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = common::run_mbfc(&args);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{table}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{table}");
    let rows: Vec<&str> = table
        .lines()
        .filter(|l| l.contains("pre-operational"))
        .collect();
    assert_eq!(rows.len(), 3, "{table}");
    assert!(
        rows[0].trim_start().starts_with("1 ") && rows[0].contains("CiA 402"),
        "{table}"
    );
    assert!(
        rows[2].trim_start().starts_with("16 ") && rows[2].contains("CiA 404"),
        "{table}"
    );
    assert!(
        rows[1].contains("0x4d424643") && rows[1].contains("0x00000002"),
        "{table}"
    );
    assert!(rows[2].contains("mbfc virtual force sensor"), "{table}");
    assert!(table.contains("3 node(s)"), "{table}");
    stop(&mut sim);
}

#[test]
fn the_can_configs_load_and_the_bus_load_fits() {
    for (file, transport) in [
        ("config/can-emulated.toml", mbfc_config::CanTransport::Udp),
        ("config/lab-can.toml", mbfc_config::CanTransport::Socketcan),
    ] {
        let c: Config = Loader::new().file(file).load().expect(file);
        assert_eq!(c.servo.backend, mbfc_config::Backend::Can, "{file}");
        assert_eq!(c.can.transport, transport, "{file}");
        assert_eq!(
            c.can.start_drive_sim,
            transport == mbfc_config::CanTransport::Udp
        );
        let out = common::run_mbfc(&["can-load", "--config", file, "--json"]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(j["axes"], 2, "{j}");
        assert_eq!(j["fits"], true, "{j}");
        let total: f64 = j["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["bits_per_cycle"].as_f64().unwrap())
            .sum();
        assert!((total - j["bits_per_cycle"].as_f64().unwrap()).abs() < 1e-6);
    }
    // At 500 kbit/s two axes and the sensor do not fit: exit status 1.
    let out = common::run_mbfc(&[
        "can-load",
        "--config",
        "config/can-emulated.toml",
        "--set",
        "can.bitrate=500000",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("does NOT fit"));
}

// ---- enable → run → fault → reset → enable -----------------------------

#[test]
fn enable_run_emcy_fault_reset_and_enable_again_over_the_emulated_bus() {
    let _g = serial();
    let bus = Bus::new(
        "cycle",
        &[
            "wall.enabled=false",
            "can.drive_sim_faults.emcy_s=1.0",
            "can.drive_sim_faults.emcy_node=1",
            "can.drive_sim_faults.emcy_code=8976",
        ],
    );
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let (mut servo, _) = bus.servo(&["--duration", "30"]);
    let first = wait_for_states(&mut h, &servo);
    assert_eq!(first[0].mode, ServoMode::Standby as u8);
    assert_ne!(first[0].flags & mbfc_protocol::flag::SIMULATED, 0);

    // Enable; a force moves the arm: torques reach the plant through the drives.
    h.request(ModeRequest::Enable, 0);
    let run = run_until(
        &mut h,
        [-1.0, 0.0],
        Duration::from_secs(10),
        &[&servo, &ds],
        enabled,
    );
    let x0 = run.last().unwrap().x;
    let moving = run_for(&mut h, [-1.0, 0.0], 500);
    let x1 = moving.last().expect("states").x;
    assert!(moving.iter().all(enabled), "a fault before the EMCY");
    assert!(
        x0[0] - x1[0] > 1e-3,
        "the arm moves in -x: {x0:?} -> {x1:?}"
    );

    // The EMCY (1 s after the first torque): fault, safe stop.
    let to_fault = run_until(
        &mut h,
        [-1.0, 0.0],
        Duration::from_secs(10),
        &[&servo, &ds],
        stopped,
    );
    let f = *to_fault.last().unwrap();
    assert_eq!(f.mode, ServoMode::Fault as u8);
    assert_ne!(
        f.faults & fault::IO_DRIVE_FAULT,
        0,
        "faults {:#x}",
        f.faults
    );
    let after = run_for(&mut h, [-1.0, 0.0], 800);
    assert!(after.iter().all(|s| !enabled(s)), "a fault is latched");
    assert!(
        after.iter().all(|s| s.fd == [0.0; 3]),
        "Fd is zero in a safe stop"
    );
    let late: Vec<_> = after
        .iter()
        .filter(|s| s.t_ns > f.t_ns + 450_000_000)
        .collect();
    assert!(!late.is_empty());
    assert!(
        late.iter()
            .all(|s| s.tau == [0.0; mbfc_protocol::MAX_JOINTS]),
        "torque off after the damping phase"
    );
    assert!(
        ds.log_text().contains("node 1 sends EMCY 0x2310"),
        "{}",
        ds.log_text()
    );

    // Reset: Standby without faults; enable again: the arm moves again.
    h.request(ModeRequest::ResetFault, 0);
    let standby = run_until(
        &mut h,
        [0.0, 0.0],
        Duration::from_secs(10),
        &[&servo, &ds],
        |s| s.mode == ServoMode::Standby as u8,
    );
    assert_eq!(standby.last().unwrap().faults, 0);
    let settle = run_for(&mut h, [0.0, 0.0], 600);
    assert!(settle.iter().all(standby_clean));
    enable_and_move(&mut h, [-1.0, 0.0], &[&servo, &ds], "the arm moves again");

    let log = stop(&mut servo);
    assert!(
        log.contains("EMCY 0x2310") || log.contains("code 0x2310"),
        "{log}"
    );
    stop(&mut ds);
}

// ---- faults, each a safe stop ------------------------------------------

/// A fault injected by the drive-sim 1 s after the first torque ends in a
/// safe stop: the fault bit, never Enabled again, Fd zero, damping, then
/// zero torque.
fn safe_stop_case(tag: &str, fault_sets: &[&str], bit: u32) -> ServoState {
    let _g = serial();
    let mut sets = vec!["wall.enabled=false"];
    sets.extend(fault_sets);
    let bus = Bus::new(tag, &sets);
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let (mut servo, _) = bus.servo(&["--duration", "30"]);
    wait_for_states(&mut h, &servo);
    h.request(ModeRequest::Enable, 0);
    // Half a newton: in free motion, far from the wall, for the whole test.
    let fd = [-0.5, 0.0];
    let to_enabled = run_until(&mut h, fd, Duration::from_secs(10), &[&servo, &ds], enabled);
    let before = run_until(&mut h, fd, Duration::from_secs(15), &[&servo, &ds], stopped);
    let f = *before.last().unwrap();
    assert!(
        before[..before.len() - 1].iter().all(enabled),
        "{tag}: left Enabled early"
    );
    assert!(
        to_enabled.len() + before.len() > 500,
        "{tag}: the fault came too soon"
    );
    assert_ne!(f.faults & bit, 0, "{tag}: faults {:#x}", f.faults);
    assert_eq!(f.fd, [0.0; 3]);
    let after = run_for(&mut h, fd, 900);
    assert!(after.iter().all(|s| !enabled(s)), "{tag}: enabled again");
    assert!(after.iter().all(|s| s.faults & bit != 0));
    let damping = after
        .iter()
        .filter(|s| s.t_ns < f.t_ns + 250_000_000)
        .any(|s| s.tau.iter().any(|t| *t != 0.0));
    assert!(damping, "{tag}: no damping torque in the safe stop");
    let late: Vec<_> = after
        .iter()
        .filter(|s| s.t_ns > f.t_ns + 450_000_000)
        .collect();
    assert!(!late.is_empty());
    assert!(
        late.iter()
            .all(|s| s.tau == [0.0; mbfc_protocol::MAX_JOINTS]),
        "{tag}: torque not off"
    );
    let log = stop(&mut servo);
    eprintln!(
        "{tag}: faults {:#x}; {}",
        f.faults,
        log.lines()
            .filter(|l| l.contains("CAN"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let dsl = stop(&mut ds);
    assert!(
        dsl.contains("faults injected") && !dsl.contains("0 faults injected"),
        "{dsl}"
    );
    f
}

#[test]
fn missed_tpdos_safe_stop() {
    let f = safe_stop_case(
        "missed",
        &[
            "can.drive_sim_faults.drop_tpdos_s=1.0",
            "can.drive_sim_faults.drop_tpdos_node=2",
            "can.drive_sim_faults.drop_tpdos_cycles=500",
        ],
        fault::IO_MISSED_FEEDBACK,
    );
    assert_eq!(f.mode, ServoMode::Fault as u8);
}

#[test]
fn force_sensor_emcy_safe_stop() {
    let f = safe_stop_case(
        "emcy",
        &[
            "can.drive_sim_faults.emcy_s=1.0",
            "can.drive_sim_faults.emcy_node=16",
            "can.drive_sim_faults.emcy_code=20480",
        ],
        fault::IO_DRIVE_FAULT,
    );
    assert_eq!(f.mode, ServoMode::Fault as u8);
}

#[test]
fn heartbeat_loss_safe_stop() {
    safe_stop_case(
        "heartbeat",
        &[
            "can.drive_sim_faults.heartbeat_stop_s=1.0",
            "can.drive_sim_faults.heartbeat_stop_node=2",
        ],
        fault::IO_HEARTBEAT,
    );
}

#[test]
fn bus_off_safe_stop() {
    safe_stop_case(
        "busoff",
        &["can.drive_sim_faults.bus_off_s=1.0"],
        fault::IO_BUS,
    );
}

// ---- real-time hygiene -------------------------------------------------

#[test]
fn rt_thread_allocates_nothing_over_can_and_the_trace_records_the_bus() {
    let _g = serial();
    let bus = Bus::new("alloc", &[]);
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let trace = bus.dir.join("bus.log");
    let t = trace.to_string_lossy().to_string();
    let (mut servo, timing) = bus.servo(&["--duration", "5", "--can-trace", &t]);
    wait_for_states(&mut h, &servo);
    h.request(ModeRequest::Enable, 0);
    let states = h.run_for(3500, |h, k| {
        h.heartbeat();
        h.force(
            -(k as f64 / 300.0).sin().abs(),
            0.3 * (k as f64 / 200.0).cos(),
        );
    });
    assert!(states.iter().any(enabled));
    let status = servo
        .wait_timeout(Duration::from_secs(20))
        .expect("servo exits");
    assert!(status.success(), "{}", servo.log_text());
    let j = timing_json(&timing);
    assert!(j["cycles"].as_u64().unwrap() > 3000, "{j}");
    assert_eq!(
        j["allocations_after_start"], 0,
        "system allocations in the RT thread: {j}"
    );
    assert_eq!(
        j["minor_faults_after_start"], 0,
        "page faults in the RT thread: {j}"
    );
    // The trace: candump -L lines, SYNC every cycle, the nodes' TPDOs and RPDOs.
    let text = std::fs::read_to_string(&trace).unwrap();
    let ids: Vec<&str> = text
        .lines()
        .map(|l| {
            let mut p = l.split_whitespace();
            let (ts, iface, frame) = (p.next().unwrap(), p.next().unwrap(), p.next().unwrap());
            assert!(
                ts.starts_with('(') && ts.ends_with(')') && iface == "vcan0",
                "{l}"
            );
            frame.split('#').next().unwrap()
        })
        .collect();
    let count = |id: &str| ids.iter().filter(|i| **i == id).count() as u64;
    let cycles = j["cycles"].as_u64().unwrap();
    assert!(
        count("080") >= cycles,
        "a SYNC per cycle: {} < {cycles}",
        count("080")
    );
    for id in ["181", "182", "190", "201", "202"] {
        assert!(count(id) > cycles / 2, "{id}: {}", count(id));
    }
    assert!(count("601") > 20, "start-up SDOs to node 1");
    let log = servo.log_text();
    assert!(log.contains("0 dropped"), "{log}");
    stop(&mut ds);
}

// ---- the paper's telerobotic figures through the bus -------------------

fn telerobotic_over_can(kind: ControllerKind) -> TrackingFigures {
    let _g = serial();
    let c: Config = Loader::new().file(CONFIG).load().unwrap();
    let ctl = format!("control.controller=\"{}\"", kind.name());
    let bus = Bus::new(kind.name(), &[&ctl]);
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let (mut servo, timing) = bus.servo(&["--duration", "40"]);
    wait_for_states(&mut h, &servo);
    run_for(&mut h, [0.0, 0.0], 300);
    let profile = PaperProfile::from_config(&c, Vector2::from(c.telerobotic.start));
    let coupling = PositionCoupling {
        kp: c.teleop.kp,
        kd: c.teleop.kd,
    };
    h.request(ModeRequest::Enable, 0);
    let mut t0: Option<u64> = None;
    let mut states: Vec<ServoState> = Vec::new();
    let start = Instant::now();
    loop {
        h.heartbeat();
        let new = h.states();
        states.extend(new.iter().copied());
        if t0.is_none() {
            t0 = states.iter().find(|s| enabled(s)).map(|s| s.t_ns);
        }
        // The master: the paper's profile, coupled to the newest state.
        let fd = match (t0, states.last()) {
            (Some(t0), Some(s)) if enabled(s) => {
                let t = s.t_ns.saturating_sub(t0) as f64 * 1e-9;
                let (xm, vm) = profile.at(t);
                coupling.force(
                    &xm,
                    &vm,
                    &Vector2::new(s.x[0], s.x[1]),
                    &Vector2::new(s.xd[0], s.xd[1]),
                )
            }
            _ => Vector2::zeros(),
        };
        h.force(fd[0], fd[1]);
        if let (Some(t0), Some(s)) = (t0, states.last())
            && s.t_ns >= t0 + (c.telerobotic.duration_s * 1e9) as u64
        {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "run did not finish"
        );
        if let Some(s) = states.last() {
            assert!(
                t0.is_none() || enabled(s),
                "{}: left Enabled (faults {:#x}):\n{}",
                kind.name(),
                s.faults,
                servo.log_text()
            );
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let t0 = t0.unwrap();
    let run: Vec<&ServoState> = states.iter().filter(|s| s.t_ns >= t0).collect();
    let gaps = run.windows(2).filter(|w| w[1].seq != w[0].seq + 1).count();
    assert_eq!(gaps, 0, "the harness missed states");
    let samples: Vec<TraceSample> = run
        .iter()
        .map(|s| TraceSample {
            t: (s.t_ns - t0) as f64 * 1e-9,
            x: s.x,
            xd: s.xd,
            fd: s.fd,
            fe: s.fe,
            energy_j: f64::NAN,
            port_work_j: f64::NAN,
        })
        .collect();
    let f = TrackingFigures::compute(kind.name(), &samples, &WallGeometry::from_config(&c), None);
    let log = stop(&mut servo);
    stop(&mut ds);
    let j = timing_json(&timing);
    // Where the largest |Fd| before impact came from (not a band; for the report).
    let peak = samples
        .iter()
        .filter(|s| s.t < f.impact_time_s.unwrap())
        .max_by(|a, b| a.fd[0].abs().total_cmp(&b.fd[0].abs()));
    eprintln!(
        "{}: {f:?}\n  peak Fd before impact at {:?}; commands stale {}, skipped {}\n  {}\n  allocations after start {}",
        kind.name(),
        peak.map(|s| (s.t, s.fd)),
        j["commands_stale"],
        j["commands_skipped"],
        log.lines()
            .filter(|l| l.contains("CAN:") || l.contains("lateness"))
            .collect::<Vec<_>>()
            .join("\n  "),
        j["allocations_after_start"]
    );
    assert_eq!(j["allocations_after_start"], 0, "{j}");
    f
}

#[test]
fn matched_model_accept_bands_over_the_emulated_bus() {
    let f = telerobotic_over_can(ControllerKind::Matched);
    assert!(
        (40.0..=90.0).contains(&f.impact_peak_n.unwrap()),
        "impact peak {f:?}"
    );
    assert!(
        (6.0..=7.0).contains(&f.fd_steady_n.unwrap()),
        "steady Fd {f:?}"
    );
    assert!(
        f.steady_error_pct.unwrap().abs() < 2.0,
        "steady error {f:?}"
    );
    assert!(f.fd_free_motion_n.unwrap() < 0.3, "Fd in free motion {f:?}");
    // Offline 0.81 N. A joint velocity differenced across a TPDO that
    // answered an older SYNC showed here as a 43 N spike.
    assert!(
        f.fd_peak_accel_n.unwrap() < 2.0,
        "Fd peak before impact {f:?}"
    );
}

#[test]
fn point_mass_model_accept_bands_over_the_emulated_bus() {
    let f = telerobotic_over_can(ControllerKind::PointMass);
    assert!(
        (40.0..=90.0).contains(&f.impact_peak_n.unwrap()),
        "impact peak {f:?}"
    );
    assert!(
        (6.0..=7.0).contains(&f.fd_steady_n.unwrap()),
        "steady Fd {f:?}"
    );
    assert!(
        f.steady_error_pct.unwrap().abs() < 2.0,
        "steady error {f:?}"
    );
    assert!(f.fd_free_motion_n.unwrap() < 0.5, "Fd in free motion {f:?}");
    // Offline 3.11 N (the largest of the four controllers, as in the paper).
    assert!(
        f.fd_peak_accel_n.unwrap() < 5.0,
        "Fd peak before impact {f:?}"
    );
}

// ---- a drive that reboots ----------------------------------------------

#[test]
fn a_rebooted_drive_is_configured_again_and_enables_after_a_reset() {
    let _g = serial();
    let bus = Bus::new(
        "reboot",
        &[
            "wall.enabled=false",
            "can.drive_sim_faults.reboot_s=1.0",
            "can.drive_sim_faults.reboot_node=2",
        ],
    );
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let (mut servo, _) = bus.servo(&["--duration", "30"]);
    wait_for_states(&mut h, &servo);
    h.request(ModeRequest::Enable, 0);
    let fd = [-0.5, 0.0];
    run_until(&mut h, fd, Duration::from_secs(10), &[&servo, &ds], enabled);
    // The reboot (1 s after the first torque): a fault, then a safe stop.
    let to_fault = run_until(&mut h, fd, Duration::from_secs(10), &[&servo, &ds], stopped);
    let f = *to_fault.last().unwrap();
    assert_ne!(f.faults & fault::IO_HEARTBEAT, 0, "faults {:#x}", f.faults);
    // Meanwhile the servo configures the drive again; an operator reset
    // then brings the system back without restarting anything.
    run_for(&mut h, [0.0, 0.0], 800);
    h.request(ModeRequest::ResetFault, 0);
    run_until(
        &mut h,
        [0.0, 0.0],
        Duration::from_secs(10),
        &[&servo, &ds],
        standby_clean,
    );
    let settle = run_for(&mut h, [0.0, 0.0], 600);
    assert!(
        settle.iter().all(standby_clean),
        "{:?}",
        settle.iter().find(|s| s.faults != 0)
    );
    enable_and_move(&mut h, fd, &[&servo, &ds], "the arm moves");
    let log = stop(&mut servo);
    assert!(log.contains("rebooted nodes configured again: 1"), "{log}");
    assert!(log.contains("node 2: unexpected boot-up"), "{log}");
    let dsl = stop(&mut ds);
    assert!(dsl.contains("node 2 reboots"), "{dsl}");
}

// ---- a dead servo over CAN -----------------------------------------------

#[test]
fn servo_sigkill_turns_the_drives_off_and_a_new_servo_enables_again() {
    let _g = serial();
    let bus = Bus::new("kill", &["wall.enabled=false"]);
    let mut ds = bus.drive_sim();
    let mut h = Harness::new(&bus.domain());
    let (mut servo, _) = bus.servo(&["--duration", "30"]);
    wait_for_states(&mut h, &servo);
    h.request(ModeRequest::Enable, 0);
    let fd = [-0.5, 0.0];
    run_until(&mut h, fd, Duration::from_secs(10), &[&servo, &ds], enabled);
    run_for(&mut h, fd, 300);

    // No master on the bus any more: the drives' SYNC watchdog, not the
    // dead servo, takes the torque off.
    servo.signal(libc::SIGKILL);
    let _ = servo.wait_timeout(Duration::from_secs(5)).expect("killed");
    let start = Instant::now();
    while !ds.log_text().contains("no SYNC from the master") {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "the drives kept torque on:\n{}",
            ds.log_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let log = ds.log_text();
    for node in [1, 2] {
        assert!(
            log.contains(&format!("node {node}: no SYNC from the master")),
            "node {node}:\n{log}"
        );
    }

    // A new servo finds the drives in Fault, resets them and comes up in
    // Standby without a fault; enable works and the arm moves.
    let mut h = Harness::new(&bus.domain());
    let (mut servo, _) = bus.servo(&["--duration", "30"]);
    wait_for_states(&mut h, &servo);
    let standby = run_until(
        &mut h,
        [0.0, 0.0],
        Duration::from_secs(10),
        &[&servo, &ds],
        standby_clean,
    );
    assert!(!standby.is_empty());
    enable_and_move(&mut h, fd, &[&servo, &ds], "the arm moves");
    let log = stop(&mut servo);
    assert!(log.contains("found in Fault, reset once"), "{log}");
    stop(&mut ds);
}
