//! Support for the workspace's cross-crate tests and benchmarks: finding (and
//! if need be building) the real `mbfc` binary, and scratch directories.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The `mbfc` binary of the same profile as the running test, built on first
/// use. `MBFC_BIN` overrides it (e.g. to test an installed binary).
pub fn mbfc_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("MBFC_BIN") {
            return PathBuf::from(p);
        }
        // Tests run from target/<profile>/deps/; the binary lives in target/<profile>/.
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>/deps layout")
            .to_path_buf();
        let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--quiet", "-p", "mbfc", "--bin", "mbfc"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env("CARGO_TARGET_DIR", &target_dir);
        if !cfg!(debug_assertions) {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build for the mbfc binary");
        assert!(status.success(), "cargo build -p mbfc failed");
        profile_dir.join("mbfc")
    })
}

/// The workspace root (where `config/` lives).
pub fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty scratch directory for one test, under the target directory
/// so CI cleans it with the build.
pub fn scratch_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let base = exe
        .parent()
        .and_then(Path::parent)
        .map_or_else(std::env::temp_dir, |p| p.join("test-scratch"));
    let dir = base.join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// `mbfc` with these arguments, run to completion from the workspace root.
pub fn run_mbfc(args: &[&str]) -> std::process::Output {
    Command::new(mbfc_bin())
        .args(args)
        .current_dir(workspace_root())
        .output()
        .expect("run mbfc")
}
