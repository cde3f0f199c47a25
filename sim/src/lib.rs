//! `contactd-sim`: a deterministic simulator of rubber peg-in-hole runs, the project's own
//! generator of labelled wrench recordings.
//!
//! # Contract
//! - [`simulate`] returns a [`contactd_recording::Run`] with `t`, `wrench` (fx fy fz tx ty tz,
//!   N / N m, the wrench the tool exerts on the flange, in the flange frame, tared on the first
//!   0.5 s), `phase` labels 1..=5 (approach, contact, sliding, chamfer, insertion — each present,
//!   in that order, never decreasing), `pose` (flange frame in the robot base, 3×4 row-major, m)
//!   and `joints` (7 LWR angles, rad; illustrative, see [`kinematics`]).
//! - Same [`SimConfig`] ⇒ bit-identical run (ChaCha8 seeded from `seed`); no clock, no global state.
//! - `rate_hz` ∈ [100, 1000]; the physics runs at a fixed fine step ≤ 0.5 ms that divides the
//!   output period, and the output is the sensor's low-passed signal decimated to `rate_hz`.
//! - `duration_s` = `None` gives the natural length (program-driven, 55–75 s); `Some(d)` with
//!   d ∈ [20, 3600] s scales the program's durations and speeds so the run lasts exactly `d`
//!   (`round(d·rate)` samples) with all five phases.
//! - Never panics; invalid configuration → [`SimError`] naming the field, value and range.
//!
//! The model (equations and parameters) is described in `docs/notes/sim.md`.

pub mod anomaly;
mod error;
pub mod kinematics;
mod material;
mod model;
pub mod params;
mod sensor;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use contactd_recording::{DEFAULT_PHASE_NAMES, Run, RunMeta};

pub use error::SimError;
pub use material::Material;

/// Crate version, recorded in every run's `source`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// Nominal physics rate (Hz); the actual fine step is the largest one ≤ 1/`PHYSICS_HZ` that
/// divides the output period.
pub const PHYSICS_HZ: f64 = 2000.0;
/// Valid output rates (Hz).
pub const RATE_RANGE: (f64, f64) = (100.0, 1000.0);
/// Valid requested durations (s).
pub const DURATION_RANGE: (f64, f64) = (20.0, 3600.0);

/// What to simulate.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub material: Material,
    pub seed: u64,
    /// Output rate, 100..=1000 Hz.
    pub rate_hz: f64,
    /// `None`: natural length; `Some(d)`: exactly `d` seconds (20..=3600).
    pub duration_s: Option<f64>,
}

impl SimConfig {
    /// Natural-length run at 100 Hz.
    pub fn new(material: Material, seed: u64) -> SimConfig {
        SimConfig {
            material,
            seed,
            rate_hz: 100.0,
            duration_s: None,
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        if !self.rate_hz.is_finite() || self.rate_hz < RATE_RANGE.0 || self.rate_hz > RATE_RANGE.1 {
            return Err(SimError::InvalidConfig {
                key: "rate_hz",
                value: self.rate_hz,
                range: "100..=1000 Hz",
            });
        }
        if let Some(d) = self.duration_s
            && (!d.is_finite() || d < DURATION_RANGE.0 || d > DURATION_RANGE.1)
        {
            return Err(SimError::InvalidConfig {
                key: "duration_s",
                value: d,
                range: "20..=3600 s",
            });
        }
        Ok(())
    }
}

/// The simulated signals before packaging (no dependency on the recording crate's types).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    pub t: Vec<f64>,
    pub wrench: Vec<[f64; 6]>,
    pub phase: Vec<u8>,
    pub pose: Vec<[f64; 12]>,
    pub joints: Vec<[f64; 7]>,
    /// Sampled parameters and event times, as strings.
    pub extra: std::collections::BTreeMap<String, String>,
}

struct Attempt {
    trace: Trace,
    /// Time the bottom-out was detected, if it was.
    bottom: Option<f64>,
}

/// The run's RNG: seeded from `seed` and the material, so the two materials' runs of one seed
/// are independent draws.
fn rng_for(cfg: &SimConfig) -> ChaCha8Rng {
    let salt = match cfg.material {
        Material::Shore30 => 0x5330_0000_0000_0030,
        Material::Shore6 => 0x5306_0000_0000_0006,
    };
    ChaCha8Rng::seed_from_u64(cfg.seed ^ salt)
}

