//! A haptic device as the operator's hand (`master.hand = "device"`): the
//! simulated device of examples/haptic_device.rs (run as the hidden `mbfc
//! hand-sim`) publishes the hand on the master site's domain and renders
//! the master's answers, across two sites at 100 ms round trip with TDPA.

mod common;

use common::{scratch_dir, unique_domain};
use serde_json::Value;
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The number after `label` in `text` ("received 1234 answers").
fn number_after(text: &str, label: &str) -> f64 {
    text.split(label)
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| {
            n.trim_end_matches(|c: char| !c.is_ascii_digit())
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no `{label}N` in:\n{text}"))
}

fn wait_for(p: &mut mbfc_system::Proc, what: &str, within: Duration, run: &mbfc_system::Proc) {
    let t0 = Instant::now();
    while !p.log_text().contains(what) {
        assert!(
            t0.elapsed() < within,
            "no `{what}` within {within:?}:\n{}\n--- run:\n{}",
            p.log_text(),
            run.log_text()
        );
        assert!(p.exited().is_none(), "{}", p.log_text());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The device drives the robot to the wall and holds a steady force through
/// the network with TDPA on; it received the master's answers (the force
/// after the master port's damper) at the servo's rate. When it stops
/// sending, the master says so once and holds the hand: the force stays.
#[test]
fn a_haptic_device_drives_a_two_site_run_and_a_silent_one_is_held() {
    let dir = scratch_dir("hand-device");
    let d = unique_domain("device");
    let master_domain = format!("{d}m");
    let port = free_port();
    let sets = [
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={master_domain}"),
        format!("bridge.listen=[\"tcp/127.0.0.1:{port}\"]"),
        format!("bridge.key_prefix=\"mbfc/{d}\""),
        "master.hand=\"device\"".to_string(),
        "network.tdpa=true".to_string(),
        "network.round_trip_ms=100".to_string(),
    ];
    // The device first: it waits for the master's first answer.
    let mut device = common::spawn(
        &["hand-sim", "--domain", &master_domain, "--seconds", "120"],
        &dir.join("device.log"),
    );
    let out = dir.join("run");
    let mut args: Vec<String> = vec![
        "run".into(),
        "--config".into(),
        "config/remote.toml".into(),
        "--out".into(),
        out.to_string_lossy().to_string(),
    ];
    for s in &sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut run = common::spawn(&refs, &dir.join("run.log"));

    wait_for(&mut device, "first answer", Duration::from_secs(60), &run);
    wait_for(&mut device, "system enabled", Duration::from_secs(60), &run);
    // The profile is over after 2 s; contact is steady well before 5 s.
    // Then the device goes silent for the rest of the 8 s run.
    std::thread::sleep(Duration::from_secs(5));
    let stopped = device.stop(Duration::from_secs(5));
    assert!(stopped.is_ok_and(|s| s.success()), "{}", device.log_text());
    let status = run.wait_timeout(Duration::from_secs(90));
    let run_log = run.log_text();
    assert!(status.is_some_and(|s| s.success()), "{run_log}");

    let dev_log = device.log_text();
    let sent = number_after(&dev_log, "sent ");
    let answers = number_after(&dev_log, "received ");
    // ~1 kHz for the ~5 s it ran with the system enabled (and the start-up before).
    assert!(sent >= 4_000.0, "{dev_log}");
    assert!(answers >= 4_000.0, "{dev_log}");
    assert!(number_after(&dev_log, "force_seq ") > 0.0, "{dev_log}");
    // It displayed the contact's force: newtons, within what the device can.
    let peak = number_after(&dev_log, "peak force ");
    assert!((1.0..=50.0).contains(&peak), "{dev_log}");

    let master = std::fs::read_to_string(out.join("master/master.log")).expect("master.log");
    assert!(master.contains("device connected"), "{master}");
    assert_eq!(
        master.matches("device lost").count(),
        1,
        "the master says once that the device is lost:\n{master}"
    );
    assert!(!master.contains("refused"), "{master}");

    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary.json parses");
    assert_eq!(summary["ok"], true, "{summary}");
    assert_eq!(summary["tdpa"], true, "{summary}");
    let fig = &summary["figures"];
    let ch = &summary["channel"];
    // It reached the wall and pressed on it…
    assert!(f(fig, "impact_peak_n") > 5.0, "{fig}");
    assert!(f(ch, "peak_fe_n") <= 150.0, "{ch}");
    assert_eq!(ch["contact_breaks_after_2s"], 0, "{ch}");
    // …with a steady force, held while the device was silent (the last 2 s).
    assert!(f(ch, "fe_std_last_2s_n") <= 0.5, "{ch}");
    // The master's own impedance hand (the device's model) gives 5.29 N here.
    let fd = f(fig, "fd_steady_n");
    assert!((fd / 5.29 - 1.0).abs() <= 0.1, "steady Fd {fd} N: {fig}");
    assert!(f(fig, "energy_min_j") >= -1e-3, "{fig}");
    assert!(f(ch, "excess_max_master_j") <= 1e-9, "{ch}");
    assert!(f(ch, "excess_max_slave_j") <= 1e-9, "{ch}");
}
