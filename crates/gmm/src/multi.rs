//! Several mixtures of one dimension scored on the same sample in one pass: what a classifier
//! with one mixture per class calls every cycle.
//!
//! All components of all mixtures are laid out together in structure-of-arrays blocks of
//! [`LANES`], so five phases of three components are four SIMD passes instead of five half-empty
//! ones, and the exponentials of every mixture's log-sum-exp are taken four at a time across
//! mixtures. Full and diagonal covariances up to [`MAX_FIXED`] dimensions take this path when
//! every mixture has the same covariance type; anything else is scored mixture by mixture with
//! [`Scorer`], with the same contract.

use crate::GmmError;
use crate::kernels::MAX_FIXED;
use crate::linalg::exp_nonpos_lanes;
use crate::model::Gmm;
use crate::scorer::{LANES, LN_2PI, Scorer, block_lanes, block_len};

#[derive(Clone, Debug)]
enum Layout {
    /// Per block: means (`d x LANES`), the packed upper triangle of `U` column by column
    /// (`d(d+1)/2 x LANES`), log-normalisers (`LANES`): the layout of [`Scorer`]'s blocks.
    Full(Vec<f64>),
    /// Per block: means (`d x LANES`), diagonal precision factors (`d x LANES`),
    /// log-normalisers (`LANES`).
    Diag(Vec<f64>),
    /// Mixed covariance types or a large dimension: one scorer per mixture.
    Each(Vec<Scorer>),
}

/// Scores one raw sample against several mixtures of the same dimension, without allocating.
///
/// `log_likelihoods(x, out)` writes `ln p_k(x)` of every mixture `k` into `out`. Contract for
/// bad input (never a panic, never an allocation): a wrong length of `x` or `out`, or any NaN or
/// infinite value in `x`, returns `false` and fills `out` (when its length is right) with NaN; a
/// finite sample however far from every component gives finite, very negative values.
/// `Clone + Send + Sync`; clone one per thread.
#[derive(Clone, Debug)]
pub struct MultiScorer {
    dim: usize,
    /// Component range `[start, end)` of each mixture in the concatenated order.
    ranges: Vec<(usize, usize)>,
    layout: Layout,
    /// The common number of components of every mixture, or 0 when they differ.
    uniform: usize,
    /// Per component slot (padded to a multiple of [`LANES`] with -inf): its log-probability,
    /// then its exponential.
    scratch: Vec<f64>,
}

impl MultiScorer {
    /// Precomputes the blocks (allocates once).
    ///
    /// # Errors
    /// [`GmmError::InvalidParam`] for an empty list, [`GmmError::DimMismatch`] when the
    /// mixtures' dimensions differ.
    pub fn new(models: &[&Gmm]) -> Result<MultiScorer, GmmError> {
        let Some(first) = models.first() else {
            return Err(GmmError::InvalidParam {
                name: "models",
                value: "[]".into(),
                expected: "at least one mixture",
            });
        };
        let d = first.dim();
        for (index, m) in models.iter().enumerate() {
            if m.dim() != d {
                return Err(GmmError::DimMismatch {
                    index,
                    expected: d,
                    got: m.dim(),
                });
            }
        }
        let mut ranges = Vec::with_capacity(models.len());
        let mut total = 0;
        for m in models {
            ranges.push((total, total + m.n_components()));
            total += m.n_components();
        }
        let slots = total.div_ceil(LANES) * LANES;
        let all_diag = models.iter().all(|m| m.is_diagonal());
        let all_full = models.iter().all(|m| !m.is_diagonal());
        let layout = if (1..=MAX_FIXED).contains(&d) && (all_diag || all_full) {
            let comps: Vec<(&Gmm, usize)> = models
                .iter()
                .flat_map(|m| (0..m.n_components()).map(move |c| (*m, c)))
                .collect();
            let blocks = pack(d, all_diag, &comps);
            if all_diag {
                Layout::Diag(blocks)
            } else {
                Layout::Full(blocks)
            }
        } else {
            Layout::Each(models.iter().map(|m| m.scorer()).collect())
        };
        let uniform = if models
            .iter()
            .all(|m| m.n_components() == first.n_components())
        {
            first.n_components()
        } else {
            0
        };
        Ok(MultiScorer {
            dim: d,
            ranges,
            layout,
            uniform,
            scratch: vec![f64::NEG_INFINITY; slots],
        })
    }

