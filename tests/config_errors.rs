//! Bad configuration is refused at the edge with a message that names the
//! field, and exit status 2; nothing runs.

mod common;

use common::{run_mbfc, scratch_dir};

fn refused(args: &[&str], must_name: &[&str]) {
    let out = run_mbfc(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?} should exit 2, stderr:\n{err}"
    );
    assert!(
        out.stdout.is_empty(),
        "nothing runs: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    for name in must_name {
        assert!(
            err.contains(name),
            "{args:?}: the message should name {name:?}:\n{err}"
        );
    }
    assert!(!err.contains("panicked"), "{err}");
}

const EXP: [&str; 3] = ["experiment", "telerobotic", "--json"];

fn with(extra: &[&str]) -> Vec<String> {
    EXP.iter().chain(extra).map(|s| s.to_string()).collect()
}

fn run_refused(extra: &[&str], must_name: &[&str]) {
    let args = with(extra);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    refused(&args, must_name);
}

#[test]
fn unknown_field_in_a_file() {
    let dir = scratch_dir("cfg-unknown-field");
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[control]\nkv = 30.0\nkvv = 3.0\n").unwrap();
    let p = path.to_string_lossy().to_string();
    run_refused(&["--config", &p], &["kvv", "bad.toml", "line 3"]);
}

#[test]
fn unknown_set_key() {
    run_refused(&["--set", "control.kvv=3"], &["control.kvv"]);
    run_refused(&["--set", "nosuch.section=1"], &["nosuch.section"]);
}

#[test]
fn negative_gain() {
    run_refused(&["--set", "control.kv=-30"], &["control.kv", "-30"]);
    run_refused(&["--set", "teleop.kp=-1"], &["teleop.kp"]);
}

#[test]
fn non_finite_values() {
    run_refused(&["--set", "control.kv=nan"], &["control.kv", "NaN"]);
    run_refused(&["--set", "arm.m1=inf"], &["arm.m1"]);
    run_refused(&["--set", "control.period_s=0"], &["control.period_s"]);
}

#[test]
fn wrong_type_in_an_override() {
    run_refused(&["--set", "control.kv=fast"], &["control.kv"]);
    run_refused(
        &["--set", "control.controller=pid"],
        &["control.controller", "pid"],
    );
}

