//! Causal temporal filter: a left-to-right forward recursion over the phases.
//!
//! The phases of an assembly come in a known order (1 → 2 → … → N), so the classifier keeps a
//! belief `α_t(j) = p(phase_t = j | x_1..x_t)` and updates it per sample:
//!
//! ```text
//! pred_t(j) = Σ_i α_{t-1}(i) A[i][j]                      (prediction)
//! α_t(j)    ∝ pred_t(j) · p(x_t | j)^τ                    (update, tempered emission)
//! A[i][j]   = (1 − ε) L[i][j] + ε / N                     (left-to-right + leak)
//! L[i][i] = s_i, L[i][i+1] = 1 − s_i, L[N−1][N−1] = 1
//! ```
//!
//! * `s_i` is the stay probability of phase `i` per sample; [`stay_from_durations`] derives it from
//!   the mean training duration `d_i` (in samples, at the model's rate) as `1 − 1/d_i`, i.e. a
//!   geometric duration with that mean.
//! * The leak `ε` lets the filter recover from a wrong belief (a phase it left too early, a run
//!   that starts in the middle), at the price of some smoothing.
//! * The tempering exponent `τ ∈ (0, 1]` flattens the emissions: successive wrench samples at
//!   100 Hz are strongly correlated, so treating them as independent evidence makes the
//!   filter over-confident. `τ < 1` compensates.
//!
//! Emissions enter in the log domain (`exp(τ (ll_j − max_k ll_k))`), and the belief is kept
//! normalised after every step (the scaled forward algorithm). That is the same recursion as the
//! log-domain one ([`log_forward`], kept as the reference the tests compare with), without its
//! `N²` exponentials per sample. Because `ε > 0` every predicted probability is positive and the
//! best phase's emission factor is exactly 1, so the normaliser is never zero.
//!
//! [`ForwardFilter::step`] and [`ForwardFilter::skip`] never allocate; all state is in fixed
//! arrays of [`MAX_PHASES`].

use crate::MAX_PHASES;
use serde::{Deserialize, Serialize};

/// Valid range of the leak `ε`.
pub const LEAK_RANGE: (f64, f64) = (1e-12, 0.5);
/// Valid range of the tempering exponent `τ`.
pub const TEMPERING_RANGE: (f64, f64) = (1e-3, 1.0);

/// The filter's parameters, as stored in the model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterParams {
    /// Stay probability per phase and sample, each in `[0, 1)`; the last phase is absorbing
    /// (its value is kept for information but the recursion uses 1).
    pub stay: Vec<f64>,
    /// Leak `ε` to any phase per sample, in [`LEAK_RANGE`].
    pub leak: f64,
    /// Emission tempering exponent `τ`, in [`TEMPERING_RANGE`].
    pub tempering: f64,
    /// Belief before the first sample (sums to 1).
    pub initial: Vec<f64>,
}

impl FilterParams {
    /// Default parameters for `n` phases: start in the first phase, mean durations of `mean_len`
    /// samples, leak 1e-4, tempering 0.2.
    pub fn default_for(n: usize, mean_len: f64) -> FilterParams {
        FilterParams {
            stay: vec![stay_from_duration(mean_len); n],
            leak: 1e-4,
            tempering: 0.2,
            initial: start_in_first(n),
        }
    }

