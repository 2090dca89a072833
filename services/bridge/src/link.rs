//! The bridge's judgement of what arrives from the other site, free of
//! network and IPC so it is tested message by message: the freshness gate
//! of a stream, the network emulation, the round-trip meter.
//!
//! The two PCs' clocks are not synchronized, and nothing here compares a
//! time of one with a time of the other. A stream's messages carry their
//! sender's send times; the gate compares *intervals*: how much later than
//! its predecessors, on this PC's clock, a message arrived than it was sent,
//! on the sender's clock. A message that comes `late_ms` more behind than
//! the best-delivered of its stream (a stalled link flushing what it held)
//! is refused, and the ones it lets through are restamped in local time.

use std::collections::VecDeque;

/// How fast the gate's baseline may rise (ns per ns of local time): it
/// follows a longer path or clock drift (≤ 1e-4) within seconds, far slower
/// than a flush ages its messages (1 ns per ns).
pub const BASELINE_CREEP: f64 = 0.01;

/// The gate's verdict on one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Forward it, stamped `local_t_ns` (receive time less how far it is
    /// behind the stream's best); `lost` messages of the stream are missing
    /// before it; `restarted`: the first of a new sender or epoch.
    Fresh {
        local_t_ns: u64,
        lost: u64,
        restarted: bool,
    },
    /// Behind the stream by `behind_ns` > the limit: never applied.
    Late { behind_ns: u64 },
    /// Not newer than the last forwarded (duplicate or reordered).
    OutOfOrder,
}

/// The peer's clock as seen through the link: the lowest `receive − send`
/// of any of its messages (its offset cancels in every use), rising by
/// [`BASELINE_CREEP`] at most. One per peer bridge: all its streams come
/// from one PC's clock over one link, so the 1 kHz streams keep the
/// baseline tight for the rare ones (an operator's enable).
#[derive(Debug, Clone, Default)]
pub struct LinkClock {
    sender: Option<u64>,
    baseline: Option<i128>,
    last_rx_ns: u64,
}

impl LinkClock {
    /// How far behind the link's best a message sent at `sent_ns` (the
    /// sender's clock) by bridge `sender` and received at `rx_ns` (ours) is.
    pub fn behind(&mut self, sender: u64, sent_ns: u64, rx_ns: u64) -> u64 {
        if self.sender != Some(sender) {
            // Another bridge, perhaps another PC: its clock is another.
            self.sender = Some(sender);
            self.baseline = None;
        }
        let lag = rx_ns as i128 - sent_ns as i128;
        let baseline = match self.baseline {
            None => lag,
            Some(b) => {
                let risen =
                    b + (rx_ns.saturating_sub(self.last_rx_ns) as f64 * BASELINE_CREEP) as i128;
                lag.min(risen)
            }
        };
        self.baseline = Some(baseline);
        self.last_rx_ns = rx_ns;
        (lag - baseline) as u64
    }
}

/// The freshness gate of one stream (one key of the peer).
#[derive(Debug, Clone)]
pub struct StreamGate {
    late_ns: u64,
    source: Option<(u64, u32)>,
    last_seq: Option<u64>,
}

impl StreamGate {
    pub fn new(late_ns: u64) -> Self {
        StreamGate {
            late_ns,
            source: None,
            last_seq: None,
        }
    }

    /// Judge a message `seq` sent at `sent_ns` (the sender's clock) by
    /// bridge `sender` in `epoch`, received at `rx_ns` (this PC's clock).
    pub fn judge(
        &mut self,
        clock: &mut LinkClock,
        sender: u64,
        epoch: u32,
        seq: u64,
        sent_ns: u64,
        rx_ns: u64,
    ) -> Verdict {
        let restarted = self.source != Some((sender, epoch));
        if restarted {
            self.source = Some((sender, epoch));
            self.last_seq = None;
        }
        let behind = clock.behind(sender, sent_ns, rx_ns);
        if self.last_seq.is_some_and(|last| seq <= last) {
            return Verdict::OutOfOrder;
        }
        if behind > self.late_ns {
            return Verdict::Late { behind_ns: behind };
        }
        let lost = self
            .last_seq
            .map_or(0, |last| seq.saturating_sub(last).saturating_sub(1));
        self.last_seq = Some(seq);
        Verdict::Fresh {
            local_t_ns: rx_ns.saturating_sub(behind),
            lost,
            restarted,
        }
    }
}

