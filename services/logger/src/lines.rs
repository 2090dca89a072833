//! The processes' log lines, for `/log`: the logger follows the `*.log`
//! files of a folder (`mbfc run` writes each process's output to one in the
//! run folder), reading whatever was appended since the last look. A line
//! is stamped when it is read, so its time is within one poll of when it
//! was written.

use crate::scene::LogLine;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The longest line kept (the rest is cut, marked with …).
const MAX_LINE: usize = 4096;
/// The most read from one file in one poll: a process printing in a loop cannot hold the logger up.
const MAX_READ: usize = 256 << 10;

struct Followed {
    file: File,
    name: String,
    partial: Vec<u8>,
}

pub struct Follower {
    dir: PathBuf,
    files: BTreeMap<PathBuf, Followed>,
    buf: Vec<u8>,
}

impl Follower {
    pub fn new(dir: &Path) -> Follower {
        Follower {
            dir: dir.to_path_buf(),
            files: BTreeMap::new(),
            buf: vec![0; MAX_READ],
        }
    }

    /// New complete lines of every `*.log` file in the folder (new files
    /// too, e.g. `servo.1.log` after a restart), stamped `epoch_ns`.
    pub fn poll(&mut self, epoch_ns: u64, out: &mut Vec<LogLine>) {
        if let Ok(entries) = std::fs::read_dir(&self.dir) {
            for e in entries.flatten() {
                let path = e.path();
                if path.extension().is_some_and(|x| x == "log")
                    && !self.files.contains_key(&path)
                    && let Ok(file) = File::open(&path)
                {
                    let name = path
                        .file_stem()
                        .map_or(String::new(), |s| s.to_string_lossy().to_string());
                    self.files.insert(
                        path,
                        Followed {
                            file,
                            name,
                            partial: Vec::new(),
                        },
                    );
                }
            }
        }
        for f in self.files.values_mut() {
            // A file that was truncated (replaced) starts again.
            if let (Ok(pos), Ok(meta)) = (f.file.stream_position(), f.file.metadata())
                && meta.len() < pos
            {
                let _ = f.file.seek(SeekFrom::Start(0));
                f.partial.clear();
            }
            let n = match f.file.read(&mut self.buf) {
                Ok(n) => n,
                Err(_) => continue,
            };
            let mut rest = &self.buf[..n];
            while let Some(i) = rest.iter().position(|b| *b == b'\n') {
                f.partial.extend_from_slice(&rest[..i]);
                rest = &rest[i + 1..];
                let mut text = String::from_utf8_lossy(&f.partial).trim_end().to_string();
                f.partial.clear();
                if text.is_empty() {
                    continue;
                }
                if text.len() > MAX_LINE {
                    let mut end = MAX_LINE;
                    while !text.is_char_boundary(end) {
                        end -= 1;
                    }
                    text.truncate(end);
                    text.push('…');
                }
                out.push(LogLine {
                    epoch_ns,
                    name: f.name.clone(),
                    text,
                });
            }
            if f.partial.len() + rest.len() <= MAX_LINE {
                f.partial.extend_from_slice(rest);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn complete_lines_of_every_log_file_once() {
        let dir = std::env::temp_dir().join(format!("mbfc-lines-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut servo = File::create(dir.join("servo.log")).unwrap();
        std::fs::write(dir.join("notes.txt"), "not a log\n").unwrap();
        let mut f = Follower::new(&dir);
        let mut out = Vec::new();
        write!(servo, "mbfc servo: enabled\nmbfc servo: half").unwrap();
        f.poll(7, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].name.as_str(), out[0].text.as_str()),
            ("servo", "mbfc servo: enabled")
        );
        assert_eq!(out[0].epoch_ns, 7);
        writeln!(servo, " a line").unwrap();
        std::fs::write(dir.join("supervisor.log"), "mbfc supervisor: warning: x\n").unwrap();
        out.clear();
        f.poll(8, &mut out);
        let got: Vec<(&str, &str)> = out
            .iter()
            .map(|l| (l.name.as_str(), l.text.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("servo", "mbfc servo: half a line"),
                ("supervisor", "mbfc supervisor: warning: x")
            ]
        );
        out.clear();
        f.poll(9, &mut out);
        assert!(out.is_empty(), "{out:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
