//! Link health: the once-a-second record of how the FRI link is doing, and the early warning
//! before the controller downgrades its quality (`docs/subscriber-protocol.md` §7c).
//!
//! Contract:
//! - [`HealthMonitor`] is sans-IO and clock-free: the telemetry thread feeds it one
//!   [`HealthInput`] per tick (every 100 ms) with the time as a number, and it answers with a
//!   record when one is due: every [`HealthConfig::interval`], and at once when the warning
//!   level rises (a level falls only at a periodic record, so a flapping input cannot make a
//!   record per tick). Tests drive it with scripted inputs.
//! - Controller-reported figures (`msr.intf.stat`: answer rate, latency, jitter, misses) are
//!   judged on every tick; the daemon's own window figures (reply-time percentiles, answer
//!   rate, gaps) once per window, because a percentile of a part-filled window means little.
//! - The warning thresholds are fractions of the KRC's PERFECT limits ([`HealthConfig`]), so on
//!   a controller-reported figure that rises continuously the warning comes before the
//!   downgrade by construction: the figure must pass `warn_fraction × limit` before `limit`.
//!   KUKA's own limits are not public; the defaults are the emulator's
//!   (`contactd_emulator::config::QualityThresholds`).

use std::collections::VecDeque;

use contactd_subscriber::health::{
    ControllerStat, HealthLevel, HealthRepr, HealthTrigger, NONE_CODE, ReplyTimes, Trend, reasons,
};

use crate::telemetry::Percentiles;

/// FRI quality code of PERFECT.
const PERFECT: u8 = 3;

/// Thresholds of the warning (module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HealthConfig {
    /// Periodic record interval, ns.
    pub interval_ns: u64,
    /// The KRC's PERFECT limit on its reported jitter, in periods.
    pub perfect_jitter_periods: f64,
    /// The KRC's PERFECT limit on its reported latency, in periods.
    pub perfect_latency_periods: f64,
    /// Warn at this fraction of a PERFECT limit.
    pub warn_fraction: f64,
    /// Warn when the daemon's reply p99 exceeds this fraction of the period.
    pub reply_p99_fraction: f64,
    /// Warn when the controller reports an answer rate below this.
    pub warn_answer_rate: f64,
    /// `jitter_rising` when the jitter trend reaches the PERFECT limit within this many s...
    pub eta_horizon_s: f64,
    /// ... and the jitter is already at this fraction of the limit (noise floor).
    pub rising_floor_fraction: f64,
    /// Periodic records the trends span.
    pub trend_points: usize,
}

impl Default for HealthConfig {
    fn default() -> Self {
        HealthConfig {
            interval_ns: 1_000_000_000,
            perfect_jitter_periods: 0.1,
            perfect_latency_periods: 0.3,
            warn_fraction: 0.5,
            reply_p99_fraction: 0.5,
            warn_answer_rate: 0.995,
            eta_horizon_s: 10.0,
            rising_floor_fraction: 0.25,
            trend_points: 5,
        }
    }
}

/// What the telemetry thread reads for one tick. Counters are cumulative since start.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HealthInput {
    /// `CLOCK_REALTIME`, ns (copied into the record).
    pub realtime_ns: u64,
    /// Fresh measurements accepted.
    pub accepted: u64,
    /// Replies sent.
    pub replied: u64,
    /// Measurements missing inside sequence gaps.
    pub missing: u64,
    /// A controller is sending.
    pub connected: bool,
    /// FRI state code of the newest measurement ([`NONE_CODE`] = none).
    pub fri_state: u8,
    /// FRI quality code of the newest measurement ([`NONE_CODE`] = none).
    pub fri_quality: u8,
    /// `desiredMsrSampleTime`, s (0 = unknown).
    pub period_s: f32,
    /// The controller's timestamp of the newest measurement, s.
    pub fri_timestamp: f32,
    /// The controller's `intf.stat`.
    pub controller: ControllerStat,
    /// Reply times since the last record (the caller resets its window histogram whenever
    /// [`HealthMonitor::tick`] returns a record).
    pub reply: Percentiles,
}