/// A small seeded generator (xorshift64*) for the emulation's draws.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        // Never zero: xorshift would stay there.
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15 | 1)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// What the emulation did with a message handed to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    Queued,
    /// Lost by `network.loss`.
    Lost,
    /// Dropped: a partition is on.
    Partitioned,
}

/// One direction of the network, emulated: each message is released after
/// the delay plus a uniform jitter, never before the one ahead of it (in
/// order, as over TCP), or lost; a partition drops everything, a stall
/// holds everything and then releases it at once.
#[derive(Debug)]
pub struct Emulator<T> {
    delay_ns: u64,
    jitter_ns: u64,
    loss: f64,
    rng: Rng,
    queue: VecDeque<(u64, T)>,
    last_release_ns: u64,
    partition_until_ns: u64,
    stall_until_ns: u64,
}

impl<T> Emulator<T> {
    pub fn new(delay_ms: f64, jitter_ms: f64, loss: f64, seed: u64) -> Self {
        Emulator {
            delay_ns: (delay_ms * 1e6) as u64,
            jitter_ns: (jitter_ms * 1e6) as u64,
            loss,
            rng: Rng::new(seed),
            queue: VecDeque::with_capacity(4096),
            last_release_ns: 0,
            partition_until_ns: 0,
            stall_until_ns: 0,
        }
    }

    /// Nothing passes from `now_ns` for `duration_ns`.
    pub fn partition(&mut self, now_ns: u64, duration_ns: u64) {
        self.partition_until_ns = now_ns + duration_ns;
    }

    /// Nothing is released from `now_ns` for `duration_ns`; then all at once.
    pub fn stall(&mut self, now_ns: u64, duration_ns: u64) {
        self.stall_until_ns = now_ns + duration_ns;
    }

    pub fn push(&mut self, now_ns: u64, message: T) -> Admit {
        if now_ns < self.partition_until_ns {
            return Admit::Partitioned;
        }
        if self.loss > 0.0 && self.rng.uniform() < self.loss {
            return Admit::Lost;
        }
        let jitter = if self.jitter_ns > 0 {
            (self.rng.uniform() * self.jitter_ns as f64) as u64
        } else {
            0
        };
        let release = (now_ns + self.delay_ns + jitter).max(self.last_release_ns);
        self.last_release_ns = release;
        self.queue.push_back((release, message));
        Admit::Queued
    }

    /// When the next message is due (None: nothing queued).
    pub fn next_due_ns(&self) -> Option<u64> {
        self.queue
            .front()
            .map(|(t, _)| (*t).max(self.stall_until_ns))
    }

    /// The next message due at `now_ns`, with the time it was due.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<(u64, T)> {
        if now_ns < self.stall_until_ns {
            return None;
        }
        if self.queue.front().is_some_and(|(t, _)| *t <= now_ns) {
            self.queue.pop_front()
        } else {
            None
        }
    }

    pub fn queued(&self) -> usize {
        self.queue.len()
    }
}

/// The round trip, measured by an echo on this PC's clock only.
#[derive(Debug, Clone, Default)]
pub struct RttMeter {
    pub last_ns: u64,
    pub max_ns: u64,
    pub samples: u64,
}

