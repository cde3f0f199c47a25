//! Labelled runs turned into what fitting and scoring need: tared features, labels mapped onto
//! the model's phases, per-phase samples and durations.

use crate::error::ClassifierError;
use crate::features::{FeatureSet, Scaling, mapped, tared};
use crate::{DIM, MAX_PHASES};
use contactd_recording::{DEFAULT_PHASE_NAMES, Run};

/// The phase names of a set of labelled runs: the first run's `meta.phase_names` (or the
/// default names when it has none); every other run must agree or have none.
pub(crate) fn phase_names(runs: &[&Run]) -> Result<Vec<String>, ClassifierError> {
    let first = runs
        .first()
        .ok_or(ClassifierError::NoRuns { what: "training" })?;
    let mut names: Vec<String> = first.meta.phase_names.clone();
    if names.is_empty() {
        let max = max_label(first)?;
        names = (1..=max as usize)
            .map(|k| {
                DEFAULT_PHASE_NAMES
                    .get(k - 1)
                    .map_or_else(|| format!("phase{k}"), |s| s.to_string())
            })
            .collect();
    }
    if names.len() < 2 || names.len() > MAX_PHASES {
        return Err(ClassifierError::Phases {
            run: first.meta.name.clone(),
            problem: format!("has {} phases, expected 2..={MAX_PHASES}", names.len()),
        });
    }
    for r in runs {
        if !r.meta.phase_names.is_empty() && r.meta.phase_names != names {
            return Err(ClassifierError::Phases {
                run: r.meta.name.clone(),
                problem: format!(
                    "phase names {:?} differ from {:?} of run {:?}",
                    r.meta.phase_names, names, first.meta.name
                ),
            });
        }
    }
    Ok(names)
}

fn max_label(run: &Run) -> Result<u8, ClassifierError> {
    let labels = run
        .phase
        .as_ref()
        .ok_or_else(|| ClassifierError::Unlabelled {
            run: run.meta.name.clone(),
            purpose: "training",
        })?;
    Ok(labels.iter().copied().max().unwrap_or(0))
}

/// Labels of `run` mapped onto `phases` by name (0 = unknown / unlabelled).
pub(crate) fn mapped_labels(
    run: &Run,
    phases: &[String],
    purpose: &'static str,
) -> Result<Vec<u8>, ClassifierError> {
    let labels = run
        .phase
        .as_ref()
        .ok_or_else(|| ClassifierError::Unlabelled {
            run: run.meta.name.clone(),
            purpose,
        })?;
    if run.meta.phase_names.is_empty() || run.meta.phase_names == phases {
        return Ok(labels
            .iter()
            .map(|&l| if (l as usize) <= phases.len() { l } else { 0 })
            .collect());
    }
    let mut map = vec![0u8; run.meta.phase_names.len() + 1];
    for (i, name) in run.meta.phase_names.iter().enumerate() {
        let j = phases
            .iter()
            .position(|p| p == name)
            .ok_or_else(|| ClassifierError::Phases {
                run: run.meta.name.clone(),
                problem: format!("phase {name:?} is not one of the model's phases {phases:?}"),
            })?;
        map[i + 1] = (j + 1) as u8;
    }
    Ok(labels
        .iter()
        .map(|&l| map.get(l as usize).copied().unwrap_or(0))
        .collect())
}

/// A run prepared once: tared features of the finite samples and labels for every sample.
#[derive(Clone, Debug)]
pub(crate) struct Prepared {
    pub name: String,
    /// Label per sample (0 = unlabelled), mapped onto the model's phases.
    pub labels: Vec<u8>,
    /// `(sample index, tared wrench)` of the finite samples.
    pub feats: Vec<(usize, [f64; DIM])>,
}

impl Prepared {
    pub(crate) fn new(
        run: &Run,
        phases: &[String],
        tare_s: f64,
        rate_hz: f64,
        purpose: &'static str,
    ) -> Result<Prepared, ClassifierError> {
        Ok(Prepared {
            name: run.meta.name.clone(),
            labels: mapped_labels(run, phases, purpose)?,
            feats: tared(run, tare_s, rate_hz),
        })
    }

    /// Number of samples.
    pub(crate) fn len(&self) -> usize {
        self.labels.len()
    }
}

/// What a fit on a set of runs needs: scaling from those runs, standardised per-phase data
/// (row-major), mean segment durations and sample fractions.
#[derive(Clone, Debug)]
pub(crate) struct FitData {
    pub scaling: Scaling,
    /// Per phase, row-major standardised samples (possibly thinned).
    pub per_phase: Vec<Vec<f64>>,
    /// Per phase, tared wrenches (not mapped to features, not standardised; all of them; for
    /// the CFC, which works on the wrench as in the paper).
    pub raw_per_phase: Vec<Vec<[f64; DIM]>>,
    /// Mean length (samples) of a contiguous segment of each phase.
    pub mean_duration: Vec<f64>,
    /// Variance of those lengths (0 with fewer than two segments).
    pub var_duration: Vec<f64>,
    /// Fraction of labelled samples per phase.
    pub fractions: Vec<f64>,
    /// Fraction of runs whose first labelled sample is in each phase.
    pub first: Vec<f64>,
    pub run_names: Vec<String>,
}

