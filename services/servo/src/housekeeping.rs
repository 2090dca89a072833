//! The servo's ordinary thread: timing reports, log lines, dead-node cleanup.

use crate::ServoError;
use crate::core::{Rejection, ServoEvent};
use crate::rt_loop::LogRecord;
use crate::settings::ServoSettings;
use mbfc_protocol as proto;
use mbfc_protocol::{Percentiles, TimingReport};
use mbfc_rt::ring::Consumer;
use mbfc_rt::{TimingReader, TimingSummary, now_ns};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Counters the real-time thread updates (relaxed stores) for the reports.
#[derive(Default)]
pub struct SharedCounters {
    pub rejected: std::sync::atomic::AtomicU64,
    /// The sequence number of the newest rejected ForceCommand.
    pub last_rejected_seq: std::sync::atomic::AtomicU64,
    /// Why it was rejected ([`Rejection`] as u8).
    pub last_rejected_reason: std::sync::atomic::AtomicU8,
    pub stale: std::sync::atomic::AtomicU64,
}

/// One log line a second at most for rejected commands: how many since the
/// last line, the newest one's seq, and the total.
#[derive(Debug, Default)]
struct RejectionLog {
    logged: u64,
    last_line_ns: u64,
}

impl RejectionLog {
    /// `why`: the newest rejection's reason, described.
    fn line(&mut self, total: u64, last_seq: u64, now_ns: u64, why: &str) -> Option<String> {
        if total <= self.logged || now_ns.saturating_sub(self.last_line_ns) < 1_000_000_000 {
            return None;
        }
        let new = total - self.logged;
        self.logged = total;
        self.last_line_ns = now_ns;
        Some(format!(
            "{new} ForceCommand(s) rejected since the last report (newest seq {last_seq}: \
             {why}); {total} in all"
        ))
    }
}

pub struct HousekeepingOutput {
    pub total: TimingSummary,
}

