//! The peg materials the simulator knows.

use std::fmt;
use std::str::FromStr;

use crate::error::SimError;

/// Peg material.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Material {
    /// Silicone rubber, 30 Shore A (E ≈ 1.14 MPa).
    Shore30,
    /// Silicone rubber, 6 Shore A (E ≈ 0.30 MPa).
    Shore6,
}

impl Material {
    /// Shore A hardness.
    pub fn shore_a(self) -> f64 {
        match self {
            Material::Shore30 => 30.0,
            Material::Shore6 => 6.0,
        }
    }

    /// Name as used in file names and metadata.
    pub fn as_str(self) -> &'static str {
        match self {
            Material::Shore30 => "shore30",
            Material::Shore6 => "shore6",
        }
    }
}

impl fmt::Display for Material {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Material {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "shore30" | "30" => Ok(Material::Shore30),
            "shore6" | "6" => Ok(Material::Shore6),
            _ => Err(SimError::UnknownMaterial(s.to_string())),
        }
    }
}
