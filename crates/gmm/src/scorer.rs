//! Per-sample scoring for the real-time path: everything is precomputed in [`Scorer::new`].

use crate::kernels::{MAX_FIXED, dispatch_dim};
use crate::linalg::{exp_nonpos_estrin, exp_nonpos_lanes};
use crate::model::Gmm;

pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Scores raw samples against a fitted mixture without allocating.
///
/// Holds per component the raw-space mean, the upper-triangular precision factor `U`
/// (`Sigma^-1 = U U^T`, standardisation folded in) and the log-normaliser
/// `ln w - D/2 ln 2 pi + ln det U`, plus a scratch buffer. Full covariances of dimension up to
/// 8 are scored four components per pass from a structure-of-arrays copy (SIMD lanes), and the
/// exponentials of the log-sum-exp four at a time; with at most four components the whole
/// evaluation stays in registers (no scratch). Other shapes run scalar code. Input is checked
/// for NaN/infinity only when the result is not finite (bad values always propagate there).
/// `Clone + Send + Sync`; clone one per thread.
///
/// Contract for bad input (never a panic, never an allocation):
/// - `x.len() != dim` gives `NaN` (and leaves `out` untouched);
/// - any NaN or infinite value in `x` gives `NaN` (and fills `out` with `NaN`);
/// - a finite sample however far from every component gives a finite, very negative value
///   (log-sum-exp), and responsibilities that still sum to 1, as long as its squared
///   Mahalanobis distance is finite: a sample some 1e150 standard deviations out overflows the
///   quadratic form to `+inf` and gets `-inf` (every component then has likelihood 0).
#[derive(Clone, Debug)]
pub struct Scorer {
    dim: usize,
    k: usize,
    diagonal: bool,
    /// Diagonal, or full with `d > MAX_FIXED`: per-component means (`k x d`), factors
    /// (full: `k x d x d`; diagonal: `k x d`) and log-normalisers. Empty on the block path,
    /// which keeps its own structure-of-arrays copy.
    means: Vec<f64>,
    factors: Vec<f64>,
    log_norm: Vec<f64>,
    /// Full covariance with `d <= MAX_FIXED`: the same numbers in blocks of [`LANES`]
    /// components, structure of arrays (see [`pack_blocks`]), so one pass computes four
    /// quadratic forms in SIMD lanes. Empty otherwise.
    blocks: Vec<f64>,
    /// `k` rounded up to a multiple of [`LANES`] (padding lanes score `-inf`).
    scratch: Vec<f64>,
}

/// Components scored together (two SSE2 or one AVX register of `f64`).
pub(crate) const LANES: usize = 4;

/// Length of one block of [`LANES`] components in dimension `d`: means (`d x LANES`), the
/// packed upper triangle of `U` column by column (`d(d+1)/2 x LANES`), log-normalisers.
pub(crate) const fn block_len(d: usize) -> usize {
    (d + d * (d + 1) / 2 + 1) * LANES
}

/// Packs AoS means / full factors / log-normalisers into SoA blocks; padding lanes get a zero
/// factor and a `-inf` log-normaliser, so they add exactly nothing to the log-sum-exp.
fn pack_blocks(d: usize, k: usize, means: &[f64], factors: &[f64], log_norm: &[f64]) -> Vec<f64> {
    let n_blocks = k.div_ceil(LANES);
    let mut out = Vec::with_capacity(n_blocks * block_len(d));
    for b in 0..n_blocks {
        let lane = |l: usize| {
            let c = b * LANES + l;
            (c < k).then_some(c)
        };
        for i in 0..d {
            out.extend((0..LANES).map(|l| lane(l).map_or(0.0, |c| means[c * d + i])));
        }
        for j in 0..d {
            for i in 0..=j {
                out.extend(
                    (0..LANES).map(|l| lane(l).map_or(0.0, |c| factors[c * d * d + i * d + j])),
                );
            }
        }
        out.extend((0..LANES).map(|l| lane(l).map_or(f64::NEG_INFINITY, |c| log_norm[c])));
    }
    out
}

impl Gmm {
    /// A scorer with precomputed factors; it owns its scratch space and never allocates again.
    // Defined here rather than in `model.rs`, so the model type does not depend on its scorer.
    pub fn scorer(&self) -> Scorer {
        Scorer::new(self)
    }
}

