//! The process's global allocator, with a real-time block pool.
//!
//! The thread that is watched (the servo's real-time thread, after warm-up;
//! one at a time, see [`WatchedThread`]) never reaches the system allocator
//! for small blocks: those come from a preallocated, memory-locked pool in
//! constant time without locks.
//! This matters because iceoryx2 0.10 allocates one small `Arc` per loaned
//! sample. Anything a watched thread takes from the system allocator is
//! counted, so a test can prove it is zero.
//!
//! The binary installs it with
//! `#[global_allocator] static A: CountingAllocator = CountingAllocator;`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr::null_mut;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// The process's global allocator: the system's, with the real-time pool for a watched thread, counting what such a thread takes from the system (module docs).
pub struct CountingAllocator;

/// The pool's size classes: (block size = alignment, block count). Small
/// blocks for iceoryx2's per-sample `Arc`; larger ones for the connection
/// bookkeeping it does when a peer process (re)connects.
pub const POOL_CLASSES: [(usize, usize); 3] = [(256, 4096), (4096, 256), (65536, 32)];

static SYSTEM_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static SYSTEM_DEALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static POOL_EXHAUSTED: AtomicU64 = AtomicU64::new(0);

/// One size class: a region and a free list of its blocks. Only the watched
/// thread pops ([`WatchedThread`] makes sure there is one at most); any
/// thread may push (free). With a single popper, the lock-free stack has no
/// ABA hazard.
struct Class {
    start: AtomicUsize,
    end: AtomicUsize,
    /// Set (Release) once start and end are final. Until then no pointer is
    /// pool memory: a half-published range would claim the system's blocks.
    ready: AtomicBool,
    free: AtomicPtr<FreeBlock>,
}

#[allow(clippy::declare_interior_mutable_const)]
const EMPTY_CLASS: Class = Class {
    start: AtomicUsize::new(0),
    end: AtomicUsize::new(0),
    ready: AtomicBool::new(false),
    free: AtomicPtr::new(null_mut()),
};
static CLASSES: [Class; 3] = [EMPTY_CLASS; 3];
static RESERVED: AtomicBool = AtomicBool::new(false);
/// Held by the one [`WatchedThread`].
static POPPER: AtomicBool = AtomicBool::new(false);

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

/// The class a pointer belongs to, if it is pool memory.
fn class_of(ptr: *mut u8) -> Option<&'static Class> {
    let p = ptr as usize;
    CLASSES.iter().find(|c| {
        c.ready.load(Ordering::Acquire)
            && p >= c.start.load(Ordering::Relaxed)
            && p < c.end.load(Ordering::Relaxed)
    })
}

fn class_for(layout: &Layout) -> Option<(usize, &'static Class)> {
    POOL_CLASSES
        .iter()
        .zip(CLASSES.iter())
        .find(|((size, _), _)| layout.size() <= *size && layout.align() <= *size)
        .map(|((size, _), c)| (*size, c))
}

fn pool_pop(c: &Class) -> *mut u8 {
    let mut head = c.free.load(Ordering::Acquire);
    while !head.is_null() {
        // SAFETY: blocks on the free list are valid pool memory holding a FreeBlock.
        let next = unsafe { (*head).next };
        match c
            .free
            .compare_exchange_weak(head, next, Ordering::AcqRel, Ordering::Acquire)
        {
            Ok(_) => return head.cast(),
            Err(h) => head = h,
        }
    }
    null_mut()
}

fn pool_push(c: &Class, ptr: *mut u8) {
    let block = ptr.cast::<FreeBlock>();
    let mut head = c.free.load(Ordering::Relaxed);
    loop {
        // SAFETY: the block is ours again (it was freed) and large enough.
        unsafe { (*block).next = head };
        match c
            .free
            .compare_exchange_weak(head, block, Ordering::Release, Ordering::Relaxed)
        {
            Ok(_) => return,
            Err(h) => head = h,
        }
    }
}

/// A block from the pool for a watched thread, or null (counted) if none fits.
fn pool_alloc(layout: &Layout) -> *mut u8 {
    if let Some((_, c)) = class_for(layout) {
        let p = pool_pop(c);
        if !p.is_null() {
            POOL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            return p;
        }
        POOL_EXHAUSTED.fetch_add(1, Ordering::Relaxed);
    }
    null_mut()
}

