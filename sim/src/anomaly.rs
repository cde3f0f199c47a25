//! Anomalous runs: a recorded (or simulated) run with one contact the task never has, for
//! testing "unknown contact" detection.
//!
//! # Contract
//! - [`inject`] takes a run and an [`AnomalyConfig`] and returns a copy whose wrench is changed
//!   inside one window `[start_s, end_s)` of the run's own time axis and nowhere else; `t`,
//!   labels (the phase the task was in), pose and joints are unchanged.
//! - The window and the parameters are written into `meta.extra` (`anomaly_kind`,
//!   `anomaly_start_s`, `anomaly_end_s`, `anomaly_magnitude`, `anomaly_seed`,
//!   `anomaly_of`), so the file says where its anomaly is. A run that already carries an
//!   anomaly is refused (one window per run keeps that record exact).
//! - Same run, same config ⇒ bit-identical output (noise from ChaCha8 seeded by `seed`).
//! - Never panics; bad parameters or a run too short for the window → [`SimError`].
//!
//! The kinds (units N and N m, the wrench the tool exerts on the flange, fz > 0 pressing):
//! - `sensor-offset`: a step of `magnitude` (default +15 N) on fz for the window (default 6 s),
//!   the emulator's `wrench_offset` fault written into the file.
//! - `jam`: the peg stops where it is: the wrench freezes at its value at the start (plus
//!   sensor noise), fz ramps within 0.3 s to `magnitude` (default 4) times its value (at least
//!   that times 5 N, so a jam in free space still presses), and a lateral force grows linearly
//!   to a quarter of the extra fz, with the torque it makes at the tip (default 6 s).
//! - `collision`: an impulse of `magnitude` (default 40 N) in a seeded lateral direction with
//!   a quarter of it axial, decaying as `exp(-τ / (duration / 3))` over the window (default
//!   0.3 s), added to the run.
//! - `lost-peg`: the wrench drops to sensor noise around zero (`magnitude` scales the noise,
//!   default 1) for the window (default 6 s).

use std::fmt;
use std::str::FromStr;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use contactd_recording::Run;

use crate::SimError;

/// Sensor noise the simulated runs have after the low-pass (N, N m; `params` draws 0.05–0.07
/// and 0.0022–0.004).
const NOISE_F: f64 = 0.06;
const NOISE_T: f64 = 0.003;
/// Jam: time for fz to reach its jammed value (s), the smallest force it scales (N), the
/// lateral share of the extra axial force and the lever from the sensor to the peg's tip (m).
const JAM_RAMP_S: f64 = 0.3;
const JAM_MIN_FZ: f64 = 5.0;
const JAM_LATERAL: f64 = 0.25;
const TIP_LEVER_M: f64 = 0.05;
/// Collision: the axial share of the impulse.
const COLLISION_AXIAL: f64 = 0.25;

/// The kind of anomaly.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AnomalyKind {
    /// A step offset on fz (a sensor fault).
    SensorOffset,
    /// The peg stops and the force builds up.
    Jam,
    /// A decaying impulse.
    Collision,
    /// The wrench drops to sensor noise around zero.
    LostPeg,
}

impl AnomalyKind {
    /// Every kind, in the order of the docs.
    pub const ALL: [AnomalyKind; 4] = [
        AnomalyKind::SensorOffset,
        AnomalyKind::Jam,
        AnomalyKind::Collision,
        AnomalyKind::LostPeg,
    ];

    /// The command-line and metadata name.
    pub fn name(self) -> &'static str {
        match self {
            AnomalyKind::SensorOffset => "sensor-offset",
            AnomalyKind::Jam => "jam",
            AnomalyKind::Collision => "collision",
            AnomalyKind::LostPeg => "lost-peg",
        }
    }

    /// Window length when none is given (s).
    pub fn default_duration_s(self) -> f64 {
        match self {
            AnomalyKind::Collision => 0.3,
            _ => 6.0,
        }
    }

    /// Magnitude when none is given: N of the offset or impulse, fz factor of a jam, noise
    /// factor of a lost peg.
    pub fn default_magnitude(self) -> f64 {
        match self {
            AnomalyKind::SensorOffset => 15.0,
            AnomalyKind::Jam => 4.0,
            AnomalyKind::Collision => 40.0,
            AnomalyKind::LostPeg => 1.0,
        }
    }
}

impl fmt::Display for AnomalyKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for AnomalyKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<AnomalyKind, SimError> {
        AnomalyKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| SimError::UnknownAnomaly(s.to_owned()))
    }
}

/// Where the anomaly starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Onset {
    /// Seconds after the run's first sample.
    Seconds(f64),
    /// A fraction (0..1) of the run's length.
    Fraction(f64),
}

