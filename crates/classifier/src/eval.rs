//! Evaluation on test runs: CSR raw and filtered, confusion matrices, per-phase precision and
//! recall, and (optionally) the baselines of the paper's Table 1, all scored by the same code.
//!
//! "Ours" is scored through [`crate::classify_run`], i.e. exactly what the daemon computes. The
//! baselines are re-trained here on the model's training runs (from its provenance, or given
//! explicitly) with the same pre-processing:
//! - **CFC**: the conventional fuzzy classifier ([`crate::cfc`]);
//! - **single Gaussian**: one full Gaussian per phase (M = 1);
//! - **EM-GMM (M = 3)**: the fixed-M scheme of the paper's predecessors;
//! - **DSM-GMM as in the paper**: M = 1..=`paper_m_max` (full), each scored on the *test* runs,
//!   the best reported. That is the paper's procedure; it selects on the data it reports, so
//!   it is optimistic and labelled so.

use crate::bank::{Bank, confusion};
use crate::cfc::Cfc;
use crate::data::Prepared;
use crate::error::ClassifierError;
use crate::features::FeatureSet;
use crate::metrics::{Calibration, Confusion, PhaseMetrics};
use crate::model::{Covariance, MixtureConfig, Model};
use crate::online::classify_run;
use crate::train::{TrainConfig, fit_bank};
use contactd_recording::Run;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Options of [`evaluate_with`].
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions<'a> {
    /// Compute the baseline rows.
    pub baselines: bool,
    /// Training runs for the baselines; `None` = load the model's `provenance.train_files`.
    pub train: Option<&'a [Run]>,
    /// Largest M of the paper-style sweep.
    pub paper_m_max: usize,
}

impl Default for EvalOptions<'_> {
    fn default() -> Self {
        EvalOptions {
            baselines: false,
            train: None,
            paper_m_max: 20,
        }
    }
}

/// Per-run figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunEval {
    /// Run name.
    pub name: String,
    /// Labelled samples.
    pub samples: u64,
    /// CSR of the raw decisions.
    pub csr: f64,
    /// CSR of the filtered decisions.
    pub csr_filtered: f64,
}

/// One row of the comparison table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaselineRow {
    /// Method.
    pub name: String,
    /// CSR on the test runs (0..1).
    pub csr: f64,
    /// CSR with our temporal filter, where it applies.
    pub csr_filtered: Option<f64>,
    /// Training (computational) time in s, wall clock.
    pub train_time_s: f64,
    /// Configuration, formatted.
    pub config: String,
    /// How the row was obtained.
    pub note: String,
    /// For the paper-style sweep: test CSR per M.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub curve: Vec<(usize, f64)>,
}

/// The evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Phase names.
    pub phases: Vec<String>,
    /// The model's mixture configuration.
    pub config: MixtureConfig,
    /// Pooled CSR of the raw decisions over all test runs (0..1).
    pub csr: f64,
    /// Pooled CSR of the filtered decisions.
    pub csr_filtered: f64,
    /// Labelled samples scored.
    pub samples: u64,
    /// Confusion of the raw decisions.
    pub confusion: Confusion,
    /// Confusion of the filtered decisions.
    pub confusion_filtered: Confusion,
    /// Per-phase precision and recall (raw).
    pub per_phase: Vec<PhaseMetrics>,
    /// Per-phase precision and recall (filtered).
    pub per_phase_filtered: Vec<PhaseMetrics>,
    /// Per test run.
    pub runs: Vec<RunEval>,
    /// Reliability of the raw posteriors (the decided phase's probability against how often
    /// it was right).
    #[serde(default)]
    pub calibration: Calibration,
    /// Same for the filtered posteriors.
    #[serde(default)]
    pub calibration_filtered: Calibration,
    /// Fraction of valid samples the model called unknown contact (on normal runs: false
    /// alarms).
    #[serde(default)]
    pub unknown_rate: f64,
    /// The comparison table, when asked for.
    pub baselines: Option<Vec<BaselineRow>>,
    /// Things worth knowing.
    pub warnings: Vec<String>,
}

