//! Seeded synthetic data shared by the integration tests.
#![allow(dead_code, unreachable_pub)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Standard normal samples by Box-Muller (keeps tests independent of `rand_distr`).
pub struct Normal(ChaCha8Rng);

impl Normal {
    pub fn new(seed: u64) -> Self {
        Normal(ChaCha8Rng::seed_from_u64(seed))
    }
    pub fn sample(&mut self) -> f64 {
        let u1: f64 = 1.0 - self.0.random::<f64>();
        let u2: f64 = self.0.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// `n_per` samples around each centre with isotropic standard deviation `sd`, interleaved.
pub fn blobs(centres: &[Vec<f64>], n_per: usize, sd: f64, seed: u64) -> Vec<f64> {
    let mut g = Normal::new(seed);
    let mut out = Vec::new();
    for _ in 0..n_per {
        for c in centres {
            for &m in c {
                out.push(m + sd * g.sample());
            }
        }
    }
    out
}
