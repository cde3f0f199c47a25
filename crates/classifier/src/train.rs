//! Training: the phase bank, DSM selection by cross-validation, and the filter parameters.
//!
//! Selection (the paper's "distribution similarity measure", done honestly): every candidate
//! mixture configuration (feature set, M, covariance type, `reg_covar`) is scored by its
//! classification success rate (CSR) under leave-one-run-out cross-validation over the training
//! runs, or on explicit validation runs. Each fold fits its scaling, mixtures and phase durations
//! on its own fitting runs only; test runs are not an argument here at all. For each
//! configuration and fold the held-out log-likelihoods are computed once, and the geometric
//! filter grid (leak × tempering) is scored on them. The best configuration wins (ties → smaller
//! M, then full before diag, then the feature sets in [`FeatureSet::ALL`] order, then smaller
//! `reg_covar`); its fold mixtures are kept, and the whole filter grid (stage cap × leak mode ×
//! leak × tempering, duration chains from each fold's own runs) is scored on their held-out
//! log-likelihoods, so the filter parameters come from the same cross-validation.
//! The whole table goes into the report. The final mixtures are then fitted on all training runs.
//!
//! Search ([`Search`]): `Grid` scores every feature set × M = 1..=m_max × covariance ×
//! `reg_covar`.
//! `Staged` (the default, to keep 2-core training fast) first sweeps M = 1..=m_max with full
//! covariance and the middle `reg_covar` on every feature set, then refines the best `refine`
//! values of M of each feature set over every covariance type and `reg_covar`.
//!
//! Fits run in parallel (rayon) over folds × configurations × phases; each fit has its own seed
//! (`seed + phase index`) and results are collected in a fixed order, so the same inputs and
//! seed give the same model regardless of thread count.

use crate::bank::{Bank, EmOptions, confusion, decide_filtered, fit_phase};
use crate::cv::{self, RunRef};
use crate::data::{FitData, Prepared, phase_names, rate_of};
use crate::error::ClassifierError;
use crate::features::FeatureSet;
use crate::filter::{
    FLOOR_RANGE, FilterParams, LEAK_RANGE, LeakMode, MAX_STAGES, TEMPERING_RANGE,
    chain_from_durations,
};
use crate::metrics::Confusion;
use crate::model::{
    Confidence, Covariance, MixtureConfig, Model, ModelParts, PriorKind, Priors, Provenance,
};
use contactd_gmm::Gmm;
use contactd_recording::Run;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// How the configuration space is searched.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Search {
    /// Every M × covariance × reg_covar.
    Grid,
    /// M sweep on full covariance with the middle reg_covar on each feature set, then the best
    /// `refine` values of M of each set over the whole covariance × reg_covar grid.
    Staged {
        /// How many values of M to refine.
        refine: usize,
    },
}

/// Which CV score picks the mixture configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SelectBy {
    /// Per-sample CSR (the paper's criterion).
    Raw,
    /// CSR after the temporal filter (with its best CV parameters).
    Filtered,
}

/// Training configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Largest M of the sweep.
    pub m_max: usize,
    /// Skip the mixture search and use this configuration (the filter is still chosen by CV
    /// when possible).
    pub fixed: Option<MixtureConfig>,
    /// Feature sets of the sweep (ignored with `fixed`, which names its own).
    pub feature_sets: Vec<FeatureSet>,
    /// Covariance types of the sweep.
    pub covariances: Vec<Covariance>,
    /// `reg_covar` values of the sweep (standardised units).
    pub reg_grid: Vec<f64>,
    /// Search strategy.
    pub search: Search,
    /// Filter leak values tried.
    pub leak_grid: Vec<f64>,
    /// Duration-chain stage caps tried for the selected configuration (1 = geometric
    /// durations; every configuration of the search is scored with 1).
    pub stage_cap_grid: Vec<u32>,
    /// Leak modes tried for the selected configuration, in order of preference on equal CV
    /// CSR (every configuration of the search is scored with [`LeakMode::Any`]). The default
    /// puts [`LeakMode::Forward`] first: the phases' order is known, so a filter that may go
    /// back against it has to earn that by a better CV score.
    pub leak_mode_grid: Vec<LeakMode>,
    /// Filter tempering values tried.
    pub tempering_grid: Vec<f64>,
    /// Emission floors `C` (nats) tried for the selected configuration, `None` = no floor
    /// (every configuration of the search is scored without; earlier entries win ties). The
    /// default tries none: on the bundled runs cross-validation rejected every floor, and each
    /// entry multiplies the filter search and the model file's filter table.
    pub floor_grid: Vec<Option<f64>>,
    /// Criterion for the mixture configuration.
    pub select_by: SelectBy,
    /// Class priors.
    pub priors: PriorKind,
    /// Tare window (s); 0 = off.
    pub tare_s: f64,
    /// EM iteration cap.
    pub max_iter: usize,
    /// EM tolerance on the mean log-likelihood.
    pub tol: f64,
    /// EM restarts.
    pub n_init: usize,
    /// Seed.
    pub seed: u64,
    /// At most this many samples per phase and fit (deterministic thinning; 0 = all).
    pub max_fit_samples: usize,
    /// Worker threads (0 = rayon's default).
    pub threads: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            m_max: 20,
            fixed: None,
            feature_sets: FeatureSet::ALL.to_vec(),
            covariances: vec![Covariance::Full, Covariance::Diag],
            reg_grid: vec![1e-6, 1e-4, 1e-3],
            search: Search::Staged { refine: 3 },
            leak_grid: vec![1e-12, 1e-9, 1e-6, 1e-4, 1e-2],
            stage_cap_grid: vec![1, 16, 64, 256, 1024],
            leak_mode_grid: vec![LeakMode::Forward, LeakMode::Any],
            tempering_grid: vec![0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0],
            floor_grid: no_floor(),
            select_by: SelectBy::Raw,
            priors: PriorKind::Equal,
            tare_s: 0.0,
            max_iter: 100,
            tol: 1e-3,
            n_init: 1,
            seed: 0,
            max_fit_samples: 0,
            threads: 0,
        }
    }
}