pub fn spawn(
    settings: Arc<ServoSettings>,
    mut reader: TimingReader,
    mut log: Consumer<LogRecord, 1024>,
    stop: Arc<AtomicBool>,
    counters: Arc<SharedCounters>,
) -> Result<std::thread::JoinHandle<HousekeepingOutput>, ServoError> {
    std::thread::Builder::new()
        .name("mbfc-servo-hk".to_string())
        .spawn(move || {
            if let Some(cpu) = settings.housekeeping_cpu {
                let _ = core_affinity_set(cpu);
            }
            let start = now_ns();
            // Without IPC the servo still runs; reports are then only printed at exit.
            let publisher = open_publisher(&settings.domain);
            if let Err(e) = &publisher {
                eprintln!("mbfc servo: timing reports not published: {e}");
            }
            let mut report_seq = 0u64;
            let mut last_cleanup = now_ns();
            let mut dropped_logged = 0;
            let mut rejections = RejectionLog::default();
            let expects = if settings.couples {
                proto::CommandKind::Motion
            } else {
                proto::CommandKind::Force
            };
            loop {
                let stopping = stop.load(Ordering::SeqCst);
                while let Some(rec) = log.pop() {
                    eprintln!(
                        "mbfc servo: t={:9.3} s {}",
                        (rec.t_ns.saturating_sub(start)) as f64 * 1e-9,
                        describe(&rec.event)
                    );
                }
                if log.dropped() > dropped_logged {
                    eprintln!(
                        "mbfc servo: {} log lines dropped (ring full)",
                        log.dropped() - dropped_logged
                    );
                    dropped_logged = log.dropped();
                }
                let now = now_ns();
                // At the stop, whatever is left is reported at once.
                let line_at = if stopping { u64::MAX } else { now };
                let why = Rejection::from_u8(counters.last_rejected_reason.load(Ordering::Relaxed))
                    .map_or_else(String::new, |r| {
                        r.describe(settings.policy.max_command_force_n, expects)
                    });
                if let Some(line) = rejections.line(
                    counters.rejected.load(Ordering::Relaxed),
                    counters.last_rejected_seq.load(Ordering::Relaxed),
                    line_at,
                    &why,
                ) {
                    eprintln!(
                        "mbfc servo: t={:9.3} s {line}",
                        now.saturating_sub(start) as f64 * 1e-9
                    );
                }
                // A window is ready once a second (the RT thread's
                // WINDOW_CYCLES), and at the stop. Collecting at every pass
                // frees its set at once, so the RT thread's final flush
                // never waits for this loop's next second.
                if reader.collect()
                    && let Ok((_, p)) = &publisher
                {
                    let w = reader.window();
                    let report = TimingReport {
                        seq: report_seq,
                        t_ns: now,
                        window_cycles: w.cycles,
                        total_cycles: reader.total().cycles,
                        lateness: percentiles(&w.lateness_ns),
                        compute: percentiles(&w.compute_ns),
                        period: percentiles(&w.period_ns),
                        skipped_periods: w.skipped_periods,
                        overruns: w.overruns,
                        commands_rejected: counters.rejected.load(Ordering::Relaxed),
                        commands_stale: counters.stale.load(Ordering::Relaxed),
                    };
                    report_seq += 1;
                    if let Ok(s) = p.loan_uninit() {
                        let _ = s.write_payload(report).send();
                    }
                }
                if now - last_cleanup >= 5_000_000_000 {
                    last_cleanup = now;
                    if let Ok((node, _)) = &publisher {
                        let cleaned = proto::cleanup_dead_nodes(node);
                        if cleaned > 0 {
                            eprintln!("mbfc servo: cleaned up {cleaned} dead iceoryx2 node(s)");
                        }
                    }
                }
                if stopping {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            HousekeepingOutput {
                total: reader.total(),
            }
        })
        .map_err(|source| ServoError::Spawn {
            thread: "housekeeping",
            source,
        })
}

fn open_publisher(
    domain: &str,
) -> Result<
    (
        iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        proto::Publisher<TimingReport>,
    ),
    proto::ProtocolError,
> {
    let cfg = proto::ipc_config(domain)?;
    let node = proto::create_node(&cfg, "mbfc-servo-housekeeping")?;
    let publisher = proto::publisher(&node, &proto::SERVO_TIMING)?;
    Ok((node, publisher))
}

fn core_affinity_set(cpu: usize) -> bool {
    mbfc_rt::setup::pin_current_thread(cpu)
}

fn percentiles(p: &mbfc_rt::timing::Percentiles) -> Percentiles {
    Percentiles {
        p50: p.p50,
        p90: p.p90,
        p99: p.p99,
        p999: p.p999,
        max: p.max,
    }
}

fn describe(e: &ServoEvent) -> String {
    match e {
        ServoEvent::Mode { from, to, faults } => {
            let faults: Vec<&str> = proto::fault::describe(*faults).collect();
            if faults.is_empty() {
                format!("mode {} -> {}", from.name(), to.name())
            } else {
                format!(
                    "mode {} -> {} (faults: {})",
                    from.name(),
                    to.name(),
                    faults.join(", ")
                )
            }
        }
        // Counted and logged once a second by RejectionLog, never one by one.
        ServoEvent::CommandRejected { seq, .. } => format!("ForceCommand {seq} rejected"),
        ServoEvent::CommandStale { last_seq } => {
            format!("ForceCommand stale (last {last_seq}): Fd ramps to zero")
        }
        ServoEvent::CommandFresh { seq } => format!("ForceCommand fresh again ({seq})"),
        ServoEvent::ControllerSelected { code } => format!(
            "controller {}",
            mbfc_config::ControllerKind::from_code(*code).map_or("?", |k| k.name())
        ),
        ServoEvent::RequestIgnored { request, mode } => format!(
            "mode request {} ignored in mode {}",
            proto::ModeRequest::from_u8(*request).map_or("unknown", |r| r.name()),
            mode.name()
        ),
        ServoEvent::IoFault(f) => format!("robot I/O fault: {f}"),
        ServoEvent::StreamStarted { stream, seq } => format!(
            "following a new master stream {stream:016x} from seq {seq} (the last one went stale)"
        ),
        ServoEvent::EnergyClaimRefused { seq, refusal } => {
            format!("ForceCommand {seq} refused: the remote master's {refusal}")
        }
        ServoEvent::ChannelFaulted { refused } => format!(
            "link faulted (channel-energy): {refused} energy claims of the remote master \
             refused, repeatedly; its commands are refused until a reset, Fd ramps to zero"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::RejectionLog;

    const S: u64 = 1_000_000_000;

    #[test]
    fn rejections_are_logged_as_one_count_a_second() {
        let mut log = RejectionLog::default();
        // A thousand rejections in the first second: one line.
        let lines: Vec<String> = (1..=1000)
            .filter_map(|n| log.line(n, n, S + n * 1_000_000, "a value is not finite"))
            .collect();
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].starts_with("1 ForceCommand"), "{}", lines[0]);
        // The rest of that second's rejections come in the next line, counted.
        let next = log
            .line(1500, 1500, 2 * S + 2_000_000, "a value is not finite")
            .unwrap();
        assert!(next.starts_with("1499 ForceCommand(s) rejected"), "{next}");
        assert!(
            next.contains("newest seq 1500") && next.contains("1500 in all"),
            "{next}"
        );
        // Nothing new: nothing to say.
        assert_eq!(log.line(1500, 1500, 10 * S, ""), None);
    }
}
