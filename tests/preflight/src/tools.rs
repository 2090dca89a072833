// The tools the top-level tests shell out to and cannot install
// themselves: one table, read by the build script (the check before any
// test runs) and by the tests (the same message if one goes missing later).

/// A program a test runs, why, and how a user installs it.
pub struct Tool {
    pub program: &'static str,
    pub needed_by: &'static str,
    pub install: &'static str,
}

/// The Python interpreter the tests build their virtual environment from
/// (tests/common/venv.rs). `MBFC_TEST_PYTHON` names another one.
pub const PYTHON: Tool = Tool {
    program: "python3",
    needed_by: "tests/logger.rs and tests/live.rs read the logs and the live view with Python \
                packages (mcap, mcap-protobuf-support, websockets), installed by the tests into \
                their own venv (tests/requirements.txt)",
    install: "apt-get install python3 python3-venv",
};

/// Oldest Python the pinned packages of tests/requirements.txt support
/// (mcap 1.6 and websockets 17 need 3.10 or newer).
pub const PYTHON_MIN: (u32, u32) = (3, 10);

/// Every other program the tests run, found on PATH.
pub const TOOLS: &[Tool] = &[
    Tool {
        program: "tmux",
        needed_by: "tests/tui.rs drives the dashboard in a real terminal",
        install: "apt-get install tmux",
    },
    Tool {
        program: "systemd-analyze",
        needed_by: "tests/deploy.rs verifies the systemd units",
        install: "apt-get install systemd",
    },
];

impl Tool {
    /// What a user reads when this tool is missing or unusable.
    pub fn missing(&self, problem: &str) -> String {
        format!(
            "{}: {problem}; {}. Install it with: {} (Debian/Ubuntu)",
            self.program, self.needed_by, self.install
        )
    }
}

/// The interpreter the tests use as the base of their venv.
pub fn python_program() -> String {
    std::env::var("MBFC_TEST_PYTHON").unwrap_or_else(|_| PYTHON.program.to_string())
}

/// The first `program` on PATH (or `program` itself if it has a slash).
pub fn find_on_path(program: &str) -> Option<std::path::PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let is_executable = |p: &std::path::Path| {
        std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    if program.contains('/') {
        let p = std::path::PathBuf::from(program);
        return is_executable(&p).then_some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(program))
        .find(|p| is_executable(p))
}

/// Checks that `python` runs, is recent enough, and can create a venv with
/// pip in it (Debian ships `ensurepip` separately, in python3-venv).
/// On success, the interpreter's real path and version (`sys.executable`,
/// `sys.version`), which identify the base of a venv.
pub fn check_python(python: &str) -> Result<(String, String), String> {
    let script = "import sys\n\
        print(sys.executable)\n\
        print(sys.version.replace(chr(10), ' '))\n\
        print(sys.version_info[0], sys.version_info[1])\n\
        import venv\n\
        try:\n    import ensurepip\nexcept ImportError:\n    print('no-ensurepip')\n";
    let out = std::process::Command::new(python)
        .args(["-I", "-c", script])
        .output()
        .map_err(|e| PYTHON.missing(&format!("cannot run `{python}` ({e})")))?;
    if !out.status.success() {
        return Err(PYTHON.missing(&format!(
            "`{python}` failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut lines = text.lines();
    let (exe, version, major_minor) = match (lines.next(), lines.next(), lines.next()) {
        (Some(e), Some(v), Some(mm)) => (e.to_string(), v.to_string(), mm),
        _ => return Err(PYTHON.missing(&format!("`{python}` printed {text:?}"))),
    };
    let mut mm = major_minor
        .split(' ')
        .map(|n| n.parse::<u32>().unwrap_or(0));
    let found = (mm.next().unwrap_or(0), mm.next().unwrap_or(0));
    if found < PYTHON_MIN {
        return Err(PYTHON.missing(&format!(
            "`{python}` is Python {}.{}, the tests' packages need {}.{} or newer",
            found.0, found.1, PYTHON_MIN.0, PYTHON_MIN.1
        )));
    }
    if lines.next() == Some("no-ensurepip") {
        return Err(PYTHON.missing(&format!(
            "`{python}` ({exe}) has no `ensurepip` module, so `{python} -m venv` cannot put pip \
             in the tests' venv (Debian and Ubuntu ship it separately)"
        )));
    }
    Ok((exe, version))
}