    /// Checks lengths and ranges; returns `(field, problem)` for the first violation.
    pub fn check(&self, n: usize) -> Result<(), (String, String)> {
        if self.stay.len() != n {
            return Err((
                "filter.stay".into(),
                format!(
                    "has {} entries, expected {n} (one per phase)",
                    self.stay.len()
                ),
            ));
        }
        for (i, &s) in self.stay.iter().enumerate() {
            if !(s.is_finite() && (0.0..1.0).contains(&s)) {
                return Err((
                    format!("filter.stay[{i}]"),
                    format!("{s} is outside [0, 1)"),
                ));
            }
        }
        if !(self.leak.is_finite() && self.leak >= LEAK_RANGE.0 && self.leak <= LEAK_RANGE.1) {
            return Err((
                "filter.leak".into(),
                format!(
                    "{} is outside [{:e}, {}]",
                    self.leak, LEAK_RANGE.0, LEAK_RANGE.1
                ),
            ));
        }
        if !(self.tempering.is_finite()
            && self.tempering >= TEMPERING_RANGE.0
            && self.tempering <= TEMPERING_RANGE.1)
        {
            return Err((
                "filter.tempering".into(),
                format!(
                    "{} is outside [{}, {}]",
                    self.tempering, TEMPERING_RANGE.0, TEMPERING_RANGE.1
                ),
            ));
        }
        if self.initial.len() != n {
            return Err((
                "filter.initial".into(),
                format!("has {} entries, expected {n}", self.initial.len()),
            ));
        }
        let mut sum = 0.0;
        for (i, &p) in self.initial.iter().enumerate() {
            if !(p.is_finite() && p >= 0.0) {
                return Err((
                    format!("filter.initial[{i}]"),
                    format!("{p} is not a probability"),
                ));
            }
            sum += p;
        }
        if (sum - 1.0).abs() > 1e-6 {
            return Err((
                "filter.initial".into(),
                format!("sums to {sum}, expected 1"),
            ));
        }
        Ok(())
    }
}

/// Stay probability per sample for a mean duration of `mean_len` samples (geometric duration).
pub fn stay_from_duration(mean_len: f64) -> f64 {
    if mean_len.is_finite() && mean_len > 1.0 {
        1.0 - 1.0 / mean_len
    } else {
        0.0
    }
}

/// Stay probabilities from mean durations (samples) per phase.
pub fn stay_from_durations(mean_lens: &[f64]) -> Vec<f64> {
    mean_lens.iter().map(|&d| stay_from_duration(d)).collect()
}

/// The initial belief "in the first phase".
pub fn start_in_first(n: usize) -> Vec<f64> {
    let mut v = vec![0.0; n];
    if let Some(first) = v.first_mut() {
        *first = 1.0;
    }
    v
}

type Mat = [[f64; MAX_PHASES]; MAX_PHASES];

/// The transition matrix `A` of the module doc, in a fixed array.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    n: usize,
    a: Mat,
}

impl Transition {
    /// Builds `A` for `stay.len()` phases (at most [`MAX_PHASES`]; extra entries are ignored).
    pub fn new(stay: &[f64], leak: f64) -> Transition {
        let n = stay.len().min(MAX_PHASES);
        let mut a = [[0.0; MAX_PHASES]; MAX_PHASES];
        if n == 0 {
            return Transition { n, a };
        }
        let spread = leak / n as f64;
        for (i, row) in a.iter_mut().enumerate().take(n) {
            let s = if i + 1 == n { 1.0 } else { stay[i] };
            for (j, cell) in row.iter_mut().enumerate().take(n) {
                let lr = if j == i {
                    s
                } else if j == i + 1 {
                    1.0 - s
                } else {
                    0.0
                };
                *cell = (1.0 - leak) * lr + spread;
            }
        }
        Transition { n, a }
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.n
    }

    /// `A[i][j]`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.a[i][j]
    }

    /// `out = v · A`.
    fn apply(&self, v: &[f64; MAX_PHASES], out: &mut [f64; MAX_PHASES]) {
        vec_mat(self.n, v, &self.a, out);
    }
}

fn vec_mat(n: usize, v: &[f64; MAX_PHASES], m: &Mat, out: &mut [f64; MAX_PHASES]) {
    *out = [0.0; MAX_PHASES];
    for i in 0..n {
        let vi = v[i];
        if vi == 0.0 {
            continue;
        }
        for j in 0..n {
            out[j] += vi * m[i][j];
        }
    }
}

fn mat_mul(n: usize, x: &Mat, y: &Mat) -> Mat {
    let mut out = [[0.0; MAX_PHASES]; MAX_PHASES];
    for i in 0..n {
        for k in 0..n {
            let xik = x[i][k];
            for j in 0..n {
                out[i][j] += xik * y[k][j];
            }
        }
    }
    out
}

