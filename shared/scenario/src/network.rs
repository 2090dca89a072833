//! The network between the two sites as a deterministic in-process delay
//! line: each direction delays every message by its delay plus a seeded
//! uniform jitter, and loses a seeded fraction of them. Messages may
//! overtake each other under jitter (as datagrams do); receivers keep the
//! newest by sequence number.

use mbfc_config::Config;
use mbfc_sim::NoiseRng;
use std::collections::VecDeque;

/// Which way a message travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Master site → slave site.
    Forward,
    /// Slave site → master site.
    Backward,
}

#[derive(Debug, Clone)]
/// A one-way emulated link: each message arrives after the delay plus a random jitter, or is lost.
pub struct DelayLine<T> {
    delay_ticks: u64,
    jitter_ticks: u64,
    loss: f64,
    rng: NoiseRng,
    /// (arrival tick, send order, message), in send order.
    in_flight: VecDeque<(u64, u64, T)>,
    /// Scratch for [`DelayLine::deliver`] under jitter (kept: no allocation a tick).
    due: Vec<(u64, u64, T)>,
    sent: u64,
    lost: u64,
}

/// Milliseconds to whole control ticks (the experiments are sampled at the
/// control period).
pub fn ms_to_ticks(ms: f64, period_s: f64) -> u64 {
    (ms / (period_s * 1e3)).round().max(0.0) as u64
}

impl<T: Copy> DelayLine<T> {
    /// A link of `delay_ticks` plus up to `jitter_ticks`, losing the fraction `loss`, its draws seeded by `seed`.
    pub fn new(delay_ticks: u64, jitter_ticks: u64, loss: f64, seed: u64) -> Self {
        DelayLine {
            delay_ticks,
            jitter_ticks,
            loss,
            rng: NoiseRng::new(seed),
            in_flight: VecDeque::new(),
            due: Vec::new(),
            sent: 0,
            lost: 0,
        }
    }

    /// One direction of `[network]`; the two directions draw from different seeds.
    pub fn from_config(c: &Config, direction: Direction) -> Self {
        let n = &c.network;
        let (delay_ms, salt) = match direction {
            Direction::Forward => (n.forward_delay_ms(), 0x5EED_F0F0),
            Direction::Backward => (n.backward_delay_ms(), 0x5EED_0B0B),
        };
        let period = c.control.period_s;
        DelayLine::new(
            ms_to_ticks(delay_ms, period),
            ms_to_ticks(n.jitter_ms, period),
            n.loss,
            n.seed ^ salt,
        )
    }

    fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Send at tick `now`.
    pub fn send(&mut self, now: u64, message: T) {
        // Both draws every time, so the jitter sequence does not depend on the
        // loss. A line with neither draws nothing: its generator is its own,
        // so that changes no message.
        let (lost, jitter) = if self.loss > 0.0 || self.jitter_ticks > 0 {
            let lost = self.uniform() < self.loss;
            let jitter =
                ((self.uniform() * (self.jitter_ticks + 1) as f64) as u64).min(self.jitter_ticks);
            (lost, jitter)
        } else {
            (false, 0)
        };
        let order = self.sent;
        self.sent += 1;
        if lost {
            self.lost += 1;
            return;
        }
        let arrival = now + self.delay_ticks + jitter;
        // Kept in arrival order for the jitter-free `deliver` (a send dated
        // before the newest one goes in its place).
        if self.jitter_ticks == 0 && self.in_flight.back().is_some_and(|m| m.0 > arrival) {
            let at = self.in_flight.partition_point(|m| m.0 <= arrival);
            self.in_flight.insert(at, (arrival, order, message));
        } else {
            self.in_flight.push_back((arrival, order, message));
        }
    }

    /// Hand every message due by tick `now` to `receive`, in arrival order.
    pub fn deliver(&mut self, now: u64, mut receive: impl FnMut(&T)) {
        if self.jitter_ticks == 0 {
            // Without jitter the line is in arrival order already (`send`).
            while let Some(m) = self.in_flight.front().filter(|m| m.0 <= now) {
                receive(&m.2);
                self.in_flight.pop_front();
            }
            return;
        }
        let DelayLine { in_flight, due, .. } = self;
        due.clear();
        in_flight.retain(|m| {
            if m.0 <= now {
                due.push(*m);
                false
            } else {
                true
            }
        });
        due.sort_by_key(|m| (m.0, m.1));
        for m in due.iter() {
            receive(&m.2);
        }
    }

    /// Messages sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Messages lost so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Messages sent and not yet delivered.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arrivals(line: &mut DelayLine<u64>, n: u64) -> Vec<(u64, u64)> {
        let mut got = Vec::new();
        for now in 0..n + 1000 {
            if now < n {
                line.send(now, now);
            }
            line.deliver(now, |m| got.push((now, *m)));
        }
        got
    }

    #[test]
    fn fixed_delay_delivers_everything_in_order_exactly_late() {
        let mut line = DelayLine::new(50, 0, 0.0, 1);
        let got = arrivals(&mut line, 200);
        assert_eq!(got.len(), 200);
        assert!(got.iter().all(|&(at, m)| at == m + 50));
        let mut line = DelayLine::new(0, 0, 0.0, 1);
        let mut seen = None;
        line.send(7, 7u64);
        line.deliver(7, |m| seen = Some(*m));
        assert_eq!(seen, Some(7), "no delay: due the same tick");
    }

    #[test]
    fn jitter_stays_in_its_window_and_loss_is_near_its_rate() {
        let mut line = DelayLine::new(100, 5, 0.01, 7);
        let got = arrivals(&mut line, 100_000);
        assert!(got.iter().all(|&(at, m)| (100..=105).contains(&(at - m))));
        let late: std::collections::HashSet<u64> = got.iter().map(|&(at, m)| at - m).collect();
        assert_eq!(late.len(), 6, "every lateness in 100..=105 occurs");
        let lost = 100_000 - got.len();
        assert!((700..1300).contains(&lost), "lost {lost}");
        assert_eq!(line.lost() as usize, lost);
        // Under jitter some messages overtake others.
        assert!(got.windows(2).any(|w| w[1].1 < w[0].1));
    }

    #[test]
    fn without_jitter_a_send_dated_earlier_still_arrives_in_time_order() {
        let mut line = DelayLine::new(10, 0, 0.0, 1);
        line.send(5, 5u64);
        line.send(3, 3);
        line.send(5, 55);
        let mut got = Vec::new();
        for now in 0..20 {
            line.deliver(now, |m| got.push((now, *m)));
        }
        assert_eq!(got, [(13, 3), (15, 5), (15, 55)]);
        assert_eq!(line.in_flight(), 0);
    }

    #[test]
    fn same_seed_same_pattern() {
        let a = arrivals(&mut DelayLine::new(3, 4, 0.2, 9), 2000);
        let b = arrivals(&mut DelayLine::new(3, 4, 0.2, 9), 2000);
        let c = arrivals(&mut DelayLine::new(3, 4, 0.2, 10), 2000);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
