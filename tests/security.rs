//! Local users: a run lock, runtime directory or iceoryx2 shared-memory file
//! that another user made is refused with its owner named, before anything
//! starts; a malformed one is refused instead of hanging.
//!
//! The tests run as root (like CI) and play the other user with chown to
//! `nobody` (uid 65534); without root they cannot make such files and only
//! the checks that need no other user run.

mod common;

use common::{mbfc_bin, scratch_dir, unique_domain, workspace_root};
use mbfc_protocol::runtime::{RUNTIME_DIR_ENV, global_mgmt_path};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const NOBODY: u32 = 65534;

fn root() -> bool {
    // SAFETY: geteuid cannot fail.
    unsafe { libc::geteuid() == 0 }
}

/// A short private runtime directory (iceoryx2's socket paths must fit in
/// 108 bytes, so not under the target directory).
fn runtime_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(format!("/tmp/mbfct{}{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir(&dir).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
    dir
}

/// `mbfc run` in `domain` with runtime files in `rt`: it must fail within
/// a few seconds, start nothing, and its error must name each of `must`.
fn run_refused(rt: &Path, domain: &str, must: &[&str]) -> String {
    let out_dir = scratch_dir(&format!("sec-{domain}"));
    let t0 = Instant::now();
    let out = std::process::Command::new(mbfc_bin())
        .args([
            "run",
            "--set",
            &format!("ipc.domain={domain}"),
            "--duration",
            "1",
            "--out",
        ])
        .arg(out_dir.join("run"))
        .env(RUNTIME_DIR_ENV, rt)
        .current_dir(workspace_root())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    for m in must {
        assert!(err.contains(m), "the error does not name {m:?}:\n{err}");
    }
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "refusing took {:?}",
        t0.elapsed()
    );
    assert!(
        !out_dir.join("run").join("servo.log").exists(),
        "a process started anyway"
    );
    err
}

#[test]
fn a_run_lock_owned_by_another_user_is_refused_naming_the_owner() {
    if !root() {
        eprintln!("skipped: needs root to make a file of another user");
        return;
    }
    let rt = runtime_dir("lock");
    let d = unique_domain("lock");
    let lock = rt.join(format!("run-{d}.lock"));
    std::fs::write(&lock, b"").unwrap();
    std::os::unix::fs::chown(&lock, Some(NOBODY), Some(NOBODY)).unwrap();
    run_refused(
        &rt,
        &d,
        &[&lock.display().to_string(), "nobody", "uid 65534"],
    );
    let _ = std::fs::remove_dir_all(&rt);
}

#[test]
fn a_runtime_directory_owned_by_another_user_is_refused_naming_the_owner() {
    if !root() {
        eprintln!("skipped: needs root to make a directory of another user");
        return;
    }
    let rt = runtime_dir("dir");
    std::os::unix::fs::chown(&rt, Some(NOBODY), Some(NOBODY)).unwrap();
    let d = unique_domain("dir");
    run_refused(&rt, &d, &[&rt.display().to_string(), "nobody"]);
    // Nothing was made in it on the way.
    assert_eq!(std::fs::read_dir(&rt).unwrap().count(), 0);
    let _ = std::fs::remove_dir_all(&rt);
}

#[test]
fn a_runtime_directory_open_to_others_or_a_symlinked_lock_is_refused() {
    let rt = runtime_dir("mode");
    std::fs::set_permissions(&rt, std::fs::Permissions::from_mode(0o777)).unwrap();
    let d = unique_domain("mode");
    run_refused(&rt, &d, &[&rt.display().to_string(), "mode 0777"]);
    std::fs::set_permissions(&rt, std::fs::Permissions::from_mode(0o700)).unwrap();
    // A lock planted as a symlink: refused, and its target never created.
    let target = rt.join("elsewhere");
    std::os::unix::fs::symlink(&target, rt.join(format!("run-{d}.lock"))).unwrap();
    run_refused(&rt, &d, &["symlink"]);
    assert!(!target.exists(), "the lock followed the symlink");
    let _ = std::fs::remove_dir_all(&rt);
}

#[test]
fn a_shared_memory_file_owned_by_another_user_is_refused_naming_the_owner() {
    if !root() {
        eprintln!("skipped: needs root to make a file of another user");
        return;
    }
    let rt = runtime_dir("shm");
    let d = unique_domain("shm");
    let shm = global_mgmt_path(&format!("mbfc.{d}."));
    // What another user's process of iceoryx2 0.10 would have left there.
    let mut data = [0u8; 16];
    data[..8].copy_from_slice(&(10u64 << 16).to_ne_bytes());
    std::fs::write(&shm, data).unwrap();
    std::os::unix::fs::chown(&shm, Some(NOBODY), Some(NOBODY)).unwrap();
    run_refused(&rt, &d, &[&shm.display().to_string(), "nobody"]);
    let _ = std::fs::remove_file(&shm);
    let _ = std::fs::remove_dir_all(&rt);
}

#[test]
fn a_truncated_shared_memory_file_is_an_error_not_a_hang() {
    let rt = runtime_dir("trunc");
    let d = unique_domain("trunc");
    let shm = global_mgmt_path(&format!("mbfc.{d}."));
    std::fs::write(&shm, b"").unwrap();
    run_refused(
        &rt,
        &d,
        &[&shm.display().to_string(), "malformed", "0 bytes"],
    );
    let _ = std::fs::remove_file(&shm);
    let _ = std::fs::remove_dir_all(&rt);
}

/// A system's shared-memory file is private to its user: no other user can
/// overwrite or truncate it.
#[test]
fn a_domains_shared_memory_file_is_private() {
    let d = unique_domain("priv");
    let shm = global_mgmt_path(&format!("mbfc.{d}."));
    let out = std::process::Command::new(mbfc_bin())
        .args(["topic", "echo", "/servo/state", "--wait", "0.2"])
        .args(["--set", &format!("ipc.domain={d}")])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let mode = std::fs::metadata(&shm).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "{} has mode {mode:o}", shm.display());
    let _ = std::fs::remove_file(&shm);
}