// SAFETY: forwards to the system allocator, or hands out whole pool blocks
// that satisfy the layout (size and alignment ≤ the block size; blocks are
// aligned to their size).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if watched() {
            let p = pool_alloc(&layout);
            if !p.is_null() {
                return p;
            }
            SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if let Some(c) = class_of(ptr) {
            pool_push(c, ptr);
            return;
        }
        if watched() {
            SYSTEM_DEALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the new layout keeps the alignment; realloc's contract gives a nonzero size.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        let in_pool = class_of(ptr);
        if let Some(c) = in_pool {
            let size = POOL_CLASSES[CLASSES.iter().position(|x| std::ptr::eq(x, c)).unwrap_or(0)].0;
            if new_size <= size {
                return ptr;
            }
        }
        if in_pool.is_none() && !watched() {
            // SAFETY: same contract as ours.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        // Move: into a (bigger) pool block for a watched thread, else to the system.
        let mut new = if watched() {
            pool_alloc(&new_layout)
        } else {
            null_mut()
        };
        if new.is_null() {
            if watched() {
                SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            }
            // SAFETY: valid nonzero layout.
            new = unsafe { System.alloc(new_layout) };
        }
        if !new.is_null() {
            // SAFETY: both regions are valid for the old size, and distinct.
            unsafe {
                std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                self.dealloc(ptr, layout);
            }
        }
        new
    }
}

/// Calls the calling thread makes to the system allocator while `f` runs:
/// a test's proof that a code path allocates nothing. The process's global
/// allocator must be [`CountingAllocator`] with no real-time pool reserved
/// (what the pool serves is not counted). Waits while another thread is
/// watched, so the tests of one binary can each count.
pub fn allocations_during(f: impl FnOnce()) -> u64 {
    let watched = loop {
        match WatchedThread::claim() {
            Ok(w) => break w,
            Err(PoolInUse) => std::thread::yield_now(),
        }
    };
    let before = watched_allocations();
    watched.watch(true);
    f();
    watched.watch(false);
    watched_allocations() - before
}

/// Reserve (once per process) the real-time pool, touched so its pages are
/// resident. Call before the real-time loop starts.
pub fn reserve_rt_pool() -> bool {
    if RESERVED.swap(true, Ordering::AcqRel) {
        return true;
    }
    for ((size, count), class) in POOL_CLASSES.iter().zip(CLASSES.iter()) {
        let Ok(layout) = Layout::from_size_align(size * count, *size) else {
            return false;
        };
        // SAFETY: nonzero size.
        let base = unsafe { System.alloc_zeroed(layout) };
        if base.is_null() {
            return false;
        }
        for i in (0..*count).rev() {
            // SAFETY: inside the region just allocated.
            pool_push(class, unsafe { base.add(i * size) });
        }
        class.start.store(base as usize, Ordering::Relaxed);
        class
            .end
            .store(base as usize + size * count, Ordering::Relaxed);
        class.ready.store(true, Ordering::Release);
    }
    true
}

/// The one thread the pool serves, claimed. The pool's free lists are
/// lock-free stacks that any thread may push to (free) but only one may pop
/// from: with two poppers, a block popped and pushed back between another
/// popper's read of the head and its compare-exchange (ABA) would be handed
/// out twice. So being watched is a right held by one thread at a time;
/// dropping it (on that thread: it is not `Send`) stops the watching and
/// frees the right.
#[derive(Debug)]
pub struct WatchedThread {
    _on_this_thread: std::marker::PhantomData<*const ()>,
}

/// [`WatchedThread::claim`] found another thread holding the pool.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolInUse;

impl std::fmt::Display for PoolInUse {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the real-time pool already serves another thread (one at a time)")
    }
}

impl std::error::Error for PoolInUse {}

impl WatchedThread {
    /// The pool's one popper is the calling thread from now on, unless
    /// another thread already is.
    pub fn claim() -> Result<WatchedThread, PoolInUse> {
        POPPER
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .map(|_| WatchedThread {
                _on_this_thread: std::marker::PhantomData,
            })
            .map_err(|_| PoolInUse)
    }

    /// Start (or stop) serving this thread's allocations from the pool and
    /// counting what still reaches the system allocator.
    pub fn watch(&self, on: bool) {
        WATCHED.with(|w| w.set(on));
    }
}

impl Drop for WatchedThread {
    fn drop(&mut self) {
        self.watch(false);
        POPPER.store(false, Ordering::Release);
    }
}

/// Calls a watched thread made to the system allocator (including
/// reallocations and pool misses). Zero is the goal.
pub fn watched_allocations() -> u64 {
    SYSTEM_ALLOCATIONS.load(Ordering::Relaxed)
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