impl FromStr for Onset {
    type Err = SimError;
    /// `12.5` (seconds) or `60%` (of the run).
    fn from_str(s: &str) -> Result<Onset, SimError> {
        let bad = || SimError::InvalidAnomaly {
            key: "at",
            value: s.to_owned(),
            problem: "expected seconds (e.g. 12.5) or a percentage of the run (e.g. 60%)",
        };
        let s = s.trim();
        let (num, pct) = match s.strip_suffix('%') {
            Some(n) => (n.trim(), true),
            None => (s, false),
        };
        let v: f64 = num.parse().map_err(|_| bad())?;
        if !v.is_finite() || v < 0.0 || (pct && v >= 100.0) {
            return Err(bad());
        }
        Ok(if pct {
            Onset::Fraction(v / 100.0)
        } else {
            Onset::Seconds(v)
        })
    }
}

/// What to inject.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnomalyConfig {
    /// The kind.
    pub kind: AnomalyKind,
    /// Where it starts.
    pub at: Onset,
    /// Window length (s); `None`: [`AnomalyKind::default_duration_s`]. Cut at the run's end.
    pub duration_s: Option<f64>,
    /// `None`: [`AnomalyKind::default_magnitude`].
    pub magnitude: Option<f64>,
    /// Seed of the noise and directions.
    pub seed: u64,
}

impl AnomalyConfig {
    /// `kind` at `at` with the kind's defaults, seed 0.
    pub fn new(kind: AnomalyKind, at: Onset) -> AnomalyConfig {
        AnomalyConfig {
            kind,
            at,
            duration_s: None,
            magnitude: None,
            seed: 0,
        }
    }
}

/// Where the anomaly is in the output run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnomalyWindow {
    /// Start on the run's time axis (s).
    pub start_s: f64,
    /// End (exclusive) on the run's time axis (s).
    pub end_s: f64,
    /// First sample inside.
    pub start_index: usize,
    /// First sample after (the run's length when it lasts to the end).
    pub end_index: usize,
    /// The magnitude used.
    pub magnitude: f64,
}

impl AnomalyWindow {
    /// Reads the window back from a run's metadata (`None` if the run has no anomaly or its
    /// keys do not parse).
    pub fn of(run: &Run) -> Option<AnomalyWindow> {
        let x = &run.meta.extra;
        let f = |k: &str| x.get(k)?.parse::<f64>().ok();
        let (start_s, end_s, magnitude) = (
            f("anomaly_start_s")?,
            f("anomaly_end_s")?,
            f("anomaly_magnitude")?,
        );
        let start_index = run.t.partition_point(|&t| t < start_s);
        let end_index = run.t.partition_point(|&t| t < end_s);
        Some(AnomalyWindow {
            start_s,
            end_s,
            start_index,
            end_index,
            magnitude,
        })
    }
}

fn invalid(key: &'static str, value: impl fmt::Display, problem: &'static str) -> SimError {
    SimError::InvalidAnomaly {
        key,
        value: value.to_string(),
        problem,
    }
}

