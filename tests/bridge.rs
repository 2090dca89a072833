//! Teleoperation across two sites through Zenoh, both sites on this PC in
//! two iceoryx2 domains with a bridge each (`mbfc run --config
//! config/remote.toml`): the paper's bands through the network, the bridges'
//! faults, and an independent reader of the wire encoding.

mod common;

use common::{run_mbfc, scratch_dir, unique_domain, workspace_root};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// One two-site system at a time: each runs a real-time servo on the same CPU.
static RUNS: Mutex<()> = Mutex::new(());

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// `--set`s that give a two-site run its own domains, socket and keys; the
/// socket's name (in the private runtime directory).
fn isolated(tag: &str) -> (Vec<String>, String, String) {
    let d = unique_domain(tag);
    let socket = format!("bridge-{d}.sock");
    let prefix = format!("mbfc/{d}");
    let sets = vec![
        format!("ipc.domain={d}"),
        format!("bridge.master_domain={d}m"),
        format!("bridge.listen=[\"unixsock-stream/{socket}\"]"),
        format!("bridge.key_prefix=\"{prefix}\""),
    ];
    (sets, prefix, socket)
}

fn remote_run(tag: &str, out: &Path, extra: &[&str]) -> (std::process::Output, Value) {
    let (sets, _, _) = isolated(tag);
    // `extra` last: a test's own --set wins over the isolation's.
    let mut args = common::remote_run_args(out, &[], &sets);
    args.extend(extra.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = run_mbfc(&refs);
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .map(|t| serde_json::from_str(&t).expect("summary.json parses"))
        .unwrap_or(Value::Null);
    (output, summary)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn text(out: &std::process::Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// At 0 ms added delay the paper's telerobotic bands hold through the
/// network, within the tolerances of tests/run.rs; the summary has both
/// bridges' view of the link, each site's logs are in the run folder.
#[test]
fn two_sites_through_zenoh_meet_the_papers_bands_at_zero_added_delay() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    // The coupling at the slave site with the paper's position-source
    // master, without and with the passivity controllers.
    for (controller, tdpa) in [("matched", false), ("point-mass", false), ("matched", true)] {
        let dir = scratch_dir(&format!("remote-{controller}-{tdpa}"));
        let set = format!("control.controller={controller}");
        let tdpa_set = format!("network.tdpa={tdpa}");
        let (out, summary) = remote_run("remote", &dir, &["--set", &set, "--set", &tdpa_set]);
        assert!(out.status.success(), "{controller}:\n{}", text(&out));
        assert_eq!(summary["ok"], true, "{summary}");
        assert_eq!(summary["states_missing"], 0, "{summary}");
        for file in [
            "summary.json",
            "slave/config.toml",
            "slave/timing.json",
            "slave/servo.log",
            "slave/supervisor.log",
            "slave/bridge.log",
            "slave/log.mcap",
            "master/config.toml",
            "master/master.log",
            "master/bridge.log",
            "master/log.mcap",
        ] {
            assert!(
                dir.join(file).exists(),
                "{file} missing from the run folder"
            );
        }
        let fig = &summary["figures"];
        let peak = f(fig, "impact_peak_n");
        assert!((40.0..=90.0).contains(&peak), "{controller}: peak {peak} N");
        let fd = f(fig, "fd_steady_n");
        assert!((6.0..=7.0).contains(&fd), "{controller}: steady Fd {fd} N");
        assert!(
            f(fig, "steady_error_pct").abs() < 2.0,
            "{controller}: {fig}"
        );
        assert_eq!(fig["contact_breaks_after_1s"], 0, "{controller}: {fig}");
        assert!(f(fig, "energy_min_j") >= -1e-3, "{controller}: {fig}");
        let links = summary["links"].as_array().expect("links");
        assert_eq!(links.len(), 2, "{summary}");
        for l in links {
            assert_eq!(l["peer"], "up", "{l}");
            assert!(l["rtt_samples"].as_u64().unwrap() >= 5, "{l}");
            // The round-trip figure is benches/bridge_latency's (sub-ms here).
            // This is a bound only a broken measurement trips (a unit off by
            // 1000, a stale or never-updated sample): positive, under 250 ms.
            let rtt = f(l, "rtt_ms");
            assert!(rtt > 0.0 && rtt < 250.0, "{l}");
            assert_eq!(l["refused"], 0, "{l}");
            assert!(l["forwarded"].as_u64().unwrap() > 5000, "{l}");
        }
        let transitions = summary["transitions"].as_array().unwrap();
        assert!(
            transitions
                .iter()
                .all(|t| t["to"] != "Fault" && t["to"] != "SafeStop"),
            "{summary}"
        );
    }
}

/// As on two PCs: `mbfc run --config config/remote-slave.toml` and, started
/// later and apart, `mbfc run --config config/remote-master.toml`, each with
/// its own run folder; the hand at the master site, TDPA at both (as
/// shipped). The slave site waits for the master, then the paper's bands
/// hold with the hand's steady force.
#[test]
fn each_site_runs_alone_as_on_two_pcs() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("twopc");
    let socket = format!("unixsock-stream/bridge-{d}.sock");
    let prefix = format!("key_prefix=\"mbfc/{d}\"");
    let slave_dir = scratch_dir("twopc-slave");
    let master_dir = scratch_dir("twopc-master");
    let site = |config: &str, dir: &Path, sets: Vec<String>| {
        let mut args: Vec<String> = vec![
            "run".into(),
            "--config".into(),
            config.into(),
            "--out".into(),
            dir.to_string_lossy().to_string(),
            "--set".into(),
            "master.hand=\"impedance\"".into(),
            "--set".into(),
            format!("bridge.{prefix}"),
        ];
        for s in sets {
            args.extend(["--set".to_string(), s]);
        }
        args
    };
    let slave_args = site(
        "config/remote-slave.toml",
        &slave_dir,
        vec![
            format!("ipc.domain={d}"),
            format!("bridge.listen=[\"{socket}\"]"),
        ],
    );
    let master_args = site(
        "config/remote-master.toml",
        &master_dir,
        vec![
            format!("ipc.domain={d}m"),
            format!("bridge.connect=[\"{socket}\"]"),
        ],
    );
    let slave = std::thread::spawn(move || {
        let refs: Vec<&str> = slave_args.iter().map(String::as_str).collect();
        run_mbfc(&refs)
    });
    // The operator's PC comes up later.
    std::thread::sleep(std::time::Duration::from_secs(2));
    let refs: Vec<&str> = master_args.iter().map(String::as_str).collect();
    let master = run_mbfc(&refs);
    let slave = slave.join().expect("slave site");
    assert!(slave.status.success(), "slave site:\n{}", text(&slave));
    assert!(master.status.success(), "master site:\n{}", text(&master));
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(slave_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["tdpa"], true, "{summary}");
    let fig = &summary["figures"];
    let fd = f(fig, "fd_steady_n");
    assert!((fd / 4.87 - 1.0).abs() < 0.05, "steady Fd {fd} N");
    assert!(f(fig, "steady_error_pct").abs() < 2.0, "{fig}");
    assert_eq!(
        summary["channel"]["contact_breaks_after_2s"], 0,
        "{summary}"
    );
    for dir in [&slave_dir, &master_dir] {
        assert!(dir.join("log.mcap").exists(), "{}", dir.display());
        assert!(dir.join("bridge.log").exists(), "{}", dir.display());
    }
    assert!(master_dir.join("master.log").exists());
    assert!(slave_dir.join("servo.log").exists());
}

/// An unstable run fails, and a supervisor transition names the limit that tripped.
fn assert_stopped_saying_why(out: &std::process::Output, summary: &Value) {
    assert!(
        !out.status.success(),
        "an unstable run passed:\n{}",
        text(out)
    );
    let failures = summary["failures"].to_string();
    assert!(
        failures.contains("Fault") || failures.contains("SafeStop"),
        "{summary}"
    );
    let said = summary["transitions"].as_array().unwrap().iter().any(|t| {
        let r = t["reason"].as_str().unwrap_or("");
        r.contains("force") || r.contains("passivity") || r.contains("joint speed")
    });
    assert!(
        said,
        "no transition names the limit that tripped: {summary}"
    );
}

/// At 100 ms round trip the coupling computed at the master site (the
/// textbook setup, `network.coupling = "master-site"`) is not passive: the
/// matched model bounces off the wall and the system stops it, saying why.
#[test]
fn at_100_ms_the_master_site_coupling_is_unsafe_and_the_system_says_so() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch_dir("remote-100ms");
    let (out, summary) = remote_run(
        "remote100",
        &dir,
        &[
            "--set",
            "network.round_trip_ms=100",
            "--set",
            "network.coupling=\"master-site\"",
            "--set",
            "network.tdpa=false",
            "--duration",
            "6",
        ],
    );
    assert_stopped_saying_why(&out, &summary);
    // The bridges measured the emulated round trip on their own clocks.
    for l in summary["links"].as_array().unwrap() {
        let rtt = f(l, "rtt_ms");
        assert!((95.0..=160.0).contains(&rtt), "{l}");
    }
}

