//! The live view against a client that is not ours (tests/live_client.py:
//! the Python `websockets` package, messages decoded with the protobuf
//! schemas the server advertises), during a real `mbfc run --live`; and
//! the shipped Foxglove layout checked against the log's real channels.
//!
//! No timing is asserted: counts against what the rate limit lets through,
//! and the log's own gap accounting.

use mbfc_logformat::schema::{Kind, MessageDesc};
use mbfc_logformat::{DATA_TOPICS, FloatWidth, VIEW_TOPICS};
mod common;

use common::{scratch_dir, spawn, unique_domain, workspace_root};
use mbfc_system::Proc;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

/// A port nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// `mbfc run --live` in its own domain and port, for `duration` s.
fn live_run(dir: &Path, tag: &str, duration: f64, port: u16) -> Proc {
    live_run_of("config/sim.toml", dir, tag, duration, port)
}

/// [`live_run`] on the configuration file `config`.
fn live_run_of(config: &str, dir: &Path, tag: &str, duration: f64, port: u16) -> Proc {
    let domain = format!("ipc.domain={}", unique_domain(tag));
    let address = format!("live.address=\"127.0.0.1:{port}\"");
    let out = dir.join("run");
    spawn(
        &[
            "run",
            "--config",
            config,
            "--set",
            &domain,
            "--set",
            &address,
            "--live",
            "--duration",
            &duration.to_string(),
            "--out",
            &out.to_string_lossy(),
        ],
        &dir.join("mbfc-run.log"),
    )
}

fn client(port: u16, topics: &[&str], seconds: f64, stall: f64) -> Value {
    let mut cmd = common::venv::python_command();
    cmd.arg(workspace_root().join("tests/live_client.py"))
        .arg(format!("ws://127.0.0.1:{port}"))
        .args(["--topics", &topics.join(",")])
        .args(["--seconds", &seconds.to_string()])
        .args(["--wait-for", "/servo/state"])
        .args(["--stall", &stall.to_string()]);
    common::python_json(cmd, "live_client.py")
}

fn wait_success(p: &mut Proc, what: &str) {
    let status = p
        .wait_timeout(Duration::from_secs(90))
        .unwrap_or_else(|| panic!("{what} did not exit:\n{}", p.log_text()));
    assert!(status.success(), "{what}: {status:?}\n{}", p.log_text());
}

