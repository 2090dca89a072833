//! A bounded single-producer single-consumer ring of `Copy` values: the
//! real-time thread hands log events to an ordinary thread without locks or
//! allocation. A full ring drops the new value and counts it.

use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

struct Shared<T, const N: usize> {
    slots: [UnsafeCell<MaybeUninit<T>>; N],
    /// Next slot to write (producer) and to read (consumer); they only grow.
    head: AtomicUsize,
    tail: AtomicUsize,
    dropped: AtomicU64,
}

// SAFETY: a slot is written only by the producer before `head` is published
// (Release) and read only by the consumer after seeing it (Acquire).
unsafe impl<T: Send, const N: usize> Sync for Shared<T, N> {}

/// The writing end of a [`spsc_ring`] (one thread).
pub struct Producer<T, const N: usize> {
    shared: Arc<Shared<T, N>>,
}

/// The reading end of a [`spsc_ring`] (one thread).
pub struct Consumer<T, const N: usize> {
    shared: Arc<Shared<T, N>>,
}

/// A ring of capacity `N` (allocated here, once).
pub fn spsc_ring<T: Copy + Send, const N: usize>() -> (Producer<T, N>, Consumer<T, N>) {
    let shared = Arc::new(Shared {
        slots: std::array::from_fn(|_| UnsafeCell::new(MaybeUninit::uninit())),
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
        dropped: AtomicU64::new(0),
    });
    (
        Producer {
            shared: shared.clone(),
        },
        Consumer { shared },
    )
}

impl<T: Copy + Send, const N: usize> Producer<T, N> {
    /// Push without blocking; false (and counted) when the ring is full.
    pub fn push(&mut self, value: T) -> bool {
        let s = &*self.shared;
        let head = s.head.load(Ordering::Relaxed);
        if head - s.tail.load(Ordering::Acquire) >= N {
            s.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: the consumer does not read this slot until head moves past it.
        unsafe { (*s.slots[head % N].get()).write(value) };
        s.head.store(head + 1, Ordering::Release);
        true
    }
}

impl<T: Copy + Send, const N: usize> Consumer<T, N> {
    /// The oldest value not yet read; `None` when the ring is empty.
    pub fn pop(&mut self) -> Option<T> {
        let s = &*self.shared;
        let tail = s.tail.load(Ordering::Relaxed);
        if tail == s.head.load(Ordering::Acquire) {
            return None;
        }
        // SAFETY: the producer wrote this slot before publishing head past it.
        let value = unsafe { (*s.slots[tail % N].get()).assume_init() };
        s.tail.store(tail + 1, Ordering::Release);
        Some(value)
    }

    /// Values the producer could not push because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_order_and_counts_what_a_full_ring_drops() {
        let (mut p, mut c) = spsc_ring::<u32, 4>();
        for i in 0..6 {
            p.push(i);
        }
        assert_eq!(c.dropped(), 2);
        assert_eq!(
            (0..4).map(|_| c.pop().unwrap()).collect::<Vec<_>>(),
            vec![0, 1, 2, 3]
        );
        assert_eq!(c.pop(), None);
        assert!(p.push(9));
        assert_eq!(c.pop(), Some(9));
    }

    #[test]
    fn crosses_threads_without_loss_or_reordering() {
        let (mut p, mut c) = spsc_ring::<u64, 64>();
        let n = 100_000u64;
        let t = std::thread::spawn(move || {
            let mut i = 0;
            while i < n {
                if p.push(i) {
                    i += 1;
                }
            }
        });
        let mut expect = 0;
        while expect < n {
            if let Some(v) = c.pop() {
                assert_eq!(v, expect);
                expect += 1;
            }
        }
        t.join().unwrap();
    }
}
