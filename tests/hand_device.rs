//! A haptic device as the operator's hand (`master.hand = "device"`): the
//! simulated device of examples/haptic_device.rs (run as the hidden `mbfc
//! hand-sim`) publishes the hand on the master site's domain and renders
//! the master's answers, across two sites at 100 ms round trip with TDPA.
//! Both sides of the exchange are in the master site's log, read back by
//! the Python `mcap` reader.

mod common;

use common::{mcap_check, mcap_check_with, scratch_dir, unique_domain};
use serde_json::Value;
use std::time::{Duration, Instant};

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
/// The master site's log.mcap has what the device sent and what the master
/// told it to display, as an independent reader decodes them.
#[test]
fn a_haptic_device_drives_a_two_site_run_and_a_silent_one_is_held() {
    let dir = scratch_dir("hand-device");
    let d = unique_domain("device");
    let master_domain = format!("{d}m");
    let sets = [
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={master_domain}"),
        format!("bridge.listen=[\"unixsock-stream/bridge-{d}.sock\"]"),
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
    let args = common::remote_run_args(&out, &[], &sets);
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
    // The device reads only the newest answer (an older one is overwritten,
    // by design), so it counts the cycles that found a fresh one: on a busy
    // machine 79 % of them were seen; every other one is the bound.
    assert!(answers >= 0.5 * sent, "{dev_log}");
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
    // The device is the master's impedance hand (examples/haptic_device.rs:
    // the same OperatorHand pulled along the same profile); the offline
    // telerobotic run of this same config (delay line, TDPA, hand) is the
    // reference for its steady Fd. 10 %: the online run's clocks and the
    // device's own 1 kHz loop are not the offline step's.
    let fd = f(fig, "fd_steady_n");
    let offline = offline_fd_steady(&sets);
    assert!(
        (fd / offline - 1.0).abs() <= 0.1,
        "steady Fd {fd} N online, {offline} N offline: {fig}"
    );
    assert!(f(fig, "energy_min_j") >= -1e-3, "{fig}");
    assert!(f(ch, "excess_max_master_j") <= 1e-9, "{ch}");
    assert!(f(ch, "excess_max_slave_j") <= 1e-9, "{ch}");

    check_the_hand_channels(&out, sent, answers, peak);
}

/// Steady Fd of the offline telerobotic experiment on config/remote.toml with `sets`.
fn offline_fd_steady(sets: &[String]) -> f64 {
    let c = mbfc_config::Loader::new()
        .file(common::workspace_root().join("config/remote.toml"))
        .overrides(sets)
        .load()
        .expect("the run's config loads");
    let wall = mbfc_scenario::WallGeometry::from_config(&c);
    let figures = mbfc_scenario::run_telerobotic(&c, c.control.controller)
        .expect("the offline run")
        .figures(&wall);
    figures.fd_steady_n.expect("an offline steady Fd")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| {
            x.as_f64()
                .unwrap_or_else(|| panic!("not a finite number: {x}"))
        })
        .collect()
}

