//! The replay source: which recorded sample goes into datagram k (k = 0 at `friOpen`).
//!
//! # Resampling
//! * **Exact** when the run's rate (`meta.rate_hz`, else 1 / median Δt) equals 1/T within a
//!   relative 1e-6: datagram k carries recorded sample k unchanged (f64 → f32 on the wire only),
//!   whatever jitter the recorded time stamps have.
//! * **Resampled** otherwise: datagram k stands for run time τ = k·T after the first sample. The
//!   wrench and the joints are interpolated linearly between the two neighbouring samples; the
//!   phase label and the pose frame are taken from the *nearest* sample (labels are categories,
//!   and a lerp of two rotations is not a rotation).
//! * After the last sample: `hold` repeats it with truth label 0 ("no truth"); `loop` starts over
//!   (run time jumps back to 0).
//!
//! The run time reported (`$FRI_TO_REA[8]`) is the recorded time of the sample relative to the
//! first one (exact), or τ (resampled).

use core::time::Duration;

use contactd_recording::Run;

use crate::config::AtEnd;
use crate::error::EmulatorError;

/// One replayed instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Run time, s since the first sample.
    pub run_time: f64,
    /// Wrench, natural order Fx Fy Fz Tx Ty Tz.
    pub wrench: [f64; 6],
    /// Ground-truth label (1..=N), 0 = none.
    pub label: u8,
    /// Flange frame if the run has poses.
    pub pose: Option<[f64; 12]>,
    /// Joints if the run has them.
    pub joints: Option<[f64; 7]>,
    /// The run's last sample has been reached (this one or earlier).
    pub at_end: bool,
}

/// A run prepared for replay at period T.
#[derive(Debug, Clone)]
pub struct Replay {
    run: Run,
    exact: bool,
    period_s: f64,
    at_end: AtEnd,
    span: f64,
    step: f64,
    cursor: usize,
}

