//! Feature pre-processing shared by training and the online path: an optional causal tare and
//! per-channel standardisation.
//!
//! The tare subtracts the mean wrench of the first `tare_s` seconds of a run. Online, the
//! classifier cannot wait for the window to end, so during the window it subtracts the running
//! mean of the samples seen so far and then freezes it. Training applies exactly the same
//! procedure ([`Tare`] is used by both), so the features the mixtures were fitted on are the
//! features the daemon computes. With `tare_s = 0` (the default; the bundled runs are already
//! tared) it does nothing.

use crate::DIM;
use contactd_recording::Run;
use serde::{Deserialize, Serialize};

/// Scaling stored in the model: `x' = (w − tare − mean) / std` per channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scaling {
    /// Tare window in s (0 = no tare).
    pub tare_s: f64,
    /// Per-channel mean of the (tared) training features.
    pub mean: [f64; DIM],
    /// Per-channel standard deviation of the (tared) training features (finite, > 0).
    pub std: [f64; DIM],
}

impl Scaling {
    /// The identity scaling (no tare, mean 0, std 1).
    pub fn identity() -> Scaling {
        Scaling {
            tare_s: 0.0,
            mean: [0.0; DIM],
            std: [1.0; DIM],
        }
    }

    /// Mean and standard deviation of `xs` (floored at 1e-9 relative to the mean's size, and 1
    /// for a constant channel), keeping `tare_s`.
    pub fn fit(tare_s: f64, xs: &[[f64; DIM]]) -> Scaling {
        let n = xs.len().max(1) as f64;
        let mut mean = [0.0; DIM];
        for x in xs {
            for d in 0..DIM {
                mean[d] += x[d];
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = [0.0; DIM];
        for x in xs {
            for d in 0..DIM {
                var[d] += (x[d] - mean[d]).powi(2);
            }
        }
        let mut std = [1.0; DIM];
        for d in 0..DIM {
            let s = (var[d] / n).sqrt();
            std[d] = if s.is_finite() && s > 1e-9 * (1.0 + mean[d].abs()) {
                s
            } else {
                1.0
            };
        }
        Scaling { tare_s, mean, std }
    }

    /// Standardises one (tared) sample in place.
    #[inline]
    pub fn apply(&self, x: &mut [f64; DIM]) {
        for d in 0..DIM {
            x[d] = (x[d] - self.mean[d]) / self.std[d];
        }
    }

    /// Checks that every value is finite, `std > 0` and `tare_s ≥ 0`: `(field, problem)`.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(self.tare_s.is_finite() && self.tare_s >= 0.0) {
            return Err((
                "scaling.tare_s".into(),
                format!("{} is not a finite number ≥ 0", self.tare_s),
            ));
        }
        for d in 0..DIM {
            if !self.mean[d].is_finite() {
                return Err((
                    format!("scaling.mean[{d}]"),
                    format!("{} is not finite", self.mean[d]),
                ));
            }
            if !(self.std[d].is_finite() && self.std[d] > 0.0) {
                return Err((
                    format!("scaling.std[{d}]"),
                    format!("{} is not finite and > 0", self.std[d]),
                ));
            }
        }
        Ok(())
    }
}

/// Causal tare: the running mean over the first `window` finite samples, then frozen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tare {
    window: usize,
    count: usize,
    sum: [f64; DIM],
    offset: [f64; DIM],
}

impl Tare {
    /// A tare over `tare_s` seconds at `rate_hz` (0 → none).
    pub fn new(tare_s: f64, rate_hz: f64) -> Tare {
        let w = tare_s * rate_hz;
        let window = if w.is_finite() && w > 0.0 {
            w.round().max(1.0) as usize
        } else {
            0
        };
        Tare {
            window,
            count: 0,
            sum: [0.0; DIM],
            offset: [0.0; DIM],
        }
    }

    /// Forgets the window (a new run starts).
    pub fn reset(&mut self) {
        self.count = 0;
        self.sum = [0.0; DIM];
        self.offset = [0.0; DIM];
    }

    /// Updates with a finite sample and subtracts the current offset from it.
    #[inline]
    pub fn apply(&mut self, x: &mut [f64; DIM]) {
        if self.window == 0 {
            return;
        }
        if self.count < self.window {
            self.count += 1;
            let inv = 1.0 / self.count as f64;
            for d in 0..DIM {
                self.sum[d] += x[d];
                self.offset[d] = self.sum[d] * inv;
            }
        }
        for d in 0..DIM {
            x[d] -= self.offset[d];
        }
    }
}

/// True when all six values are finite.
#[inline]
pub fn is_finite(w: &[f64; DIM]) -> bool {
    w.iter().all(|v| v.is_finite())
}

/// Tared (not standardised) features of a run, with the index of each kept sample; samples with
/// a non-finite wrench are dropped, as the online classifier would not use them either.
pub fn tared(run: &Run, tare_s: f64, rate_hz: f64) -> Vec<(usize, [f64; DIM])> {
    let mut tare = Tare::new(tare_s, rate_hz);
    let mut out = Vec::with_capacity(run.wrench.len());
    for (i, w) in run.wrench.iter().enumerate() {
        if !is_finite(w) {
            continue;
        }
        let mut x = *w;
        tare.apply(&mut x);
        out.push((i, x));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tare_is_causal_running_mean_then_frozen() {
        let mut t = Tare::new(0.03, 100.0); // 3 samples
        let mut a = [1.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut a);
        assert_eq!(a[0], 0.0);
        let mut b = [3.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut b);
        assert_eq!(b[0], 1.0); // offset = mean(1, 3) = 2
        let mut c = [5.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut c);
        assert_eq!(c[0], 2.0); // offset = 3
        let mut d = [100.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut d);
        assert_eq!(d[0], 97.0); // frozen at 3
        assert_eq!(d[1], 0.0);
        let mut none = Tare::new(0.0, 100.0);
        let mut e = [7.0; DIM];
        none.apply(&mut e);
        assert_eq!(e, [7.0; DIM]);
    }

    #[test]
    fn scaling_standardises_and_checks() {
        let xs: Vec<[f64; DIM]> = (0..10)
            .map(|i| [i as f64, 5.0, -(i as f64), 0.0, 1.0, 2.0 * i as f64])
            .collect();
        let s = Scaling::fit(0.0, &xs);
        assert!((s.mean[0] - 4.5).abs() < 1e-12);
        assert_eq!(s.std[1], 1.0); // constant channel
        let mut x = xs[0];
        s.apply(&mut x);
        assert!(x.iter().all(|v| v.is_finite()));
        assert!(s.check().is_ok());
        let mut bad = s.clone();
        bad.std[3] = 0.0;
        assert_eq!(bad.check().unwrap_err().0, "scaling.std[3]");
    }
}
