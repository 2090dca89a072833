//! The whole system as separate processes: `mbfc run` end to end, and the
//! supervisor and master against a real servo.

mod common;

use common::{mbfc_bin, run_mbfc, scratch_dir, spawn, unique_domain};
use mbfc_config::Config;
use mbfc_protocol::{ModeRequest, ServoMode, SystemState, fault};
use mbfc_system::{StartOptions, System};
use serde_json::Value;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Every test here that starts a servo runs alone: each pins a real-time
/// servo to the same CPU, the CAN runs need the drive simulator's core
/// quiet, and the wall-time check needs the machine to itself.
static RUNS: Mutex<()> = Mutex::new(());

fn mbfc_run(domain: &str, out: &Path, extra: &[&str]) -> (std::process::Output, Value) {
    let set = format!("ipc.domain={domain}");
    let out_s = out.to_string_lossy().to_string();
    let mut args = vec!["run", "--set", &set, "--out", &out_s];
    args.extend(extra);
    let output = run_mbfc(&args);
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .map(|t| serde_json::from_str(&t).expect("summary.json parses"))
        .unwrap_or(Value::Null);
    (output, summary)
}

fn experiment(controller: &str) -> Value {
    let out = run_mbfc(&[
        "experiment",
        "telerobotic",
        "--controller",
        controller,
        "--json",
    ]);
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    v[0].clone()
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// PLANT.md's telerobotic accept bands, and agreement with `mbfc experiment`.
#[test]
fn mbfc_run_reproduces_the_papers_bands_for_every_controller() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let mut figures = std::collections::HashMap::new();
    for controller in ["matched", "point-mass", "p1", "p2"] {
        let d = unique_domain("run");
        let dir = scratch_dir(&format!("run-{controller}"));
        let set = format!("control.controller={controller}");
        let (out, summary) = mbfc_run(&d, &dir, &["--set", &set]);
        assert!(
            out.status.success(),
            "mbfc run with {controller} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(summary["ok"], true, "{summary}");
        assert_eq!(
            summary["states_missing"], 0,
            "the run lost states: {summary}"
        );
        for file in [
            "summary.json",
            "timing.json",
            "config.toml",
            "fig6.png",
            "servo.log",
            "supervisor.log",
            "master.log",
            "logger.log",
            "log.mcap",
            "report.md",
            "forces.png",
        ] {
            assert!(
                dir.join(file).exists(),
                "{file} missing from the run folder"
            );
        }
        let fig = summary["figures"].clone();
        let exp = experiment(controller);
        let peak = f(&fig, "impact_peak_n");
        assert!(
            (40.0..=90.0).contains(&peak),
            "{controller}: impact peak {peak} N"
        );
        let fd = f(&fig, "fd_steady_n");
        assert!((6.0..=7.0).contains(&fd), "{controller}: steady Fd {fd} N");
        // Agreement with the single-process experiment (README: why they differ).
        assert!(
            (f(&fig, "impact_time_s") - f(&exp, "impact_time_s")).abs() < 0.03,
            "{controller}: impact {fig} vs {exp}"
        );
        assert!(
            (fd - f(&exp, "fd_steady_n")).abs() < 0.1,
            "{controller}: steady Fd {fig} vs {exp}"
        );
        assert!(
            (peak - f(&exp, "impact_peak_n")).abs() < 0.25 * f(&exp, "impact_peak_n"),
            "{controller}: peak {fig} vs {exp}"
        );
        figures.insert(controller, fig);
    }
    let (m, pm, p1, p2) = (
        &figures["matched"],
        &figures["point-mass"],
        &figures["p1"],
        &figures["p2"],
    );
    for (name, fig) in [("matched", m), ("point-mass", pm)] {
        assert!(f(fig, "steady_error_pct").abs() < 2.0, "{name}: {fig}");
        assert_eq!(fig["contact_breaks_after_1s"], 0, "{name}: {fig}");
        assert!(f(fig, "energy_min_j") >= -1e-3, "{name}: {fig}");
    }
    assert!(f(m, "fd_free_motion_n") < 0.3, "{m}");
    assert!(f(pm, "fd_free_motion_n") < 0.5, "{pm}");
    for (name, fig) in [("p1", p1), ("p2", p2)] {
        assert!(
            f(fig, "fd_free_motion_n") >= 2.0 * f(m, "fd_free_motion_n"),
            "{name}: {fig}"
        );
    }
    let e1 = f(p1, "steady_error_pct").abs();
    assert!((10.0..=25.0).contains(&e1), "p1 error {e1} %");
    assert_eq!(p1["contact_breaks_after_1s"], 0, "{p1}");
    assert!(
        p2["contact_breaks_after_1s"].as_u64().unwrap() >= 5,
        "p2 limit cycle: {p2}"
    );
    assert!(f(p2, "energy_min_j") < -0.1, "{p2}");
    for (name, fig) in [("matched", m), ("p1", p1), ("p2", p2)] {
        assert!(
            f(pm, "fd_peak_accel_n") > f(fig, "fd_peak_accel_n"),
            "point mass vs {name}"
        );
    }
}

#[test]
fn the_default_run_takes_its_duration_plus_at_most_two_seconds() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("wall");
    let dir = scratch_dir("run-wall-time");
    let t0 = Instant::now();
    let (out, summary) = mbfc_run(&d, &dir, &[]);
    let wall = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let duration = f(&summary, "duration_s");
    assert_eq!(duration, 8.0);
    assert!(
        wall <= duration + 2.0,
        "the run took {wall:.2} s for {duration} s of scenario"
    );
    let transitions: Vec<String> = summary["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            format!(
                "{}->{}",
                t["from"].as_str().unwrap(),
                t["to"].as_str().unwrap()
            )
        })
        .collect();
    assert_eq!(
        transitions,
        ["Init->Standby", "Standby->Enabled", "Enabled->Standby"],
        "{summary}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("mbfc run: t ") && stdout.contains("force tracking"),
        "{stdout}"
    );
}

