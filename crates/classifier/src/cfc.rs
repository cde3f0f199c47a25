//! The conventional fuzzy classifier (CFC) baseline of the paper (Skubic and Volz): one rule per
//! phase, "if x_1 is A_1 and … and x_6 is A_6 then phase", with Gaussian membership functions
//! of amplitude 1 whose centre and width are the training mean and standard deviation of each
//! feature, the product as the `and`, and the phase with the largest firing strength wins.
//!
//! Unlike a naive-Bayes classifier the memberships are not normalised (amplitude 1, no `1/σ`),
//! as in the paper; the firing strength is computed in the log domain to avoid underflow.

use crate::DIM;
use serde::{Deserialize, Serialize};

/// A fitted CFC: per phase, per feature mean and standard deviation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cfc {
    /// Per phase, per feature mean.
    pub mean: Vec<[f64; DIM]>,
    /// Per phase, per feature standard deviation (floored at `1e-9`).
    pub std: Vec<[f64; DIM]>,
}

impl Cfc {
    /// Fits from the samples of each phase (`per_phase[k]` = samples of phase k). A phase
    /// without samples gets `None` from [`Cfc::fit`].
    pub fn fit(per_phase: &[Vec<[f64; DIM]>]) -> Option<Cfc> {
        let mut mean = Vec::with_capacity(per_phase.len());
        let mut std = Vec::with_capacity(per_phase.len());
        for xs in per_phase {
            if xs.is_empty() {
                return None;
            }
            let n = xs.len() as f64;
            let mut m = [0.0; DIM];
            for x in xs {
                for d in 0..DIM {
                    m[d] += x[d];
                }
            }
            m.iter_mut().for_each(|v| *v /= n);
            let mut s = [0.0; DIM];
            for x in xs {
                for d in 0..DIM {
                    s[d] += (x[d] - m[d]).powi(2);
                }
            }
            s.iter_mut().for_each(|v| *v = (*v / n).sqrt().max(1e-9));
            mean.push(m);
            std.push(s);
        }
        Some(Cfc { mean, std })
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.mean.len()
    }

    /// Log firing strength of phase `k` for sample `x`.
    pub fn log_firing(&self, k: usize, x: &[f64; DIM]) -> f64 {
        let (m, s) = (&self.mean[k], &self.std[k]);
        (0..DIM)
            .map(|d| {
                let z = (x[d] - m[d]) / s[d];
                -0.5 * z * z
            })
            .sum()
    }

    /// The phase with the strongest rule (0-based), or `None` for a non-finite sample.
    pub fn classify(&self, x: &[f64; DIM]) -> Option<usize> {
        let mut best = None;
        let mut best_v = f64::NEG_INFINITY;
        for k in 0..self.n() {
            let v = self.log_firing(k, x);
            if v > best_v {
                best_v = v;
                best = Some(k);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separates_two_blobs_and_uses_unit_amplitude() {
        let a: Vec<[f64; DIM]> = (0..50)
            .map(|i| [i as f64 * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
            .collect();
        let b: Vec<[f64; DIM]> = (0..50)
            .map(|i| [5.0 + i as f64 * 0.01, 1.0, 0.0, 0.0, 0.0, 0.0])
            .collect();
        let c = Cfc::fit(&[a.clone(), b]).unwrap();
        assert_eq!(c.classify(&[0.2, 0.0, 0.0, 0.0, 0.0, 0.0]), Some(0));
        assert_eq!(c.classify(&[5.3, 1.0, 0.0, 0.0, 0.0, 0.0]), Some(1));
        // At the mean every membership is 1 (amplitude 1), so the firing strength is exactly 1.
        assert_eq!(c.log_firing(0, &c.mean[0]), 0.0);
        assert_eq!(c.classify(&[f64::NAN; DIM]), None);
        assert!(Cfc::fit(&[a, vec![]]).is_none());
    }
}