fn summary(dir: &Path) -> Value {
    let path = dir.join("run/log.mcap.summary.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

const PERIOD_NS: u64 = 10_000_000; // live.rate_hz = 100 by default

#[test]
fn a_foreign_client_gets_what_the_rate_limit_lets_through() {
    // The venv first: made on first use, it must not eat the run's time.
    let _ = common::venv::python();
    let dir = scratch_dir("live-client");
    let port = free_port();
    let mut run = live_run(&dir, "live", 12.0, port);
    let topics = ["/servo/state", "/tf", "/scene/forces", "/scene/arm", "/log"];
    let c = client(port, &topics, 5.0, 0.0);
    wait_success(&mut run, "mbfc run --live");

    assert_eq!(c["subprotocol"], "foxglove.sdk.v1");
    let adv = &c["advertised"]["/servo/state"];
    assert_eq!(adv["encoding"], "protobuf", "{adv}");
    assert_eq!(adv["schemaName"], "mbfc.v4.ServoState");
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene/forces", "foxglove.SceneUpdate"),
        ("/scene/arm", "foxglove.SceneUpdate"),
        ("/log", "foxglove.Log"),
    ] {
        assert_eq!(c["advertised"][topic]["schemaName"], schema, "{topic}");
    }
    for topic in DATA_TOPICS {
        assert!(
            c["advertised"].get(topic).is_some(),
            "{topic} not advertised"
        );
    }

    let st = &c["topics"]["/servo/state"];
    assert_eq!(st["decode_errors"], 0, "{}", st["first_error"]);
    let t: Vec<u64> = st["t_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    // What the rate limit lets through: one state per 10 ms slot of the servo's clock.
    let slots = t.last().unwrap() / PERIOD_NS - t[0] / PERIOD_NS + 1;
    let distinct: BTreeSet<u64> = t.iter().map(|t| t / PERIOD_NS).collect();
    assert_eq!(
        distinct.len(),
        t.len(),
        "two states in one 10 ms slot: the limit leaked"
    );
    let got = t.len() as u64;
    // Nominally all of them arrive (the share is printed below). On a VM
    // that stalls a client can fall behind: half is the bound, which a
    // limit that lets one state through per two slots, or a stream that
    // stops, still fails.
    assert!(
        got as f64 >= 0.5 * slots as f64,
        "{got} states received of {slots} the limit let through"
    );
    assert!(slots >= 450, "{slots} slots in 5 s: the window was short");
    eprintln!(
        "live: /servo/state {got} received of {slots} the rate limit let through ({:.2} %), /tf {}, /scene/forces {}",
        100.0 * got as f64 / slots as f64,
        c["topics"]["/tf"]["count"],
        c["topics"]["/scene/forces"]["count"]
    );
    let seqs = st["seqs"].as_array().unwrap();
    assert!(
        seqs.windows(2).all(|w| w[1].as_u64() > w[0].as_u64()),
        "in order"
    );

    let tf = &c["topics"]["/tf"];
    assert_eq!(tf["decode_errors"], 0, "{}", tf["first_error"]);
    assert!(
        tf["count"].as_u64().unwrap() as f64 >= 0.99 * slots as f64,
        "{} transforms of {slots}",
        tf["count"]
    );
    assert_eq!(tf["frames"], serde_json::json!(["link1", "link2", "tool"]));
    let forces = &c["topics"]["/scene/forces"];
    assert!(forces["count"].as_u64().unwrap() as f64 >= 0.99 * slots as f64);
    assert_eq!(forces["arrows"], 2, "Fd and Fe");
    let arm = &c["topics"]["/scene/arm"];
    assert!(arm["count"].as_u64().unwrap() >= 4, "every second: {arm}");
    assert_eq!(
        arm["entities"],
        // Every link of config/robots/planar2.urdf with its visuals, and the wall.
        serde_json::json!(["base", "link1", "link2", "tool", "wall"])
    );

    // The file kept everything and the same 3D channels.
    let s = summary(&dir);
    assert_eq!(s["gaps"], 0, "{s}");
    assert!(s["view_messages"].as_u64().unwrap() > 200, "{s}");
    let log = std::fs::read_to_string(dir.join("run/logger.log")).unwrap();
    assert!(
        log.contains(&format!("live view on ws://127.0.0.1:{port}")),
        "{log}"
    );
}

#[test]
fn a_stalled_client_costs_the_log_nothing() {
    let _ = common::venv::python();
    let dir = scratch_dir("live-stall");
    let port = free_port();
    let mut run = live_run(&dir, "livestall", 14.0, port);
    // Subscribed to everything, then not reading for 10 s.
    let mut topics: Vec<&str> = DATA_TOPICS.to_vec();
    topics.extend(VIEW_TOPICS);
    let c = client(port, &topics, 1.0, 10.0);
    wait_success(&mut run, "mbfc run --live with a stalled client");
    assert_eq!(c["stalled_s"], 10.0);

    let s = summary(&dir);
    let st = &s["topics"]["/servo/state"];
    assert_eq!(
        (&s["gaps"], &s["missing"], &s["queue_dropped"]),
        (&Value::from(0), &Value::from(0), &Value::from(0)),
        "{s}"
    );
    assert_eq!(st["received"], st["in_file"], "{s}");
    assert!(st["in_file"].as_u64().unwrap() > 12_000, "{s}");
    let (first, last) = (
        st["first_seq"].as_u64().unwrap(),
        st["last_seq"].as_u64().unwrap(),
    );
    assert_eq!(
        last - first + 1,
        st["in_file"].as_u64().unwrap(),
        "contiguous: {s}"
    );
}

/// The field at `path` (`fd[0]`, `lateness.p999`) of a message, if it exists.
fn has_field(desc: &MessageDesc, path: &str) -> bool {
    let mut d = desc;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let name = part.split('[').next().unwrap();
        let Some(f) = d.field(name) else {
            return false;
        };
        if part.contains('[') != f.repeated {
            return false;
        }
        match &f.kind {
            Kind::Message(m) => d = m,
            _ => return i == parts.len() - 1,
        }
    }
    true
}

#[test]
fn the_layout_names_real_panels_topics_and_fields() {
    let path = workspace_root().join("config/foxglove/mbfc.json");
    let text = std::fs::read_to_string(&path).expect("config/foxglove/mbfc.json");
    let layout: Value = serde_json::from_str(&text).expect("the layout is JSON");
    let configs = layout["configById"].as_object().expect("configById");
    // Every panel in the tree has a config, every config is in the tree.
    fn leaves(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::String(s) => out.push(s.clone()),
            Value::Object(o) => {
                for k in ["first", "second"] {
                    leaves(&o[k], out);
                }
                assert!(
                    matches!(o["direction"].as_str(), Some("row" | "column")),
                    "{v}"
                );
            }
            other => panic!("not a layout node: {other}"),
        }
    }
    let mut panels = Vec::new();
    leaves(&layout["layout"], &mut panels);
    let in_tree: BTreeSet<&str> = panels.iter().map(String::as_str).collect();
    let configured: BTreeSet<&str> = configs.keys().map(String::as_str).collect();
    assert_eq!(in_tree, configured);
    let kinds: BTreeSet<&str> = panels
        .iter()
        .map(|p| p.split('!').next().unwrap())
        .collect();
    assert_eq!(
        kinds,
        ["3D", "Log", "Plot", "StateTransitions"]
            .into_iter()
            .collect(),
        "the 3D view, Fd and Fe against time, the supervisor's state, the lateness, the log lines"
    );

    let schemas = mbfc_logformat::data_schemas(FloatWidth::F32);
    let desc_of = |topic: &str| {
        DATA_TOPICS
            .iter()
            .position(|t| *t == topic)
            .map(|i| &schemas[i].desc)
    };
    let mut paths = Vec::new();
    for (id, cfg) in configs {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            paths.push((id.clone(), p["value"].as_str().unwrap().to_string()));
        }
        for topic in cfg["topics"].as_object().into_iter().flat_map(|o| o.keys()) {
            assert!(
                VIEW_TOPICS.contains(&topic.as_str()),
                "{id}: {topic} is no 3D channel"
            );
        }
        if let Some(t) = cfg.get("topicToRender") {
            assert_eq!(t, mbfc_logformat::LOG_TOPIC, "{id}");
        }
    }
    for (id, p) in &paths {
        let (topic, field) = p
            .split_once('.')
            .unwrap_or_else(|| panic!("{id}: {p} has no field"));
        let desc = desc_of(topic).unwrap_or_else(|| panic!("{id}: {topic} is not a channel"));
        assert!(has_field(desc, field), "{id}: {topic} has no field {field}");
    }
    for wanted in [
        "/servo/state.fd[0]",
        "/servo/state.fe[0]",
        "/supervisor/status.state",
        "/servo/state.lateness_ns",
    ] {
        assert!(
            paths.iter().any(|(_, p)| p == wanted),
            "{wanted} not plotted"
        );
    }
    let three_d = &configs["3D!arm"];
    assert_eq!(three_d["followTf"], "base");
}

