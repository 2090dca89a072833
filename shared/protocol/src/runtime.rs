//! The files a system keeps while it runs, private to the user running it.
//!
//! Lock files and iceoryx2's files (its root path: node and service
//! records, event sockets) live in one directory owned by the running user
//! with mode 0700: `$MBFC_RUNTIME_DIR` if set, else `/run/mbfc` for root,
//! else `$XDG_RUNTIME_DIR/mbfc`, else `/tmp/mbfc-<uid>`. A directory that
//! another user owns, that is a symlink, or that others can enter is
//! refused, naming its owner: in a shared `/tmp` anyone could have made it.
//!
//! iceoryx2 0.10 also keeps one file per domain in `/dev/shm`, the global
//! management segment, and makes it readable and writable by everyone
//! (`enable_global_access(true)`, hard-coded in its
//! `node/global_management_segment.rs`; no configuration changes it). Any
//! local user could overwrite it (every new process of the domain then
//! fails) or truncate it (they then hang). So each process creates that
//! segment itself, mode 0600, before iceoryx2 looks for it, in the layout
//! iceoryx2 expects (checked by the tests against the file iceoryx2 makes),
//! and refuses an existing one that another user owns or that is malformed.

use std::ffi::CStr;
use std::fs::File;
use std::io::Write;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Overrides where the runtime files go (all processes of a system must agree).
pub const RUNTIME_DIR_ENV: &str = "MBFC_RUNTIME_DIR";

/// A runtime file or directory that cannot be trusted or used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RuntimeError {
    /// Owned by another user: anyone could have made it in a shared place.
    ForeignOwner {
        /// The file or directory.
        path: PathBuf,
        /// The user that owns it.
        owner: String,
        /// The user this process runs as.
        user: String,
    },
    /// Ours, but not what it must be (a symlink, not a directory, open to others).
    Unsafe {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// Not a file iceoryx2 could have written (truncated, another size, another version).
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// Reading or making it failed.
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The system's error.
        message: String,
    },
}

impl std::fmt::Display for RuntimeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RuntimeError::ForeignOwner { path, owner, user } => write!(
                f,
                "{} is owned by {owner}, not by {user} who runs this system: refused \
                 (another user may have made it to take over or block the system; \
                 remove it, or set {RUNTIME_DIR_ENV} to a directory of your own)",
                path.display()
            ),
            RuntimeError::Unsafe { path, problem } => {
                write!(f, "{}: {problem}: refused", path.display())
            }
            RuntimeError::Malformed { path, problem } => write!(
                f,
                "{} is malformed ({problem}); with no process of this ipc domain running, \
                 remove it (rm {}) and start again",
                path.display(),
                path.display()
            ),
            RuntimeError::Io { path, message } => write!(f, "{}: {message}", path.display()),
        }
    }
}

impl std::error::Error for RuntimeError {}

