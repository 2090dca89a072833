//! The README's `mbfc` command lines as written: each one parses with the
//! real command-line grammar, and the operator's `mbfc ctl` line works
//! against a running system.

mod common;

#[allow(dead_code)]
#[path = "../src/cli.rs"]
mod cli;

use clap::Parser;
use common::{mbfc_bin, scratch_dir, unique_domain, workspace_root};
use mbfc_protocol::SystemState;
use mbfc_system::{StartOptions, System};

fn readme() -> String {
    std::fs::read_to_string(workspace_root().join("README.md")).expect("README.md")
}

/// `mbfc …` lines in fenced code blocks (comments cut off) and `mbfc …`
/// inline code spans: the commands and the synopses a reader copies.
fn mbfc_lines(text: &str) -> Vec<String> {
    mbfc_lines_where(text).into_iter().map(|(l, _)| l).collect()
}

/// Whether a README line came from a fenced block (a command to type) —
/// computed once for the whole README.
fn fenced_line(line: &str) -> bool {
    mbfc_lines_where(&readme())
        .iter()
        .any(|(l, fenced)| l == line && *fenced)
}

/// The `mbfc` lines, each with whether it is in a fenced block.
fn mbfc_lines_where(text: &str) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            let cmd = line.split(" # ").next().unwrap_or("").trim();
            if cmd.starts_with("mbfc ") {
                out.push((cmd.to_string(), true));
            }
            continue;
        }
        for (i, span) in line.split('`').enumerate() {
            if i % 2 == 1 && span.starts_with("mbfc ") {
                out.push((span.replace("\\|", "|"), false));
            }
        }
    }
    out
}

/// A synopsis element: a word, a choice of words, or an optional group.
#[derive(Debug, Clone)]
enum Element {
    Choice(Vec<String>),
    Optional(Vec<Element>),
}

fn parse_elements(tokens: &mut std::iter::Peekable<std::vec::IntoIter<String>>) -> Vec<Element> {
    let mut out = Vec::new();
    while let Some(t) = tokens.next() {
        match t.as_str() {
            "[" => {
                let inner = parse_elements(tokens);
                // `[same options]` and the like are prose, not arguments.
                let prose = inner.iter().all(|e| {
                    matches!(e, Element::Choice(c) if c.iter().all(|w| w.chars().all(|ch| ch.is_ascii_lowercase())))
                }) && inner.len() > 1;
                if !prose {
                    out.push(Element::Optional(inner));
                }
            }
            "]" => return out,
            // A repeat mark: once is enough to parse.
            "..." | "…" => {}
            w => out.push(Element::Choice(w.split('|').map(str::to_string).collect())),
        }
    }
    out
}

/// A value for each placeholder the README uses.
fn concrete(word: &str) -> String {
    let w = word.trim_end_matches("...").trim_end_matches('…');
    match w {
        "FILE" => "config/sim.toml".to_string(),
        "FILE.png" => "fig.png".to_string(),
        "FILE.csv" => "trace.csv".to_string(),
        "FILE.mcap" => "log.mcap".to_string(),
        "DIR" | "RUN_DIR" => "runs/x".to_string(),
        "K=V" => "control.controller=matched".to_string(),
        "S" | "SECONDS" => "1".to_string(),
        "R" => "1.2".to_string(),
        "NAME" | "C" => "matched".to_string(),
        "NODE" => "1".to_string(),
        "TOPIC" => "/servo/state".to_string(),
        other => match other.strip_prefix("csv:") {
            Some(p) => format!("csv:{}", concrete(p)),
            None => other.to_string(),
        },
    }
}

/// Every argument list a synopsis stands for that is worth parsing: the
/// required words with each choice in turn, and each optional group on its
/// own with each of its choices.
fn expansions(elements: &[Element]) -> Vec<Vec<String>> {
    let required: Vec<&Element> = elements
        .iter()
        .filter(|e| matches!(e, Element::Choice(_)))
        .collect();
    let base = |pick: &dyn Fn(usize, &[String]) -> String| -> Vec<String> {
        required
            .iter()
            .enumerate()
            .map(|(i, e)| match e {
                Element::Choice(c) => concrete(&pick(i, c)),
                Element::Optional(_) => unreachable!(),
            })
            .collect()
    };
    let mut out = vec![base(&|_, c| c[0].clone())];
    for (i, e) in required.iter().enumerate() {
        if let Element::Choice(c) = e {
            for alt in c.iter().skip(1) {
                out.push(base(&|j, c| {
                    if j == i { alt.clone() } else { c[0].clone() }
                }));
            }
        }
    }
    let first = out[0].clone();
    for e in elements {
        if let Element::Optional(inner) = e {
            for mut extra in expansions(inner) {
                let mut v = first.clone();
                v.append(&mut extra);
                out.push(v);
            }
        }
    }
    out
}

