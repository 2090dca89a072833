//! Real-time setup of the calling thread: lock memory, prefault stack and
//! heap, SCHED_FIFO priority, CPU affinity. What the OS refuses is reported
//! (and is an error only when the settings say `require`).

use serde::{Deserialize, Serialize};
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
/// The scheduling policy asked for a real-time thread.
pub enum SchedPolicy {
    /// SCHED_FIFO at `priority`.
    Fifo,
    /// Leave the thread at SCHED_OTHER.
    Other,
}

/// What to ask of the OS for a real-time thread.
#[derive(Debug, Clone, PartialEq)]
pub struct RtSettings {
    /// The scheduling policy.
    pub policy: SchedPolicy,
    /// 1..=99 for SCHED_FIFO.
    pub priority: u8,
    /// Pin to this CPU.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Touch this much stack now so the loop never faults it in.
    pub prefault_stack_kib: usize,
    /// Grow and touch this much heap now, and tell malloc to keep it.
    pub prefault_heap_kib: usize,
    /// Fail instead of warning when something is refused.
    pub require: bool,
}

impl Default for RtSettings {
    fn default() -> Self {
        RtSettings {
            policy: SchedPolicy::Fifo,
            priority: 80,
            cpu: Some(1),
            lock_memory: true,
            prefault_stack_kib: 256,
            prefault_heap_kib: 4096,
            require: false,
        }
    }
}

/// What the thread actually got (the `rt` object of the timing JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RtReport {
    /// The scheduling policy the thread got (`fifo`, `other`).
    pub policy: String,
    /// Its priority (0 for SCHED_OTHER).
    pub priority: u8,
    /// The CPU it is pinned to (null: not pinned).
    pub cpu: Option<usize>,
    /// The process's memory is locked (mlockall succeeded).
    pub mlocked: bool,
    /// Everything the OS refused.
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
/// The OS refused something [`RtSettings::require`] asked for.
pub struct RtError {
    /// What was refused, one line each.
    pub refused: Vec<String>,
}

impl std::fmt::Display for RtError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "real-time setup refused and rt.require = true: {}",
            self.refused.join("; ")
        )
    }
}

impl std::error::Error for RtError {}

/// Apply `s` to the calling thread (call it from the thread that will loop).
pub fn apply_to_current_thread(s: &RtSettings) -> Result<RtReport, RtError> {
    let mut warnings = Vec::new();
    let mut mlocked = false;
    if s.lock_memory {
        // SAFETY: plain syscall.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            mlocked = true;
        } else {
            warnings.push(format!("mlockall: {}", std::io::Error::last_os_error()));
        }
    }
    if s.prefault_heap_kib > 0 {
        prefault_heap(s.prefault_heap_kib * 1024);
    }
    if s.prefault_stack_kib > 0 {
        prefault_stack(s.prefault_stack_kib * 1024);
    }
    let mut cpu = None;
    if let Some(id) = s.cpu {
        let available = core_affinity::get_core_ids().unwrap_or_default();
        if available.iter().any(|c| c.id == id)
            && core_affinity::set_for_current(core_affinity::CoreId { id })
        {
            cpu = Some(id);
        } else {
            warnings.push(format!(
                "CPU affinity to CPU {id} refused (allowed: {:?})",
                available.iter().map(|c| c.id).collect::<Vec<_>>()
            ));
        }
    }
    let (mut policy, mut priority) = ("other".to_string(), 0);
    if s.policy == SchedPolicy::Fifo {
        let result = s
            .priority
            .try_into()
            .map_err(|e| format!("priority {}: {e:?}", s.priority))
            .and_then(|p| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(p),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        match result {
            Ok(()) => {
                policy = "fifo".to_string();
                priority = s.priority;
            }
            Err(e) => warnings.push(format!(
                "SCHED_FIFO priority {} refused ({e}); running at SCHED_OTHER (check LimitRTPRIO / rtprio in limits.conf)",
                s.priority
            )),
        }
    }
    if s.require && !warnings.is_empty() {
        return Err(RtError { refused: warnings });
    }
    Ok(RtReport {
        policy,
        priority,
        cpu,
        mlocked,
        warnings,
    })
}

#[inline(never)]
fn prefault_stack(bytes: usize) {
    // Touch pages below the current frame; volatile so it is not optimised away.
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            // SAFETY: in-bounds write to a local array.
            unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        std::hint::black_box(&buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

fn prefault_heap(bytes: usize) {
    // Keep freed memory in the process (no trimming, no mmap for big blocks),
    // so later allocations by other threads do not fault pages in either.
    // SAFETY: mallopt only tunes glibc's allocator.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        libc::mallopt(libc::M_MMAP_MAX, 0);
    }
    let mut block = vec![0u8; bytes];
    for i in (0..bytes).step_by(4096) {
        // SAFETY: in bounds.
        unsafe { std::ptr::write_volatile(block.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&block);
}

/// A soft-real-time loop's SCHED_FIFO priority the OS did not give.
#[derive(Debug, thiserror::Error)]
pub enum FifoError {
    /// Not a SCHED_FIFO priority at all.
    #[error("SCHED_FIFO priority {priority}: {reason}")]
    OutOfRange {
        /// The priority asked for.
        priority: u8,
        /// Why it is not one.
        reason: String,
    },
    /// The OS refused it (no CAP_SYS_NICE, no rtprio in limits.conf).
    #[error("SCHED_FIFO priority {priority} refused: {source}")]
    Refused {
        /// The priority asked for.
        priority: u8,
        /// The OS's refusal.
        #[source]
        source: thread_priority::Error,
    },
}

/// Put the calling thread at SCHED_FIFO `priority` (a soft-real-time loop:
/// no memory locking or prefaulting). The error says what the OS refused.
pub fn set_fifo_priority(priority: u8) -> Result<(), FifoError> {
    let p = priority
        .try_into()
        .map_err(|reason| FifoError::OutOfRange { priority, reason })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(p),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|source| FifoError::Refused { priority, source })
}

/// Pin the calling thread to one CPU (false if the OS refused).
pub fn pin_current_thread(cpu: usize) -> bool {
    core_affinity::set_for_current(core_affinity::CoreId { id: cpu })
}
