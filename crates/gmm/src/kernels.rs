//! The hot loops of EM and k-means over column-major (one slice per channel) data.
//!
//! Each kernel is written once, generic over a const dimension `D`, and dispatched for
//! `D = 1..=8` so loops over channels unroll and the loop over samples vectorises. `D = 0` means
//! "dimension known only at run time" and is the general fallback for larger models.

/// Calls `$f::<D>($dim, args...)` with `D` fixed for dims 1..=8 and `D = 0` otherwise.
macro_rules! dispatch_dim {
    ($dim:expr, $f:ident ( $($arg:expr),* $(,)? )) => {
        match $dim {
            1 => $f::<1>(1, $($arg),*),
            2 => $f::<2>(2, $($arg),*),
            3 => $f::<3>(3, $($arg),*),
            4 => $f::<4>(4, $($arg),*),
            5 => $f::<5>(5, $($arg),*),
            6 => $f::<6>(6, $($arg),*),
            7 => $f::<7>(7, $($arg),*),
            8 => $f::<8>(8, $($arg),*),
            d => $f::<0>(d, $($arg),*),
        }
    };
}
pub(crate) use dispatch_dim;

/// Largest dimension with a fixed-size fast path.
pub(crate) const MAX_FIXED: usize = 8;

/// `out[s] = c - 0.5 |U^T (x_s - mean)|^2` for every sample `s` (full precision factor `U`,
/// upper triangular, row-major `d x d`). `xt` holds `d` columns of `n` samples.
pub(crate) fn log_prob_full(
    d: usize,
    xt: &[f64],
    n: usize,
    mean: &[f64],
    u: &[f64],
    c: f64,
    out: &mut [f64],
) {
    dispatch_dim!(d, log_prob_full_d(xt, n, mean, u, c, out))
}

fn log_prob_full_d<const D: usize>(
    d: usize,
    xt: &[f64],
    n: usize,
    mean: &[f64],
    u: &[f64],
    c: f64,
    out: &mut [f64],
) {
    if xt.len() < d * n || mean.len() < d || u.len() < d * d || out.len() < n {
        return;
    }
    let out = &mut out[..n];
    if D == 0 {
        let mut y = vec![0.0; d];
        for (s, o) in out.iter_mut().enumerate() {
            y.iter_mut().for_each(|v| *v = 0.0);
            for i in 0..d {
                let di = xt[i * n + s] - mean[i];
                for j in i..d {
                    y[j] += di * u[i * d + j];
                }
            }
            let q: f64 = y.iter().map(|v| v * v).sum();
            *o = c - 0.5 * q;
        }
        return;
    }
    let cols: [&[f64]; D] = std::array::from_fn(|i| &xt[i * n..(i + 1) * n]);
    let mu: [f64; D] = std::array::from_fn(|i| mean[i]);
    let uu: [[f64; D]; D] = std::array::from_fn(|i| std::array::from_fn(|j| u[i * D + j]));
    for (s, o) in out.iter_mut().enumerate() {
        let dv: [f64; D] = std::array::from_fn(|i| cols[i][s] - mu[i]);
        *o = c - 0.5 * quad_upper(&dv, &uu);
    }
}

/// `|U^T d|^2` for an upper-triangular `U` of fixed size `D >= 1`, as
/// `y_j = sum_{i <= j} d_i U_ij`, `sum_j y_j^2`. The sums start from their first term rather
/// than from `0.0 + ...` (an addition the compiler must keep, for the sign of zero): the same
/// value with `D` fewer additions.
#[inline(always)]
pub(crate) fn quad_upper<const D: usize>(dv: &[f64; D], uu: &[[f64; D]; D]) -> f64 {
    if D == 0 {
        return 0.0;
    }
    let mut y: [f64; D] = std::array::from_fn(|j| dv[0] * uu[0][j]);
    for i in 1..D {
        for j in i..D {
            y[j] += dv[i] * uu[i][j];
        }
    }
    let mut q = y[0] * y[0];
    for j in 1..D {
        q += y[j] * y[j];
    }
    q
}

/// As [`log_prob_full`] for a diagonal precision factor `p` (length `d`).
pub(crate) fn log_prob_diag(
    d: usize,
    xt: &[f64],
    n: usize,
    mean: &[f64],
    p: &[f64],
    c: f64,
    out: &mut [f64],
) {
    dispatch_dim!(d, log_prob_diag_d(xt, n, mean, p, c, out))
}

