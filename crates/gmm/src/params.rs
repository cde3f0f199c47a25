//! Hyperparameters (an unchecked builder, validated before any EM work) and the fit entry points.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::em::{self, Prepared};
use crate::error::GmmError;
use crate::model::Gmm;

/// Shape of the component covariances (scikit-learn's `covariance_type`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CovarianceType {
    /// One full `D x D` covariance per component.
    #[default]
    Full,
    /// One diagonal covariance (`D` variances) per component.
    Diag,
    /// One variance per component, shared by all channels.
    Spherical,
    /// One full covariance shared by all components.
    Tied,
}

impl CovarianceType {
    /// Number of covariance values stored for `k` components in `d` dimensions
    /// (scikit-learn's array shapes, flattened row-major).
    pub fn storage_len(self, k: usize, d: usize) -> usize {
        match self {
            CovarianceType::Full => k * d * d,
            CovarianceType::Diag => k * d,
            CovarianceType::Spherical => k,
            CovarianceType::Tied => d * d,
        }
    }

    /// Free covariance parameters (for BIC/AIC).
    pub fn n_parameters(self, k: usize, d: usize) -> usize {
        match self {
            CovarianceType::Full => k * d * (d + 1) / 2,
            CovarianceType::Diag => k * d,
            CovarianceType::Spherical => k,
            CovarianceType::Tied => d * (d + 1) / 2,
        }
    }
}

impl std::str::FromStr for CovarianceType {
    type Err = GmmError;
    fn from_str(s: &str) -> Result<Self, GmmError> {
        match s {
            "full" => Ok(CovarianceType::Full),
            "diag" => Ok(CovarianceType::Diag),
            "spherical" => Ok(CovarianceType::Spherical),
            "tied" => Ok(CovarianceType::Tied),
            _ => Err(GmmError::InvalidParam {
                name: "covariance_type",
                value: format!("{s:?}"),
                expected: "one of full, diag, spherical, tied",
            }),
        }
    }
}

/// Explicit initial covariance information, in scikit-learn's layout for the covariance type
/// (full `K x D x D`, diag `K x D`, spherical `K`, tied `D x D`, row-major).
#[derive(Clone, Debug, PartialEq)]
pub enum InitCovariance {
    /// Precision matrices (scikit-learn's `precisions_init`).
    Precisions(Vec<f64>),
    /// Covariance matrices.
    Covariances(Vec<f64>),
}

/// How EM starts.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Init {
    /// k-means++ seeding, then Lloyd's k-means; the hard labels become responsibilities and one
    /// M-step gives the initial mixture (scikit-learn's `init_params="kmeans"`).
    #[default]
    KMeansPlusPlus,
    /// Given parameters (scikit-learn's `weights_init`, `means_init`, `precisions_init`); any
    /// part left `None` comes from the k-means initialisation. Values are in raw data units even
    /// when standardising (they are transformed internally).
    Explicit {
        /// `K` weights summing to 1.
        weights: Option<Vec<f64>>,
        /// `K x D` means, row-major.
        means: Option<Vec<f64>>,
        /// Precisions or covariances.
        covariance: Option<InitCovariance>,
    },
}

/// EM hyperparameters. Setters consume and return the builder; [`GmmParams::fit`] validates
/// every field before touching the data.
#[derive(Clone, Debug, PartialEq)]
pub struct GmmParams {
    pub(crate) n_components: usize,
    pub(crate) covariance_type: CovarianceType,
    pub(crate) reg_covar: f64,
    pub(crate) tol: f64,
    pub(crate) max_iter: usize,
    pub(crate) n_init: usize,
    pub(crate) seed: u64,
    pub(crate) standardize: bool,
    pub(crate) init: Init,
    pub(crate) threads: usize,
}

/// The outcome of a fit.
#[derive(Clone, Debug)]
pub struct FitResult {
    /// The fitted mixture of the best restart.
    pub model: Gmm,
    /// Whether the best restart met `tol` within `max_iter` (not converging is not an error).
    pub converged: bool,
    /// EM iterations of the best restart.
    pub n_iter: usize,
    /// Best lower bound: mean per-sample log-likelihood at the last E-step of the best restart
    /// (in the standardised space when standardising, like scikit-learn on scaled data).
    pub lower_bound: f64,
    /// Lower bound after each iteration of the best restart.
    pub lower_bound_history: Vec<f64>,
    /// Index of the best restart.
    pub best_restart: usize,
    /// Components reseeded (empty or collapsed) in the best restart.
    pub reseeded: usize,
    /// Wall-clock seconds of the whole fit (all restarts).
    pub seconds: f64,
}

/// One independent job for [`fit_many`].
#[derive(Clone, Copy, Debug)]
pub struct FitJob<'a> {
    /// Row-major samples.
    pub data: &'a [f64],
    /// Columns per row.
    pub dim: usize,
    /// Hyperparameters (their `threads` is ignored: the job runs on one worker).
    pub params: &'a GmmParams,
}

