//! Fuzzing the configuration against the real `mbfc` binary: a seeded
//! generator mutates `config/sim.toml` (values of every type, extreme and
//! subnormal floats, NaN spelled as a string, huge integers, wrong types,
//! overlong strings, removed, duplicated and unknown keys, broken `extends`,
//! truncated files) and `--set` overrides, and runs the commands that load
//! and use a configuration. Whatever the input, each command ends by itself
//! with exit 0 or 2: never a panic (101), an abort (134), a signal or a hang.

mod common;

use common::{mbfc_bin, scratch_dir, workspace_root};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const FILES: usize = 320;
const OVERRIDES: usize = 120;
const SEED: u64 = 0x6d62_6663_2d63_6667;
/// `MBFC_CONFIG_FUZZ_SEED=N` and `MBFC_CONFIG_FUZZ_TIMES=K` run another
/// seed, K times as many cases (the default is what CI runs).
fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok()?.parse().ok()
}
/// Far above what any case needs (a valid experiment takes well under a
/// second): only a hang gets near it.
const TIMEOUT: Duration = Duration::from_secs(60);

/// splitmix64: small, seeded, the same sequence on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    fn chance(&mut self, percent: usize) -> bool {
        self.below(100) < percent
    }
}

type KeyPath = Vec<String>;

fn leaves(t: &toml::Table, prefix: &[String], out: &mut Vec<(KeyPath, toml::Value)>) {
    for (k, v) in t {
        let mut p = prefix.to_vec();
        p.push(k.clone());
        match v {
            toml::Value::Table(t) => leaves(t, &p, out),
            v => out.push((p, v.clone())),
        }
    }
}

fn get_table<'a>(t: &'a mut toml::Table, path: &[String]) -> Option<&'a mut toml::Table> {
    let mut node = t;
    for k in path {
        node = node.get_mut(k)?.as_table_mut()?;
    }
    Some(node)
}

/// A value of the same type as `like`, picked to hurt.
fn nasty_same_type(rng: &mut Rng, like: &toml::Value) -> toml::Value {
    use toml::Value as V;
    match like {
        V::Float(x) if rng.chance(40) => {
            // Plausible but unusual: these load, and then run.
            V::Float(x * rng.pick(&[0.0, 0.1, 0.5, 0.9, 1.1, 2.0, 5.0, 20.0]))
        }
        V::Integer(i) if rng.chance(30) => V::Integer(i * *rng.pick(&[0, 2, 4, 10]) / 2),
        V::Float(x) => {
            let x = *x;
            V::Float(*rng.pick(&[
                0.0,
                -0.0,
                -1.0,
                1e308,
                -1e308,
                f64::MAX,
                f64::MIN_POSITIVE,
                1e-320,
                5e-324,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NAN,
                1e20,
                1e12,
                1e7,
                -1e7,
                x * 10.0,
                x * 1e3,
                x * 1e-3,
                -x,
                x + 1e-9,
            ]))
        }
        V::Integer(i) => {
            let i = *i;
            V::Integer(*rng.pick(&[
                0,
                -1,
                1,
                i64::MAX,
                i64::MIN,
                1 << 32,
                (1 << 31) - 1,
                255,
                256,
                65_535,
                65_536,
                1_000_000_000_000,
                i.saturating_mul(1000),
                -i,
                i + 1,
            ]))
        }
        V::Boolean(b) => V::Boolean(!b),
        V::String(s) => V::String(match rng.below(10) {
            0 => String::new(),
            1 => "x".repeat(100_000),
            2 => "\u{0}".to_string(),
            3 => "nan".to_string(),
            4 => "ünïcödé ✓".to_string(),
            5 => format!("csv:{}", "a/".repeat(3000)),
            6 => format!("{s}{s}"),
            7 => (*rng.pick(&[
                "paper",
                "fifo",
                "can",
                "socketcan",
                "matched",
                "hold",
                "sine",
            ]))
            .to_string(),
            8 => format!("csv:/nonexistent/{}.csv", rng.next()),
            _ => format!("{s}x"),
        }),
        V::Array(a) => V::Array(match rng.below(7) {
            0 => Vec::new(),
            1 => vec![V::Float(1e308), V::Float(1e308)],
            2 => vec![V::Float(f64::NAN), V::Float(f64::NAN)],
            3 => {
                let mut a = a.clone();
                a.extend(a.clone());
                a.push(V::Integer(0));
                a
            }
            4 => vec![V::Float(1.0); 1000],
            5 => vec![V::Integer(i64::MAX), V::Integer(0)],
            _ => a
                .iter()
                .map(|v| match v {
                    V::Array(_) => V::Array(vec![V::Float(f64::MAX); 3]),
                    v => nasty_same_type(rng, v),
                })
                .collect(),
        }),
        other => other.clone(),
    }
}