impl TrainConfig {
    /// Checks ranges; the error names the key.
    ///
    /// # Errors
    /// [`ClassifierError::Config`].
    pub fn validate(&self) -> Result<(), ClassifierError> {
        let bad = |key: &'static str, value: String, expected: &str| {
            Err(ClassifierError::Config {
                key,
                value,
                expected: expected.into(),
            })
        };
        if self.fixed.is_none() && !(1..=64).contains(&self.m_max) {
            return bad("m_max", self.m_max.to_string(), "1..=64");
        }
        if let Some(f) = &self.fixed {
            if !(1..=64).contains(&f.n_components) {
                return bad("fixed.n_components", f.n_components.to_string(), "1..=64");
            }
            if !(f.reg_covar.is_finite() && f.reg_covar >= 0.0) {
                return bad("fixed.reg_covar", f.reg_covar.to_string(), "finite ≥ 0");
            }
        }
        let mut sets = self.feature_sets.clone();
        sets.sort();
        sets.dedup();
        if self.feature_sets.is_empty() || sets.len() != self.feature_sets.len() {
            return bad(
                "feature_sets",
                format!("{:?}", self.feature_sets),
                "at least one of wrench, axis-invariant, no-twist, each once",
            );
        }
        if self.covariances.is_empty() {
            return bad("covariances", "[]".into(), "at least one of full, diag");
        }
        if self.reg_grid.is_empty() || self.reg_grid.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
            return bad(
                "reg_grid",
                format!("{:?}", self.reg_grid),
                "non-empty, finite ≥ 0",
            );
        }
        if let Search::Staged { refine } = self.search
            && refine == 0
        {
            return bad("search.refine", "0".into(), "≥ 1");
        }
        if self.leak_grid.is_empty()
            || self
                .leak_grid
                .iter()
                .any(|l| !(*l >= LEAK_RANGE.0 && *l <= LEAK_RANGE.1))
        {
            return bad(
                "leak_grid",
                format!("{:?}", self.leak_grid),
                &format!("non-empty, each in [{:e}, {}]", LEAK_RANGE.0, LEAK_RANGE.1),
            );
        }
        if self.tempering_grid.is_empty()
            || self
                .tempering_grid
                .iter()
                .any(|t| !(*t >= TEMPERING_RANGE.0 && *t <= TEMPERING_RANGE.1))
        {
            return bad(
                "tempering_grid",
                format!("{:?}", self.tempering_grid),
                &format!(
                    "non-empty, each in [{}, {}]",
                    TEMPERING_RANGE.0, TEMPERING_RANGE.1
                ),
            );
        }
        if self.stage_cap_grid.is_empty()
            || self
                .stage_cap_grid
                .iter()
                .any(|c| !(1..=MAX_STAGES).contains(c))
        {
            return bad(
                "stage_cap_grid",
                format!("{:?}", self.stage_cap_grid),
                &format!("non-empty, each in 1..={MAX_STAGES}"),
            );
        }
        if self.floor_grid.is_empty()
            || self
                .floor_grid
                .iter()
                .flatten()
                .any(|c| !(c.is_finite() && *c >= FLOOR_RANGE.0 && *c <= FLOOR_RANGE.1))
        {
            return bad(
                "floor_grid",
                format!("{:?}", self.floor_grid),
                &format!(
                    "non-empty, each none or in [{}, {}]",
                    FLOOR_RANGE.0, FLOOR_RANGE.1
                ),
            );
        }
        if self.leak_mode_grid.is_empty() {
            return bad(
                "leak_mode_grid",
                "[]".into(),
                "at least one of any, forward",
            );
        }
        if !(self.tare_s.is_finite() && (0.0..=60.0).contains(&self.tare_s)) {
            return bad("tare_s", self.tare_s.to_string(), "0..=60 s");
        }
        if self.max_iter == 0 {
            return bad("max_iter", "0".into(), "≥ 1");
        }
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return bad("tol", self.tol.to_string(), "finite > 0");
        }
        if self.n_init == 0 {
            return bad("n_init", "0".into(), "≥ 1");
        }
        Ok(())
    }

    fn em(&self) -> EmOptions {
        EmOptions {
            max_iter: self.max_iter,
            tol: self.tol,
            n_init: self.n_init,
            seed: self.seed,
        }
    }
}