#[derive(Clone, Copy, Debug)]
struct Point {
    t_s: f64,
    reply_p99: f64,
    jitter: f64,
    latency: f64,
    answer_rate: f64,
}

/// The sans-IO health state (module doc).
#[derive(Debug)]
pub struct HealthMonitor {
    cfg: HealthConfig,
    seq: u64,
    last_ns: Option<u64>,
    base: (u64, u64, u64),
    level: HealthLevel,
    window_reasons: u32,
    ever_connected: bool,
    history: VecDeque<Point>,
}

/// Least-squares slope of `y` over `x` (NaN with fewer than two points or no spread).
fn slope(points: &VecDeque<Point>, y: impl Fn(&Point) -> f64) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return f64::NAN;
    }
    let mx = points.iter().map(|p| p.t_s).sum::<f64>() / n;
    let my = points.iter().map(&y).sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for p in points {
        sxy += (p.t_s - mx) * (y(p) - my);
        sxx += (p.t_s - mx) * (p.t_s - mx);
    }
    if sxx > 0.0 { sxy / sxx } else { f64::NAN }
}

fn sat_u32(v: u64) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

impl HealthMonitor {
    /// A monitor with these thresholds.
    pub fn new(cfg: HealthConfig) -> HealthMonitor {
        HealthMonitor {
            cfg,
            seq: 0,
            last_ns: None,
            base: (0, 0, 0),
            level: HealthLevel::Ok,
            window_reasons: 0,
            ever_connected: false,
            history: VecDeque::with_capacity(cfg.trend_points.max(2) + 1),
        }
    }

    /// One tick at monotonic time `now_ns`: a record when one is due (module doc), else `None`.
    /// The first tick only sets the window's start.
    pub fn tick(&mut self, now_ns: u64, inp: &HealthInput) -> Option<HealthRepr> {
        self.ever_connected |= inp.connected;
        let Some(last) = self.last_ns else {
            self.last_ns = Some(now_ns);
            self.base = (inp.accepted, inp.replied, inp.missing);
            return None;
        };
        let elapsed_ns = now_ns.saturating_sub(last);
        let periodic = elapsed_ns >= self.cfg.interval_ns;
        let accepted = inp.accepted.saturating_sub(self.base.0);
        let replied = inp.replied.saturating_sub(self.base.1);
        let missing = inp.missing.saturating_sub(self.base.2);
        let period = f64::from(inp.period_s);
        if periodic {
            self.window_reasons = self.window_reasons(inp, accepted, replied, missing, period);
        }
        let t_s = now_ns as f64 * 1e-9;
        let c = &inp.controller;
        let point = Point {
            t_s,
            reply_p99: inp.reply.p99 as f64,
            jitter: f64::from(c.jitter_s),
            latency: f64::from(c.latency_s),
            answer_rate: f64::from(c.answer_rate),
        };
        if periodic {
            self.history.push_back(point);
            while self.history.len() > self.cfg.trend_points.max(2) {
                self.history.pop_front();
            }
        }
        let trend = self.trend(period, point.jitter);
        let reasons = self.window_reasons | self.controller_reasons(inp, period, &trend);
        let level = self.level_of(reasons);
        let rose = level > self.level;
        if !(periodic || rose) {
            return None;
        }
        self.level = level;
        self.last_ns = Some(now_ns);
        self.base = (inp.accepted, inp.replied, inp.missing);
        self.seq += 1;
        Some(HealthRepr {
            seq: self.seq,
            realtime_ns: inp.realtime_ns,
            window_s: (elapsed_ns as f64 * 1e-9) as f32,
            level,
            trigger: if periodic {
                HealthTrigger::Periodic
            } else {
                HealthTrigger::LevelRose
            },
            fri_state: inp.fri_state,
            fri_quality: inp.fri_quality,
            reasons,
            period_s: inp.period_s,
            fri_timestamp: inp.fri_timestamp,
            accepted: sat_u32(accepted),
            replied: sat_u32(replied),
            missing: sat_u32(missing),
            answer_rate: if accepted > 0 {
                (replied as f64 / accepted as f64) as f32
            } else {
                f32::NAN
            },
            reply_ns: ReplyTimes {
                p50: sat_u32(inp.reply.p50),
                p99: sat_u32(inp.reply.p99),
                p999: sat_u32(inp.reply.p999),
                max: sat_u32(inp.reply.max),
            },
            controller: inp.controller,
            trend,
        })
    }

