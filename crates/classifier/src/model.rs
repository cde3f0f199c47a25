//! The model file: versioned JSON, validated on load.
//!
//! ```json
//! { "format": "contactd-classifier-model", "version": 1,
//!   "phases": ["approach", …], "sample_rate_hz": 100.0, "dim": 6,
//!   "scaling": { "tare_s": 0.0, "features": "wrench", "mean": [6], "std": [6] },
//!   "priors": { "kind": "equal", "values": [N] },
//!   "config": { "n_components": 3, "covariance": "full", "reg_covar": 1e-4,
//!               "features": "wrench" },
//!   "mixtures": [ <contactd-gmm model>, … one per phase ],
//!   "filter": { "stay": [N], "stages": [N], "stage_cap": 256, "leak": 1e-9,
//!               "tempering": 0.02, "floor": 5.0, "initial": [N] },  // floor optional
//!   "provenance": { "created_by": …, "train_files": […], "report": { CV table, … } } }
//! ```
//!
//! Loading checks, in this order, and names the first bad place: JSON syntax and shape (line
//! and column; unknown fields are rejected), `format`, `version`, phases (2..=[`MAX_PHASES`],
//! unique, non-empty), sample rate, dimension, scaling (finite, `std > 0`, the configuration's
//! feature set; `features` may be absent, meaning the wrench, as in older files), priors
//! (probabilities summing to 1), configuration, each mixture (through `contactd-gmm`'s own
//! validation, plus its dimension), and the filter parameters (ranges in [`crate::filter`]).

use crate::error::ModelError;
use crate::features::{FeatureSet, Scaling};
use crate::filter::FilterParams;
use crate::train::TrainReport;
use crate::{DIM, MAX_PHASES};
use contactd_gmm::Gmm;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// The `format` tag of a model file.
pub const FORMAT: &str = "contactd-classifier-model";
/// The model-file version this build writes. Version 2 added `confidence` (calibration and the
/// novelty threshold) and the `context` feature set.
pub const VERSION: u64 = 2;
/// Versions this build reads (a version-1 file loads with no calibration and no novelty
/// threshold).
pub const READS: [u64; 2] = [1, 2];

/// Covariance structure of the per-phase mixtures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Covariance {
    /// Full covariance per component.
    Full,
    /// Diagonal covariance per component.
    Diag,
}

impl Covariance {
    pub(crate) fn to_gmm(self) -> contactd_gmm::CovarianceType {
        match self {
            Covariance::Full => contactd_gmm::CovarianceType::Full,
            Covariance::Diag => contactd_gmm::CovarianceType::Diag,
        }
    }
}

impl fmt::Display for Covariance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Covariance::Full => "full",
            Covariance::Diag => "diag",
        })
    }
}

impl std::str::FromStr for Covariance {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "full" => Ok(Covariance::Full),
            "diag" => Ok(Covariance::Diag),
            other => Err(format!(
                "covariance {other:?}: expected \"full\" or \"diag\""
            )),
        }
    }
}

/// One mixture configuration of the sweep (the same for every phase).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixtureConfig {
    /// Components per phase, M.
    pub n_components: usize,
    /// Covariance type.
    pub covariance: Covariance,
    /// Added to covariance diagonals (in standardised units).
    pub reg_covar: f64,
    /// What the mixtures are fitted on (absent in files written before it existed: the wrench).
    #[serde(default)]
    pub features: FeatureSet,
}

impl MixtureConfig {
    /// A configuration on the paper's features, the wrench.
    pub fn wrench(n_components: usize, covariance: Covariance, reg_covar: f64) -> MixtureConfig {
        MixtureConfig {
            n_components,
            covariance,
            reg_covar,
            features: FeatureSet::Wrench,
        }
    }
}

impl fmt::Display for MixtureConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "M={} {} reg={:e}",
            self.n_components, self.covariance, self.reg_covar
        )?;
        if self.features != FeatureSet::Wrench {
            write!(f, " {}", self.features)?;
        }
        Ok(())
    }
}

/// Class priors: equal (the paper) or the training sample fractions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PriorKind {
    /// `1/N` each.
    Equal,
    /// Fraction of training samples per phase.
    Trained,
}

