//! The tools the top-level tests need and cannot install themselves
//! (python3 with venv, tmux, systemd-analyze), checked once before any test
//! runs: this crate's build script fails the build of the tests, naming
//! every missing tool and the command that installs it. The tests use the
//! same table for their messages if a tool disappears after the check.
//!
//! Only the root package's tests and benchmarks depend on this crate (a
//! dev-dependency), so `cargo build` and `cargo run` never run the check.

mod tools;

pub use tools::{PYTHON, PYTHON_MIN, TOOLS, Tool, check_python, find_on_path, python_program};

/// The tool in [`TOOLS`] named `program` (for a test's message).
pub fn tool(program: &str) -> &'static Tool {
    TOOLS
        .iter()
        .find(|t| t.program == program)
        .unwrap_or_else(|| panic!("{program} is not in mbfc-test-preflight's TOOLS"))
}