/// Messages of `topic` the logger's gap records say are missing.
fn missing(c: &Value, topic: &str) -> f64 {
    let gap = mbfc_logformat::GapKind::Gap as u64;
    c["gaps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["topic"] == topic && g["kind"] == gap)
        .map(|g| g["missing"].as_f64().unwrap())
        .sum()
}

fn norm2(v: &[f64]) -> f64 {
    v[0].hypot(v[1])
}

/// The hand channels of the master site's log, read by tests/mcap_check.py.
fn check_the_hand_channels(out: &std::path::Path, sent: f64, answers: f64, peak: f64) {
    let device_code = mbfc_protocol::HandSource::Device as u64;
    let c = mcap_check_with(
        &out.join("master/log.mcap"),
        &[],
        &["/master/hand_device", "/master/hand"],
    );
    assert_eq!(c["complete"], true, "{}", c["error"]);
    for topic in ["/master/hand_device", "/master/hand"] {
        let ch = &c["channels"][topic];
        assert_eq!(ch["schema_name"], "mbfc.v1.HandState", "{topic}: {ch}");
        assert_eq!(
            ch["metadata"]["iceoryx2_service"],
            if topic == "/master/hand" {
                mbfc_protocol::MASTER_HAND.service
            } else {
                mbfc_protocol::HAND_DEVICE.service
            },
            "{topic}"
        );
        assert_eq!(ch["undecodable"], 0, "{topic}: {}", ch["first_error"]);
        assert_eq!(ch["log_time_mismatch"], 0, "{topic}");
        assert_eq!(
            c["indexed"]["counts"][topic], ch["count"],
            "{topic}: Foxglove's path finds the same"
        );
    }
    let messages = |topic: &str| -> Vec<Value> {
        c["channels"][topic]["messages"]
            .as_array()
            .unwrap_or_else(|| panic!("no {topic} messages"))
            .clone()
    };
    let device = messages("/master/hand_device");
    let hand = messages("/master/hand");

    // Every sample the device sent (it starts after the logger, at the
    // master's first answer) is in the file or in a gap record, in order.
    let in_file = device.len() as f64;
    assert_eq!(
        in_file + missing(&c, "/master/hand_device"),
        sent,
        "the device said it sent {sent}"
    );
    assert!(in_file >= 0.9 * sent, "{in_file} of {sent} in the file");
    assert_eq!(device[0]["seq"], 1, "from the device's first sample");
    assert!(
        device
            .windows(2)
            .all(|w| w[0]["seq"].as_u64() < w[1]["seq"].as_u64())
    );
    // As the device sent them: from a device, planar, finite, in metres.
    for m in &device {
        assert_eq!(m["source"], device_code, "{m}");
        assert_eq!(m["task_dim"], 2, "{m}");
        let x = floats(&m["x"]);
        assert!(x.iter().all(|v| v.abs() < 2.0), "{m}");
        floats(&m["xd"]);
        floats(&m["force"]);
    }
    // It started at rest where the master held the hand (the arm's end).
    assert!(norm2(&floats(&device[0]["x"])) > 0.1, "{}", device[0]);
    assert!(norm2(&floats(&device[0]["xd"])) < 0.05, "{}", device[0]);

    // The master answered once a cycle for the whole run, as the device's
    // master: at least what the device received, at about 1 kHz.
    let answered = hand.len() as f64;
    assert!(
        answered + missing(&c, "/master/hand") >= answers,
        "{answered} answers, the device received {answers}"
    );
    let t = |m: &Value| m["t_ns"].as_f64().unwrap();
    let span_s = (t(&hand[hand.len() - 1]) - t(&hand[0])) * 1e-9;
    assert!(span_s > 5.0, "{span_s} s of answers");
    // Once a servo cycle, 1000 a second nominally. Only a rate that is
    // plainly wrong fails: a tenth of nominal (a VM stalled for seconds
    // still answers more) to twice nominal (answering twice a cycle).
    assert!(
        (100.0..=2000.0).contains(&(answered / span_s)),
        "{answered} answers in {span_s:.1} s"
    );
    assert!(hand.iter().all(|m| m["source"] == device_code));
    let peak_answer = hand
        .iter()
        .map(|m| norm2(&floats(&m["force"])))
        .fold(0.0, f64::max);
    assert!(
        peak_answer >= peak - 0.01 && peak_answer <= 50.0,
        "the largest force answered {peak_answer} N, the device's peak {peak} N"
    );

    // What the device rendered is what the master told it to display: each
    // sample's force is that of the answer it names (force_seq; f32 in the log).
    let by_force_seq: std::collections::HashMap<u64, Vec<f64>> = hand
        .iter()
        .map(|m| (m["force_seq"].as_u64().unwrap(), floats(&m["force"])))
        .collect();
    let (mut matched, mut answered_samples) = (0, 0);
    for m in device.iter().filter(|m| m["force_seq"].as_u64() > Some(0)) {
        answered_samples += 1;
        if let Some(f) = by_force_seq.get(&m["force_seq"].as_u64().unwrap()) {
            let rendered = floats(&m["force"]);
            assert!(
                (rendered[0] - f[0]).abs() < 1e-4 && (rendered[1] - f[1]).abs() < 1e-4,
                "the device rendered {rendered:?}, the master answered {f:?}: {m}"
            );
            matched += 1;
        }
    }
    assert!(
        matched as f64 >= 0.99 * answered_samples as f64
            && answered_samples as f64 >= 0.9 * in_file,
        "{matched} of {answered_samples} rendered forces found among the answers"
    );

    // When the device fell silent the master held its hand: at rest, where
    // the device last was (past master.device_lost_ms, 20 ms).
    let last = &device[device.len() - 1];
    let silent = t(last) + 50e6;
    let held: Vec<&Value> = hand.iter().filter(|m| t(m) > silent).collect();
    assert!(
        held.len() > 1000,
        "{} answers after the device stopped",
        held.len()
    );
    let x_last = floats(&last["x"]);
    for m in &held {
        assert_eq!(floats(&m["xd"]), [0.0; 3], "held at rest: {m}");
        let x = floats(&m["x"]);
        assert!(
            (x[0] - x_last[0]).abs() < 1e-6 && (x[1] - x_last[1]).abs() < 1e-6,
            "held at {x_last:?}: {m}"
        );
    }

    // The slave site has no hand: its log has the channels, empty.
    let s = mcap_check(&out.join("slave/log.mcap"), &[]);
    for topic in ["/master/hand_device", "/master/hand"] {
        assert_eq!(s["channels"][topic]["count"], 0, "{topic}");
    }
}
