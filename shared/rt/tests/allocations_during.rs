//! `allocations_during`, the no-allocation tests' counter: it counts what
//! the closure takes from the system allocator on its own thread, and only
//! that, also with other threads counting at the same time.

use mbfc_rt::alloc::{CountingAllocator, allocations_during};
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn counts_the_closures_allocations_and_nothing_else() {
    let mut kept = Vec::with_capacity(4);
    assert_eq!(allocations_during(|| black_box(())), 0);
    assert_eq!(
        allocations_during(|| kept.push(black_box(Box::new(7u64)))),
        1
    );
    // A reallocation past the capacity is one more call.
    let mut grow: Vec<u8> = Vec::with_capacity(1);
    assert_eq!(
        allocations_during(|| grow.extend_from_slice(black_box(&[1, 2, 3, 4, 5]))),
        1
    );
    // Allocations outside the closure are not counted.
    let outside = black_box(Box::new([0u8; 64]));
    assert_eq!(
        allocations_during(|| {
            black_box(outside.len());
        }),
        0
    );
}

#[test]
fn threads_count_one_at_a_time_each_its_own() {
    let counts: Vec<u64> = (0..4)
        .map(|i| {
            std::thread::spawn(move || {
                allocations_during(|| {
                    for _ in 0..=i {
                        black_box(Box::new(i));
                    }
                })
            })
        })
        .collect::<Vec<_>>()
        .into_iter()
        .map(|h| h.join().expect("counting thread"))
        .collect();
    assert_eq!(counts, [1, 2, 3, 4]);
}
