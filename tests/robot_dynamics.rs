//! `mbfc robot eval` against Pinocchio (`pin` 4.1.0 in the tests' venv) for
//! every shipped description: 1000 random states within the joint limits
//! (continuous joints in [−π, π]), M, C q̇, g, J, τ and x within 1e-9
//! relative with a 1e-12 absolute floor; Jw, the Coriolis matrix C and J̇
//! too (Pinocchio's `computeCoriolisMatrix` is the same Christoffel-consistent
//! factorisation). Off-chain joints (the Panda's fingers) are locked at 0 on
//! both sides. And `mbfc robot show|eval` as a command: what it prints, and
//! exit 2 for bad input.

mod common;

use common::{run_mbfc, scratch_dir, venv, workspace_root};
use mbfc_dynamics::{LoadOptions, RobotModel};
use std::io::Write;
use std::process::{Command, Stdio};

/// SplitMix64: a few seeded numbers without a dependency.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

/// `mbfc robot eval FILE --tool TOOL` on `input`: its stdout.
fn eval(file: &str, tool: &str, input: &str) -> std::process::Output {
    let mut child = Command::new(common::mbfc_bin())
        .args(["robot", "eval", file, "--tool", tool])
        .current_dir(workspace_root())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run mbfc robot eval");
    let mut stdin = child.stdin.take().expect("stdin");
    let input = input.to_string();
    // Written from a thread: the answers fill the stdout pipe meanwhile.
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait_with_output().expect("mbfc robot eval ends");
    writer.join().expect("writer").expect("write stdin");
    out
}

