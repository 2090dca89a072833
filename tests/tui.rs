//! The supervisor's dashboard in a real terminal (tmux): it shows the state,
//! liveness and forces, and its keys reach the system.

mod common;

use common::{mbfc_bin, scratch_dir, spawn, unique_domain};
use std::process::Command;
use std::time::{Duration, Instant};

fn tmux(args: &[&str]) -> String {
    let out = Command::new("tmux")
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "{}",
                mbfc_test_preflight::tool("tmux").missing(&e.to_string())
            )
        });
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn the_dashboard_shows_the_system_and_its_keys_work() {
    let bin = mbfc_bin().to_string_lossy().to_string();
    let d = unique_domain("tui");
    let dir = scratch_dir("tui");
    let session = format!("mbfc-{d}");
    let set = format!("ipc.domain={d}");
    let cmd = format!("{bin} supervisor --tui --set {set}; echo exited=$?; sleep 30");
    tmux(&[
        "new-session",
        "-d",
        "-s",
        &session,
        "-x",
        "120",
        "-y",
        "32",
        &cmd,
    ]);
    let _servo = spawn(
        &["servo", "--set", &set, "--duration", "20"],
        &dir.join("servo.log"),
    );
    let screen = |want: &str| {
        let t0 = Instant::now();
        loop {
            let s = tmux(&["capture-pane", "-p", "-t", &session]);
            if s.contains(want) {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(15),
                "the dashboard never showed {want:?}:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let s = screen("state Standby");
    assert!(
        s.contains("servo up") && s.contains("Fd (−x)") && s.contains("Fe (−x)"),
        "{s}"
    );
    screen("lateness p50");
    tmux(&["send-keys", "-t", &session, "e"]);
    screen("state Enabled");
    tmux(&["send-keys", "-t", &session, "d"]);
    screen("state Standby");
    tmux(&["send-keys", "-t", &session, "q"]);
    let s = screen("exited=");
    tmux(&["kill-session", "-t", &session]);
    assert!(s.contains("exited=0"), "{s}");
}