impl Scorer {
    /// Precomputes factors from a model (allocates once).
    pub fn new(model: &Gmm) -> Scorer {
        let (d, k) = (model.dim(), model.n_components());
        let diagonal = model.is_diagonal();
        let mut means = Vec::with_capacity(k * d);
        let mut factors = Vec::with_capacity(if diagonal { k * d } else { k * d * d });
        let mut log_norm = Vec::with_capacity(k);
        for c in 0..k {
            means.extend(model.component_mean(c));
            let (u, log_det) = model.raw_precision_factor(c);
            if diagonal {
                factors.extend((0..d).map(|i| u[i * d + i]));
            } else {
                factors.extend(u);
            }
            log_norm.push(model.weights()[c].ln() - 0.5 * d as f64 * LN_2PI + log_det);
        }
        let blocks = if !diagonal && (1..=MAX_FIXED).contains(&d) {
            let b = pack_blocks(d, k, &means, &factors, &log_norm);
            // The block path needs nothing else.
            (means, factors, log_norm) = (Vec::new(), Vec::new(), Vec::new());
            b
        } else {
            Vec::new()
        };
        Scorer {
            dim: d,
            k,
            diagonal,
            means,
            factors,
            log_norm,
            blocks,
            scratch: vec![f64::NEG_INFINITY; k.div_ceil(LANES) * LANES],
        }
    }

    /// Sample dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.k
    }

    /// `ln p(x)` for one raw sample. See the type docs for bad input.
    #[inline]
    pub fn log_likelihood(&mut self, x: &[f64]) -> f64 {
        if x.len() != self.dim {
            return f64::NAN;
        }
        let ll = if self.k <= LANES && !self.blocks.is_empty() {
            // One block: everything stays in registers.
            let o = dispatch_dim!(self.dim, block_lanes(x, &self.blocks));
            lse_lanes(o).0
        } else {
            self.component_log_probs(x);
            lse_in_place(&mut self.scratch, self.k, false)
        };
        // NaN and infinite input propagate to a non-finite result (every component's quadratic
        // form sees every coordinate), so only then is the input itself looked at.
        if !ll.is_finite() && !all_finite(x) {
            return f64::NAN;
        }
        ll
    }

    /// Writes the posterior of each component into `out` (length `K`) and returns `ln p(x)`.
    /// See the type docs for bad input.
    #[inline]
    pub fn responsibilities(&mut self, x: &[f64], out: &mut [f64]) -> f64 {
        if x.len() != self.dim || out.len() != self.k {
            return f64::NAN;
        }
        let ll = if self.k <= LANES && !self.blocks.is_empty() {
            let o = dispatch_dim!(self.dim, block_lanes(x, &self.blocks));
            let (ll, r) = lse_lanes(o);
            out.copy_from_slice(&r[..self.k]);
            ll
        } else {
            self.component_log_probs(x);
            let ll = lse_in_place(&mut self.scratch, self.k, true);
            out.copy_from_slice(&self.scratch[..self.k]);
            ll
        };
        if !ll.is_finite() && !all_finite(x) {
            out.iter_mut().for_each(|o| *o = f64::NAN);
            return f64::NAN;
        }
        ll
    }

    /// Per-component `ln w_k + ln N(x; mu_k, Sigma_k)` into `out` (length `K`); returns false
    /// (and writes nothing) on a length mismatch or non-finite input.
    pub fn component_log_likelihoods(&mut self, x: &[f64], out: &mut [f64]) -> bool {
        if x.len() != self.dim || out.len() != self.k || !all_finite(x) {
            return false;
        }
        self.component_log_probs(x);
        out.copy_from_slice(&self.scratch[..self.k]);
        true
    }

    #[inline(always)]
    fn component_log_probs(&mut self, x: &[f64]) {
        let (d, k) = (self.dim, self.k);
        if self.diagonal {
            diag_probs(
                d,
                k,
                x,
                &self.means,
                &self.factors,
                &self.log_norm,
                &mut self.scratch,
            );
        } else if !self.blocks.is_empty() {
            dispatch_dim!(d, full_probs_blocks(x, &self.blocks, &mut self.scratch));
        } else {
            full_probs(
                d,
                k,
                x,
                &self.means,
                &self.factors,
                &self.log_norm,
                &mut self.scratch,
            );
        }
    }
}