    /// Sample dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of mixtures.
    pub fn n_models(&self) -> usize {
        self.ranges.len()
    }

    /// `ln p_k(x)` for every mixture into `out`; see the type docs for bad input.
    ///
    /// Always inlined, so that a caller compiled for a wider instruction set (the online
    /// classifier's AVX2 build) compiles it for that set too.
    #[inline(always)]
    pub fn log_likelihoods(&mut self, x: &[f64], out: &mut [f64]) -> bool {
        if out.len() != self.ranges.len() {
            return false;
        }
        if x.len() != self.dim || !x.iter().all(|v| v.is_finite()) {
            out.fill(f64::NAN);
            return false;
        }
        let d = self.dim;
        match &mut self.layout {
            Layout::Each(scorers) => {
                for (o, s) in out.iter_mut().zip(scorers.iter_mut()) {
                    *o = s.log_likelihood(x);
                }
                return true;
            }
            Layout::Full(blocks) => {
                crate::kernels::dispatch_dim!(d, full_blocks(x, blocks, &mut self.scratch))
            }
            Layout::Diag(blocks) => {
                crate::kernels::dispatch_dim!(d, diag_blocks(x, blocks, &mut self.scratch))
            }
        }
        // Mixtures of equally many components (the usual case) take a path unrolled for that
        // count; it does exactly the general path's arithmetic.
        match self.uniform {
            1 => lse_uniform::<1>(&mut self.scratch, out),
            2 => lse_uniform::<2>(&mut self.scratch, out),
            3 => lse_uniform::<3>(&mut self.scratch, out),
            4 => lse_uniform::<4>(&mut self.scratch, out),
            _ => lse_ranges(&self.ranges, &mut self.scratch, out),
        }
        true
    }
}

/// Each mixture's log-sum-exp over its slots `ranges[k]` of `scratch` into `out[k]` (general
/// component counts): the slots are shifted by the mixture's maximum (contiguous ranges, no
/// lookups), every slot is exponentiated four at a time (padding stays -inf and gives 0), then
/// one sum and one logarithm per mixture. The sum is `1 + Σ` over the slots other than the
/// (first) maximum, whose exponential is exactly 1: that slot is set to -inf before the
/// exponentials, so it adds an exact 0 in its place.
#[inline(always)]
fn lse_ranges(ranges: &[(usize, usize)], scratch: &mut [f64], out: &mut [f64]) {
    for (k, &(a, b)) in ranges.iter().enumerate() {
        let v = &mut scratch[a..b];
        let (m, best) = max_and_index(v);
        out[k] = m;
        if m.is_finite() {
            v.iter_mut().for_each(|x| *x -= m);
            v[best] = f64::NEG_INFINITY;
        }
    }
    for chunk in scratch.chunks_exact_mut(LANES) {
        let e = exp_nonpos_lanes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        chunk.copy_from_slice(&e);
    }
    // Sums (each ≥ 1), then their logarithms four at a time.
    for first in (0..out.len()).step_by(LANES) {
        let count = (out.len() - first).min(LANES);
        let mut sums = [1.0; LANES];
        for l in 0..count {
            let (a, b) = ranges[first + l];
            let mut s = 1.0;
            for &e in &scratch[a..b] {
                s += e;
            }
            sums[l] = s;
        }
        add_logs(&mut out[first..first + count], sums);
    }
}