/// The priors as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Priors {
    /// How they were set.
    pub kind: PriorKind,
    /// One probability per phase, summing to 1.
    pub values: Vec<f64>,
}

/// Where a model came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Crate and version that wrote the model.
    pub created_by: String,
    /// The training runs (their `meta.source`, or name when the source is empty).
    pub train_files: Vec<String>,
    /// Validation runs used for selection, if any.
    #[serde(default)]
    pub val_files: Vec<String>,
    /// The training report: configuration, CV table, timings. A report this build cannot read
    /// (one written by an older version) is dropped on load: it describes how the model was
    /// made, not what it computes.
    #[serde(default, deserialize_with = "lenient_report")]
    pub report: Option<TrainReport>,
}

fn lenient_report<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<TrainReport>, D::Error> {
    let v = Option::<serde_json::Value>::deserialize(d)?;
    Ok(v.and_then(|v| serde_json::from_value(v).ok()))
}

/// How far the model's outputs can be trusted: a temperature for the per-sample posteriors and
/// the novelty threshold below which a sample is "unknown contact".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Confidence {
    /// The raw posteriors are `softmax((ll + ln prior) / raw_temperature)`; chosen on held-out
    /// folds so that they are calibrated (1 = Bayes as fitted).
    pub raw_temperature: f64,
    /// A sample whose best phase log-likelihood (`Output::novelty`, standardised feature
    /// units, nats) is below this is unlike every trained phase: `Output::unknown`. `None` =
    /// never unknown (files written before version 2).
    pub novelty_threshold: Option<f64>,
}

impl Default for Confidence {
    fn default() -> Self {
        Confidence {
            raw_temperature: 1.0,
            novelty_threshold: None,
        }
    }
}

/// Everything a model is made of; [`Model::from_parts`] validates it.
#[derive(Clone, Debug)]
pub struct ModelParts {
    /// Phase names; index i = label i + 1.
    pub phases: Vec<String>,
    /// Sample rate the filter's stay probabilities refer to.
    pub sample_rate_hz: f64,
    /// Feature scaling.
    pub scaling: Scaling,
    /// Class priors.
    pub priors: Priors,
    /// Mixture configuration.
    pub config: MixtureConfig,
    /// One mixture per phase (in standardised units).
    pub mixtures: Vec<Gmm>,
    /// Temporal filter.
    pub filter: FilterParams,
    /// Calibration and novelty threshold.
    pub confidence: Confidence,
    /// Provenance.
    pub provenance: Provenance,
}

/// A trained contact-state model. Always valid: constructed only through validation.
#[derive(Clone, Debug)]
pub struct Model {
    parts: ModelParts,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    format: String,
    version: u64,
    phases: Vec<String>,
    sample_rate_hz: f64,
    dim: usize,
    scaling: Scaling,
    priors: Priors,
    config: MixtureConfig,
    mixtures: Vec<serde_json::Value>,
    filter: FilterParams,
    #[serde(default)]
    confidence: Confidence,
    provenance: Provenance,
}

#[derive(Deserialize)]
struct Header {
    format: Option<serde_json::Value>,
    version: Option<serde_json::Value>,
}

impl Model {
    /// Validates `parts` into a model.
    ///
    /// # Errors
    /// [`ModelError::Field`] or [`ModelError::Mixture`] naming the first bad place.
    pub fn from_parts(parts: ModelParts) -> Result<Model, ModelError> {
        validate(&parts)?;
        Ok(Model { parts })
    }

