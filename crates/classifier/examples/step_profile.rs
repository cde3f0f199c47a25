//! Runs `OnlineClassifier::step` over bundled shore30 run 04 for instruction counting and
//! best-of-batches timing: the per-sample figures in `docs/bench/classifier.md` that are not
//! criterion's. The model is the online bench's (`benches/shared/mod.rs`).
//!
//! ```sh
//! cargo build --release -p contactd-classifier --example step_profile
//! # instructions per sample: the difference of the two "I refs" totals over 200,000
//! valgrind --tool=callgrind target/release/examples/step_profile 3 0
//! valgrind --tool=callgrind target/release/examples/step_profile 3 200000
//! # best of 30 batches of 100,000 samples, in ns per sample
//! target/release/examples/step_profile 3 3000000
//! ```

use contactd_classifier::{OnlineClassifier, Output};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

#[path = "../benches/shared/mod.rs"]
mod shared;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let m: usize = args.next().map_or(Ok(3), |s| s.parse())?;
    let samples: usize = args.next().map_or(Ok(3_000_000), |s| s.parse())?;
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../sim/runs/shore30");
    let runs = contactd_recording::load_runs(&[dir])?;
    let model = shared::bench_model(&runs, m)?;
    let test = &runs[4].wrench;
    let mut clf = OnlineClassifier::new(&model);
    let mut out = Output::default();
    let (mut i, mut decisions, mut best) = (0usize, 0u64, f64::INFINITY);
    let batch = 100_000.min(samples.max(1));
    let mut left = samples;
    while left > 0 {
        let k = batch.min(left);
        let t = Instant::now();
        for _ in 0..k {
            clf.step(black_box(&test[i]), &mut out);
            decisions += out.decision_filtered as u64;
            i = if i + 1 == test.len() { 0 } else { i + 1 };
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e9 / k as f64);
        left -= k;
    }
    println!(
        "M = {m}: {samples} samples, best batch {best:.1} ns per sample (checksum {decisions})"
    );
    Ok(())
}