fn tokens(line: &str) -> Vec<String> {
    line.replace('[', " [ ")
        .replace(']', " ] ")
        .split_whitespace()
        .map(str::to_string)
        .collect()
}

#[test]
fn every_mbfc_line_of_the_readme_parses() {
    let lines = mbfc_lines(&readme());
    assert!(
        lines.len() > 20,
        "found only {} mbfc lines in README.md: {lines:?}",
        lines.len()
    );
    assert!(
        lines
            .iter()
            .any(|l| l == "mbfc ctl enable --config /etc/mbfc/lab.toml"),
        "the operator's ctl line is gone from README.md: {lines:?}"
    );
    let mut checked = 0;
    let mut failures = Vec::new();
    for line in &lines {
        let mut toks = tokens(line).into_iter().peekable();
        let elements = parse_elements(&mut toks);
        // "mbfc experiment …" points at the block below it.
        if line.ends_with('…') && elements.len() <= 2 {
            continue;
        }
        // "`mbfc logger` subscribes…": prose naming a command, which must exist.
        let naming = !fenced_line(line) && elements.len() == 2;
        for mut args in expansions(&elements) {
            checked += 1;
            if naming {
                args.push("--help".to_string());
            }
            match cli::Cli::try_parse_from(&args) {
                Err(e) if naming && e.kind() == clap::error::ErrorKind::DisplayHelp => {}
                Err(e) => failures.push(format!("{line}\n  as {args:?}:\n{e}")),
                Ok(_) => {}
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {checked} README command lines do not parse:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn the_expansion_of_a_synopsis_covers_its_choices_and_options() {
    let mut toks = tokens("mbfc report RUN_DIR|FILE.mcap [--csv DIR] [--out DIR]")
        .into_iter()
        .peekable();
    let got = expansions(&parse_elements(&mut toks));
    assert_eq!(
        got,
        vec![
            vec!["mbfc", "report", "runs/x"],
            vec!["mbfc", "report", "log.mcap"],
            vec!["mbfc", "report", "runs/x", "--csv", "runs/x"],
            vec!["mbfc", "report", "runs/x", "--out", "runs/x"],
        ]
    );
    // A line the grammar rejects is caught.
    assert!(cli::Cli::try_parse_from(["mbfc", "ctl", "--frobnicate", "enable"]).is_err());
}

/// The deployment section's operator line, as written (options after the
/// request), against a real supervisor and servo: it enables the system.
#[test]
fn the_readmes_ctl_line_enables_a_running_system() {
    let line = mbfc_lines(&readme())
        .into_iter()
        .find(|l| l.starts_with("mbfc ctl enable ") && !l.contains('|'))
        .expect("README.md shows `mbfc ctl enable …`");
    let d = unique_domain("readme");
    let dir = scratch_dir("readme-ctl");
    let cfg_path = dir.join("lab.toml");
    std::fs::write(&cfg_path, format!("[ipc]\ndomain = \"{d}\"\n")).unwrap();
    let config = mbfc_config::Loader::new().file(&cfg_path).load().unwrap();
    let opts = StartOptions {
        logger: false,
        ..StartOptions::for_config(&config, mbfc_bin())
    };
    let mut sys = System::prepare(&config, &dir.join("run"), &opts).unwrap();
    sys.start_all(&opts).unwrap();
    let args: Vec<String> = line
        .split_whitespace()
        .skip(1)
        .map(|w| {
            if w == "/etc/mbfc/lab.toml" {
                cfg_path.display().to_string()
            } else {
                w.to_string()
            }
        })
        .collect();
    let out = std::process::Command::new(mbfc_bin())
        .args(&args)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    let state = sys
        .monitor
        .wait_for(SystemState::Enabled, std::time::Duration::from_secs(3));
    sys.stop_all();
    assert!(out.status.success(), "`{line}` failed:\n{text}");
    assert!(text.contains("Standby -> Enabled"), "{text}");
    assert!(state.is_ok(), "the system did not enable: {text}");
}
