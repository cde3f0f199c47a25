//! Training: the joint mixture on `[time, material, pose, twist, wrench]` with the number of
//! components chosen by leave-one-run-out cross-validated RMSE.

use contactd_gmm::{CovarianceType, FitJob, FitResult, Gmm, GmmParams, Standardization, fit_many};
use contactd_recording::Run;
use serde::{Deserialize, Serialize};

use crate::error::PriorError;
use crate::model::{
    CvPoint, FORMAT, Layout, OnsetConfig, PriorModel, TimeBase, TrainingLog, VERSION,
};
use crate::pipeline::{Demo, PipelineConfig, preprocess_run};
use crate::rotation;

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Candidate component counts for cross-validation (or the one used when there is one).
    pub candidates: Vec<usize>,
    /// Time input.
    pub time_base: TimeBase,
    /// Keep every `decimate`-th sample of each demo for fitting (EM cost is linear in rows).
    pub decimate: usize,
    /// Covariance regularisation in standardised units.
    pub reg_covar: f64,
    /// EM tolerance on the change of the mean log-likelihood (seed 2: α = 1e-5).
    pub tol: f64,
    /// EM iteration cap.
    pub max_iter: usize,
    /// EM restarts per fit.
    pub n_init: usize,
    /// Seed of the mixture's RNG.
    pub seed: u64,
    /// Worker threads for the cross-validation fits (0 = all cores).
    pub threads: usize,
    /// Use pose and twist as outputs when every run has a pose (else wrench only).
    pub use_pose: bool,
    /// Pre-processing.
    pub pipeline: PipelineConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            candidates: vec![2, 4, 6, 8, 10, 12],
            time_base: TimeBase::SinceContact,
            decimate: 5,
            reg_covar: 1e-4,
            tol: 1e-5,
            max_iter: 300,
            n_init: 1,
            seed: 0,
            threads: 0,
            use_pose: true,
            pipeline: PipelineConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`PriorError::Config`] naming the key, value and range.
    pub fn validate(&self) -> Result<(), PriorError> {
        let bad = |key, value: String, expected| {
            Err(PriorError::Config {
                key,
                value,
                expected,
            })
        };
        if self.candidates.is_empty() || self.candidates.iter().any(|&m| m == 0 || m > 200) {
            return bad(
                "candidates",
                format!("{:?}", self.candidates),
                "one or more component counts in 1..=200",
            );
        }
        if self.decimate == 0 || self.decimate > 1000 {
            return bad("decimate", self.decimate.to_string(), "1..=1000");
        }
        if !(self.reg_covar.is_finite() && self.reg_covar > 0.0) {
            return bad(
                "reg_covar",
                self.reg_covar.to_string(),
                "a finite value > 0",
            );
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return bad("tol", self.tol.to_string(), "a finite value >= 0");
        }
        if self.max_iter == 0 || self.max_iter > 100_000 {
            return bad("max_iter", self.max_iter.to_string(), "1..=100000");
        }
        if self.n_init == 0 || self.n_init > 100 {
            return bad("n_init", self.n_init.to_string(), "1..=100");
        }
        self.pipeline.validate()
    }

    fn params(&self, m: usize) -> GmmParams {
        GmmParams::new(m)
            .covariance_type(CovarianceType::Full)
            .reg_covar(self.reg_covar)
            .tol(self.tol)
            .max_iter(self.max_iter)
            .n_init(self.n_init)
            .seed(self.seed)
            .standardize(false)
            .threads(1)
    }
}

/// Summary of a training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Components chosen.
    pub n_components: usize,
    /// Cross-validation curve (one point without CV).
    pub cv: Vec<CvPoint>,
    /// Per run: name, material, contact samples, contact seconds, values filled, outliers.
    pub runs: Vec<RunSummary>,
    /// Whether pose and twist are modelled.
    pub pose: bool,
    /// Folds skipped because the held-out run was the only one of its material.
    pub skipped_folds: Vec<String>,
}

