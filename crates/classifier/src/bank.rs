//! A phase bank: one mixture per phase plus the scaling and priors it was fitted with, and the
//! offline scoring that mirrors [`crate::OnlineClassifier`] exactly.

use crate::data::{FitData, Prepared};
use crate::error::ClassifierError;
use crate::features::{FeatureState, Scaling};
use crate::filter::{FilterParams, ForwardFilter};
use crate::metrics::Confusion;
use crate::model::MixtureConfig;
use crate::{DIM, MAX_PHASES};
use contactd_gmm::{Gmm, GmmParams, MultiScorer};

/// EM settings shared by every fit.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EmOptions {
    pub max_iter: usize,
    pub tol: f64,
    pub n_init: usize,
    pub seed: u64,
}

/// Fits the mixture of phase `k` (0-based) of `data` with `cfg`.
pub(crate) fn fit_phase(
    data: &FitData,
    k: usize,
    cfg: &MixtureConfig,
    em: &EmOptions,
    phase_name: &str,
) -> Result<Gmm, ClassifierError> {
    let flat = &data.per_phase[k];
    let n = flat.len() / DIM;
    let need = cfg.n_components.max(2);
    if n < need {
        return Err(ClassifierError::TooFewSamples {
            phase: phase_name.to_string(),
            got: n,
            need,
            runs: data.run_names.clone(),
        });
    }
    GmmParams::new(cfg.n_components)
        .covariance_type(cfg.covariance.to_gmm())
        .reg_covar(cfg.reg_covar)
        .tol(em.tol)
        .max_iter(em.max_iter)
        .n_init(em.n_init)
        .seed(em.seed.wrapping_add(k as u64))
        .standardize(false)
        .threads(1)
        .fit(flat, DIM)
        .map(|r| r.model)
        .map_err(|source| ClassifierError::Fit {
            phase: phase_name.to_string(),
            config: cfg.to_string(),
            source,
        })
}

/// One scorer for a bank's mixtures; `None` only for an empty bank or mixed dimensions, which
/// a validated model and the fits (all [`DIM`]) rule out.
pub(crate) fn multi_scorer(mixtures: &[Gmm]) -> Option<MultiScorer> {
    let refs: Vec<&Gmm> = mixtures.iter().collect();
    MultiScorer::new(&refs).ok()
}

/// Mixtures with their scaling and log-priors.
#[derive(Clone, Debug)]
pub(crate) struct Bank {
    pub scaling: Scaling,
    /// Sample rate the feature map's time constants refer to.
    pub rate_hz: f64,
    pub mixtures: Vec<Gmm>,
    pub log_prior: Vec<f64>,
}

/// Per-sample log-likelihoods of a run (`None` where the wrench was not finite).
pub(crate) type Scores = Vec<Option<[f64; MAX_PHASES]>>;

impl Bank {
    /// The bank a trained model scores with.
    pub(crate) fn of_model(model: &crate::Model) -> Bank {
        Bank {
            scaling: model.scaling().clone(),
            rate_hz: model.sample_rate_hz(),
            mixtures: model.mixtures().to_vec(),
            log_prior: model.priors().values.iter().map(|p| p.ln()).collect(),
        }
    }

    /// Pooled CSR of the raw decisions and of `filter`'s, over `runs`.
    pub(crate) fn csr_pair(
        &self,
        phases: &[String],
        filter: &FilterParams,
        runs: &[Prepared],
    ) -> (f64, f64) {
        let mut raw = Confusion::new(phases);
        let mut filt = Confusion::new(phases);
        for run in runs {
            let s = self.score(run);
            raw.merge(&confusion(phases, &run.labels, &self.decide(&s)));
            filt.merge(&confusion(
                phases,
                &run.labels,
                &decide_filtered(filter, &s),
            ));
        }
        (raw.csr(), filt.csr())
    }

    /// Log-likelihood per phase for every sample of `run` (the same arithmetic as the online
    /// classifier: tare, then standardisation, then the scorer).
    pub(crate) fn score(&self, run: &Prepared) -> Scores {
        let n = self.mixtures.len().min(MAX_PHASES);
        let mut out: Scores = vec![None; run.len()];
        let Some(mut scorer) = multi_scorer(&self.mixtures[..n]) else {
            return out;
        };
        let mut state = FeatureState::new(self.scaling.features, self.rate_hz);
        for (i, x) in &run.feats {
            let mut z = *x;
            state.map(&mut z);
            self.scaling.standardize(&mut z);
            let mut ll = [f64::NEG_INFINITY; MAX_PHASES];
            scorer.log_likelihoods(&z, &mut ll[..n]);
            for l in &mut ll[..n] {
                if l.is_nan() {
                    *l = f64::NEG_INFINITY;
                }
            }
            out[*i] = Some(ll);
        }
        out
    }

    /// Raw decisions (maximum posterior; first index on ties; `None` when nothing is finite).
    pub(crate) fn decide(&self, scores: &Scores) -> Vec<Option<usize>> {
        let n = self.mixtures.len();
        scores
            .iter()
            .map(|s| {
                let ll = s.as_ref()?;
                let mut best = None;
                let mut best_v = f64::NEG_INFINITY;
                for k in 0..n {
                    let v = ll[k] + self.log_prior[k];
                    if v > best_v {
                        best_v = v;
                        best = Some(k);
                    }
                }
                best
            })
            .collect()
    }
}

/// Filtered decisions over a scored run.
pub(crate) fn decide_filtered(params: &FilterParams, scores: &Scores) -> Vec<Option<usize>> {
    let mut f = ForwardFilter::new(params);
    let n = f.n();
    let mut post = [0.0; MAX_PHASES];
    scores
        .iter()
        .map(|s| {
            let ll = s.as_ref()?;
            if !f.step(&ll[..n], &mut post) {
                return None;
            }
            let mut best = 0;
            for k in 1..n {
                if post[k] > post[best] {
                    best = k;
                }
            }
            Some(best)
        })
        .collect()
}

/// Confusion matrix of decisions against labels.
pub(crate) fn confusion(phases: &[String], labels: &[u8], dec: &[Option<usize>]) -> Confusion {
    let mut c = Confusion::new(phases);
    for (l, d) in labels.iter().zip(dec) {
        c.add(*l, *d);
    }
    c
}
