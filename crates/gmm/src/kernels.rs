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
        let mut y = [0.0f64; D];
        for i in 0..D {
            let di = cols[i][s] - mu[i];
            for j in i..D {
                y[j] += di * uu[i][j];
            }
        }
        let mut q = 0.0;
        for v in y {
            q += v * v;
        }
        *o = c - 0.5 * q;
    }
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
    for c in 0..k {
        let ctr = &centers[c * d..(c + 1) * d];
        let cl = c as u32;
        if D == 0 {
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
        } else {
            let cols: [&[f64]; D] = std::array::from_fn(|i| &xt[i * n..(i + 1) * n]);
            let cc: [f64; D] = std::array::from_fn(|i| ctr[i]);
            for s in 0..n {
                let mut dist = 0.0;
                for i in 0..D {
                    let t = cols[i][s] - cc[i];
                    dist += t * t;
                }
                let better = dist < best[s];
                best[s] = if better { dist } else { best[s] };
                labels[s] = if better { cl } else { labels[s] };
            }
        }
    }
    crate::linalg::sum(best)
}