/// Evaluates `model` on `test` runs; with `baselines` the training runs are loaded from the
/// model's provenance.
///
/// # Errors
/// Unlabelled test runs, phases that do not match, or (with baselines) training runs that cannot
/// be loaded or fitted.
pub fn evaluate(
    model: &Model,
    test: &[Run],
    baselines: bool,
) -> Result<EvalReport, ClassifierError> {
    evaluate_with(
        model,
        test,
        &EvalOptions {
            baselines,
            ..EvalOptions::default()
        },
    )
}

/// Evaluates with options; see [`evaluate`].
///
/// # Errors
/// See [`evaluate`].
pub fn evaluate_with(
    model: &Model,
    test: &[Run],
    opts: &EvalOptions<'_>,
) -> Result<EvalReport, ClassifierError> {
    if test.is_empty() {
        return Err(ClassifierError::NoRuns { what: "test" });
    }
    let phases = model.phases().to_vec();
    let rate = model.sample_rate_hz();
    let tare_s = model.scaling().tare_s;
    let mut warnings = Vec::new();
    let prepared: Vec<Prepared> = test
        .iter()
        .map(|r| Prepared::new(r, &phases, tare_s, rate, "evaluation"))
        .collect::<Result<_, _>>()?;
    for r in test {
        if let Some(rr) = crate::data::rate_of(r)
            && (rr - rate).abs() > 0.01 * rate
        {
            warnings.push(format!(
                "run {:?} is sampled at {rr} Hz, the model at {rate} Hz: the filter's durations do not match",
                r.meta.name
            ));
        }
    }
    let mut raw = Confusion::new(&phases);
    let mut filt = Confusion::new(&phases);
    let mut runs = Vec::new();
    let mut calibration = Calibration::new();
    let mut calibration_filtered = Calibration::new();
    let (mut valid, mut unknown) = (0u64, 0u64);
    for (run, p) in test.iter().zip(&prepared) {
        let outs = classify_run(model, run);
        for (o, &l) in outs.iter().zip(&p.labels) {
            if !o.valid {
                continue;
            }
            valid += 1;
            unknown += u64::from(o.unknown);
            if l == 0 || l as usize > phases.len() {
                continue;
            }
            let truth = l - 1;
            calibration.add(o.posterior[o.decision as usize], o.decision == truth);
            calibration_filtered.add(
                o.posterior_filtered[o.decision_filtered as usize],
                o.decision_filtered == truth,
            );
        }
        let dec: Vec<Option<usize>> = outs
            .iter()
            .map(|o| o.valid.then_some(o.decision as usize))
            .collect();
        let decf: Vec<Option<usize>> = outs
            .iter()
            .map(|o| o.valid.then_some(o.decision_filtered as usize))
            .collect();
        let c = confusion(&phases, &p.labels, &dec);
        let cf = confusion(&phases, &p.labels, &decf);
        runs.push(RunEval {
            name: run.meta.name.clone(),
            samples: c.total(),
            csr: c.csr(),
            csr_filtered: cf.csr(),
        });
        raw.merge(&c);
        filt.merge(&cf);
    }
    let baselines = if opts.baselines {
        Some(baseline_rows(model, &prepared, opts, &mut warnings)?)
    } else {
        None
    };
    Ok(EvalReport {
        phases,
        config: *model.config(),
        csr: raw.csr(),
        csr_filtered: filt.csr(),
        samples: raw.total(),
        per_phase: raw.per_phase(),
        per_phase_filtered: filt.per_phase(),
        confusion: raw,
        confusion_filtered: filt,
        runs,
        calibration,
        calibration_filtered,
        unknown_rate: if valid > 0 {
            unknown as f64 / valid as f64
        } else {
            0.0
        },
        baselines,
        warnings,
    })
}

fn strip_scheme(s: &str) -> PathBuf {
    for prefix in ["csv:", "mcap:", "file:"] {
        if let Some(rest) = s.strip_prefix(prefix) {
            return PathBuf::from(rest);
        }
    }
    PathBuf::from(s)
}