    /// Reasons from the daemon's own figures over a full window.
    fn window_reasons(
        &self,
        inp: &HealthInput,
        accepted: u64,
        replied: u64,
        missing: u64,
        period: f64,
    ) -> u32 {
        let mut r = 0;
        if accepted == 0 || !inp.connected {
            r |= reasons::NO_CONTROLLER;
        }
        if replied < accepted {
            r |= reasons::ANSWER_RATE_LOW;
        }
        if missing > 0 {
            r |= reasons::MEASUREMENTS_MISSING;
        }
        if period > 0.0 && inp.reply.count > 0 {
            let limit_ns = self.cfg.reply_p99_fraction * period * 1e9;
            if inp.reply.p99 as f64 > limit_ns {
                r |= reasons::REPLY_TIME_HIGH;
            }
        }
        r
    }

    /// Reasons from the controller's own figures (every tick).
    fn controller_reasons(&self, inp: &HealthInput, period: f64, trend: &Trend) -> u32 {
        let mut r = 0;
        let live = inp.connected && inp.fri_quality != NONE_CODE;
        if !live {
            return r;
        }
        if inp.fri_quality < PERFECT {
            r |= reasons::QUALITY_DROPPED;
        }
        let c = &inp.controller;
        if f64::from(c.answer_rate) < self.cfg.warn_answer_rate {
            r |= reasons::ANSWER_RATE_LOW;
        }
        if period > 0.0 {
            let jitter_limit = self.cfg.perfect_jitter_periods * period;
            let latency_limit = self.cfg.perfect_latency_periods * period;
            let jitter = f64::from(c.jitter_s);
            if jitter >= self.cfg.warn_fraction * jitter_limit {
                r |= reasons::JITTER_HIGH;
            }
            if f64::from(c.latency_s) >= self.cfg.warn_fraction * latency_limit {
                r |= reasons::LATENCY_HIGH;
            }
            let eta = f64::from(trend.jitter_eta_s);
            if eta.is_finite()
                && eta <= self.cfg.eta_horizon_s
                && jitter >= self.cfg.rising_floor_fraction * jitter_limit
            {
                r |= reasons::JITTER_RISING;
            }
        }
        r
    }

    fn level_of(&self, r: u32) -> HealthLevel {
        let lost = r & reasons::NO_CONTROLLER != 0 && self.ever_connected;
        if r & reasons::QUALITY_DROPPED != 0 || lost {
            HealthLevel::Degraded
        } else if r & !reasons::NO_CONTROLLER != 0 {
            HealthLevel::Warning
        } else {
            HealthLevel::Ok
        }
    }

