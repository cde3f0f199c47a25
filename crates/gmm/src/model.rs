//! The fitted mixture, its model-selection helpers and its versioned JSON form.

use serde::{Deserialize, Serialize};

use crate::covariance::CovarianceType;
use crate::error::ModelError;
use crate::linalg;

/// Per-channel affine map applied before EM: `z = (x - mean) / scale`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Standardization {
    /// Channel means of the training data.
    pub mean: Vec<f64>,
    /// Channel standard deviations (population, ddof = 0) of the training data.
    pub scale: Vec<f64>,
}

/// A fitted Gaussian mixture.
///
/// Parameters are stored in fitting space (standardised units when [`Gmm::standardization`] is
/// set), in scikit-learn's layout for the covariance type; every method that takes samples takes
/// **raw** samples and applies the transform itself. Deserialising validates the model
/// (dimensions, weights summing to 1 within 1e-6, covariances symmetric positive definite).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "GmmFile", into = "GmmFile")]
pub struct Gmm {
    dim: usize,
    covariance_type: CovarianceType,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
    standardization: Option<Standardization>,
    /// Full/tied: `k x d x d` upper factors `U` with `Sigma^-1 = U U^T`; diag/spherical:
    /// `k x d` diagonal factors.
    prec: Vec<f64>,
    /// `sum ln diag(U)` per component.
    log_det: Vec<f64>,
}

const FORMAT: &str = "contactd-gmm";
const VERSION: u64 = 1;

/// The on-disk shape of a model (version 1).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct GmmFile {
    format: String,
    version: u64,
    dim: usize,
    n_components: usize,
    covariance_type: CovarianceType,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
    #[serde(default)]
    standardization: Option<Standardization>,
}

impl From<Gmm> for GmmFile {
    fn from(g: Gmm) -> GmmFile {
        GmmFile {
            format: FORMAT.into(),
            version: VERSION,
            dim: g.dim,
            n_components: g.weights.len(),
            covariance_type: g.covariance_type,
            weights: g.weights,
            means: g.means,
            covariances: g.covariances,
            standardization: g.standardization,
        }
    }
}

impl TryFrom<GmmFile> for Gmm {
    type Error = ModelError;
    fn try_from(f: GmmFile) -> Result<Gmm, ModelError> {
        if f.format != FORMAT {
            return Err(ModelError::Format { found: f.format });
        }
        if f.version != VERSION {
            return Err(ModelError::Version { found: f.version });
        }
        if f.n_components != f.weights.len() {
            return Err(ModelError::Shape {
                field: "weights",
                expected: f.n_components,
                got: f.weights.len(),
            });
        }
        Gmm::new(
            f.covariance_type,
            f.dim,
            f.weights,
            f.means,
            f.covariances,
            f.standardization,
        )
    }
}

