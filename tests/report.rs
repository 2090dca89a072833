//! `mbfc report` on a real run (servo, logger and a stand-in supervisor as
//! processes) and on logs written here: plots that are real PNGs with
//! something drawn, CSV per topic, and what the report says.

mod common;

use common::harness::Harness;
use common::{run_mbfc, scratch_dir, spawn, unique_domain};
use mbfc_logformat::{GapEvent, GapKind};
use mbfc_logger::sink::{Item, McapSink};
use mbfc_plot::{Bucket, PALETTE, Panel, Series};
use mbfc_protocol::{ServoMode, ServoState, SystemState, fault};
use mbfc_system::Proc;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Signature, IHDR size and the file size of a PNG.
fn png_info(path: &Path) -> (u32, u32, usize) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(bytes[..8], PNG_SIGNATURE, "{} is not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}", path.display());
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h, bytes.len())
}

/// A figure of the same kind and size with next to nothing in it: drawn
/// content compresses worse, so a real plot is clearly bigger.
fn blank_size(dir: &Path, kind: &str, w: u32, h: u32) -> usize {
    let path = dir.join(format!("blank-{kind}.png"));
    let one = vec![Series::new("", vec![(0.0, 0.0), (1.0, 0.0)], PALETTE[0])];
    match kind {
        "time" => mbfc_plot::time_panels(&path, "", &[Panel::new("", "", "", one)], w, 320),
        "xy" => mbfc_plot::xy_paths(&path, "", "", "", &one, &[], w, h),
        "hist" => mbfc_plot::latency_histogram(
            &path,
            "",
            "",
            &[Bucket {
                upper: 1.0,
                count: 1,
            }],
            &[],
            w,
            h,
        ),
        _ => mbfc_plot::state_timeline(&path, "", &[(0.0, 0)], 1.0, &["A"], w, h),
    }
    .expect("blank figure");
    png_info(&path).2
}

