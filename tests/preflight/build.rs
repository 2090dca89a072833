//! The test suite's preflight: every tool the top-level tests shell out to
//! and cannot install themselves, checked once before any test runs. Each
//! missing one is named with the command that installs it, all at once, and
//! the build of the tests fails.
//!
//! Why here: cargo compiles every selected test target before it runs any,
//! and builds a dev-dependency only for tests, benchmarks and examples. So
//! the build script of a dev-dependency of the root package runs before any
//! test, once for the whole suite whichever test targets are selected
//! (`--workspace`, `--test tui`), and never for `cargo build` or `cargo run`
//! of the binary. A first-running test binary instead would rely on the
//! order cargo runs test binaries in (not documented; by package and target
//! name today), would be skipped by `cargo test --test logger`, and under
//! `--no-fail-fast` the other tests would still fail one by one.
//!
//! Cargo keeps a passing result: the check runs again when PATH,
//! MBFC_TEST_PYTHON or MBFC_SKIP_PREFLIGHT change, or when a program it
//! found changes or disappears. `MBFC_SKIP_PREFLIGHT=1` turns the errors
//! into warnings (the tests needing a missing tool then fail on their own).

#[path = "src/tools.rs"]
mod tools;

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-changed=src/tools.rs");
    for var in ["PATH", "MBFC_TEST_PYTHON", "MBFC_SKIP_PREFLIGHT"] {
        println!("cargo::rerun-if-env-changed={var}");
    }

    let mut missing = Vec::new();
    let python = tools::python_program();
    match tools::find_on_path(&python) {
        None => missing.push(tools::PYTHON.missing(&format!("`{python}` is not on PATH"))),
        Some(found) => {
            watch(&found);
            match tools::check_python(&python) {
                Ok((exe, _version)) => watch(std::path::Path::new(&exe)),
                Err(e) => missing.push(e),
            }
        }
    }
    for tool in tools::TOOLS {
        match tools::find_on_path(tool.program) {
            Some(found) => watch(&found),
            None => missing.push(tool.missing("not found on PATH")),
        }
    }

    if missing.is_empty() {
        return;
    }
    let skip = std::env::var("MBFC_SKIP_PREFLIGHT").is_ok_and(|v| v == "1");
    let level = if skip { "warning" } else { "error" };
    println!(
        "cargo::{level}=the tests need {} program(s) this machine lacks (.ci/run installs them all):",
        missing.len()
    );
    for m in &missing {
        println!("cargo::{level}=  {m}");
    }
    if !skip {
        println!(
            "cargo::error=MBFC_SKIP_PREFLIGHT=1 builds the tests anyway; those needing a missing program will fail"
        );
    }
}

/// Run the check again if this program is replaced or removed.
fn watch(path: &std::path::Path) {
    println!("cargo::rerun-if-changed={}", path.display());
}
