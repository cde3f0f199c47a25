//! Why a fact could not be read or a measurement not run.

use std::path::PathBuf;

/// Why a fact could not be read or a measurement not run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file every Linux host has could not be read.
    #[error("reading {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A field was malformed.
    #[error("unreadable {what}: {text:?}")]
    Parse {
        /// Which field.
        what: &'static str,
        /// Its text.
        text: String,
    },
    /// A field was missing.
    #[error("{file} has no {what:?} line")]
    Missing {
        /// Which field.
        what: &'static str,
        /// In which file.
        file: &'static str,
    },
    /// A measurement could not run.
    #[error("measurement: {0}")]
    Measure(String),
}