fn run_once(cfg: &SimConfig, time_scale: f64, t_end: Option<f64>) -> Result<Attempt, SimError> {
    let mut rng = rng_for(cfg);
    let p = params::Params::sample(cfg.material, &mut rng, time_scale);
    let extra_params = p.to_extra();
    let hold = p.t_hold5;
    let n_sub = (PHYSICS_HZ / cfg.rate_hz).ceil().max(1.0) as usize;
    let dt = 1.0 / (cfg.rate_hz * n_sub as f64);
    let mut world = model::World::new(p, dt);
    // Hard cap on simulated time so a run that never bottoms out still terminates.
    let cap = t_end.map_or(400.0 * time_scale.max(1.0), |d| d * 3.0);
    let n_target = t_end.map(|d| (d * cfg.rate_hz).round() as usize);
    let mut tr = Trace::default();
    let mut i: usize = 0;
    let mut raw: Vec<[f64; 6]> = Vec::new();
    loop {
        let t = i as f64 * dt;
        let s = world.step(t, &mut rng);
        if i.is_multiple_of(n_sub) {
            let k = i / n_sub;
            if let Some(n) = n_target
                && k >= n
            {
                break;
            }
            if !s.wrench.iter().all(|x| x.is_finite()) || !s.pos.iter().all(|x| x.is_finite()) {
                return Err(SimError::NonFinite {
                    seed: cfg.seed,
                    t_s: t,
                });
            }
            tr.t.push(k as f64 / cfg.rate_hz);
            raw.push(sensor::quantise(&s.wrench));
            tr.phase.push(s.label);
            tr.pose.push(kinematics::pose_row_major(&s.pos, &s.r));
            tr.joints.push(kinematics::joints(&s.pos, &s.r));
            if n_target.is_none()
                && let Some(b) = world.bottom_time()
                && world.stage_is_hold()
                && t >= b + hold
            {
                break;
            }
        }
        if t > cap {
            if t_end.is_some() {
                // Only used to measure how long the program would take.
                break;
            }
            return Err(SimError::ProgramIncomplete {
                seed: cfg.seed,
                reason: "no bottom-out",
                t_s: t,
            });
        }
        i += 1;
    }
    // Tare on the first 0.5 s, with a quantised offset so the output stays on the sensor grid.
    let n_tare = tr.t.iter().take_while(|&&t| t < 0.5).count().max(1);
    let mut tare = [0.0; 6];
    for w in raw.iter().take(n_tare) {
        for c in 0..6 {
            tare[c] += w[c] / n_tare as f64;
        }
    }
    let tare = sensor::quantise(&tare);
    tr.wrench = raw
        .iter()
        .map(|w| {
            let mut o = [0.0; 6];
            for c in 0..6 {
                o[c] = w[c] - tare[c];
            }
            sensor::quantise(&o)
        })
        .collect();
    let ev = world.events;
    let mut extra = extra_params;
    let mut put = |k: &str, v: Option<f64>| {
        if let Some(v) = v {
            extra.insert(format!("event_{k}_s"), format!("{v:.4}"));
        }
    };
    put("contact", ev.contact);
    put("slide", ev.slide);
    put("chamfer", ev.chamfer);
    put("insert", ev.insert);
    put("bore_entry", ev.bore);
    put("bottom", ev.bottom);
    extra.insert("physics_hz".into(), format!("{}", 1.0 / dt));
    tr.extra = extra;
    Ok(Attempt {
        trace: tr,
        bottom: ev.bottom,
    })
}

fn all_phases(tr: &Trace) -> bool {
    (1..=5u8).all(|l| tr.phase.contains(&l))
}

/// Simulates a run and returns the raw trace (used by [`simulate`]; handy for the emulator).
pub fn simulate_trace(cfg: &SimConfig) -> Result<Trace, SimError> {
    cfg.validate()?;
    match cfg.duration_s {
        None => {
            let a = run_once(cfg, 1.0, None)?;
            if !all_phases(&a.trace) {
                return Err(SimError::ProgramIncomplete {
                    seed: cfg.seed,
                    reason: "a phase is missing",
                    t_s: a.trace.t.last().copied().unwrap_or(0.0),
                });
            }
            Ok(a.trace)
        }
        Some(d) => {
            // Scale the program to the requested length: planned length first, then correct
            // with the simulated bottom-out time (deterministic, a few attempts at most).
            let mut rng = rng_for(cfg);
            let planned = params::Params::sample(cfg.material, &mut rng, 1.0).planned_length();
            let mut k = d / planned;
            for _ in 0..8 {
                let a = run_once(cfg, k, Some(d))?;
                let min_hold = (0.04 * d).max(1.0);
                match a.bottom {
                    Some(b) if b + min_hold <= d && all_phases(&a.trace) => return Ok(a.trace),
                    Some(b) => k *= 0.97 * (d - min_hold) / (b + 2.0 * min_hold),
                    None => k *= 0.7,
                }
            }
            Err(SimError::ProgramIncomplete {
                seed: cfg.seed,
                reason: "cannot fit the program into duration_s",
                t_s: d,
            })
        }
    }
}

/// Simulates one labelled run.
pub fn simulate(cfg: &SimConfig) -> Result<Run, SimError> {
    let tr = simulate_trace(cfg)?;
    let meta = RunMeta {
        name: format!("sim_{}_seed{}", cfg.material, cfg.seed),
        material: Some(cfg.material.as_str().to_string()),
        rate_hz: Some(cfg.rate_hz),
        source: format!("contactd-sim v{VERSION} (seed {})", cfg.seed),
        robot: Some("KUKA LWR 4+ (simulated)".to_string()),
        phase_names: DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect(),
        extra: tr.extra,
    };
    Ok(Run {
        meta,
        t: tr.t,
        wrench: tr.wrench,
        phase: Some(tr.phase),
        pose: Some(tr.pose),
        joints: Some(tr.joints),
    })
}
