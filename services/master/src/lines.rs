//! The master's log lines, written by a thread of their own. A write to a
//! log file can block for tens of milliseconds while the disk is busy
//! (dirty-page throttling), longer than the servo's `command_stale_ms`: the
//! control loop only hands a line over and never waits for the disk.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

/// Lines queued at most; beyond it a line is dropped and counted.
const QUEUE: usize = 256;

pub struct Lines {
    tx: Option<SyncSender<String>>,
    dropped: Arc<AtomicU64>,
    writer: Option<JoinHandle<()>>,
}

impl Lines {
    /// Start the writer thread (stdout, which `mbfc run` sends to master.log).
    pub fn start() -> Self {
        let (tx, rx) = sync_channel::<String>(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let counted = dropped.clone();
        let writer = std::thread::Builder::new()
            .name("mbfc-master-log".to_string())
            .spawn(move || write_lines(rx, &counted))
            .ok();
        Lines {
            tx: writer.is_some().then_some(tx),
            dropped,
            writer,
        }
    }

    /// Queue a line; if the writer is that far behind, the line is counted
    /// as dropped (and said later) instead of blocking the loop.
    pub fn say(&self, line: String) {
        match &self.tx {
            Some(tx) => {
                if let Err(TrySendError::Full(_)) = tx.try_send(line) {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            // No thread could be started: write here, as before.
            None => println!("{line}"),
        }
    }
}

fn write_lines(rx: Receiver<String>, dropped: &AtomicU64) {
    let mut said = 0;
    for line in rx {
        let now = dropped.load(Ordering::Relaxed);
        if now > said {
            println!(
                "mbfc master: {} log line(s) dropped (the log was slow)",
                now - said
            );
            said = now;
        }
        println!("{line}");
    }
}

impl Drop for Lines {
    /// Everything queued is written before the process goes on to exit.
    fn drop(&mut self) {
        self.tx = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let (tx, rx) = sync_channel::<String>(2);
        let lines = Lines {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            writer: None,
        };
        for k in 0..5 {
            lines.say(format!("line {k}"));
        }
        assert_eq!(lines.dropped.load(Ordering::Relaxed), 3);
        drop(lines);
        let got: Vec<String> = rx.iter().collect();
        assert_eq!(got, ["line 0", "line 1"]);
    }
}