impl Replay {
    /// Checks the run (non-empty, finite, time non-decreasing, field lengths equal) and decides
    /// between exact replay and resampling.
    ///
    /// # Errors
    /// [`EmulatorError::Run`] naming the field and sample index.
    pub fn new(run: Run, period: Duration, at_end: AtEnd) -> Result<Replay, EmulatorError> {
        let bad = |reason: String| EmulatorError::Run {
            name: run.meta.name.clone(),
            reason,
        };
        let n = run.t.len();
        if n == 0 {
            return Err(bad("no samples".to_owned()));
        }
        if run.wrench.len() != n {
            return Err(bad(format!(
                "wrench has {} samples, t has {n}",
                run.wrench.len()
            )));
        }
        for (name, len) in [
            ("phase", run.phase.as_ref().map(Vec::len)),
            ("pose", run.pose.as_ref().map(Vec::len)),
            ("joints", run.joints.as_ref().map(Vec::len)),
        ] {
            if let Some(len) = len
                && len != n
            {
                return Err(bad(format!("{name} has {len} samples, t has {n}")));
            }
        }
        for i in 0..n {
            if !run.t[i].is_finite() || (i > 0 && run.t[i] < run.t[i - 1]) {
                return Err(bad(format!(
                    "t[{i}] = {} is not finite or goes backwards",
                    run.t[i]
                )));
            }
            if let Some(k) = run.wrench[i].iter().position(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "wrench[{i}][{k}] = {} is not finite",
                    run.wrench[i][k]
                )));
            }
        }
        let span = run.t[n - 1] - run.t[0];
        let step = if n > 1 { span / (n - 1) as f64 } else { 0.0 };
        let rate = run
            .meta
            .rate_hz
            .filter(|r| r.is_finite() && *r > 0.0)
            .or_else(|| {
                let mut dts: Vec<f64> = run.t.windows(2).map(|w| w[1] - w[0]).collect();
                dts.sort_by(f64::total_cmp);
                dts.get(dts.len() / 2)
                    .filter(|d| **d > 0.0)
                    .map(|d| 1.0 / d)
            });
        let period_s = period.as_secs_f64();
        let exact = match rate {
            Some(r) => (r * period_s - 1.0).abs() <= 1e-6,
            None => true, // A single sample: nothing to resample.
        };
        Ok(Replay {
            run,
            exact,
            period_s,
            at_end,
            span,
            step,
            cursor: 0,
        })
    }

    /// Each datagram carries the next recorded sample exactly.
    pub fn is_exact(&self) -> bool {
        self.exact
    }

    /// The run being replayed.
    pub fn run(&self) -> &Run {
        &self.run
    }

    /// Datagrams until the run's last sample has been sent once.
    pub fn datagrams_per_pass(&self) -> u64 {
        if self.exact {
            self.run.t.len() as u64
        } else {
            (self.span / self.period_s).floor() as u64 + 1
        }
    }

    /// The sample for datagram `k` (k = 0 at `friOpen`).
    pub fn sample(&mut self, k: u64) -> Sample {
        let n = self.run.t.len();
        if self.exact {
            let (i, past) = match self.at_end {
                AtEnd::Hold => ((k.min(n as u64 - 1)) as usize, k >= n as u64),
                AtEnd::Loop => ((k % n as u64) as usize, false),
            };
            let mut s = self.at_index(i);
            s.at_end = k + 1 >= n as u64;
            if past {
                s.label = 0;
            }
            return s;
        }
        let tau_raw = k as f64 * self.period_s;
        let passed = tau_raw >= self.span;
        let (tau, past) = match self.at_end {
            AtEnd::Hold => (
                tau_raw.min(self.span),
                tau_raw > self.span + 0.5 * self.period_s,
            ),
            AtEnd::Loop => {
                let cycle = self.span + self.step;
                if cycle > 0.0 {
                    (tau_raw % cycle, false)
                } else {
                    (0.0, false)
                }
            }
        };
        let mut s = self.interpolate(tau);
        s.at_end = passed;
        if past {
            s.label = 0;
        }
        s
    }

    fn at_index(&self, i: usize) -> Sample {
        let r = &self.run;
        Sample {
            run_time: r.t[i] - r.t[0],
            wrench: r.wrench[i],
            label: r.phase.as_ref().map_or(0, |p| p[i]),
            pose: r.pose.as_ref().map(|p| p[i]),
            joints: r.joints.as_ref().map(|j| j[i]),
            at_end: false,
        }
    }

    fn interpolate(&mut self, tau: f64) -> Sample {
        let r = &self.run;
        let n = r.t.len();
        let target = r.t[0] + tau;
        if self.cursor >= n || r.t[self.cursor] > target {
            self.cursor = 0;
        }
        while self.cursor + 1 < n && r.t[self.cursor + 1] <= target {
            self.cursor += 1;
        }
        let i = self.cursor;
        if i + 1 >= n {
            let mut s = self.at_index(n - 1);
            s.run_time = tau;
            return s;
        }
        let (ta, tb) = (r.t[i], r.t[i + 1]);
        let w = if tb > ta {
            ((target - ta) / (tb - ta)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let nearest = if w < 0.5 { i } else { i + 1 };
        let lerp = |a: f64, b: f64| a + w * (b - a);
        let mut wrench = [0.0; 6];
        for (k, v) in wrench.iter_mut().enumerate() {
            *v = lerp(r.wrench[i][k], r.wrench[i + 1][k]);
        }
        let joints = r.joints.as_ref().map(|j| {
            let mut q = [0.0; 7];
            for (k, v) in q.iter_mut().enumerate() {
                *v = lerp(j[i][k], j[i + 1][k]);
            }
            q
        });
        Sample {
            run_time: tau,
            wrench,
            label: r.phase.as_ref().map_or(0, |p| p[nearest]),
            pose: r.pose.as_ref().map(|p| p[nearest]),
            joints,
            at_end: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(n: usize, rate: f64) -> Run {
        let mut r = Run::default();
        r.meta.name = "test".to_owned();
        r.meta.rate_hz = Some(rate);
        for i in 0..n {
            r.t.push(i as f64 / rate);
            r.wrench.push([i as f64, 0.0, -(i as f64), 0.1, 0.2, 0.3]);
        }
        r.phase = Some((0..n).map(|i| 1 + (i * 5 / n) as u8).collect());
        r
    }

    #[test]
    fn same_rate_replays_samples_exactly() {
        let mut rp = Replay::new(run(50, 100.0), Duration::from_millis(10), AtEnd::Hold).unwrap();
        assert!(rp.is_exact());
        for k in 0..50 {
            let s = rp.sample(k);
            assert_eq!(s.wrench, rp.run().wrench[k as usize]);
            assert_eq!(s.label, rp.run().phase.as_ref().unwrap()[k as usize]);
            assert_eq!(s.at_end, k == 49);
        }
        let s = rp.sample(60);
        assert_eq!(s.wrench, rp.run().wrench[49]);
        assert_eq!(s.label, 0);
    }

    #[test]
    fn other_rate_interpolates_wrench_and_takes_nearest_label() {
        // 100 Hz run, 1 ms period: ten datagrams per sample.
        let mut rp = Replay::new(run(20, 100.0), Duration::from_millis(1), AtEnd::Hold).unwrap();
        assert!(!rp.is_exact());
        let s = rp.sample(25); // τ = 25 ms: halfway between samples 2 and 3.
        assert!((s.wrench[0] - 2.5).abs() < 1e-9, "{s:?}");
        assert!((s.run_time - 0.025).abs() < 1e-12);
        let s = rp.sample(24);
        assert_eq!(s.label, rp.run().phase.as_ref().unwrap()[2]);
        assert_eq!(rp.datagrams_per_pass(), 191);
        assert!(!rp.sample(189).at_end && rp.sample(190).at_end);
        assert_eq!(rp.sample(400).label, 0);
    }

    #[test]
    fn loop_starts_over() {
        let mut rp = Replay::new(run(10, 100.0), Duration::from_millis(10), AtEnd::Loop).unwrap();
        assert_eq!(rp.sample(13).wrench, rp.run().wrench[3]);
        let mut rp = Replay::new(run(10, 100.0), Duration::from_millis(5), AtEnd::Loop).unwrap();
        // Cycle = 10 samples × 10 ms = 100 ms = 20 datagrams.
        let (a, b) = (rp.sample(22).wrench, rp.sample(2).wrench);
        assert!(
            a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn bad_runs_are_refused_with_the_index() {
        let mut r = run(5, 100.0);
        r.wrench[3][2] = f64::NAN;
        let e = Replay::new(r, Duration::from_millis(10), AtEnd::Hold).unwrap_err();
        assert!(e.to_string().contains("wrench[3][2]"), "{e}");
        let mut r = run(5, 100.0);
        r.t[2] = 0.0;
        assert!(Replay::new(r, Duration::from_millis(10), AtEnd::Hold).is_err());
        assert!(Replay::new(Run::default(), Duration::from_millis(10), AtEnd::Hold).is_err());
    }
}