fn normalise(n: usize, v: &mut [f64; MAX_PHASES]) -> bool {
    let s: f64 = v[..n].iter().sum();
    if !(s.is_finite() && s > 0.0) {
        return false;
    }
    let inv = 1.0 / s;
    for x in &mut v[..n] {
        *x *= inv;
    }
    true
}

/// The running filter. `Clone + Send`; no allocation after [`ForwardFilter::new`].
#[derive(Clone, Debug)]
pub struct ForwardFilter {
    trans: Transition,
    tempering: f64,
    initial: [f64; MAX_PHASES],
    alpha: [f64; MAX_PHASES],
    started: bool,
}

impl ForwardFilter {
    /// A filter from checked parameters (see [`FilterParams::check`]); phases beyond
    /// [`MAX_PHASES`] are ignored.
    pub fn new(p: &FilterParams) -> ForwardFilter {
        let trans = Transition::new(&p.stay, p.leak);
        let mut initial = [0.0; MAX_PHASES];
        for (dst, &src) in initial.iter_mut().zip(&p.initial) {
            *dst = src;
        }
        if !normalise(trans.n, &mut initial) {
            let n = trans.n.max(1);
            for x in &mut initial[..trans.n] {
                *x = 1.0 / n as f64;
            }
        }
        ForwardFilter {
            trans,
            tempering: p.tempering,
            initial,
            alpha: initial,
            started: false,
        }
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.trans.n
    }

    /// Forgets the past: the next sample starts from the initial belief.
    pub fn reset(&mut self) {
        self.alpha = self.initial;
        self.started = false;
    }

    /// The current belief (posterior at the last processed sample, or the initial belief).
    pub fn belief(&self) -> &[f64] {
        &self.alpha[..self.trans.n]
    }

    /// One update with the per-phase log-likelihoods `log_lik` (length ≥ `n`); writes the
    /// filtered posterior into `out[..n]`. Non-finite log-likelihoods count as `-inf`. If no
    /// phase has a finite log-likelihood the state is left untouched and `false` is returned.
    pub fn step(&mut self, log_lik: &[f64], out: &mut [f64]) -> bool {
        let n = self.trans.n;
        if log_lik.len() < n || out.len() < n {
            return false;
        }
        let mut max = f64::NEG_INFINITY;
        for &l in &log_lik[..n] {
            if l > max {
                max = l;
            }
        }
        if !max.is_finite() {
            return false;
        }
        let mut pred = [0.0; MAX_PHASES];
        if self.started {
            self.trans.apply(&self.alpha, &mut pred);
        } else {
            pred = self.initial;
        }
        let mut post = [0.0; MAX_PHASES];
        let mut emis = [0.0; MAX_PHASES];
        for j in 0..n {
            let l = log_lik[j];
            // NaN compares false: it becomes a zero emission like -inf.
            emis[j] = if l > f64::NEG_INFINITY {
                (self.tempering * (l - max)).exp()
            } else {
                0.0
            };
            post[j] = pred[j] * emis[j];
        }
        if !normalise(n, &mut post) {
            // Only reachable when the prediction is zero where the evidence is (ε underflow):
            // trust the evidence alone rather than failing.
            post = emis;
            normalise(n, &mut post);
        }
        self.alpha = post;
        self.started = true;
        out[..n].copy_from_slice(&post[..n]);
        true
    }

    /// Propagates the belief over `missing` samples without observations (lost in transit), so
    /// the next [`ForwardFilter::step`] predicts `missing + 1` transitions ahead. Uses repeated
    /// squaring of `A` (at most 32 squarings of an `N×N` matrix); no allocation.
    pub fn skip(&mut self, missing: u32) {
        if missing == 0 || self.trans.n == 0 {
            return;
        }
        let n = self.trans.n;
        let mut k = missing;
        if !self.started {
            // The first lost sample is distributed like the initial belief.
            self.alpha = self.initial;
            self.started = true;
            k -= 1;
        }
        let mut v = self.alpha;
        let mut p = self.trans.a;
        let mut tmp = [0.0; MAX_PHASES];
        while k > 0 {
            if k & 1 == 1 {
                vec_mat(n, &v, &p, &mut tmp);
                v = tmp;
            }
            k >>= 1;
            if k > 0 {
                p = mat_mul(n, &p, &p);
            }
        }
        if normalise(n, &mut v) {
            self.alpha = v;
        }
    }
}