fn log_prob_diag_d<const D: usize>(
    d: usize,
    xt: &[f64],
    n: usize,
    mean: &[f64],
    p: &[f64],
    c: f64,
    out: &mut [f64],
) {
    if xt.len() < d * n || mean.len() < d || p.len() < d || out.len() < n {
        return;
    }
    let out = &mut out[..n];
    out.iter_mut().for_each(|o| *o = 0.0);
    // Channel by channel: each pass is a plain vectorisable loop over samples.
    for i in 0..d {
        let col = &xt[i * n..(i + 1) * n];
        let (m, pi) = (mean[i], p[i]);
        for (o, x) in out.iter_mut().zip(col) {
            let y = (x - m) * pi;
            *o += y * y;
        }
    }
    for o in out.iter_mut() {
        *o = c - 0.5 * *o;
    }
}

/// k-means assignment: nearest of `k` centres (row-major `k x d`) for every sample; returns the
/// inertia. `best` is scratch of length `n`.
pub(crate) fn assign(
    d: usize,
    xt: &[f64],
    n: usize,
    centers: &[f64],
    labels: &mut [u32],
    best: &mut [f64],
) -> f64 {
    dispatch_dim!(d, assign_d(xt, n, centers, labels, best))
}

fn assign_d<const D: usize>(
    d: usize,
    xt: &[f64],
    n: usize,
    centers: &[f64],
    labels: &mut [u32],
    best: &mut [f64],
) -> f64 {
    if xt.len() < d * n || labels.len() < n || best.len() < n || d == 0 {
        return f64::NAN;
    }
    let k = centers.len() / d;
    let (labels, best) = (&mut labels[..n], &mut best[..n]);
    best.iter_mut().for_each(|b| *b = f64::INFINITY);
    labels.iter_mut().for_each(|l| *l = 0);
    if D == 0 {
        for c in 0..k {
            let ctr = &centers[c * d..(c + 1) * d];
            let cl = c as u32;
            for s in 0..n {
                let mut dist = 0.0;
                for i in 0..d {
                    let t = xt[i * n + s] - ctr[i];
                    dist += t * t;
                }
                if dist < best[s] {
                    best[s] = dist;
                    labels[s] = cl;
                }
            }
        }
        return crate::linalg::sum(best);
    }
    // Blocks of samples, all centres per block: the block's best distances and labels stay in
    // L1 instead of streaming through memory once per centre.
    const B: usize = 256;
    let mut start = 0;
    while start < n {
        let len = B.min(n - start);
        let cols: [&[f64]; D] = std::array::from_fn(|i| &xt[i * n + start..i * n + start + len]);
        let bb = &mut best[start..start + len];
        // Labels as f64 while selecting, so the label select uses the distance comparison's
        // mask as is (a u32 select would need the mask narrowed every time).
        let mut lf = [0.0f64; B];
        let lf = &mut lf[..len];
        for c in 0..k {
            let cc: [f64; D] = std::array::from_fn(|i| centers[c * D + i]);
            let cl = c as f64;
            for s in 0..len {
                let t0 = cols[0][s] - cc[0];
                let mut dist = t0 * t0;
                for i in 1..D {
                    let t = cols[i][s] - cc[i];
                    dist += t * t;
                }
                let better = dist < bb[s];
                bb[s] = if better { dist } else { bb[s] };
                lf[s] = if better { cl } else { lf[s] };
            }
        }
        for (l, f) in labels[start..start + len].iter_mut().zip(lf.iter()) {
            *l = *f as u32;
        }
        start += len;
    }
    crate::linalg::sum(best)
}

/// k-means++ candidate potential: `out[s] = min(|x_s - ctr|^2, closest[s])`, returns the sum.
pub(crate) fn min_dist(
    d: usize,
    xt: &[f64],
    n: usize,
    ctr: &[f64],
    closest: &[f64],
    out: &mut [f64],
) -> f64 {
    dispatch_dim!(d, min_dist_d(xt, n, ctr, closest, out))
}

fn min_dist_d<const D: usize>(
    d: usize,
    xt: &[f64],
    n: usize,
    ctr: &[f64],
    closest: &[f64],
    out: &mut [f64],
) -> f64 {
    if xt.len() < d * n || ctr.len() < d || closest.len() < n || out.len() < n {
        return f64::NAN;
    }
    let (closest, out) = (&closest[..n], &mut out[..n]);
    if D == 0 {
        for s in 0..n {
            let mut dist = 0.0;
            for i in 0..d {
                let t = xt[i * n + s] - ctr[i];
                dist += t * t;
            }
            out[s] = if dist < closest[s] { dist } else { closest[s] };
        }
    } else {
        let cols: [&[f64]; D] = std::array::from_fn(|i| &xt[i * n..(i + 1) * n]);
        let cc: [f64; D] = std::array::from_fn(|i| ctr[i]);
        for s in 0..n {
            let mut dist = 0.0;
            for i in 0..D {
                let t = cols[i][s] - cc[i];
                dist += t * t;
            }
            out[s] = if dist < closest[s] { dist } else { closest[s] };
        }
    }
    crate::linalg::sum(out)
}