/// The shipped architecture at 100 ms with the operator's hand as an
/// impedance and the matched model: without TDPA the loop through the hand
/// diverges and the system stops it; with TDPA on both sites (the servo's
/// port in its RT cycle, the master's on the hand) the offline bands hold.
#[test]
fn at_100_ms_with_a_hand_tdpa_keeps_the_two_site_run_stable() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let common = [
        "--set",
        "network.round_trip_ms=100",
        "--set",
        "master.hand=\"impedance\"",
    ];
    let dir = scratch_dir("remote-hand-off");
    let mut args = common.to_vec();
    args.extend(["--set", "network.tdpa=false"]);
    let (out, summary) = remote_run("hand-off", &dir, &args);
    assert_stopped_saying_why(&out, &summary);

    let dir = scratch_dir("remote-hand-on");
    let mut args = common.to_vec();
    args.extend(["--set", "network.tdpa=true"]);
    let (out, summary) = remote_run("hand-on", &dir, &args);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(summary["ok"], true, "{summary}");
    assert_eq!(summary["tdpa"], true, "{summary}");
    let fig = &summary["figures"];
    let ch = &summary["channel"];
    assert_eq!(ch["contact_breaks_after_2s"], 0, "{ch}");
    assert!(f(ch, "peak_fe_n") <= 150.0, "{ch}");
    assert!(f(ch, "hand_force_peak_n") <= 50.0, "{ch}");
    assert!(f(ch, "fe_std_last_2s_n") <= 0.5, "{ch}");
    assert!(f(fig, "steady_error_pct").abs() < 5.0, "{fig}");
    assert!(f(fig, "energy_min_j") >= -1e-3, "{fig}");
    // Each port delivered no more than the other put in plus what it dissipated.
    assert!(f(ch, "excess_max_master_j") <= 1e-9, "{ch}");
    assert!(f(ch, "excess_max_slave_j") <= 1e-9, "{ch}");
    assert!(
        f(ch, "dissipated_master_j") > 0.0,
        "the master's damper acted: {ch}"
    );
    // The servo's port ran in its RT thread without allocating or faulting a page.
    let timing = &summary["timing"];
    assert_eq!(timing["allocations_after_start"], 0, "{timing}");
    assert_eq!(timing["minor_faults_after_start"], 0, "{timing}");
    // Steady Fd within 25 % of the hand's 4.87 N at no delay.
    let fd = f(fig, "fd_steady_n");
    assert!((fd / 4.87 - 1.0).abs() <= 0.25, "steady Fd {fd} N");
    for l in summary["links"].as_array().unwrap() {
        assert!((95.0..=160.0).contains(&f(l, "rtt_ms")), "{l}");
    }
}

