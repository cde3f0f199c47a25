//! The covariance shapes a mixture can have. Both the fitted model and the hyperparameters name
//! one, so it lives below both.

use serde::{Deserialize, Serialize};

use crate::error::GmmError;

/// Shape of the component covariances (scikit-learn's `covariance_type`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CovarianceType {
    /// One full `D x D` covariance per component.
    #[default]
    Full,
    /// One diagonal covariance (`D` variances) per component.
    Diag,
    /// One variance per component, shared by all channels.
    Spherical,
    /// One full covariance shared by all components.
    Tied,
}

impl CovarianceType {
    /// Number of covariance values stored for `k` components in `d` dimensions
    /// (scikit-learn's array shapes, flattened row-major).
    pub fn storage_len(self, k: usize, d: usize) -> usize {
        match self {
            CovarianceType::Full => k * d * d,
            CovarianceType::Diag => k * d,
            CovarianceType::Spherical => k,
            CovarianceType::Tied => d * d,
        }
    }

    /// Free covariance parameters (for BIC/AIC).
    pub fn n_parameters(self, k: usize, d: usize) -> usize {
        match self {
            CovarianceType::Full => k * d * (d + 1) / 2,
            CovarianceType::Diag => k * d,
            CovarianceType::Spherical => k,
            CovarianceType::Tied => d * (d + 1) / 2,
        }
    }
}

impl std::str::FromStr for CovarianceType {
    type Err = GmmError;
    fn from_str(s: &str) -> Result<Self, GmmError> {
        match s {
            "full" => Ok(CovarianceType::Full),
            "diag" => Ok(CovarianceType::Diag),
            "spherical" => Ok(CovarianceType::Spherical),
            "tied" => Ok(CovarianceType::Tied),
            _ => Err(GmmError::InvalidParam {
                name: "covariance_type",
                value: format!("{s:?}"),
                expected: "one of full, diag, spherical, tied",
            }),
        }
    }
}