/// What the pipeline made of one training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Run name.
    pub name: String,
    /// Material.
    pub material: String,
    /// Contact samples.
    pub samples: usize,
    /// Contact duration (s).
    pub duration_s: f64,
    /// Wrench and pose values filled plus inserted samples.
    pub filled: usize,
    /// Position values replaced by the outlier filter.
    pub outliers: usize,
}

/// The training table: column layout, materials, reference rotation and the standardisation.
#[derive(Clone, Debug)]
struct Frame {
    layout: Layout,
    materials: Vec<String>,
    ref_rot_t: [f64; 9],
    time_base: TimeBase,
}

impl Frame {
    fn material_code(&self, m: &str) -> Option<u8> {
        self.materials
            .iter()
            .position(|x| x.eq_ignore_ascii_case(m))
            .and_then(|i| u8::try_from(i).ok())
    }

    /// Rows of `demo` (every `step`-th sample) appended to `out`.
    fn rows(&self, demo: &Demo, step: usize, out: &mut Vec<f64>) {
        let code = self.material_code(&demo.material).unwrap_or(0);
        let dur = demo.duration_s();
        for i in (0..demo.len()).step_by(step) {
            out.push(match self.time_base {
                TimeBase::SinceContact => demo.t[i],
                TimeBase::Normalised => demo.t[i] / dur.max(1e-9),
            });
            if self.layout.material_input {
                out.push(f64::from(code));
            }
            out.extend(PriorModel::outputs_of(
                self.layout,
                &self.ref_rot_t,
                demo,
                i,
            ));
        }
    }
}

/// Per-column mean and scale; a (near-)constant column gets scale 1 so it stays finite (its
/// variance is then `reg_covar`, and GMR returns the constant).
fn standardization(data: &[f64], dim: usize) -> Standardization {
    let n = (data.len() / dim).max(1) as f64;
    let mut mean = vec![0.0; dim];
    for row in data.chunks_exact(dim) {
        for (m, v) in mean.iter_mut().zip(row) {
            *m += v / n;
        }
    }
    let mut var = vec![0.0; dim];
    for row in data.chunks_exact(dim) {
        for c in 0..dim {
            var[c] += (row[c] - mean[c]).powi(2) / n;
        }
    }
    let scale = var
        .iter()
        .zip(&mean)
        .map(|(v, m)| {
            let s = v.sqrt();
            if s > 1e-12 * (1.0 + m.abs()) { s } else { 1.0 }
        })
        .collect();
    Standardization { mean, scale }
}

fn standardize(data: &mut [f64], st: &Standardization) {
    let dim = st.mean.len();
    for row in data.chunks_exact_mut(dim) {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (*v - st.mean[c]) / st.scale[c];
        }
    }
}

/// The fitted mixture mapped back to raw units (it keeps the transform and scores raw rows).
fn raw_model(fit: &FitResult, st: &Standardization) -> Result<Gmm, PriorError> {
    let g = &fit.model;
    Gmm::new(
        CovarianceType::Full,
        g.dim(),
        g.weights().to_vec(),
        g.means().to_vec(),
        g.covariances().to_vec(),
        Some(st.clone()),
    )
    .map_err(|e| PriorError::Model {
        field: "gmm",
        problem: format!("rebuilding the fitted mixture: {e}"),
    })
}

/// Pre-processes `runs` and trains a prior on them.
///
/// # Errors
/// Configuration, pre-processing and fitting errors, each naming the run, step or fold.
pub fn train(runs: &[Run], cfg: &TrainConfig) -> Result<(PriorModel, TrainReport), PriorError> {
    cfg.validate()?;
    let demos = runs
        .iter()
        .map(|r| preprocess_run(r, &cfg.pipeline))
        .collect::<Result<Vec<_>, _>>()?;
    train_demos(&demos, cfg)
}