/// Samples per block of the fused EM pass: the block's columns, its `k` log-probabilities and
/// the centred / weighted copies stay in L1 (`k = 20`, `D = 6`: about 33 KiB).
pub(crate) const EM_BLOCK: usize = 128;

/// Sufficient statistics per component in [`em_pass_full`]: `R`, `T` (`d`), packed lower `S`.
pub(crate) const fn stats_len(d: usize) -> usize {
    1 + d + d * (d + 1) / 2
}

/// One fused E-step and M-step accumulation for full covariances, block by block.
///
/// For each sample `s` and component `c` (mean `m_c`, upper precision factor `U_c`, constant
/// `cst_c`) it computes `log p_cs = cst_c - 0.5 |U_c^T (x_s - m_c)|^2`, the per-sample
/// log-sum-exp into `lse[s]` and the responsibilities `r_cs = exp(log p_cs - lse_s)` (as
/// scikit-learn's `_e_step`), and accumulates about the E-step mean (`d = x_s - m_c`)
/// `R_c = sum r`, `T_c = sum r d` and `S_c = sum r d d^T` (lower triangle, packed row by row) into
/// `stats` (`k x stats_len(d)`), from which the caller forms scikit-learn's M-step. One pass
/// over the data per iteration; responsibilities never leave L1.
///
/// Returns false (and does nothing) when `d` has no fixed-size kernel or a buffer is too short;
/// `logp` is scratch of `k x EM_BLOCK`.
#[allow(unsafe_code)] // one call, guarded by the runtime check of the feature it needs
pub(crate) fn em_pass_full(d: usize, pass: EmPass<'_>) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `em_pass_full_avx2` requires nothing but AVX2, which this CPU has (checked
        // just above); its arguments are safe slices.
        return unsafe { em_pass_full_avx2(d, pass) };
    }
    em_pass_full_by_dim(d, pass)
}

/// The data and buffers of one [`em_pass_full`].
pub(crate) struct EmPass<'a> {
    /// `d` columns of `n` samples.
    pub(crate) xt: &'a [f64],
    pub(crate) n: usize,
    /// `k x d` means.
    pub(crate) means: &'a [f64],
    /// `k` upper precision factors, `d x d` each.
    pub(crate) prec: &'a [f64],
    /// Per component `ln w - d/2 ln 2 pi + ln det U`.
    pub(crate) cst: &'a [f64],
    /// Per-sample log-sum-exp (out).
    pub(crate) lse: &'a mut [f64],
    /// Scratch, `k x EM_BLOCK`.
    pub(crate) logp: &'a mut [f64],
    /// `k x stats_len(d)` sufficient statistics (out).
    pub(crate) stats: &'a mut [f64],
}

/// [`em_pass_full`] compiled for AVX2: the same operations in the same order, on 4-wide
/// registers instead of SSE2's 2-wide ones. AVX2 alone, not FMA, and Rust never contracts
/// `a * b + c` on its own, so the results are bit for bit the baseline build's (checked by
/// `scripts/bench_fit.sh` and the tests); the paper's sweep runs about 1.4x faster.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn em_pass_full_avx2(d: usize, pass: EmPass<'_>) -> bool {
    em_pass_full_by_dim(d, pass)
}

/// The fixed-size kernel for `d`; inlined into both builds of [`em_pass_full`].
#[inline(always)]
fn em_pass_full_by_dim(d: usize, pass: EmPass<'_>) -> bool {
    let EmPass {
        xt,
        n,
        means,
        prec,
        cst,
        lse,
        logp,
        stats,
    } = pass;
    match d {
        1 => em_pass_full_d::<1>(xt, n, means, prec, cst, lse, logp, stats),
        2 => em_pass_full_d::<2>(xt, n, means, prec, cst, lse, logp, stats),
        3 => em_pass_full_d::<3>(xt, n, means, prec, cst, lse, logp, stats),
        4 => em_pass_full_d::<4>(xt, n, means, prec, cst, lse, logp, stats),
        5 => em_pass_full_d::<5>(xt, n, means, prec, cst, lse, logp, stats),
        6 => em_pass_full_d::<6>(xt, n, means, prec, cst, lse, logp, stats),
        7 => em_pass_full_d::<7>(xt, n, means, prec, cst, lse, logp, stats),
        8 => em_pass_full_d::<8>(xt, n, means, prec, cst, lse, logp, stats),
        _ => false,
    }
}