impl RttMeter {
    /// The reply to a request sent at `sent_ns` (this PC's clock) arrived at `now_ns`.
    pub fn reply(&mut self, sent_ns: u64, now_ns: u64) -> Option<u64> {
        // A reply to a request this process never sent (a restarted bridge): ignored.
        if sent_ns == 0 || sent_ns > now_ns {
            return None;
        }
        let rtt = now_ns - sent_ns;
        self.last_ns = rtt;
        self.max_ns = self.max_ns.max(rtt);
        self.samples += 1;
        Some(rtt)
    }
}

/// The peer bridge this one follows, and the senders it refuses.
///
/// A site's bridge takes the streams of one peer at a time: the first
/// bridge (sender id) that reaches it through the authenticated transport,
/// for as long as that one is alive. Anyone else publishing on the peer's
/// keys meanwhile (a second master started by mistake, a stale process, a
/// forger who got credentials) is refused, counted, and logged at most once
/// a second per sender. A new sender is taken only once the followed one
/// has sent nothing for `lost_ns` (it died or was restarted); the servo and
/// the supervisor then need an explicit enable, as for any lost master.
#[derive(Debug, Clone)]
pub struct PeerLock {
    lost_ns: u64,
    peer: Option<u64>,
    last_ns: u64,
    refused: u64,
    senders: Vec<ForeignSender>,
    log_second: u64,
    lines_this_second: u32,
}

/// A sender refused by the [`PeerLock`].
#[derive(Debug, Clone, PartialEq, Eq)]
struct ForeignSender {
    id: u64,
    count: u64,
    unlogged: u64,
    last_log_ns: Option<u64>,
}

/// The most refused senders tracked one by one; beyond, they share a line.
pub const TRACKED_SENDERS: usize = 64;
/// Log lines about refused senders per second, at most, whatever their number.
pub const REFUSAL_LINES_PER_S: u32 = 4;

/// What the [`PeerLock`] made of a message from `sender`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerVerdict {
    /// From the followed peer.
    Peer,
    /// The first message of a newly followed peer; `replaced`: the lost one.
    NewPeer { replaced: Option<u64> },
    /// Refused: another sender while the peer is alive. `log`: time for a
    /// line, with the refusals of this sender since its last line.
    Foreign { log: Option<u64> },
}

impl PeerLock {
    pub fn new(lost_ns: u64) -> Self {
        PeerLock {
            lost_ns,
            peer: None,
            last_ns: 0,
            refused: 0,
            senders: Vec::new(),
            log_second: 0,
            lines_this_second: 0,
        }
    }

    /// Judge a message of bridge `sender` received at `now_ns`.
    pub fn judge(&mut self, sender: u64, now_ns: u64) -> PeerVerdict {
        match self.peer {
            Some(p) if p == sender => {
                self.last_ns = now_ns;
                PeerVerdict::Peer
            }
            Some(p) if now_ns.saturating_sub(self.last_ns) <= self.lost_ns => {
                let _ = p;
                self.refuse(sender, now_ns)
            }
            replaced => {
                self.peer = Some(sender);
                self.last_ns = now_ns;
                PeerVerdict::NewPeer { replaced }
            }
        }
    }