/// A value of another type.
fn wrong_type(rng: &mut Rng) -> toml::Value {
    use toml::Value as V;
    match rng.below(9) {
        0 => V::String("nan".into()),
        1 => V::String("1e308".into()),
        2 => V::String("abc".into()),
        3 => V::Boolean(true),
        4 => V::Integer(i64::MAX),
        5 => V::Float(1e-320),
        6 => V::Array(vec![V::String("x".into())]),
        7 => V::Table(toml::Table::from_iter([("a".to_string(), V::Integer(1))])),
        _ => V::String("-inf".into()),
    }
}

fn nasty(rng: &mut Rng, like: &toml::Value) -> toml::Value {
    if rng.chance(80) {
        nasty_same_type(rng, like)
    } else {
        wrong_type(rng)
    }
}

/// One mutated configuration file's text.
/// The first mutation of case `index` is at key `index` (every key gets
/// one), the others anywhere.
fn mutated_file(
    rng: &mut Rng,
    index: usize,
    base: &toml::Table,
    all: &[(KeyPath, toml::Value)],
) -> String {
    let mut t = base.clone();
    let n = *rng.pick(&[1, 1, 1, 1, 1, 2, 2, 3, 4, 6]);
    for m in 0..n {
        let (path, value) = if m == 0 {
            all[index % all.len()].clone()
        } else {
            rng.pick(all).clone()
        };
        let (last, parent) = path.split_last().unwrap();
        match rng.below(20) {
            // Mostly: a bad value in a real key.
            0..=13 => {
                if let Some(p) = get_table(&mut t, parent) {
                    p.insert(last.clone(), nasty(rng, &value));
                }
            }
            14 | 15 => {
                if let Some(p) = get_table(&mut t, parent) {
                    p.remove(last);
                }
            }
            16 => {
                t.remove(&path[0]);
            }
            17 => {
                if let Some(p) = get_table(&mut t, parent) {
                    p.insert(format!("{last}_typo"), value.clone());
                }
            }
            18 => {
                let junk = wrong_type(rng);
                let key = *rng.pick(&["nosuch", "Arm", "arm ", "extends"]);
                t.insert(key.to_string(), junk);
            }
            _ => {
                let ext = rng
                    .pick(&[
                        toml::Value::String("sim.toml".into()),
                        toml::Value::String("missing.toml".into()),
                        toml::Value::String("self.toml".into()),
                        toml::Value::String(String::new()),
                        toml::Value::Integer(3),
                    ])
                    .clone();
                t.insert("extends".into(), ext);
            }
        }
    }
    let mut text = toml::to_string(&t).unwrap_or_default();
    match rng.below(20) {
        // A duplicated key: a TOML error.
        0 => {
            let lines: Vec<&str> = text.lines().collect();
            let keyed: Vec<usize> = (0..lines.len())
                .filter(|i| lines[*i].contains(" = "))
                .collect();
            if !keyed.is_empty() {
                let i = *rng.pick(&keyed);
                let mut out: Vec<&str> = lines.clone();
                out.insert(i + 1, lines[i]);
                text = out.join("\n");
            }
        }
        // A truncated file.
        1 => {
            let mut cut = rng.below(text.len().max(1));
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            text.truncate(cut);
        }
        // NaN and infinities spelled as strings, by hand.
        2 => text = text.replacen(" = 0.", " = \"nan\" # 0.", 1),
        _ => {}
    }
    text
}

