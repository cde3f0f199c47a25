//! Wake-up latency at the FRI rate, measured the way cyclictest does it, plus the same over a
//! UDP receive on loopback (the FRI thread's own way of waking up).
//!
//! - `timer`: one thread sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to each
//!   point of a grid with the rate's period and records how late it woke (now − grid point).
//! - `udp`: a sender thread wakes on the same grid and sends a 16-byte datagram holding its
//!   sequence number and its CLOCK_MONOTONIC send time; a receiver thread blocks in `recv`
//!   and records receive time − send time. This is what the FRI thread waits on.
//!
//! Either runs under SCHED_OTHER or SCHED_FIFO, optionally pinned to one CPU. Values go into
//! an hdrhistogram (1 ns to 60 s, 3 significant digits).

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;

use crate::{Error, sys};

/// Scheduling of the measuring threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// The default time-sharing policy (what the daemon gets without `[rt]`).
    Other,
    /// SCHED_FIFO at this priority (what `[rt] sched_fifo_priority` asks for).
    Fifo(u8),
}

impl Policy {
    fn name(self) -> String {
        match self {
            Policy::Other => "SCHED_OTHER".to_string(),
            Policy::Fifo(p) => format!("SCHED_FIFO {p}"),
        }
    }

    fn apply(self) -> Result<(), Error> {
        let rc = match self {
            Policy::Other => 0,
            Policy::Fifo(p) => contactd_realtime::try_fifo_current(p),
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(Error::Measure(format!(
                "{}: {}",
                self.name(),
                std::io::Error::from_raw_os_error(rc)
            )))
        }
    }
}

/// What to measure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plan {
    /// Cycles per second (the FRI rate).
    pub rate_hz: f64,
    /// How long.
    pub duration: Duration,
    /// Scheduling of the measuring threads.
    pub policy: Policy,
    /// Pin the waking thread (timer thread, UDP receiver) to this CPU.
    pub cpu: Option<u32>,
}

impl Plan {
    fn period_ns(&self) -> Result<u64, Error> {
        if !(self.rate_hz.is_finite() && (1.0..=100_000.0).contains(&self.rate_hz)) {
            return Err(Error::Measure(format!(
                "rate {} Hz is outside 1..=100000",
                self.rate_hz
            )));
        }
        Ok((1e9 / self.rate_hz).round() as u64)
    }

    fn prepare_thread(&self, pin: bool) -> Result<(), Error> {
        if let (true, Some(cpu)) = (pin, self.cpu)
            && let Err(r) = contactd_realtime::pin_current(cpu as usize)
        {
            return Err(Error::Measure(format!("pinning to CPU {cpu}: {r}")));
        }
        self.policy.apply()
    }
}

/// How many wake-ups landed in one band of lateness.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Bucket {
    /// Upper bound of the band in percent of the period (`None`: the last band, at least one
    /// whole period late).
    pub below_pct_of_period: Option<f64>,
    /// Upper bound in microseconds.
    pub below_us: Option<f64>,
    /// Wake-ups in the band.
    pub count: u64,
}

/// One measured latency distribution.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Latency {
    /// `timer` or `udp`.
    pub kind: String,
    /// `SCHED_OTHER` or `SCHED_FIFO <priority>`.
    pub policy: String,
    /// The CPU the waking thread was pinned to.
    pub cpu: Option<u32>,
    /// The rate measured at.
    pub rate_hz: f64,
    /// One cycle, the budget, in microseconds.
    pub period_us: f64,
    /// Measured for this long (seconds).
    pub duration_s: f64,
    /// Wake-ups recorded.
    pub samples: u64,
    /// Cycles without a wake-up inside them: wake-ups a whole period or more late, plus grid
    /// points passed over while the thread was not running (FRI answers that would be late).
    pub missed_cycles: u64,
    /// Datagrams sent but never received (udp only; 0 for timer).
    pub lost: u64,
    /// Median latency, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
    /// The histogram in bands of the period: below 1, 5, 10, 25, 50, 100 % and beyond.
    pub histogram: Vec<Bucket>,
}

/// What else the host did while we measured: the measurements include its effect.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Activity {
    /// Seconds from the first measurement's start to the last one's end.
    pub seconds: f64,
    /// Share of all CPUs' time that was busy (user, system, interrupts), %.
    pub busy_pct: f64,
    /// Share stolen by the hypervisor (a VM only), %.
    pub steal_pct: f64,
    /// `/proc/loadavg`'s 1-minute figure at the end.
    pub loadavg_1m: Option<f64>,
}

