//! How the KRC judges the remote: each command is matched to the measurement it answers by
//! `reflSeqCount`; answer rate, latency, jitter and misses are computed over the last `window`
//! (100) judged measurements and mapped to a [`QualityLevel`].
//!
//! # Definitions (ours; KUKA's are not public)
//! * A measurement is **judged** once the next measurement is sent (the last one of a run after
//!   the final wait for replies). It was **answered in time** if a reply reflecting its
//!   `sendSeqCount` arrived before that moment.
//! * A measurement the link corrupted, truncated or sent with a wrong id is **invalid**
//!   ([`Judge::mark_newest_invalid`]): a correct remote rejects it, so it is judged (a miss,
//!   like a lost datagram: the KRC got no usable answer) but a reply to it never counts as
//!   answered.
//! * Each reply gets exactly one [`Match`], in this order: it reflects an invalid measurement
//!   not yet answered → [`Match::Invalid`]; it reflects a valid measurement not yet answered →
//!   [`Match::Fresh`] (late or in time); an invalid measurement sent after the newest answered
//!   one is still unanswered → [`Match::Invalid`] (a sloppy remote answers a truncated datagram
//!   with a zeroed reply that reflects counter 0, whatever the window holds); it reflects an
//!   answered measurement → [`Match::Duplicate`]; otherwise → [`Match::Unknown`].
//! * `answer_rate` = answered in time / judged, over the window; `miss_rate` = 1 − `answer_rate`;
//!   `miss_counter` = measurements not answered in time since `friOpen`.
//! * `latency` = mean round-trip time (send → matching reply, late replies included) over the
//!   answered measurements of the window, in s.
//! * `jitter` = mean absolute deviation of those round-trip times from their mean, in s. (The
//!   mean absolute deviation rather than the standard deviation, so that one late outlier in 100
//!   moves it by about 2 % of its size instead of 10 %.)
//! * Quality: the best level whose three thresholds all hold (answer rate ≥, latency ≤,
//!   jitter ≤, the last two in periods); UNACCEPTABLE before `min_samples` measurements were
//!   judged or when no level holds.
//!
//! Nothing here allocates after [`Judge::new`].

use core::time::Duration;
use std::collections::VecDeque;

use crate::config::{KrcState, LevelThresholds, QualityLevel, QualityThresholds};

/// What the KRC remembers of a sent measurement to check the reply against.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SentInfo {
    /// `intf.state` of the measurement.
    pub state: KrcState,
    /// `cmdJntPos + cmdJntPosFriOffset` (the setpoint to mirror in MON).
    pub jnt_setpoint: [f32; 7],
    /// `cmdCartPos` (+ offset, zero here): the frame to mirror in MON.
    pub cart_setpoint: [f32; 12],
}

#[derive(Clone, Copy, Debug)]
struct Entry {
    seq: u16,
    sent_at: Duration,
    rtt: Option<Duration>,
    judged: bool,
    in_time: bool,
    /// Corrupted, truncated or wrong id on the wire: must not be answered.
    invalid: bool,
    /// An invalid entry a reply was attributed to.
    claimed: bool,
    info: SentInfo,
}

/// Result of matching a reply.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Match {
    /// First reply to a measurement still in the window.
    Fresh {
        /// Round-trip time.
        rtt: Duration,
        /// The reply came after the next measurement was sent.
        late: bool,
        /// What was sent.
        info: SentInfo,
    },
    /// A second reply to the same measurement.
    Duplicate,
    /// `reflSeqCount` matches no measurement in the window.
    Unknown,
    /// A reply to a measurement the link made invalid (module doc): never answered.
    Invalid,
}

/// Statistics over the window, as in `intf.stat`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    /// Answered in time / judged.
    pub answer_rate: f64,
    /// Mean RTT, s.
    pub latency: f64,
    /// Mean absolute deviation of RTT, s.
    pub jitter: f64,
    /// 1 − answer rate.
    pub miss_rate: f64,
    /// Total missed since `friOpen`.
    pub miss_counter: u32,
    /// Judged measurements in the window.
    pub judged: usize,
}

