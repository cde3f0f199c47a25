//! Shared synthetic demonstrations for the tests (no simulator: fast and exactly known).

use contactd_prior::{Demo, PipelineReport};

/// Tiny deterministic noise in [-0.5, 0.5) (an LCG; the tests need no statistical quality).
#[derive(Debug)]
pub(crate) struct Lcg(pub(crate) u64);
impl Lcg {
    pub(crate) fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }
}

/// A demo whose outputs are linear in time plus noise: position moves along x, the wrench ramps
/// with a material-dependent slope. `n` samples at 50 Hz.
pub(crate) fn linear_demo(name: &str, material: &str, slope: f64, n: usize, seed: u64) -> Demo {
    let mut g = Lcg(seed);
    let t: Vec<f64> = (0..n).map(|i| i as f64 / 50.0).collect();
    let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; n];
    let position: Vec<[f64; 3]> = t
        .iter()
        .map(|&t| {
            [
                0.5 + 0.01 * t + 1e-4 * g.next(),
                1e-4 * g.next(),
                0.1 + 1e-4 * g.next(),
            ]
        })
        .collect();
    let twist: Vec<[f64; 6]> = (0..n)
        .map(|_| {
            [
                0.01 + 1e-3 * g.next(),
                1e-3 * g.next(),
                1e-3 * g.next(),
                1e-3 * g.next(),
                1e-3 * g.next(),
                1e-3 * g.next(),
            ]
        })
        .collect();
    let wrench: Vec<[f64; 6]> = t
        .iter()
        .map(|&t| {
            [
                0.5 * slope * t + 0.1 * g.next(),
                0.1 * g.next(),
                -2.0 - slope * t + 0.1 * g.next(),
                0.01 * g.next(),
                0.01 * g.next(),
                0.01 * g.next(),
            ]
        })
        .collect();
    Demo {
        name: name.into(),
        material: material.into(),
        t,
        phase: None,
        rot: Some(rot),
        position: Some(position),
        twist: Some(twist),
        wrench,
        report: PipelineReport::default(),
    }
}
