//! Everything [`crate::Daemon::start`] loads before any thread exists: the model, the prior,
//! the FRI socket and the recording. Each error names the config key and the file.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use contactd_classifier::Model;
use contactd_fri::socket::{FriSocket, SocketOptions};
use contactd_prior::{PriorModel, PriorPredictor};
use contactd_recording::mcap::RecordingSet;

use crate::config::{Config, FriConfig};
use crate::error::DaemonError;

/// A loaded classifier model and the text it came from (for the recording).
#[derive(Debug)]
pub struct LoadedModel {
    /// The model.
    pub model: Model,
    /// The file's text.
    pub json: String,
}

/// Loads `classifier.model`.
pub fn model(path: &Path) -> Result<LoadedModel, DaemonError> {
    let err = |message: String| DaemonError::Model {
        path: path.to_path_buf(),
        message,
    };
    let json = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let model = Model::from_json(&json).map_err(|e| err(e.to_string()))?;
    Ok(LoadedModel { model, json })
}

/// A loaded, checked prior: the predictor, its material and the model text (for the recording).
#[derive(Debug)]
pub struct LoadedPrior {
    /// What the classifier thread runs.
    pub live: crate::classify::LivePrior,
    /// The material name as the model spells it.
    pub material: String,
    /// The model file's text.
    pub json: String,
}

/// Loads `[prior]`: reads and validates the model, resolves the material, builds the predictor.
/// Every error names the file (and the material).
pub fn prior(path: &std::path::Path, material: Option<&str>) -> Result<LoadedPrior, DaemonError> {
    let err = |message: String| DaemonError::Prior {
        path: path.to_path_buf(),
        message,
    };
    let json = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let model = PriorModel::from_json(&json).map_err(|e| err(e.to_string()))?;
    let known = model.materials().to_vec();
    let code = match material {
        Some(m) => model.material_code(m),
        None if known.len() == 1 => Some(0),
        None => None,
    }
    .ok_or_else(|| DaemonError::PriorMaterial {
        material: material.map(str::to_owned),
        path: path.to_path_buf(),
        known: known.clone(),
    })?;
    let predictor = PriorPredictor::new(&model).map_err(|e| err(e.to_string()))?;
    Ok(LoadedPrior {
        live: crate::classify::LivePrior {
            predictor,
            material_code: code,
        },
        material: known[usize::from(code)].clone(),
        json,
    })
}

/// Binds `fri.listen` with the `[fri]` socket options; returns the socket and its address.
pub fn fri_socket(cfg: &FriConfig) -> Result<(FriSocket, SocketAddr), DaemonError> {
    let opts = SocketOptions {
        reuse_address: true,
        recv_buffer_size: (cfg.recv_buffer_bytes > 0).then_some(cfg.recv_buffer_bytes),
        read_timeout: Some(cfg.recv_timeout),
        priority: Some(u32::from(cfg.priority)),
        tos: Some(u32::from(cfg.dscp) << 2),
        allow: cfg.allow.clone(),
    };
    let bind_err = |source| DaemonError::FriBind {
        addr: cfg.listen,
        source,
    };
    let socket = FriSocket::bind(cfg.listen, &opts).map_err(bind_err)?;
    let addr = socket.local_addr().map_err(bind_err)?;
    Ok((socket, addr))
}

/// Creates the recording of `record.path` (its first file, as `<file>.partial`, with metadata
/// and attachments), if set.
pub fn recording(
    cfg: &Config,
    model: Option<&LoadedModel>,
    prior: Option<&LoadedPrior>,
    phases: &[String],
) -> Result<Option<(RecordingSet, PathBuf)>, DaemonError> {
    let Some(path) = &cfg.record.path else {
        return Ok(None);
    };
    let w = crate::record::create_recording(
        path,
        cfg,
        model.map(|m| m.json.as_str()),
        prior.map(|p| (p.material.as_str(), p.json.as_str())),
        phases,
    )?;
    Ok(Some((w, path.clone())))
}