/// A client we did not write (Python eclipse-zenoh) subscribes to the slave
/// site's keys and decodes every message from docs/wire.md's tables alone;
/// the decoded states are the ones the slave site logged.
#[test]
fn an_independent_client_decodes_the_bridges_messages_from_the_documentation() {
    let python = common::venv::python();
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch_dir("remote-reader");
    let (sets, prefix, socket) = isolated("reader");
    let args = common::remote_run_args(&dir, &["--duration", "4"], &sets);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let run_log = dir.with_extension("log");
    let mut run = common::spawn(&refs, &run_log);
    // The slave site's bridge is up (it listens) once the run reports progress.
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(&run_log).is_ok_and(|t| t.contains("mbfc run: t ")) {
        assert!(run.exited().is_none(), "{}", run.log_text());
        assert!(t0.elapsed().as_secs() < 30, "{}", run.log_text());
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let reader = Command::new(python)
        .arg(workspace_root().join("tests/zenoh_reader.py"))
        .arg(workspace_root().join("docs/wire.md"))
        .arg(common::socket_endpoint(&socket))
        .arg(&prefix)
        // ServoState and SupervisorStatus both come at 1 kHz: about half each.
        .args(["1200", "10"])
        .output()
        .expect("run the reader");
    let status = run.wait_timeout(std::time::Duration::from_secs(60));
    assert!(
        reader.status.success(),
        "the reader failed:\n{}",
        text(&reader)
    );
    assert!(status.is_some_and(|s| s.success()), "{}", run.log_text());
    let msgs: Vec<Value> = String::from_utf8_lossy(&reader.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    let states: Vec<&Value> = msgs
        .iter()
        .filter(|m| m["key"] == format!("{prefix}/slave/servo_state"))
        .collect();
    assert!(
        states.len() >= 500,
        "{} states of {}",
        states.len(),
        msgs.len()
    );
    assert!(states.iter().all(|m| m["type"] == "mbfc::ServoState.v4"));
    assert!(
        msgs.iter().any(|m| m["type"] == "mbfc::SupervisorStatus.v1"
            && m["key"] == format!("{prefix}/slave/supervisor_status")),
        "no SupervisorStatus decoded"
    );
    // Consecutive sequence numbers from one sender: nothing lost on loopback.
    let seqs: Vec<u64> = states
        .iter()
        .map(|m| m["fields"]["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "not increasing");
    // The same states, field for field, as the slave site's own log has them.
    let log = mbfc_report::read_log(&dir.join("slave/log.mcap")).expect("the slave site's log");
    let logged: std::collections::HashMap<u64, &mbfc_report::log::StateRow> =
        log.states.iter().map(|s| (s.seq, s)).collect();
    let mut compared = 0;
    for m in &states {
        let fields = &m["fields"];
        let Some(s) = logged.get(&fields["seq"].as_u64().unwrap()) else {
            continue;
        };
        compared += 1;
        assert_eq!(fields["mode"].as_u64().unwrap(), s.mode as u64);
        assert_eq!(fields["task_dim"].as_u64().unwrap(), 2);
        for (name, want) in [("x", s.x), ("fe", s.fe), ("fd", s.fd)] {
            let got: Vec<f64> = fields[name]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() <= 1e-6 * w.abs().max(1.0),
                    "{name}: {g} vs {w}"
                );
            }
        }
    }
    assert!(compared >= 500, "only {compared} states found in the log");
}

/// A `tcp/` endpoint, loopback or not, is refused at load naming the field
/// (loopback is not private); with `allow_insecure` the bridge starts and warns.
#[test]
fn a_tcp_bridge_even_on_loopback_needs_a_waiver_and_says_it_is_insecure() {
    let out = run_mbfc(&[
        "bridge",
        "--set",
        "bridge.role=\"slave\"",
        "--set",
        "bridge.listen=[\"tcp/127.0.0.1:7447\"]",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bridge.listen")
            && err.contains("allow_insecure")
            && err.contains("unixsock-stream"),
        "{err}"
    );
    let out = run_mbfc(&[
        "bridge",
        "--set",
        "bridge.role=\"slave\"",
        "--set",
        "bridge.listen=[\"tcp/0.0.0.0:7447\"]",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bridge.listen") && err.contains("allow_insecure"),
        "{err}"
    );
    let out = run_mbfc(&[
        "bridge",
        "--set",
        "bridge.role=\"master\"",
        "--set",
        "bridge.connect=[\"tls/192.0.2.1:7447\"]",
        "--set",
        "bridge.tls_root_ca=\"/nonexistent/ca.pem\"",
        "--set",
        "bridge.tls_certificate=\"/nonexistent/master.pem\"",
        "--set",
        "bridge.tls_private_key=\"/nonexistent/master.key\"",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bridge.tls_root_ca") && err.contains("/nonexistent/ca.pem"),
        "{err}"
    );
    // Waived: it starts (listening on a free port of every interface) and warns.
    let d = unique_domain("insecure");
    let port = free_port();
    let log = scratch_dir("insecure").join("bridge.log");
    let set_d = format!("ipc.domain={d}");
    let set_l = format!("bridge.listen=[\"tcp/0.0.0.0:{port}\"]");
    let mut p = common::spawn(
        &[
            "bridge",
            "--set",
            &set_d,
            "--set",
            "bridge.role=\"slave\"",
            "--set",
            &set_l,
            "--set",
            "bridge.allow_insecure=true",
        ],
        &log,
    );
    let t0 = std::time::Instant::now();
    while !p.log_text().contains("slave site") && t0.elapsed().as_secs() < 20 {
        assert!(p.exited().is_none(), "{}", p.log_text());
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = p.stop(std::time::Duration::from_secs(5));
    let log = p.log_text();
    assert!(
        log.contains("WARNING") && log.contains(&format!("tcp/0.0.0.0:{port}")),
        "{log}"
    );
}

/// Make a CA and a site certificate for 127.0.0.1 with openssl, as the
/// README says (the site certificate signed by `signer`'s CA).
fn make_certs(dir: &Path, ca: &str, signer: &str) -> (PathBuf, PathBuf, PathBuf) {
    let sh = |script: &str| {
        let out = Command::new("sh")
            .arg("-c")
            .arg(script)
            .current_dir(dir)
            .output()
            .expect("openssl (package openssl) is needed");
        assert!(out.status.success(), "{script}:\n{}", text(&out));
    };
    for name in [ca, signer] {
        if !dir.join(format!("{name}.pem")).exists() {
            sh(&format!(
                "openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
                 -days 30 -subj '/CN=mbfc test {name}' -keyout {name}.key -out {name}.pem"
            ));
        }
    }
    sh(&format!(
        "openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
         -subj '/CN=mbfc site' -keyout site-{signer}.key -out site-{signer}.csr && \
         printf 'subjectAltName=IP:127.0.0.1\\nextendedKeyUsage=serverAuth,clientAuth\\n' > site.ext && \
         openssl x509 -req -in site-{signer}.csr -CA {signer}.pem -CAkey {signer}.key \
         -CAcreateserial -days 30 -extfile site.ext -out site-{signer}.pem"
    ));
    (
        dir.join(format!("{ca}.pem")),
        dir.join(format!("site-{signer}.pem")),
        dir.join(format!("site-{signer}.key")),
    )
}

/// Both sites over Zenoh's TLS with mutual authentication: certificates
/// signed by the CA both trust connect; a certificate of another CA does not.
#[test]
fn tls_with_certificates_of_the_labs_ca_connects_and_a_stranger_does_not() {
    let _g = RUNS.lock().unwrap_or_else(|e| e.into_inner());
    let certs = scratch_dir("tls-certs");
    for (signer, connects) in [("ca", true), ("stranger", false)] {
        let (ca, cert, key) = make_certs(&certs, "ca", signer);
        let dir = scratch_dir(&format!("tls-{signer}"));
        let (mut sets, _, _) = isolated("tls");
        let port = free_port();
        sets.retain(|s| !s.starts_with("bridge.listen"));
        sets.push(format!("bridge.listen=[\"tls/127.0.0.1:{port}\"]"));
        sets.push(format!("bridge.tls_root_ca=\"{}\"", ca.display()));
        sets.push(format!("bridge.tls_certificate=\"{}\"", cert.display()));
        sets.push(format!("bridge.tls_private_key=\"{}\"", key.display()));
        sets.push("run.startup_timeout_s=6".to_string());
        let args = common::remote_run_args(&dir, &["--duration", "2"], &sets);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = run_mbfc(&refs);
        let summary: Value = std::fs::read_to_string(dir.join("summary.json"))
            .map(|t| serde_json::from_str(&t).unwrap())
            .unwrap_or(Value::Null);
        if connects {
            assert!(out.status.success(), "{}", text(&out));
            let links = summary["links"].as_array().expect("links");
            assert!(links.iter().all(|l| l["peer"] == "up"), "{summary}");
            let log = std::fs::read_to_string(dir.join("slave/bridge.log")).unwrap();
            assert!(log.contains("TLS, mutual"), "{log}");
        } else {
            assert!(!out.status.success(), "a stranger's certificate connected");
            assert_eq!(summary["ok"], false, "{summary}");
            assert!(
                summary["failures"].to_string().contains("did not come up"),
                "{summary}"
            );
        }
    }
}
