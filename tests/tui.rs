//! The supervisor's dashboard in a real terminal (tmux): it shows the state,
//! liveness and forces, and its keys reach the system.

mod common;

use common::{mbfc_bin, scratch_dir, spawn, unique_domain, workspace_root};
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One servo at a time: each pins a real-time servo to the same CPU.
static SERVOS: Mutex<()> = Mutex::new(());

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
    let _g = SERVOS.lock().unwrap_or_else(|e| e.into_inner());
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
        s.contains("servo up") && s.contains("Fd into the wall") && s.contains("Fe into the wall"),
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

/// A tmux session (120×40) running `cmd` in a shell, then printing its exit
/// status and whether the terminal is sane (canonical mode and echo on).
struct Pane {
    session: String,
}

impl Pane {
    fn start(tag: &str, cmd: &str) -> Pane {
        let session = format!("mbfc-{tag}-{}", std::process::id());
        let _ = tmux(&["kill-session", "-t", &session]);
        let sane = "echo sane=$(stty -a | tr ' ;' '\\n\\n' | grep -c -x -e icanon -e echo)";
        let full = format!(
            "cd {}; {cmd}; echo exited=$?; {sane}; sleep 60",
            workspace_root().display()
        );
        tmux(&[
            "new-session",
            "-d",
            "-s",
            &session,
            "-x",
            "120",
            "-y",
            "40",
            &full,
        ]);
        Pane { session }
    }

    fn screen(&self) -> String {
        tmux(&["capture-pane", "-p", "-t", &self.session])
    }

    /// Wait for `want` on the screen; the screen then.
    fn wait_for(&self, want: &str, within: Duration) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.screen();
            if s.contains(want) {
                return s;
            }
            assert!(
                t0.elapsed() < within,
                "the terminal never showed {want:?}:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn keys(&self, keys: &str) {
        tmux(&["send-keys", "-t", &self.session, keys]);
    }

    /// After the command: its exit status, and the terminal restored.
    fn finished(&self, within: Duration) -> (i32, String) {
        let s = self.wait_for("sane=", within);
        let code = s
            .split("exited=")
            .nth(1)
            .map(|r| {
                r.chars()
                    .take_while(char::is_ascii_digit)
                    .collect::<String>()
            })
            .and_then(|c| c.parse().ok())
            .unwrap_or(-1);
        assert!(
            s.lines().any(|l| l.starts_with("sane=2")),
            "the terminal was left raw (no icanon or echo), or the cursor \
             was moved back over the output:\n{s}"
        );
        (code, s)
    }
}

impl Drop for Pane {
    fn drop(&mut self) {
        let _ = tmux(&["kill-session", "-t", &self.session]);
    }
}

/// `mbfc run --tui …` as the README shows it, in a tmux pane.
fn run_tui(tag: &str, duration: &str) -> (Pane, std::path::PathBuf, String) {
    let d = unique_domain(tag);
    let dir = scratch_dir(&format!("tui-run-{tag}"));
    let out = dir.join("run");
    let cmd = format!(
        "{} run --tui --duration {duration} --set ipc.domain={d} --out {}",
        mbfc_bin().display(),
        out.display()
    );
    (Pane::start(tag, &cmd), out, d)
}

/// The dashboard is on the terminal (not in a log file), with the system
/// enabled; the run's own lines are in its folder.
fn dashboard_up(pane: &Pane, out: &Path) -> String {
    let s = pane.wait_for("state Enabled", Duration::from_secs(30));
    assert!(
        s.contains("mbfc supervisor") && s.contains("servo up") && s.contains("Fd into the wall"),
        "{s}"
    );
    // No staircase of progress lines over it.
    assert!(
        !s.contains("mbfc run: t "),
        "progress lines on the dashboard:\n{s}"
    );
    // The log must exist: a missing one would hide where the dashboard went.
    let sup = std::fs::read(out.join("supervisor.log"))
        .unwrap_or_else(|e| panic!("no supervisor.log in {}: {e}", out.display()));
    assert!(
        !sup.contains(&0x1b),
        "the dashboard went into supervisor.log:\n{}",
        String::from_utf8_lossy(&sup)
    );
    s
}