fn against_pinocchio(file: &str, tool: &str, seed: u64) {
    let model = RobotModel::from_file(
        &workspace_root().join(file),
        &LoadOptions {
            tool_link: Some(tool.into()),
            ..LoadOptions::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut rng = Rng(seed);
    let mut states = String::new();
    for _ in 0..1000 {
        let q: Vec<f64> = model
            .joints
            .iter()
            .map(|j| {
                let (lo, hi) = (j.limits.lower, j.limits.upper);
                if lo.is_finite() && hi.is_finite() {
                    rng.range(lo, hi)
                } else {
                    rng.range(-std::f64::consts::PI, std::f64::consts::PI)
                }
            })
            .collect();
        let qd: Vec<f64> = q.iter().map(|_| rng.range(-2.0, 2.0)).collect();
        let qdd: Vec<f64> = q.iter().map(|_| rng.range(-5.0, 5.0)).collect();
        states.push_str(&serde_json::json!({"q": q, "qd": qd, "qdd": qdd}).to_string());
        states.push('\n');
    }
    let out = eval(file, tool, &states);
    assert!(
        out.status.success(),
        "mbfc robot eval {file}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = scratch_dir(&format!("pinocchio-{tool}"));
    let (sp, ep) = (dir.join("states.jsonl"), dir.join("eval.jsonl"));
    std::fs::write(&sp, &states).expect("write states");
    std::fs::write(&ep, &out.stdout).expect("write answers");
    let joints: Vec<&str> = model.joints.iter().map(|j| j.name.as_str()).collect();
    let mut cmd = venv::python_command();
    cmd.arg(workspace_root().join("tests/pinocchio_check.py"))
        .arg(workspace_root().join(file))
        .arg(tool)
        .arg(joints.join(","))
        .arg(&sp)
        .arg(&ep);
    let report = common::python_json(cmd, "pinocchio_check.py");
    assert_eq!(report["states"], 1000, "{report}");
    let errors = &report["errors"];
    let mut line = format!(
        "{file} ({} joints) vs Pinocchio, max relative:",
        joints.len()
    );
    for key in ["M", "c", "g", "J", "tau", "x", "Jw", "C", "Jdot"] {
        let e = &errors[key];
        let ratio = e["ratio"].as_f64().expect("ratio");
        line.push_str(&format!(
            " {key} {:.1e}",
            e["max_rel"].as_f64().unwrap_or(f64::NAN)
        ));
        assert!(
            ratio <= 1.0,
            "{file}: {key} differs from Pinocchio's by more than 1e-9 relative (1e-12 floor): {e}"
        );
    }
    println!("{line}");
}

#[test]
fn panda_agrees_with_pinocchio() {
    against_pinocchio("config/robots/panda.urdf", "panda_hand_tcp", 7);
}

#[test]
fn ur5_agrees_with_pinocchio() {
    against_pinocchio("config/robots/ur5_robot.urdf", "tool0", 6);
}

#[test]
fn planar2_agrees_with_pinocchio() {
    against_pinocchio("config/robots/planar2.urdf", "tool", 2);
}

#[test]
fn show_lists_the_chain_the_bodies_and_what_was_locked() {
    let out = run_mbfc(&[
        "robot",
        "show",
        "config/robots/panda.urdf",
        "--tool",
        "panda_hand_tcp",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [
        "panda_link0 → panda_hand_tcp",
        "7 moving joints",
        "panda_joint4 (revolute)",
        "limits -3.0718..-0.0698 rad, effort 87 N m",
        "damping 0.003",
        "panda_finger_joint1 (prismatic) at 0 m, into body 7",
        "mimics panda_finger_joint1",
        "16.822132 kg moving",
        "midpoint of each joint's position limits",
        "Λ = (J M⁻¹ Jᵀ)⁻¹, kg (translation)",
    ] {
        assert!(text.contains(want), "`{want}` not in:\n{text}");
    }
    // Defaults: the root as base, the end of the longest chain as tool.
    let out = run_mbfc(&["robot", "show", "config/robots/ur5_robot.urdf"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(text.contains("world → tool0 (tool by default"), "{text}");
    // The planar arm moves in x–y only: Λ is that block.
    let out = run_mbfc(&[
        "robot",
        "show",
        "config/robots/planar2.urdf",
        "--q",
        "0.3,1.2",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("x–y; the tool cannot move along z here"),
        "{text}"
    );
}

#[test]
fn eval_answers_each_line_and_names_a_bad_one() {
    let out = eval(
        "config/robots/planar2.urdf",
        "tool",
        "{\"q\": [0.1, 0.2], \"qd\": [0.3, -0.4], \"qdd\": [1, 2]}\n\n{\"q\": [0, 1]}\n",
    );
    assert!(out.status.success());
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 2);
    for key in ["M", "c", "C", "g", "J", "Jw", "Jdot", "tau", "x"] {
        assert!(lines[0].get(key).is_some(), "no {key} in {}", lines[0]);
    }
    assert_eq!(
        lines[0]["J"].as_array().map(Vec::len),
        Some(3),
        "J is 3 × N"
    );
    assert_eq!(lines[0]["J"][0].as_array().map(Vec::len), Some(2));
    for (input, want) in [
        ("{\"q\": [0, 0]}\nnot json\n", "stdin line 2: not JSON"),
        (
            "{\"q\": [0, 0]}\n{\"q\": [0, 0]}\n{\"q\": [0]}\n",
            "stdin line 3: \"q\" has 1 values",
        ),
        ("{\"qd\": [0, 0]}\n", "stdin line 1: no \"q\""),
        (
            "{\"q\": [0, \"a\"]}\n",
            "stdin line 1: \"q\"[1] is not a finite number",
        ),
    ] {
        let out = eval("config/robots/planar2.urdf", "tool", input);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{input}: {err}");
        assert!(err.contains(want), "`{want}` not in {err}");
    }
}

#[test]
fn bad_options_exit_2_naming_them() {
    for (args, want) in [
        (
            vec![
                "robot",
                "show",
                "config/robots/panda.urdf",
                "--tool",
                "nope",
            ],
            "tool link 'nope' is not in the URDF",
        ),
        (
            vec![
                "robot",
                "show",
                "config/robots/panda.urdf",
                "--base",
                "panda_link3",
                "--tool",
                "panda_link1",
            ],
            "tool link 'panda_link1' is not reachable from base link 'panda_link3'",
        ),
        (
            vec![
                "robot",
                "show",
                "config/robots/panda.urdf",
                "--tool",
                "panda_leftfinger",
            ],
            "8 moving joints",
        ),
        (
            vec![
                "robot",
                "show",
                "config/robots/panda.urdf",
                "--lock",
                "panda_joint9=0.01",
            ],
            "joint 'panda_joint9' (in the locked joints) is not in the URDF",
        ),
        (
            vec![
                "robot",
                "eval",
                "config/robots/panda.urdf",
                "--gravity",
                "0,0",
            ],
            "--gravity",
        ),
        (
            vec!["robot", "show", "config/robots/none.urdf"],
            "config/robots/none.urdf: cannot read it",
        ),
    ] {
        let out = run_mbfc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: `{want}` not in {err}");
    }
}
