//! Error types. Messages say what and where: config key + value + valid range, run field + index.

use std::net::SocketAddr;

/// A configuration value outside its valid range, or unparsable configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A key outside its valid range.
    #[error("config key `{key}` = {value} is out of range (valid: {valid})")]
    Range {
        /// Key path, e.g. `quality.window`.
        key: &'static str,
        /// The value given.
        value: f64,
        /// The valid range in words.
        valid: &'static str,
    },
    /// TOML syntax or schema error (the message carries line and column).
    #[error("config TOML: {message}")]
    Toml {
        /// The TOML parser's message.
        message: String,
    },
    /// A bad item in a `--faults` spec.
    #[error("fault spec item {item:?}: {reason}")]
    FaultSpec {
        /// The offending `key=value` item.
        item: String,
        /// What is wrong and what is valid.
        reason: String,
    },
    /// A bad script step.
    #[error("script step {step} (0-based): {reason}")]
    Script {
        /// Index of the step in `script`.
        step: usize,
        /// What is wrong.
        reason: String,
    },
}

impl ConfigError {
    pub(crate) fn range(key: &'static str, value: f64, valid: &'static str) -> ConfigError {
        ConfigError::Range { key, value, valid }
    }
}

/// Errors of the emulator library.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// Invalid configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run cannot be replayed.
    #[error("run {name:?}: {reason}")]
    Run {
        /// The run's name.
        name: String,
        /// What is wrong (field and sample index).
        reason: String,
    },
    /// A socket could not be set up or used.
    #[error("socket {addr}: {op}: {source}")]
    Socket {
        /// The address involved.
        addr: SocketAddr,
        /// The operation (bind, send_to, ...).
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A worker thread could not be started or panicked.
    #[error("thread {name}: {reason}")]
    Thread {
        /// Thread name.
        name: &'static str,
        /// What happened.
        reason: String,
    },
}
