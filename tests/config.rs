//! Configuration composition as a user meets it: the CAN configurations are
//! overlays of sim.toml, files layer in order, and `mbfc config show` says
//! where each value came from.

mod common;

use common::{run_mbfc, scratch_dir, workspace_root};
use mbfc_config::{Config, Loader};
use std::collections::BTreeMap;

/// Every leaf of a TOML table, by dotted key.
fn leaves(table: &toml::Table) -> BTreeMap<String, toml::Value> {
    fn walk(t: &toml::Table, prefix: &str, out: &mut BTreeMap<String, toml::Value>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => walk(t, &key, out),
                v => {
                    out.insert(key, v.clone());
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(table, "", &mut out);
    out
}

fn effective(file: &str) -> BTreeMap<String, toml::Value> {
    let c: Config = Loader::new()
        .file(workspace_root().join(file))
        .load()
        .unwrap_or_else(|e| panic!("{file}: {e}"));
    leaves(&toml::from_str(&c.to_toml()).unwrap())
}

#[test]
fn the_can_overlays_differ_from_sim_toml_only_where_they_say() {
    let sim = effective("config/sim.toml");
    let mut from_file = Loader::new()
        .file(workspace_root().join("config/sim.toml"))
        .load()
        .unwrap();
    // The one difference: the file's robot is the file beside it, the
    // built-in defaults' the copy built in.
    assert!(from_file.robot.urdf.ends_with("config/robots/planar2.urdf"));
    assert_eq!(Config::default().robot.urdf, "builtin:robots/planar2.urdf");
    from_file.robot.urdf = Config::default().robot.urdf;
    assert_eq!(
        from_file,
        Config::default(),
        "the built-in defaults are config/sim.toml"
    );
    for overlay in ["config/can-emulated.toml", "config/lab-can.toml"] {
        let text = std::fs::read_to_string(workspace_root().join(overlay)).unwrap();
        let mut own: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(
            own.remove("extends")
                .and_then(|v| v.as_str().map(String::from)),
            Some("sim.toml".to_string()),
            "{overlay} is an overlay of sim.toml"
        );
        let own = leaves(&own);
        assert!(
            (1..=8).contains(&own.len()),
            "{overlay} holds only what differs: {own:?}"
        );
        let can = effective(overlay);
        assert_eq!(
            can.keys().collect::<Vec<_>>(),
            sim.keys().collect::<Vec<_>>(),
            "{overlay}: the same keys as sim.toml"
        );
        for (key, value) in &can {
            match own.get(key) {
                Some(set) => assert_eq!(value, set, "{overlay}: {key} is what the overlay says"),
                None => assert_eq!(
                    value, &sim[key],
                    "{overlay}: {key} is not set by the overlay, so it is sim.toml's"
                ),
            }
        }
        assert_eq!(can["servo.backend"].as_str(), Some("can"), "{overlay}");
    }
}

#[test]
fn config_show_names_the_layer_of_each_value() {
    let dir = scratch_dir("config-show");
    let extra = dir.join("gains.toml");
    std::fs::write(&extra, "[teleop]\nkp = 90.0\n").unwrap();
    let extra = extra.to_string_lossy().to_string();
    let out = run_mbfc(&[
        "config",
        "show",
        "--config",
        "config/can-emulated.toml",
        "--config",
        &extra,
        "--set",
        "teleop.kd=25",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = |prefix: &str| {
        text.lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no {prefix:?} in:\n{text}"))
            .to_string()
    };
    assert!(line("backend = \"can\"").contains("config/can-emulated.toml:"));
    assert!(line("kp = 90.0").contains("gains.toml:2"));
    assert!(line("kd = 25.0").contains("--set teleop.kd=25"));
    assert!(line("tool_link = \"tool\"").contains("config/sim.toml:"));
    // The layers, in the order they apply, head the output.
    let order: Vec<&str> = text
        .lines()
        .take_while(|l| l.starts_with('#'))
        .filter(|l| l.starts_with("#   "))
        .collect();
    assert_eq!(order.len(), 5, "{text}");
    assert!(order[0].contains("built-in") && order[1].contains("config/sim.toml"));
    assert!(order[2].contains("can-emulated") && order[3].contains("gains.toml"));
    // What it prints is the configuration: it loads back as the same.
    let body: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| format!("{}\n", l.split("  # ").next().unwrap()))
        .collect();
    let shown: Config = toml::from_str(&body).expect("config show is TOML");
    let loaded = Loader::new()
        .file(workspace_root().join("config/can-emulated.toml"))
        .file(&extra)
        .overrides(["teleop.kd=25"])
        .load()
        .unwrap();
    assert_eq!(shown, loaded);
}

#[test]
fn later_files_override_earlier_ones_in_every_command() {
    let dir = scratch_dir("config-order");
    let a = dir.join("a.toml");
    let b = dir.join("b.toml");
    std::fs::write(&a, "[telerobotic]\nduration_s = 1.0\n").unwrap();
    std::fs::write(&b, "[telerobotic]\nduration_s = 2.0\n").unwrap();
    let (a, b) = (a.to_string_lossy(), b.to_string_lossy());
    let duration = |args: &[&str]| {
        let mut all = vec![
            "experiment",
            "telerobotic",
            "--controller",
            "matched",
            "--csv",
        ];
        let csv = dir.join("t.csv").to_string_lossy().to_string();
        all.push(&csv);
        all.extend(args);
        let out = run_mbfc(&all);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        // The CSV has one row per tick: its last time is the duration.
        let text = std::fs::read_to_string(dir.join("t.csv")).unwrap();
        let last = text.lines().last().unwrap();
        last.split(',').nth(1).unwrap().parse::<f64>().unwrap()
    };
    let t = duration(&["--config", &a, "--config", &b]);
    assert!((t - 2.0).abs() < 0.01, "b after a: {t}");
    let t = duration(&["--config", &b, "--config", &a]);
    assert!((t - 1.0).abs() < 0.01, "a after b: {t}");
    let t = duration(&["--config", &b, "--set", "telerobotic.duration_s=0.5"]);
    assert!((t - 0.5).abs() < 0.01, "--set after the files: {t}");
}

#[test]
fn broken_composition_is_refused_naming_the_files() {
    let dir = scratch_dir("config-broken");
    std::fs::write(dir.join("a.toml"), "extends = \"b.toml\"\n").unwrap();
    std::fs::write(dir.join("b.toml"), "extends = \"a.toml\"\n").unwrap();
    std::fs::write(dir.join("lost.toml"), "extends = \"gone.toml\"\n").unwrap();
    std::fs::write(
        dir.join("typo.toml"),
        "extends = \"base.toml\"\n[servo]\nbackend = \"can\"\n",
    )
    .unwrap();
    std::fs::write(dir.join("base.toml"), "[control]\n\nkvv = 1.0\n").unwrap();
    let p = |f: &str| dir.join(f).to_string_lossy().to_string();
    for (file, must_name) in [
        ("a.toml", vec!["a.toml", "b.toml", "cycle"]),
        ("lost.toml", vec!["lost.toml", "gone.toml"]),
        ("typo.toml", vec!["base.toml", "typo.toml", "line 3", "kvv"]),
    ] {
        for cmd in [&["config", "check"][..], &["experiment", "push"]] {
            let path = p(file);
            let mut args = cmd.to_vec();
            args.extend(["--config", &path]);
            let out = run_mbfc(&args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(out.stdout.is_empty(), "{args:?}");
            for name in &must_name {
                assert!(err.contains(name), "{args:?} should name {name:?}: {err}");
            }
        }
    }
}