fn io_err(path: &Path, e: std::io::Error) -> RuntimeError {
    RuntimeError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn euid() -> u32 {
    // SAFETY: geteuid cannot fail.
    unsafe { libc::geteuid() }
}

/// "name (uid N)" for a uid, or "uid N" without a passwd entry.
pub fn user_name(uid: u32) -> String {
    let mut buf = vec![0u8; 4096];
    // SAFETY: getpwuid_r with a zeroed passwd, a buffer of its stated size
    // and a result pointer; the name is read only when it reports success.
    let name = unsafe {
        let mut pw: libc::passwd = std::mem::zeroed();
        let mut result: *mut libc::passwd = std::ptr::null_mut();
        let rc = libc::getpwuid_r(
            uid,
            &mut pw,
            buf.as_mut_ptr().cast(),
            buf.len(),
            &mut result,
        );
        (rc == 0 && !result.is_null() && !pw.pw_name.is_null())
            .then(|| CStr::from_ptr(pw.pw_name).to_string_lossy().into_owned())
    };
    match name {
        Some(n) => format!("{n} (uid {uid})"),
        None => format!("uid {uid}"),
    }
}

fn check_owner(path: &Path, meta: &std::fs::Metadata) -> Result<(), RuntimeError> {
    if meta.uid() != euid() {
        return Err(RuntimeError::ForeignOwner {
            path: path.to_path_buf(),
            owner: user_name(meta.uid()),
            user: user_name(euid()),
        });
    }
    Ok(())
}

/// The directory of this user's runtime files, created (0700) if missing,
/// and checked: a directory (not a symlink), ours, closed to others.
pub fn runtime_dir() -> Result<PathBuf, RuntimeError> {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    let dir = if let Some(d) = env(RUNTIME_DIR_ENV) {
        d
    } else if euid() == 0 {
        PathBuf::from("/run/mbfc")
    } else if let Some(x) = env("XDG_RUNTIME_DIR").filter(|p| p.is_absolute()) {
        x.join("mbfc")
    } else {
        PathBuf::from(format!("/tmp/mbfc-{}", euid()))
    };
    private_dir(&dir)?;
    Ok(dir)
}

/// Create `dir` with mode 0700 if it is missing, then check it.
pub fn private_dir(dir: &Path) -> Result<(), RuntimeError> {
    if let Some(parent) = dir.parent()
        && !parent.as_os_str().is_empty()
        && !parent.exists()
    {
        std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
    }
    let mut builder = std::fs::DirBuilder::new();
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    match builder.create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io_err(dir, e)),
    }
    let meta = std::fs::symlink_metadata(dir).map_err(|e| io_err(dir, e))?;
    if meta.file_type().is_symlink() {
        return Err(RuntimeError::Unsafe {
            path: dir.to_path_buf(),
            problem: "is a symlink, where the runtime directory must be".to_string(),
        });
    }
    check_owner(dir, &meta)?;
    if !meta.is_dir() {
        return Err(RuntimeError::Unsafe {
            path: dir.to_path_buf(),
            problem: "is not a directory".to_string(),
        });
    }
    if meta.mode() & 0o077 != 0 {
        return Err(RuntimeError::Unsafe {
            path: dir.to_path_buf(),
            problem: format!(
                "has mode {:04o}: others may enter it; it must be 0700 (chmod 700 {})",
                meta.mode() & 0o7777,
                dir.display()
            ),
        });
    }
    Ok(())
}

/// Open (creating if missing, mode 0600) a file in a runtime directory for
/// a lock: never through a symlink, and only if it is ours.
pub fn open_private_file(path: &Path) -> Result<File, RuntimeError> {
    let file = File::options()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
        .map_err(|e| {
            if e.raw_os_error() == Some(libc::ELOOP) {
                RuntimeError::Unsafe {
                    path: path.to_path_buf(),
                    problem: "is a symlink".to_string(),
                }
            } else {
                io_err(path, e)
            }
        })?;
    let meta = file.metadata().map_err(|e| io_err(path, e))?;
    check_owner(path, &meta)?;
    if !meta.is_file() {
        return Err(RuntimeError::Unsafe {
            path: path.to_path_buf(),
            problem: "is not a regular file".to_string(),
        });
    }
    Ok(file)
}

/// iceoryx2's name for its global management segment: the domain's prefix,
/// the SHA-1 of the segment's type name, "_node", its version, the suffix.
const GLOBAL_MGMT_TYPE_HASH: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
/// The version iceoryx2 writes into its segments: (major << 32) | (minor << 16) | patch.
const ICEORYX2_VERSION: (u64, u64, u64) = (0, 10, 0);
/// The segment: the version (u64), the node counter (u32), padding.
const GLOBAL_MGMT_SIZE: u64 = 16;

/// The global management segment of the domain whose iceoryx2 prefix is `prefix`.
pub fn global_mgmt_path(prefix: &str) -> PathBuf {
    let (major, minor, patch) = ICEORYX2_VERSION;
    PathBuf::from(format!(
        "/dev/shm/{prefix}{GLOBAL_MGMT_TYPE_HASH}_node.{major}_{minor}_{patch}.global_mgmt"
    ))
}

fn encoded_version() -> u64 {
    let (major, minor, patch) = ICEORYX2_VERSION;
    (major << 32) | (minor << 16) | patch
}

