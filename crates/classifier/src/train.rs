//! Training: the phase bank, DSM selection by cross-validation, calibration, the novelty
//! threshold and the filter parameters.
//!
//! Selection (the paper's "distribution similarity measure", done honestly): every candidate
//! (tare window, feature set, M, covariance type, `reg_covar`) is scored by its classification
//! success rate (CSR) under run-grouped k-fold cross-validation over the training runs
//! ([`cv::plan`]: leave-one-run-out up to `max_folds` runs), or on explicit validation runs.
//! Each fold fits its scaling, mixtures and phase durations on its own fitting runs only; test
//! runs are not an argument here at all. The winner is picked by the [`Selection`] rule (by
//! default the one-standard-error rule over the fold CSRs: the simplest candidate within the
//! noise of the best); its fold mixtures are kept, and on their held-out log-likelihoods the
//! whole filter grid (stage cap × leak mode × leak × tempering, duration chains from each
//! fold's own runs) is scored, a temperature for the raw posteriors is fitted (held-out
//! log-loss), and the novelty threshold is set. The whole table goes into the report. The
//! final mixtures are then fitted on all training runs.
//!
//! Search ([`Search`]): `Grid` scores everything; `Staged` (the default) walks M = 1, 2, …
//! for every tare × feature set × covariance type at once and stops each series when it stops
//! improving, then refines the best few over `reg_covar`.
//!
//! Fits run in parallel (rayon) over candidates × folds × phases; each fit has its own seed
//! (`seed + phase index`) and results are collected in a fixed order, so the same inputs and
//! seed give the same model regardless of thread count.