impl Activity {
    /// From two `/proc/stat` readings.
    pub fn between(
        before: crate::parse::CpuTimes,
        after: crate::parse::CpuTimes,
        seconds: f64,
        loadavg_1m: Option<f64>,
    ) -> Activity {
        let d = |a: u64, b: u64| b.saturating_sub(a) as f64;
        let busy = d(before.busy, after.busy);
        let idle = d(before.idle, after.idle);
        let steal = d(before.steal, after.steal);
        let all = (busy + idle + steal).max(1.0);
        Activity {
            seconds,
            busy_pct: 100.0 * busy / all,
            steal_pct: 100.0 * steal / all,
            loadavg_1m,
        }
    }
}

const BANDS_PCT: [f64; 6] = [1.0, 5.0, 10.0, 25.0, 50.0, 100.0];

fn new_histogram() -> Histogram<u64> {
    // 60 s is beyond any stall we could wait out; 3 digits is 0.1 % resolution.
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("constant, valid bounds")
}

fn summarise(
    kind: &str,
    plan: &Plan,
    period_ns: u64,
    h: &Histogram<u64>,
    missed_cycles: u64,
    lost: u64,
) -> Latency {
    let us = |ns: u64| ns as f64 / 1000.0;
    let mut histogram = Vec::with_capacity(BANDS_PCT.len() + 1);
    let mut below = 0u64;
    for pct in BANDS_PCT {
        let bound = (period_ns as f64 * pct / 100.0) as u64;
        let upto = if bound == 0 {
            0
        } else {
            h.count_between(0, bound - 1)
        };
        histogram.push(Bucket {
            below_pct_of_period: Some(pct),
            below_us: Some(us(bound)),
            count: upto - below,
        });
        below = upto;
    }
    histogram.push(Bucket {
        below_pct_of_period: None,
        below_us: None,
        count: h.len() - below,
    });
    let q = |x: f64| {
        if h.is_empty() {
            0.0
        } else {
            us(h.value_at_quantile(x))
        }
    };
    Latency {
        kind: kind.to_string(),
        policy: plan.policy.name(),
        cpu: plan.cpu,
        rate_hz: plan.rate_hz,
        period_us: us(period_ns),
        duration_s: plan.duration.as_secs_f64(),
        samples: h.len(),
        missed_cycles,
        lost,
        p50_us: q(0.5),
        p99_us: q(0.99),
        p999_us: q(0.999),
        max_us: if h.is_empty() { 0.0 } else { us(h.max()) },
        mean_us: if h.is_empty() { 0.0 } else { h.mean() / 1000.0 },
        histogram,
    }
}

/// The cyclictest-like timer measurement.
pub fn timer(plan: &Plan) -> Result<Latency, Error> {
    let period = plan.period_ns()?;
    let plan = *plan;
    let handle = std::thread::Builder::new()
        .name("doctor-timer".into())
        .spawn(move || -> Result<(Histogram<u64>, u64), Error> {
            plan.prepare_thread(true)?;
            let mut h = new_histogram();
            let mut missed = 0u64;
            let start = sys::monotonic_ns() + period;
            let end = start + plan.duration.as_nanos() as u64;
            let mut next = start;
            while next < end {
                sys::sleep_until_ns(next);
                let now = sys::monotonic_ns();
                let late = now.saturating_sub(next);
                h.saturating_record(late);
                if late >= period {
                    missed += 1;
                }
                next += period;
                // Grid points that passed while we were not running: count, do not replay.
                while next <= now {
                    next += period;
                    missed += 1;
                }
            }
            Ok((h, missed))
        })
        .map_err(|e| Error::Measure(format!("starting the timer thread: {e}")))?;
    let (h, missed) = handle
        .join()
        .map_err(|_| Error::Measure("the timer thread panicked".into()))??;
    Ok(summarise("timer", &plan, period, &h, missed, 0))
}

/// Sequence number that tells the receiver the run is over.
const STOP: u64 = u64::MAX;