/// Make sure the domain's global management segment is ours and private:
/// create it (0600, initialized as iceoryx2 would) if it does not exist;
/// refuse one another user owns or one iceoryx2 could not have written (it
/// would make new processes hang or fail); close one of ours that is open
/// to others (made by iceoryx2 itself, 0666).
pub fn secure_global_mgmt(prefix: &str) -> Result<PathBuf, RuntimeError> {
    let path = global_mgmt_path(prefix);
    match File::options()
        .read(true)
        .write(true)
        .create_new(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(&path)
    {
        Ok(mut f) => {
            let mut data = [0u8; GLOBAL_MGMT_SIZE as usize];
            data[..8].copy_from_slice(&encoded_version().to_ne_bytes());
            f.write_all(&data).map_err(|e| io_err(&path, e))?;
            return Ok(path);
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        // No /dev/shm (not Linux, a container without it): iceoryx2 says why.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(path),
        Err(e) => return Err(io_err(&path, e)),
    }
    let f = File::options()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC | libc::O_NONBLOCK)
        .open(&path)
        .map_err(|e| {
            if e.raw_os_error() == Some(libc::ELOOP) {
                RuntimeError::Unsafe {
                    path: path.clone(),
                    problem: "is a symlink".to_string(),
                }
            } else {
                io_err(&path, e)
            }
        })?;
    let meta = f.metadata().map_err(|e| io_err(&path, e))?;
    check_owner(&path, &meta)?;
    if !meta.is_file() {
        return Err(RuntimeError::Unsafe {
            path,
            problem: "is not a regular file".to_string(),
        });
    }
    // Another process of the domain may be between creating and writing it.
    let mut tries = 0;
    let (size, version) = loop {
        let (size, version) = segment_header(&f, &path)?;
        if (size == GLOBAL_MGMT_SIZE && version != 0) || tries == 20 {
            break (size, version);
        }
        tries += 1;
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    if size != GLOBAL_MGMT_SIZE {
        return Err(RuntimeError::Malformed {
            path,
            problem: format!("{size} bytes, iceoryx2 writes {GLOBAL_MGMT_SIZE}"),
        });
    }
    if version != encoded_version() {
        return Err(RuntimeError::Malformed {
            path,
            problem: format!(
                "version field {version:#x}, iceoryx2 {}.{}.{} writes {:#x}",
                ICEORYX2_VERSION.0,
                ICEORYX2_VERSION.1,
                ICEORYX2_VERSION.2,
                encoded_version()
            ),
        });
    }
    if meta.mode() & 0o077 != 0 {
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(|e| io_err(&path, e))?;
    }
    Ok(path)
}

/// The segment's size and version field (0 when too short to hold one).
fn segment_header(f: &File, path: &Path) -> Result<(u64, u64), RuntimeError> {
    use std::os::unix::fs::FileExt;
    let size = f.metadata().map_err(|e| io_err(path, e))?.len();
    let mut version = [0u8; 8];
    if size < 8 {
        return Ok((size, 0));
    }
    f.read_exact_at(&mut version, 0)
        .map_err(|e| io_err(path, e))?;
    Ok((size, u64::from_ne_bytes(version)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::{FileName, NodeBuilder, SemanticString, ipc};

    fn domain(tag: &str) -> String {
        format!("rt{}{tag}", std::process::id())
    }

    fn mode(path: &Path) -> u32 {
        std::fs::metadata(path).unwrap().mode() & 0o777
    }

    /// Our name for the segment is iceoryx2's: a node created the way
    /// iceoryx2 does it alone leaves its (world-writable) file exactly there,
    /// and the check makes it private.
    #[test]
    fn the_segment_iceoryx2_makes_is_where_we_look_and_is_made_private() {
        let d = domain("own");
        let prefix = format!("mbfc.{d}.");
        let path = global_mgmt_path(&prefix);
        let _ = std::fs::remove_file(&path);
        let mut cfg = iceoryx2::config::Config::default();
        cfg.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
        let root = std::env::temp_dir().join(format!("mbfc-rt-test-{d}/"));
        cfg.global.set_root_path(
            &iceoryx2::prelude::Path::new(root.to_str().unwrap().as_bytes()).unwrap(),
        );
        let node = NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .unwrap();
        assert!(path.exists(), "iceoryx2 made no {}", path.display());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), GLOBAL_MGMT_SIZE);
        // iceoryx2 0.10 hard-codes it open to everyone: what this module is for.
        assert_eq!(mode(&path), 0o666);
        secure_global_mgmt(&prefix).unwrap();
        assert_eq!(mode(&path), 0o600);
        drop(node);
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_dir_all(&root);
    }

    /// The segment we create first is private from the start and iceoryx2
    /// takes it as its own (nodes of the domain work, and count in it).
    #[test]
    fn the_segment_we_create_is_private_and_iceoryx2_uses_it() {
        let d = domain("pre");
        let prefix = format!("mbfc.{d}.");
        let path = global_mgmt_path(&prefix);
        let _ = std::fs::remove_file(&path);
        let cfg = crate::ipc_config(&d).unwrap();
        assert_eq!(mode(&path), 0o600);
        let a = crate::create_node(&cfg, "a").unwrap();
        let b = crate::create_node(&cfg, "b").unwrap();
        assert!(crate::live_node_exists(&cfg, "a") && crate::live_node_exists(&cfg, "b"));
        assert_eq!(mode(&path), 0o600);
        let counter = std::fs::read(&path).unwrap();
        assert_eq!(&counter[..8], &encoded_version().to_ne_bytes());
        assert!(u32::from_ne_bytes(counter[8..12].try_into().unwrap()) >= 2);
        drop((a, b));
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_dir_all(runtime_dir().unwrap().join(&d));
    }

    #[test]
    fn a_truncated_or_foreign_segment_is_refused_at_once() {
        let d = domain("bad");
        let prefix = format!("mbfc.{d}.");
        let path = global_mgmt_path(&prefix);
        std::fs::write(&path, b"").unwrap();
        let t0 = std::time::Instant::now();
        let e = secure_global_mgmt(&prefix).unwrap_err();
        assert!(matches!(e, RuntimeError::Malformed { .. }), "{e}");
        assert!(
            e.to_string().contains("0 bytes") && e.to_string().contains("rm "),
            "{e}"
        );
        assert!(t0.elapsed() < std::time::Duration::from_secs(2));
        std::fs::write(&path, [0xffu8; 16]).unwrap();
        let e = secure_global_mgmt(&prefix).unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
        if euid() == 0 {
            std::fs::write(&path, [0u8; 16]).unwrap();
            std::os::unix::fs::chown(&path, Some(65534), Some(65534)).unwrap();
            let e = secure_global_mgmt(&prefix).unwrap_err();
            assert!(matches!(e, RuntimeError::ForeignOwner { .. }), "{e}");
            assert!(e.to_string().contains("uid 65534"), "{e}");
        }
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn runtime_dirs_and_lock_files_of_others_or_through_symlinks_are_refused() {
        let base = std::env::temp_dir().join(format!("mbfc-rtdir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let ours = base.join("ours");
        private_dir(&ours).unwrap();
        assert_eq!(mode(&ours), 0o700);
        let lock = ours.join("run-x.lock");
        open_private_file(&lock).unwrap();
        assert_eq!(mode(&lock), 0o600);
        // A symlink planted where the lock goes is not followed.
        let target = base.join("target");
        let link = ours.join("run-y.lock");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let e = open_private_file(&link).unwrap_err();
        assert!(e.to_string().contains("symlink"), "{e}");
        assert!(!target.exists());
        // A directory open to others, or a symlink to one.
        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = private_dir(&open).unwrap_err();
        assert!(e.to_string().contains("mode 0755"), "{e}");
        let dlink = base.join("dlink");
        std::os::unix::fs::symlink(&ours, &dlink).unwrap();
        assert!(
            private_dir(&dlink)
                .unwrap_err()
                .to_string()
                .contains("symlink")
        );
        if euid() == 0 {
            let theirs = base.join("theirs");
            private_dir(&theirs).unwrap();
            std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).unwrap();
            let e = private_dir(&theirs).unwrap_err();
            assert!(e.to_string().contains("uid 65534"), "{e}");
            std::os::unix::fs::chown(&lock, Some(65534), Some(65534)).unwrap();
            let e = open_private_file(&lock).unwrap_err();
            assert!(e.to_string().contains("uid 65534"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&base);
    }
}