/// The sliding-window judge.
#[derive(Debug)]
pub struct Judge {
    window: usize,
    entries: VecDeque<Entry>,
    miss_counter: u32,
    answered_in_time: u64,
    answered_late: u64,
    judged_total: u64,
}

impl Judge {
    /// A judge over the last `window` measurements.
    pub fn new(window: usize) -> Judge {
        let window = window.max(1);
        Judge {
            window,
            entries: VecDeque::with_capacity(window + 2),
            miss_counter: 0,
            answered_in_time: 0,
            answered_late: 0,
            judged_total: 0,
        }
    }

    /// Forgets everything (at `friOpen`).
    pub fn reset(&mut self) {
        self.entries.clear();
        self.miss_counter = 0;
    }

    /// Records a measurement sent at `now`; judges the previous one.
    pub fn on_sent(&mut self, now: Duration, seq: u16, info: SentInfo) {
        self.judge_pending();
        if self.entries.len() > self.window {
            self.entries.pop_front();
        }
        self.entries.push_back(Entry {
            seq,
            sent_at: now,
            rtt: None,
            judged: false,
            in_time: false,
            invalid: false,
            claimed: false,
            info,
        });
    }

    /// Marks the newest measurement as made invalid on the wire (corrupted, truncated, wrong
    /// id): a reply to it is [`Match::Invalid`], never answered.
    pub fn mark_newest_invalid(&mut self) {
        if let Some(e) = self.entries.back_mut() {
            e.invalid = true;
        }
    }

    /// Judges the newest measurement now (it will not be answered in time any more: the link
    /// closed or the KRC stopped sending).
    pub fn judge_pending(&mut self) {
        if let Some(last) = self.entries.back_mut()
            && !last.judged
        {
            last.judged = true;
            last.in_time = last.rtt.is_some();
            self.judged_total += 1;
            if !last.in_time {
                self.miss_counter = self.miss_counter.saturating_add(1);
            }
        }
    }

    /// Matches a reply with `refl` received at `now` (module doc: exactly one [`Match`]).
    pub fn on_reply(&mut self, now: Duration, refl: u16) -> Match {
        let found = self.entries.iter().rposition(|e| e.seq == refl);
        if let Some(i) = found {
            let e = &mut self.entries[i];
            if e.invalid && !e.claimed {
                e.claimed = true;
                return Match::Invalid;
            }
            if !e.invalid && e.rtt.is_none() {
                let rtt = now.saturating_sub(e.sent_at);
                e.rtt = Some(rtt);
                if e.judged {
                    self.answered_late += 1;
                } else {
                    self.answered_in_time += 1;
                }
                return Match::Fresh {
                    rtt,
                    late: e.judged,
                    info: e.info,
                };
            }
        }
        // Not a first answer to anything: an unanswered invalid datagram newer than the newest
        // answered measurement is what it answers.
        let newest_answered = self.entries.iter().rposition(|e| e.rtt.is_some());
        let start = newest_answered.map_or(0, |i| i + 1);
        if let Some(e) = self
            .entries
            .range_mut(start..)
            .find(|e| e.invalid && !e.claimed)
        {
            e.claimed = true;
            return Match::Invalid;
        }
        if found.is_some() {
            Match::Duplicate
        } else {
            Match::Unknown
        }
    }

    /// Whether the newest measurement is still waiting for its reply.
    pub fn newest_unanswered(&self) -> bool {
        self.entries.back().is_some_and(|e| e.rtt.is_none())
    }

    /// Replies matched before the next measurement left, since creation.
    pub fn answered_in_time(&self) -> u64 {
        self.answered_in_time
    }

    /// Measurements judged since creation.
    pub fn judged_total(&self) -> u64 {
        self.judged_total
    }