    /// Reads and validates a model file.
    ///
    /// # Errors
    /// Any [`ModelError`], wrapped in [`ModelError::InFile`] with the path.
    pub fn load(path: &Path) -> Result<Model, ModelError> {
        let wrap = |e: ModelError| ModelError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        };
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            action: "read",
            source,
        })?;
        Model::from_json(&text).map_err(wrap)
    }

    /// Parses and validates a model from JSON text.
    ///
    /// # Errors
    /// See the module doc for the order of checks.
    pub fn from_json(text: &str) -> Result<Model, ModelError> {
        let header: Header = serde_json::from_str(text).map_err(|e| ModelError::json(&e))?;
        match header.format {
            Some(serde_json::Value::String(s)) if s == FORMAT => {}
            Some(serde_json::Value::String(s)) => return Err(ModelError::Format { found: s }),
            Some(other) => {
                return Err(ModelError::Format {
                    found: other.to_string(),
                });
            }
            None => return Err(ModelError::field("format", "missing")),
        }
        match header.version {
            Some(v) => match v.as_u64() {
                Some(v) if READS.contains(&v) => {}
                Some(found) => return Err(ModelError::Version { found }),
                None => {
                    return Err(ModelError::field(
                        "version",
                        format!("{v} is not an unsigned integer"),
                    ));
                }
            },
            None => return Err(ModelError::field("version", "missing")),
        }
        let file: ModelFile = serde_json::from_str(text).map_err(|e| ModelError::json(&e))?;
        if file.dim != DIM {
            return Err(ModelError::field(
                "dim",
                format!(
                    "{} is not supported (the wrench has {DIM} channels)",
                    file.dim
                ),
            ));
        }
        check_phases(&file.phases)?;
        if file.mixtures.len() != file.phases.len() {
            return Err(ModelError::field(
                "mixtures",
                format!(
                    "has {} entries, expected {} (one per phase)",
                    file.mixtures.len(),
                    file.phases.len()
                ),
            ));
        }
        let mut mixtures = Vec::with_capacity(file.mixtures.len());
        for (index, v) in file.mixtures.iter().enumerate() {
            let g = Gmm::from_json(&v.to_string()).map_err(|source| ModelError::Mixture {
                index,
                phase: file.phases[index].clone(),
                source,
            })?;
            mixtures.push(g);
        }
        Model::from_parts(ModelParts {
            phases: file.phases,
            sample_rate_hz: file.sample_rate_hz,
            scaling: file.scaling,
            priors: file.priors,
            config: file.config,
            mixtures,
            filter: file.filter,
            confidence: file.confidence,
            provenance: file.provenance,
        })
    }

    /// The model as pretty JSON (the file format).
    pub fn to_json(&self) -> String {
        let p = &self.parts;
        let mixtures = p
            .mixtures
            .iter()
            .map(|g| serde_json::from_str(&g.to_json()).unwrap_or(serde_json::Value::Null))
            .collect();
        let file = ModelFile {
            format: FORMAT.into(),
            version: VERSION,
            phases: p.phases.clone(),
            sample_rate_hz: p.sample_rate_hz,
            dim: DIM,
            scaling: p.scaling.clone(),
            priors: p.priors.clone(),
            config: p.config,
            mixtures,
            filter: p.filter.clone(),
            confidence: p.confidence.clone(),
            provenance: p.provenance.clone(),
        };
        serde_json::to_string_pretty(&file).unwrap_or_default()
    }

    /// Writes the model (to a temporary file in the same folder, then renamed).
    ///
    /// # Errors
    /// [`ModelError::Io`] with the path.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let io = |source| ModelError::Io {
            path: path.to_path_buf(),
            action: "write",
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = std::path::PathBuf::from(tmp);
        std::fs::write(&tmp, self.to_json() + "\n").map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Phase names; index i is label i + 1, and `Output::decision` indexes this.
    pub fn phases(&self) -> &[String] {
        &self.parts.phases
    }
    /// Number of phases.
    pub fn n_phases(&self) -> usize {
        self.parts.phases.len()
    }
    /// Sample rate (Hz) the filter was trained for.
    pub fn sample_rate_hz(&self) -> f64 {
        self.parts.sample_rate_hz
    }
    /// Feature scaling.
    pub fn scaling(&self) -> &Scaling {
        &self.parts.scaling
    }
    /// Priors.
    pub fn priors(&self) -> &Priors {
        &self.parts.priors
    }
    /// Mixture configuration.
    pub fn config(&self) -> &MixtureConfig {
        &self.parts.config
    }
    /// The mixtures, one per phase, in standardised units.
    pub fn mixtures(&self) -> &[Gmm] {
        &self.parts.mixtures
    }
    /// Filter parameters.
    pub fn filter(&self) -> &FilterParams {
        &self.parts.filter
    }
    /// Calibration and novelty threshold.
    pub fn confidence(&self) -> &Confidence {
        &self.parts.confidence
    }

    /// Where the model came from.
    pub fn provenance(&self) -> &Provenance {
        &self.parts.provenance
    }
    /// Records where the training (and validation) runs were loaded from, e.g. the paths given
    /// on the command line, so `contactd eval --baselines` can load them again.
    pub fn set_data_files(&mut self, train: Vec<String>, val: Vec<String>) {
        self.parts.provenance.train_files = train;
        self.parts.provenance.val_files = val;
    }

    /// All parts (e.g. to change the filter and re-validate with [`Model::from_parts`]).
    pub fn parts(&self) -> &ModelParts {
        &self.parts
    }
}