/// The maximum of `v` (NaN counts as -inf; -inf for an empty or all -inf `v`) and the index of
/// its first occurrence (0 when there is none).
#[inline(always)]
fn max_and_index(v: &[f64]) -> (f64, usize) {
    let (mut m, mut i) = (f64::NEG_INFINITY, 0);
    for c in 0..v.len() {
        if v[c] > m {
            m = v[c];
            i = c;
        }
    }
    (m, i)
}

/// [`lse_ranges`] when every mixture has `M` components (mixture `k` in slots `kM..(k+1)M`),
/// unrolled; the same result bit for bit. Only the `M − 1` slots other than each mixture's
/// maximum are exponentiated: they are gathered, in order, into the first `n(M − 1)` slots,
/// so five mixtures of three components take three four-lane exponentials instead of four.
/// With `M = 1` the log-sum-exp is the slot itself (`ln 1 = 0` exactly), so no exponential or
/// logarithm is taken.
#[inline(always)]
fn lse_uniform<const M: usize>(scratch: &mut [f64], out: &mut [f64]) {
    let n = out.len();
    if M == 0 || scratch.len() < n * M {
        return;
    }
    if M == 1 {
        for k in 0..n {
            // As the general path's maximum: NaN counts as -inf.
            out[k] = if scratch[k] > f64::NEG_INFINITY {
                scratch[k]
            } else {
                f64::NEG_INFINITY
            };
        }
        return;
    }
    let o = M - 1;
    for k in 0..n {
        // Read the mixture's slots before writing its others: slot `k·o + j` never lies
        // beyond slot `k·M + j`, so nothing unread is overwritten.
        let mut v = [0.0; M];
        v.copy_from_slice(&scratch[k * M..(k + 1) * M]);
        let (m, best) = max_and_index(&v);
        out[k] = m;
        // Shifting by a non-finite maximum is skipped, as on the general path.
        let shift = if m.is_finite() { m } else { 0.0 };
        for j in 0..o {
            let x = if j < best { v[j] } else { v[j + 1] };
            scratch[k * o + j] = x - shift;
        }
    }
    let used = n * o;
    let padded = used.div_ceil(LANES) * LANES;
    for c in used..padded.min(scratch.len()) {
        scratch[c] = f64::NEG_INFINITY;
    }
    for c in (0..padded).step_by(LANES) {
        let x = &scratch[c..c + LANES];
        let e = exp_nonpos_lanes([x[0], x[1], x[2], x[3]]);
        scratch[c..c + LANES].copy_from_slice(&e);
    }
    for first in (0..n).step_by(LANES) {
        let count = (n - first).min(LANES);
        let mut sums = [1.0; LANES];
        for l in 0..count {
            let v = &scratch[(first + l) * o..(first + l + 1) * o];
            let mut s = 1.0;
            for j in 0..o {
                s += v[j];
            }
            sums[l] = s;
        }
        add_logs(&mut out[first..first + count], sums);
    }
}

/// `out[l] += ln sums[l]` for the finite maxima in `out` (a mixture with no finite slot stays
/// `-inf` or NaN).
#[inline(always)]
fn add_logs(out: &mut [f64], sums: [f64; LANES]) {
    let logs = ln_lanes(sums);
    for l in 0..out.len().min(LANES) {
        if out[l].is_finite() {
            out[l] += logs[l];
        }
    }
}

