//! Expectation maximisation, step for step as scikit-learn's `GaussianMixture`
//! (`_e_step`, `_m_step`, `_compute_precision_cholesky`, lower bound = mean log-likelihood),
//! on column-major data so the per-sample loops vectorise. Full covariances with `d <= 8` run
//! each iteration as one fused blocked pass ([`fused_iteration`]): the same E-step and M-step,
//! formed from sufficient statistics about the E-step means.

use crate::covariance::CovarianceType;
use crate::error::GmmError;
use crate::kernels;
use crate::linalg::{self, exp_nonpos};
use crate::model::{Gmm, Standardization};
use crate::params::{GmmParams, Init, InitCovariance};
use crate::random_state::RandomState;

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// scikit-learn adds `10 * eps` to every `N_k` so empty components do not divide by zero.
const NK_EPS: f64 = 10.0 * f64::EPSILON;
/// A component with less responsibility mass than this (in samples) counts as empty.
const EMPTY_NK: f64 = 1.0;

/// Validated data in fitting space (standardised if asked), column-major.
pub(crate) struct Prepared {
    pub(crate) n: usize,
    pub(crate) d: usize,
    k: usize,
    cov_type: CovarianceType,
    /// `d` columns of `n` samples.
    xt: Vec<f64>,
    /// Squares of `xt` (diag/spherical M-step).
    xt2: Vec<f64>,
    /// `X^T X` (tied M-step), row-major `d x d`.
    xtx: Vec<f64>,
    /// Per-channel variance in fitting space (reseeding covariance).
    var: Vec<f64>,
    /// Mean / scale when standardising.
    standardization: Option<Standardization>,
    /// Explicit init converted to fitting space.
    explicit: Option<Explicit>,
}

struct Explicit {
    weights: Option<Vec<f64>>,
    means: Option<Vec<f64>>,
    cov: Option<InitCovariance>,
}

/// EM parameters of one restart.
#[derive(Clone, Debug)]
pub(crate) struct State {
    pub(crate) weights: Vec<f64>,
    pub(crate) means: Vec<f64>,
    /// scikit-learn layout for the covariance type.
    pub(crate) covs: Vec<f64>,
    /// Full/tied: `k x d x d` upper factors; diag/spherical: `k x d` diagonal factors.
    prec: Vec<f64>,
    log_det: Vec<f64>,
}

/// Outcome of one restart.
pub(crate) struct Run {
    pub(crate) state: State,
    pub(crate) converged: bool,
    pub(crate) n_iter: usize,
    pub(crate) lower_bound: f64,
    pub(crate) history: Vec<f64>,
    pub(crate) reseeded: usize,
}

fn init_err(field: &'static str, problem: String) -> GmmError {
    GmmError::InvalidInit { field, problem }
}