#[test]
fn non_passive_model_needs_the_flag() {
    run_refused(
        &["--set", "control.matched_eps=-0.5"],
        &["control.matched_eps", "eigenvalue", "--allow-nonpassive"],
    );
    run_refused(
        &["--set", "control.point_mass_kg=3.0"],
        &["control.point_mass_kg", "eigenvalue"],
    );
    let out = run_mbfc(&[
        "experiment",
        "telerobotic",
        "--controller",
        "matched",
        "--json",
        "--set",
        "control.matched_eps=-0.5",
        "--allow-nonpassive",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        v[0]["energy_min_j"].as_f64().unwrap() < -0.1,
        "Mr = 0.5 M generates energy: {v}"
    );
}

#[test]
fn impossible_start_pose() {
    run_refused(
        &["--set", "telerobotic.start=[0.9, 0.1]"],
        &["telerobotic.start", "out of reach"],
    );
}

#[test]
fn malformed_file_and_missing_file() {
    let dir = scratch_dir("cfg-malformed");
    let path = dir.join("broken.toml");
    std::fs::write(&path, "[control\nkv = \n").unwrap();
    let p = path.to_string_lossy().to_string();
    run_refused(&["--config", &p], &["broken.toml"]);
    run_refused(
        &["--config", "/nonexistent/mbfc.toml"],
        &["/nonexistent/mbfc.toml"],
    );
}

#[test]
fn every_command_that_loads_config_refuses_the_same_way() {
    refused(
        &[
            "servo",
            "--set",
            "servo.force_limit_n=-1",
            "--duration",
            "1",
        ],
        &["servo.force_limit_n"],
    );
    refused(
        &["experiment", "push", "--set", "push.force=[nan, 0.0]"],
        &["push.force"],
    );
    refused(
        &[
            "experiment",
            "passivity-1dof",
            "--mass-ratio",
            "1.2",
            "--set",
            "passivity_1dof.mass=0",
        ],
        &["passivity_1dof.mass"],
    );
    refused(
        &["experiment", "passivity-1dof", "--mass-ratio", "nan"],
        &["--mass-ratio"],
    );
    refused(
        &["bench", "loop-baseline", "--set", "rt.priority=0"],
        &["rt.priority"],
    );
}

#[test]
fn values_found_by_fuzzing_are_refused_naming_the_field() {
    // Each of these passed validation once and then panicked, aborted on an
    // allocation, ran for ever or was silently accepted.
    for (set, field) in [
        ("telerobotic.duration_s=1e20", "telerobotic.duration_s"),
        ("telerobotic.duration_s=1e308", "telerobotic.duration_s"),
        ("telerobotic.duration_s=1e7", "telerobotic.duration_s"),
        ("telerobotic.duration_s=1e12", "telerobotic.duration_s"),
        (
            "passivity_1dof.duration_s=1e12",
            "passivity_1dof.duration_s",
        ),
        ("run.startup_timeout_s=1e308", "run.startup_timeout_s"),
        (
            "supervisor.servo_lost_fault_ms=1e-320",
            "supervisor.servo_lost_fault_ms",
        ),
        (
            "robot.joints.elbow.rotor_inertia=1e308",
            "robot.joints.elbow.rotor_inertia",
        ),
        ("teleop.kp=1e308", "teleop.kp"),
        ("wall.stiffness=1e308", "wall.stiffness"),
        ("wall.point=[1e308, 1e308, 0.0]", "wall.point"),
        ("rt.prefault_heap_kib=1000000000000", "rt.prefault_heap_kib"),
        ("rt.prefault_stack_kib=100000", "rt.prefault_stack_kib"),
    ] {
        let value = set.split_once('=').unwrap().1;
        let shown = value.replace(' ', "");
        let args = with(&["--set", set]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = run_mbfc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{set}: {err}");
        assert!(err.contains(&format!("`{field}`")), "{set}: {err}");
        assert!(
            err.contains("must be in ["),
            "{set}: the range is named: {err}"
        );
        assert!(
            err.replace(' ', "").contains(&shown),
            "{set}: the value is named: {err}"
        );
    }
    // The same through `mbfc run`, which would start processes.
    refused(
        &["run", "--set", "run.startup_timeout_s=1e308"],
        &["run.startup_timeout_s", "[0.1, 600] s"],
    );
}

#[test]
fn every_duration_argument_is_bounded() {
    for args in [
        &["run", "--duration", "1e308"][..],
        &["servo", "--duration", "1e308"],
        &["servo", "--duration", "nan"],
        &["bench", "loop-baseline", "--duration=-1"],
        &["topic", "echo", "/servo/state", "--duration", "inf"],
        &["logger", "--out", "x.mcap", "--duration", "1e308"],
        &["drive-sim", "--duration", "0"],
    ] {
        refused(args, &["--duration", "604800 s"]);
    }
}

#[test]
fn a_remote_can_endpoint_needs_allow_remote() {
    run_refused(
        &["--set", "can.udp_drive_sim=\"192.168.0.7:29811\""],
        &["can.udp_drive_sim", "can.allow_remote"],
    );
    let out = run_mbfc(
        &with(&[
            "--set",
            "can.udp_drive_sim=\"192.168.0.7:29811\"",
            "--set",
            "can.allow_remote=true",
        ])
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_sync_watchdog_shorter_than_five_sync_periods_is_refused() {
    run_refused(
        &["--set", "can.drive_sim_sync_watchdog_ms=2"],
        &["can.drive_sim_sync_watchdog_ms", "5 SYNC periods"],
    );
    let out = run_mbfc(
        &with(&["--set", "can.drive_sim_sync_watchdog_ms=0"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(out.status.success(), "0 turns it off");
}

#[test]
fn a_max_period_below_two_servo_periods_is_refused() {
    run_refused(
        &["--set", "servo.max_period_ms=1.5"],
        &["servo.max_period_ms", "two servo periods"],
    );
    run_refused(
        &["--set", "servo.max_period_ms=-1"],
        &["servo.max_period_ms"],
    );
}
