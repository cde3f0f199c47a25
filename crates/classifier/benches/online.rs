//! Per-sample classification of 5 phases including the forward filter, at M = 3 and M = 20,
//! side by side with a naive peer (a straightforward port of the textbook formulas, as a
//! hand-written numpy scorer would do it: explicit inverse, determinant, densities in the
//! linear domain, fresh vectors per call, log-domain filter with N² exponentials).
//!
//! The M = 3 / M = 20 models use one stage per phase (the peer's phase-level filter); the
//! bundled models (`config/models/*.json`) carry the duration chains cross-validation chose, and
//! are benchmarked alone (their cost grows with the number of stages).
//!
//! `cargo bench -p contactd-classifier --bench online`

use contactd_classifier::{Model, OnlineClassifier, Output};
use contactd_recording::Run;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::PathBuf;

mod shared;

fn runs() -> Vec<Run> {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../sim/runs/shore30");
    let shared = PathBuf::from("/work/shared/recordings/shore30");
    let dir = if repo.is_dir() { repo } else { shared };
    contactd_recording::load_runs(&[dir]).expect("bundled runs")
}

/// One component: weight, mean, inverse covariance, normaliser.
type Component = (f64, Vec<f64>, Vec<Vec<f64>>, f64);

/// The naive peer: the same mathematics, written the obvious way.
struct Naive {
    phases: Vec<Vec<Component>>,
    mean: Vec<f64>,
    std: Vec<f64>,
    log_a: Vec<Vec<f64>>,
    tempering: f64,
    log_alpha: Vec<f64>,
}

fn invert(a: &[Vec<f64>]) -> (Vec<Vec<f64>>, f64) {
    let n = a.len();
    let mut m: Vec<Vec<f64>> = a.to_vec();
    let mut inv: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect();
    let mut det = 1.0;
    for c in 0..n {
        let p = (c..n)
            .max_by(|&x, &y| m[x][c].abs().total_cmp(&m[y][c].abs()))
            .unwrap_or(c);
        m.swap(c, p);
        inv.swap(c, p);
        if p != c {
            det = -det;
        }
        let d = m[c][c];
        det *= d;
        for j in 0..n {
            m[c][j] /= d;
            inv[c][j] /= d;
        }
        for r in 0..n {
            if r != c {
                let f = m[r][c];
                for j in 0..n {
                    m[r][j] -= f * m[c][j];
                    inv[r][j] -= f * inv[c][j];
                }
            }
        }
    }
    (inv, det)
}

impl Naive {
    fn new(model: &Model) -> Naive {
        let d = 6;
        let phases = model
            .mixtures()
            .iter()
            .map(|g| {
                (0..g.n_components())
                    .map(|c| {
                        let cov = g.component_covariance(c);
                        let rows: Vec<Vec<f64>> =
                            (0..d).map(|i| cov[i * d..(i + 1) * d].to_vec()).collect();
                        let (inv, det) = invert(&rows);
                        let norm = 1.0 / ((2.0 * std::f64::consts::PI).powi(d as i32) * det).sqrt();
                        (g.weights()[c], g.component_mean(c), inv, norm)
                    })
                    .collect()
            })
            .collect();
        let f = model.filter();
        let n = model.n_phases();
        let tr = contactd_classifier::filter::Transition::new(&f.stay, f.leak);
        Naive {
            phases,
            mean: model.scaling().mean.to_vec(),
            std: model.scaling().std.to_vec(),
            log_a: (0..n)
                .map(|i| (0..n).map(|j| tr.get(i, j).ln()).collect())
                .collect(),
            tempering: f.tempering,
            log_alpha: f.initial.iter().map(|p| p.ln()).collect(),
        }
    }

