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
fn the_default_config_file_loads_and_matches_the_built_in_defaults() {
    let file = mbfc_config::Loader::new()
        .file(common::workspace_root().join("config/sim.toml"))
        .load()
        .expect("config/sim.toml loads");
    assert_eq!(
        file,
        mbfc_config::Config::default(),
        "config/sim.toml and the code's defaults disagree"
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
