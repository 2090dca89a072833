//! `mbfc bench loop-baseline`: a bare clock_nanosleep loop at the servo's
//! period with exactly the servo's RT settings and nothing else: the floor
//! the machine gives, to compare the servo's timing with in the same run.
//! Its histograms are collected by an ordinary thread, as the servo's are.

use crate::ServoError;
use crate::settings::ServoSettings;
use crate::timing_json::TimingJson;
use mbfc_rt::{PeriodicTimer, TimingExchange, now_ns};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The loop at `servo.period_ns` under `servo.rt`; its collector on the
/// servo's housekeeping CPU.
pub fn run(
    servo: &ServoSettings,
    duration_s: f64,
    stops: mbfc_rt::Stops,
) -> Result<TimingJson, ServoError> {
    let settings = servo.rt.clone();
    let period_ns = servo.period_ns;
    let (mut writer, mut reader) = TimingExchange::pair();
    let finished = Arc::new(AtomicBool::new(false));
    let other_cpu = servo.housekeeping_cpu;
    let collector = {
        let finished = finished.clone();
        std::thread::spawn(move || {
            if let Some(cpu) = other_cpu {
                mbfc_rt::setup::pin_current_thread(cpu);
            }
            while !finished.load(Ordering::SeqCst) {
                reader.collect();
                std::thread::sleep(Duration::from_millis(200));
            }
            reader.collect();
            reader
        })
    };
    let rt = std::thread::Builder::new()
        .name("mbfc-baseline-rt".to_string())
        .stack_size(4 << 20)
        .spawn(move || {
            let report = mbfc_rt::setup::apply_to_current_thread(&settings)?;
            let mut timer = PeriodicTimer::new(period_ns);
            let end = timer.next_deadline_ns() + (duration_s * 1e9) as u64;
            let mut n = 0u64;
            loop {
                let tick = timer.wait();
                if tick.woke_ns >= end || stops.stop_requested() {
                    break;
                }
                let done = now_ns();
                writer.record(&tick, done.saturating_sub(tick.woke_ns));
                if done > timer.next_deadline_ns() {
                    writer.record_overrun();
                }
                n += 1;
                if n.is_multiple_of(1000) {
                    let _ = writer.publish_window();
                }
            }
            writer.flush(Duration::from_secs(2));
            Ok::<_, ServoError>(report)
        })
        .map_err(|source| ServoError::Spawn {
            thread: "baseline",
            source,
        })?;
    let report = rt.join().map_err(|_| ServoError::Panicked("baseline"))?;
    finished.store(true, Ordering::SeqCst);
    let reader = collector
        .join()
        .map_err(|_| ServoError::Panicked("baseline collector"))?;
    Ok(TimingJson::baseline(reader.total(), report?))
}
