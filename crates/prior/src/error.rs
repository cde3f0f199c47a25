//! The crate's error type: each variant says what failed and where (run, step, field, value).

use std::path::PathBuf;

/// Everything that can go wrong in the prior pipeline, training, evaluation or prediction.
#[derive(Debug, thiserror::Error)]
pub enum PriorError {
    /// A pre-processing step of `contactd-recording` failed on a run.
    #[error("run {run:?}: pre-processing: {source}")]
    Preprocess {
        /// Run name.
        run: String,
        /// The recording crate's error (names the step and value).
        #[source]
        source: contactd_recording::RecordingError,
    },
    /// A run cannot be used (no contact, too short, missing material, non-finite pose ...).
    #[error("run {run:?}: {problem}")]
    Run {
        /// Run name.
        run: String,
        /// What is wrong.
        problem: String,
    },
    /// A configuration value is out of range.
    #[error("invalid {key} = {value}: expected {expected}")]
    Config {
        /// Config key.
        key: &'static str,
        /// Rejected value, formatted.
        value: String,
        /// Valid range or form.
        expected: &'static str,
    },
    /// Mixture fitting or conditioning failed.
    #[error("{context}: {source}")]
    Gmm {
        /// What was being fitted or conditioned (e.g. `fold 3 (M = 6)`).
        context: String,
        /// The mixture crate's error.
        #[source]
        source: contactd_gmm::GmmError,
    },
    /// A model file is invalid.
    #[error("prior model: {field}: {problem}")]
    Model {
        /// Field of the model file.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// An output file could not be written (`contactd_recording::write_atomic`'s error names
    /// the file and the step).
    #[error("{0}")]
    Write(contactd_recording::RecordingError),
    /// A file could not be read or written.
    #[error("{}: {op}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}
