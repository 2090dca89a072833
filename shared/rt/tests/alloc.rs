//! The real-time allocator as the process's global allocator: what a watched
//! thread gets, what everyone else gets, and that contents survive moves.

use mbfc_rt::alloc::{
    CountingAllocator, pool_allocations, pool_exhausted, reserve_rt_pool, watch_current_thread,
    watched_allocations,
};

#[global_allocator]
static A: CountingAllocator = CountingAllocator;

#[test]
fn pool_serves_the_watched_thread_and_nobody_else() {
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
        watch_current_thread(true);
        let mut small: Vec<Box<[u8; 200]>> = (0..1000).map(|i| Box::new([i as u8; 200])).collect();
        // Grow one allocation through every size class; its bytes must follow it.
        let mut v: Vec<u8> = Vec::with_capacity(16);
        for i in 0..60_000u32 {
            v.push((i % 251) as u8);
        }
        let (sys1, pool1) = (watched_allocations(), pool_allocations());
        watch_current_thread(false);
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