use crate::bank::{Bank, EmOptions, Scores, confusion, decide_filtered, fit_phase};
use crate::cv::{self, RunRef};
use crate::data::{FitData, Prepared, phase_names, rate_of};
use crate::error::ClassifierError;
use crate::features::FeatureSet;
use crate::filter::{
    FLOOR_RANGE, FilterParams, ForwardFilter, LEAK_RANGE, LeakMode, MAX_STAGES, TEMPERING_RANGE,
    chain_from_durations,
};
use crate::metrics::{Calibration, Confusion};
use crate::model::{
    Confidence, Covariance, MixtureConfig, Model, ModelParts, PriorKind, Priors, Provenance,
};
use crate::{DIM, MAX_PHASES};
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
    /// Every tare × feature set × M × covariance × reg_covar.
    Grid,
    /// For every tare × feature set × covariance type, M = 1, 2, … with the middle
    /// `reg_covar` until `patience` values of M in a row do not improve that series' CV CSR
    /// (or it falls `drop_margin` behind the best series); then the best `refine`
    /// configurations are scored at every other `reg_covar`.
    Staged {
        /// How many configurations to refine over `reg_covar`.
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

/// How the winner is picked from the CV table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The one-standard-error rule: among the configurations whose mean fold CSR is within
    /// one standard error (over folds) of the best mean, a tared one before an untared one,
    /// then the one with the fewest parameters. Differences inside the fold-to-fold noise do
    /// not buy a richer model, nor give up indifference to sensor offsets.
    OneSe,
    /// The best mean fold CSR (ties: fewer parameters).
    Best,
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
    /// Staged search: values of M in a row without improvement before a series stops.
    pub patience: usize,
    /// Staged search: a series more than this (CSR, 0..1) behind the best series stops.
    pub drop_margin: f64,
    /// At most this many run-grouped folds ([`cv::plan`]).
    pub max_folds: usize,
    /// The selection rule.
    pub selection: Selection,
    /// Filter leak values tried.
    pub leak_grid: Vec<f64>,
    /// Duration-chain stage caps tried for the selected configuration (1 = geometric
    /// durations).
    pub stage_cap_grid: Vec<u32>,
    /// Leak modes tried for the selected configuration, in order of preference on equal CV
    /// CSR. The default is [`LeakMode::Any`] alone: over many splits of the bundled runs a
    /// forward-only leak lost on average and badly in the worst split (a wrong early switch
    /// cannot be undone), see docs/notes/classifier.md.
    pub leak_mode_grid: Vec<LeakMode>,
    /// Filter tempering values tried.
    pub tempering_grid: Vec<f64>,
    /// Emission floors `C` (nats) tried for the selected configuration, `None` = no floor.
    pub floor_grid: Vec<Option<f64>>,
    /// Criterion for the mixture configuration.
    pub select_by: SelectBy,
    /// Class priors.
    pub priors: PriorKind,
    /// Tare windows (s; 0 = off) tried as a cross-validated choice.
    pub tare_grid: Vec<f64>,
    /// Fit a temperature for the raw posteriors on the held-out folds.
    pub calibrate: bool,
    /// Novelty threshold: `median − margin · (median − q0.001)` of the held-out samples'
    /// best log-likelihoods; `None` = no unknown-contact output.
    pub novelty_margin: Option<f64>,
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
            feature_sets: FeatureSet::DEFAULT_SEARCH.to_vec(),
            covariances: vec![Covariance::Full, Covariance::Diag],
            reg_grid: vec![1e-6, 1e-4, 1e-3],
            search: Search::Staged { refine: 3 },
            patience: 3,
            drop_margin: 0.05,
            max_folds: 6,
            selection: Selection::OneSe,
            leak_grid: vec![1e-12, 1e-9, 1e-6, 1e-4, 1e-2],
            stage_cap_grid: vec![1, 16, 64, 256],
            leak_mode_grid: vec![LeakMode::Any],
            tempering_grid: vec![0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0],
            floor_grid: no_floor(),
            select_by: SelectBy::Raw,
            priors: PriorKind::Equal,
            tare_grid: vec![0.0, 0.5],
            calibrate: true,
            novelty_margin: Some(3.0),
            max_iter: 100,
            tol: 1e-3,
            n_init: 1,
            seed: 0,
            max_fit_samples: 4000,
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
                "at least one of wrench, axis-invariant, no-twist, context, each once",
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
        if self.tare_grid.is_empty()
            || self
                .tare_grid
                .iter()
                .any(|t| !(t.is_finite() && (0.0..=60.0).contains(t)))
        {
            return bad(
                "tare_grid",
                format!("{:?}", self.tare_grid),
                "non-empty, each 0..=60 s",
            );
        }
        if self.max_folds < 2 {
            return bad("max_folds", self.max_folds.to_string(), "≥ 2");
        }
        if self.patience == 0 {
            return bad("patience", "0".into(), "≥ 1");
        }
        if !(self.drop_margin.is_finite() && self.drop_margin > 0.0) {
            return bad("drop_margin", self.drop_margin.to_string(), "finite > 0");
        }
        if let Some(m) = self.novelty_margin
            && !(m.is_finite() && m > 0.0)
        {
            return bad("novelty_margin", m.to_string(), "finite > 0");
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
    /// Tare window (s) the configuration was scored with.
    #[serde(default)]
    pub tare_s: f64,
    /// The configuration.
    pub config: MixtureConfig,
    /// Search stage that scored it (1 or 2; 0 = fixed).
    pub stage: u8,
    /// Pooled CV CSR of the raw decisions (0..1), `None` if a fit failed.
    pub cv_csr: Option<f64>,
    /// Mean over folds of the fold CSR (raw), the selection's score.
    #[serde(default)]
    pub cv_csr_mean: Option<f64>,
    /// Standard error of that mean (fold-to-fold standard deviation / √folds).
    #[serde(default)]
    pub cv_csr_se: Option<f64>,
    /// Pooled CV CSR after the geometric filter with the best (leak, tempering), when the
    /// selection is by filtered CSR (otherwise not computed: it is the search's main cost).
    pub cv_csr_filtered: Option<f64>,
    /// That leak.
    pub leak: Option<f64>,
    /// That tempering.
    pub tempering: Option<f64>,
    /// Free parameters per phase mixture (weights, means, covariances).
    #[serde(default)]
    pub n_params: usize,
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

/// How far the held-out posteriors could be trusted, and the novelty threshold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceReport {
    /// Temperature chosen for the raw posteriors (1 = none).
    pub raw_temperature: f64,
    /// Expected calibration error of the raw posteriors on the held-out folds, before and
    /// after the temperature.
    pub ece_raw_uncalibrated: f64,
    /// After.
    pub ece_raw: f64,
    /// Expected calibration error of the filtered posteriors on the held-out folds.
    pub ece_filtered: f64,
    /// Reliability bins of the raw (calibrated) and filtered posteriors on the held-out folds.
    pub reliability_raw: Calibration,
    /// Same, filtered.
    pub reliability_filtered: Calibration,
    /// The novelty threshold (nats), if one was chosen.
    pub novelty_threshold: Option<f64>,
    /// Held-out normal samples below it (the false-alarm rate the threshold was set for).
    pub novelty_false_alarm_cv: Option<f64>,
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
    /// Its tare window (s).
    pub selected_tare_s: f64,
    /// Its CV CSR (raw, pooled), if CV ran.
    pub selected_cv_csr: Option<f64>,
    /// Its CV CSR after the filter, if CV ran.
    pub selected_cv_csr_filtered: Option<f64>,
    /// The configuration with the best mean fold CSR (what the argmax rule would pick), for
    /// comparison with the selection rule.
    pub best_by_mean: Option<CvRow>,
    /// The filter grid on the chosen configuration.
    pub filter_table: Vec<FilterRow>,
    /// The filter parameters of the model.
    pub filter: FilterParams,
    /// Calibration and novelty, if CV ran.
    pub confidence: Option<ConfidenceReport>,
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
    /// Fits planned so far (grows as the staged search plans each round).
    pub total: usize,
    /// Seconds since training started.
    pub elapsed_s: f64,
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

/// A candidate of the search: a tare window (index into `tare_grid`) and a mixture
/// configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Candidate {
    tare: usize,
    mix: MixtureConfig,
}

/// Everything a CV search needs, prepared once.
struct CvContext<'a> {
    phases: &'a [String],
    /// Per tare window (`cfg.tare_grid`): the prepared training and validation runs.
    train: Vec<Vec<Prepared>>,
    val: Vec<Vec<Prepared>>,
    folds: Vec<cv::Fold>,
    feature_sets: Vec<FeatureSet>,
    /// Per tare window, per feature set (in `feature_sets` order), per fold.
    fold_data: Vec<Vec<Vec<FitData>>>,
    cfg: &'a TrainConfig,
    rate: f64,
}

