//! Error types. Messages say what and where: the run, phase, configuration or model field.

use std::path::PathBuf;

/// Errors from reading, validating or writing a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read or written.
    #[error("{path}: cannot {action}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// `read` or `write`.
        action: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not JSON, or JSON of the wrong shape (with line and column).
    #[error("line {line}, column {column}: {message}")]
    Json {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What serde found.
        message: String,
    },
    /// The `format` tag is wrong.
    #[error("field `format`: {found:?}, expected \"contactd-classifier-model\"")]
    Format {
        /// The tag found.
        found: String,
    },
    /// Unsupported `version`.
    #[error("field `version`: {found} is not supported (this build reads versions 1 and 2)")]
    Version {
        /// The version found.
        found: u64,
    },
    /// A field has a bad value.
    #[error("field `{field}`: {problem}")]
    Field {
        /// The field path, e.g. `filter.leak` or `scaling.std[2]`.
        field: String,
        /// What is wrong, with the value and the valid range.
        problem: String,
    },
    /// A phase's mixture is invalid (as judged by `contactd-gmm`).
    #[error("field `mixtures[{index}]` (phase {phase:?}): {source}")]
    Mixture {
        /// Index into `phases`.
        index: usize,
        /// The phase name.
        phase: String,
        /// What gmm's validation found.
        source: contactd_gmm::ModelError,
    },
    /// An error from a file, with its path.
    #[error("{path}: {source}")]
    InFile {
        /// The model file.
        path: PathBuf,
        /// The problem.
        source: Box<ModelError>,
    },
}

impl ModelError {
    pub(crate) fn field(field: impl Into<String>, problem: impl Into<String>) -> ModelError {
        ModelError::Field {
            field: field.into(),
            problem: problem.into(),
        }
    }

    pub(crate) fn json(e: &serde_json::Error) -> ModelError {
        ModelError::Json {
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        }
    }
}

/// Errors from training and evaluation.
#[derive(Debug, thiserror::Error)]
pub enum ClassifierError {
    /// No runs were given.
    #[error("no {what} runs given")]
    NoRuns {
        /// `training`, `test`, …
        what: &'static str,
    },
    /// A run has no phase labels.
    #[error("run {run:?}: has no phase labels (a labelled run is needed for {purpose})")]
    Unlabelled {
        /// Run name.
        run: String,
        /// Why labels are needed.
        purpose: &'static str,
    },
    /// A run's phases do not match the others (names or count).
    #[error("run {run:?}: {problem}")]
    Phases {
        /// Run name.
        run: String,
        /// What does not match.
        problem: String,
    },
    /// A phase has too few samples in the runs a fit uses.
    #[error("phase {phase:?}: {got} samples in the fitting runs {runs:?}, need at least {need}")]
    TooFewSamples {
        /// Phase name.
        phase: String,
        /// Samples found.
        got: usize,
        /// Samples needed.
        need: usize,
        /// The runs of the fit.
        runs: Vec<String>,
    },
    /// EM failed for one phase and configuration.
    #[error("phase {phase:?}, {config}: {source}")]
    Fit {
        /// Phase name.
        phase: String,
        /// The mixture configuration, formatted.
        config: String,
        /// gmm's error.
        source: contactd_gmm::GmmError,
    },
    /// A configuration value is out of range.
    #[error("config `{key}` = {value}: expected {expected}")]
    Config {
        /// The key.
        key: &'static str,
        /// The rejected value.
        value: String,
        /// The valid range.
        expected: String,
    },
    /// Selection needs something to validate on.
    #[error(
        "cross-validation needs at least 2 training runs or explicit validation runs (got {n_train} training runs); or fix the configuration (--m N --covariance full)"
    )]
    NothingToValidate {
        /// Training runs given.
        n_train: usize,
    },
    /// Every configuration of the sweep failed.
    #[error("every configuration of the sweep failed; first error: {first}")]
    AllFailed {
        /// The first failure.
        first: String,
    },
    /// The baselines need the training runs, which could not be loaded.
    #[error("baselines need the training runs: {path}: {source}")]
    BaselineData {
        /// The path from the model's provenance.
        path: PathBuf,
        /// The loading error.
        source: contactd_recording::RecordingError,
    },
    /// A model problem.
    #[error(transparent)]
    Model(#[from] ModelError),
}
