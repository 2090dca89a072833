//! The whole fault matrix on the 7-joint arm under gravity
//! (config/panda.toml): every case must pass as it does on the paper's
//! planar arm. Under gravity a drive switched off (Standby, the end of a
//! safe stop) must leave the arm on its brakes and the safe stop's damping
//! must hold its weight; before both, six cases could not even start (the
//! arm fell in Standby: "joint speed over 2.00 rad/s").

mod common;

use common::{run_mbfc, scratch_dir, unique_domain, workspace_root};
use serde_json::Value;

#[test]
fn every_fault_case_passes_on_the_panda() {
    let d = unique_domain("faults-panda");
    let dir = scratch_dir("faults-panda");
    let config = workspace_root().join("config/panda.toml");
    let out = run_mbfc(&[
        "faults",
        "--config",
        &config.to_string_lossy(),
        "--json",
        "--set",
        &format!("ipc.domain={d}"),
        "--out",
        &dir.to_string_lossy(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON ({e}):\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let cases = v.as_array().expect("an array of cases");
    // The planar arm's matrix: every case of it runs here too.
    assert!(cases.len() >= 19, "{} cases", cases.len());
    let failed: Vec<String> = cases
        .iter()
        .filter(|c| c["pass"] != true)
        .map(|c| serde_json::to_string(c).unwrap_or_default())
        .collect();
    assert!(
        failed.is_empty(),
        "cases that failed on the Panda:\n{}",
        failed.join("\n")
    );
    assert!(out.status.success(), "a passing matrix exits 0");
}