/// Lanes of the scatter accumulation: four samples at a time (two SSE2 registers per
/// accumulator), so even the first rows, with one or two products, run several independent
/// addition chains.
const L: usize = 4;

/// Sum of four lanes in register order `(0, 1) (2, 3)`: one vertical addition, then one
/// horizontal (any other pairing costs shuffles).
#[inline(always)]
fn reduce4(a: [f64; L]) -> f64 {
    (a[0] + a[2]) + (a[1] + a[3])
}

/// Row `I` of the block's scatter: with `a = r dd_I`, `T_I += sum a` and `S_Ij += sum a dd_j`
/// for `j <= I` (`st` is one component's statistics, see [`stats_len`]). `a` is formed once per
/// chunk of samples and multiplied into the row's `I + 1` accumulators.
#[inline(always)]
fn scatter_row<const D: usize, const I: usize>(
    r: &[f64; EM_BLOCK],
    dd: &[[f64; EM_BLOCK]; D],
    st: &mut [f64],
) {
    if I >= D || st.len() < stats_len(D) {
        return;
    }
    let p = 1 + D + I * (I + 1) / 2;
    let (head, row) = st.split_at_mut(p);
    let (t, s) = (&mut head[1 + I], &mut row[..I + 1]);
    if I < 5 {
        scatter_lanes::<D, I, 4>(r, dd, t, s);
    } else {
        // Six or more products: two lanes are enough independent chains, and four would not
        // fit the sixteen SSE2 registers.
        scatter_lanes::<D, I, 2>(r, dd, t, s);
    }
}

#[inline(always)]
fn scatter_lanes<const D: usize, const I: usize, const W: usize>(
    r: &[f64; EM_BLOCK],
    dd: &[[f64; EM_BLOCK]; D],
    t: &mut f64,
    s: &mut [f64],
) {
    let mut tacc = [0.0f64; W];
    let mut acc = [[0.0f64; W]; MAX_FIXED];
    for ch in 0..EM_BLOCK / W {
        let a: [f64; W] = std::array::from_fn(|l| r[ch * W + l] * dd[I][ch * W + l]);
        for l in 0..W {
            tacc[l] += a[l];
        }
        for j in 0..=I {
            for l in 0..W {
                acc[j][l] += a[l] * dd[j][ch * W + l];
            }
        }
    }
    *t += reduce_lanes(tacc);
    for (sj, aj) in s.iter_mut().zip(&acc) {
        *sj += reduce_lanes(*aj);
    }
}