fn baseline_rows(
    model: &Model,
    test: &[Prepared],
    opts: &EvalOptions<'_>,
    warnings: &mut Vec<String>,
) -> Result<Vec<BaselineRow>, ClassifierError> {
    let loaded;
    let train: &[Run] = match opts.train {
        Some(t) => t,
        None => {
            let mut v = Vec::new();
            for f in &model.provenance().train_files {
                let path = strip_scheme(f);
                let run = contactd_recording::load_run(&path)
                    .map_err(|source| ClassifierError::BaselineData { path, source })?;
                v.push(run);
            }
            loaded = v;
            &loaded
        }
    };
    if train.is_empty() {
        return Err(ClassifierError::NoRuns {
            what: "training (for the baselines)",
        });
    }
    let phases = model.phases();
    let rate = model.sample_rate_hz();
    let report = model.provenance().report.as_ref();
    let mut cfg = report.map(|r| r.config.clone()).unwrap_or_default();
    let tare = model.scaling().tare_s;
    cfg.priors = model.priors().kind;
    let prepared: Vec<Prepared> = train
        .iter()
        .map(|r| Prepared::new(r, phases, tare, rate, "training (baselines)"))
        .collect::<Result<_, _>>()?;
    let refs: Vec<&Prepared> = prepared.iter().collect();
    let mut rows = Vec::new();

    // CFC: its "training" is a mean and a standard deviation per feature.
    let t0 = Instant::now();
    let data = crate::data::FitData::new(&refs, phases.len(), tare, FeatureSet::Wrench, rate, 0)?;
    let cfc = Cfc::fit(&data.raw_per_phase).ok_or_else(|| ClassifierError::TooFewSamples {
        phase: "(some phase)".into(),
        got: 0,
        need: 1,
        runs: data.run_names.clone(),
    })?;
    let cfc_time = t0.elapsed().as_secs_f64();
    let mut c = Confusion::new(phases);
    for run in test {
        let mut dec = vec![None; run.len()];
        for (i, x) in &run.feats {
            dec[*i] = cfc.classify(x);
        }
        c.merge(&confusion(phases, &run.labels, &dec));
    }
    rows.push(BaselineRow {
        name: "CFC (conventional fuzzy classifier)".into(),
        csr: c.csr(),
        csr_filtered: None,
        train_time_s: cfc_time,
        config: "Gaussian memberships (mean, std), product rule".into(),
        note: "as in the paper".into(),
        curve: vec![],
    });

    // Baselines are filtered with our filter's parameters on their own training durations.
    let score_bank = |bank: &Bank, data: &crate::data::FitData| -> (f64, f64) {
        let fp = crate::train::fold_filter(data, &crate::train::FilterChoice::of(model.filter()));
        bank.csr_pair(phases, &fp, test)
    };
    let reg = 1e-6;

    // Gaussian naive Bayes: one diagonal Gaussian per phase with the training fractions as
    // priors, as scikit-learn's GaussianNB (whose variance smoothing is 1e-9 of the largest
    // variance; here the features are standardised).
    {
        let mix = MixtureConfig::wrench(1, Covariance::Diag, 1e-9);
        let mut nb = cfg.clone();
        nb.priors = crate::model::PriorKind::Trained;
        let t0 = Instant::now();
        match fit_bank(&nb, tare, rate, phases, &refs, &mix) {
            Ok((bank, data)) => {
                let time = t0.elapsed().as_secs_f64();
                let (csr, csrf) = score_bank(&bank, &data);
                rows.push(BaselineRow {
                    name: "Gaussian naive Bayes".into(),
                    csr,
                    csr_filtered: Some(csrf),
                    train_time_s: time,
                    config: "one diagonal Gaussian per phase on the wrench, trained priors".into(),
                    note: "the peer a user tries first; filtered = with our filter's parameters"
                        .into(),
                    curve: vec![],
                });
            }
            Err(e) => warnings.push(format!("baseline Gaussian naive Bayes: {e}")),
        }
    }

    // A diagonal GMM on the wrench with M chosen by the same cross-validation as ours.
    {
        let dg = TrainConfig {
            feature_sets: vec![FeatureSet::Wrench],
            covariances: vec![Covariance::Diag],
            tare_grid: vec![tare],
            calibrate: false,
            novelty_margin: None,
            fixed: None,
            ..cfg.clone()
        };
        let t0 = Instant::now();
        match crate::train::train(&dg, train, None) {
            Ok((m, _)) => {
                let time = t0.elapsed().as_secs_f64();
                let (csr, csrf) = Bank::of_model(&m).csr_pair(phases, m.filter(), test);
                rows.push(BaselineRow {
                    name: "diagonal GMM, M by cross-validation".into(),
                    csr,
                    csr_filtered: Some(csrf),
                    train_time_s: time,
                    config: m.config().to_string(),
                    note: "the same CV search as ours, on the wrench with diagonal covariances only; filtered with its own CV filter".into(),
                    curve: vec![],
                });
            }
            Err(e) => warnings.push(format!("baseline diagonal GMM by CV: {e}")),
        }
    }

    for (name, m) in [("single Gaussian per phase", 1usize), ("EM-GMM (M = 3)", 3)] {
        let mix = MixtureConfig::wrench(m, Covariance::Full, reg);
        let t0 = Instant::now();
        match fit_bank(&cfg, tare, rate, phases, &refs, &mix) {
            Ok((bank, data)) => {
                let time = t0.elapsed().as_secs_f64();
                let (csr, csrf) = score_bank(&bank, &data);
                rows.push(BaselineRow {
                    name: name.into(),
                    csr,
                    csr_filtered: Some(csrf),
                    train_time_s: time,
                    config: mix.to_string(),
                    note: "fixed configuration; filtered = with our filter's parameters".into(),
                    curve: vec![],
                });
            }
            Err(e) => warnings.push(format!("baseline {name}: {e}")),
        }
    }

    // The paper's DSM: choose M by CSR on the test runs themselves.
    let t0 = Instant::now();
    let mut curve = Vec::new();
    let mut best: Option<(usize, f64, f64)> = None;
    for m in 1..=opts.paper_m_max.max(1) {
        let mix = MixtureConfig::wrench(m, Covariance::Full, reg);
        match fit_bank(&cfg, tare, rate, phases, &refs, &mix) {
            Ok((bank, data)) => {
                let (csr, csrf) = score_bank(&bank, &data);
                curve.push((m, csr));
                if best.is_none_or(|b| csr > b.1 + 1e-12) {
                    best = Some((m, csr, csrf));
                }
            }
            Err(e) => warnings.push(format!("paper DSM sweep, M = {m}: {e}")),
        }
    }
    let sweep_time = t0.elapsed().as_secs_f64();
    if let Some((m, csr, csrf)) = best {
        rows.push(BaselineRow {
            name: "DSM-GMM as in the paper (M chosen on the test runs: optimistic)".into(),
            csr,
            csr_filtered: Some(csrf),
            train_time_s: sweep_time,
            config: format!("M={m} full reg={reg:e} (best of 1..={})", opts.paper_m_max),
            note: "selection uses the test labels; time is the whole M sweep".into(),
            curve,
        });
    }

    // Ours, from the model (scored above through classify_run, recomputed here for the row).
    let (csr, csrf) = Bank::of_model(model).csr_pair(phases, model.filter(), test);
    rows.push(BaselineRow {
        name: "ours (default training: CV over tare, features, M and covariance, one-SE rule, forward filter)".into(),
        csr,
        csr_filtered: Some(csrf),
        train_time_s: report.map_or(f64::NAN, |r| r.time_total_s),
        config: format!(
            "{}; filter stage cap={} ({} stages) leak={:e} ({}) tempering={} floor={}",
            model.config(),
            model.filter().stage_cap,
            model.filter().total_stages(),
            model.filter().leak,
            model.filter().leak_mode,
            model.filter().tempering,
            model.filter().floor_label()
        ),
        note: "selection on training runs only; time is the whole CV search + final fit".into(),
        curve: vec![],
    });
    Ok(rows)
}
