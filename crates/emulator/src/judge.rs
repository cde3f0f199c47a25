//! How the KRC judges the remote: each command is matched to the measurement it answers by
//! `reflSeqCount`; answer rate, latency, jitter and misses are computed over the last `window`
//! (100) judged measurements and mapped to a [`QualityLevel`].
//!
//! # Definitions (ours; KUKA's are not public)
//! * A measurement is **judged** once the next measurement is sent. It was **answered in time**
//!   if a reply reflecting its `sendSeqCount` arrived before that moment.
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
            info,
        });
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

    /// Matches a reply with `refl` received at `now`.
    pub fn on_reply(&mut self, now: Duration, refl: u16) -> Match {
        let Some(e) = self.entries.iter_mut().rev().find(|e| e.seq == refl) else {
            return Match::Unknown;
        };
        if e.rtt.is_some() {
            return Match::Duplicate;
        }
        let rtt = now.saturating_sub(e.sent_at);
        e.rtt = Some(rtt);
        if e.judged {
            self.answered_late += 1;
        } else {
            self.answered_in_time += 1;
        }
        Match::Fresh {
            rtt,
            late: e.judged,
            info: e.info,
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
    fn too_few_samples_are_unacceptable() {
        let mut j = Judge::new(100);
        run(&mut j, 5, |_| Some(Duration::from_micros(10)));
        assert_eq!(
            quality_of(&j.stats(), &QualityThresholds::default(), P),
            QualityLevel::Unacceptable
        );
    }
}