/// The 7-joint arm in the live view: a foreign client gets a `/tf` frame
/// for every link of config/robots/panda.urdf but its base (the root), base
/// to tool, and the tool's frame; `/scene/arm` has an entity per link (its
/// URDF visuals) and the table.
#[test]
fn a_foreign_client_sees_every_link_of_the_panda() {
    let _ = common::venv::python();
    let urdf = std::fs::read_to_string(workspace_root().join("config/robots/panda.urdf"))
        .expect("the Panda's URDF");
    let links: Vec<String> = urdf
        .split("<link name=\"")
        .skip(1)
        .filter_map(|rest| rest.split('"').next().map(str::to_string))
        .collect();
    assert_eq!(links.len(), 13, "{links:?}");
    let dir = scratch_dir("live-panda");
    let port = free_port();
    let mut run = live_run_of("config/panda.toml", &dir, "livepanda", 8.0, port);
    let c = client(port, &["/tf", "/scene/arm", "/servo/state"], 3.0, 0.0);
    wait_success(&mut run, "mbfc run --config config/panda.toml --live");

    let tf = &c["topics"]["/tf"];
    assert_eq!(tf["decode_errors"], 0, "{}", tf["first_error"]);
    assert!(tf["count"].as_u64().unwrap() > 0, "{tf}");
    let mut frames: Vec<String> = links
        .iter()
        .filter(|l| *l != "panda_link0")
        .cloned()
        .collect();
    frames.push("tool".to_string());
    let got: BTreeSet<String> = tf["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .map(|f| f.as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(got, frames.into_iter().collect::<BTreeSet<_>>());
    let arm = &c["topics"]["/scene/arm"];
    let mut entities: BTreeSet<String> = links.into_iter().collect();
    entities.insert("wall".to_string());
    let got: BTreeSet<String> = arm["entities"]
        .as_array()
        .expect("entities")
        .iter()
        .map(|e| e.as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(got, entities, "{arm}");
}