struct Scored {
    row: CvRow,
    cand: Candidate,
    /// The candidate's fold mixtures, fold-major (`folds × phases`); empty when a fit failed.
    /// Kept so the filter search and calibration use the selected candidate without refitting.
    fits: Vec<Gmm>,
}

/// One held-out run of one fold with its per-sample log-likelihoods.
struct HeldOut<'a> {
    fold: usize,
    run: &'a Prepared,
    scores: Scores,
}

/// Free parameters of one phase's mixture: weights, means and covariances.
fn n_params(mix: &MixtureConfig) -> usize {
    let (m, d) = (mix.n_components, DIM);
    let cov = match mix.covariance {
        Covariance::Full => d * (d + 1) / 2,
        Covariance::Diag => d,
    };
    m * (d + cov) + m - 1
}

/// Mean and standard error of per-fold values.
fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, 0.0);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

impl CvContext<'_> {
    fn data(&self, c: &Candidate, f: usize) -> &FitData {
        let i = self
            .feature_sets
            .iter()
            .position(|&s| s == c.mix.features)
            .unwrap_or(0);
        &self.fold_data[c.tare][i][f]
    }

    fn scored_run(&self, tare: usize, r: RunRef) -> &Prepared {
        match r {
            RunRef::Train(i) => &self.train[tare][i],
            RunRef::Val(i) => &self.val[tare][i],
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

    fn bank(&self, c: &Candidate, f: usize, mixtures: Vec<Gmm>) -> Bank {
        let data = self.data(c, f);
        Bank {
            scaling: data.scaling.clone(),
            rate_hz: self.rate,
            mixtures,
            log_prior: log_priors(self.cfg.priors, &data.fractions),
        }
    }

    /// Scores candidates; fits run in parallel over (candidate, fold, phase).
    fn score(&self, cands: &[Candidate], stage: u8, tick: &(dyn Fn() + Sync)) -> Vec<Scored> {
        let n = self.phases.len();
        let nf = self.folds.len();
        let em = self.cfg.em();
        let jobs: Vec<(usize, usize, usize)> = (0..cands.len())
            .flat_map(|c| (0..nf).flat_map(move |f| (0..n).map(move |k| (c, f, k))))
            .collect();
        let fits: Vec<(Result<Gmm, ClassifierError>, f64)> = jobs
            .par_iter()
            .map(|&(c, f, k)| {
                let t0 = Instant::now();
                let data = self.data(&cands[c], f);
                let r = fit_phase(data, k, &cands[c].mix, &em, &self.phases[k]);
                tick();
                (r, t0.elapsed().as_secs_f64())
            })
            .collect();
        let filtered = self.cfg.select_by == SelectBy::Filtered;
        let grid = if filtered { self.grid() } else { Vec::new() };
        let per_cf: Vec<(usize, usize)> = (0..cands.len())
            .flat_map(|c| (0..nf).map(move |f| (c, f)))
            .collect();
        type FoldScore = Result<(Confusion, Vec<Confusion>), String>;
        let evals: Vec<FoldScore> = per_cf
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
                let cand = &cands[c];
                let bank = self.bank(cand, f, mixtures);
                let data = self.data(cand, f);
                let mut raw = Confusion::new(self.phases);
                let mut filt = vec![Confusion::new(self.phases); grid.len()];
                for &r in &self.folds[f].score {
                    let run = self.scored_run(cand.tare, r);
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
        (0..cands.len())
            .map(|c| {
                let fit_time_s: f64 = (0..nf * n).map(|j| fits[c * nf * n + j].1).sum();
                let mut raw = Confusion::new(self.phases);
                let mut filt = vec![Confusion::new(self.phases); grid.len()];
                let mut fold_csr = Vec::with_capacity(nf);
                let mut error = None;
                for f in 0..nf {
                    match &evals[c * nf + f] {
                        Ok((r, fl)) => {
                            raw.merge(r);
                            if r.total() > 0 {
                                fold_csr.push(r.csr());
                            }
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
                let mut row = CvRow {
                    tare_s: self.cfg.tare_grid[cands[c].tare],
                    config: cands[c].mix,
                    stage,
                    cv_csr: None,
                    cv_csr_mean: None,
                    cv_csr_se: None,
                    cv_csr_filtered: None,
                    leak: None,
                    tempering: None,
                    n_params: n_params(&cands[c].mix),
                    fit_time_s,
                    error,
                };
                if row.error.is_some() {
                    return Scored {
                        row,
                        cand: cands[c],
                        fits: Vec::new(),
                    };
                }
                let (mean, se) = mean_se(&fold_csr);
                row.cv_csr = Some(raw.csr());
                row.cv_csr_mean = Some(mean);
                row.cv_csr_se = Some(se);
                if filtered {
                    let filter_csr: Vec<f64> = filt.iter().map(Confusion::csr).collect();
                    let best = best_index(&filter_csr);
                    row.cv_csr_filtered = Some(filter_csr[best]);
                    row.leak = Some(grid[best].0);
                    row.tempering = Some(grid[best].1);
                }
                Scored {
                    row,
                    cand: cands[c],
                    fits: fits[c * nf * n..(c + 1) * nf * n]
                        .iter()
                        .filter_map(|(r, _)| r.as_ref().ok().cloned())
                        .collect(),
                }
            })
            .collect()
    }

    /// The held-out log-likelihoods of one candidate's fold mixtures `fits` (fold-major).
    fn held_out(&self, c: &Candidate, fits: &[Gmm]) -> Vec<HeldOut<'_>> {
        let n = self.phases.len();
        (0..self.folds.len())
            .flat_map(|f| self.folds[f].score.iter().map(move |&r| (f, r)))
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|(f, r)| {
                let bank = self.bank(c, f, fits[f * n..(f + 1) * n].to_vec());
                let run = self.scored_run(c.tare, r);
                HeldOut {
                    fold: f,
                    run,
                    scores: bank.score(run),
                }
            })
            .collect()
    }

    /// The whole filter grid (stage cap × leak mode × floor × leak × tempering, cap-major, so
    /// cheaper filters win ties) on held-out scores. Returns the rows in grid order.
    fn filter_search(&self, c: &Candidate, held: &[HeldOut<'_>]) -> Vec<FilterRow> {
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
                let mut conf = Confusion::new(self.phases);
                for h in held {
                    let p = fold_filter(self.data(c, h.fold), choice);
                    conf.merge(&confusion(
                        self.phases,
                        &h.run.labels,
                        &decide_filtered(&p, &h.scores),
                    ));
                }
                FilterRow {
                    stage_cap: choice.stage_cap,
                    leak_mode: choice.leak_mode,
                    leak: choice.leak,
                    tempering: choice.tempering,
                    floor: choice.floor,
                    cv_csr_filtered: conf.csr(),
                }
            })
            .collect()
    }

    /// Calibration of the held-out posteriors and the novelty threshold.
    fn confidence(
        &self,
        c: &Candidate,
        held: &[HeldOut<'_>],
        filter: &FilterChoice,
    ) -> ConfidenceReport {
        let n = self.phases.len();
        // (log prior + log-likelihood per phase, label index) of every labelled held-out sample.
        let mut samples: Vec<([f64; MAX_PHASES], usize)> = Vec::new();
        let mut novelty: Vec<f64> = Vec::new();
        let mut filtered = Calibration::new();
        for h in held {
            let lp = log_priors(self.cfg.priors, &self.data(c, h.fold).fractions);
            let p = fold_filter(self.data(c, h.fold), filter);
            let mut ff = ForwardFilter::new(&p);
            let mut post = [0.0; MAX_PHASES];
            for (i, s) in h.scores.iter().enumerate() {
                let Some(ll) = s else { continue };
                let best = ll[..n].iter().copied().fold(f64::NEG_INFINITY, f64::max);
                if best.is_finite() {
                    novelty.push(best);
                }
                let stepped = ff.step(&ll[..n], &mut post);
                let l = h.run.labels[i] as usize;
                if l == 0 || l > n || !best.is_finite() {
                    continue;
                }
                let mut a = [f64::NEG_INFINITY; MAX_PHASES];
                for k in 0..n {
                    a[k] = ll[k] + lp[k];
                }
                samples.push((a, l - 1));
                if stepped {
                    let (d, pd) = argmax(&post[..n]);
                    filtered.add(pd, d == l - 1);
                }
            }
        }
        let calib = |t: f64| {
            let mut cal = Calibration::new();
            let mut nll = 0.0;
            for (a, l) in &samples {
                let (d, pd, lnp_l) = tempered(&a[..n], *l, t);
                cal.add(pd, d == *l);
                nll -= lnp_l;
            }
            (cal, nll)
        };
        let (before, _) = calib(1.0);
        let mut t_best = 1.0;
        if self.cfg.calibrate && !samples.is_empty() {
            let mut best_nll = f64::INFINITY;
            for &t in TEMPERATURE_GRID {
                let (_, nll) = calib(t);
                if nll < best_nll - 1e-9 {
                    best_nll = nll;
                    t_best = t;
                }
            }
        }
        let (after, _) = calib(t_best);
        let (threshold, fa) = match self.cfg.novelty_margin {
            Some(margin) if novelty.len() >= 100 => {
                novelty.sort_by(f64::total_cmp);
                let median = novelty[novelty.len() / 2];
                let q = novelty[(0.001 * (novelty.len() - 1) as f64) as usize];
                let th = median - margin * (median - q);
                let below = novelty.iter().filter(|&&v| v < th).count();
                (Some(th), Some(below as f64 / novelty.len() as f64))
            }
            _ => (None, None),
        };
        ConfidenceReport {
            raw_temperature: t_best,
            ece_raw_uncalibrated: before.ece(),
            ece_raw: after.ece(),
            ece_filtered: filtered.ece(),
            reliability_raw: after,
            reliability_filtered: filtered,
            novelty_threshold: threshold,
            novelty_false_alarm_cv: fa,
        }
    }
}

/// Temperatures tried for the raw posteriors (1 = as fitted).
const TEMPERATURE_GRID: &[f64] = &[
    0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0, 25.0,
    32.0, 40.0, 50.0, 64.0, 80.0, 100.0,
];

fn argmax(v: &[f64]) -> (usize, f64) {
    let mut b = 0;
    for k in 1..v.len() {
        if v[k] > v[b] {
            b = k;
        }
    }
    (b, v[b])
}

/// The decision, its probability and `ln p(label)` of `softmax(a / t)`.
fn tempered(a: &[f64], label: usize, t: f64) -> (usize, f64, f64) {
    let (d, max) = argmax(a);
    let z: f64 = a.iter().map(|x| ((x - max) / t).exp()).sum();
    let lnz = z.ln();
    (d, (-lnz).exp(), (a[label] - max) / t - lnz)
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

fn score_of(r: &CvRow, by: SelectBy) -> Option<f64> {
    match by {
        SelectBy::Raw => r.cv_csr_mean,
        SelectBy::Filtered => r.cv_csr_filtered,
    }
}

/// The index of the best score (ties: fewer parameters, then earlier in search order).
fn best_row(rows: &[CvRow], by: SelectBy) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, r) in rows.iter().enumerate() {
        let Some(s) = score_of(r, by) else { continue };
        match best {
            None => best = Some(i),
            Some(b) => {
                let sb = score_of(&rows[b], by).unwrap_or(f64::NEG_INFINITY);
                if s > sb + 1e-12 || ((s - sb).abs() <= 1e-12 && r.n_params < rows[b].n_params) {
                    best = Some(i);
                }
            }
        }
    }
    best
}

/// The row `rule` selects: see [`Selection`]. Within one standard error of the best, a tared
/// candidate is preferred to an untared one before the parameter count decides: the two are
/// then indistinguishable on the training runs, and only the tared one is indifferent to a
/// constant sensor offset, which a run on another day will have.
fn select(rows: &[CvRow], rule: Selection, by: SelectBy) -> Option<usize> {
    let best = best_row(rows, by)?;
    if rule == Selection::Best {
        return Some(best);
    }
    let top = score_of(&rows[best], by)?;
    let se = rows[best].cv_csr_se.unwrap_or(0.0);
    let key = |r: &CvRow| (r.tare_s == 0.0, r.n_params);
    let mut pick = best;
    for (i, r) in rows.iter().enumerate() {
        let Some(s) = score_of(r, by) else { continue };
        if s + 1e-12 < top - se {
            continue;
        }
        let p = &rows[pick];
        let sp = score_of(p, by).unwrap_or(f64::NEG_INFINITY);
        if key(r) < key(p) || (key(r) == key(p) && s > sp + 1e-12) {
            pick = i;
        }
    }
    Some(pick)
}

/// Trains a model: prepares the runs, runs the search (unless `cfg.fixed`), picks the filter,
/// calibrates, fits the final mixtures on all training runs and records everything in the
/// report (also stored in the model's provenance). `progress` is called after every EM fit.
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

/// What the search settled on.
struct Selected {
    tare_s: f64,
    mix: MixtureConfig,
    filter: Option<FilterChoice>,
    cv_csr: Option<f64>,
    cv_csr_filtered: Option<f64>,
    confidence: Option<ConfidenceReport>,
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
    let tares = &cfg.tare_grid;
    let prepare = |runs: &[Run], tare: f64, what: &'static str| {
        runs.iter()
            .map(|r| Prepared::new(r, &phases, tare, rate, what))
            .collect::<Result<Vec<_>, _>>()
    };
    let train: Vec<Vec<Prepared>> = tares
        .iter()
        .map(|&t| prepare(train_runs, t, "training"))
        .collect::<Result<_, _>>()?;
    let val: Vec<Vec<Prepared>> = tares
        .iter()
        .map(|&t| prepare(val_runs, t, "validation"))
        .collect::<Result<_, _>>()?;

    let done = AtomicUsize::new(0);
    let total = AtomicUsize::new(0);
    let tick = || {
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(Progress {
            done: d,
            total: total.load(Ordering::Relaxed),
            elapsed_s: t_start.elapsed().as_secs_f64(),
        });
    };

    let plan = cv::plan(train_runs.len(), val_runs.len(), cfg.max_folds);
    let mut table: Vec<CvRow> = Vec::new();
    let mut folds_report = Vec::new();
    let mut filter_table = Vec::new();
    let mut best_by_mean = None;
    let selected = match plan {
        None => {
            let Some(fixed) = cfg.fixed else {
                return Err(ClassifierError::NothingToValidate {
                    n_train: train_runs.len(),
                });
            };
            warnings.push(
                "no cross-validation possible (one training run, no validation runs): default filter parameters, no calibration, no novelty threshold"
                    .into(),
            );
            Selected {
                tare_s: tares[0],
                mix: fixed,
                filter: None,
                cv_csr: None,
                cv_csr_filtered: None,
                confidence: None,
            }
        }
        Some(folds) => {
            for f in &folds {
                folds_report.push(FoldReport {
                    fit: f.fit.iter().map(|&i| train[0][i].name.clone()).collect(),
                    score: f
                        .score
                        .iter()
                        .map(|r| match *r {
                            RunRef::Train(i) => train[0][i].name.clone(),
                            RunRef::Val(i) => val[0][i].name.clone(),
                        })
                        .collect(),
                });
            }
            let feature_sets = match cfg.fixed {
                Some(f) => vec![f.features],
                None => cfg.feature_sets.clone(),
            };
            let fold_data: Vec<Vec<Vec<FitData>>> = (0..tares.len())
                .map(|t| {
                    feature_sets
                        .iter()
                        .map(|&features| {
                            folds
                                .iter()
                                .map(|f| {
                                    let refs: Vec<&Prepared> =
                                        f.fit.iter().map(|&i| &train[t][i]).collect();
                                    FitData::new(
                                        &refs,
                                        n,
                                        tares[t],
                                        features,
                                        rate,
                                        cfg.max_fit_samples,
                                    )
                                })
                                .collect::<Result<Vec<_>, _>>()
                        })
                        .collect::<Result<Vec<_>, _>>()
                })
                .collect::<Result<_, _>>()?;
            let ctx = CvContext {
                phases: &phases,
                train,
                val,
                folds,
                feature_sets,
                fold_data,
                cfg,
                rate,
            };
            let scored = search(&ctx, &total, &tick);
            let rows: Vec<CvRow> = scored.iter().map(|s| s.row.clone()).collect();
            let Some(pick) = select(&rows, cfg.selection, cfg.select_by) else {
                return Err(ClassifierError::AllFailed {
                    first: rows
                        .iter()
                        .find_map(|r| r.error.clone())
                        .unwrap_or_default(),
                });
            };
            best_by_mean = best_row(&rows, cfg.select_by).map(|i| rows[i].clone());
            let b = &scored[pick];
            let held = ctx.held_out(&b.cand, &b.fits);
            filter_table = ctx.filter_search(&b.cand, &held);
            let csrs: Vec<f64> = filter_table.iter().map(|r| r.cv_csr_filtered).collect();
            let fb = &filter_table[best_index(&csrs)];
            let choice = FilterChoice {
                stage_cap: fb.stage_cap,
                leak_mode: fb.leak_mode,
                leak: fb.leak,
                tempering: fb.tempering,
                floor: fb.floor,
            };
            let confidence = ctx.confidence(&b.cand, &held, &choice);
            let sel = Selected {
                tare_s: tares[b.cand.tare],
                mix: b.cand.mix,
                filter: Some(choice),
                cv_csr: b.row.cv_csr,
                cv_csr_filtered: Some(fb.cv_csr_filtered),
                confidence: Some(confidence),
            };
            table = rows;
            sel
        }
    };
    let time_cv_s = t_start.elapsed().as_secs_f64();

    // Final fit on every training run.
    let t_final = Instant::now();
    let final_runs = prepare(train_runs, selected.tare_s, "training")?;
    let refs: Vec<&Prepared> = final_runs.iter().collect();
    let data = FitData::new(
        &refs,
        n,
        selected.tare_s,
        selected.mix.features,
        rate,
        cfg.max_fit_samples,
    )?;
    total.fetch_add(n, Ordering::Relaxed);
    let em = cfg.em();
    let mixtures: Vec<Gmm> = (0..n)
        .into_par_iter()
        .map(|k| {
            let r = fit_phase(&data, k, &selected.mix, &em, &phases[k]);
            tick();
            r
        })
        .collect::<Result<_, _>>()?;
    let filter = fold_filter(
        &data,
        &selected
            .filter
            .unwrap_or(FilterChoice::geometric(1e-4, 0.2)),
    );
    let confidence = match &selected.confidence {
        Some(c) => Confidence {
            raw_temperature: c.raw_temperature,
            novelty_threshold: c.novelty_threshold,
        },
        None => Confidence::default(),
    };
    let time_final_s = t_final.elapsed().as_secs_f64();
    let report = TrainReport {
        config: cfg.clone(),
        phases: phases.clone(),
        train_runs: final_runs.iter().map(|r| r.name.clone()).collect(),
        val_runs: val_runs.iter().map(|r| r.meta.name.clone()).collect(),
        sample_rate_hz: rate,
        folds: folds_report,
        table,
        selected: selected.mix,
        selected_tare_s: selected.tare_s,
        selected_cv_csr: selected.cv_csr,
        selected_cv_csr_filtered: selected.cv_csr_filtered,
        best_by_mean,
        filter_table,
        filter: filter.clone(),
        confidence: selected.confidence.clone(),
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
        config: selected.mix,
        mixtures,
        filter,
        confidence,
        provenance: Provenance {
            created_by: format!("contactd-classifier {}", env!("CARGO_PKG_VERSION")),
            train_files: train_runs.iter().map(source).collect(),
            val_files: val_runs.iter().map(source).collect(),
            report: Some(report.clone()),
        },
    })?;
    Ok((model, report))
}

