//! Two sites over Zenoh with the 7-joint arm under gravity
//! (`mbfc run --config config/panda.toml --config config/remote.toml`): the
//! operator's hand as an impedance, 100 ms round trip, TDPA on both sites.
//! The remote bands of the planar arm (tests/bridge.rs) hold on the Panda,
//! with its own impact (it is about twice the planar arm's) below the
//! supervisor's force limit, and the steady force is the offline run's.

mod common;

use common::{run_mbfc, scratch_dir, unique_domain, workspace_root};
use serde_json::Value;

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn the_panda_across_two_sites_at_100_ms_with_the_hand_and_tdpa_keeps_contact() {
    let root = workspace_root();
    let panda = root.join("config/panda.toml").to_string_lossy().to_string();
    let remote = root
        .join("config/remote.toml")
        .to_string_lossy()
        .to_string();
    let d = unique_domain("remote-panda");
    let dir = scratch_dir("remote-panda");
    let sets = [
        "network.round_trip_ms=100".to_string(),
        "master.hand=\"impedance\"".to_string(),
        "network.tdpa=true".to_string(),
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={d}m"),
        format!("bridge.listen=[\"unixsock-stream/bridge-{d}.sock\"]"),
        format!("bridge.key_prefix=\"mbfc/{d}\""),
    ];
    let mut args: Vec<String> = ["run", "--config", &panda, "--config", &remote, "--out"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push(dir.to_string_lossy().to_string());
    for s in &sets {
        args.extend(["--set".to_string(), s.clone()]);
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run_mbfc(&refs);
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
    )
    .expect("summary.json parses");
    assert_eq!(summary["ok"], true, "{summary}");
    assert_eq!(summary["tdpa"], true, "{summary}");
    let fig = &summary["figures"];
    let ch = &summary["channel"];
    assert_eq!(ch["contact_breaks_after_2s"], 0, "{ch}");
    assert!(
        f(ch, "peak_fe_n") <= 250.0,
        "below the supervisor's limit: {ch}"
    );
    assert!(f(ch, "fe_std_last_2s_n") <= 0.5, "{ch}");
    assert!(f(fig, "steady_error_pct").abs() < 5.0, "{fig}");
    assert!(f(fig, "energy_min_j") >= -1e-3, "{fig}");
    assert!(f(ch, "excess_max_master_j") <= 1e-9, "{ch}");
    assert!(f(ch, "excess_max_slave_j") <= 1e-9, "{ch}");
    let timing = &summary["timing"];
    assert_eq!(timing["allocations_after_start"], 0, "{timing}");

    // The steady force the offline experiment gives for the same layers.
    let mut offline: Vec<String> = [
        "experiment",
        "telerobotic",
        "--controller",
        "matched",
        "--json",
        "--config",
        &panda,
        "--config",
        &remote,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for s in &sets[..3] {
        offline.extend(["--set".to_string(), s.clone()]);
    }
    let refs: Vec<&str> = offline.iter().map(String::as_str).collect();
    let o = run_mbfc(&refs);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let fd_offline = f(&v[0], "fd_steady_n");
    let fd = f(fig, "fd_steady_n");
    assert!(
        (fd / fd_offline - 1.0).abs() <= 0.1,
        "steady Fd online {fd} N, offline {fd_offline} N"
    );
    for l in summary["links"].as_array().expect("links") {
        assert!((95.0..=160.0).contains(&f(l, "rtt_ms")), "{l}");
    }
}