fn wait_for_log(p: &Proc, needle: &str) {
    let start = Instant::now();
    while !p.log_text().contains(needle) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "never said {needle:?}:\n{}",
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn data_rows(csv: &Path) -> (String, usize) {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let mut lines = text.lines();
    let header = lines.next().expect("a header line").to_string();
    (header, lines.count())
}

#[test]
#[allow(
    clippy::too_many_lines,
    reason = "one run, then every check of it in the order a reader looks"
)]
fn a_report_of_a_real_run_has_every_plot_and_a_csv_per_topic() {
    let d = unique_domain("report");
    let run = scratch_dir("report-run");
    // The run folder's config.toml is the one the report measures against.
    let set = format!("ipc.domain={d}");
    let config = mbfc_config::Loader::new()
        .file(common::workspace_root().join("config/sim.toml"))
        .overrides([set.clone()])
        .load()
        .expect("config");
    std::fs::write(run.join("config.toml"), config.to_toml()).unwrap();
    let cfg = run.join("config.toml").to_string_lossy().to_string();
    let mcap = run.join("log.mcap").to_string_lossy().to_string();
    let mut logger = spawn(
        &["logger", "--config", &cfg, "--out", &mcap],
        &run.join("logger.log"),
    );
    wait_for_log(&logger, "recording");
    let mut h = Harness::new(&d);
    // Standalone, pushing gently toward the wall.
    let mut servo = spawn(
        &[
            "servo",
            "--config",
            &cfg,
            "--standalone",
            "--duration",
            "3",
            "--set",
            "servo.standalone_fd_script=[[0.0,-0.5,0.0],[1.5,0.3,0.0]]",
        ],
        &run.join("servo.log"),
    );
    wait_for_log(&servo, "enabled");
    // A stand-in supervisor walks through every state, one change every 0.4 s.
    let states = [
        (SystemState::Init, "waiting for the servo"),
        (SystemState::Standby, "servo up"),
        (SystemState::Enabled, "enabled by the operator"),
        (SystemState::Fault, "force 151 N > 150 N, limit"),
        (SystemState::SafeStop, "safe stop after a fault"),
    ];
    let mut sent = 0;
    let mut unheard = 0;
    for (state, reason) in states {
        for _ in 0..40 {
            if h.status(state, reason) == 0 {
                unheard += 1;
            }
            sent += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    assert_eq!(
        unheard, 0,
        "statuses that reached no subscriber (not even the logger)"
    );
    let status = servo
        .wait_timeout(Duration::from_secs(60))
        .expect("servo exits");
    assert!(status.success(), "{}", servo.log_text());
    std::thread::sleep(Duration::from_millis(300));
    logger.signal(libc::SIGTERM);
    let status = logger
        .wait_timeout(Duration::from_secs(60))
        .expect("logger exits");
    assert!(status.success(), "{}", logger.log_text());

    let csv = run.join("csv");
    let out = run_mbfc(&[
        "report",
        &run.to_string_lossy(),
        "--csv",
        &csv.to_string_lossy(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("config.toml"),
        "the run's config is used: {stderr}"
    );

    let md = std::fs::read_to_string(run.join("report.md")).expect("report.md");
    for section in [
        "## Messages",
        "## Force tracking",
        "## Servo timing",
        "## States and faults",
        "| impact (s) |",
        "| wake-up lateness |",
        "| compute (to the publish) |",
        "timing windows (TimingReport",
    ] {
        assert!(md.contains(section), "{section} missing:\n{md}");
    }
    // Every supervisor state is listed with its reason.
    for (state, reason) in states {
        assert!(
            md.contains(&format!("| {} | {} |", state.name(), reason)),
            "{state:?} missing:\n{md}"
        );
    }
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("log.mcap.summary.json")).unwrap())
            .unwrap();
    let n_states = summary["topics"]["/servo/state"]["in_file"]
        .as_u64()
        .unwrap();
    assert!(n_states > 2000, "{summary}");
    assert!(
        md.contains(&format!("| /servo/state | {n_states} | 0 |")),
        "state count {n_states} not in:\n{md}"
    );
    assert!(
        md.contains(&format!("| /supervisor/status | {sent} |")),
        "{md}"
    );

    // The plots: embedded, real PNGs of the announced size, with content.
    let scratch = scratch_dir("report-blank");
    for (file, kind, w, h) in [
        (
            "forces.png",
            "time",
            1000,
            mbfc_plot::time_panels_height(1000, 1, 320),
        ),
        ("path.png", "xy", 800, 700),
        ("lateness.png", "hist", 800, 450),
        ("compute.png", "hist", 800, 450),
        ("states.png", "timeline", 1000, 300),
    ] {
        assert!(md.contains(&format!("]({file})")), "{file} not embedded");
        let (pw, ph, size) = png_info(&run.join(file));
        assert_eq!((pw, ph), (w, h), "{file}");
        let blank = blank_size(&scratch, kind, w, h);
        assert!(
            size as f64 > blank as f64 * 1.3,
            "{file}: {size} B, a blank figure {blank} B"
        );
    }

    // One CSV per topic: field names as header, one row per message.
    let (header, rows) = data_rows(&csv.join("servo_state.csv"));
    assert!(
        header.starts_with("seq,t_ns,cmd_seq,lateness_ns,compute_ns"),
        "{header}"
    );
    assert!(
        header.contains(",q[0],q[1],") && header.contains(",fd[0],fd[1],fd[2],"),
        "{header}"
    );
    assert_eq!(rows as u64, n_states);
    let (header, rows) = data_rows(&csv.join("supervisor_status.csv"));
    assert!(
        header.contains(",state,alive,") && header.ends_with(",reason"),
        "{header}"
    );
    assert_eq!(rows, sent);
    let text = std::fs::read_to_string(csv.join("supervisor_status.csv")).unwrap();
    assert!(
        text.contains(",\"force 151 N > 150 N, limit\""),
        "a comma is quoted"
    );
    for name in [
        "servo_timing.csv",
        "master_force_command.csv",
        "supervisor_mode_command.csv",
        "logger_gaps.csv",
    ] {
        let (header, _) = data_rows(&csv.join(name));
        assert!(header.starts_with("seq,t_ns,"), "{name}: {header}");
    }
    // No device and no master here: the hand's files have their header,
    // the arrays' columns from the protocol's template.
    for name in ["master_hand_device.csv", "master_hand.csv"] {
        let (header, rows) = data_rows(&csv.join(name));
        assert!(
            header.starts_with("seq,t_ns,force_seq,task_dim,source,x[0],x[1],x[2],")
                && header.ends_with(",e_in,e_out,e_diss,peer_e_in"),
            "{name}: {header}"
        );
        assert_eq!(rows, 0, "{name}");
    }

    damaged_copies_are_reported_as_damaged(&run, n_states);
}

/// The top-level records of an MCAP file: (opcode, offset, length with header).
fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((bytes[pos], pos, 9 + len));
        pos += 9 + len;
    }
    out
}