    /// Replies matched after the next measurement left, since creation.
    pub fn answered_late(&self) -> u64 {
        self.answered_late
    }

    /// Statistics over the judged measurements of the window.
    pub fn stats(&self) -> Stats {
        let mut judged = 0usize;
        let mut in_time = 0usize;
        let mut n_rtt = 0usize;
        let mut sum = 0.0;
        for e in self
            .entries
            .iter()
            .filter(|e| e.judged)
            .rev()
            .take(self.window)
        {
            judged += 1;
            in_time += usize::from(e.in_time);
            if let Some(r) = e.rtt {
                n_rtt += 1;
                sum += r.as_secs_f64();
            }
        }
        let latency = if n_rtt > 0 { sum / n_rtt as f64 } else { 0.0 };
        let mut dev = 0.0;
        for e in self
            .entries
            .iter()
            .filter(|e| e.judged)
            .rev()
            .take(self.window)
        {
            if let Some(r) = e.rtt {
                dev += (r.as_secs_f64() - latency).abs();
            }
        }
        let jitter = if n_rtt > 0 { dev / n_rtt as f64 } else { 0.0 };
        let answer_rate = if judged > 0 {
            in_time as f64 / judged as f64
        } else {
            0.0
        };
        Stats {
            answer_rate,
            latency,
            jitter,
            miss_rate: if judged > 0 { 1.0 - answer_rate } else { 0.0 },
            miss_counter: self.miss_counter,
            judged,
        }
    }
}

