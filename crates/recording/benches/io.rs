//! MCAP versus CSV, writing and reading one bundled-size run (6,550 labelled samples at 100 Hz).
//!
//! `cargo bench -p contactd-recording --bench io`

use std::hint::black_box;

use contactd_recording::csv::{read_csv, write_csv};
use contactd_recording::mcap::{read_mcap, write_mcap};
use contactd_recording::{DEFAULT_PHASE_NAMES, Run, RunMeta};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn run(n: usize) -> Run {
    Run {
        meta: RunMeta {
            name: "bench".into(),
            rate_hz: Some(100.0),
            phase_names: DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect(),
            ..RunMeta::default()
        },
        t: (0..n).map(|i| i as f64 / 100.0).collect(),
        // Values quantised like the bundled sensor data (4-5 decimals).
        wrench: (0..n)
            .map(|i| {
                let x = i as f64;
                [
                    ((x * 0.01).sin() * 1e4).round() / 1e4,
                    ((x * 0.02).cos() * 1e4).round() / 1e4,
                    (x * 0.0013 * 1e4).round() / 1e4,
                    ((x * 0.03).sin() * 1e5).round() / 1e5,
                    ((x * 0.05).cos() * 1e5).round() / 1e5,
                    1e-5 * (i % 7) as f64,
                ]
            })
            .collect(),
        phase: Some((0..n).map(|i| (i * 5 / n) as u8 + 1).collect()),
        pose: None,
        joints: None,
    }
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let r = run(6550);
    let mcap = dir.path().join("r.mcap");
    let csv = dir.path().join("r.csv");
    let mut g = c.benchmark_group("run_6550");
    g.throughput(Throughput::Elements(r.len() as u64));
    g.bench_function("write_mcap", |b| {
        b.iter(|| write_mcap(black_box(&r), &mcap).unwrap())
    });
    g.bench_function("write_csv", |b| {
        b.iter(|| write_csv(black_box(&r), &csv).unwrap())
    });
    g.bench_function("read_mcap", |b| {
        b.iter(|| black_box(read_mcap(&mcap).unwrap()))
    });
    g.bench_function("read_csv", |b| {
        b.iter(|| black_box(read_csv(&csv).unwrap()))
    });
    g.finish();
    println!(
        "file sizes: mcap {} bytes, csv {} bytes",
        std::fs::metadata(&mcap).unwrap().len(),
        std::fs::metadata(&csv).unwrap().len()
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