/// Trains a prior on pre-processed demonstrations.
///
/// # Errors
/// As [`train`].
pub fn train_demos(
    demos: &[Demo],
    cfg: &TrainConfig,
) -> Result<(PriorModel, TrainReport), PriorError> {
    cfg.validate()?;
    if demos.is_empty() {
        return Err(PriorError::Config {
            key: "runs",
            value: "0".into(),
            expected: "at least one training run",
        });
    }
    let mut materials: Vec<String> = Vec::new();
    for d in demos {
        if !materials
            .iter()
            .any(|m| m.eq_ignore_ascii_case(&d.material))
        {
            materials.push(d.material.to_ascii_lowercase());
        }
    }
    materials.sort();
    if materials.len() > 255 {
        return Err(PriorError::Config {
            key: "runs",
            value: format!("{} materials", materials.len()),
            expected: "at most 255 materials",
        });
    }
    let pose = cfg.use_pose && demos.iter().all(Demo::has_pose);
    let layout = Layout {
        material_input: materials.len() > 1,
        pose,
    };
    let ref_rot = demos
        .iter()
        .find_map(|d| d.rot.as_ref().and_then(|r| r.first().copied()))
        .unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    let frame = Frame {
        layout,
        materials: materials.clone(),
        ref_rot_t: rotation::transpose(&ref_rot),
        time_base: cfg.time_base,
    };
    let dim = layout.dim();
    let n_in = layout.n_inputs();
    let step = cfg.decimate;

    // Leave-one-run-out folds; a fold whose training side lacks a material is skipped.
    let mut cv = Vec::new();
    let mut skipped = Vec::new();
    let mut candidates = cfg.candidates.clone();
    candidates.sort_unstable();
    candidates.dedup();
    if candidates.len() > 1 {
        let mut folds = Vec::new();
        for (i, d) in demos.iter().enumerate() {
            let others = || demos.iter().enumerate().filter(move |(j, _)| *j != i);
            let covered = materials
                .iter()
                .all(|m| others().any(|(_, o)| o.material.eq_ignore_ascii_case(m)));
            if !covered {
                skipped.push(d.name.clone());
                continue;
            }
            let mut data = Vec::new();
            for (_, o) in others() {
                frame.rows(o, step, &mut data);
            }
            let st = standardization(&data, dim);
            standardize(&mut data, &st);
            let mut test = Vec::new();
            frame.rows(d, step, &mut test);
            standardize(&mut test, &st);
            folds.push((i, data, test, st));
        }
        if folds.is_empty() {
            return Err(PriorError::Config {
                key: "candidates",
                value: format!("{candidates:?}"),
                expected: "a single M, or at least two runs of every material for cross-validation",
            });
        }
        let params: Vec<GmmParams> = candidates.iter().map(|&m| cfg.params(m)).collect();
        let mut jobs = Vec::new();
        for p in &params {
            for (_, data, _, _) in &folds {
                jobs.push(FitJob {
                    data,
                    dim,
                    params: p,
                });
            }
        }
        let results = fit_many(&jobs, cfg.threads);
        for (ci, &m) in candidates.iter().enumerate() {
            let mut sse = 0.0;
            let mut count = 0usize;
            let mut error = None;
            for (fi, (demo_i, _, test, _)) in folds.iter().enumerate() {
                let res = &results[ci * folds.len() + fi];
                match res {
                    Ok(fit) => match fold_sse(&fit.model, n_in, test, dim) {
                        Ok((s, c)) => {
                            sse += s;
                            count += c;
                        }
                        Err(e) => {
                            error.get_or_insert(format!("fold {}: {e}", demos[*demo_i].name));
                        }
                    },
                    Err(e) => {
                        error.get_or_insert(format!("fold {}: {e}", demos[*demo_i].name));
                    }
                }
            }
            let rmse = (error.is_none() && count > 0).then(|| (sse / count as f64).sqrt());
            tracing::info!(n_components = m, ?rmse, folds = folds.len(), "prior CV");
            cv.push(CvPoint {
                n_components: m,
                rmse,
                folds: folds.len(),
                error,
            });
        }
    }
    let chosen = if cv.is_empty() {
        candidates[0]
    } else {
        cv.iter()
            .filter_map(|p| p.rmse.map(|r| (p.n_components, r)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(m, _)| m)
            .ok_or_else(|| PriorError::Gmm {
                context: format!(
                    "cross-validation: every candidate failed ({})",
                    cv.iter()
                        .filter_map(|p| p.error.clone())
                        .collect::<Vec<_>>()
                        .join("; ")
                ),
                source: contactd_gmm::GmmError::InvalidParam {
                    name: "n_components",
                    value: format!("{candidates:?}"),
                    expected: "a count that fits every fold",
                },
            })?
    };

    // Final fit on every run.
    let mut data = Vec::new();
    for d in demos {
        frame.rows(d, step, &mut data);
    }
    let st = standardization(&data, dim);
    standardize(&mut data, &st);
    let fit = cfg
        .params(chosen)
        .fit(&data, dim)
        .map_err(|source| PriorError::Gmm {
            context: format!("final fit (M = {chosen})"),
            source,
        })?;
    for (it, lb) in fit.lower_bound_history.iter().enumerate() {
        // Fig. 10's data, per EM iteration.
        tracing::debug!(iteration = it + 1, lower_bound = lb, "prior EM");
    }
    tracing::info!(
        n_components = chosen,
        n_iter = fit.n_iter,
        converged = fit.converged,
        lower_bound = fit.lower_bound,
        "prior final fit"
    );
    let gmm = raw_model(&fit, &st)?;
    let mut mean_d = vec![0.0; materials.len()];
    let mut max_d = vec![0.0f64; materials.len()];
    let mut n_d = vec![0usize; materials.len()];
    for d in demos {
        let c = usize::from(frame.material_code(&d.material).unwrap_or(0));
        mean_d[c] += d.duration_s();
        max_d[c] = max_d[c].max(d.duration_s());
        n_d[c] += 1;
    }
    for c in 0..materials.len() {
        mean_d[c] /= n_d[c].max(1) as f64;
    }
    let model = PriorModel {
        format: FORMAT.into(),
        version: VERSION,
        materials,
        time_base: cfg.time_base,
        layout,
        pipeline: cfg.pipeline.clone(),
        onset: OnsetConfig::from_pipeline(&cfg.pipeline),
        reference_rotation: ref_rot,
        mean_duration_s: mean_d,
        max_duration_s: max_d,
        gmm,
        log: TrainingLog {
            lower_bound_history: fit.lower_bound_history.clone(),
            converged: fit.converged,
            n_iter: fit.n_iter,
            tol: cfg.tol,
            n_samples: data.len() / dim,
            runs: demos.iter().map(|d| d.name.clone()).collect(),
            decimate: step,
            cv: cv.clone(),
            seconds: fit.seconds,
        },
    };
    model.validate()?;
    let report = TrainReport {
        n_components: chosen,
        cv,
        runs: demos
            .iter()
            .map(|d| RunSummary {
                name: d.name.clone(),
                material: d.material.clone(),
                samples: d.len(),
                duration_s: d.duration_s(),
                filled: d.report.wrench_filled + d.report.pose_filled,
                outliers: d.report.outliers,
            })
            .collect(),
        pose,
        skipped_folds: skipped,
    };
    Ok((model, report))
}

/// Sum of squared standardised output errors of GMR on `test` rows, and the value count.
fn fold_sse(
    model: &Gmm,
    n_in: usize,
    test: &[f64],
    dim: usize,
) -> Result<(f64, usize), contactd_gmm::GmmError> {
    let inputs: Vec<usize> = (0..n_in).collect();
    let mut gmr = contactd_gmm::Gmr::new(model, &inputs)?;
    let mut mean = vec![0.0; dim - n_in];
    let mut sse = 0.0;
    let mut count = 0;
    for row in test.chunks_exact(dim) {
        gmr.predict(&row[..n_in], &mut mean, None)?;
        for (p, r) in mean.iter().zip(&row[n_in..]) {
            sse += (p - r).powi(2);
            count += 1;
        }
    }
    Ok((sse, count))
}
