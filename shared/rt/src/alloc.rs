//! The process's global allocator, with a real-time block pool.
//!
//! Threads that ask to be watched (the servo's real-time thread, after
//! warm-up) never reach the system allocator for small blocks: those come
//! from a preallocated, memory-locked pool in constant time without locks.
//! This matters because iceoryx2 0.10 allocates one small `Arc` per loaned
//! sample. Anything a watched thread takes from the system allocator is
//! counted, so a test can prove it is zero.
//!
//! The binary installs it with
//! `#[global_allocator] static A: CountingAllocator = CountingAllocator;`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering};

pub struct CountingAllocator;

/// Size and alignment of a pool block.
pub const POOL_BLOCK: usize = 256;

static SYSTEM_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static SYSTEM_DEALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static POOL_EXHAUSTED: AtomicU64 = AtomicU64::new(0);

/// The pool: one region, a free list of blocks. Only watched threads pop
/// (in practice the one real-time thread); any thread may push (free). With
/// a single popper, the lock-free stack has no ABA hazard.
static POOL_START: AtomicUsize = AtomicUsize::new(0);
static POOL_END: AtomicUsize = AtomicUsize::new(0);
static POOL_FREE: AtomicPtr<FreeBlock> = AtomicPtr::new(null_mut());

struct FreeBlock {
    next: *mut FreeBlock,
}

thread_local! {
    // Const-initialised: reading it never allocates, so it is safe inside the allocator.
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

fn watched() -> bool {
    WATCHED.try_with(Cell::get).unwrap_or(false)
}

fn in_pool(ptr: *mut u8) -> bool {
    let p = ptr as usize;
    p >= POOL_START.load(Ordering::Relaxed) && p < POOL_END.load(Ordering::Relaxed)
}

fn pool_pop() -> *mut u8 {
    let mut head = POOL_FREE.load(Ordering::Acquire);
    while !head.is_null() {
        // SAFETY: blocks on the free list are valid pool memory holding a FreeBlock.
        let next = unsafe { (*head).next };
        match POOL_FREE.compare_exchange_weak(head, next, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return head.cast(),
            Err(h) => head = h,
        }
    }
    null_mut()
}

fn pool_push(ptr: *mut u8) {
    let block = ptr.cast::<FreeBlock>();
    let mut head = POOL_FREE.load(Ordering::Relaxed);
    loop {
        // SAFETY: the block is ours again (it was freed) and large enough.
        unsafe { (*block).next = head };
        match POOL_FREE.compare_exchange_weak(head, block, Ordering::Release, Ordering::Relaxed) {
            Ok(_) => return,
            Err(h) => head = h,
        }
    }
}

fn fits_pool(layout: &Layout) -> bool {
    layout.size() <= POOL_BLOCK && layout.align() <= POOL_BLOCK
}

// SAFETY: forwards to the system allocator, or hands out whole pool blocks
// that satisfy the layout (size and alignment ≤ POOL_BLOCK, blocks aligned to it).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if watched() {
            if fits_pool(&layout) {
                let p = pool_pop();
                if !p.is_null() {
                    POOL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
                    return p;
                }
                POOL_EXHAUSTED.fetch_add(1, Ordering::Relaxed);
            }
            SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if in_pool(ptr) {
            pool_push(ptr);
            return;
        }
        if watched() {
            SYSTEM_DEALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if in_pool(ptr) {
            if new_size <= POOL_BLOCK {
                return ptr;
            }
            // Out of the pool: move to the system allocator.
            if watched() {
                SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            }
            // SAFETY: new layout is valid (same alignment, nonzero size).
            let new = unsafe {
                System.alloc(Layout::from_size_align_unchecked(new_size, layout.align()))
            };
            if !new.is_null() {
                // SAFETY: both regions are valid for the old size.
                unsafe { std::ptr::copy_nonoverlapping(ptr, new, layout.size()) };
                pool_push(ptr);
            }
            return new;
        }
        if watched() {
            SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Reserve (once per process) a pool of `blocks` blocks, touched so its
/// pages are resident. Call before the real-time loop starts.
pub fn reserve_rt_pool(blocks: usize) -> bool {
    if POOL_START.load(Ordering::Acquire) != 0 || blocks == 0 {
        return POOL_START.load(Ordering::Acquire) != 0;
    }
    let Ok(layout) = Layout::from_size_align(blocks * POOL_BLOCK, POOL_BLOCK) else {
        return false;
    };
    // SAFETY: nonzero size.
    let base = unsafe { System.alloc_zeroed(layout) };
    if base.is_null() {
        return false;
    }
    POOL_START.store(base as usize, Ordering::Release);
    POOL_END.store(base as usize + blocks * POOL_BLOCK, Ordering::Release);
    for i in (0..blocks).rev() {
        // SAFETY: inside the region just allocated.
        pool_push(unsafe { base.add(i * POOL_BLOCK) });
    }
    true
}

/// Start (or stop) watching this thread's allocations.
pub fn watch_current_thread(on: bool) {
    WATCHED.with(|w| w.set(on));
}

/// Calls a watched thread made to the system allocator (including
/// reallocations and pool misses). Zero is the goal.
pub fn watched_allocations() -> u64 {
    SYSTEM_ALLOCATIONS.load(Ordering::Relaxed)
}

pub fn watched_deallocations() -> u64 {
    SYSTEM_DEALLOCATIONS.load(Ordering::Relaxed)
}

/// Blocks watched threads took from the real-time pool.
pub fn pool_allocations() -> u64 {
    POOL_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Times a watched thread found the pool empty (and went to the system allocator).
pub fn pool_exhausted() -> u64 {
    POOL_EXHAUSTED.load(Ordering::Relaxed)
}

/// Minor page faults of the calling thread so far (getrusage RUSAGE_THREAD).
pub fn thread_minor_faults() -> u64 {
    // SAFETY: rusage is plain data; getrusage fills it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    usage.ru_minflt as u64
}

/// Major page faults of the calling thread so far.
pub fn thread_major_faults() -> u64 {
    // SAFETY: as above.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    usage.ru_majflt as u64
}