    fn step(&mut self, w: &[f64; 6]) -> (usize, usize) {
        let x: Vec<f64> = (0..6)
            .map(|i| (w[i] - self.mean[i]) / self.std[i])
            .collect();
        let ll: Vec<f64> = self
            .phases
            .iter()
            .map(|comps| {
                let mut p = 0.0;
                for (wt, mu, inv, norm) in comps {
                    let diff: Vec<f64> = x.iter().zip(mu).map(|(a, b)| a - b).collect();
                    let mut q = 0.0;
                    for i in 0..6 {
                        for j in 0..6 {
                            q += diff[i] * inv[i][j] * diff[j];
                        }
                    }
                    p += wt * norm * (-0.5 * q).exp();
                }
                p.ln()
            })
            .collect();
        let z: f64 = ll.iter().map(|l| l.exp()).sum();
        let post: Vec<f64> = ll.iter().map(|l| l.exp() / z).collect();
        let n = ll.len();
        let lse = |v: &[f64]| {
            let m = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
        };
        let pred: Vec<f64> = (0..n)
            .map(|j| {
                let t: Vec<f64> = (0..n)
                    .map(|i| self.log_alpha[i] + self.log_a[i][j])
                    .collect();
                lse(&t)
            })
            .collect();
        let un: Vec<f64> = (0..n).map(|j| pred[j] + self.tempering * ll[j]).collect();
        let zz = lse(&un);
        self.log_alpha = un.iter().map(|u| u - zz).collect();
        let arg = |v: &[f64]| {
            (0..v.len())
                .max_by(|&a, &b| v[a].total_cmp(&v[b]))
                .unwrap_or(0)
        };
        (arg(&post), arg(&self.log_alpha))
    }
}

/// The next sample index, wrapping at `len`: a predicted branch, where `i % len` would put a
/// 64-bit division (tens of cycles) into every measured iteration.
#[inline(always)]
fn next(i: usize, len: usize) -> usize {
    if i + 1 == len { 0 } else { i + 1 }
}

fn bench(c: &mut Criterion) {
    let runs = runs();
    let test: Vec<[f64; 6]> = runs[3].wrench.clone();
    for m in [3usize, 20] {
        let model = shared::bench_model(&runs, m).expect("training");
        assert_eq!(model.n_phases(), 5);
        let mut g = c.benchmark_group(format!("classify_5_phases_M{m}"));
        let mut clf = OnlineClassifier::new(&model);
        let mut out = Output::default();
        let mut i = 0usize;
        g.bench_function("contactd (step + filter)", |b| {
            b.iter(|| {
                clf.step(black_box(&test[i]), &mut out);
                i = next(i, test.len());
                black_box(out.decision_filtered)
            })
        });
        let ctx = shared::bench_model_on(&runs, m, contactd_classifier::FeatureSet::Context)
            .expect("training");
        let mut clf_ctx = OnlineClassifier::new(&ctx);
        let mut k = 0usize;
        g.bench_function("contactd, context features (step + filter)", |b| {
            b.iter(|| {
                clf_ctx.step(black_box(&test[k]), &mut out);
                k = next(k, test.len());
                black_box(out.decision_filtered)
            })
        });
        let mut naive = Naive::new(&model);
        let mut j = 0usize;
        g.bench_function("naive peer", |b| {
            b.iter(|| {
                let r = naive.step(black_box(&test[j]));
                j = next(j, test.len());
                black_box(r)
            })
        });
        g.finish();
    }
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/models");
    let mut g = c.benchmark_group("classify_bundled_model");
    for mat in ["shore30", "shore6"] {
        let model = Model::load(&repo.join(format!("{mat}.json"))).expect("bundled model");
        let mut clf = OnlineClassifier::new(&model);
        let mut out = Output::default();
        let mut i = 0usize;
        let f = model.filter();
        let name = format!(
            "{mat} (M={} {}, {} filter stages)",
            model.config().n_components,
            model.config().covariance,
            f.total_stages()
        );
        g.bench_function(name, |b| {
            b.iter(|| {
                clf.step(black_box(&test[i]), &mut out);
                i = next(i, test.len());
                black_box(out.decision_filtered)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