/// `ln x` of four positive, normal values at once (fdlibm's `__ieee754_log` reduction and
/// polynomial, branch-free so that it vectorises; within 1 ulp of libm for every positive
/// normal input, which the tests check).
#[inline(always)]
fn ln_lanes(x: [f64; LANES]) -> [f64; LANES] {
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // fdlibm ln2_hi
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // ln2 - ln2_hi
    // fdlibm's Lg1..Lg7 (e_log.c), bit for bit.
    const LG: [f64; 7] = [
        f64::from_bits(0x3fe5_5555_5555_5593),
        f64::from_bits(0x3fd9_9999_9997_fa04),
        f64::from_bits(0x3fd2_4924_9422_9359),
        f64::from_bits(0x3fcc_71c5_1d8e_78af),
        f64::from_bits(0x3fc7_4664_96cb_03de),
        f64::from_bits(0x3fc3_9a09_d078_c69f),
        f64::from_bits(0x3fc2_f112_df3e_5244),
    ];
    // Shift the mantissa into [sqrt(2)/2, sqrt(2)) and move the rest into the exponent k.
    const SQRT_HALF_BITS: u64 = 0x3fe6_a09e_667f_3bcd;
    const ONE_BITS: u64 = 0x3ff0_0000_0000_0000;
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    const TWO_52_BITS: u64 = 0x4330_0000_0000_0000;
    // A plain loop, not `array::from_fn` (see `exp_nonpos_lanes`).
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let ix = x[l].to_bits().wrapping_add(ONE_BITS - SQRT_HALF_BITS);
        // The exponent bits as the low mantissa bits of 2^52, minus 2^52 + 1023: exact, and
        // it vectorises (packed i64 -> f64 needs AVX-512).
        let k = f64::from_bits((ix >> 52) | TWO_52_BITS) - (TWO_52 + 1023.0);
        let m = f64::from_bits((ix & 0x000f_ffff_ffff_ffff) + SQRT_HALF_BITS);
        let f = m - 1.0;
        let hfsq = 0.5 * f * f;
        let s = f / (2.0 + f);
        let z = s * s;
        let w = z * z;
        let t1 = w * (LG[1] + w * (LG[3] + w * LG[5]));
        let t2 = z * (LG[0] + w * (LG[2] + w * (LG[4] + w * LG[6])));
        let r = t2 + t1;
        out[l] = s * (hfsq + r) + k * LN2_LO - hfsq + f + k * LN2_HI;
    }
    out
}

/// One component's mean, precision factor and log-normaliser.
type Lane = (Vec<f64>, Vec<f64>, f64);

/// SoA blocks of the given components (padding lanes: zero factors, `-inf` log-normaliser).
fn pack(d: usize, diag: bool, comps: &[(&Gmm, usize)]) -> Vec<f64> {
    let n_blocks = comps.len().div_ceil(LANES);
    let per = if diag { d } else { d * (d + 1) / 2 };
    let mut out = Vec::with_capacity(n_blocks * (d + per + 1) * LANES);
    for b in 0..n_blocks {
        let lanes: Vec<Option<Lane>> = (0..LANES)
            .map(|l| {
                comps.get(b * LANES + l).map(|&(m, c)| {
                    let (u, log_det) = m.raw_precision_factor(c);
                    let log_norm = m.weights()[c].ln() - 0.5 * d as f64 * LN_2PI + log_det;
                    (m.component_mean(c), u, log_norm)
                })
            })
            .collect();
        for i in 0..d {
            out.extend(
                lanes
                    .iter()
                    .map(|x| x.as_ref().map_or(0.0, |(mu, _, _)| mu[i])),
            );
        }
        if diag {
            for i in 0..d {
                out.extend(
                    lanes
                        .iter()
                        .map(|x| x.as_ref().map_or(0.0, |(_, u, _)| u[i * d + i])),
                );
            }
        } else {
            for j in 0..d {
                for i in 0..=j {
                    out.extend(
                        lanes
                            .iter()
                            .map(|x| x.as_ref().map_or(0.0, |(_, u, _)| u[i * d + j])),
                    );
                }
            }
        }
        out.extend(
            lanes
                .iter()
                .map(|x| x.as_ref().map_or(f64::NEG_INFINITY, |(_, _, n)| *n)),
        );
    }
    out
}

