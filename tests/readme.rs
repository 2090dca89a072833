//! The README's and the book's (`docs/`) `mbfc` command lines as written:
//! each one parses with the real command-line grammar, and the operator's
//! `mbfc ctl` line works against a running system. Every relative link in
//! them points at a file of the repository; the README stays short and keeps
//! its two set-up commands; every results page says where it came from.

mod common;

#[allow(dead_code)]
#[path = "../src/cli.rs"]
mod cli;

use clap::Parser;
use common::{mbfc_bin, scratch_dir, unique_domain, workspace_root};
use mbfc_protocol::SystemState;
use mbfc_system::{StartOptions, System};
use std::path::{Path, PathBuf};

fn readme() -> String {
    std::fs::read_to_string(workspace_root().join("README.md")).expect("README.md")
}

/// README.md, CHANGELOG.md and every markdown file under docs/ (not a
/// built book), with
/// their text, in a stable order.
fn documents() -> Vec<(PathBuf, String)> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                // A book built into docs/book/ is output, not source.
                if p.file_name().is_some_and(|n| n != "book") {
                    walk(&p, out);
                }
            } else if p.extension().is_some_and(|e| e == "md") {
                out.push(p);
            }
        }
    }
    let root = workspace_root();
    let mut paths = vec![root.join("README.md"), root.join("CHANGELOG.md")];
    walk(&root.join("docs"), &mut paths);
    paths
        .into_iter()
        .map(|p| {
            let text =
                std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p, text)
        })
        .collect()
}

/// A document's path relative to the workspace, for messages.
fn shown(path: &Path) -> String {
    path.strip_prefix(workspace_root())
        .unwrap_or(path)
        .display()
        .to_string()
}

/// `mbfc …` lines in fenced code blocks (comments cut off) and `mbfc …`
/// inline code spans: the commands and the synopses a reader copies.
fn mbfc_lines(text: &str) -> Vec<String> {
    mbfc_lines_where(text).into_iter().map(|(l, _)| l).collect()
}

/// The `mbfc` lines, each with whether it is in a fenced block (a command
/// to type) or an inline span (a synopsis, or prose naming a command).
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

/// The relative link targets of a markdown text (`[text](target)` and
/// `![alt](target)` outside code), each with its line number. Web
/// addresses and mail links are not relative and are left out.
fn relative_links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // Code spans hold examples, not links.
        let prose: String = line
            .split('`')
            .enumerate()
            .filter(|(i, _)| i % 2 == 0)
            .map(|(_, s)| s)
            .collect::<Vec<_>>()
            .join(" ");
        let mut rest = prose.as_str();
        while let Some(at) = rest.find("](") {
            let after = &rest[at + 2..];
            let Some(end) = after.find(')') else { break };
            // `[text](target "title")`: the target is the first word.
            let target = after[..end].split_whitespace().next().unwrap_or("");
            let target = target.trim_start_matches('<').trim_end_matches('>');
            let web = ["http://", "https://", "mailto:"]
                .iter()
                .any(|p| target.starts_with(p));
            if !web {
                out.push((n + 1, target.to_string()));
            }
            rest = &after[end..];
        }
    }
    out
}

#[test]
fn the_link_finder_sees_links_and_skips_code() {
    let text = "See [the book](docs/SUMMARY.md) and ![fig](fig.png \"Fig. 6\").\n\
                `[not](a-link.md)` and [web](https://example.org)\n\
                ```\n[in](code.md)\n```\n[anchor](x.md#part)\n";
    assert_eq!(
        relative_links(text),
        vec![
            (1, "docs/SUMMARY.md".to_string()),
            (1, "fig.png".to_string()),
            (6, "x.md#part".to_string()),
        ]
    );
}