/// One row of the CV table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CvRow {
    /// The configuration.
    pub config: MixtureConfig,
    /// Search stage that scored it (1 or 2; 0 = fixed).
    pub stage: u8,
    /// Pooled CV CSR of the raw decisions (0..1), `None` if a fit failed.
    pub cv_csr: Option<f64>,
    /// Pooled CV CSR after the filter with the best (leak, tempering) for this configuration.
    pub cv_csr_filtered: Option<f64>,
    /// That leak.
    pub leak: Option<f64>,
    /// That tempering.
    pub tempering: Option<f64>,
    /// Summed fitting time of every fold and phase (CPU seconds of EM, single-threaded each).
    pub fit_time_s: f64,
    /// The first failure, if any.
    pub error: Option<String>,
}

/// One fold as it was run (names of the runs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FoldReport {
    /// Runs the fold fitted on.
    pub fit: Vec<String>,
    /// Runs the fold scored on.
    pub score: Vec<String>,
}

fn no_floor() -> Vec<Option<f64>> {
    vec![None]
}

/// One point of the filter grid: what [`fold_filter`] takes besides a fold's durations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct FilterChoice {
    pub(crate) stage_cap: u32,
    pub(crate) leak_mode: LeakMode,
    pub(crate) leak: f64,
    pub(crate) tempering: f64,
    pub(crate) floor: Option<f64>,
}

impl FilterChoice {
    /// The choice a filter was built with.
    pub(crate) fn of(p: &FilterParams) -> FilterChoice {
        FilterChoice {
            stage_cap: p.stage_cap,
            leak_mode: p.leak_mode,
            leak: p.leak,
            tempering: p.tempering,
            floor: p.floor,
        }
    }

    /// The plain filter the mixture search scores every configuration with: geometric
    /// durations, leak into any phase, no floor.
    fn geometric(leak: f64, tempering: f64) -> FilterChoice {
        FilterChoice {
            stage_cap: 1,
            leak_mode: LeakMode::Any,
            leak,
            tempering,
            floor: None,
        }
    }
}

/// CV CSR of one filter setting for the selected configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FilterRow {
    /// Stage cap of the duration chains (1 = geometric durations).
    #[serde(default = "one")]
    pub stage_cap: u32,
    /// Leak mode.
    #[serde(default)]
    pub leak_mode: LeakMode,
    /// Leak.
    pub leak: f64,
    /// Tempering.
    pub tempering: f64,
    /// Emission floor (nats), `None` = none (reports written before it).
    #[serde(default)]
    pub floor: Option<f64>,
    /// Pooled CV CSR after the filter.
    pub cv_csr_filtered: f64,
}

fn one() -> u32 {
    1
}

/// What training did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The configuration used.
    pub config: TrainConfig,
    /// Phase names.
    pub phases: Vec<String>,
    /// Training run names.
    pub train_runs: Vec<String>,
    /// Validation run names.
    pub val_runs: Vec<String>,
    /// Sample rate (Hz) of the training runs.
    pub sample_rate_hz: f64,
    /// The folds.
    pub folds: Vec<FoldReport>,
    /// Every configuration scored, in search order.
    pub table: Vec<CvRow>,
    /// The chosen configuration.
    pub selected: MixtureConfig,
    /// Its CV CSR (raw), if CV ran.
    pub selected_cv_csr: Option<f64>,
    /// Its CV CSR after the filter, if CV ran.
    pub selected_cv_csr_filtered: Option<f64>,
    /// The filter grid on the chosen configuration.
    pub filter_table: Vec<FilterRow>,
    /// The filter parameters of the model.
    pub filter: FilterParams,
    /// Wall time of the cross-validated search (s).
    pub time_cv_s: f64,
    /// Wall time of the final fit (s).
    pub time_final_s: f64,
    /// Wall time of the whole training (s).
    pub time_total_s: f64,
    /// Things worth knowing (e.g. no CV possible, rates differ).
    pub warnings: Vec<String>,
}