/// Component log-probabilities of full-covariance blocks (the scorer's layout and kernel),
/// [`LANES`] per pass.
#[inline(always)]
fn full_blocks<const D: usize>(d: usize, x: &[f64], blocks: &[f64], out: &mut [f64]) {
    if D == 0 || d != D || x.len() < D {
        return;
    }
    // Index loops rather than zipped iterators throughout the online path: `Zip::new` is a
    // function the inliner may leave out of line, and then an AVX2 caller runs it in the
    // baseline build.
    let len = block_len(D);
    for b in 0..(blocks.len() / len).min(out.len() / LANES) {
        let o = block_lanes::<D>(d, x, &blocks[b * len..(b + 1) * len]);
        out[b * LANES..(b + 1) * LANES].copy_from_slice(&o);
    }
}

/// Component log-probabilities of diagonal blocks, [`LANES`] per pass.
#[inline(always)]
fn diag_blocks<const D: usize>(d: usize, x: &[f64], blocks: &[f64], out: &mut [f64]) {
    if D == 0 || d != D || x.len() < D {
        return;
    }
    let len = (2 * D + 1) * LANES;
    for b in 0..(blocks.len() / len).min(out.len() / LANES) {
        let blk = &blocks[b * len..(b + 1) * len];
        let out = &mut out[b * LANES..(b + 1) * LANES];
        let at = |t: usize, l: usize| blk[t * LANES + l];
        let mut q = [0.0f64; LANES];
        for i in 0..D {
            for l in 0..LANES {
                let y = (x[i] - at(i, l)) * at(D + i, l);
                q[l] += y * y;
            }
        }
        for l in 0..LANES {
            out[l] = at(2 * D, l) - 0.5 * q[l];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CovarianceType, GmmParams};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn data(d: usize, n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n * d)
            .map(|i| {
                // Three clusters per channel, so several components have work to do.
                let c = rng.random_range(0..3) as f64 * 4.0;
                rng.random_range(-1.0..1.0) + c + (i % d) as f64 * (seed as f64)
            })
            .collect()
    }

    fn fit(d: usize, k: usize, cov: CovarianceType, seed: u64) -> Gmm {
        GmmParams::new(k)
            .covariance_type(cov)
            .seed(seed)
            .fit(&data(d, 300, seed), d)
            .unwrap()
            .model
    }

    #[test]
    fn matches_each_mixture_scored_alone() {
        for cov in [
            CovarianceType::Full,
            CovarianceType::Diag,
            CovarianceType::Spherical,
        ] {
            for d in [1usize, 3, 6, 9] {
                // Component counts that leave every remainder mod 4 across the mixtures.
                let models: Vec<Gmm> = [1usize, 2, 3, 4, 5]
                    .iter()
                    .enumerate()
                    .map(|(i, &k)| fit(d, k, cov, i as u64 + 1))
                    .collect();
                let refs: Vec<&Gmm> = models.iter().collect();
                let mut ms = MultiScorer::new(&refs).unwrap();
                assert_eq!(ms.n_models(), 5);
                let probe = data(d, 50, 99);
                let mut out = [0.0; 5];
                for x in probe.chunks_exact(d) {
                    assert!(ms.log_likelihoods(x, &mut out));
                    for (k, m) in models.iter().enumerate() {
                        let want = m.score_samples(x)[0];
                        assert!(
                            (out[k] - want).abs() <= 1e-10 * want.abs().max(1.0),
                            "{cov:?} d={d} k={k}: {} vs {want}",
                            out[k]
                        );
                    }
                }
                // Far from everything: finite, very negative.
                let far = vec![1e6; d];
                assert!(ms.log_likelihoods(&far, &mut out));
                assert!(out.iter().all(|v| v.is_finite() && *v < -1e6));
            }
        }
    }

    /// Five mixtures of `m` components each (1..=4 take the unrolled path) give bit for bit
    /// what the general path gives, and agree with each mixture scored alone.
    #[test]
    fn equal_component_counts_match_the_general_path() {
        for cov in [CovarianceType::Full, CovarianceType::Diag] {
            for m in 1..=5usize {
                let models: Vec<Gmm> = (0..5).map(|i| fit(6, m, cov, i as u64 + 7)).collect();
                let refs: Vec<&Gmm> = models.iter().collect();
                let mut fast = MultiScorer::new(&refs).unwrap();
                assert_eq!(fast.uniform, m);
                let mut general = fast.clone();
                general.uniform = 0;
                let (mut a, mut b) = ([0.0; 5], [0.0; 5]);
                for x in data(6, 100, 5).chunks_exact(6) {
                    assert!(fast.log_likelihoods(x, &mut a));
                    assert!(general.log_likelihoods(x, &mut b));
                    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{cov:?} m={m}");
                    for (k, g) in models.iter().enumerate() {
                        let want = g.score_samples(x)[0];
                        assert!((a[k] - want).abs() <= 1e-10 * want.abs().max(1.0));
                    }
                }
            }
        }
    }

    #[test]
    fn ln_lanes_is_within_one_ulp_of_libm() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let ulp = |a: f64, b: f64| (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs();
        let mut xs: Vec<f64> = vec![1.0, 1.0 + f64::EPSILON, 2.0, 0.5, 1e-300, 1e300, 64.0];
        xs.extend((0..20_000).map(|_| rng.random_range(1.0..100.0)));
        xs.extend((0..20_000).map(|_| 10f64.powf(rng.random_range(-300.0..300.0))));
        for c in xs.chunks(LANES) {
            let mut v = [1.0; LANES];
            v[..c.len()].copy_from_slice(c);
            let got = ln_lanes(v);
            for l in 0..c.len() {
                let want = v[l].ln();
                assert!(
                    ulp(got[l], want) <= 1 || (got[l] - want).abs() < 1e-300,
                    "ln({}) = {} vs {want}",
                    v[l],
                    got[l]
                );
            }
        }
    }

    #[test]
    fn many_mixtures() {
        let models: Vec<Gmm> = (0..70)
            .map(|i| fit(2, 1 + i % 3, CovarianceType::Full, i as u64 + 1))
            .collect();
        let refs: Vec<&Gmm> = models.iter().collect();
        let mut ms = MultiScorer::new(&refs).unwrap();
        let mut out = vec![0.0; 70];
        let x = [0.5, 1.5];
        assert!(ms.log_likelihoods(&x, &mut out));
        for (k, m) in models.iter().enumerate() {
            let want = m.score_samples(&x)[0];
            assert!(
                (out[k] - want).abs() <= 1e-10 * want.abs().max(1.0),
                "k={k}"
            );
        }
    }

    #[test]
    fn bad_input_is_nan_and_mixed_dimensions_are_refused() {
        let a = fit(3, 2, CovarianceType::Full, 1);
        let b = fit(3, 2, CovarianceType::Diag, 2);
        let c = fit(4, 2, CovarianceType::Full, 3);
        // Mixed covariance types: scored one by one, same contract.
        let mut ms = MultiScorer::new(&[&a, &b]).unwrap();
        let mut out = [0.0; 2];
        assert!(!ms.log_likelihoods(&[1.0, f64::NAN, 0.0], &mut out));
        assert!(out.iter().all(|v| v.is_nan()));
        assert!(!ms.log_likelihoods(&[1.0, 0.0], &mut out));
        assert!(!ms.log_likelihoods(&[1.0, 0.0, 0.0], &mut [0.0; 3]));
        assert!(ms.log_likelihoods(&[1.0, 0.0, 0.0], &mut out));
        assert_eq!(
            MultiScorer::new(&[&a, &c]).unwrap_err(),
            GmmError::DimMismatch {
                index: 1,
                expected: 3,
                got: 4
            }
        );
        assert!(matches!(
            MultiScorer::new(&[]),
            Err(GmmError::InvalidParam { name: "models", .. })
        ));
    }
}
