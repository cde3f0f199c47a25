//! Why the daemon could not start. Each message names the config key or file at fault once.

use std::net::SocketAddr;
use std::path::PathBuf;

use crate::publish::PublishError;

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The model file could not be loaded.
    #[error("classifier.model {path}: {message}")]
    Model {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The prior model file could not be read, is not a valid prior, or cannot be conditioned.
    #[error("prior.model {path}: {message}")]
    Prior {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// `prior.material` is not one of the prior model's materials (or is missing for a model
    /// with several).
    #[error("prior.material {}", material_problem(.material.as_deref(), .path, .known))]
    PriorMaterial {
        /// The value given, if any.
        material: Option<String>,
        /// The model file.
        path: PathBuf,
        /// The model's materials.
        known: Vec<String>,
    },
    /// The FRI socket could not be bound.
    #[error("fri.listen {addr}: cannot bind: {source}")]
    FriBind {
        /// The address.
        addr: SocketAddr,
        /// The OS error (in the message, so not repeated as the error's source).
        source: std::io::Error,
    },
    /// The recording could not be created.
    #[error("record.path {path}: {message}")]
    Record {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The publisher could not start (bind or socket option).
    #[error("{0}")]
    Publish(#[from] PublishError),
    /// The Foxglove WebSocket server could not start (`[foxglove]`).
    #[cfg(feature = "foxglove")]
    #[error("{0}")]
    Foxglove(#[from] crate::foxglove::FoxgloveError),
    /// A config section asks for what this build leaves out (a cargo feature turned off).
    #[error("{key} = true: this build of contactd-daemon has no `{feature}` feature")]
    NotBuilt {
        /// The config key.
        key: &'static str,
        /// The missing cargo feature.
        feature: &'static str,
    },
    /// The Zenoh session or one of its declarations could not be made (`[zenoh]`).
    #[error("zenoh: {what}: {message}")]
    Zenoh {
        /// What was being opened or declared (e.g. `session`, a key expression).
        what: String,
        /// Zenoh's message.
        message: String,
    },
    /// A thread could not be spawned.
    #[error("cannot start thread {name}: {source}")]
    Spawn {
        /// Thread name.
        name: &'static str,
        /// The OS error (in the message, so not repeated as the error's source).
        source: std::io::Error,
    },
}

fn material_problem(material: Option<&str>, path: &std::path::Path, known: &[String]) -> String {
    let what = match material {
        Some(m) => format!("{m:?}: not a material of the prior model"),
        None => "(not set): required, the prior model has several materials".to_owned(),
    };
    format!("{what} {} (it knows: {})", path.display(), known.join(", "))
}