/// Progress of a training, for a progress bar.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Fits done so far.
    pub done: usize,
    /// Fits planned so far (grows when stage 2 is planned).
    pub total: usize,
}

/// Trains without progress reporting; see [`train_with_progress`].
///
/// # Errors
/// See [`train_with_progress`].
pub fn train(
    cfg: &TrainConfig,
    train_runs: &[Run],
    val_runs: Option<&[Run]>,
) -> Result<(Model, TrainReport), ClassifierError> {
    train_with_progress(cfg, train_runs, val_runs, &|_| {})
}

/// Everything a CV search needs, prepared once.
struct CvContext<'a> {
    phases: &'a [String],
    train: &'a [Prepared],
    val: &'a [Prepared],
    folds: Vec<cv::Fold>,
    /// Per feature set (in `feature_sets` order), per fold.
    fold_data: Vec<Vec<FitData>>,
    feature_sets: Vec<FeatureSet>,
    cfg: &'a TrainConfig,
    rate: f64,
}

struct Scored {
    row: CvRow,
    /// The configuration's fold mixtures, fold-major (`folds × phases`); empty when a fit
    /// failed. Kept so the filter search scores the selected configuration without refitting.
    fits: Vec<Gmm>,
}

impl CvContext<'_> {
    /// Fold `f`'s fit data on `features` (always one of `feature_sets`: the configurations
    /// scored are built from them).
    fn data(&self, features: FeatureSet, f: usize) -> &FitData {
        let i = self
            .feature_sets
            .iter()
            .position(|&s| s == features)
            .unwrap_or(0);
        &self.fold_data[i][f]
    }

    fn scored_run(&self, r: RunRef) -> &Prepared {
        match r {
            RunRef::Train(i) => &self.train[i],
            RunRef::Val(i) => &self.val[i],
        }
    }

    fn grid(&self) -> Vec<(f64, f64)> {
        let mut g = Vec::new();
        for &l in &self.cfg.leak_grid {
            for &t in &self.cfg.tempering_grid {
                g.push((l, t));
            }
        }
        g
    }

    fn log_prior(&self, data: &FitData) -> Vec<f64> {
        log_priors(self.cfg.priors, &data.fractions)
    }

    /// Scores a list of configurations; fits run in parallel over (config, fold, phase).
    fn score(&self, configs: &[MixtureConfig], stage: u8, tick: &(dyn Fn() + Sync)) -> Vec<Scored> {
        let n = self.phases.len();
        let nf = self.folds.len();
        let em = self.cfg.em();
        let jobs: Vec<(usize, usize, usize)> = (0..configs.len())
            .flat_map(|c| (0..nf).flat_map(move |f| (0..n).map(move |k| (c, f, k))))
            .collect();
        let fits: Vec<(Result<Gmm, ClassifierError>, f64)> = jobs
            .par_iter()
            .map(|&(c, f, k)| {
                let t0 = Instant::now();
                let data = self.data(configs[c].features, f);
                let r = fit_phase(data, k, &configs[c], &em, &self.phases[k]);
                tick();
                (r, t0.elapsed().as_secs_f64())
            })
            .collect();
        let grid = self.grid();
        // Per (config, fold): the bank, then scores of the fold's held-out runs.
        let per_cf: Vec<(usize, usize)> = (0..configs.len())
            .flat_map(|c| (0..nf).map(move |f| (c, f)))
            .collect();
        let evals: Vec<Result<(Confusion, Vec<Confusion>), String>> = per_cf
            .par_iter()
            .map(|&(c, f)| {
                let base = (c * nf + f) * n;
                let mut mixtures = Vec::with_capacity(n);
                for k in 0..n {
                    match &fits[base + k].0 {
                        Ok(g) => mixtures.push(g.clone()),
                        Err(e) => return Err(e.to_string()),
                    }
                }
                let data = self.data(configs[c].features, f);
                let bank = Bank {
                    scaling: data.scaling.clone(),
                    mixtures,
                    log_prior: self.log_prior(data),
                };
                let mut raw = Confusion::new(self.phases);
                let mut filt = vec![Confusion::new(self.phases); grid.len()];
                for &r in &self.folds[f].score {
                    let run = self.scored_run(r);
                    let scores = bank.score(run);
                    raw.merge(&confusion(self.phases, &run.labels, &bank.decide(&scores)));
                    for (g, &(leak, tempering)) in grid.iter().enumerate() {
                        let p = fold_filter(data, &FilterChoice::geometric(leak, tempering));
                        filt[g].merge(&confusion(
                            self.phases,
                            &run.labels,
                            &decide_filtered(&p, &scores),
                        ));
                    }
                }
                Ok((raw, filt))
            })
            .collect();
        (0..configs.len())
            .map(|c| {
                let fit_time_s: f64 = (0..nf * n).map(|j| fits[c * nf * n + j].1).sum();
                let mut raw = Confusion::new(self.phases);
                let mut filt = vec![Confusion::new(self.phases); grid.len()];
                let mut error = None;
                for f in 0..nf {
                    match &evals[c * nf + f] {
                        Ok((r, fl)) => {
                            raw.merge(r);
                            for (a, b) in filt.iter_mut().zip(fl) {
                                a.merge(b);
                            }
                        }
                        Err(e) => {
                            if error.is_none() {
                                error = Some(e.clone());
                            }
                        }
                    }
                }
                if error.is_some() {
                    return Scored {
                        fits: Vec::new(),
                        row: CvRow {
                            config: configs[c],
                            stage,
                            cv_csr: None,
                            cv_csr_filtered: None,
                            leak: None,
                            tempering: None,
                            fit_time_s,
                            error,
                        },
                    };
                }
                let filter_csr: Vec<f64> = filt.iter().map(Confusion::csr).collect();
                let best = best_index(&filter_csr);
                Scored {
                    fits: fits[c * nf * n..(c + 1) * nf * n]
                        .iter()
                        .filter_map(|(r, _)| r.as_ref().ok().cloned())
                        .collect(),
                    row: CvRow {
                        config: configs[c],
                        stage,
                        cv_csr: Some(raw.csr()),
                        cv_csr_filtered: Some(filter_csr[best]),
                        leak: Some(grid[best].0),
                        tempering: Some(grid[best].1),
                        fit_time_s,
                        error: None,
                    },
                }
            })
            .collect()
    }

    /// The whole filter grid (stage cap × leak mode × leak × tempering, cap-major, so cheaper
    /// filters win ties) on the held-out scores of one configuration's fold mixtures `fits`
    /// (fold-major, as [`Scored::fits`]). Returns the rows in grid order.
    fn filter_search(&self, features: FeatureSet, fits: &[Gmm]) -> Vec<FilterRow> {
        let n = self.phases.len();
        let nf = self.folds.len();
        let scored: Vec<(usize, &Prepared, crate::bank::Scores)> = (0..nf)
            .flat_map(|f| self.folds[f].score.iter().map(move |&r| (f, r)))
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|(f, r)| {
                let data = self.data(features, f);
                let bank = Bank {
                    scaling: data.scaling.clone(),
                    mixtures: fits[f * n..(f + 1) * n].to_vec(),
                    log_prior: self.log_prior(data),
                };
                let run = self.scored_run(r);
                (f, run, bank.score(run))
            })
            .collect();
        let mut grid = Vec::new();
        for &stage_cap in &self.cfg.stage_cap_grid {
            for &leak_mode in &self.cfg.leak_mode_grid {
                for &floor in &self.cfg.floor_grid {
                    for &(leak, tempering) in &self.grid() {
                        grid.push(FilterChoice {
                            stage_cap,
                            leak_mode,
                            leak,
                            tempering,
                            floor,
                        });
                    }
                }
            }
        }
        grid.par_iter()
            .map(|choice| {
                let mut c = Confusion::new(self.phases);
                for (f, run, scores) in &scored {
                    let data = self.data(features, *f);
                    let p = fold_filter(data, choice);
                    c.merge(&confusion(
                        self.phases,
                        &run.labels,
                        &decide_filtered(&p, scores),
                    ));
                }
                FilterRow {
                    stage_cap: choice.stage_cap,
                    leak_mode: choice.leak_mode,
                    leak: choice.leak,
                    tempering: choice.tempering,
                    floor: choice.floor,
                    cv_csr_filtered: c.csr(),
                }
            })
            .collect()
    }
}