/// The candidates of the search, scored (see [`Search`]).
fn search(ctx: &CvContext<'_>, total: &AtomicUsize, tick: &(dyn Fn() + Sync)) -> Vec<Scored> {
    let cfg = ctx.cfg;
    let per = ctx.folds.len() * ctx.phases.len();
    let nt = cfg.tare_grid.len();
    let mut scored: Vec<Scored> = Vec::new();
    let run = |cands: Vec<Candidate>, stage: u8, scored: &mut Vec<Scored>| {
        total.fetch_add(cands.len() * per, Ordering::Relaxed);
        let s = ctx.score(&cands, stage, tick);
        scored.extend(s);
    };
    if let Some(fixed) = cfg.fixed {
        run(
            (0..nt).map(|tare| Candidate { tare, mix: fixed }).collect(),
            0,
            &mut scored,
        );
        return scored;
    }
    let mut series: Vec<Candidate> = Vec::new();
    for tare in 0..nt {
        for &features in &ctx.feature_sets {
            for &covariance in &cfg.covariances {
                series.push(Candidate {
                    tare,
                    mix: MixtureConfig {
                        n_components: 1,
                        covariance,
                        reg_covar: cfg.reg_grid[cfg.reg_grid.len() / 2],
                        features,
                    },
                });
            }
        }
    }
    match cfg.search {
        Search::Grid => {
            let mut cands = Vec::new();
            for s in &series {
                for m in 1..=cfg.m_max {
                    for &reg_covar in &cfg.reg_grid {
                        let mut c = *s;
                        c.mix.n_components = m;
                        c.mix.reg_covar = reg_covar;
                        cands.push(c);
                    }
                }
            }
            run(cands, 1, &mut scored);
        }
        Search::Staged { refine } => {
            // Every series in step, one M at a time, so each round's fits run in parallel.
            let mut best = vec![f64::NEG_INFINITY; series.len()];
            let mut since = vec![0usize; series.len()];
            let mut alive = vec![true; series.len()];
            for m in 1..=cfg.m_max {
                let idx: Vec<usize> = (0..series.len()).filter(|&i| alive[i]).collect();
                if idx.is_empty() {
                    break;
                }
                let cands: Vec<Candidate> = idx
                    .iter()
                    .map(|&i| {
                        let mut c = series[i];
                        c.mix.n_components = m;
                        c
                    })
                    .collect();
                let from = scored.len();
                run(cands, 1, &mut scored);
                for (j, &i) in idx.iter().enumerate() {
                    match score_of(&scored[from + j].row, cfg.select_by) {
                        None => alive[i] = false,
                        Some(v) if v > best[i] + 1e-9 => {
                            best[i] = v;
                            since[i] = 0;
                        }
                        Some(_) => since[i] += 1,
                    }
                }
                let top = best.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                for i in 0..series.len() {
                    if since[i] >= cfg.patience || best[i] < top - cfg.drop_margin {
                        alive[i] = false;
                    }
                }
            }
            // The best `refine` configurations at every other reg_covar.
            let rows: Vec<CvRow> = scored.iter().map(|s| s.row.clone()).collect();
            let mut order: Vec<usize> = (0..rows.len())
                .filter(|&i| score_of(&rows[i], cfg.select_by).is_some())
                .collect();
            order.sort_by(|&a, &b| {
                let (sa, sb) = (
                    score_of(&rows[a], cfg.select_by).unwrap_or(f64::NEG_INFINITY),
                    score_of(&rows[b], cfg.select_by).unwrap_or(f64::NEG_INFINITY),
                );
                sb.total_cmp(&sa)
                    .then(rows[a].n_params.cmp(&rows[b].n_params))
            });
            let mut stage2 = Vec::new();
            for &i in order.iter().take(refine) {
                for &reg_covar in &cfg.reg_grid {
                    let mut c = scored[i].cand;
                    if c.mix.reg_covar != reg_covar {
                        c.mix.reg_covar = reg_covar;
                        stage2.push(c);
                    }
                }
            }
            run(stage2, 2, &mut scored);
        }
    }
    scored
}

/// Fits one bank (scaling + mixtures) on prepared runs with a fixed configuration; used by the
/// baselines in [`crate::eval`].
pub(crate) fn fit_bank(
    cfg: &TrainConfig,
    tare_s: f64,
    rate_hz: f64,
    phases: &[String],
    runs: &[&Prepared],
    mix: &MixtureConfig,
) -> Result<(Bank, FitData), ClassifierError> {
    let data = FitData::new(
        runs,
        phases.len(),
        tare_s,
        mix.features,
        rate_hz,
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
            rate_hz,
            mixtures,
            log_prior: log_priors(cfg.priors, &data.fractions),
        },
        data,
    ))
}