/// One `--set` argument.
fn mutated_set(rng: &mut Rng, index: usize, all: &[(KeyPath, toml::Value)]) -> String {
    // Over the keys in a stride, so the overrides cover the sections too.
    let (path, value) = all[(index * 7) % all.len()].clone();
    let key = match rng.below(20) {
        0 => format!("{}.nosuch", path[0]),
        1 => format!("{}.deeper", path.join(".")),
        2 => (*rng.pick(&[
            "",
            ".x",
            "x.",
            "a..b",
            "control",
            "nosuch.section",
            "extends",
        ]))
        .to_string(),
        _ => path.join("."),
    };
    let text = match rng.below(10) {
        0 => (*rng.pick(&[
            "nan",
            "\"nan\"",
            "inf",
            "-inf",
            "1e308",
            "1e-320",
            "5e-324",
            "-0",
            "",
            "=",
            "[",
            "{a=1}",
            "0x7fffffffffffffff",
            "99999999999999999999",
            "true",
            "[1e308,1e308]",
            "\"\"",
        ]))
        .to_string(),
        1 => "y".repeat(20_000),
        _ => nasty(rng, &value).to_string(),
    };
    format!("{key}={text}")
}

#[derive(Debug)]
struct Outcome {
    code: Option<i32>,
    stderr: String,
    elapsed: Duration,
}

/// Run `mbfc args` with a deadline; a hang is killed and reported.
fn run(args: &[String], cwd: &Path) -> Outcome {
    let start = Instant::now();
    let mut child = Command::new(mbfc_bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn mbfc");
    // Drain stderr while waiting, so a chatty child cannot block on the pipe.
    let mut pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut pipe, &mut s);
        s
    });
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break Some(status);
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let stderr = reader.join().unwrap_or_default();
    Outcome {
        code: status.and_then(|s| s.code()),
        stderr,
        elapsed: start.elapsed(),
    }
}

struct Case {
    name: String,
    /// The configuration options: `--config FILE` or `--set K=V`.
    options: Vec<String>,
}

/// The commands a case runs: a check always; for a valid configuration,
/// the commands that use it; for an invalid one, now and then an
/// experiment too, which must refuse it the same way.
fn commands(valid: bool, index: usize) -> Vec<Vec<&'static str>> {
    let mut v = Vec::new();
    if valid {
        v.push(vec!["config", "show"]);
        v.push(vec![
            "experiment",
            "telerobotic",
            "--controller",
            "matched",
            "--json",
        ]);
        v.push(vec![
            "experiment",
            "passivity-1dof",
            "--mass-ratio",
            "1.2",
            "--json",
        ]);
        v.push(vec![
            "experiment",
            "push",
            "--controller",
            "point-mass",
            "--json",
        ]);
    } else if index.is_multiple_of(4) {
        v.push(vec![
            "experiment",
            "telerobotic",
            "--controller",
            "matched",
            "--json",
        ]);
    }
    v
}