#[test]
fn mbfc_run_tui_shows_the_dashboard_and_gives_the_terminal_back_at_the_end() {
    let _g = SERVOS.lock().unwrap_or_else(|e| e.into_inner());
    let (pane, out, _) = run_tui("end", "4");
    dashboard_up(&pane, &out);
    let (code, s) = pane.finished(Duration::from_secs(40));
    assert_eq!(code, 0, "{s}");
    assert!(
        s.contains("mbfc run: completed"),
        "no summary after the dashboard:\n{s}"
    );
    let log = std::fs::read_to_string(out.join("run.log")).unwrap();
    assert!(
        log.contains("mbfc run: t ") && log.contains("completed"),
        "{log}"
    );
}

#[test]
fn mbfc_run_tui_stops_on_q_and_on_ctrl_c_and_gives_the_terminal_back() {
    let _g = SERVOS.lock().unwrap_or_else(|e| e.into_inner());
    for (tag, key) in [("q", "q"), ("ctrlc", "C-c")] {
        let (pane, out, _) = run_tui(tag, "60");
        dashboard_up(&pane, &out);
        pane.keys(key);
        let (code, s) = pane.finished(Duration::from_secs(20));
        assert_eq!(code, 1, "{key}: an early stop is not a success:\n{s}");
        assert!(s.contains("stopped from the dashboard"), "{key}:\n{s}");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        for p in summary["processes"].as_array().unwrap() {
            if p["name"] != "supervisor" {
                assert_eq!(p["exit"], "0", "{key}: {p} did not stop cleanly: {summary}");
            }
        }
    }
}

#[test]
fn mbfc_run_tui_gives_the_terminal_back_when_the_dashboard_is_killed() {
    let _g = SERVOS.lock().unwrap_or_else(|e| e.into_inner());
    let (pane, out, _) = run_tui("kill", "60");
    dashboard_up(&pane, &out);
    // The supervisor of this run, killed mid-draw: raw mode, alternate screen.
    let config = out.join("config.toml").display().to_string();
    let sup = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| {
            let pid: i32 = e.ok()?.file_name().to_str()?.parse().ok()?;
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            (cmd.contains(" supervisor ") && cmd.contains(&config)).then_some(pid)
        })
        .next()
        .expect("the run's supervisor");
    // SAFETY: a process of this test's run.
    unsafe { libc::kill(sup, libc::SIGKILL) };
    let (code, s) = pane.finished(Duration::from_secs(20));
    assert_eq!(code, 1, "{s}");
    assert!(s.contains("supervisor died"), "{s}");
}

/// The number the dashboard's "`name` into the wall X N" title shows.
fn into_the_wall(screen: &str, name: &str) -> Option<f64> {
    let key = format!("{name} into the wall ");
    let at = screen.find(&key)? + key.len();
    screen[at..].split_whitespace().next()?.parse().ok()
}

/// On the Panda the wall is a table below the tool (its normal +z): the
/// dashboard shows the forces along −z, holding the run's 10 N, where the
/// planar arm's −x would show about nothing.
#[test]
fn the_dashboard_shows_the_pandas_force_into_the_table() {
    let _g = SERVOS.lock().unwrap_or_else(|e| e.into_inner());
    let d = unique_domain("tui-panda");
    let out = scratch_dir("tui-run-panda").join("run");
    let cmd = format!(
        "{} run --config config/panda.toml --tui --duration 8 --set ipc.domain={d} --out {}",
        mbfc_bin().display(),
        out.display()
    );
    let pane = Pane::start("panda", &cmd);
    pane.wait_for("state Enabled", Duration::from_secs(30));
    // The profile holds its 10 N once the impact (~1.4 s) has settled.
    let t0 = Instant::now();
    loop {
        let s = pane.screen();
        if let (Some(fd), Some(fe)) = (into_the_wall(&s, "Fd"), into_the_wall(&s, "Fe"))
            && (9.0..11.0).contains(&fd)
            && (7.0..13.0).contains(&fe)
        {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the dashboard never showed the Panda pressing on the table:\n{s}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let (code, s) = pane.finished(Duration::from_secs(40));
    assert_eq!(code, 0, "{s}");
}
