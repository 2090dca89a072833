//! The tests' own Python: a virtual environment under the target directory
//! with the pinned packages of tests/requirements.txt, created on first use
//! and reused by every later test run. The system Python is never changed
//! (Debian's refuses `pip install` anyway: PEP 668).
//!
//! Several test binaries and threads may ask for it at once: one builds it
//! under an exclusive lock on `test-venv.lock`, the others wait and then
//! find it ready. `test-venv/ready` is written last, atomically (rename),
//! and records what the venv was built from (the requirements' hash and the
//! base interpreter), so an interrupted build or a changed pin builds it
//! again from scratch.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The requirements, compiled in: a changed pin rebuilds the tests and
/// changes the venv's key.
const REQUIREMENTS: &str = include_str!("../requirements.txt");

/// The venv's Python, with every package of tests/requirements.txt
/// importable. Panics (for every test that asks) with what went wrong and
/// what to do, if the venv cannot be built.
pub fn python() -> &'static Path {
    static VENV: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match VENV.get_or_init(|| ensure_venv(&venv_dir())) {
        Ok(python) => python,
        Err(e) => panic!("the tests' Python venv: {e}"),
    }
}

/// `python()` ready to take arguments.
pub fn python_command() -> Command {
    Command::new(python())
}

/// Where the venv lives: next to the build's profile directories
/// (`target/test-venv` for `target/release/mbfc`).
pub fn venv_dir() -> PathBuf {
    let profile_dir = super::mbfc_bin()
        .parent()
        .expect("CARGO_BIN_EXE_mbfc has a directory");
    profile_dir
        .parent()
        .unwrap_or(profile_dir)
        .join("test-venv")
}

fn ensure_venv(dir: &Path) -> Result<PathBuf, String> {
    let base = mbfc_test_preflight::python_program();
    let (base_exe, base_version) = mbfc_test_preflight::check_python(&base)?;
    let key = format!(
        "requirements fnv1a64 {:016x}\nbase {base_exe}\nversion {base_version}\n",
        fnv1a64(REQUIREMENTS.as_bytes())
    );
    let python = dir.join("bin/python");
    let ready = dir.join("ready");

    let parent = dir.parent().expect("the venv has a parent");
    std::fs::create_dir_all(parent).map_err(|e| format!("create {}: {e}", parent.display()))?;
    let lock_path = parent.join("test-venv.lock");
    let lock = std::fs::File::create(&lock_path)
        .map_err(|e| format!("open {}: {e}", lock_path.display()))?;
    lock.lock()
        .map_err(|e| format!("lock {}: {e}", lock_path.display()))?;

    if std::fs::read_to_string(&ready).is_ok_and(|k| k == key) && python.exists() {
        return Ok(python);
    }

    eprintln!(
        "creating the tests' Python venv at {} from tests/requirements.txt (once)",
        dir.display()
    );
    match std::fs::remove_dir_all(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(format!("remove the old {}: {e}", dir.display()));
        }
        _ => {}
    }
    run(
        Command::new(&base).arg("-m").arg("venv").arg(dir),
        &format!("`{base} -m venv {}`", dir.display()),
        "Debian/Ubuntu need python3-venv for it: apt-get install python3-venv",
    )?;
    let requirements = dir.join("requirements.txt");
    std::fs::write(&requirements, REQUIREMENTS)
        .map_err(|e| format!("write {}: {e}", requirements.display()))?;
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--no-input",
                "--disable-pip-version-check",
            ])
            .args(["--quiet", "--requirement"])
            .arg(&requirements),
        "pip installing tests/requirements.txt from PyPI",
        "it needs PyPI once (or a mirror: PIP_INDEX_URL); later runs reuse the venv",
    )?;
    check_isolated(&python, dir)?;

    let tmp = dir.join("ready.tmp");
    std::fs::write(&tmp, &key).map_err(|e| format!("write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &ready).map_err(|e| format!("rename to {}: {e}", ready.display()))?;
    Ok(python)
}

/// Runs `cmd`, its output kept for the error.
fn run(cmd: &mut Command, what: &str, hint: &str) -> Result<(), String> {
    let out = cmd
        .output()
        .map_err(|e| format!("{what} did not start: {e}; {hint}"))?;
    if out.status.success() {
        return Ok(());
    }
    Err(format!(
        "{what} failed ({}); {hint}:\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    ))
}

/// The venv must not see the system's site-packages: a package the tests
/// use is then always the pinned one, never one that happens to be
/// installed on the machine.
fn check_isolated(python: &Path, dir: &Path) -> Result<(), String> {
    let out = Command::new(python)
        .args([
            "-c",
            "import sys, site; print(sys.prefix); print(*site.getsitepackages(), sep='\\n')",
        ])
        .output()
        .map_err(|e| format!("run {}: {e}", python.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let real = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let dir = real(dir);
    let outside: Vec<&str> = text
        .lines()
        .filter(|l| !real(Path::new(l)).starts_with(&dir))
        .collect();
    if !out.status.success() || !outside.is_empty() {
        return Err(format!(
            "{} sees packages outside its venv {}: {outside:?}",
            python.display(),
            dir.display()
        ));
    }
    Ok(())
}

/// FNV-1a, 64 bits: a hash that stays the same across Rust releases
/// (std's DefaultHasher may change), for the venv's key.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}
