//! Simulation speed: a 70 s run at 100 Hz and at 1 kHz (physics at 2 kHz either way).

use contactd_sim::{Material, SimConfig, simulate};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("simulate_70s");
    g.sample_size(20);
    for (name, material, rate) in [
        ("shore30_100hz", Material::Shore30, 100.0),
        ("shore30_1khz", Material::Shore30, 1000.0),
        ("shore6_100hz", Material::Shore6, 100.0),
    ] {
        let cfg = SimConfig {
            material,
            seed: 7,
            rate_hz: rate,
            duration_s: Some(70.0),
        };
        g.bench_function(name, |b| {
            b.iter(|| black_box(simulate(black_box(&cfg)).expect("simulate")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
