//! One 6-D log-likelihood at M = 3 and M = 20: our scorer against a naive peer (per-component
//! inverse and determinant, computed once, then the quadratic form and `ln(sum exp)`).

use std::hint::black_box;

use contactd_gmm::{Gmm, GmmParams};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};

/// The straightforward scorer most code would write.
struct Naive {
    weights: Vec<f64>,
    means: Vec<DVector<f64>>,
    inverses: Vec<DMatrix<f64>>,
    log_dets: Vec<f64>,
}

impl Naive {
    fn new(g: &Gmm) -> Naive {
        let d = g.dim();
        let mut n = Naive {
            weights: g.weights().to_vec(),
            means: vec![],
            inverses: vec![],
            log_dets: vec![],
        };
        for c in 0..g.n_components() {
            let s = DMatrix::from_row_slice(d, d, &g.component_covariance(c));
            n.log_dets.push(s.determinant().ln());
            n.inverses.push(s.try_inverse().unwrap());
            n.means.push(DVector::from_vec(g.component_mean(c)));
        }
        n
    }
    fn log_likelihood(&self, x: &[f64]) -> f64 {
        let d = x.len();
        let x = DVector::from_column_slice(x);
        let mut p = 0.0;
        for c in 0..self.weights.len() {
            let dx = &x - &self.means[c];
            let q = (dx.transpose() * &self.inverses[c] * &dx)[(0, 0)];
            p += self.weights[c]
                * (-0.5 * (d as f64 * (2.0 * std::f64::consts::PI).ln() + self.log_dets[c] + q))
                    .exp();
        }
        p.ln()
    }
}

fn data() -> Vec<f64> {
    let mut v = Vec::new();
    for i in 0..2000 {
        let t = i as f64;
        v.extend([
            (t * 0.37).sin() * 3.0 + (i % 4) as f64 * 5.0,
            (t * 0.11).cos() * 2.0,
            (t * 0.05).sin() + (i % 3) as f64 * 4.0,
            (t * 0.7).cos() * 0.1,
            (t * 0.013).sin() * 0.2,
            (t * 0.29).cos() * 0.05,
        ]);
    }
    v
}

fn bench(c: &mut Criterion) {
    let x = data();
    let probes: Vec<[f64; 6]> = x
        .chunks_exact(6)
        .take(64)
        .map(|r| r.try_into().unwrap())
        .collect();
    for m in [3usize, 20] {
        let g = GmmParams::new(m).seed(0).fit(&x, 6).unwrap().model;
        let mut s = g.scorer();
        let naive = Naive::new(&g);
        let mut i = 0;
        c.bench_function(&format!("scorer_6d_m{m}"), |b| {
            b.iter(|| {
                i = (i + 1) & 63;
                s.log_likelihood(black_box(&probes[i]))
            })
        });
        let mut resp = vec![0.0; m];
        c.bench_function(&format!("scorer_resp_6d_m{m}"), |b| {
            b.iter(|| {
                i = (i + 1) & 63;
                s.responsibilities(black_box(&probes[i]), &mut resp)
            })
        });
        c.bench_function(&format!("naive_6d_m{m}"), |b| {
            b.iter(|| {
                i = (i + 1) & 63;
                naive.log_likelihood(black_box(&probes[i]))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