impl GmmParams {
    /// Defaults as scikit-learn: full covariance, `reg_covar = 1e-6`, `tol = 1e-3`,
    /// `max_iter = 100`, `n_init = 1`, k-means init, seed 0, no standardisation, one thread.
    pub fn new(n_components: usize) -> Self {
        GmmParams {
            n_components,
            covariance_type: CovarianceType::Full,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            seed: 0,
            standardize: false,
            init: Init::KMeansPlusPlus,
            threads: 1,
        }
    }
    /// Covariance shape.
    pub fn covariance_type(mut self, t: CovarianceType) -> Self {
        self.covariance_type = t;
        self
    }
    /// Non-negative value added to the covariance diagonals (in standardised units when
    /// standardising).
    pub fn reg_covar(mut self, v: f64) -> Self {
        self.reg_covar = v;
        self
    }
    /// Convergence threshold on the change of the lower bound (mean log-likelihood per sample).
    pub fn tol(mut self, v: f64) -> Self {
        self.tol = v;
        self
    }
    /// EM iterations per restart (0 returns the initialisation, as scikit-learn).
    pub fn max_iter(mut self, v: usize) -> Self {
        self.max_iter = v;
        self
    }
    /// Restarts, each from its own seed; the best lower bound wins.
    pub fn n_init(mut self, v: usize) -> Self {
        self.n_init = v;
        self
    }
    /// Seed, as scikit-learn's `random_state`: numpy's MT19937 stream, restart `r` continuing
    /// it after restarts `0..r`.
    pub fn seed(mut self, v: u64) -> Self {
        self.seed = v;
        self
    }
    /// Standardise each channel (mean 0, unit variance) before EM; the model keeps the transform
    /// and scores raw input.
    pub fn standardize(mut self, v: bool) -> Self {
        self.standardize = v;
        self
    }
    /// Initialisation.
    pub fn init(mut self, v: Init) -> Self {
        self.init = v;
        self
    }
    /// Worker threads for restarts: 1 = strictly on the calling thread, 0 = all cores. A local
    /// rayon pool is used, never the global one.
    pub fn threads(mut self, v: usize) -> Self {
        self.threads = v;
        self
    }

    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.n_components
    }

    /// Checks every hyperparameter, reporting the first one out of range.
    ///
    /// # Errors
    /// [`GmmError::InvalidParam`] naming the field, its value and the valid range.
    pub fn validate(&self) -> Result<(), GmmError> {
        let bad = |name, value: String, expected| {
            Err(GmmError::InvalidParam {
                name,
                value,
                expected,
            })
        };
        if self.n_components == 0 {
            return bad("n_components", "0".into(), "at least 1");
        }
        if !(self.reg_covar.is_finite() && self.reg_covar >= 0.0) {
            return bad(
                "reg_covar",
                self.reg_covar.to_string(),
                "a finite value >= 0",
            );
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return bad("tol", self.tol.to_string(), "a finite value >= 0");
        }
        if self.n_init == 0 {
            return bad("n_init", "0".into(), "at least 1");
        }
        if self.max_iter > 1_000_000 {
            return bad(
                "max_iter",
                self.max_iter.to_string(),
                "at most 1000000 (0 = initialisation only)",
            );
        }
        if self.threads > 1024 {
            return bad(
                "threads",
                self.threads.to_string(),
                "0 (all cores) or 1..=1024",
            );
        }
        Ok(())
    }

    /// Fits a mixture to `data`: `n` rows of `dim` values, row-major.
    ///
    /// Deterministic: the same data, parameters and seed give the same model, whatever
    /// `threads` is.
    ///
    /// # Errors
    /// Invalid parameters ([`GmmError::InvalidParam`]), degenerate data (shape, non-finite
    /// values, fewer samples or distinct rows than components, constant channels that would
    /// divide by zero), bad explicit init, or a component that collapsed twice.
    pub fn fit(&self, data: &[f64], dim: usize) -> Result<FitResult, GmmError> {
        let start = Instant::now();
        self.validate()?;
        let prep = Prepared::new(self, data, dim)?;
        let restarts: Vec<usize> = (0..self.n_init).collect();
        let runs: Vec<Result<em::Run, GmmError>> = if self.threads == 1 || self.n_init == 1 {
            restarts.iter().map(|&r| em::run(&prep, self, r)).collect()
        } else {
            let pool = build_pool(self.threads)?;
            pool.install(|| {
                restarts
                    .par_iter()
                    .map(|&r| em::run(&prep, self, r))
                    .collect()
            })
        };
        let mut best: Option<(usize, em::Run)> = None;
        for (r, run) in runs.into_iter().enumerate() {
            let run = run?;
            // scikit-learn keeps the first restart and replaces it only on a strictly better bound.
            let better = match &best {
                None => true,
                Some((_, b)) => run.lower_bound > b.lower_bound,
            };
            if better {
                best = Some((r, run));
            }
        }
        let Some((best_restart, run)) = best else {
            return Err(GmmError::InvalidParam {
                name: "n_init",
                value: "0".into(),
                expected: "at least 1",
            });
        };
        let model = prep.into_model(self, &run.state);
        Ok(FitResult {
            model,
            converged: run.converged,
            n_iter: run.n_iter,
            lower_bound: run.lower_bound,
            lower_bound_history: run.history,
            best_restart,
            reseeded: run.reseeded,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

fn build_pool(threads: usize) -> Result<rayon::ThreadPool, GmmError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("gmm-fit-{i}"))
        .build()
        .map_err(|e| GmmError::ThreadPool {
            threads,
            message: e.to_string(),
        })
}

/// Fits many independent jobs, in parallel on `threads` workers (1 = on the calling thread,
/// 0 = all cores), returning results in input order. Each job runs single-threaded, so the
/// results are identical to fitting the jobs one by one.
///
/// # Errors
/// Each job's own error in its slot; a pool that cannot be built fails every slot.
pub fn fit_many(jobs: &[FitJob<'_>], threads: usize) -> Vec<Result<FitResult, GmmError>> {
    let one = |j: &FitJob<'_>| j.params.clone().threads(1).fit(j.data, j.dim);
    if threads == 1 || jobs.len() <= 1 {
        return jobs.iter().map(one).collect();
    }
    match build_pool(threads) {
        // Larger jobs first would balance better, but input order keeps scheduling simple and the
        // output order is fixed by `collect` regardless.
        Ok(pool) => pool.install(|| jobs.par_iter().with_max_len(1).map(one).collect()),
        Err(e) => jobs.iter().map(|_| Err(e.clone())).collect(),
    }
}