    fn refuse(&mut self, sender: u64, now_ns: u64) -> PeerVerdict {
        self.refused += 1;
        let second = now_ns / 1_000_000_000;
        if second != self.log_second {
            self.log_second = second;
            self.lines_this_second = 0;
        }
        let index = match self.senders.iter().position(|s| s.id == sender) {
            Some(i) => i,
            None if self.senders.len() < TRACKED_SENDERS => {
                self.senders.push(ForeignSender {
                    id: sender,
                    count: 0,
                    unlogged: 0,
                    last_log_ns: None,
                });
                self.senders.len() - 1
            }
            // Beyond the tracked ones (a forger drawing a new id each
            // message): counted, and logged under the last slot.
            None => TRACKED_SENDERS - 1,
        };
        let lines_left = self.lines_this_second < REFUSAL_LINES_PER_S;
        let s = &mut self.senders[index];
        s.count += 1;
        s.unlogged += 1;
        let due = s
            .last_log_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= 1_000_000_000);
        if due && lines_left {
            s.last_log_ns = Some(now_ns);
            let n = std::mem::take(&mut s.unlogged);
            self.lines_this_second += 1;
            PeerVerdict::Foreign { log: Some(n) }
        } else {
            PeerVerdict::Foreign { log: None }
        }
    }

    /// The followed peer's sender id.
    pub fn peer(&self) -> Option<u64> {
        self.peer
    }

    /// Messages refused from other senders so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// How many other senders were refused (at most [`TRACKED_SENDERS`] told apart).
    pub fn refused_senders(&self) -> u64 {
        self.senders.len() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    /// The sender's clock is 5000 s ahead of ours: nothing may depend on it.
    const OFFSET: u64 = 5_000_000 * MS;

    #[test]
    fn a_steady_stream_passes_restamped_whatever_the_clock_offset() {
        let (mut g, mut c) = (StreamGate::new(20 * MS), LinkClock::default());
        for k in 1..=100u64 {
            let sent = OFFSET + k * MS;
            // 30 ms one way, ±2 ms jitter.
            let rx = 1_000 * MS + k * MS + 30 * MS + (k % 3) * MS;
            match g.judge(&mut c, 7, 0, k, sent, rx) {
                Verdict::Fresh {
                    local_t_ns, lost, ..
                } => {
                    assert_eq!(lost, 0);
                    assert!(rx - local_t_ns <= 2 * MS, "behind by {}", rx - local_t_ns);
                }
                v => panic!("message {k}: {v:?}"),
            }
        }
    }

    #[test]
    fn a_stall_that_flushes_is_refused_except_the_newest() {
        let (mut g, mut c) = (StreamGate::new(20 * MS), LinkClock::default());
        let mut t = 1_000 * MS;
        for k in 1..=500u64 {
            assert!(matches!(
                g.judge(&mut c, 1, 0, k, OFFSET + k * MS, t + 10 * MS),
                Verdict::Fresh { .. }
            ));
            t += MS;
        }
        // 2 s stall: messages 501..2500 arrive together at the end of it.
        let flush_at = t + 2_000 * MS + 10 * MS;
        let mut fresh = Vec::new();
        for k in 501..=2500u64 {
            match g.judge(
                &mut c,
                1,
                0,
                k,
                OFFSET + (k - 500) * MS + 500 * MS,
                flush_at,
            ) {
                Verdict::Fresh { local_t_ns, .. } => fresh.push((k, local_t_ns)),
                Verdict::Late { behind_ns } => assert!(behind_ns > 20 * MS),
                Verdict::OutOfOrder => panic!("in order"),
            }
        }
        // Only what was sent within late_ms (plus the baseline's creep over
        // the stall, 20 ms) of the flush gets through, stamped as that old.
        assert!(!fresh.is_empty() && fresh.len() <= 41, "{}", fresh.len());
        assert!(fresh.iter().all(|(k, _)| *k > 2500 - 41));
        for (_, local) in &fresh {
            assert!(flush_at - local <= 20 * MS);
        }
        // Afterwards the stream is fresh again at its old delay.
        let v = g.judge(&mut c, 1, 0, 2501, OFFSET + 2501 * MS, flush_at + MS);
        assert!(matches!(v, Verdict::Fresh { lost: 0, .. }), "{v:?}");
    }

    #[test]
    fn duplicates_and_reordering_are_refused_gaps_counted_restarts_accepted() {
        let (mut g, mut c) = (StreamGate::new(20 * MS), LinkClock::default());
        let mut judge = |g: &mut StreamGate, sender, epoch, seq, t| {
            g.judge(&mut c, sender, epoch, seq, t * MS, t * MS)
        };
        assert!(matches!(
            judge(&mut g, 1, 0, 10, 10),
            Verdict::Fresh {
                restarted: true,
                ..
            }
        ));
        assert_eq!(judge(&mut g, 1, 0, 10, 11), Verdict::OutOfOrder);
        assert_eq!(judge(&mut g, 1, 0, 9, 11), Verdict::OutOfOrder);
        assert!(matches!(
            judge(&mut g, 1, 0, 14, 14),
            Verdict::Fresh {
                lost: 3,
                restarted: false,
                ..
            }
        ));
        // The source restarted (seq from 1 again): a new epoch is accepted.
        assert!(matches!(
            judge(&mut g, 1, 1, 1, 15),
            Verdict::Fresh {
                restarted: true,
                lost: 0,
                ..
            }
        ));
        // Another bridge (a rebooted PC: its clock restarted far behind).
        assert!(matches!(
            g.judge(&mut c, 2, 0, 1, 3 * MS, 16 * MS),
            Verdict::Fresh {
                restarted: true,
                ..
            }
        ));
        assert!(matches!(
            g.judge(&mut c, 2, 0, 2, 4 * MS, 17 * MS),
            Verdict::Fresh { .. }
        ));
    }

    #[test]
    fn a_rare_stream_is_judged_by_the_busy_streams_baseline() {
        // 1 kHz states keep the link's baseline; an operator command held
        // 500 ms (a stall) is refused although its own stream was quiet.
        let mut c = LinkClock::default();
        let (mut states, mut ops) = (StreamGate::new(20 * MS), StreamGate::new(20 * MS));
        for k in 1..=5000u64 {
            states.judge(&mut c, 1, 0, k, OFFSET + k * MS, k * MS + 3 * MS);
        }
        let v = ops.judge(&mut c, 1, 0, 1, OFFSET + 4500 * MS, 5001 * MS + 3 * MS);
        assert!(matches!(v, Verdict::Late { .. }), "{v:?}");
        let v = ops.judge(&mut c, 1, 0, 2, OFFSET + 5001 * MS, 5002 * MS + 3 * MS);
        assert!(matches!(v, Verdict::Fresh { .. }), "{v:?}");
    }

    #[test]
    fn a_longer_path_is_adopted_within_seconds() {
        let (mut g, mut c) = (StreamGate::new(20 * MS), LinkClock::default());
        let mut k = 0u64;
        let mut step = |g: &mut StreamGate, delay: u64| {
            k += 1;
            g.judge(&mut c, 1, 0, k, OFFSET + k * MS, k * MS + delay)
        };
        for _ in 0..100 {
            step(&mut g, 10 * MS);
        }
        // The route changes: 40 ms more. Refused at first, then followed.
        assert!(matches!(step(&mut g, 50 * MS), Verdict::Late { .. }));
        let mut refused = 1;
        while matches!(step(&mut g, 50 * MS), Verdict::Late { .. }) {
            refused += 1;
        }
        assert!((1500..=2500).contains(&refused), "{refused}");
    }

    #[test]
    fn emulation_delays_in_order_loses_partitions_and_stalls() {
        let mut e = Emulator::new(50.0, 5.0, 0.0, 1);
        for k in 0..100u64 {
            assert_eq!(e.push(k * MS, k), Admit::Queued);
        }
        let mut out = Vec::new();
        let mut t = 0;
        while out.len() < 100 {
            while let Some((due, m)) = e.pop_due(t) {
                assert!(due <= t);
                out.push((m, due));
            }
            t += MS / 4;
        }
        for (i, (k, due)) in out.iter().enumerate() {
            assert_eq!(*k, i as u64, "in order");
            let d = due - k * MS;
            assert!((50 * MS..=56 * MS).contains(&d) || i > 0, "delay {d}");
        }
        // 10 % loss, seeded: the same draws every time.
        let count = |seed| {
            let mut e = Emulator::<()>::new(0.0, 0.0, 0.1, seed);
            (0..10_000)
                .filter(|k| e.push(*k, ()) == Admit::Lost)
                .count()
        };
        assert_eq!(count(3), count(3));
        assert!((800..1200).contains(&count(3)), "{}", count(3));
        let mut e = Emulator::new(0.0, 0.0, 0.0, 1);
        e.partition(10 * MS, 2000 * MS);
        assert_eq!(e.push(11 * MS, 'a'), Admit::Partitioned);
        assert_eq!(e.push(2010 * MS, 'b'), Admit::Queued);
        e.stall(2011 * MS, 1000 * MS);
        assert_eq!(e.push(2012 * MS, 'c'), Admit::Queued);
        assert_eq!(e.pop_due(2500 * MS), None);
        assert_eq!(e.next_due_ns(), Some(3011 * MS));
        assert_eq!(e.pop_due(3011 * MS).map(|m| m.1), Some('b'));
        assert_eq!(e.pop_due(3011 * MS).map(|m| m.1), Some('c'));
    }

    #[test]
    fn round_trip_uses_only_this_clock() {
        let mut r = RttMeter::default();
        assert_eq!(r.reply(100 * MS, 180 * MS), Some(80 * MS));
        assert_eq!(r.reply(200 * MS, 150 * MS), None);
        assert_eq!(r.reply(0, 150 * MS), None);
        assert_eq!((r.samples, r.max_ns), (1, 80 * MS));
    }
    #[test]
    fn one_peer_at_a_time_others_refused_and_logged_once_a_second() {
        let mut lock = PeerLock::new(50 * MS);
        assert_eq!(lock.judge(1, 0), PeerVerdict::NewPeer { replaced: None });
        let mut lines = 0;
        let mut refused_logged = 0;
        // The peer at 1 kHz for 3 s, a second sender interleaved at 1 kHz.
        for k in 1..=3000u64 {
            assert_eq!(lock.judge(1, k * MS), PeerVerdict::Peer);
            match lock.judge(2, k * MS) {
                PeerVerdict::Foreign { log: Some(n) } => {
                    lines += 1;
                    refused_logged += n;
                }
                PeerVerdict::Foreign { log: None } => {}
                v => panic!("{v:?} at {k} ms"),
            }
        }
        assert_eq!(lock.peer(), Some(1));
        assert_eq!((lock.refused(), lock.refused_senders()), (3000, 1));
        assert!((3..=4).contains(&lines), "{lines} lines in 3 s");
        assert!(
            refused_logged >= 2000,
            "the lines carry the counts: {refused_logged}"
        );
        // Random ids each message: the lines stay a few a second.
        let mut lines = 0;
        for k in 0..5000u64 {
            if let PeerVerdict::Foreign { log: Some(_) } =
                lock.judge(1000 + k, 3000 * MS + k * 200_000)
            {
                lines += 1;
            }
            lock.judge(1, 3000 * MS + k * 200_000);
        }
        assert!(
            lines <= REFUSAL_LINES_PER_S as usize,
            "{lines} lines in 1 s"
        );
        assert_eq!(lock.refused_senders(), TRACKED_SENDERS as u64);
    }

    #[test]
    fn a_new_peer_is_taken_only_once_the_old_one_is_lost() {
        let mut lock = PeerLock::new(50 * MS);
        lock.judge(1, 0);
        // The first master's bridge stops at 10 ms.
        lock.judge(1, 10 * MS);
        assert!(matches!(
            lock.judge(2, 40 * MS),
            PeerVerdict::Foreign { .. }
        ));
        assert!(matches!(
            lock.judge(2, 60 * MS),
            PeerVerdict::Foreign { .. }
        ));
        assert_eq!(
            lock.judge(2, 61 * MS),
            PeerVerdict::NewPeer { replaced: Some(1) }
        );
        // The old one, back, is now the stranger.
        assert!(matches!(
            lock.judge(1, 62 * MS),
            PeerVerdict::Foreign { .. }
        ));
        assert_eq!(lock.judge(2, 63 * MS), PeerVerdict::Peer);
    }
}