/// Reference implementation in the log domain (allocates; offline use and tests): the filtered
/// posteriors for a whole sequence of per-phase log-likelihoods.
pub fn log_forward(p: &FilterParams, log_lik: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = p.stay.len();
    let trans = Transition::new(&p.stay, p.leak);
    let log_a: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| trans.get(i, j).ln()).collect())
        .collect();
    let mut out = Vec::with_capacity(log_lik.len());
    let mut log_alpha: Vec<f64> = p.initial.iter().map(|x| x.ln()).collect();
    for (t, ll) in log_lik.iter().enumerate() {
        let pred: Vec<f64> = if t == 0 {
            log_alpha.clone()
        } else {
            (0..n)
                .map(|j| {
                    let terms: Vec<f64> = (0..n).map(|i| log_alpha[i] + log_a[i][j]).collect();
                    log_sum_exp(&terms)
                })
                .collect()
        };
        let un: Vec<f64> = (0..n).map(|j| pred[j] + p.tempering * ll[j]).collect();
        let z = log_sum_exp(&un);
        log_alpha = un.iter().map(|x| x - z).collect();
        out.push(log_alpha.iter().map(|x| x.exp()).collect());
    }
    out
}

/// `ln Σ exp(x_i)`, stable; `-inf` for an empty slice or all `-inf`.
pub fn log_sum_exp(xs: &[f64]) -> f64 {
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return max;
    }
    max + xs.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn params(n: usize, rng: &mut ChaCha8Rng) -> FilterParams {
        let stay: Vec<f64> = (0..n).map(|_| rng.random_range(0.3..0.95)).collect();
        let mut initial: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
        let s: f64 = initial.iter().sum();
        initial.iter_mut().for_each(|x| *x /= s);
        FilterParams {
            stay,
            leak: rng.random_range(0.001..0.2),
            tempering: rng.random_range(0.1..1.0),
            initial,
        }
    }

    /// Filtered posterior at every time by summing over all N^T state paths.
    fn brute_force(p: &FilterParams, ll: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let n = p.stay.len();
        let tr = Transition::new(&p.stay, p.leak);
        let mut out = Vec::new();
        for t in 0..ll.len() {
            let len = t + 1;
            let mut mass = vec![0.0; n];
            let total_paths = n.pow(len as u32);
            for code in 0..total_paths {
                let mut c = code;
                let path: Vec<usize> = (0..len)
                    .map(|_| {
                        let s = c % n;
                        c /= n;
                        s
                    })
                    .collect();
                let mut w = p.initial[path[0]] * (p.tempering * ll[0][path[0]]).exp();
                for k in 1..len {
                    w *= tr.get(path[k - 1], path[k]) * (p.tempering * ll[k][path[k]]).exp();
                }
                mass[path[len - 1]] += w;
            }
            let z: f64 = mass.iter().sum();
            out.push(mass.iter().map(|m| m / z).collect());
        }
        out
    }

    #[test]
    fn transition_rows_sum_to_one() {
        let t = Transition::new(&[0.9, 0.5, 0.99], 0.01);
        for i in 0..3 {
            let s: f64 = (0..3).map(|j| t.get(i, j)).sum();
            assert!((s - 1.0).abs() < 1e-12, "row {i} sums to {s}");
        }
        // Left to right: going back only through the leak.
        assert!((t.get(1, 0) - 0.01 / 3.0).abs() < 1e-15);
        assert!((t.get(2, 2) - (0.99 + 0.01 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn recursion_matches_brute_force_over_all_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in 2..=4 {
            for _ in 0..5 {
                let p = params(n, &mut rng);
                let ll: Vec<Vec<f64>> = (0..6)
                    .map(|_| (0..n).map(|_| rng.random_range(-8.0..0.0)).collect())
                    .collect();
                let bf = brute_force(&p, &ll);
                let lf = log_forward(&p, &ll);
                let mut f = ForwardFilter::new(&p);
                let mut out = [0.0; MAX_PHASES];
                for t in 0..ll.len() {
                    assert!(f.step(&ll[t], &mut out));
                    for j in 0..n {
                        assert!((out[j] - bf[t][j]).abs() < 1e-10, "n={n} t={t} j={j}");
                        assert!((lf[t][j] - bf[t][j]).abs() < 1e-10, "log n={n} t={t} j={j}");
                    }
                    let s: f64 = out[..n].iter().sum();
                    assert!((s - 1.0).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn skip_equals_steps_with_flat_evidence() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let p = params(5, &mut rng);
        let ll = [-1.0, -2.0, -0.5, -3.0, -1.5];
        let flat = [0.0; 5];
        for missing in [1u32, 2, 3, 7, 64, 1000] {
            let mut a = ForwardFilter::new(&p);
            let mut b = ForwardFilter::new(&p);
            let mut oa = [0.0; MAX_PHASES];
            let mut ob = [0.0; MAX_PHASES];
            a.step(&ll, &mut oa);
            b.step(&ll, &mut ob);
            a.skip(missing);
            for _ in 0..missing {
                // Equal log-likelihoods carry no evidence: a pure prediction step.
                b.step(&flat, &mut ob);
            }
            a.step(&ll, &mut oa);
            b.step(&ll, &mut ob);
            for j in 0..5 {
                assert!((oa[j] - ob[j]).abs() < 1e-9, "missing={missing} j={j}");
            }
        }
        // Skipping before the first sample: the first lost sample is drawn from `initial`.
        let mut a = ForwardFilter::new(&p);
        let mut b = ForwardFilter::new(&p);
        let (mut oa, mut ob) = ([0.0; MAX_PHASES], [0.0; MAX_PHASES]);
        a.skip(3);
        for _ in 0..3 {
            b.step(&flat, &mut ob);
        }
        a.step(&ll, &mut oa);
        b.step(&ll, &mut ob);
        for j in 0..5 {
            assert!((oa[j] - ob[j]).abs() < 1e-12);
        }
    }

    #[test]
    fn non_finite_evidence_leaves_state_untouched() {
        let p = FilterParams::default_for(3, 50.0);
        let mut f = ForwardFilter::new(&p);
        let mut out = [0.0; MAX_PHASES];
        assert!(f.step(&[-1.0, -2.0, -3.0], &mut out));
        let before = f.belief().to_vec();
        assert!(!f.step(&[f64::NAN, f64::NEG_INFINITY, f64::NAN], &mut out));
        assert_eq!(f.belief(), &before[..]);
        // One NaN among finite values is a zero emission for that phase only.
        assert!(f.step(&[f64::NAN, -2.0, -3.0], &mut out));
        assert_eq!(out[0], 0.0);
    }

    #[test]
    fn recovers_through_the_leak() {
        let p = FilterParams {
            stay: vec![0.99, 0.99, 0.99],
            leak: 1e-3,
            tempering: 1.0,
            initial: vec![0.0, 0.0, 1.0],
        };
        let mut f = ForwardFilter::new(&p);
        let mut out = [0.0; MAX_PHASES];
        // Strong evidence for phase 0 while the belief says "last phase" (absorbing).
        for _ in 0..20 {
            f.step(&[0.0, -20.0, -20.0], &mut out);
        }
        assert!(out[0] > 0.99, "{out:?}");
    }

    #[test]
    fn check_names_the_field() {
        let mut p = FilterParams::default_for(3, 10.0);
        p.leak = 0.9;
        assert_eq!(p.check(3).unwrap_err().0, "filter.leak");
        let mut p = FilterParams::default_for(3, 10.0);
        p.stay[1] = 1.0;
        assert_eq!(p.check(3).unwrap_err().0, "filter.stay[1]");
        let p = FilterParams::default_for(3, 10.0);
        assert_eq!(p.check(4).unwrap_err().0, "filter.stay");
        assert!(FilterParams::default_for(4, 10.0).check(4).is_ok());
    }
}
