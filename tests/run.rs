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

/// No figure of a run's summary is NaN: summary.json's figures are all
/// numbers (a figure that does not exist is left out), and the printed
/// summary shows no NaN or infinity.
fn assert_no_nan(summary: &Value, stdout: &str) {
    let figures = summary["figures"]
        .as_object()
        .unwrap_or_else(|| panic!("no figures: {summary}"));
    for (k, v) in figures {
        assert!(
            k == "controller" || v.as_f64().is_some_and(f64::is_finite),
            "figure {k} is {v}: {summary}"
        );
    }
    let printed = stdout
        .lines()
        .skip_while(|l| !l.starts_with("mbfc run: completed") && !l.starts_with("mbfc run: FAILED"))
        // A failure's words may say "NaN" (a master sending NaN); the figures may not.
        .filter(|l| !l.trim_start().starts_with("failure:"))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(!printed.is_empty(), "no summary printed:\n{stdout}");
    for bad in ["NaN", "nan ", " inf", "-inf"] {
        assert!(
            !printed.contains(bad),
            "the summary shows {bad:?}:\n{printed}"
        );
    }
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
fn the_default_run_takes_its_duration_plus_start_up_and_stop() {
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
    // Start-up, stop and report take about 1 s here; the bound is 1.5x
    // the scenario plus 3 s (15 s), wide for a stalled VM, and still fails
    // a run that plays its scenario at half speed (16 s) or waits out a
    // stop timeout.
    assert!(
        wall <= 1.5 * duration + 3.0,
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
    assert_no_nan(&summary, &stdout);
    assert!(summary["figures"]["energy_min_j"].is_number(), "{summary}");
}

/// A 95 ms stall of the servo's thread in steady contact (this VM stalls
/// like that now and then; CI once failed on it): the arm stays on the wall.
/// The master answers the servo's states, so it sent nothing while the
/// servo was stalled; the servo used to judge its command stale on waking,
/// took Fd to zero and integrated the model across the stall, and the arm
/// jumped off the wall (one contact break, the passivity observer's fault).
#[test]
fn a_95_ms_stall_of_the_servo_in_contact_keeps_contact() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("stall");
    let dir = scratch_dir("run-stall");
    let (out, summary) = mbfc_run(
        &d,
        &dir,
        &[
            "--duration",
            "6",
            "--set",
            "faults.servo_late_wakeup_at_s=[4.0]",
            "--set",
            "faults.servo_late_wakeup_ms=95",
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let timing = &summary["timing"];
    assert!(
        timing["period_ns"]["max"].as_u64().unwrap() >= 90_000_000,
        "no stall happened: {timing}"
    );
    let figures = &summary["figures"];
    assert_eq!(f(figures, "contact_breaks_after_1s"), 0.0, "{stdout}");
    assert!(f(figures, "steady_error_pct").abs() < 5.0, "{stdout}");
    assert_eq!(
        timing["faults"].as_array().unwrap().len(),
        0,
        "the servo stayed enabled: {timing}"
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
        logger: false,
        drive_sim: false,
        ..StartOptions::for_config(&config, mbfc_bin())
    };
    let mut sys = System::prepare(&config, dir, &opts).expect("prepare the system");
    // These tests look at every message: a minute of them at most.
    sys.monitor.record(60_000);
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
    let states: Vec<u8> = op.recorded().statuses.iter().map(|s| s.state).collect();
    let fault_at = states
        .iter()
        .position(|s| *s == SystemState::Fault as u8)
        .expect("a Fault status");
    assert!(states[..fault_at].contains(&(SystemState::Enabled as u8)));
    let servo = op.last_state().expect("servo states");
    assert!(
        servo.mode == ServoMode::SafeStop as u8 && servo.faults & fault::SUPERVISOR_STOP != 0,
        "the servo safe-stopped on the supervisor's request: {servo:?}"
    );
    // The impact state that tripped it is above the limit.
    assert!(op.recorded().states.iter().any(|s| s.fe[0].abs() > 30.0));
    op.operator(ModeRequest::ResetFault, 0);
    op.wait_for(SystemState::Standby, Duration::from_secs(2))
        .expect("Standby after the reset");
    op.watch(Duration::from_millis(50));
    assert_eq!(op.last_state().unwrap().mode, ServoMode::Standby as u8);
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
        .recorded()
        .force_commands
        .iter()
        .filter(|f| f.t_ns < killed_at)
        .collect();
    let held_x = before.last().expect("commands before the kill").x_master[0];
    let after_kill = op
        .recorded()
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
    sys.watch(Duration::from_millis(300));
    // The master sent nothing between the kill and the new servo (checked
    // above), so the first command after the gap is its first to the new one.
    let first_back = sys
        .monitor
        .recorded()
        .force_commands
        .iter()
        .find(|f| f.t_ns > killed_at + 50_000_000)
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
        // Over CAN there is no energy audit: the figure is left out and the
        // summary says why, instead of printing NaN.
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_no_nan(&summary, &stdout);
        assert!(fig.get("energy_min_j").is_none(), "{fig}");
        assert!(stdout.contains("no energy audit"), "{stdout}");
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

/// A master whose every command the servo rejects (positions of 1e300 m:
/// forces far over the servo's limit) makes a failed run, named in the
/// summary, and the servo's log counts the rejections once a second
/// instead of printing a line per command.
#[test]
fn a_run_whose_commands_the_servo_rejects_fails() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("reject");
    let dir = scratch_dir("run-rejected");
    let csv = dir.join("far.csv");
    std::fs::write(&csv, "t,x,y\n0,1e300,1e300\n100,1e300,1e300\n").unwrap();
    let profile = format!("master.profile=csv:{}", csv.display());
    let out_dir = dir.join("run");
    let (out, summary) = mbfc_run(&d, &out_dir, &["--set", &profile, "--duration", "3"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert_eq!(summary["ok"], false, "{summary}");
    let failures = summary["failures"].to_string();
    assert!(
        failures.contains("rejected") && failures.contains("max_rejected_commands_per_s"),
        "{summary}"
    );
    assert!(
        stdout.contains("FAILED") && stdout.contains("rejected"),
        "{stdout}"
    );
    // A run that never reached the wall has no impact figures, and no NaN.
    assert_no_nan(&summary, &stdout);
    let rejected = summary["commands_rejected"].as_u64().unwrap();
    assert!(rejected > 500, "only {rejected} rejected: {summary}");
    let log = std::fs::read_to_string(out_dir.join("servo.log")).unwrap();
    let lines = log.lines().filter(|l| l.contains("rejected")).count();
    assert!(
        (1..=6).contains(&lines),
        "{lines} log lines about {rejected} rejections:\n{log}"
    );

    // The threshold is the config's. A master rejected for its first 0.5 s
    // (about 500 rejections, then valid commands): the default limit (5/s)
    // fails that run naming the rejections; the most lenient one the config
    // allows (1000/s; a higher value is refused) lets the same run pass.
    let csv = dir.join("far-then-near.csv");
    std::fs::write(
        &csv,
        "t,x,y\n0,1e300,1e300\n0.5,1e300,1e300\n0.501,0.25,0.4\n100,0.25,0.4\n",
    )
    .unwrap();
    let profile = format!("master.profile=csv:{}", csv.display());
    for (limit, passes) in [
        (None, false),
        (Some("run.max_rejected_commands_per_s=1000"), true),
    ] {
        let out_dir = dir.join(if passes { "lenient" } else { "default" });
        let mut args = vec!["--set", &profile, "--duration", "2"];
        if let Some(l) = limit {
            args.extend(["--set", l]);
        }
        let (out, summary) = mbfc_run(&d, &out_dir, &args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        // summary.json must exist: a run refused at start-up has none.
        let failures = summary["failures"]
            .as_array()
            .unwrap_or_else(|| panic!("{limit:?}: no summary.json: {stdout}\n{stderr}"));
        let rejected = summary["commands_rejected"].as_u64().unwrap();
        assert!(
            rejected > 200,
            "{limit:?}: only {rejected} rejected: {summary}"
        );
        let named = failures.iter().any(|f| f.to_string().contains("rejected"));
        assert_eq!(named, !passes, "{limit:?}: {summary}\n{stdout}");
        if passes {
            assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
            assert_eq!(summary["ok"], true, "{summary}");
        } else {
            assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
        }
    }
}

/// Datagrams to the emulated bus's UDP endpoints from anyone but the peer
/// are ignored, and counted: in the servo's and drive-sim's logs and the
/// run's summary.
#[test]
fn foreign_datagrams_on_the_emulated_can_bus_are_counted_in_the_summary() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("foreign");
    let dir = scratch_dir("run-can-foreign");
    let set = format!("ipc.domain={d}");
    let out = dir.join("run");
    let out_s = out.to_string_lossy().to_string();
    let mut run = spawn(
        &[
            "run",
            "--config",
            "config/can-emulated.toml",
            "--set",
            &set,
            "--out",
            &out_s,
            "--duration",
            "3",
        ],
        &dir.join("run.log"),
    );
    let config = mbfc_config::Loader::new()
        .file(common::workspace_root().join("config/can-emulated.toml"))
        .load()
        .unwrap();
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut sent = 0;
    let status = loop {
        if let Some(s) = run.exited() {
            break s;
        }
        // A cannelloni header that is not from the peer (those sent before
        // an endpoint is up are lost, so only a bound is known).
        for to in [config.can.udp_servo_addr(), config.can.udp_drive_sim_addr()] {
            let _ = stranger.send_to(&[2, 0, 0, 0, 0], to);
        }
        sent += 1;
        std::thread::sleep(Duration::from_millis(50));
    };
    let text = run.log_text();
    assert!(status.success(), "{text}");
    assert!(sent > 10, "sent only {sent}:\n{text}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let f = &summary["foreign_datagrams"];
    for who in ["servo", "drive_sim"] {
        let n = f[who]
            .as_u64()
            .unwrap_or_else(|| panic!("no {who} count: {summary}"));
        assert!(
            n >= 5 && n <= sent,
            "{who}: {n} of {sent} counted: {summary}"
        );
    }
    assert!(text.contains("datagrams to the servo"), "{text}");
    let servo_log = std::fs::read_to_string(out.join("servo.log")).unwrap();
    assert!(
        servo_log.contains("datagrams from addresses other than the peer"),
        "{servo_log}"
    );
    let sim_log = std::fs::read_to_string(out.join("drive-sim.log")).unwrap();
    assert!(
        sim_log.contains("datagrams from addresses other than the servo's"),
        "{sim_log}"
    );
}

/// The children of a process, by /proc.
fn children_of(pid: i32) -> Vec<(i32, String)> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter_map(|p| {
            let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).ok()?;
            // pid (comm) state ppid …: the comm may hold spaces.
            let after = &stat[stat.rfind(')')? + 2..];
            let ppid: i32 = after.split(' ').nth(1)?.parse().ok()?;
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).ok()?;
            let name = String::from_utf8_lossy(&cmd)
                .split('\0')
                .nth(1)
                .unwrap_or("")
                .to_string();
            (ppid == pid).then_some((p, name))
        })
        .collect()
}

/// Gone: no such process, or a zombie (it has exited; only its exit status
/// waits for whoever adopted it).
fn gone(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).map_or(true, |s| {
        s.rfind(')')
            .is_some_and(|i| s[i + 2..].starts_with('Z') || s[i + 2..].starts_with('X'))
    })
}

/// `mbfc run` SIGKILLed mid-motion (a timeout, the OOM killer): no process
/// of its system outlives it by more than a second; the servo makes a safe
/// stop first (its last states in the log show the torque going off) and
/// the logger finishes a readable file.
#[test]
fn a_sigkilled_mbfc_run_leaves_no_process_and_the_servo_stops_safely() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("kill");
    let dir = scratch_dir("run-sigkill");
    let set = format!("ipc.domain={d}");
    let out = dir.join("run");
    let out_s = out.to_string_lossy().to_string();
    let mut run = spawn(
        &["run", "--set", &set, "--out", &out_s, "--duration", "3600"],
        &dir.join("run.log"),
    );
    // Enabled and moving towards the wall (the impact comes at 1.4 s).
    let t0 = Instant::now();
    while !run.log_text().contains("mbfc run: t  1.") {
        assert!(run.exited().is_none(), "{}", run.log_text());
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", run.log_text());
        std::thread::sleep(Duration::from_millis(20));
    }
    let children = children_of(run.pid());
    let names: Vec<&str> = children.iter().map(|(_, n)| n.as_str()).collect();
    for want in ["logger", "supervisor", "master", "servo"] {
        assert!(names.contains(&want), "no {want} among {children:?}");
    }
    run.killed = true;
    run.signal(libc::SIGKILL);
    let killed = Instant::now();
    let _ = run.wait_timeout(Duration::from_secs(5));
    let mut left: Vec<&(i32, String)> = children.iter().collect();
    while !left.is_empty() && killed.elapsed() < Duration::from_secs(10) {
        left.retain(|(p, _)| !gone(*p));
        std::thread::sleep(Duration::from_millis(5));
    }
    let took = killed.elapsed();
    assert!(
        left.is_empty(),
        "still running 10 s after the kill: {left:?}"
    );
    // PR_SET_PDEATHSIG signals them at once and the servo's safe stop
    // takes well under a second; 5 s leaves room for a stalled VM, while a
    // child that never learns of its parent's death stays (checked above
    // at 10 s) and one that notices only by a slow poll fails here.
    assert!(
        took < Duration::from_secs(5),
        "the children took {took:?} to go after their parent's SIGKILL"
    );

    // The log is finished and readable, and ends with the servo's safe stop.
    let log = mbfc_report::log::read(&out.join("log.mcap"), None).expect("log.mcap reads");
    assert!(log.complete, "the logger did not finish the file");
    assert!(log.cut_short.is_none(), "{:?}", log.cut_short);
    let states = &log.states;
    let last = states.last().expect("servo states in the log");
    let tau = |s: &mbfc_report::log::StateRow| s.tau[0].abs() + s.tau[1].abs();
    assert_eq!(last.mode, ServoMode::Off as u8, "{last:?}");
    assert_eq!(
        tau(last),
        0.0,
        "torque still on in the last state: {last:?}"
    );
    let stop = states
        .iter()
        .position(|s| s.mode == ServoMode::SafeStop as u8)
        .expect("a safe stop in the log");
    assert_ne!(
        states[stop].faults & fault::PARENT_LOST,
        0,
        "{:?}",
        states[stop]
    );
    assert_eq!(
        states[stop - 1].mode,
        ServoMode::Enabled as u8,
        "{:?}",
        states[stop - 1]
    );
    // It damped (torque against the motion), then took the torque off.
    assert!(states[stop..].iter().any(|s| tau(s) > 0.0), "no damping");
    let damping_ms = (last.t_ns - states[stop].t_ns) as f64 / 1e6;
    assert!(
        (250.0..1000.0).contains(&damping_ms),
        "safe stop lasted {damping_ms} ms"
    );
    eprintln!("children gone {took:?} after the SIGKILL; safe stop {damping_ms:.0} ms");
}

/// VmRSS of a process, KiB.
fn rss_kib(pid: i32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// `mbfc run` for a minute: the parent's memory after warm-up stays put
/// (it used to keep every state, status and command: ~370 B per state,
/// 18 MiB over these 50 s).
#[test]
fn mbfc_run_holds_its_memory_for_a_minute() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("rss");
    let dir = scratch_dir("run-rss");
    let set = format!("ipc.domain={d}");
    let out = dir.join("run");
    let out_s = out.to_string_lossy().to_string();
    let mut run = spawn(
        &["run", "--set", &set, "--out", &out_s, "--duration", "62"],
        &dir.join("run.log"),
    );
    let mut at = |t: &str| {
        let t0 = Instant::now();
        while !run.log_text().contains(&format!("mbfc run: t {t}.")) {
            assert!(run.exited().is_none(), "{}", run.log_text());
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "{}",
                run.log_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut rss = vec![("mbfc run".to_string(), rss_kib(run.pid()).unwrap())];
        let mut children = children_of(run.pid());
        children.sort_by(|a, b| a.1.cmp(&b.1));
        for (pid, name) in children {
            rss.push((name, rss_kib(pid).unwrap_or(0)));
        }
        rss
    };
    let warm = at("10");
    let late = at("60");
    let status = run
        .wait_timeout(Duration::from_secs(30))
        .expect("the run ends");
    assert!(status.success(), "{}", run.log_text());
    for ((name, a), (_, b)) in warm.iter().zip(&late) {
        eprintln!(
            "RSS {name}: {a} KiB at 10 s, {b} KiB at 60 s ({:+} KiB)",
            *b as i64 - *a as i64
        );
    }
    let (parent_10, parent_60) = (warm[0].1, late[0].1);
    assert!(
        parent_60 < parent_10 + 2048,
        "mbfc run grew from {parent_10} KiB to {parent_60} KiB between 10 s and 60 s"
    );
}