    fn trend(&self, period: f64, jitter_now: f64) -> Trend {
        let h = &self.history;
        let span = match (h.front(), h.back()) {
            (Some(a), Some(b)) if h.len() >= 2 => b.t_s - a.t_s,
            _ => 0.0,
        };
        let js = slope(h, |p| p.jitter);
        let limit = self.cfg.perfect_jitter_periods * period;
        let eta = if period > 0.0 && js > 0.0 {
            ((limit - jitter_now) / js).max(0.0)
        } else {
            f64::NAN
        };
        Trend {
            window_s: span as f32,
            reply_p99_ns_per_s: slope(h, |p| p.reply_p99) as f32,
            jitter_s_per_s: js as f32,
            latency_s_per_s: slope(h, |p| p.latency) as f32,
            answer_rate_per_s: slope(h, |p| p.answer_rate) as f32,
            jitter_eta_s: eta as f32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const TICK: u64 = 50 * MS;

    /// A healthy 10 ms link: 5 measurements per 50 ms tick, all answered, PERFECT.
    fn healthy(k: u64) -> HealthInput {
        HealthInput {
            realtime_ns: k * TICK,
            accepted: 5 * k,
            replied: 5 * k,
            connected: true,
            fri_state: 2,
            fri_quality: PERFECT,
            period_s: 0.01,
            fri_timestamp: (k as f32) * 0.05,
            controller: ControllerStat {
                answer_rate: 1.0,
                latency_s: 0.0002,
                jitter_s: 0.00005,
                ..ControllerStat::default()
            },
            reply: Percentiles {
                count: 100,
                p50: 20_000,
                p99: 50_000,
                p999: 60_000,
                max: 70_000,
            },
            ..HealthInput::default()
        }
    }

    #[test]
    fn once_a_second_when_healthy_with_window_figures() {
        let mut m = HealthMonitor::new(HealthConfig::default());
        let mut out = Vec::new();
        for k in 0..=60 {
            out.extend(m.tick(k * TICK, &healthy(k)));
        }
        assert_eq!(out.len(), 3, "{out:?}");
        for (i, h) in out.iter().enumerate() {
            assert_eq!(h.seq, i as u64 + 1);
            assert_eq!(h.level, HealthLevel::Ok, "{h}");
            assert_eq!(h.reasons, 0, "{h}");
            assert_eq!(h.trigger, HealthTrigger::Periodic);
            assert_eq!((h.accepted, h.replied), (100, 100));
            assert_eq!(h.answer_rate, 1.0);
            assert!((h.window_s - 1.0).abs() < 1e-6);
        }
        // Trends from the second record on; a flat jitter never reaches the limit.
        assert!(out[0].trend.jitter_s_per_s.is_nan());
        assert!(out[2].trend.jitter_s_per_s.abs() < 1e-9);
        assert!(out[2].trend.jitter_eta_s.is_nan());
    }

    /// The proof in miniature: a jitter rising continuously warns (at once, not at the next
    /// periodic record) while the quality is still PERFECT, before a controller that drops the
    /// quality at its PERFECT limit does.
    #[test]
    fn rising_jitter_warns_before_the_perfect_limit() {
        let cfg = HealthConfig::default();
        let limit = cfg.perfect_jitter_periods * 0.01;
        let mut m = HealthMonitor::new(cfg);
        let mut first_warning = None;
        let mut first_degraded = None;
        for k in 0..400u64 {
            let mut inp = healthy(k);
            // 0 → 2× the limit over 20 s.
            let jitter = limit * 2.0 * (k as f64 / 400.0);
            inp.controller.jitter_s = jitter as f32;
            if jitter > limit {
                inp.fri_quality = 2;
            }
            if let Some(h) = m.tick(k * TICK, &inp) {
                if h.level == HealthLevel::Warning && first_warning.is_none() {
                    first_warning = Some((k, h));
                }
                if h.level == HealthLevel::Degraded && first_degraded.is_none() {
                    first_degraded = Some((k, h));
                }
            }
        }
        let (kw, w) = first_warning.expect("a warning");
        let (kd, d) = first_degraded.expect("degraded");
        assert!(kw < kd, "warning at tick {kw}, degraded at {kd}");
        assert_eq!(w.fri_quality, PERFECT, "{w}");
        assert!(
            w.has(reasons::JITTER_HIGH) || w.has(reasons::JITTER_RISING),
            "{w}"
        );
        // Reached at half the limit, not at the next second.
        assert!(f64::from(w.controller.jitter_s) < 0.55 * limit, "{w}");
        assert!(d.has(reasons::QUALITY_DROPPED), "{d}");
        assert_eq!(d.trigger, HealthTrigger::LevelRose);
    }

    #[test]
    fn rising_trend_names_the_time_to_the_limit() {
        let cfg = HealthConfig::default();
        let limit = cfg.perfect_jitter_periods * 0.01;
        let mut m = HealthMonitor::new(cfg);
        let mut last = None;
        // 25 % → 45 % of the limit over 3 s: rising, not yet high.
        for k in 0..=60u64 {
            let mut inp = healthy(k);
            inp.controller.jitter_s = (limit * (0.25 + 0.20 * k as f64 / 60.0)) as f32;
            if let Some(h) = m.tick(k * TICK, &inp) {
                last = Some(h);
            }
        }
        let h = last.unwrap();
        assert!(
            h.has(reasons::JITTER_RISING) && !h.has(reasons::JITTER_HIGH),
            "{h}"
        );
        // 55 % of the limit to go at 6.7 % of it per second: 8.25 s.
        assert!((h.trend.jitter_eta_s - 8.25).abs() < 0.3, "{h}");
        assert!((h.trend.window_s - 2.0).abs() < 1e-3, "{h}");
    }

    #[test]
    fn window_reasons_reply_time_gaps_answer_rate_and_silence() {
        let mut m = HealthMonitor::new(HealthConfig::default());
        let mut out = Vec::new();
        for k in 0..=20 {
            let mut inp = healthy(k);
            inp.reply.p99 = 6 * MS; // 60 % of a 10 ms period
            inp.missing = k / 10;
            inp.replied = inp.accepted.saturating_sub(k / 5);
            out.extend(m.tick(k * TICK, &inp));
        }
        let h = out.last().unwrap();
        assert!(h.has(reasons::REPLY_TIME_HIGH), "{h}");
        assert!(h.has(reasons::MEASUREMENTS_MISSING), "{h}");
        assert!(h.has(reasons::ANSWER_RATE_LOW), "{h}");
        assert_eq!(h.level, HealthLevel::Warning);
        // The controller goes silent: degraded (it was connected).
        let mut inp = healthy(20);
        inp.connected = false;
        let mut degraded = None;
        for k in 21..=45 {
            inp.realtime_ns = k * TICK;
            if let Some(h) = m.tick(k * TICK, &inp) {
                degraded = Some(h);
            }
        }
        let d = degraded.unwrap();
        assert!(d.has(reasons::NO_CONTROLLER), "{d}");
        assert_eq!(d.level, HealthLevel::Degraded);
        // Never connected: no controller is not a degradation.
        let mut m = HealthMonitor::new(HealthConfig::default());
        let idle = HealthInput::default();
        let mut out = Vec::new();
        for k in 0..=20 {
            out.extend(m.tick(k * TICK, &idle));
        }
        assert_eq!(out[0].level, HealthLevel::Ok);
        assert!(out[0].has(reasons::NO_CONTROLLER));
        assert!(out[0].answer_rate.is_nan());
    }

    #[test]
    fn level_falls_only_at_periodic_records() {
        let mut m = HealthMonitor::new(HealthConfig::default());
        let mut out = Vec::new();
        for k in 0..=40u64 {
            let mut inp = healthy(k);
            // Flapping every tick between 0 and 60 % of the limit.
            if k % 2 == 1 {
                inp.controller.jitter_s = 0.0006;
            }
            out.extend(m.tick(k * TICK, &inp));
        }
        // At most a periodic record and one rise per second, not a record per flap.
        assert!(out.len() <= 5, "{}", out.len());
        assert_eq!(out[0].trigger, HealthTrigger::LevelRose);
    }
}