/// First index of the maximum (earlier grid points win ties: smaller leak, then smaller τ).
fn best_index(v: &[f64]) -> usize {
    let mut b = 0;
    for i in 1..v.len() {
        if v[i] > v[b] + 1e-12 {
            b = i;
        }
    }
    b
}

/// The filter for a fit on `data`: duration chains from its segment lengths with at most
/// `choice.stage_cap` stages per phase, and the chosen leak, tempering and floor.
pub(crate) fn fold_filter(data: &FitData, choice: &FilterChoice) -> FilterParams {
    let n = data.mean_duration.len();
    let (stages, stay) =
        chain_from_durations(&data.mean_duration, &data.var_duration, choice.stage_cap);
    FilterParams {
        stay,
        stages,
        stage_cap: choice.stage_cap,
        leak: choice.leak,
        leak_mode: choice.leak_mode,
        tempering: choice.tempering,
        floor: choice.floor,
        initial: smoothed_initial(&data.first, choice.leak, n),
    }
}

fn smoothed_initial(first: &[f64], leak: f64, n: usize) -> Vec<f64> {
    let s: f64 = first.iter().sum();
    if s <= 0.0 {
        return vec![1.0 / n as f64; n];
    }
    first
        .iter()
        .map(|f| (1.0 - leak) * f / s + leak / n as f64)
        .collect()
}