impl FitData {
    /// Builds from `runs` only. `max_per_phase = 0` keeps every sample; otherwise every k-th
    /// sample is kept so that at most `max_per_phase` remain (deterministic thinning).
    pub(crate) fn new(
        runs: &[&Prepared],
        n: usize,
        tare_s: f64,
        features: FeatureSet,
        rate_hz: f64,
        max_per_phase: usize,
    ) -> Result<FitData, ClassifierError> {
        // Features run by run, in time order, exactly as the online path computes them.
        let per_run: Vec<Vec<(usize, [f64; DIM])>> = runs
            .iter()
            .map(|r| mapped(features, rate_hz, &r.feats))
            .collect();
        let all: Vec<[f64; DIM]> = runs
            .iter()
            .zip(&per_run)
            .flat_map(|(r, m)| m.iter().filter(|(i, _)| r.labels[*i] != 0).map(|(_, x)| *x))
            .collect();
        let scaling = Scaling::fit(tare_s, features, &all);
        let mut mapped_per_phase: Vec<Vec<[f64; DIM]>> = vec![Vec::new(); n];
        for (r, m) in runs.iter().zip(&per_run) {
            for (i, x) in m {
                let l = r.labels[*i] as usize;
                if l >= 1 && l <= n {
                    mapped_per_phase[l - 1].push(*x);
                }
            }
        }
        let mut raw_per_phase: Vec<Vec<[f64; DIM]>> = vec![Vec::new(); n];
        let mut seg_total = vec![0.0; n];
        let mut seg_count = vec![0.0; n];
        let mut segments: Vec<Vec<f64>> = vec![Vec::new(); n];
        let mut first = vec![0.0; n];
        for r in runs {
            for (i, x) in &r.feats {
                let l = r.labels[*i] as usize;
                if l >= 1 && l <= n {
                    raw_per_phase[l - 1].push(*x);
                }
            }
            let mut prev = 0u8;
            let mut seen_first = false;
            for &l in &r.labels {
                if l == 0 {
                    continue;
                }
                let k = l as usize - 1;
                if !seen_first {
                    first[k] += 1.0;
                    seen_first = true;
                }
                seg_total[k] += 1.0;
                if l != prev {
                    seg_count[k] += 1.0;
                    segments[k].push(0.0);
                }
                if let Some(len) = segments[k].last_mut() {
                    *len += 1.0;
                }
                prev = l;
            }
        }
        let names: Vec<String> = runs.iter().map(|r| r.name.clone()).collect();
        let total: f64 = seg_total.iter().sum();
        let mut per_phase = Vec::with_capacity(n);
        for raw in &mapped_per_phase {
            let stride = if max_per_phase > 0 && raw.len() > max_per_phase {
                raw.len().div_ceil(max_per_phase)
            } else {
                1
            };
            let mut flat = Vec::with_capacity(raw.len() / stride * DIM + DIM);
            for x in raw.iter().step_by(stride) {
                let mut z = *x;
                scaling.standardize(&mut z);
                flat.extend_from_slice(&z);
            }
            per_phase.push(flat);
        }
        let n_runs_first: f64 = first.iter().sum();
        Ok(FitData {
            scaling,
            per_phase,
            raw_per_phase,
            mean_duration: seg_total
                .iter()
                .zip(&seg_count)
                .map(|(t, c)| if *c > 0.0 { t / c } else { 1.0 })
                .collect(),
            var_duration: segments
                .iter()
                .map(|seg| {
                    if seg.len() < 2 {
                        return 0.0;
                    }
                    let m = seg.iter().sum::<f64>() / seg.len() as f64;
                    seg.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (seg.len() - 1) as f64
                })
                .collect(),
            fractions: seg_total
                .iter()
                .map(|t| if total > 0.0 { t / total } else { 0.0 })
                .collect(),
            first: first
                .iter()
                .map(|f| {
                    if n_runs_first > 0.0 {
                        f / n_runs_first
                    } else {
                        0.0
                    }
                })
                .collect(),
            run_names: names,
        })
    }
}

/// Sample rate of a run: `meta.rate_hz`, else 1 / median time step.
pub(crate) fn rate_of(run: &Run) -> Option<f64> {
    if let Some(r) = run.meta.rate_hz.filter(|r| r.is_finite() && *r > 0.0) {
        return Some(r);
    }
    let mut dt: Vec<f64> = run.t.windows(2).map(|w| w[1] - w[0]).collect();
    if dt.is_empty() {
        return None;
    }
    dt.sort_by(f64::total_cmp);
    let m = dt[dt.len() / 2];
    (m.is_finite() && m > 0.0).then(|| 1.0 / m)
}