#[test]
fn a_second_run_in_the_same_domain_is_refused_and_ctrl_c_stops_everything() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("twice");
    let dir = scratch_dir("run-twice");
    let set = format!("ipc.domain={d}");
    let out_s = dir.join("first").to_string_lossy().to_string();
    let mut first = spawn(
        &["run", "--set", &set, "--out", &out_s, "--duration", "20"],
        &dir.join("first.log"),
    );
    std::thread::sleep(Duration::from_millis(2500));
    let second = run_mbfc(&[
        "run",
        "--set",
        &set,
        "--out",
        &dir.join("second").to_string_lossy(),
        "--duration",
        "1",
    ]);
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("already running") && err.contains(&d), "{err}");
    assert!(
        !dir.join("second").join("summary.json").exists(),
        "the refused run started anyway"
    );

    // Ctrl-C on the first: everything stops cleanly and is reaped.
    first.signal(libc::SIGINT);
    let status = first
        .wait_timeout(Duration::from_secs(10))
        .expect("run stops after Ctrl-C");
    assert!(!status.success(), "an interrupted run is not a success");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("first/summary.json")).unwrap())
            .unwrap();
    for p in summary["processes"].as_array().unwrap() {
        assert_eq!(
            p["exit"], "0",
            "{} did not stop cleanly: {summary}",
            p["name"]
        );
    }
    assert!(
        summary["failures"].to_string().contains("interrupted"),
        "{summary}"
    );
    // No process of that run is left.
    let marker = dir
        .join("first")
        .join("config.toml")
        .to_string_lossy()
        .to_string();
    let leftovers: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(&marker))
        .collect();
    assert!(leftovers.is_empty(), "processes left behind: {leftovers:?}");
}

/// A system started as `mbfc run` starts it (supervisor, master, then the
/// servo last; no logger), in Standby, with `edit` applied to the defaults.
fn system(domain: &str, dir: &Path, edit: impl FnOnce(&mut Config)) -> System {
    let mut config = Config::default();
    config.ipc.domain = domain.to_string();
    edit(&mut config);
    let opts = StartOptions {
        exe: mbfc_bin().to_path_buf(),
        ..StartOptions::default()
    };
    let mut sys = System::prepare(&config, dir, &opts).expect("prepare the system");
    sys.start_all(&opts).expect("start the system");
    sys
}

#[test]
fn supervisor_enables_faults_on_an_injected_limit_and_resets() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("limit");
    let dir = scratch_dir("supervisor-limit");
    // A force limit below the impact spike (~70 N): the impact must trip it.
    let mut sys = system(&d, &dir, |c| c.supervisor.force_limit_n = 30.0);
    sys.enable().expect("enable");
    let op = &mut sys.monitor;
    let stopped = op
        .wait_for(SystemState::SafeStop, Duration::from_secs(6))
        .expect("a safe stop");
    assert!(stopped.reason().contains("force"), "{}", stopped.reason());
    // Through Fault: detected, then the servo confirmed its safe stop.
    let states: Vec<u8> = op.statuses.iter().map(|s| s.state).collect();
    let fault_at = states
        .iter()
        .position(|s| *s == SystemState::Fault as u8)
        .expect("a Fault status");
    assert!(states[..fault_at].contains(&(SystemState::Enabled as u8)));
    let servo = op.all_states.last().expect("servo states");
    assert!(
        servo.mode == ServoMode::SafeStop as u8 && servo.faults & fault::SUPERVISOR_STOP != 0,
        "the servo safe-stopped on the supervisor's request: {servo:?}"
    );
    // The impact state that tripped it is above the limit.
    assert!(op.all_states.iter().any(|s| s.fe[0].abs() > 30.0));
    op.operator(ModeRequest::ResetFault, 0);
    op.wait_for(SystemState::Standby, Duration::from_secs(2))
        .expect("Standby after the reset");
    op.watch(Duration::from_millis(50));
    assert_eq!(op.all_states.last().unwrap().mode, ServoMode::Standby as u8);
    // And it can be enabled again.
    op.operator(ModeRequest::Enable, 0);
    op.wait_for(SystemState::Enabled, Duration::from_secs(2))
        .expect("enabled again");
}

