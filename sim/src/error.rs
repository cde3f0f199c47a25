//! Simulator errors.

/// Simulator errors.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SimError {
    #[error("invalid sim config: {key} = {value} (valid range {range})")]
    InvalidConfig {
        key: &'static str,
        value: f64,
        range: &'static str,
    },
    #[error("unknown material {0:?} (valid: shore30, shore6)")]
    UnknownMaterial(String),
    #[error("simulation of seed {seed} did not complete the program ({reason}) at t = {t_s:.2} s")]
    ProgramIncomplete {
        seed: u64,
        reason: &'static str,
        t_s: f64,
    },
    #[error("simulation of seed {seed} became non-finite at t = {t_s:.3} s")]
    NonFinite { seed: u64, t_s: f64 },
    #[error("invalid anomaly: {key} = {value} {problem}")]
    InvalidAnomaly {
        key: &'static str,
        value: String,
        problem: &'static str,
    },
    #[error("unknown anomaly kind {0:?} (valid: sensor-offset, jam, collision, lost-peg)")]
    UnknownAnomaly(String),
}
