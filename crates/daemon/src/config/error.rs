//! Why a configuration was refused. Every variant names the place: the file (and line and
//! column) or the dotted key, the value and what would be valid.

use std::path::PathBuf;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {}: cannot read: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error (already in the message, so not returned as the error's source).
        error: std::io::Error,
    },
    /// TOML syntax error, wrong type or unknown key.
    #[error("config {path}:{line}:{column}: {message}")]
    Parse {
        /// The file (or the name the text was given).
        path: String,
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column of the offending text.
        column: usize,
        /// The parser's message (names an unknown key and lists the expected ones).
        message: String,
    },
    /// A value outside its valid range, in any section (`[publish]` included).
    #[error("config key `{key}` = {value}: {expected}")]
    Invalid {
        /// Dotted key, e.g. `fri.watchdog_cycles` or `publish.destinations[0].addr`.
        key: String,
        /// The value as written.
        value: String,
        /// The valid range or form.
        expected: String,
    },
}

impl ConfigError {
    /// The dotted key of an [`ConfigError::Invalid`] value.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { key, .. } => Some(key),
            _ => None,
        }
    }
}

pub(crate) fn invalid(key: &str, value: impl std::fmt::Display, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_owned(),
        value: value.to_string(),
        expected: expected.to_owned(),
    }
}