/// Maps statistics to a quality level for a link of the given period.
pub fn quality_of(stats: &Stats, th: &QualityThresholds, period: Duration) -> QualityLevel {
    if stats.judged < th.min_samples {
        return QualityLevel::Unacceptable;
    }
    let p = period.as_secs_f64();
    let holds = |l: &LevelThresholds| {
        stats.answer_rate >= l.min_answer_rate
            && stats.latency <= l.max_latency_periods * p
            && stats.jitter <= l.max_jitter_periods * p
    };
    if holds(&th.perfect) {
        QualityLevel::Perfect
    } else if holds(&th.ok) {
        QualityLevel::Ok
    } else if holds(&th.bad) {
        QualityLevel::Bad
    } else {
        QualityLevel::Unacceptable
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const INFO: SentInfo = SentInfo {
        state: KrcState::Mon,
        jnt_setpoint: [0.0; 7],
        cart_setpoint: [0.0; 12],
    };
    const P: Duration = Duration::from_millis(1);

    fn run(judge: &mut Judge, n: u16, mut rtt_of: impl FnMut(u16) -> Option<Duration>) {
        for s in 0..n {
            let t = P * u32::from(s);
            judge.on_sent(t, s, INFO);
            if let Some(r) = rtt_of(s) {
                judge.on_reply(t + r, s);
            }
        }
    }

    #[test]
    fn prompt_answers_are_perfect() {
        let mut j = Judge::new(100);
        run(&mut j, 200, |_| Some(Duration::from_micros(50)));
        let s = j.stats();
        assert_eq!(s.judged, 100);
        assert_eq!(s.answer_rate, 1.0);
        assert!((s.latency - 50e-6).abs() < 1e-9);
        assert!(s.jitter < 1e-9);
        assert_eq!(s.miss_counter, 0);
        assert_eq!(
            quality_of(&s, &QualityThresholds::default(), P),
            QualityLevel::Perfect
        );
    }

    #[test]
    fn levels_follow_the_thresholds() {
        let th = QualityThresholds::default();
        // 3 % missing: not PERFECT (0.99) but OK (0.95).
        let mut j = Judge::new(100);
        run(&mut j, 300, |s| {
            (s % 33 != 0).then_some(Duration::from_micros(50))
        });
        assert_eq!(quality_of(&j.stats(), &th, P), QualityLevel::Ok);
        // Latency 0.5 P: OK; 0.8 P: BAD; missing 30 %: UNACCEPTABLE.
        let mut j = Judge::new(100);
        run(&mut j, 300, |_| Some(Duration::from_micros(500)));
        assert_eq!(quality_of(&j.stats(), &th, P), QualityLevel::Ok);
        let mut j = Judge::new(100);
        run(&mut j, 300, |_| Some(Duration::from_micros(800)));
        assert_eq!(quality_of(&j.stats(), &th, P), QualityLevel::Bad);
        let mut j = Judge::new(100);
        run(&mut j, 300, |s| {
            (s % 3 != 0).then_some(Duration::from_micros(50))
        });
        assert_eq!(quality_of(&j.stats(), &th, P), QualityLevel::Unacceptable);
        assert_eq!(j.stats().miss_counter, 100);
    }

    #[test]
    fn late_answers_count_as_missed_but_give_rtt() {
        let mut j = Judge::new(100);
        // Every reply arrives 1.5 periods later: after the next send.
        for s in 0..50u16 {
            let t = P * u32::from(s);
            j.on_sent(t, s, INFO);
            if s >= 2 {
                let m = j.on_reply(t, s - 2 + 1);
                assert!(matches!(m, Match::Fresh { late: true, .. }), "{m:?}");
            }
        }
        let st = j.stats();
        assert_eq!(st.answer_rate, 0.0);
        assert!(st.latency > 0.0);
        assert_eq!(j.answered_late(), 48);
    }

    #[test]
    fn duplicates_and_unknown_refl_are_told_apart() {
        let mut j = Judge::new(100);
        j.on_sent(Duration::ZERO, 7, INFO);
        assert!(matches!(
            j.on_reply(P / 2, 7),
            Match::Fresh { late: false, .. }
        ));
        assert_eq!(j.on_reply(P / 2, 7), Match::Duplicate);
        assert_eq!(j.on_reply(P / 2, 8), Match::Unknown);
    }

    #[test]
    fn replies_to_invalid_datagrams_are_never_answered() {
        let mut j = Judge::new(100);
        j.on_sent(Duration::ZERO, 0, INFO);
        assert!(matches!(j.on_reply(P / 2, 0), Match::Fresh { .. }));
        // Seq 1 corrupted but answered with its own counter; seq 2 truncated and answered with
        // a zeroed reply (refl 0, already answered): both Invalid, never credited.
        j.on_sent(P, 1, INFO);
        j.mark_newest_invalid();
        assert_eq!(j.on_reply(P + P / 2, 1), Match::Invalid);
        j.on_sent(P * 2, 2, INFO);
        j.mark_newest_invalid();
        assert_eq!(j.on_reply(P * 2 + P / 2, 0), Match::Invalid);
        // A second zeroed reply has nothing left to answer: a duplicate of seq 0.
        assert_eq!(j.on_reply(P * 2 + P / 2, 0), Match::Duplicate);
        // The same with seq 0 out of the window: still Invalid first, then Unknown.
        let mut j = Judge::new(4);
        for s in 10..20u16 {
            j.on_sent(P * u32::from(s), s, INFO);
            assert!(matches!(
                j.on_reply(P * u32::from(s), s),
                Match::Fresh { .. }
            ));
        }
        j.on_sent(P * 20, 20, INFO);
        j.mark_newest_invalid();
        assert_eq!(j.on_reply(P * 20, 0), Match::Invalid);
        assert_eq!(j.on_reply(P * 20, 0), Match::Unknown);
        j.judge_pending();
        assert_eq!(j.answered_in_time(), 10);
        assert_eq!(j.judged_total(), 11, "the invalid one is judged, a miss");
    }

    #[test]
    fn too_few_samples_are_unacceptable() {
        let mut j = Judge::new(100);
        run(&mut j, 5, |_| Some(Duration::from_micros(10)));
        assert_eq!(
            quality_of(&j.stats(), &QualityThresholds::default(), P),
            QualityLevel::Unacceptable
        );
    }
}