fn check_phases(phases: &[String]) -> Result<(), ModelError> {
    if phases.len() < 2 || phases.len() > MAX_PHASES {
        return Err(ModelError::field(
            "phases",
            format!("has {} phases, expected 2..={MAX_PHASES}", phases.len()),
        ));
    }
    for (i, p) in phases.iter().enumerate() {
        if p.trim().is_empty() {
            return Err(ModelError::field(format!("phases[{i}]"), "is empty"));
        }
        if phases[..i].contains(p) {
            return Err(ModelError::field(
                format!("phases[{i}]"),
                format!("{p:?} appears twice"),
            ));
        }
    }
    Ok(())
}

fn validate(p: &ModelParts) -> Result<(), ModelError> {
    check_phases(&p.phases)?;
    let n = p.phases.len();
    let t = p.confidence.raw_temperature;
    if !(t.is_finite() && (0.01..=100.0).contains(&t)) {
        return Err(ModelError::field(
            "confidence.raw_temperature",
            format!("{t} is outside [0.01, 100]"),
        ));
    }
    if let Some(th) = p.confidence.novelty_threshold
        && !th.is_finite()
    {
        return Err(ModelError::field(
            "confidence.novelty_threshold",
            format!("{th} is not finite"),
        ));
    }
    if !(p.sample_rate_hz.is_finite() && p.sample_rate_hz > 0.0 && p.sample_rate_hz <= 1e5) {
        return Err(ModelError::field(
            "sample_rate_hz",
            format!("{} is outside (0, 100000]", p.sample_rate_hz),
        ));
    }
    p.scaling
        .check()
        .map_err(|(f, problem)| ModelError::field(f, problem))?;
    if p.scaling.features != p.config.features {
        return Err(ModelError::field(
            "scaling.features",
            format!(
                "is {}, but config.features is {}: the scaling belongs to other features",
                p.scaling.features, p.config.features
            ),
        ));
    }
    if p.priors.values.len() != n {
        return Err(ModelError::field(
            "priors.values",
            format!("has {} entries, expected {n}", p.priors.values.len()),
        ));
    }
    for (i, &v) in p.priors.values.iter().enumerate() {
        if !(v.is_finite() && v > 0.0 && v <= 1.0) {
            return Err(ModelError::field(
                format!("priors.values[{i}]"),
                format!("{v} is outside (0, 1]"),
            ));
        }
    }
    let sum: f64 = p.priors.values.iter().sum();
    if (sum - 1.0).abs() > 1e-6 {
        return Err(ModelError::field(
            "priors.values",
            format!("sums to {sum}, expected 1"),
        ));
    }
    if p.config.n_components == 0 {
        return Err(ModelError::field("config.n_components", "0, expected ≥ 1"));
    }
    if !(p.config.reg_covar.is_finite() && p.config.reg_covar >= 0.0) {
        return Err(ModelError::field(
            "config.reg_covar",
            format!("{} is not a finite number ≥ 0", p.config.reg_covar),
        ));
    }
    if p.mixtures.len() != n {
        return Err(ModelError::field(
            "mixtures",
            format!("has {} entries, expected {n}", p.mixtures.len()),
        ));
    }
    for (i, g) in p.mixtures.iter().enumerate() {
        if g.dim() != DIM {
            return Err(ModelError::field(
                format!("mixtures[{i}]"),
                format!(
                    "phase {:?}: dimension {}, expected {DIM}",
                    p.phases[i],
                    g.dim()
                ),
            ));
        }
    }
    p.filter
        .check(n)
        .map_err(|(f, problem)| ModelError::field(f, problem))?;
    Ok(())
}
