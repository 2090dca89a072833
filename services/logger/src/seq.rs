//! Sequence checking of one topic, on the stream the logger actually writes:
//! a message lost in the shared-memory buffer and one the logger dropped
//! from its own full queue both become a gap, so the `missing` of a topic's
//! gap records always equals the seqs absent from its channel.

use mbfc_logformat::{GapEvent, GapKind};

/// Counts of one topic, for the summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicStats {
    /// Taken from the shared-memory buffer.
    pub received: u64,
    /// Handed to the writer (in the MCAP unless the writer failed).
    pub written: u64,
    pub gaps: u64,
    pub missing: u64,
    pub restarts: u64,
    /// Dropped because the write queue was full (part of `missing`).
    pub queue_dropped: u64,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
}

/// The sequence state of one topic.
#[derive(Debug, Clone)]
pub struct SeqTracker {
    pub topic: &'static str,
    /// The seq the next written message should have (None before the first).
    expected: Option<u64>,
    /// Messages dropped from the full queue since the last one written.
    pending_drops: u64,
    pub stats: TopicStats,
}

impl SeqTracker {
    pub fn new(topic: &'static str) -> Self {
        SeqTracker {
            topic,
            expected: None,
            pending_drops: 0,
            stats: TopicStats::default(),
        }
    }

    /// The break (if any) that writing a message with `seq` now would reveal.
    /// `event.seq` is left 0 for the caller to number.
    pub fn check(&self, seq: u64, t_ns: u64, now_ns: u64) -> Option<GapEvent> {
        let event = |kind, expected_seq, missing| GapEvent {
            seq: 0,
            t_ns,
            kind,
            topic: self.topic,
            expected_seq,
            got_seq: seq,
            missing,
            logger_dropped: self.pending_drops,
            detected_ns: now_ns,
        };
        match self.expected {
            // Messages dropped before the first was written: the seqs just before this one.
            None if self.pending_drops > 0 => Some(event(
                GapKind::Gap,
                seq.saturating_sub(self.pending_drops),
                self.pending_drops,
            )),
            None => None,
            Some(e) if seq == e => None,
            Some(e) if seq > e => Some(event(GapKind::Gap, e, seq - e)),
            // The publisher started again; only what we dropped ourselves is lost.
            Some(e) => Some(event(GapKind::Restart, e, self.pending_drops)),
        }
    }

    /// The event from [`check`](Self::check) has been queued: the gap is accounted for.
    pub fn event_written(&mut self, e: &GapEvent) {
        match e.kind {
            GapKind::Gap => self.stats.gaps += 1,
            GapKind::Restart => self.stats.restarts += 1,
        }
        self.stats.missing += e.missing;
        self.pending_drops = 0;
        self.expected = Some(e.got_seq);
    }

    /// The message with `seq` has been queued.
    pub fn message_written(&mut self, seq: u64) {
        self.stats.written += 1;
        self.stats.first_seq.get_or_insert(seq);
        self.stats.last_seq = Some(seq);
        self.expected = Some(seq + 1);
    }

    /// The message with `seq` could not be queued.
    pub fn message_dropped(&mut self) {
        self.stats.queue_dropped += 1;
        self.pending_drops += 1;
    }

    /// At shutdown: the drops no later message has revealed, as a last gap.
    pub fn trailing_drops(&self, now_ns: u64) -> Option<GapEvent> {
        if self.pending_drops == 0 {
            return None;
        }
        let expected = self.expected.unwrap_or(0);
        Some(GapEvent {
            seq: 0,
            t_ns: now_ns,
            kind: GapKind::Gap,
            topic: self.topic,
            expected_seq: expected,
            got_seq: expected + self.pending_drops,
            missing: self.pending_drops,
            logger_dropped: self.pending_drops,
            detected_ns: now_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feed seqs through the tracker; `drop` says which the queue refuses.
    fn run(seqs: &[u64], drop: impl Fn(u64) -> bool) -> (SeqTracker, Vec<GapEvent>, Vec<u64>) {
        let mut t = SeqTracker::new("/t");
        let mut events = Vec::new();
        let mut written = Vec::new();
        for &s in seqs {
            t.stats.received += 1;
            let event = t.check(s, s * 10, 0);
            // As the logger does: a message and its record go in together or not at all.
            if drop(s) {
                t.message_dropped();
                continue;
            }
            if let Some(e) = event {
                events.push(e);
                t.event_written(&e);
            }
            t.message_written(s);
            written.push(s);
        }
        if let Some(e) = t.trailing_drops(0) {
            events.push(e);
        }
        (t, events, written)
    }

    #[test]
    fn contiguous_seqs_make_no_event() {
        let (t, ev, _) = run(&[5, 6, 7, 8], |_| false);
        assert!(ev.is_empty());
        assert_eq!(t.stats.written, 4);
        assert_eq!((t.stats.first_seq, t.stats.last_seq), (Some(5), Some(8)));
    }

    #[test]
    fn a_hole_is_one_gap_with_its_size() {
        let (t, ev, _) = run(&[1, 2, 3, 7, 8], |_| false);
        assert_eq!(ev.len(), 1);
        assert_eq!(
            (ev[0].kind, ev[0].expected_seq, ev[0].got_seq, ev[0].missing),
            (GapKind::Gap, 4, 7, 3)
        );
        assert_eq!((t.stats.gaps, t.stats.missing), (1, 3));
    }

    #[test]
    fn a_restart_is_not_a_gap() {
        let (t, ev, _) = run(&[10, 11, 12, 1, 2, 3], |_| false);
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].kind, GapKind::Restart);
        assert_eq!(ev[0].missing, 0);
        assert_eq!((t.stats.gaps, t.stats.missing, t.stats.restarts), (0, 0, 1));
    }

    #[test]
    fn queue_drops_become_gaps_that_match_the_written_stream() {
        let seqs: Vec<u64> = (1..=40).collect();
        let dropped = |s: u64| (10..15).contains(&s) || s == 20 || s >= 38;
        let (t, ev, written) = run(&seqs, dropped);
        let absent: u64 = (1..=40).filter(|s| !written.contains(s)).count() as u64;
        let missing: u64 = ev.iter().map(|e| e.missing).sum();
        assert_eq!(missing, absent, "{ev:?}");
        assert_eq!(t.stats.queue_dropped, absent);
        assert!(ev.iter().all(|e| e.logger_dropped == e.missing));
        // Each gap starts where the written stream stops.
        assert_eq!((ev[0].expected_seq, ev[0].got_seq), (10, 15));
        assert_eq!((ev[1].expected_seq, ev[1].got_seq), (20, 21));
        assert_eq!((ev[2].expected_seq, ev[2].missing), (38, 3));
    }
}