#[test]
fn mutated_configurations_never_panic_abort_or_hang() {
    let root = workspace_root();
    let sim_text = std::fs::read_to_string(root.join("config/sim.toml")).unwrap();
    let base: toml::Table = toml::from_str(&sim_text).unwrap();
    let mut all = Vec::new();
    leaves(&base, &[], &mut all);
    assert!(
        all.len() >= 100 && all.len() <= FILES,
        "every key gets a mutation"
    );
    // The Option keys sim.toml leaves out (the plant faults) get values too.
    for key in [
        "force_spike_at_s",
        "force_dropout_at_s",
        "wall_stiffness_at_s",
    ] {
        all.push((
            vec!["faults".to_string(), key.to_string()],
            toml::Value::Float(1.0),
        ));
    }
    let dir = scratch_dir("config-fuzz");
    std::fs::write(dir.join("sim.toml"), &sim_text).unwrap();
    // sim.toml's robot is beside it.
    std::fs::create_dir_all(dir.join("robots")).unwrap();
    std::fs::copy(
        root.join("config/robots/planar2.urdf"),
        dir.join("robots/planar2.urdf"),
    )
    .unwrap();
    std::fs::write(dir.join("self.toml"), "extends = \"self.toml\"\n").unwrap();

    let mut rng = Rng(env_u64("MBFC_CONFIG_FUZZ_SEED").unwrap_or(SEED));
    let times = env_u64("MBFC_CONFIG_FUZZ_TIMES").unwrap_or(1).max(1) as usize;
    let (files, overrides) = (FILES * times, OVERRIDES * times);
    let mut cases = Vec::new();
    for i in 0..files {
        let path: PathBuf = dir.join(format!("case{i:03}.toml"));
        std::fs::write(&path, mutated_file(&mut rng, i, &base, &all)).unwrap();
        cases.push(Case {
            name: path.file_name().unwrap().to_string_lossy().to_string(),
            options: vec!["--config".into(), path.to_string_lossy().to_string()],
        });
    }
    for i in 0..overrides {
        let set = mutated_set(&mut rng, i, &all);
        cases.push(Case {
            name: format!("set{i:03}"),
            options: vec!["--set".into(), set],
        });
    }

    let started = Instant::now();
    let failures = Mutex::new(Vec::<String>::new());
    // (valid, refused) per kind, commands run, slowest command.
    let tally = Mutex::new((
        BTreeMap::<&str, (usize, usize)>::new(),
        0usize,
        Duration::ZERO,
    ));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get()) + 1;
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(case) = cases.get(i) else { break };
                    let judge = |cmd: &[&str], out: &Outcome| -> Option<String> {
                        let ok = matches!(out.code, Some(0) | Some(2))
                            && !out.stderr.contains("panicked");
                        (!ok).then(|| {
                            let shown: String = case.options.join(" ").chars().take(200).collect();
                            let tail: String = out.stderr.chars().take(600).collect();
                            format!(
                                "{}: mbfc {} {shown}: exit {:?} after {:?}\n{tail}",
                                case.name,
                                cmd.join(" "),
                                out.code,
                                out.elapsed
                            )
                        })
                    };
                    let mut args: Vec<String> = vec!["config".into(), "check".into()];
                    args.extend(case.options.iter().cloned());
                    let check = run(&args, &dir);
                    let mut ran = vec![check.elapsed];
                    if let Some(f) = judge(&["config", "check"], &check) {
                        failures.lock().unwrap().push(f);
                        continue;
                    }
                    let valid = check.code == Some(0);
                    for cmd in commands(valid, i) {
                        let mut args: Vec<String> = cmd.iter().map(|s| s.to_string()).collect();
                        args.extend(case.options.iter().cloned());
                        let out = run(&args, &dir);
                        ran.push(out.elapsed);
                        if let Some(f) = judge(&cmd, &out) {
                            failures.lock().unwrap().push(f);
                        } else if out.code != check.code {
                            failures.lock().unwrap().push(format!(
                                "{}: `config check` said {:?}, mbfc {} said {:?}: {}",
                                case.name,
                                check.code,
                                cmd.join(" "),
                                out.code,
                                out.stderr.chars().take(300).collect::<String>()
                            ));
                        }
                    }
                    let kind = if case.options[0] == "--config" {
                        "file"
                    } else {
                        "set"
                    };
                    let mut t = tally.lock().unwrap();
                    let e = t.0.entry(kind).or_default();
                    if valid {
                        e.0 += 1;
                    } else {
                        e.1 += 1;
                    }
                    t.1 += ran.len();
                    t.2 = t.2.max(ran.into_iter().max().unwrap_or_default());
                }
            });
        }
    });
    let (kinds, commands_run, slowest) = tally.into_inner().unwrap();
    eprintln!(
        "config fuzz: {files} files, {overrides} --set overrides, {commands_run} commands in {:.1} s \
         ({workers} at a time, slowest {:.2} s); valid/refused: {kinds:?}",
        started.elapsed().as_secs_f64(),
        slowest.as_secs_f64()
    );
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n---\n")
    );
    // The generator must exercise both sides: configurations that load and
    // run, and ones that are refused.
    for (kind, (valid, refused)) in &kinds {
        assert!(
            *valid >= 10 && *refused >= 10,
            "{kind}: {valid} valid, {refused} refused"
        );
    }
}
