//! The systemd units in config/systemd are valid and keep the deployment
//! rules: the servo alone on its CPU with RT priority and locked memory, the
//! rest elsewhere, shared memory never removed, start and stop order.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

fn units() -> HashMap<String, String> {
    let dir = common::workspace_root().join("config/systemd");
    std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "service" || e == "target")
        })
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().to_string(),
                std::fs::read_to_string(&p).unwrap(),
            )
        })
        .collect()
}

fn has(unit: &str, text: &str, line: &str) {
    assert!(
        text.lines().any(|l| l.trim() == line),
        "{unit} lacks `{line}`"
    );
}

#[test]
fn units_keep_the_deployment_rules() {
    let u = units();
    for name in [
        "mbfc.target",
        "mbfc-servo.service",
        "mbfc-supervisor.service",
        "mbfc-master.service",
        "mbfc-logger.service",
    ] {
        assert!(u.contains_key(name), "config/systemd/{name} missing");
    }
    let servo = &u["mbfc-servo.service"];
    has("servo", servo, "CPUAffinity=1");
    has("servo", servo, "LimitRTPRIO=90");
    has("servo", servo, "LimitMEMLOCK=infinity");
    has(
        "servo",
        servo,
        "After=mbfc-logger.service mbfc-supervisor.service mbfc-master.service",
    );
    for name in [
        "mbfc-supervisor.service",
        "mbfc-master.service",
        "mbfc-logger.service",
    ] {
        has(name, &u[name], "CPUAffinity=0");
    }
    for (name, text) in u.iter().filter(|(n, _)| n.ends_with(".service")) {
        has(name, text, "RemoveIPC=no");
        has(name, text, "PrivateTmp=no");
        has(name, text, "KillSignal=SIGTERM");
        has(name, text, "PartOf=mbfc.target");
    }
}

#[test]
fn systemd_accepts_the_units() {
    // Verify copies whose ExecStart points at the real binary.
    let bin = common::mbfc_bin();
    let dir: PathBuf = common::scratch_dir("systemd-units");
    for (name, text) in units() {
        std::fs::write(
            dir.join(&name),
            text.replace("/usr/local/bin/mbfc", &bin.to_string_lossy()),
        )
        .unwrap();
    }
    let mut cmd = std::process::Command::new("systemd-analyze");
    cmd.args(["verify", "--man=no"]);
    for name in units().keys() {
        cmd.arg(dir.join(name));
    }
    let out = cmd.output().unwrap_or_else(|e| {
        panic!(
            "{}",
            mbfc_test_preflight::tool("systemd-analyze").missing(&e.to_string())
        )
    });
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.trim().is_empty(),
        "systemd-analyze verify:\n{err}"
    );
}