pub(crate) fn log_priors(kind: PriorKind, fractions: &[f64]) -> Vec<f64> {
    priors(kind, fractions).iter().map(|p| p.ln()).collect()
}

fn priors(kind: PriorKind, fractions: &[f64]) -> Vec<f64> {
    let n = fractions.len();
    match kind {
        PriorKind::Equal => vec![1.0 / n as f64; n],
        PriorKind::Trained => {
            // Floor so that a phase missing from training keeps a (small) chance.
            let floored: Vec<f64> = fractions.iter().map(|f| f.max(1e-6)).collect();
            let s: f64 = floored.iter().sum();
            floored.iter().map(|f| f / s).collect()
        }
    }
}

/// The selection key: better score first, then smaller M, full before diag, the feature sets in
/// [`FeatureSet::ALL`] order, smaller reg.
fn better(a: &CvRow, b: &CvRow, by: SelectBy) -> bool {
    let score = |r: &CvRow| match by {
        SelectBy::Raw => r.cv_csr,
        SelectBy::Filtered => r.cv_csr_filtered,
    };
    match (score(a), score(b)) {
        (Some(_), None) => true,
        (None, _) => false,
        (Some(x), Some(y)) => {
            if (x - y).abs() > 1e-12 {
                return x > y;
            }
            let ka = (
                a.config.n_components,
                a.config.covariance,
                a.config.features,
            );
            let kb = (
                b.config.n_components,
                b.config.covariance,
                b.config.features,
            );
            if ka != kb {
                return ka < kb;
            }
            a.config.reg_covar < b.config.reg_covar
        }
    }
}