/// Every relative link of the README and the book points at a file (or
/// folder) that exists in this repository, and names no anchor (anchors
/// break silently when a heading is reworded; link the page).
#[test]
fn every_relative_link_points_at_a_file_of_the_repository() {
    let root = workspace_root().canonicalize().unwrap();
    let mut failures = Vec::new();
    let mut checked = 0;
    for (path, text) in documents() {
        let dir = path.parent().unwrap();
        for (line, target) in relative_links(&text) {
            checked += 1;
            let at = format!("{}:{line}: ({target})", shown(&path));
            if target.is_empty() {
                failures.push(format!("{at}: an empty link"));
                continue;
            }
            if target.contains('#') {
                failures.push(format!("{at}: links an anchor; link the file"));
                continue;
            }
            match dir.join(&target).canonicalize() {
                Err(_) => failures.push(format!("{at}: no such file")),
                Ok(p) if !p.starts_with(&root) => failures.push(format!(
                    "{at}: outside the repository (a clone does not have it)"
                )),
                Ok(_) => {}
            }
        }
    }
    assert!(checked > 30, "only {checked} relative links found");
    assert!(
        failures.is_empty(),
        "{} of {checked} relative links are broken:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// The README is what a newcomer reads in five minutes: at most 200 lines,
/// the two set-up commands as written (the main job and the tests), the
/// command table, and the way into the book.
#[test]
fn the_readme_is_short_and_keeps_its_two_commands() {
    let text = readme();
    let lines = text.lines().count();
    assert!(lines <= 200, "README.md has {lines} lines (at most 200)");
    let mut fenced = false;
    let mut commands = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if fenced && line.starts_with("cargo ") {
            commands.push(line.split(" # ").next().unwrap().trim().to_string());
        }
    }
    assert_eq!(
        commands,
        [
            "cargo run --release -- run",
            "cargo test --release --workspace"
        ],
        "the README's set-up commands"
    );
    let table = mbfc_lines_where(&text)
        .into_iter()
        .filter(|(_, fenced)| !fenced)
        .count();
    assert!(
        table >= 15,
        "the README's command table has {table} commands"
    );
    assert!(
        text.contains("](docs/SUMMARY.md)"),
        "the README links the book"
    );
    assert!(
        !text.contains("../shared") && !text.contains("PLANT.md"),
        "the README cites team material a clone does not have"
    );
}

/// The book's layout for mdBook: `docs/book.toml` with its source in docs/,
/// and every chapter of docs/ listed in `docs/SUMMARY.md`.
#[test]
fn every_chapter_is_in_the_summary() {
    let docs = workspace_root().join("docs");
    let book = std::fs::read_to_string(docs.join("book.toml")).expect("docs/book.toml");
    assert!(book.contains("src = \".\""), "docs/book.toml: src = \".\"");
    let summary = std::fs::read_to_string(docs.join("SUMMARY.md")).expect("docs/SUMMARY.md");
    let listed: Vec<String> = relative_links(&summary)
        .into_iter()
        .map(|(_, t)| t)
        .collect();
    let missing: Vec<String> = documents()
        .into_iter()
        .filter_map(|(p, _)| {
            let rel = p.strip_prefix(&docs).ok()?.to_string_lossy().into_owned();
            (rel != "SUMMARY.md" && !listed.contains(&rel)).then_some(rel)
        })
        .collect();
    assert!(missing.is_empty(), "not in docs/SUMMARY.md: {missing:?}");
}

/// Each results page was written by the script that runs its commands,
/// and says which commands, which commit and which date.
#[test]
fn every_results_page_names_its_command_commit_and_date() {
    let dir = workspace_root().join("docs/results");
    let mut pages = 0;
    for (path, text) in documents() {
        if !path.starts_with(&dir) || path.file_name().is_some_and(|n| n == "README.md") {
            continue;
        }
        pages += 1;
        let at = shown(&path);
        assert!(
            text.contains("Generated by scripts/results.py"),
            "{at}: not written by scripts/results.py"
        );
        let provenance = text
            .lines()
            .find(|l| l.starts_with("Produced by `python3 scripts/results.py "))
            .unwrap_or_else(|| panic!("{at}: no `Produced by` line"));
        assert!(
            provenance.contains("commit `"),
            "{at}: no commit: {provenance}"
        );
        assert!(provenance.contains(" UTC"), "{at}: no date: {provenance}");
        let tables = text.lines().filter(|l| l.starts_with("|---")).count();
        let commands = mbfc_lines_where(&text).iter().filter(|(_, f)| *f).count();
        assert!(
            tables > 0 && commands > 0,
            "{at}: {tables} tables, {commands} commands"
        );
    }
    assert!(pages >= 1, "no results pages in docs/results/");
    let script = workspace_root().join("scripts/results.py");
    assert!(script.exists(), "scripts/results.py");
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

/// Every `mbfc` line of the README and the book parses; a command named
/// in prose exists (its `--help` works).
#[test]
fn every_mbfc_line_of_the_readme_and_the_book_parses() {
    let docs = documents();
    let mut checked = 0;
    let mut failures = Vec::new();
    for (path, text) in &docs {
        for (line, fenced) in mbfc_lines_where(text) {
            let mut toks = tokens(&line).into_iter().peekable();
            let elements = parse_elements(&mut toks);
            // "mbfc experiment …" points at the block below it.
            if line.ends_with('…') && elements.len() <= 2 {
                continue;
            }
            // "`mbfc logger` subscribes…": prose naming a command, which must exist.
            let naming = !fenced && elements.len() == 2;
            for mut args in expansions(&elements) {
                checked += 1;
                if naming {
                    args.push("--help".to_string());
                }
                match cli::Cli::try_parse_from(&args) {
                    Err(e) if naming && e.kind() == clap::error::ErrorKind::DisplayHelp => {}
                    Err(e) => {
                        failures.push(format!("{}: {line}\n  as {args:?}:\n{e}", shown(path)))
                    }
                    Ok(_) => {}
                }
            }
        }
    }
    let all: Vec<String> = docs.iter().flat_map(|(_, t)| mbfc_lines(t)).collect();
    assert!(
        all.len() > 100,
        "found only {} mbfc lines in README.md and docs/",
        all.len()
    );
    assert!(
        all.iter()
            .any(|l| l == "mbfc ctl enable --config /etc/mbfc/lab.toml"),
        "the operator's ctl line is gone from the docs"
    );
    assert!(
        failures.is_empty(),
        "{} of {checked} command lines of README.md and docs/ do not parse:\n{}",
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

/// The deployment chapter's operator line, as written (options after the
/// request), against a real supervisor and servo: it enables the system.
#[test]
fn the_deployment_chapters_ctl_line_enables_a_running_system() {
    let deployment = std::fs::read_to_string(workspace_root().join("docs/deployment.md"))
        .expect("docs/deployment.md");
    let line = mbfc_lines(&deployment)
        .into_iter()
        .find(|l| l.starts_with("mbfc ctl enable ") && !l.contains('|'))
        .expect("docs/deployment.md shows `mbfc ctl enable …`");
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