/// A copy of `run` with the anomaly of `cfg` in it, and where it is.
pub fn inject(run: &Run, cfg: &AnomalyConfig) -> Result<(Run, AnomalyWindow), SimError> {
    if run.meta.extra.contains_key("anomaly_kind") {
        return Err(invalid(
            "run",
            &run.meta.name,
            "already carries an anomaly (one window per run)",
        ));
    }
    let (Some(&t0), Some(&t_last)) = (run.t.first(), run.t.last()) else {
        return Err(invalid("run", &run.meta.name, "has no samples"));
    };
    if run.wrench.len() != run.t.len() {
        return Err(invalid(
            "run",
            &run.meta.name,
            "does not have one wrench per time",
        ));
    }
    let start_s = match cfg.at {
        Onset::Seconds(s) if s.is_finite() && s >= 0.0 => t0 + s,
        Onset::Fraction(f) if f.is_finite() && (0.0..1.0).contains(&f) => t0 + f * (t_last - t0),
        Onset::Seconds(v) | Onset::Fraction(v) => {
            return Err(invalid("at", v, "must be ≥ 0 s, or a percentage below 100"));
        }
    };
    if start_s >= t_last {
        return Err(invalid(
            "at",
            start_s - t0,
            "starts at or after the run's last sample",
        ));
    }
    let duration = cfg
        .duration_s
        .unwrap_or_else(|| cfg.kind.default_duration_s());
    if !(duration.is_finite() && duration > 0.0) {
        return Err(invalid(
            "duration",
            duration,
            "must be a positive number of seconds",
        ));
    }
    let magnitude = cfg
        .magnitude
        .unwrap_or_else(|| cfg.kind.default_magnitude());
    let magnitude_ok = match cfg.kind {
        AnomalyKind::SensorOffset => magnitude.is_finite() && magnitude != 0.0,
        AnomalyKind::Jam => magnitude.is_finite() && magnitude > 1.0,
        AnomalyKind::Collision | AnomalyKind::LostPeg => magnitude.is_finite() && magnitude > 0.0,
    };
    if !magnitude_ok {
        return Err(invalid(
            "magnitude",
            magnitude,
            "is out of range (sensor-offset: N, not 0; jam: fz factor > 1; collision: N > 0; lost-peg: noise factor > 0)",
        ));
    }
    let end_s = (start_s + duration).min(t_last + 1e-9);
    let start_index = run.t.partition_point(|&t| t < start_s);
    let end_index = run.t.partition_point(|&t| t < end_s);
    if start_index >= end_index {
        return Err(invalid(
            "duration",
            duration,
            "is shorter than one sample period at that time",
        ));
    }

    let mut out = run.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut normal = || -> f64 { rng.sample(StandardNormal) };
    let angle = std::f64::consts::TAU * (0.5 + 0.5 * normal().tanh());
    let (dx, dy) = (angle.cos(), angle.sin());
    let base = run.wrench[start_index];
    for i in start_index..end_index {
        let tau = run.t[i] - start_s;
        let w = &mut out.wrench[i];
        match cfg.kind {
            AnomalyKind::SensorOffset => w[2] += magnitude,
            AnomalyKind::Jam => {
                let extra_fz = (magnitude - 1.0) * base[2].max(JAM_MIN_FZ);
                let fz = base[2] + extra_fz * (tau / JAM_RAMP_S).min(1.0);
                let lateral = JAM_LATERAL * extra_fz * (tau / duration).min(1.0);
                *w = base;
                w[0] += lateral * dx;
                w[1] += lateral * dy;
                w[2] = fz;
                // Torque of the lateral force at the tip, r = (0, 0, -lever): r × F.
                w[3] += TIP_LEVER_M * lateral * dy;
                w[4] -= TIP_LEVER_M * lateral * dx;
                for (k, v) in w.iter_mut().enumerate() {
                    *v += if k < 3 { NOISE_F } else { NOISE_T } * normal();
                }
            }
            AnomalyKind::Collision => {
                let f = magnitude * (-tau / (duration / 3.0)).exp();
                w[0] += f * dx;
                w[1] += f * dy;
                w[2] += COLLISION_AXIAL * f;
                w[3] += TIP_LEVER_M * f * dy;
                w[4] -= TIP_LEVER_M * f * dx;
            }
            AnomalyKind::LostPeg => {
                for (k, v) in w.iter_mut().enumerate() {
                    *v = magnitude * if k < 3 { NOISE_F } else { NOISE_T } * normal();
                }
            }
        }
    }
    let x = &mut out.meta.extra;
    x.insert("anomaly_kind".into(), cfg.kind.name().into());
    x.insert("anomaly_start_s".into(), format!("{start_s}"));
    x.insert("anomaly_end_s".into(), format!("{end_s}"));
    x.insert("anomaly_magnitude".into(), format!("{magnitude}"));
    x.insert("anomaly_seed".into(), cfg.seed.to_string());
    x.insert("anomaly_of".into(), run.meta.name.clone());
    out.meta.name = format!("{}-{}", run.meta.name, cfg.kind.name());
    out.meta.source = format!(
        "{} + contactd-sim {} anomaly {}",
        run.meta.source,
        crate::VERSION,
        cfg.kind.name()
    );
    out.validate()
        .map_err(|_| invalid("run", &run.meta.name, "became invalid (non-finite wrench?)"))?;
    Ok((
        out,
        AnomalyWindow {
            start_s,
            end_s,
            start_index,
            end_index,
            magnitude,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_recording::RunMeta;

    /// 20 s at 100 Hz, fz = 9 N pressing, small lateral force.
    fn run() -> Run {
        let n = 2000;
        Run {
            meta: RunMeta {
                name: "r".into(),
                source: "test".into(),
                phase_names: vec!["a".into(), "b".into()],
                ..RunMeta::default()
            },
            t: (0..n).map(|i| 3.0 + i as f64 * 0.01).collect(),
            wrench: (0..n)
                .map(|i| [0.3, -0.2, 9.0 + (i % 7) as f64 * 0.01, 0.01, 0.02, 0.0])
                .collect(),
            phase: Some((0..n).map(|i| 1 + u8::from(i >= 1000)).collect()),
            pose: None,
            joints: None,
        }
    }

    #[test]
    fn every_kind_changes_only_its_window_is_deterministic_and_recorded() {
        let r = run();
        for kind in AnomalyKind::ALL {
            let mut cfg = AnomalyConfig::new(kind, "50%".parse().unwrap());
            cfg.seed = 7;
            let (a, w) = inject(&r, &cfg).unwrap();
            let (b, _) = inject(&r, &cfg).unwrap();
            assert_eq!(a, b, "{kind}: deterministic");
            assert!(
                (w.start_s - (3.0 + 0.5 * 19.99)).abs() < 1e-9,
                "{kind}: {w:?}"
            );
            let want_len = (kind.default_duration_s() * 100.0).round() as usize;
            assert!(
                w.end_index.abs_diff(w.start_index + want_len) <= 1,
                "{kind}: {w:?}"
            );
            for i in 0..r.len() {
                let inside = (w.start_index..w.end_index).contains(&i);
                assert_eq!(a.wrench[i] != r.wrench[i], inside, "{kind} sample {i}");
            }
            assert_eq!(a.t, r.t);
            assert_eq!(a.phase, r.phase, "labels keep the task's phase");
            assert_eq!(a.meta.extra["anomaly_kind"], kind.name());
            assert_eq!(
                AnomalyWindow::of(&a),
                Some(w),
                "{kind}: the window reads back"
            );
            let other = inject(&r, &AnomalyConfig { seed: 8, ..cfg }).unwrap().0;
            if kind != AnomalyKind::SensorOffset {
                assert_ne!(other.wrench, a.wrench, "{kind}: the seed matters");
            }
            assert!(inject(&a, &cfg).is_err(), "one anomaly per run");
        }
    }

    #[test]
    fn kinds_have_their_shape() {
        let r = run();
        let at = Onset::Seconds(5.0);
        let get = |kind| inject(&r, &AnomalyConfig::new(kind, at)).unwrap();
        let (a, w) = get(AnomalyKind::SensorOffset);
        assert!((a.wrench[w.start_index][2] - r.wrench[w.start_index][2] - 15.0).abs() < 1e-12);
        let (a, w) = get(AnomalyKind::Jam);
        let late = &a.wrench[w.end_index - 1];
        assert!((late[2] - 36.0).abs() < 0.5, "fz four times 9 N: {late:?}");
        let lateral = (late[0] - 0.3).hypot(late[1] + 0.2);
        assert!(
            (lateral - 0.25 * 27.0).abs() < 0.5,
            "lateral grows: {late:?}"
        );
        let (a, w) = get(AnomalyKind::Collision);
        let first = &a.wrench[w.start_index];
        let dl = (first[0] - 0.3).hypot(first[1] + 0.2);
        // The first sample is at most one period (0.01 s) after the start.
        assert!(
            dl <= 40.0 + 1e-9 && dl > 40.0 * (-0.1f64).exp() - 1e-9,
            "{first:?}"
        );
        let last = &a.wrench[w.end_index - 1];
        assert!(
            (last[0] - 0.3).hypot(last[1] + 0.2) < 40.0 * 0.06,
            "decayed: {last:?}"
        );
        let (a, w) = get(AnomalyKind::LostPeg);
        let fz: Vec<f64> = a.wrench[w.start_index..w.end_index]
            .iter()
            .map(|v| v[2])
            .collect();
        let mean = fz.iter().sum::<f64>() / fz.len() as f64;
        let sd = (fz.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / fz.len() as f64).sqrt();
        assert!(
            mean.abs() < 0.02 && (sd - NOISE_F).abs() < 0.01,
            "{mean} {sd}"
        );
    }

    #[test]
    fn bad_parameters_are_errors_not_panics() {
        let r = run();
        for s in ["", "x", "-1", "100%", "NaN", "inf"] {
            assert!(s.parse::<Onset>().is_err(), "{s:?}");
        }
        assert_eq!("60 %".parse::<Onset>().unwrap(), Onset::Fraction(0.6));
        assert!("wobble".parse::<AnomalyKind>().is_err());
        let bad = |c: AnomalyConfig| inject(&r, &c).unwrap_err().to_string();
        let c = AnomalyConfig::new(AnomalyKind::Jam, Onset::Seconds(30.0));
        assert!(bad(c).contains("at"), "{}", bad(c));
        let c = AnomalyConfig {
            magnitude: Some(0.5),
            ..AnomalyConfig::new(AnomalyKind::Jam, Onset::Seconds(1.0))
        };
        assert!(bad(c).contains("magnitude"));
        let c = AnomalyConfig {
            duration_s: Some(-1.0),
            ..AnomalyConfig::new(AnomalyKind::Jam, Onset::Seconds(1.0))
        };
        assert!(bad(c).contains("duration"));
        // Cut at the end of the run.
        let c = AnomalyConfig {
            duration_s: Some(100.0),
            ..AnomalyConfig::new(AnomalyKind::LostPeg, Onset::Seconds(19.0))
        };
        let (_, w) = inject(&r, &c).unwrap();
        assert_eq!(w.end_index, r.len());
        assert!(inject(&Run::default(), &c).is_err());
    }
}