/// The UDP-receive-on-loopback measurement.
pub fn udp(plan: &Plan) -> Result<Latency, Error> {
    let period = plan.period_ns()?;
    let plan = *plan;
    let rx = UdpSocket::bind("127.0.0.1:0").map_err(|e| Error::Measure(format!("bind: {e}")))?;
    // The receiver gives up this long after the sender's last datagram was due.
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|e| Error::Measure(format!("SO_RCVTIMEO: {e}")))?;
    let target = rx
        .local_addr()
        .map_err(|e| Error::Measure(format!("local_addr: {e}")))?;
    let tx = UdpSocket::bind("127.0.0.1:0").map_err(|e| Error::Measure(format!("bind: {e}")))?;
    tx.connect(target)
        .map_err(|e| Error::Measure(format!("connect: {e}")))?;
    let sender_done = AtomicBool::new(false);
    std::thread::scope(|s| {
        let receiver = std::thread::Builder::new()
            .name("doctor-udp-rx".into())
            .spawn_scoped(s, || -> Result<(Histogram<u64>, u64, u64), Error> {
                plan.prepare_thread(true)?;
                let mut h = new_histogram();
                let (mut missed, mut received) = (0u64, 0u64);
                let mut buf = [0u8; 64];
                loop {
                    match rx.recv(&mut buf) {
                        Ok(16) => {
                            let now = sys::monotonic_ns();
                            let seq = u64::from_le_bytes(buf[0..8].try_into().unwrap_or_default());
                            let sent =
                                u64::from_le_bytes(buf[8..16].try_into().unwrap_or_default());
                            if seq == STOP {
                                break;
                            }
                            let lat = now.saturating_sub(sent);
                            h.saturating_record(lat);
                            received += 1;
                            if lat >= period {
                                missed += 1;
                            }
                        }
                        Ok(_) => {}
                        Err(_) if sender_done.load(Ordering::Acquire) => break,
                        Err(_) => {}
                    }
                }
                Ok((h, missed, received))
            })
            .map_err(|e| Error::Measure(format!("starting the receiver: {e}")))?;
        let sender = std::thread::Builder::new()
            .name("doctor-udp-tx".into())
            .spawn_scoped(s, || -> Result<u64, Error> {
                // The sender plays the KRC: same policy, never pinned onto the receiver's CPU.
                let r = plan.prepare_thread(false).map(|()| {
                    let start = sys::monotonic_ns() + period;
                    let end = start + plan.duration.as_nanos() as u64;
                    let (mut next, mut seq) = (start, 0u64);
                    let mut msg = [0u8; 16];
                    while next < end {
                        sys::sleep_until_ns(next);
                        msg[0..8].copy_from_slice(&seq.to_le_bytes());
                        msg[8..16].copy_from_slice(&sys::monotonic_ns().to_le_bytes());
                        let _ = tx.send(&msg);
                        seq += 1;
                        next += period;
                        // Like a KRC after a stall: carry on with the grid, no burst to catch up.
                        let now = sys::monotonic_ns();
                        while next <= now {
                            next += period;
                        }
                    }
                    seq
                });
                let mut stop = [0u8; 16];
                stop[0..8].copy_from_slice(&STOP.to_le_bytes());
                for _ in 0..3 {
                    let _ = tx.send(&stop);
                }
                sender_done.store(true, Ordering::Release);
                r
            });
        let sender = match sender {
            Ok(h) => h,
            Err(e) => {
                sender_done.store(true, Ordering::Release);
                let _ = receiver.join();
                return Err(Error::Measure(format!("starting the sender: {e}")));
            }
        };
        let sent = sender
            .join()
            .map_err(|_| Error::Measure("the sender thread panicked".into()))?;
        let received = receiver
            .join()
            .map_err(|_| Error::Measure("the receiver thread panicked".into()))?;
        let sent = sent?;
        let (h, missed, received) = received?;
        let lost = sent.saturating_sub(received);
        Ok(summarise("udp", &plan, period, &h, missed, lost))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_add_up_to_the_samples() {
        let plan = Plan {
            rate_hz: 1000.0,
            duration: Duration::from_secs(1),
            policy: Policy::Other,
            cpu: None,
        };
        let mut h = new_histogram();
        for v in [5_000u64, 20_000, 60_000, 2_000_000, 0] {
            h.record(v).unwrap();
        }
        let l = summarise("timer", &plan, 1_000_000, &h, 1, 0);
        let counts: Vec<u64> = l.histogram.iter().map(|b| b.count).collect();
        assert_eq!(counts, vec![2, 1, 1, 0, 0, 0, 1]);
        assert_eq!(l.samples, 5);
        assert_eq!(l.period_us, 1000.0);
    }

    #[test]
    fn absurd_rates_are_refused() {
        for rate in [0.0, -5.0, f64::NAN, 1e9] {
            let plan = Plan {
                rate_hz: rate,
                duration: Duration::from_millis(10),
                policy: Policy::Other,
                cpu: None,
            };
            assert!(timer(&plan).is_err());
        }
    }
}
