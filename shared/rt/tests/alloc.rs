//! The real-time allocator as the process's global allocator: what a watched
//! thread gets, what everyone else gets, and that contents survive moves.

use mbfc_rt::alloc::{
    CountingAllocator, PoolInUse, WatchedThread, pool_allocations, pool_exhausted, reserve_rt_pool,
    watched_allocations,
};
use std::sync::Mutex;

/// The tests here claim the one watched thread: one test at a time.
static SERIAL: Mutex<()> = Mutex::new(());

#[global_allocator]
static A: CountingAllocator = CountingAllocator;

#[test]
fn pool_serves_the_watched_thread_and_nobody_else() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Other threads allocate and free hard while the pool is being reserved:
    // none of their blocks may ever be taken for pool memory.
    let noise: Vec<_> = (0..2)
        .map(|_| {
            std::thread::spawn(|| {
                for i in 0..200_000usize {
                    let v = vec![i as u8; 1 + i % 300];
                    std::hint::black_box(&v);
                }
            })
        })
        .collect();
    assert!(reserve_rt_pool());
    let rt = std::thread::spawn(|| {
        let (sys0, pool0) = (watched_allocations(), pool_allocations());
        let watched = WatchedThread::claim().expect("nobody else is watched");
        watched.watch(true);
        let mut small: Vec<Box<[u8; 200]>> = (0..1000).map(|i| Box::new([i as u8; 200])).collect();
        // Grow one allocation through every size class; its bytes must follow it.
        let mut v: Vec<u8> = Vec::with_capacity(16);
        for i in 0..60_000u32 {
            v.push((i % 251) as u8);
        }
        let (sys1, pool1) = (watched_allocations(), pool_allocations());
        drop(watched);
        assert!(
            v.iter().enumerate().all(|(i, b)| *b == (i % 251) as u8),
            "realloc lost bytes"
        );
        assert!(
            small
                .iter()
                .enumerate()
                .all(|(i, b)| b[0] == i as u8 && b[199] == i as u8)
        );
        small.clear();
        (sys1 - sys0, pool1 - pool0, v)
    });
    let (system, pool, v) = rt.join().unwrap();
    for t in noise {
        t.join().unwrap();
    }
    assert_eq!(system, 0, "the watched thread reached the system allocator");
    assert!(pool >= 1000, "pool blocks taken: {pool}");
    // Freed on another thread, the blocks go back to the pool.
    drop(v);
    assert_eq!(pool_exhausted(), 0);
}

#[test]
fn one_thread_at_a_time_is_watched() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    assert!(reserve_rt_pool());
    let first = WatchedThread::claim().expect("the pool is free");
    first.watch(true);
    // A second thread would pop from the same free lists: refused, and its
    // allocations stay the system's.
    let pool0 = pool_allocations();
    let second = std::thread::spawn(|| {
        let refused = WatchedThread::claim().map(|_| ());
        let b = Box::new([7u8; 100]);
        std::hint::black_box(&b);
        refused
    })
    .join()
    .unwrap();
    assert_eq!(second, Err(PoolInUse));
    let mine = Box::new([1u8; 100]);
    assert!(
        pool_allocations() > pool0,
        "the watched thread is served by the pool"
    );
    drop(mine);
    drop(first);
    // Released: another thread may claim it now.
    let third = std::thread::spawn(|| WatchedThread::claim().map(|_| ()))
        .join()
        .unwrap();
    assert_eq!(third, Ok(()));
}
