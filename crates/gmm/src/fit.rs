//! The fit entry points: [`GmmParams::fit`] (restarts of the EM run, the best one kept) and
//! [`fit_many`] for sweeps of independent fits on a local thread pool.

use std::time::Instant;

use rayon::prelude::*;

use crate::em::{self, Prepared};
use crate::error::GmmError;
use crate::model::Gmm;
use crate::params::GmmParams;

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