/// The real run's log with bits flipped: in a chunk in the middle, and in
/// the summary. Each is reported as damage, exit 3, with what could still be read.
fn damaged_copies_are_reported_as_damaged(run: &Path, n_states: u64) {
    let bytes = std::fs::read(run.join("log.mcap")).unwrap();
    let chunks: Vec<(usize, usize)> = records(&bytes)
        .into_iter()
        .filter(|r| r.0 == 0x06)
        .map(|r| (r.1, r.2))
        .collect();
    assert!(chunks.len() >= 5, "{} chunks", chunks.len());
    let (at, len) = chunks[chunks.len() / 2];
    let mut flipped = bytes.clone();
    for k in [len / 2, len / 2 + 97, len - 40] {
        flipped[at + k] ^= 0x5a;
    }
    let dir = scratch_dir("report-damaged");
    let damaged = dir.join("log.mcap");
    std::fs::write(&damaged, &flipped).unwrap();
    let csv = dir.join("csv");
    let out = run_mbfc(&[
        "report",
        &damaged.to_string_lossy(),
        "--csv",
        &csv.to_string_lossy(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "damage is a failure: {stderr}");
    assert!(stderr.contains("CORRUPTED"), "{stderr}");
    assert!(
        stderr.contains(&format!("at byte {at}")),
        "names the chunk: {stderr}"
    );
    assert!(
        stderr.contains("covers only what was read intact"),
        "{stderr}"
    );
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md of what was read");
    assert!(
        md.contains(&format!("**CORRUPTED**: 1 of {} chunks", chunks.len())),
        "{md}"
    );
    assert!(!md.contains(", complete"), "{md}");
    // Two spans read: before the damaged chunk and after it.
    let line = md.lines().find(|l| l.starts_with("- Log:")).unwrap();
    let spans = line
        .split_once("could still be read: ")
        .map_or(0, |(_, read)| read.split(", ").count());
    assert_eq!(spans, 2, "{md}");
    // The damaged chunk's states are gone, every other one is there, once.
    let text = std::fs::read_to_string(csv.join("servo_state.csv")).unwrap();
    let seqs: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(seqs.len() as u64 > n_states / 2 && (seqs.len() as u64) < n_states);
    let holes = seqs.windows(2).filter(|w| w[1] != w[0] + 1).count();
    assert_eq!(holes, 1, "one damaged chunk, one hole");

    // A flipped bit in the summary: the data is whole, the index is not.
    let summary_at = records(&bytes)
        .into_iter()
        .find(|r| r.0 == 0x0F)
        .map(|r| r.1 + r.2)
        .expect("a data end record");
    let mut flipped = bytes.clone();
    flipped[summary_at + 30] ^= 0x01;
    std::fs::write(&damaged, &flipped).unwrap();
    let out = run_mbfc(&["report", &damaged.to_string_lossy()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("summary's CRC does not match"), "{stderr}");
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        md.contains(&format!("| /servo/state | {n_states} | 0 |")),
        "every state read: {md}"
    );
}

/// A log written here with the logger's own writer: `n` states of a 2-DOF
/// robot moving toward the wall, a hole of `hole` seqs after seq 999, no
/// supervisor.
fn synthetic_log(path: &Path, n: u64, hole: u64) {
    let mut sink = McapSink::create(
        path,
        &mbfc_logger::LoggerSettings::from_config(&mbfc_config::Config::default()),
        &BTreeMap::new(),
        0,
    )
    .expect("create the MCAP");
    let t0 = 5_000_000_000u64;
    for i in 0..n {
        let seq = if i >= 1000 { i + hole } else { i };
        let t = t0 + seq * 1_000_000;
        let s = seq as f64 * 1e-3;
        if i == 1000 && hole > 0 {
            sink.write(&Item::Gap(GapEvent {
                seq: 1,
                t_ns: t,
                kind: GapKind::Gap,
                topic: "/servo/state",
                expected_seq: 1000,
                got_seq: seq,
                missing: hole,
                logger_dropped: 0,
                detected_ns: t,
            }))
            .unwrap();
        }
        let fault = if s > 2.0 { fault::FORCE_LIMIT } else { 0 };
        sink.write(&Item::State(ServoState {
            seq,
            t_ns: t,
            lateness_ns: 20_000 + (seq * 7919 % 97) * 1000,
            compute_ns: 5_000 + (seq * 104_729 % 31) * 200,
            mode: if fault != 0 {
                ServoMode::Fault as u8
            } else {
                ServoMode::Enabled as u8
            },
            faults: fault,
            dof: 2,
            task_dim: 2,
            energy_j: -1e-4 * s,
            x: [0.25 - 0.05 * s, 0.4 + 0.01 * (s * 3.0).sin(), 0.0],
            xd: [-0.05, 0.03 * (s * 3.0).cos(), 0.0],
            fd: [-1.0, 0.0, 0.0],
            fe: [-(s * 4.0).sin().abs(), 0.1, 0.0],
            ..ServoState::default()
        }))
        .unwrap();
        if i % 400 == 399 {
            sink.flush().unwrap();
        }
    }
    sink.finish().expect("finish the MCAP");
}

#[test]
fn a_report_without_a_supervisor_says_so_and_counts_the_gaps() {
    let dir = scratch_dir("report-synthetic");
    let mcap = dir.join("synthetic.mcap");
    synthetic_log(&mcap, 3000, 42);
    // An MCAP file: the report goes next to it; no config.toml there: defaults.
    let out = run_mbfc(&["report", &mcap.to_string_lossy()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("config: defaults"), "{stderr}");
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(md.contains("No SupervisorStatus messages"), "{md}");
    assert!(
        !dir.join("states.png").exists(),
        "a timeline without a supervisor"
    );
    assert!(
        md.contains("| /servo/state | 3000 | 0 | 3041 | 1 | 42 | 0 |"),
        "{md}"
    );
    assert!(
        md.contains("Sequence gaps seen by the logger: 1 (42 messages missing)"),
        "{md}"
    );
    assert!(md.contains("| fault | force-limit |"), "{md}");
    assert!(md.contains(", complete"), "{md}");
    for file in ["forces.png", "path.png", "lateness.png", "compute.png"] {
        let (w, h, size) = png_info(&dir.join(file));
        assert!(
            w >= 800 && h >= 300 && size > 10_000,
            "{file}: {w}x{h} {size} B"
        );
    }
}

#[test]
fn a_log_cut_short_is_reported_up_to_its_last_chunk() {
    let dir = scratch_dir("report-cut");
    let full = dir.join("full.mcap");
    synthetic_log(&full, 3000, 0);
    // What a SIGKILL leaves: no summary, no footer, maybe half a chunk.
    let bytes = std::fs::read(&full).unwrap();
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("log.mcap"), &bytes[..bytes.len() * 6 / 10]).unwrap();
    let csv = dir.join("csv");
    let out = run_mbfc(&[
        "report",
        &run.to_string_lossy(),
        "--csv",
        &csv.to_string_lossy(),
        "--out",
        &dir.join("out").to_string_lossy(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let md = std::fs::read_to_string(dir.join("out/report.md")).expect("report.md in --out");
    assert!(md.contains("**cut short**"), "{md}");
    let (_, rows) = data_rows(&csv.join("servo_state.csv"));
    assert!(
        rows > 800 && rows < 3000,
        "{rows} states read from 60 % of the file"
    );
    // Whole chunks only: the states read are the first ones, without a hole.
    let text = std::fs::read_to_string(csv.join("servo_state.csv")).unwrap();
    let seqs: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(seqs.iter().enumerate().all(|(i, s)| *s == i as u64));
    assert!(
        md.contains(&format!("| /servo/state | {rows} | 0 | {} |", rows - 1)),
        "{md}"
    );
    assert!(dir.join("out/forces.png").exists());
}

#[test]
fn a_report_of_nothing_is_refused_with_the_reason() {
    let dir = scratch_dir("report-none");
    let out = run_mbfc(&["report", &dir.to_string_lossy()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no .mcap log"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let not_mcap = dir.join("notes.mcap");
    std::fs::write(&not_mcap, "not an MCAP file").unwrap();
    let out = run_mbfc(&["report", &not_mcap.to_string_lossy()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a readable MCAP file"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run_mbfc(&["report", &dir.join("missing").to_string_lossy()]);
    assert_eq!(out.status.code(), Some(2));
}