/// Trains a model: prepares the runs, runs the search (unless `cfg.fixed`), picks the filter,
/// fits the final mixtures on all training runs and records everything in the report (also
/// stored in the model's provenance). `progress` is called after every EM fit.
///
/// # Errors
/// Bad configuration, unlabelled runs, mismatched phases, too few samples of a phase, or every
/// configuration failing.
pub fn train_with_progress(
    cfg: &TrainConfig,
    train_runs: &[Run],
    val_runs: Option<&[Run]>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(Model, TrainReport), ClassifierError> {
    cfg.validate()?;
    if cfg.threads > 0 {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .build()
            .map_err(|e| ClassifierError::Config {
                key: "threads",
                value: cfg.threads.to_string(),
                expected: format!("a thread count rayon accepts ({e})"),
            })?;
        return pool.install(|| train_inner(cfg, train_runs, val_runs, progress));
    }
    train_inner(cfg, train_runs, val_runs, progress)
}

fn train_inner(
    cfg: &TrainConfig,
    train_runs: &[Run],
    val_runs: Option<&[Run]>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(Model, TrainReport), ClassifierError> {
    let t_start = Instant::now();
    if train_runs.is_empty() {
        return Err(ClassifierError::NoRuns { what: "training" });
    }
    let val_runs = val_runs.unwrap_or(&[]);
    let all_refs: Vec<&Run> = train_runs.iter().collect();
    let phases = phase_names(&all_refs)?;
    let n = phases.len();
    let mut warnings = Vec::new();
    let rates: Vec<f64> = train_runs.iter().filter_map(rate_of).collect();
    let rate = rates.first().copied().unwrap_or(100.0);
    if rates.iter().any(|r| (r - rate).abs() > 0.01 * rate) {
        warnings.push(format!(
            "training runs have different sample rates {rates:?}; the filter uses {rate} Hz"
        ));
    }
    let train: Vec<Prepared> = train_runs
        .iter()
        .map(|r| Prepared::new(r, &phases, cfg.tare_s, rate, "training"))
        .collect::<Result<_, _>>()?;
    let val: Vec<Prepared> = val_runs
        .iter()
        .map(|r| Prepared::new(r, &phases, cfg.tare_s, rate, "validation"))
        .collect::<Result<_, _>>()?;

    let done = AtomicUsize::new(0);
    let total = AtomicUsize::new(0);
    let tick = || {
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(Progress {
            done: d,
            total: total.load(Ordering::Relaxed),
        });
    };

    let plan = cv::plan(train.len(), val.len());
    let mut table: Vec<CvRow> = Vec::new();
    let mut folds_report = Vec::new();
    let mut filter_table = Vec::new();
    let (selected, best_filter, sel_csr, sel_csr_f) = match plan {
        None => {
            let Some(fixed) = cfg.fixed else {
                return Err(ClassifierError::NothingToValidate {
                    n_train: train.len(),
                });
            };
            warnings.push(
                "no cross-validation possible (one training run, no validation runs): default filter parameters"
                    .into(),
            );
            (fixed, None, None, None)
        }
        Some(folds) => {
            for f in &folds {
                folds_report.push(FoldReport {
                    fit: f.fit.iter().map(|&i| train[i].name.clone()).collect(),
                    score: f
                        .score
                        .iter()
                        .map(|r| match *r {
                            RunRef::Train(i) => train[i].name.clone(),
                            RunRef::Val(i) => val[i].name.clone(),
                        })
                        .collect(),
                });
            }
            let feature_sets = match cfg.fixed {
                Some(f) => vec![f.features],
                None => cfg.feature_sets.clone(),
            };
            let fold_data: Vec<Vec<FitData>> = feature_sets
                .iter()
                .map(|&features| {
                    folds
                        .iter()
                        .map(|f| {
                            let refs: Vec<&Prepared> = f.fit.iter().map(|&i| &train[i]).collect();
                            FitData::new(&refs, n, cfg.tare_s, features, cfg.max_fit_samples)
                        })
                        .collect::<Result<Vec<_>, _>>()
                })
                .collect::<Result<_, _>>()?;
            let ctx = CvContext {
                phases: &phases,
                train: &train,
                val: &val,
                folds,
                fold_data,
                feature_sets,
                cfg,
                rate,
            };
            let nf = ctx.folds.len();
            let mut scored: Vec<Scored> = Vec::new();
            // Every (feature set, M) of the sweep.
            let sweep = ctx
                .feature_sets
                .iter()
                .flat_map(|&f| (1..=cfg.m_max).map(move |m| (f, m)));
            let stage1: Vec<MixtureConfig> = match (cfg.fixed, cfg.search) {
                (Some(f), _) => vec![f],
                (None, Search::Grid) => full_grid(cfg, sweep),
                (None, Search::Staged { .. }) => {
                    let reg = cfg.reg_grid[cfg.reg_grid.len() / 2];
                    let cov = if cfg.covariances.contains(&Covariance::Full) {
                        Covariance::Full
                    } else {
                        cfg.covariances[0]
                    };
                    sweep
                        .map(|(features, m)| MixtureConfig {
                            n_components: m,
                            covariance: cov,
                            reg_covar: reg,
                            features,
                        })
                        .collect()
                }
            };
            let stage_no = if cfg.fixed.is_some() { 0 } else { 1 };
            total.fetch_add(stage1.len() * nf * n, Ordering::Relaxed);
            scored.extend(ctx.score(&stage1, stage_no, &tick));
            if let (None, Search::Staged { refine }) = (cfg.fixed, cfg.search) {
                let mut order: Vec<usize> = (0..scored.len()).collect();
                order.sort_by(|&a, &b| {
                    if better(&scored[a].row, &scored[b].row, cfg.select_by) {
                        std::cmp::Ordering::Less
                    } else if better(&scored[b].row, &scored[a].row, cfg.select_by) {
                        std::cmp::Ordering::Greater
                    } else {
                        std::cmp::Ordering::Equal
                    }
                });
                // The best `refine` values of M of each feature set: every set gets the same
                // refinement, so the comparison between sets is not decided by stage 1 alone.
                let ms: Vec<(FeatureSet, usize)> = ctx
                    .feature_sets
                    .iter()
                    .flat_map(|&f| {
                        order
                            .iter()
                            .map(|&i| &scored[i].row)
                            .filter(move |r| r.error.is_none() && r.config.features == f)
                            .take(refine)
                            .map(|r| (r.config.features, r.config.n_components))
                    })
                    .collect();
                let stage2: Vec<MixtureConfig> = full_grid(cfg, ms.iter().copied())
                    .into_iter()
                    .filter(|c| !stage1.contains(c))
                    .collect();
                total.fetch_add(stage2.len() * nf * n, Ordering::Relaxed);
                scored.extend(ctx.score(&stage2, 2, &tick));
            }
            let mut best = 0;
            for i in 1..scored.len() {
                if better(&scored[i].row, &scored[best].row, cfg.select_by) {
                    best = i;
                }
            }
            let b = &scored[best];
            if b.row.error.is_some() {
                return Err(ClassifierError::AllFailed {
                    first: b.row.error.clone().unwrap_or_default(),
                });
            }
            filter_table = ctx.filter_search(b.row.config.features, &b.fits);
            let csrs: Vec<f64> = filter_table.iter().map(|r| r.cv_csr_filtered).collect();
            let fb = &filter_table[best_index(&csrs)];
            let _ = ctx.rate;
            let sel = (
                b.row.config,
                Some(FilterChoice {
                    stage_cap: fb.stage_cap,
                    leak_mode: fb.leak_mode,
                    leak: fb.leak,
                    tempering: fb.tempering,
                    floor: fb.floor,
                }),
                b.row.cv_csr,
                Some(fb.cv_csr_filtered),
            );
            table = scored.into_iter().map(|s| s.row).collect();
            sel
        }
    };
    let time_cv_s = t_start.elapsed().as_secs_f64();

    // Final fit on every training run.
    let t_final = Instant::now();
    let refs: Vec<&Prepared> = train.iter().collect();
    let data = FitData::new(&refs, n, cfg.tare_s, selected.features, cfg.max_fit_samples)?;
    total.fetch_add(n, Ordering::Relaxed);
    let em = cfg.em();
    let mixtures: Vec<Gmm> = (0..n)
        .into_par_iter()
        .map(|k| {
            let r = fit_phase(&data, k, &selected, &em, &phases[k]);
            tick();
            r
        })
        .collect::<Result<_, _>>()?;
    let filter = fold_filter(
        &data,
        &best_filter.unwrap_or(FilterChoice::geometric(1e-4, 0.2)),
    );
    let time_final_s = t_final.elapsed().as_secs_f64();
    let report = TrainReport {
        config: cfg.clone(),
        phases: phases.clone(),
        train_runs: train.iter().map(|r| r.name.clone()).collect(),
        val_runs: val.iter().map(|r| r.name.clone()).collect(),
        sample_rate_hz: rate,
        folds: folds_report,
        table,
        selected,
        selected_cv_csr: sel_csr,
        selected_cv_csr_filtered: sel_csr_f,
        filter_table,
        filter: filter.clone(),
        time_cv_s,
        time_final_s,
        time_total_s: t_start.elapsed().as_secs_f64(),
        warnings,
    };
    let source = |r: &Run| {
        if r.meta.source.is_empty() {
            r.meta.name.clone()
        } else {
            r.meta.source.clone()
        }
    };
    let model = Model::from_parts(ModelParts {
        phases,
        sample_rate_hz: rate,
        scaling: data.scaling.clone(),
        priors: Priors {
            kind: cfg.priors,
            values: priors(cfg.priors, &data.fractions),
        },
        config: selected,
        mixtures,
        filter,
        confidence: Confidence::default(),
        provenance: Provenance {
            created_by: format!("contactd-classifier {}", env!("CARGO_PKG_VERSION")),
            train_files: train_runs.iter().map(source).collect(),
            val_files: val_runs.iter().map(source).collect(),
            report: Some(report.clone()),
        },
    })?;
    Ok((model, report))
}

/// Every covariance type × `reg_covar` for each (feature set, M).
fn full_grid(
    cfg: &TrainConfig,
    ms: impl IntoIterator<Item = (FeatureSet, usize)>,
) -> Vec<MixtureConfig> {
    let mut out = Vec::new();
    for (features, m) in ms {
        for &covariance in &cfg.covariances {
            for &reg_covar in &cfg.reg_grid {
                out.push(MixtureConfig {
                    n_components: m,
                    covariance,
                    reg_covar,
                    features,
                });
            }
        }
    }
    out
}

/// Fits one bank (scaling + mixtures) on prepared runs with a fixed configuration; used by the
/// baselines in [`crate::eval`].
pub(crate) fn fit_bank(
    cfg: &TrainConfig,
    phases: &[String],
    runs: &[&Prepared],
    mix: &MixtureConfig,
) -> Result<(Bank, FitData), ClassifierError> {
    let data = FitData::new(
        runs,
        phases.len(),
        cfg.tare_s,
        mix.features,
        cfg.max_fit_samples,
    )?;
    let em = cfg.em();
    let mixtures: Vec<Gmm> = (0..phases.len())
        .into_par_iter()
        .map(|k| fit_phase(&data, k, mix, &em, &phases[k]))
        .collect::<Result<_, _>>()?;
    Ok((
        Bank {
            scaling: data.scaling.clone(),
            mixtures,
            log_prior: log_priors(cfg.priors, &data.fractions),
        },
        data,
    ))
}