impl Gmm {
    /// Builds and validates a mixture from its parameters (scikit-learn layout: weights `K`,
    /// means `K x D`, covariances full `K x D x D`, diag `K x D`, spherical `K`, tied `D x D`).
    ///
    /// # Errors
    /// [`ModelError`] naming the field or component and the problem.
    pub fn new(
        covariance_type: CovarianceType,
        dim: usize,
        weights: Vec<f64>,
        means: Vec<f64>,
        covariances: Vec<f64>,
        standardization: Option<Standardization>,
    ) -> Result<Gmm, ModelError> {
        let (k, d) = (weights.len(), dim);
        if d == 0 {
            return Err(ModelError::Empty { field: "dim" });
        }
        if k == 0 {
            return Err(ModelError::Empty {
                field: "n_components",
            });
        }
        let shape = |field, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(ModelError::Shape {
                    field,
                    expected,
                    got,
                })
            }
        };
        shape("means", k * d, means.len())?;
        shape(
            "covariances",
            covariance_type.storage_len(k, d),
            covariances.len(),
        )?;
        for (c, &w) in weights.iter().enumerate() {
            if !(w.is_finite() && (0.0..=1.0).contains(&w)) {
                return Err(ModelError::Weight {
                    component: c,
                    value: w,
                });
            }
        }
        let sum: f64 = weights.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(ModelError::WeightSum { sum });
        }
        if let Some(i) = means.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                component: i / d,
                field: "means",
            });
        }
        let per = covariance_type.storage_len(1, d);
        let per_block = if covariance_type == CovarianceType::Tied {
            d * d
        } else {
            per
        };
        if let Some(i) = covariances.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                component: i / per_block,
                field: "covariances",
            });
        }
        if let Some(st) = &standardization {
            shape("standardization.mean", d, st.mean.len())?;
            shape("standardization.scale", d, st.scale.len())?;
            if let Some(i) = st.mean.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite {
                    component: i,
                    field: "standardization.mean",
                });
            }
            if let Some((i, &v)) = st
                .scale
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0))
            {
                return Err(ModelError::Scale {
                    channel: i,
                    value: v,
                });
            }
        }
        let mut prec;
        match covariance_type {
            CovarianceType::Full | CovarianceType::Tied => {
                let blocks = if covariance_type == CovarianceType::Full {
                    k
                } else {
                    1
                };
                prec = vec![0.0; k * d * d];
                for b in 0..blocks {
                    let m = &covariances[b * d * d..(b + 1) * d * d];
                    for i in 0..d {
                        for j in 0..i {
                            let (a, c) = (m[i * d + j], m[j * d + i]);
                            if (a - c).abs() > 1e-9 * (a.abs() + c.abs()).max(f64::MIN_POSITIVE) {
                                return Err(ModelError::NotSymmetric {
                                    component: b,
                                    row: i,
                                    col: j,
                                });
                            }
                        }
                    }
                    let u = linalg::prec_chol_from_cov(d, m)
                        .ok_or(ModelError::NotSpd { component: b })?;
                    if blocks == 1 {
                        for c in 0..k {
                            prec[c * d * d..(c + 1) * d * d].copy_from_slice(&u);
                        }
                    } else {
                        prec[b * d * d..(b + 1) * d * d].copy_from_slice(&u);
                    }
                }
            }
            CovarianceType::Diag | CovarianceType::Spherical => {
                prec = vec![0.0; k * d];
                for c in 0..k {
                    for i in 0..d {
                        let v = if covariance_type == CovarianceType::Diag {
                            covariances[c * d + i]
                        } else {
                            covariances[c]
                        };
                        if v <= 0.0 {
                            return Err(ModelError::NotSpd { component: c });
                        }
                        prec[c * d + i] = 1.0 / v.sqrt();
                    }
                }
            }
        }
        let log_det = log_dets(covariance_type, k, d, &prec);
        Ok(Gmm {
            dim,
            covariance_type,
            weights,
            means,
            covariances,
            standardization,
            prec,
            log_det,
        })
    }

    /// From EM state (already consistent).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_fit(
        dim: usize,
        covariance_type: CovarianceType,
        weights: Vec<f64>,
        means: Vec<f64>,
        covariances: Vec<f64>,
        prec: Vec<f64>,
        log_det: Vec<f64>,
        standardization: Option<Standardization>,
    ) -> Gmm {
        Gmm {
            dim,
            covariance_type,
            weights,
            means,
            covariances,
            standardization,
            prec,
            log_det,
        }
    }

    /// Dimension `D` of a sample.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Number of components `K`.
    pub fn n_components(&self) -> usize {
        self.weights.len()
    }
    /// Mixing weights (sum to 1).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// Means in fitting space, `K x D` row-major.
    pub fn means(&self) -> &[f64] {
        &self.means
    }
    /// Covariances in fitting space, scikit-learn layout for [`Gmm::covariance_type`].
    pub fn covariances(&self) -> &[f64] {
        &self.covariances
    }
    /// Covariance shape.
    pub fn covariance_type(&self) -> CovarianceType {
        self.covariance_type
    }
    /// The channel transform applied before EM, if any.
    pub fn standardization(&self) -> Option<&Standardization> {
        self.standardization.as_ref()
    }

    /// Mean of component `c` in raw units (empty if `c` is out of range).
    pub fn component_mean(&self, c: usize) -> Vec<f64> {
        let d = self.dim;
        if c >= self.n_components() {
            return Vec::new();
        }
        (0..d)
            .map(|i| {
                let m = self.means[c * d + i];
                match &self.standardization {
                    Some(st) => st.mean[i] + st.scale[i] * m,
                    None => m,
                }
            })
            .collect()
    }

    /// Full `D x D` covariance of component `c` in raw units (empty if out of range).
    pub fn component_covariance(&self, c: usize) -> Vec<f64> {
        let d = self.dim;
        if c >= self.n_components() {
            return Vec::new();
        }
        let mut out = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                let v = match self.covariance_type {
                    CovarianceType::Full => self.covariances[c * d * d + i * d + j],
                    CovarianceType::Tied => self.covariances[i * d + j],
                    CovarianceType::Diag if i == j => self.covariances[c * d + i],
                    CovarianceType::Spherical if i == j => self.covariances[c],
                    _ => 0.0,
                };
                let s = match &self.standardization {
                    Some(st) => st.scale[i] * st.scale[j],
                    None => 1.0,
                };
                out[i * d + j] = v * s;
            }
        }
        out
    }

    /// Precision factor of component `c` in raw units (upper triangular `U`, `Sigma^-1 = U U^T`,
    /// row-major `D x D`) and its `sum ln diag(U)`.
    pub(crate) fn raw_precision_factor(&self, c: usize) -> (Vec<f64>, f64) {
        let d = self.dim;
        let mut u = vec![0.0; d * d];
        match self.covariance_type {
            CovarianceType::Full | CovarianceType::Tied => {
                u.copy_from_slice(&self.prec[c * d * d..(c + 1) * d * d]);
            }
            CovarianceType::Diag | CovarianceType::Spherical => {
                for i in 0..d {
                    u[i * d + i] = self.prec[c * d + i];
                }
            }
        }
        let mut log_det = self.log_det[c];
        if let Some(st) = &self.standardization {
            // x = m + S z, so (z - mu)^T U = (x - m - S mu)^T S^-1 U: row i of U scales by 1/s_i.
            for i in 0..d {
                for j in 0..d {
                    u[i * d + j] /= st.scale[i];
                }
                log_det -= st.scale[i].ln();
            }
        }
        (u, log_det)
    }

    /// Whether every component has a diagonal covariance (lets the scorer skip zeros).
    pub(crate) fn is_diagonal(&self) -> bool {
        matches!(
            self.covariance_type,
            CovarianceType::Diag | CovarianceType::Spherical
        )
    }

    /// Log-likelihood of each raw sample. Empty if `data.len()` is not a multiple of `dim`;
    /// a row with a non-finite value scores `NaN`.
    pub fn score_samples(&self, data: &[f64]) -> Vec<f64> {
        if !data.len().is_multiple_of(self.dim) {
            return Vec::new();
        }
        let mut out = vec![0.0; data.len() / self.dim];
        self.batch_log_likelihood(data, &mut out);
        out
    }

    /// Batch scoring with the vectorised EM kernels, in blocks of 512 rows.
    fn batch_log_likelihood(&self, data: &[f64], out: &mut [f64]) {
        const BLOCK: usize = 512;
        let (d, k) = (self.dim, self.n_components());
        let factors: Vec<(Vec<f64>, Vec<f64>, f64)> = (0..k)
            .map(|c| {
                let (u, log_det) = self.raw_precision_factor(c);
                let cst = self.weights[c].ln() - 0.5 * d as f64 * 1.837_877_066_409_345_5 + log_det;
                (self.component_mean(c), u, cst)
            })
            .collect();
        let mut xt = vec![0.0; d * BLOCK];
        let mut lp = vec![0.0; k * BLOCK];
        for (rows, res) in data.chunks(d * BLOCK).zip(out.chunks_mut(BLOCK)) {
            let n = rows.len() / d;
            for s in 0..n {
                for i in 0..d {
                    xt[i * n + s] = rows[s * d + i];
                }
            }
            for (c, (mean, u, cst)) in factors.iter().enumerate() {
                crate::kernels::log_prob_full(
                    d,
                    &xt[..d * n],
                    n,
                    mean,
                    u,
                    *cst,
                    &mut lp[c * n..(c + 1) * n],
                );
            }
            for (s, r) in res.iter_mut().enumerate() {
                let row = &rows[s * d..(s + 1) * d];
                if !row.iter().all(|v| v.is_finite()) {
                    *r = f64::NAN;
                    continue;
                }
                let m = (0..k)
                    .map(|c| lp[c * n + s])
                    .fold(f64::NEG_INFINITY, f64::max);
                let sum: f64 = (0..k).map(|c| linalg::exp_nonpos(lp[c * n + s] - m)).sum();
                *r = m + sum.ln();
            }
        }
    }

    /// Sum of per-sample log-likelihoods (`NaN` on a shape error or a non-finite sample).
    pub fn total_log_likelihood(&self, data: &[f64]) -> f64 {
        if !data.len().is_multiple_of(self.dim) {
            return f64::NAN;
        }
        linalg::sum(&self.score_samples(data))
    }

    /// Mean log-likelihood per sample, as scikit-learn's `score` (`NaN` if `data` is empty,
    /// badly shaped or not finite).
    pub fn mean_log_likelihood(&self, data: &[f64]) -> f64 {
        let n = data.len() / self.dim;
        if n == 0 {
            return f64::NAN;
        }
        self.total_log_likelihood(data) / n as f64
    }

    /// Number of free parameters (scikit-learn's `_n_parameters`).
    pub fn n_parameters(&self) -> usize {
        let (k, d) = (self.n_components(), self.dim);
        self.covariance_type.n_parameters(k, d) + k * d + k - 1
    }

    /// Bayesian information criterion on raw `data` (lower is better):
    /// `-2 L + p ln n`.
    pub fn bic(&self, data: &[f64]) -> f64 {
        let n = (data.len() / self.dim) as f64;
        -2.0 * self.total_log_likelihood(data) + self.n_parameters() as f64 * n.ln()
    }

    /// Akaike information criterion on raw `data`: `-2 L + 2 p`.
    pub fn aic(&self, data: &[f64]) -> f64 {
        -2.0 * self.total_log_likelihood(data) + 2.0 * self.n_parameters() as f64
    }

    /// Versioned JSON (`"format": "contactd-gmm", "version": 1`).
    pub fn to_json(&self) -> String {
        // Serialising plain numbers and strings cannot fail; fall back to an empty object anyway
        // rather than panic.
        serde_json::to_string_pretty(&GmmFile::from(self.clone())).unwrap_or_else(|_| "{}".into())
    }

    /// Parses and validates a model.
    ///
    /// # Errors
    /// [`ModelError`]: JSON syntax, wrong format/version, shapes, weights, non-SPD covariances,
    /// each naming the component.
    pub fn from_json(s: &str) -> Result<Gmm, ModelError> {
        let f: GmmFile = serde_json::from_str(s)?;
        Gmm::try_from(f)
    }
}

fn log_dets(t: CovarianceType, k: usize, d: usize, prec: &[f64]) -> Vec<f64> {
    (0..k)
        .map(|c| match t {
            CovarianceType::Full | CovarianceType::Tied => {
                (0..d).map(|i| prec[c * d * d + i * d + i].ln()).sum()
            }
            _ => prec[c * d..(c + 1) * d].iter().map(|p| p.ln()).sum(),
        })
        .collect()
}