fn all_finite(x: &[f64]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// `ln w + ln N(x)` of the [`LANES`] components of one SoA block: straight-line code over
/// `[f64; LANES]`, which the compiler turns into SIMD arithmetic.
#[inline(always)]
pub(crate) fn block_lanes<const D: usize>(d: usize, x: &[f64], blk: &[f64]) -> [f64; LANES] {
    let len = block_len(D);
    if D == 0 || d != D || x.len() < D || blk.len() < len {
        return [f64::NAN; LANES];
    }
    let blk = &blk[..len];
    let tri = D * (D + 1) / 2;
    let at = |t: usize, l: usize| blk[t * LANES + l];
    let mut diff = [[0.0f64; LANES]; D];
    for i in 0..D {
        for l in 0..LANES {
            diff[i][l] = x[i] - at(i, l);
        }
    }
    let mut q = [0.0f64; LANES];
    for j in 0..D {
        let mut y = [0.0f64; LANES];
        for i in 0..=j {
            let t = D + j * (j + 1) / 2 + i;
            for l in 0..LANES {
                y[l] += diff[i][l] * at(t, l);
            }
        }
        for l in 0..LANES {
            q[l] += y[l] * y[l];
        }
    }
    let mut out = [0.0f64; LANES];
    for l in 0..LANES {
        out[l] = at(D + tri, l) - 0.5 * q[l];
    }
    out
}

/// [`block_lanes`] for every block into `out`.
#[inline]
fn full_probs_blocks<const D: usize>(d: usize, x: &[f64], blocks: &[f64], out: &mut [f64]) {
    if D == 0 || d != D || x.len() < D {
        return;
    }
    for (blk, out) in blocks
        .chunks_exact(block_len(D))
        .zip(out.chunks_exact_mut(LANES))
    {
        out.copy_from_slice(&block_lanes::<D>(D, x, blk));
    }
}

/// Log-sum-exp of one block's lanes (padding lanes are `-inf`) and the posteriors
/// `exp(v - lse)`. As [`lse_in_place`]: when the maximum is `-inf` or NaN, it is returned with
/// the lanes unchanged.
#[inline(always)]
fn lse_lanes(v: [f64; LANES]) -> (f64, [f64; LANES]) {
    let mx = |a: f64, b: f64| if a > b { a } else { b };
    let m = mx(mx(v[0], v[1]), mx(v[2], v[3]));
    if m == f64::NEG_INFINITY || m.is_nan() {
        return (m, v);
    }
    // Not [`exp_nonpos_lanes`]: for one block, scalar lanes overlap in the pipeline anyway and
    // the padding lane costs a predicted branch; the packed form measured slower at M = 3.
    let mut e = [
        exp_nonpos_estrin(v[0] - m),
        exp_nonpos_estrin(v[1] - m),
        exp_nonpos_estrin(v[2] - m),
        exp_nonpos_estrin(v[3] - m),
    ];
    let s = (e[0] + e[1]) + (e[2] + e[3]);
    let inv = 1.0 / s;
    for x in &mut e {
        *x *= inv;
    }
    (m + s.ln(), e)
}

/// Full covariance with a dimension known only at run time (`d > MAX_FIXED`).
#[inline]
fn full_probs(
    d: usize,
    k: usize,
    x: &[f64],
    means: &[f64],
    factors: &[f64],
    log_norm: &[f64],
    out: &mut [f64],
) {
    if x.len() < d || means.len() < k * d || factors.len() < k * d * d || out.len() < k {
        return;
    }
    for c in 0..k {
        let mu = &means[c * d..(c + 1) * d];
        let u = &factors[c * d * d..(c + 1) * d * d];
        let mut q = 0.0;
        // y_j = sum_{i <= j} (x_i - mu_i) U_ij, accumulated column by column (no scratch).
        for j in 0..d {
            let mut y = 0.0;
            for i in 0..=j {
                y += (x[i] - mu[i]) * u[i * d + j];
            }
            q += y * y;
        }
        out[c] = log_norm[c] - 0.5 * q;
    }
}
#[inline]
fn diag_probs(
    d: usize,
    k: usize,
    x: &[f64],
    means: &[f64],
    factors: &[f64],
    log_norm: &[f64],
    out: &mut [f64],
) {
    if x.len() < d || means.len() < k * d || factors.len() < k * d || out.len() < k {
        return;
    }
    for c in 0..k {
        let mut q = 0.0;
        for i in 0..d {
            let y = (x[i] - means[c * d + i]) * factors[c * d + i];
            q += y * y;
        }
        out[c] = log_norm[c] - 0.5 * q;
    }
}

/// `ln sum exp(v[..k])`; with `normalise`, also turns `v[..k]` into `exp(v - lse)`. `v` is
/// padded to a multiple of [`LANES`] with `-inf` (which contributes exactly 0).
#[inline]
fn lse_in_place(v: &mut [f64], k: usize, normalise: bool) -> f64 {
    let mut m = f64::NEG_INFINITY;
    for &x in &v[..k.min(v.len())] {
        m = if x > m { x } else { m };
    }
    if m == f64::NEG_INFINITY || m.is_nan() {
        return m;
    }
    let mut acc = [0.0f64; LANES];
    for chunk in v.chunks_exact_mut(LANES) {
        let e = exp_nonpos_lanes(std::array::from_fn(|l| chunk[l] - m));
        if normalise {
            chunk.copy_from_slice(&e);
        }
        for l in 0..LANES {
            acc[l] += e[l];
        }
    }
    let s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    if normalise {
        let inv = 1.0 / s;
        let (head, pad) = v.split_at_mut(k.min(v.len()));
        head.iter_mut().for_each(|x| *x *= inv);
        // Padding lanes must stay `-inf`: the diagonal path does not rewrite them.
        pad.fill(f64::NEG_INFINITY);
    }
    m + s.ln()
}