impl Prepared {
    pub(crate) fn new(p: &GmmParams, data: &[f64], dim: usize) -> Result<Prepared, GmmError> {
        if dim == 0 {
            return Err(GmmError::InvalidParam {
                name: "dim",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        if !data.len().is_multiple_of(dim) {
            return Err(GmmError::DataShape {
                len: data.len(),
                dim,
            });
        }
        let (n, d, k) = (data.len() / dim, dim, p.n_components);
        if n < k || n == 0 {
            return Err(GmmError::TooFewSamples {
                n_samples: n,
                n_components: k,
            });
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(GmmError::NonFinite {
                row: i / d,
                col: i % d,
                value: data[i],
            });
        }
        let mut mean = vec![0.0; d];
        let mut scale = vec![0.0; d];
        let mut xt = vec![0.0; n * d];
        for s in 0..n {
            for i in 0..d {
                xt[i * n + s] = data[s * d + i];
            }
        }
        for i in 0..d {
            let col = &xt[i * n..(i + 1) * n];
            let m = linalg::sum(col) / n as f64;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
            mean[i] = m;
            scale[i] = v.sqrt();
            let constant = col.iter().all(|&x| x == col[0]);
            if constant && (p.standardize || p.reg_covar == 0.0) {
                return Err(GmmError::ConstantChannel {
                    col: i,
                    value: col[0],
                    reason: if p.standardize {
                        "standardising would divide by zero"
                    } else {
                        "with reg_covar = 0 every covariance would be singular"
                    },
                });
            }
        }
        let distinct = count_distinct(data, d, k);
        if distinct < k {
            return Err(GmmError::TooFewDistinct {
                distinct,
                n_components: k,
            });
        }
        let standardization = if p.standardize {
            for i in 0..d {
                let (m, s) = (mean[i], scale[i]);
                for x in &mut xt[i * n..(i + 1) * n] {
                    *x = (*x - m) / s;
                }
            }
            Some(Standardization {
                mean: mean.clone(),
                scale: scale.clone(),
            })
        } else {
            None
        };
        let xt2: Vec<f64> = xt.iter().map(|x| x * x).collect();
        let mut xtx = vec![0.0; d * d];
        if p.covariance_type == CovarianceType::Tied {
            for i in 0..d {
                for j in 0..d {
                    xtx[i * d + j] = linalg::dot(&xt[i * n..(i + 1) * n], &xt[j * n..(j + 1) * n]);
                }
            }
        }
        let var: Vec<f64> = (0..d)
            .map(|i| {
                let col = &xt[i * n..(i + 1) * n];
                let m = linalg::sum(col) / n as f64;
                col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64
            })
            .collect();
        let mut prep = Prepared {
            n,
            d,
            k,
            cov_type: p.covariance_type,
            xt,
            xt2,
            xtx,
            var,
            standardization,
            explicit: None,
        };
        if let Init::Explicit {
            weights,
            means,
            covariance,
        } = &p.init
        {
            prep.explicit = Some(prep.check_explicit(weights, means, covariance)?);
        }
        Ok(prep)
    }

    /// Validates explicit init (scikit-learn's `_check_weights/_check_means/_check_precisions`)
    /// and moves it into fitting space.
    fn check_explicit(
        &self,
        weights: &Option<Vec<f64>>,
        means: &Option<Vec<f64>>,
        cov: &Option<InitCovariance>,
    ) -> Result<Explicit, GmmError> {
        let (k, d) = (self.k, self.d);
        if let Some(w) = weights {
            if w.len() != k {
                return Err(init_err(
                    "weights",
                    format!("length {}, expected {k}", w.len()),
                ));
            }
            if let Some((c, v)) = w
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && (0.0..=1.0).contains(*v)))
            {
                return Err(init_err(
                    "weights",
                    format!("component {c}: {v} is outside [0, 1]"),
                ));
            }
            let s: f64 = w.iter().sum();
            if (s - 1.0).abs() > 1e-6 {
                return Err(init_err(
                    "weights",
                    format!("sum to {s}, expected 1 within 1e-6"),
                ));
            }
        }
        let mut means_z = None;
        if let Some(m) = means {
            if m.len() != k * d {
                return Err(init_err(
                    "means",
                    format!("length {}, expected {} ({k} x {d})", m.len(), k * d),
                ));
            }
            if let Some(i) = m.iter().position(|v| !v.is_finite()) {
                return Err(init_err(
                    "means",
                    format!("component {}: non-finite value", i / d),
                ));
            }
            let mut mz = m.clone();
            if let Some(st) = &self.standardization {
                for c in 0..k {
                    for i in 0..d {
                        mz[c * d + i] = (m[c * d + i] - st.mean[i]) / st.scale[i];
                    }
                }
            }
            means_z = Some(mz);
        }
        let mut cov_z = None;
        if let Some(c) = cov {
            let (field, v, is_prec) = match c {
                InitCovariance::Precisions(v) => ("precisions", v, true),
                InitCovariance::Covariances(v) => ("covariances", v, false),
            };
            let want = self.cov_type.storage_len(k, d);
            if v.len() != want {
                return Err(init_err(
                    field,
                    format!(
                        "length {}, expected {want} for {:?} covariance",
                        v.len(),
                        self.cov_type
                    ),
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(init_err(field, "non-finite value".into()));
            }
            let mut vz = v.clone();
            if let Some(st) = &self.standardization {
                let s = &st.scale;
                // Covariances scale by 1/(s_i s_j) in standardised units, precisions by s_i s_j.
                let f = |i: usize, j: usize| {
                    if is_prec {
                        s[i] * s[j]
                    } else {
                        1.0 / (s[i] * s[j])
                    }
                };
                match self.cov_type {
                    CovarianceType::Full | CovarianceType::Tied => {
                        for (idx, x) in vz.iter_mut().enumerate() {
                            let (i, j) = ((idx / d) % d, idx % d);
                            *x *= f(i, j);
                        }
                    }
                    CovarianceType::Diag => {
                        for (idx, x) in vz.iter_mut().enumerate() {
                            *x *= f(idx % d, idx % d);
                        }
                    }
                    CovarianceType::Spherical => {
                        if s.iter().any(|&x| x != s[0]) {
                            return Err(init_err(
                                field,
                                "spherical covariances cannot be standardised per channel; \
                                 use standardize(false) or diag"
                                    .into(),
                            ));
                        }
                        for x in &mut vz {
                            *x *= f(0, 0);
                        }
                    }
                }
            }
            // Check positive definiteness now, naming the component.
            let blocks = match self.cov_type {
                CovarianceType::Full => k,
                CovarianceType::Tied => 1,
                _ => 0,
            };
            for b in 0..blocks {
                let m = &vz[b * d * d..(b + 1) * d * d];
                for i in 0..d {
                    for j in 0..i {
                        let (a, c) = (m[i * d + j], m[j * d + i]);
                        if (a - c).abs() > 1e-10 * (a.abs() + c.abs()).max(1e-300) {
                            return Err(init_err(
                                field,
                                format!("component {b}: not symmetric at ({i}, {j})"),
                            ));
                        }
                    }
                }
                if linalg::cholesky_lower(d, m).is_none() {
                    return Err(init_err(
                        field,
                        format!("component {b}: not positive definite"),
                    ));
                }
            }
            if matches!(
                self.cov_type,
                CovarianceType::Diag | CovarianceType::Spherical
            ) && let Some(i) = vz.iter().position(|&x| x <= 0.0)
            {
                let per = if self.cov_type == CovarianceType::Diag {
                    d
                } else {
                    1
                };
                return Err(init_err(
                    field,
                    format!("component {}: not positive", i / per),
                ));
            }
            cov_z = Some(if is_prec {
                InitCovariance::Precisions(vz)
            } else {
                InitCovariance::Covariances(vz)
            });
        }
        Ok(Explicit {
            weights: weights.clone(),
            means: means_z,
            cov: cov_z,
        })
    }

    pub(crate) fn into_model(self, p: &GmmParams, st: &State) -> Gmm {
        Gmm::from_fit(
            self.d,
            p.covariance_type,
            st.weights.clone(),
            st.means.clone(),
            st.covs.clone(),
            st.prec.clone(),
            st.log_det.clone(),
            self.standardization,
        )
    }
}

/// Distinct rows, counted up to `cap` (all that matters is whether there are at least `k`).
fn count_distinct(data: &[f64], d: usize, cap: usize) -> usize {
    let n = data.len() / d;
    let key = |s: usize| -> &[f64] { &data[s * d..(s + 1) * d] };
    // Fast path: the first `cap` distinct rows usually show up immediately.
    let mut seen: Vec<usize> = Vec::with_capacity(cap);
    for s in 0..n {
        if seen.len() >= cap {
            return seen.len();
        }
        if !seen.iter().any(|&t| key(t) == key(s)) {
            seen.push(s);
        }
        if s > 4 * cap + 64 {
            break;
        }
    }
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| {
        key(a)
            .iter()
            .zip(key(b))
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut distinct = usize::from(n > 0);
    for w in idx.windows(2) {
        if key(w[0]) != key(w[1]) {
            distinct += 1;
        }
    }
    distinct
}

/// Scratch for one restart.
struct Work {
    /// Log-probabilities, then responsibilities, `k x n`.
    resp: Vec<f64>,
    lse: Vec<f64>,
    maxv: Vec<f64>,
    sumv: Vec<f64>,
    /// Centred samples of one M-step block, `d x M_STEP_BLOCK`, and their weighted copy.
    diff: Vec<f64>,
    rdiff: Vec<f64>,
    /// Weighted scatter of one component, `d x d` (lower triangle used).
    scatter: Vec<f64>,
    /// Fused full-covariance pass: log-probabilities of one block (`k x EM_BLOCK`), the
    /// per-component constants and sufficient statistics (`k x stats_len(d)`).
    logp: Vec<f64>,
    cst: Vec<f64>,
    stats: Vec<f64>,
}

impl Work {
    /// Buffers for `n` samples of dimension `d` and `k` components; `fused` adds those of the
    /// fused full-covariance pass.
    fn new(n: usize, d: usize, k: usize, fused: bool) -> Work {
        let (logp, stats) = if fused {
            (
                vec![0.0; k * kernels::EM_BLOCK],
                vec![0.0; k * kernels::stats_len(d)],
            )
        } else {
            (Vec::new(), Vec::new())
        };
        Work {
            resp: vec![0.0; k * n],
            lse: vec![0.0; n],
            maxv: vec![0.0; n],
            sumv: vec![0.0; n],
            diff: vec![0.0; d * M_STEP_BLOCK],
            rdiff: vec![0.0; d * M_STEP_BLOCK],
            scatter: vec![0.0; d * d],
            logp,
            cst: vec![0.0; k],
            stats,
        }
    }
}

/// Samples per M-step block: 2 x 6 x 128 x 8 B = 12 KiB of block buffers for the wrench (64,
/// 256 and 1024 measured no faster on the bench VM).
const M_STEP_BLOCK: usize = 128;

/// One restart: initialise from the restart's own seed, then EM.
pub(crate) fn run(prep: &Prepared, p: &GmmParams, restart: usize) -> Result<Run, GmmError> {
    let (n, d, k) = (prep.n, prep.d, prep.k);
    let fused = p.covariance_type == CovarianceType::Full && (1..=kernels::MAX_FIXED).contains(&d);
    let mut work = Work::new(n, d, k, fused);
    let mut st = State {
        weights: vec![0.0; k],
        means: vec![0.0; k * d],
        covs: vec![0.0; p.covariance_type.storage_len(k, d)],
        prec: vec![0.0; prec_len(p.covariance_type, k, d)],
        log_det: vec![0.0; k],
    };
    let ex = prep.explicit.as_ref();
    let all_given = ex.is_some_and(|e| e.weights.is_some() && e.means.is_some() && e.cov.is_some());
    if !all_given {
        let mut rng = RandomState::new(p.seed);
        for _ in 0..restart {
            rng.skip_kmeans_init(prep.k, kmeans_trials(prep.k));
        }
        let labels = kmeans(prep, &mut rng);
        work.resp.iter_mut().for_each(|r| *r = 0.0);
        for (s, &l) in labels.iter().enumerate() {
            work.resp[l as usize * n + s] = 1.0;
        }
        // Initial M-step; weights are N_k / n here (scikit-learn's `_initialize`).
        let nk = m_step(prep, p, &mut work, &mut st);
        for (w, nk) in st.weights.iter_mut().zip(&nk) {
            *w = nk / n as f64;
        }
    }
    let mut need_prec = true;
    if let Some(e) = ex {
        if let Some(w) = &e.weights {
            st.weights.clone_from(w);
        }
        if let Some(m) = &e.means {
            st.means.clone_from(m);
        }
        match &e.cov {
            Some(InitCovariance::Covariances(c)) => st.covs.clone_from(c),
            Some(InitCovariance::Precisions(pr)) => {
                set_from_precisions(prep, &mut st, pr)?;
                need_prec = false;
            }
            None => {}
        }
    }
    let mut reseeded = vec![false; k];
    if need_prec && let Err(c) = compute_precisions(prep, &mut st) {
        return Err(GmmError::CollapsedComponent {
            component: c,
            iteration: 0,
            problem: "covariance not positive definite",
        });
    }
    let mut lower_bound = f64::NEG_INFINITY;
    let mut history = Vec::with_capacity(p.max_iter.min(1024));
    let mut converged = false;
    let mut n_iter = 0;
    for it in 1..=p.max_iter {
        n_iter = it;
        let prev = lower_bound;
        let nk;
        (lower_bound, nk) = match fused_iteration(prep, p, &mut work, &mut st) {
            Some(v) => v,
            None => {
                let lb = e_step(prep, &st, &mut work);
                (lb, m_step(prep, p, &mut work, &mut st))
            }
        };
        let total: f64 = nk.iter().sum();
        for (w, nk) in st.weights.iter_mut().zip(&nk) {
            *w = nk / total;
        }
        let empty: Vec<usize> = (0..k).filter(|&c| nk[c] < EMPTY_NK).collect();
        let failed = compute_precisions(prep, &mut st).err();
        if !empty.is_empty() || failed.is_some() {
            let mut bad = empty.clone();
            if let Some(c) = failed
                && !bad.contains(&c)
            {
                bad.push(c);
            }
            for &c in &bad {
                if reseeded[c] {
                    return Err(GmmError::CollapsedComponent {
                        component: c,
                        iteration: it,
                        problem: if empty.contains(&c) {
                            "empty"
                        } else {
                            "covariance not positive definite"
                        },
                    });
                }
                reseeded[c] = true;
            }
            reseed(prep, p, &work, &mut st, &bad);
            // Reseeding may reveal another failing component; it counts as its collapse.
            if let Err(c) = compute_precisions(prep, &mut st) {
                return Err(GmmError::CollapsedComponent {
                    component: c,
                    iteration: it,
                    problem: "covariance not positive definite",
                });
            }
        }
        history.push(lower_bound);
        if (lower_bound - prev).abs() < p.tol {
            converged = true;
            break;
        }
    }
    Ok(Run {
        state: st,
        converged,
        n_iter,
        lower_bound,
        history,
        reseeded: reseeded.iter().filter(|&&r| r).count(),
    })
}

fn prec_len(t: CovarianceType, k: usize, d: usize) -> usize {
    match t {
        CovarianceType::Full | CovarianceType::Tied => k * d * d,
        CovarianceType::Diag | CovarianceType::Spherical => k * d,
    }
}

/// Precision factors and log-determinants from `st.covs`; `Err(component)` if one is not SPD.
fn compute_precisions(prep: &Prepared, st: &mut State) -> Result<(), usize> {
    let (k, d) = (prep.k, prep.d);
    match prep.cov_type {
        CovarianceType::Full => {
            for c in 0..k {
                let u =
                    linalg::prec_chol_from_cov(d, &st.covs[c * d * d..(c + 1) * d * d]).ok_or(c)?;
                st.prec[c * d * d..(c + 1) * d * d].copy_from_slice(&u);
            }
        }
        CovarianceType::Tied => {
            let u = linalg::prec_chol_from_cov(d, &st.covs).ok_or(0usize)?;
            for c in 0..k {
                st.prec[c * d * d..(c + 1) * d * d].copy_from_slice(&u);
            }
        }
        CovarianceType::Diag => {
            for (i, (p, v)) in st.prec.iter_mut().zip(&st.covs).enumerate() {
                if !(*v > 0.0 && v.is_finite()) {
                    return Err(i / d);
                }
                *p = 1.0 / v.sqrt();
            }
        }
        CovarianceType::Spherical => {
            for c in 0..k {
                let v = st.covs[c];
                if !(v > 0.0 && v.is_finite()) {
                    return Err(c);
                }
                st.prec[c * d..(c + 1) * d].fill(1.0 / v.sqrt());
            }
        }
    }
    fill_log_det(prep.cov_type, k, d, st);
    Ok(())
}

fn fill_log_det(t: CovarianceType, k: usize, d: usize, st: &mut State) {
    for c in 0..k {
        st.log_det[c] = match t {
            CovarianceType::Full | CovarianceType::Tied => {
                (0..d).map(|i| st.prec[c * d * d + i * d + i].ln()).sum()
            }
            CovarianceType::Diag | CovarianceType::Spherical => {
                st.prec[c * d..(c + 1) * d].iter().map(|p| p.ln()).sum()
            }
        };
    }
}

/// Explicit precisions: factors directly from them (scikit-learn's
/// `_compute_precision_cholesky_from_precisions`), covariances as their inverses.
fn set_from_precisions(prep: &Prepared, st: &mut State, pr: &[f64]) -> Result<(), GmmError> {
    let (k, d) = (prep.k, prep.d);
    let not_pd = |c: usize| {
        init_err(
            "precisions",
            format!("component {c}: not positive definite"),
        )
    };
    match prep.cov_type {
        CovarianceType::Full | CovarianceType::Tied => {
            let blocks = if prep.cov_type == CovarianceType::Full {
                k
            } else {
                1
            };
            for b in 0..blocks {
                let p = &pr[b * d * d..(b + 1) * d * d];
                let u = linalg::upper_from_prec(d, p).ok_or_else(|| not_pd(b))?;
                let cov = linalg::cov_from_upper(d, &u).ok_or_else(|| not_pd(b))?;
                st.covs[b * d * d..(b + 1) * d * d].copy_from_slice(&cov);
                let targets: Vec<usize> = if blocks == 1 {
                    (0..k).collect()
                } else {
                    vec![b]
                };
                for c in targets {
                    st.prec[c * d * d..(c + 1) * d * d].copy_from_slice(&u);
                }
            }
        }
        CovarianceType::Diag => {
            for (i, &p) in pr.iter().enumerate() {
                st.prec[i] = p.sqrt();
                st.covs[i] = 1.0 / p;
            }
        }
        CovarianceType::Spherical => {
            for c in 0..k {
                st.prec[c * d..(c + 1) * d].fill(pr[c].sqrt());
                st.covs[c] = 1.0 / pr[c];
            }
        }
    }
    fill_log_det(prep.cov_type, k, d, st);
    Ok(())
}

/// E-step: responsibilities into `work.resp`, per-sample log-likelihood into `work.lse`;
/// returns the mean log-likelihood (the lower bound).
fn e_step(prep: &Prepared, st: &State, work: &mut Work) -> f64 {
    let (n, d, k) = (prep.n, prep.d, prep.k);
    let full = matches!(prep.cov_type, CovarianceType::Full | CovarianceType::Tied);
    for c in 0..k {
        let cst = st.weights[c].ln() - 0.5 * d as f64 * LN_2PI + st.log_det[c];
        let out = &mut work.resp[c * n..(c + 1) * n];
        let mean = &st.means[c * d..(c + 1) * d];
        if full {
            let u = &st.prec[c * d * d..(c + 1) * d * d];
            kernels::log_prob_full(d, &prep.xt, n, mean, u, cst, out);
        } else {
            let pd = &st.prec[c * d..(c + 1) * d];
            kernels::log_prob_diag(d, &prep.xt, n, mean, pd, cst, out);
        }
    }
    let (maxv, sumv) = (&mut work.maxv, &mut work.sumv);
    maxv.copy_from_slice(&work.resp[..n]);
    for c in 1..k {
        for (m, v) in maxv.iter_mut().zip(&work.resp[c * n..(c + 1) * n]) {
            *m = if *v > *m { *v } else { *m };
        }
    }
    sumv.iter_mut().for_each(|s| *s = 0.0);
    for c in 0..k {
        for ((r, m), s) in work.resp[c * n..(c + 1) * n]
            .iter_mut()
            .zip(maxv.iter())
            .zip(sumv.iter_mut())
        {
            let e = exp_nonpos(*r - *m);
            *r = e;
            *s += e;
        }
    }
    for ((l, m), s) in work.lse.iter_mut().zip(maxv.iter()).zip(sumv.iter_mut()) {
        *l = *m + s.ln();
        *s = 1.0 / *s;
    }
    for c in 0..k {
        for (r, inv) in work.resp[c * n..(c + 1) * n].iter_mut().zip(sumv.iter()) {
            *r *= *inv;
        }
    }
    linalg::sum(&work.lse) / n as f64
}

/// E-step and M-step of one iteration in one pass over the data (full covariance, `d <=
/// MAX_FIXED`): returns the lower bound and `N_k` (weights are left to the caller), or `None`
/// when this shape takes the two-pass path.
///
/// The kernel accumulates about the E-step means `m0`: `R = sum r`, `T = sum r (x - m0)`,
/// `S = sum r (x - m0)(x - m0)^T`. scikit-learn's M-step is then exactly
/// `mu = (R m0 + T) / N_k` and, with `e = mu - m0`,
/// `Sigma = (S - e T^T - T e^T + R e e^T) / N_k + reg I`, i.e. `sum r (x - mu)(x - mu)^T / N_k`.
/// Centring on the previous mean (close to the new one) keeps the update free of cancellation.
fn fused_iteration(
    prep: &Prepared,
    p: &GmmParams,
    work: &mut Work,
    st: &mut State,
) -> Option<(f64, Vec<f64>)> {
    let (n, d, k) = (prep.n, prep.d, prep.k);
    if prep.cov_type != CovarianceType::Full || work.stats.is_empty() || d > kernels::MAX_FIXED {
        return None;
    }
    for c in 0..k {
        work.cst[c] = st.weights[c].ln() - 0.5 * d as f64 * LN_2PI + st.log_det[c];
    }
    let pass = kernels::EmPass {
        xt: &prep.xt,
        n,
        means: &st.means,
        prec: &st.prec,
        cst: &work.cst,
        lse: &mut work.lse,
        logp: &mut work.logp,
        stats: &mut work.stats,
    };
    if !kernels::em_pass_full(d, pass) {
        return None;
    }
    let lower_bound = linalg::sum(&work.lse) / n as f64;
    let sl = kernels::stats_len(d);
    let mut nks = vec![0.0; k];
    for c in 0..k {
        let s = &work.stats[c * sl..(c + 1) * sl];
        let r = s[0];
        let nk = r + NK_EPS;
        nks[c] = nk;
        let t = &s[1..1 + d];
        let mut e = [0.0f64; kernels::MAX_FIXED];
        for i in 0..d {
            let m0 = st.means[c * d + i];
            let mu = (m0 * r + t[i]) / nk;
            e[i] = mu - m0;
            st.means[c * d + i] = mu;
        }
        let cov = &mut st.covs[c * d * d..(c + 1) * d * d];
        let mut q = 1 + d;
        for i in 0..d {
            for j in 0..=i {
                let v = (s[q] - e[i] * t[j] - t[i] * e[j] + r * e[i] * e[j]) / nk;
                cov[i * d + j] = v;
                cov[j * d + i] = v;
                q += 1;
            }
            cov[i * d + i] += p.reg_covar;
        }
    }
    Some((lower_bound, nks))
}

/// M-step from `work.resp` into `st` (weights are left to the caller); returns `N_k`.
fn m_step(prep: &Prepared, p: &GmmParams, work: &mut Work, st: &mut State) -> Vec<f64> {
    let (n, d, k) = (prep.n, prep.d, prep.k);
    let reg = p.reg_covar;
    let mut nks = vec![0.0; k];
    for c in 0..k {
        let r = &work.resp[c * n..(c + 1) * n];
        let nk = linalg::sum(r) + NK_EPS;
        nks[c] = nk;
        for i in 0..d {
            st.means[c * d + i] = linalg::dot(r, &prep.xt[i * n..(i + 1) * n]) / nk;
        }
        match prep.cov_type {
            CovarianceType::Full => {
                // Blocks of M_STEP_BLOCK samples: the centred block and its weighted copy stay
                // in L1 while the d(d+1)/2 dot products run over them (one pass over the
                // whole phase per component instead of d(d+1)/2 passes through L2).
                let mu = &st.means[c * d..(c + 1) * d];
                let acc = &mut work.scatter[..d * d];
                acc.fill(0.0);
                let mut start = 0;
                while start < n {
                    let len = M_STEP_BLOCK.min(n - start);
                    let rb = &r[start..start + len];
                    for i in 0..d {
                        let col = &prep.xt[i * n + start..i * n + start + len];
                        let df = &mut work.diff[i * M_STEP_BLOCK..i * M_STEP_BLOCK + len];
                        let rd = &mut work.rdiff[i * M_STEP_BLOCK..i * M_STEP_BLOCK + len];
                        for s in 0..len {
                            let t = col[s] - mu[i];
                            df[s] = t;
                            rd[s] = rb[s] * t;
                        }
                    }
                    for i in 0..d {
                        let rd = &work.rdiff[i * M_STEP_BLOCK..i * M_STEP_BLOCK + len];
                        for j in 0..=i {
                            let df = &work.diff[j * M_STEP_BLOCK..j * M_STEP_BLOCK + len];
                            acc[i * d + j] += linalg::dot(rd, df);
                        }
                    }
                    start += len;
                }
                let cov = &mut st.covs[c * d * d..(c + 1) * d * d];
                for i in 0..d {
                    for j in 0..=i {
                        let v = acc[i * d + j] / nk;
                        cov[i * d + j] = v;
                        cov[j * d + i] = v;
                    }
                    cov[i * d + i] += reg;
                }
            }
            CovarianceType::Diag | CovarianceType::Spherical => {
                let mut acc = 0.0;
                for i in 0..d {
                    let mu = st.means[c * d + i];
                    let v = linalg::dot(r, &prep.xt2[i * n..(i + 1) * n]) / nk - mu * mu + reg;
                    if prep.cov_type == CovarianceType::Diag {
                        st.covs[c * d + i] = v;
                    }
                    acc += v;
                }
                if prep.cov_type == CovarianceType::Spherical {
                    st.covs[c] = acc / d as f64;
                }
            }
            CovarianceType::Tied => {}
        }
    }
    if prep.cov_type == CovarianceType::Tied {
        let total: f64 = nks.iter().sum();
        for i in 0..d {
            for j in 0..d {
                let m2: f64 = (0..k)
                    .map(|c| nks[c] * st.means[c * d + i] * st.means[c * d + j])
                    .sum();
                st.covs[i * d + j] = (prep.xtx[i * d + j] - m2) / total;
            }
            st.covs[i * d + i] += reg;
        }
    }
    nks
}

/// Puts each bad component on one of the worst-explained samples (lowest log-likelihood at the
/// last E-step), with the data's per-channel variance and weight `1/n`.
fn reseed(prep: &Prepared, p: &GmmParams, work: &Work, st: &mut State, bad: &[usize]) {
    let (n, d) = (prep.n, prep.d);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| work.lse[a].total_cmp(&work.lse[b]).then(a.cmp(&b)));
    for (slot, &c) in bad.iter().enumerate() {
        let s = order[slot.min(n - 1)];
        for i in 0..d {
            st.means[c * d + i] = prep.xt[i * n + s];
        }
        match prep.cov_type {
            CovarianceType::Full => {
                let cov = &mut st.covs[c * d * d..(c + 1) * d * d];
                cov.fill(0.0);
                for i in 0..d {
                    cov[i * d + i] = prep.var[i] + p.reg_covar;
                }
            }
            CovarianceType::Diag => {
                for i in 0..d {
                    st.covs[c * d + i] = prep.var[i] + p.reg_covar;
                }
            }
            CovarianceType::Spherical => {
                st.covs[c] = prep.var.iter().sum::<f64>() / d as f64 + p.reg_covar;
            }
            CovarianceType::Tied => {}
        }
        st.weights[c] = 1.0 / n as f64;
    }
    let total: f64 = st.weights.iter().sum();
    st.weights.iter_mut().for_each(|w| *w /= total);
}

/// Local trials per k-means++ centre (scikit-learn's `2 + int(log(k))`).
fn kmeans_trials(k: usize) -> usize {
    2 + (k as f64).ln() as usize
}

/// k-means++ (greedy, `2 + ln k` local trials, drawing what scikit-learn draws from numpy's
/// `RandomState`) then Lloyd's iterations (at most 300, stop on unchanged labels or centre
/// shift below `1e-4 x` mean variance).
fn kmeans(prep: &Prepared, rng: &mut RandomState) -> Vec<u32> {
    let (n, d, k) = (prep.n, prep.d, prep.k);
    let xt = &prep.xt;
    let row = |s: usize, i: usize| xt[i * n + s];
    let sqdist = |s: usize, c: &[f64]| -> f64 {
        (0..d)
            .map(|i| {
                let t = row(s, i) - c[i];
                t * t
            })
            .sum()
    };
    let mut centers = vec![0.0; k * d];
    let first = rng.choice_uniform(n);
    for i in 0..d {
        centers[i] = row(first, i);
    }
    let mut closest: Vec<f64> = (0..n).map(|s| sqdist(s, &centers[..d])).collect();
    let trials = kmeans_trials(k);
    let mut cand_dist = vec![0.0; n];
    let mut best_dist = vec![0.0; n];
    let mut cum = vec![0.0; n];
    for c in 1..k {
        let mut acc = 0.0;
        for (cu, v) in cum.iter_mut().zip(&closest) {
            acc += v;
            *cu = acc;
        }
        let pot = acc;
        let mut best: Option<(f64, usize)> = None;
        for _ in 0..trials {
            let r = rng.random_sample() * pot;
            let cand = cum.partition_point(|&v| v < r).min(n - 1);
            let ctr: Vec<f64> = (0..d).map(|i| row(cand, i)).collect();
            let p = kernels::min_dist(d, xt, n, &ctr, &closest, &mut cand_dist);
            if best.is_none_or(|(bp, _)| p < bp) {
                best = Some((p, cand));
                best_dist.copy_from_slice(&cand_dist);
            }
        }
        let Some((_, cand)) = best else { break };
        for i in 0..d {
            centers[c * d + i] = row(cand, i);
        }
        closest.copy_from_slice(&best_dist);
    }
    let tol = 1e-4 * prep.var.iter().sum::<f64>() / d as f64;
    let mut labels = vec![0u32; n];
    let mut old = vec![u32::MAX; n];
    let mut bestd = vec![0.0; n];
    let mut sums = vec![0.0; k * d];
    let mut counts = vec![0usize; k];
    let mut strict = false;
    for _ in 0..300 {
        kernels::assign(d, xt, n, &centers, &mut labels, &mut bestd);
        if labels == old {
            strict = true;
            break;
        }
        sums.fill(0.0);
        counts.fill(0);
        for (s, &l) in labels.iter().enumerate() {
            let l = l as usize;
            counts[l] += 1;
            for i in 0..d {
                sums[l * d + i] += row(s, i);
            }
        }
        // Empty clusters move to the samples farthest from their centres, and each such sample
        // leaves its old cluster's sums (scikit-learn's `_relocate_empty_clusters_dense`).
        let mut taken: Vec<usize> = Vec::new();
        for c in 0..k {
            if counts[c] != 0 {
                continue;
            }
            let far = (0..n)
                .filter(|s| !taken.contains(s))
                .max_by(|&a, &b| bestd[a].total_cmp(&bestd[b]).then(b.cmp(&a)))
                .unwrap_or(0);
            taken.push(far);
            let from = labels[far] as usize;
            if counts[from] > 1 {
                counts[from] -= 1;
                for i in 0..d {
                    sums[from * d + i] -= row(far, i);
                }
            }
            counts[c] = 1;
            for i in 0..d {
                sums[c * d + i] = row(far, i);
            }
        }
        let mut shift = 0.0;
        for c in 0..k {
            let cnt = counts[c].max(1) as f64;
            for i in 0..d {
                let v = sums[c * d + i] / cnt;
                let t = v - centers[c * d + i];
                shift += t * t;
                centers[c * d + i] = v;
            }
        }
        old.copy_from_slice(&labels);
        if shift <= tol {
            break;
        }
    }
    if !strict {
        kernels::assign(d, xt, n, &centers, &mut labels, &mut bestd);
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn max_rel(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / scale.max(1e-300))
            .fold(0.0, f64::max)
    }

    /// The fused one-pass iteration gives scikit-learn's E-step and M-step, the same as the
    /// two-pass path, for every fixed dimension and for sample counts below, at and across
    /// block boundaries (including a component far from every sample, whose blocks are skipped).
    #[test]
    fn fused_iteration_matches_two_pass() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for d in 1..=kernels::MAX_FIXED {
            for n in [5usize, 128, 129, 300] {
                let k = 3;
                let data: Vec<f64> = (0..n * d)
                    .map(|i| rng.random::<f64>() * 4.0 + (i % d) as f64)
                    .collect();
                let p = GmmParams::new(k).covariance_type(CovarianceType::Full);
                let prep = Prepared::new(&p, &data, d).unwrap();
                let mut st = State {
                    weights: vec![0.5, 0.3, 0.2],
                    means: (0..k * d).map(|i| data[(i * 7) % (n * d)]).collect(),
                    covs: vec![0.0; k * d * d],
                    prec: vec![0.0; k * d * d],
                    log_det: vec![0.0; k],
                };
                // Component 2 sits far away: all its responsibilities underflow to 0.
                for i in 0..d {
                    st.means[2 * d + i] = 1e4;
                }
                for c in 0..k {
                    for i in 0..d {
                        for j in 0..d {
                            st.covs[c * d * d + i * d + j] = if i == j { 1.5 } else { 0.3 };
                        }
                    }
                }
                compute_precisions(&prep, &mut st).unwrap();
                let mut work = Work::new(n, d, k, true);
                let mut two = st.clone();
                let lb2 = e_step(&prep, &two, &mut work);
                let lse2 = work.lse.clone();
                let nk2 = m_step(&prep, &p, &mut work, &mut two);
                let (lb1, nk1) = fused_iteration(&prep, &p, &mut work, &mut st).unwrap();
                let ctx = format!("d = {d}, n = {n}");
                assert!((lb1 - lb2).abs() <= 1e-13 * lb2.abs(), "{ctx}: {lb1} {lb2}");
                assert!(max_rel(&work.lse, &lse2) < 1e-13, "{ctx}");
                assert!(max_rel(&nk1, &nk2) < 1e-13, "{ctx}");
                assert!(max_rel(&st.means, &two.means) < 1e-12, "{ctx}");
                assert!(max_rel(&st.covs, &two.covs) < 1e-12, "{ctx}");
                assert!(nk1[2] < 1e-12, "{ctx}: far component got mass {}", nk1[2]);
            }
        }
    }
}