/// Sum of two or four lanes in register order (see [`reduce4`]).
#[inline(always)]
fn reduce_lanes<const W: usize>(a: [f64; W]) -> f64 {
    if W == 4 {
        (a[0] + a[2]) + (a[1] + a[3])
    } else {
        a.iter().sum()
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn em_pass_full_d<const D: usize>(
    xt: &[f64],
    n: usize,
    means: &[f64],
    prec: &[f64],
    cst: &[f64],
    lse: &mut [f64],
    logp: &mut [f64],
    stats: &mut [f64],
) -> bool {
    const B: usize = EM_BLOCK;
    let k = cst.len();
    let sl = stats_len(D);
    if k == 0
        || xt.len() < D * n
        || means.len() < k * D
        || prec.len() < k * D * D
        || lse.len() < n
        || logp.len() < k * B
        || stats.len() < k * sl
    {
        return false;
    }
    let logp = &mut logp[..k * B];
    let stats = &mut stats[..k * sl];
    stats.fill(0.0);
    // Block buffers, reused (the tail block is zero-padded; its padding gets weight 0).
    let mut xb = [[0.0f64; B]; D];
    let mut dd = [[0.0f64; B]; D];
    let mut r = [0.0f64; B];
    let mut start = 0;
    while start < n {
        let len = B.min(n - start);
        for i in 0..D {
            xb[i][..len].copy_from_slice(&xt[i * n + start..i * n + start + len]);
            xb[i][len..].fill(0.0);
        }
        // Log-probabilities of the block, component by component (vectorised over samples).
        for (c, out) in logp.chunks_exact_mut(B).enumerate() {
            let mu: [f64; D] = std::array::from_fn(|i| means[c * D + i]);
            let uu: [[f64; D]; D] =
                std::array::from_fn(|i| std::array::from_fn(|j| prec[c * D * D + i * D + j]));
            let cc = cst[c];
            for s in 0..B {
                let dv: [f64; D] = std::array::from_fn(|i| xb[i][s] - mu[i]);
                out[s] = cc - 0.5 * quad_upper(&dv, &uu);
            }
        }
        // Log-sum-exp over components, per sample, shifted by the maximum.
        let mut mx = [f64::NEG_INFINITY; B];
        for out in logp.chunks_exact(B) {
            for s in 0..B {
                mx[s] = if out[s] > mx[s] { out[s] } else { mx[s] };
            }
        }
        let mut sm = [0.0f64; B];
        for out in logp.chunks_exact_mut(B) {
            for s in 0..B {
                let e = crate::linalg::exp_nonpos(out[s] - mx[s]);
                out[s] = e;
                sm[s] += e;
            }
        }
        let mut inv = [0.0f64; B];
        for s in 0..len {
            lse[start + s] = mx[s] + sm[s].ln();
            inv[s] = 1.0 / sm[s];
        }
        // Responsibilities and the statistics about each component's E-step mean.
        for (c, (e, st)) in logp
            .chunks_exact(B)
            .zip(stats.chunks_exact_mut(sl))
            .enumerate()
        {
            for s in 0..B {
                r[s] = e[s] * inv[s];
            }
            let mut racc = [0.0f64; L];
            for ch in r.chunks_exact(L) {
                for l in 0..L {
                    racc[l] += ch[l];
                }
            }
            let rsum = reduce4(racc);
            // Responsibilities are >= 0, so a zero sum means every one in the block is exactly
            // 0 (the component is more than ~37 sigma away): its statistics would only add
            // exact zeros, so skipping them changes no bit of the result.
            if rsum == 0.0 {
                continue;
            }
            for i in 0..D {
                let m = means[c * D + i];
                for s in 0..B {
                    dd[i][s] = xb[i][s] - m;
                }
            }
            st[0] += rsum;
            // Row by row of the lower triangle, each row its own instance so that its inner
            // loop has a constant length and its accumulators stay in registers.
            macro_rules! rows {
                ($($i:literal)*) => { $( if $i < D { scatter_row::<D, $i>(&r, &dd, st); } )* };
            }
            rows!(0 1 2 3 4 5 6 7);
        }
        start += len;
    }
    true
}

#[cfg(test)]
mod em_pass_tests {
    use super::*;

    /// The AVX2 build of the fused pass (taken on CPUs that have it) gives bit for bit what the
    /// baseline build gives: results must not depend on the machine. On a CPU without AVX2 both
    /// calls run the baseline code and the test checks nothing more than determinism.
    #[test]
    fn the_dispatched_pass_equals_the_baseline_build_bit_for_bit() {
        // Deterministic pseudo-random data without a RNG dependency: a fixed LCG.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        for d in [2usize, 6, 8] {
            for (n, k) in [(300usize, 3usize), (129, 7)] {
                let xt: Vec<f64> = (0..d * n).map(|_| next()).collect();
                let means: Vec<f64> = (0..k * d).map(|_| next()).collect();
                // Upper-triangular precision factors with a positive diagonal.
                let mut prec = vec![0.0; k * d * d];
                for c in 0..k {
                    for i in 0..d {
                        for j in i..d {
                            prec[c * d * d + i * d + j] = if i == j {
                                1.0 + next().abs()
                            } else {
                                0.3 * next()
                            };
                        }
                    }
                }
                let cst: Vec<f64> = (0..k).map(|_| next() - 3.0).collect();
                let run = |dispatched: bool| {
                    let mut lse = vec![0.0; n];
                    let mut logp = vec![0.0; k * EM_BLOCK];
                    let mut stats = vec![0.0; k * stats_len(d)];
                    let pass = EmPass {
                        xt: &xt,
                        n,
                        means: &means,
                        prec: &prec,
                        cst: &cst,
                        lse: &mut lse,
                        logp: &mut logp,
                        stats: &mut stats,
                    };
                    let ok = if dispatched {
                        em_pass_full(d, pass)
                    } else {
                        em_pass_full_by_dim(d, pass)
                    };
                    assert!(ok);
                    (lse, stats)
                };
                let (a, b) = (run(true), run(false));
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a.0), bits(&b.0), "lse, d = {d}, n = {n}, k = {k}");
                assert_eq!(bits(&a.1), bits(&b.1), "stats, d = {d}, n = {n}, k = {k}");
                assert!(a.0.iter().all(|v| v.is_finite()));
            }
        }
    }
}