#[test]
fn the_master_holds_while_the_servo_is_gone_and_resumes_when_it_returns() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("hold");
    let dir = scratch_dir("master-hold");
    let mut sys = system(&d, &dir, |_| {});
    sys.enable().expect("enable");
    sys.watch(Duration::from_millis(700)); // mid-motion, before the impact
    let killed_at = sys.kill("servo", libc::SIGKILL).expect("kill the servo");
    sys.watch(Duration::from_millis(1500));
    let op = &sys.monitor;
    let before: Vec<_> = op
        .force_commands
        .iter()
        .filter(|f| f.t_ns < killed_at)
        .collect();
    let held_x = before.last().expect("commands before the kill").x_master[0];
    let after_kill = op
        .force_commands
        .iter()
        .filter(|f| f.t_ns > killed_at + 50_000_000)
        .count();
    assert_eq!(after_kill, 0, "the master kept commanding a dead servo");
    assert!(
        held_x < 0.25 - 0.02,
        "the master had moved: x_master {held_x}"
    );
    let status = op.last_status().unwrap();
    assert!(
        status.alive & mbfc_protocol::alive::SERVO == 0,
        "supervisor still thinks the servo is alive"
    );
    let master_log = std::fs::read_to_string(dir.join("master.log")).unwrap_or_default();
    assert!(master_log.contains("servo lost; holding"), "{master_log}");

    // A new servo: no manual cleanup, the master resumes from where it held.
    sys.start("servo", &[]).expect("a new servo");
    sys.wait_for_state(SystemState::Standby)
        .expect("Standby with the new servo");
    let resumed_at = mbfc_rt::now_ns();
    sys.watch(Duration::from_millis(300));
    let first_back = sys
        .monitor
        .force_commands
        .iter()
        .find(|f| f.t_ns > resumed_at)
        .expect("the master answers the new servo");
    assert!(
        (first_back.x_master[0] - held_x).abs() < 2e-3,
        "master time ran while the servo was gone: {} vs held {held_x}",
        first_back.x_master[0]
    );
    let master_log = std::fs::read_to_string(dir.join("master.log")).unwrap_or_default();
    assert!(master_log.contains("servo back; resuming"), "{master_log}");
}

/// Issue 7: the whole system over the emulated CAN bus (drive-sim started by
/// `mbfc run`) meets the bands for the model-based controllers.
#[test]
fn mbfc_run_over_the_emulated_can_bus_meets_the_bands() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    for controller in ["matched", "point-mass"] {
        let d = unique_domain("canrun");
        let dir = scratch_dir(&format!("run-can-{controller}"));
        let set = format!("control.controller={controller}");
        let (out, summary) = mbfc_run(
            &d,
            &dir,
            &["--config", "config/can-emulated.toml", "--set", &set],
        );
        assert!(
            out.status.success(),
            "{controller} over CAN failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            dir.join("drive-sim.log").exists(),
            "mbfc run did not start the drive simulator"
        );
        let fig = &summary["figures"];
        let peak = f(fig, "impact_peak_n");
        assert!(
            (40.0..=90.0).contains(&peak),
            "{controller} over CAN: impact peak {peak} N"
        );
        assert!(
            (6.0..=7.0).contains(&f(fig, "fd_steady_n")),
            "{controller}: {fig}"
        );
        assert!(
            f(fig, "steady_error_pct").abs() < 2.0,
            "{controller}: {fig}"
        );
        let free = f(fig, "fd_free_motion_n");
        assert!(
            free < if controller == "matched" { 0.3 } else { 0.5 },
            "{controller}: Fd free motion {free} N"
        );
        assert_eq!(summary["timing"]["allocations_after_start"], 0, "{summary}");
    }
}

#[test]
fn mbfc_run_with_the_lab_can_config_fails_at_once_on_this_kernel() {
    let d = unique_domain("labcan");
    let dir = scratch_dir("run-lab-can");
    let t0 = Instant::now();
    let (out, _) = mbfc_run(&d, &dir, &["--config", "config/lab-can.toml"]);
    assert!(!out.status.success());
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("SocketCAN") && (text.contains("AF_CAN") || text.contains("can0")),
        "{text}"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "it should fail at once, took {:?}",
        t0.elapsed()
    );
}
