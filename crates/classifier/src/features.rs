//! Feature pre-processing shared by training and the online path: an optional causal tare, the
//! feature map ([`FeatureSet`]) and per-channel standardisation.
//!
//! The tare subtracts the mean wrench of the first `tare_s` seconds of a run. Online, the
//! classifier cannot wait for the window to end, so during the window it subtracts the running
//! mean of the samples seen so far and then freezes it. Training applies exactly the same
//! procedure ([`Tare`] is used by both), so the features the mixtures were fitted on are the
//! features the daemon computes. With `tare_s = 0` (the default; the bundled runs are already
//! tared) it does nothing.

use crate::DIM;
use contactd_recording::Run;
use serde::{Deserialize, Serialize};

/// What the mixtures see of a (tared) wrench `[fx fy fz tx ty tz]`.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureSet {
    /// The wrench itself, as in the paper.
    #[default]
    Wrench,
    /// The six invariants of the wrench under a rotation of the tool about its z axis:
    /// `|f_xy|, fz, |t_xy|, tz, f_xy · t_xy, f_xy × t_xy`. The peg is round, so the contact
    /// physics is the same whichever way the lateral force points; which way it points depends
    /// on where the hole happens to be, which varies from run to run.
    AxisInvariant,
    /// The axis invariants with the twist torque `tz` replaced by the force magnitude `|f|`:
    /// `|f_xy|, fz, |t_xy|, |f|, f_xy · t_xy, f_xy × t_xy`. The round rubber peg cannot twist,
    /// so `tz` carries no contact physics, only sensor noise and bias drift, which differ from
    /// run to run; `|f|` is redundant with the first two but not linearly, so the mixtures do
    /// not get a degenerate channel.
    NoTwist,
    /// What a person reading the force plot sees, causally: the no-twist levels smoothed over
    /// the last 0.1 s (`|f_xy|, fz, |t_xy|`), the trend of the axial force (its 0.3 s average
    /// minus its 1.5 s average: pressing, releasing, sliding down a chamfer), and the log
    /// spread of the lateral force and the lateral torque over the last second (stick-slip
    /// while sliding, ringing in the chamfer). One sample alone says little about the phase;
    /// its recent history says much more, and the trend and spreads do not move when the
    /// sensor's offset does. State lives in [`FeatureState`].
    Context,
}

impl FeatureSet {
    /// Every set, in order of preference on equal CV scores (the paper's first).
    pub const ALL: [FeatureSet; 4] = [
        FeatureSet::Wrench,
        FeatureSet::AxisInvariant,
        FeatureSet::NoTwist,
        FeatureSet::Context,
    ];

    /// The sets `contactd train` searches by default: the paper's wrench, the best
    /// single-sample map and the causal context (the axis invariants lost to `no-twist`
    /// everywhere on the bundled runs and would only cost search time).
    pub const DEFAULT_SEARCH: [FeatureSet; 3] =
        [FeatureSet::Wrench, FeatureSet::NoTwist, FeatureSet::Context];

    /// Whether the features of a sample depend on the samples before it.
    pub fn has_state(self) -> bool {
        self == FeatureSet::Context
    }

    /// Maps a tared wrench to the features of a memoryless set in place ([`FeatureState`]
    /// maps every set, [`FeatureSet::Context`] included).
    #[inline]
    fn apply(self, x: &mut [f64; DIM]) {
        // `sqrt` of the sum rather than `hypot`: several times faster, and a wrench large
        // enough to overflow the square (1e154 N) gives +inf, which the scorer rejects.
        match self {
            FeatureSet::Wrench | FeatureSet::Context => {}
            FeatureSet::AxisInvariant | FeatureSet::NoTwist => {
                let [fx, fy, fz, tx, ty, tz] = *x;
                let fxy2 = fx * fx + fy * fy;
                let fourth = if self == FeatureSet::NoTwist {
                    (fxy2 + fz * fz).sqrt()
                } else {
                    tz
                };
                *x = [
                    fxy2.sqrt(),
                    fz,
                    (tx * tx + ty * ty).sqrt(),
                    fourth,
                    fx * tx + fy * ty,
                    fx * ty - fy * tx,
                ];
            }
        }
    }
}

impl std::fmt::Display for FeatureSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FeatureSet::Wrench => "wrench",
            FeatureSet::AxisInvariant => "axis-invariant",
            FeatureSet::NoTwist => "no-twist",
            FeatureSet::Context => "context",
        })
    }
}

impl std::str::FromStr for FeatureSet {
    type Err = String;
    fn from_str(s: &str) -> Result<FeatureSet, String> {
        match s {
            "wrench" => Ok(FeatureSet::Wrench),
            "axis-invariant" => Ok(FeatureSet::AxisInvariant),
            "no-twist" => Ok(FeatureSet::NoTwist),
            "context" => Ok(FeatureSet::Context),
            _ => Err(format!(
                "{s:?} is not a feature set (wrench, axis-invariant, no-twist, context)"
            )),
        }
    }
}

/// Time constants of [`FeatureSet::Context`] (s).
const LEVEL_TAU_S: f64 = 0.1;
const TREND_FAST_TAU_S: f64 = 0.3;
const TREND_SLOW_TAU_S: f64 = 1.5;
const SPREAD_TAU_S: f64 = 1.0;
/// Floors of the spreads (about the sensor's noise), so that a still sensor gives a finite
/// logarithm and differences below the noise do not count.
const FORCE_SPREAD_FLOOR_N: f64 = 0.05;
const TORQUE_SPREAD_FLOOR_NM: f64 = 0.002;

/// The causal state of the feature map for one run (or one daemon session): exponential
/// averages and variances for [`FeatureSet::Context`], nothing for the memoryless sets. Fixed
/// size, `Copy`: the online path copies it, steps the copy and commits it only when the
/// sample is used, as it does the tare.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureState {
    set: FeatureSet,
    /// Smoothing factors `1 - exp(-dt/τ)` of the level, trend and spread averages.
    a_level: f64,
    a_fast: f64,
    a_slow: f64,
    a_spread: f64,
    /// What the run has seen so far; [`FeatureState::reset`] clears only this.
    history: Option<History>,
}

/// The averages of [`FeatureSet::Context`], started from the run's first sample.
#[derive(Clone, Copy, Debug, PartialEq)]
struct History {
    level: [f64; 3],
    fz_fast: f64,
    fz_slow: f64,
    mean_f: [f64; 2],
    var_f: f64,
    mean_t: [f64; 2],
    var_t: f64,
}

impl FeatureState {
    /// A fresh state for `set` at `rate_hz`.
    pub fn new(set: FeatureSet, rate_hz: f64) -> FeatureState {
        let rate = if rate_hz.is_finite() && rate_hz > 0.0 {
            rate_hz
        } else {
            100.0
        };
        let a = |tau: f64| 1.0 - (-1.0 / (rate * tau)).exp();
        FeatureState {
            set,
            a_level: a(LEVEL_TAU_S),
            a_fast: a(TREND_FAST_TAU_S),
            a_slow: a(TREND_SLOW_TAU_S),
            a_spread: a(SPREAD_TAU_S),
            history: None,
        }
    }

    /// Forgets the history (a new run or controller session).
    pub fn reset(&mut self) {
        self.history = None;
    }

    /// Maps the next tared wrench of the sequence to its features, in place.
    #[inline]
    pub fn map(&mut self, x: &mut [f64; DIM]) {
        if self.set != FeatureSet::Context {
            self.set.apply(x);
            return;
        }
        let [fx, fy, fz, tx, ty, _] = *x;
        let fxy = (fx * fx + fy * fy).sqrt();
        let txy = (tx * tx + ty * ty).sqrt();
        match self.history.as_mut() {
            None => {
                self.history = Some(History {
                    level: [fxy, fz, txy],
                    fz_fast: fz,
                    fz_slow: fz,
                    mean_f: [fx, fy],
                    var_f: 0.0,
                    mean_t: [tx, ty],
                    var_t: 0.0,
                });
            }
            Some(h) => {
                for (l, v) in h.level.iter_mut().zip([fxy, fz, txy]) {
                    *l += self.a_level * (v - *l);
                }
                h.fz_fast += self.a_fast * (fz - h.fz_fast);
                h.fz_slow += self.a_slow * (fz - h.fz_slow);
                // Exponentially weighted mean and variance of the lateral vectors (West's update).
                let a = self.a_spread;
                for (mean, var, v) in [
                    (&mut h.mean_f, &mut h.var_f, [fx, fy]),
                    (&mut h.mean_t, &mut h.var_t, [tx, ty]),
                ] {
                    let d = [v[0] - mean[0], v[1] - mean[1]];
                    *mean = [mean[0] + a * d[0], mean[1] + a * d[1]];
                    *var = (1.0 - a) * (*var + a * (d[0] * d[0] + d[1] * d[1]));
                }
            }
        }
        let Some(h) = &self.history else { return };
        *x = [
            h.level[0],
            h.level[1],
            h.level[2],
            h.fz_fast - h.fz_slow,
            0.5 * (h.var_f + FORCE_SPREAD_FLOOR_N * FORCE_SPREAD_FLOOR_N).ln(),
            0.5 * (h.var_t + TORQUE_SPREAD_FLOOR_NM * TORQUE_SPREAD_FLOOR_NM).ln(),
        ];
    }
}

/// The features of one run's tared samples, in order, from a fresh state.
pub(crate) fn mapped(
    set: FeatureSet,
    rate_hz: f64,
    feats: &[(usize, [f64; DIM])],
) -> Vec<(usize, [f64; DIM])> {
    let mut st = FeatureState::new(set, rate_hz);
    feats
        .iter()
        .map(|&(i, w)| {
            let mut x = w;
            st.map(&mut x);
            (i, x)
        })
        .collect()
}

/// Scaling stored in the model: `x' = (φ(w − tare) − mean) / std` per channel, with `φ` the
/// feature map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scaling {
    /// Tare window in s (0 = no tare).
    pub tare_s: f64,
    /// The feature map (absent in files written before it existed: the wrench).
    #[serde(default)]
    pub features: FeatureSet,
    /// Per-channel mean of the training features.
    pub mean: [f64; DIM],
    /// Per-channel standard deviation of the training features (finite, > 0).
    pub std: [f64; DIM],
}

impl Scaling {
    /// The identity scaling (no tare, mean 0, std 1).
    pub fn identity() -> Scaling {
        Scaling {
            tare_s: 0.0,
            features: FeatureSet::Wrench,
            mean: [0.0; DIM],
            std: [1.0; DIM],
        }
    }

    /// Mean and standard deviation of the features `xs` (already mapped by `features`;
    /// floored at 1e-9 relative to the mean's size, and 1 for a constant channel), keeping
    /// `tare_s`.
    pub fn fit(tare_s: f64, features: FeatureSet, xs: &[[f64; DIM]]) -> Scaling {
        let n = xs.len().max(1) as f64;
        let mut mean = [0.0; DIM];
        for x in xs {
            for d in 0..DIM {
                mean[d] += x[d];
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = [0.0; DIM];
        for x in xs {
            for d in 0..DIM {
                var[d] += (x[d] - mean[d]).powi(2);
            }
        }
        let mut std = [1.0; DIM];
        for d in 0..DIM {
            let s = (var[d] / n).sqrt();
            std[d] = if s.is_finite() && s > 1e-9 * (1.0 + mean[d].abs()) {
                s
            } else {
                1.0
            };
        }
        Scaling {
            tare_s,
            features,
            mean,
            std,
        }
    }

    /// Standardises one sample's features (mapped by a [`FeatureState`]), in place.
    #[inline]
    pub fn standardize(&self, x: &mut [f64; DIM]) {
        for d in 0..DIM {
            x[d] = (x[d] - self.mean[d]) / self.std[d];
        }
    }

    /// Checks that every value is finite, `std > 0` and `tare_s ≥ 0`: `(field, problem)`.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(self.tare_s.is_finite() && self.tare_s >= 0.0) {
            return Err((
                "scaling.tare_s".into(),
                format!("{} is not a finite number ≥ 0", self.tare_s),
            ));
        }
        for d in 0..DIM {
            if !self.mean[d].is_finite() {
                return Err((
                    format!("scaling.mean[{d}]"),
                    format!("{} is not finite", self.mean[d]),
                ));
            }
            if !(self.std[d].is_finite() && self.std[d] > 0.0) {
                return Err((
                    format!("scaling.std[{d}]"),
                    format!("{} is not finite and > 0", self.std[d]),
                ));
            }
        }
        Ok(())
    }
}

/// Causal tare: the running mean over the first `window` finite samples, then frozen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tare {
    window: usize,
    count: usize,
    sum: [f64; DIM],
    offset: [f64; DIM],
}

impl Tare {
    /// A tare over `tare_s` seconds at `rate_hz` (0 → none).
    pub fn new(tare_s: f64, rate_hz: f64) -> Tare {
        let w = tare_s * rate_hz;
        let window = if w.is_finite() && w > 0.0 {
            w.round().max(1.0) as usize
        } else {
            0
        };
        Tare {
            window,
            count: 0,
            sum: [0.0; DIM],
            offset: [0.0; DIM],
        }
    }

    /// Forgets the window (a new run starts).
    pub fn reset(&mut self) {
        self.count = 0;
        self.sum = [0.0; DIM];
        self.offset = [0.0; DIM];
    }

    /// Updates with a finite sample and subtracts the current offset from it.
    #[inline]
    pub fn apply(&mut self, x: &mut [f64; DIM]) {
        if self.window == 0 {
            return;
        }
        if self.count < self.window {
            self.count += 1;
            let inv = 1.0 / self.count as f64;
            for d in 0..DIM {
                self.sum[d] += x[d];
                self.offset[d] = self.sum[d] * inv;
            }
        }
        for d in 0..DIM {
            x[d] -= self.offset[d];
        }
    }
}

/// True when all six values are finite.
#[inline]
pub fn is_finite(w: &[f64; DIM]) -> bool {
    w.iter().all(|v| v.is_finite())
}

/// Tared (not standardised) features of a run, with the index of each kept sample; samples with
/// a non-finite wrench are dropped, as the online classifier would not use them either.
pub fn tared(run: &Run, tare_s: f64, rate_hz: f64) -> Vec<(usize, [f64; DIM])> {
    let mut tare = Tare::new(tare_s, rate_hz);
    let mut out = Vec::with_capacity(run.wrench.len());
    for (i, w) in run.wrench.iter().enumerate() {
        if !is_finite(w) {
            continue;
        }
        let mut x = *w;
        tare.apply(&mut x);
        out.push((i, x));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tare_is_causal_running_mean_then_frozen() {
        let mut t = Tare::new(0.03, 100.0); // 3 samples
        let mut a = [1.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut a);
        assert_eq!(a[0], 0.0);
        let mut b = [3.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut b);
        assert_eq!(b[0], 1.0); // offset = mean(1, 3) = 2
        let mut c = [5.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut c);
        assert_eq!(c[0], 2.0); // offset = 3
        let mut d = [100.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        t.apply(&mut d);
        assert_eq!(d[0], 97.0); // frozen at 3
        assert_eq!(d[1], 0.0);
        let mut none = Tare::new(0.0, 100.0);
        let mut e = [7.0; DIM];
        none.apply(&mut e);
        assert_eq!(e, [7.0; DIM]);
    }

    #[test]
    fn scaling_standardises_and_checks() {
        let xs: Vec<[f64; DIM]> = (0..10)
            .map(|i| [i as f64, 5.0, -(i as f64), 0.0, 1.0, 2.0 * i as f64])
            .collect();
        let s = Scaling::fit(0.0, FeatureSet::Wrench, &xs);
        assert!((s.mean[0] - 4.5).abs() < 1e-12);
        assert_eq!(s.std[1], 1.0); // constant channel
        let mut x = xs[0];
        s.standardize(&mut x);
        assert!(x.iter().all(|v| v.is_finite()));
        assert!(s.check().is_ok());
        let mut bad = s.clone();
        bad.std[3] = 0.0;
        assert_eq!(bad.check().unwrap_err().0, "scaling.std[3]");
    }

    /// Rotates the lateral force and torque together by `a` about z.
    fn rotated(w: [f64; DIM], a: f64) -> [f64; DIM] {
        let (s, c) = a.sin_cos();
        [
            c * w[0] - s * w[1],
            s * w[0] + c * w[1],
            w[2],
            c * w[3] - s * w[4],
            s * w[3] + c * w[4],
            w[5],
        ]
    }

    #[test]
    fn axis_invariants_do_not_change_when_the_tool_turns_about_z() {
        let w = [1.5, -2.0, 9.0, 0.12, 0.07, -0.01];
        let mut base = w;
        FeatureSet::AxisInvariant.apply(&mut base);
        assert!((base[0] - 2.5).abs() < 1e-12); // |(1.5, -2)|
        assert_eq!(base[1], 9.0);
        assert_eq!(base[3], -0.01);
        for a in [0.3, 1.0, 2.5, -1.7] {
            let mut r = rotated(w, a);
            FeatureSet::AxisInvariant.apply(&mut r);
            for d in 0..DIM {
                assert!((r[d] - base[d]).abs() < 1e-12, "channel {d} at {a} rad");
            }
            // The wrench itself does change, so the test can tell the two apart.
            let mut raw = rotated(w, a);
            FeatureSet::Wrench.apply(&mut raw);
            assert!((raw[0] - w[0]).abs() > 1e-3);
        }
        // Mirroring the lateral plane flips the sign of the cross term only.
        let mut m = [w[0], -w[1], w[2], w[3], -w[4], w[5]];
        FeatureSet::AxisInvariant.apply(&mut m);
        assert!((m[5] + base[5]).abs() < 1e-12 && (m[4] - base[4]).abs() < 1e-12);
    }

    #[test]
    fn no_twist_ignores_tz_and_does_not_change_when_the_tool_turns_about_z() {
        let w = [1.5, -2.0, 9.0, 0.12, 0.07, -0.01];
        let mut base = w;
        FeatureSet::NoTwist.apply(&mut base);
        assert!((base[0] - 2.5).abs() < 1e-12); // |(1.5, -2)|
        assert_eq!(base[1], 9.0);
        assert!((base[3] - (2.5f64 * 2.5 + 81.0).sqrt()).abs() < 1e-12); // |f|
        // The other invariants are the axis invariants' own.
        let mut inv = w;
        FeatureSet::AxisInvariant.apply(&mut inv);
        for (d, e) in [(0, 0), (1, 1), (2, 2), (4, 4), (5, 5)] {
            assert_eq!(base[d], inv[e], "channel {d}");
        }
        // Any twist torque (noise, drift) leaves every channel as it is.
        for tz in [0.0, 0.3, -1e3, 1e-9] {
            let mut x = [w[0], w[1], w[2], w[3], w[4], tz];
            FeatureSet::NoTwist.apply(&mut x);
            assert_eq!(x, base, "tz = {tz}");
        }
        for a in [0.3, 1.0, 2.5, -1.7] {
            let mut r = rotated(w, a);
            FeatureSet::NoTwist.apply(&mut r);
            for d in 0..DIM {
                assert!((r[d] - base[d]).abs() < 1e-12, "channel {d} at {a} rad");
            }
        }
    }

    #[test]
    fn no_twist_is_finite_for_wrenches_a_sensor_can_give() {
        for w in [
            [0.0; DIM],
            [-0.0, 0.0, -0.0, 0.0, -0.0, 0.0],
            [5e-324, -5e-324, 1e-3, 0.0, 1e-300, f64::MAX],
            [1e100, -1e100, 1e100, 1e50, -1e50, 1e100],
            [0.0, 0.0, -3.0, 0.0, 0.0, 0.2],
        ] {
            let mut x = w;
            FeatureSet::NoTwist.apply(&mut x);
            assert!(x.iter().all(|v| v.is_finite()), "{w:?} -> {x:?}");
            assert!(x[0] >= 0.0 && x[2] >= 0.0, "{x:?}");
            assert!(x[3] >= x[0].max(x[1].abs()) * (1.0 - 1e-12), "{x:?}");
        }
        // Like the axis invariants, a wrench whose squares overflow (1e154 N) gives a
        // non-finite feature, which the scorer rejects.
        let mut huge = [1e200, 0.0, 0.0, 0.0, 0.0, 0.0];
        FeatureSet::NoTwist.apply(&mut huge);
        assert!(!huge[3].is_finite());
    }

    #[test]
    fn state_maps_memoryless_sets_like_apply_and_names_parse() {
        let xs: Vec<[f64; DIM]> = (0..20)
            .map(|i| {
                let a = i as f64 * 0.7;
                rotated(
                    [3.0 + (i % 3) as f64, 0.0, 1.0 + i as f64, 0.2, 0.0, 0.0],
                    a,
                )
            })
            .collect();
        for set in [
            FeatureSet::Wrench,
            FeatureSet::AxisInvariant,
            FeatureSet::NoTwist,
        ] {
            let mut st = FeatureState::new(set, 100.0);
            for x in &xs {
                let (mut a, mut b) = (*x, *x);
                st.map(&mut a);
                set.apply(&mut b);
                assert_eq!(a, b, "{set}");
            }
        }
        for f in FeatureSet::ALL {
            assert_eq!(f.to_string().parse::<FeatureSet>(), Ok(f));
        }
        assert!(
            "rotated"
                .parse::<FeatureSet>()
                .unwrap_err()
                .contains("context")
        );
        // Files written before the feature map existed are wrench models.
        let old = r#"{"tare_s":0.0,"mean":[0,0,0,0,0,0],"std":[1,1,1,1,1,1]}"#;
        let s: Scaling = serde_json::from_str(old).unwrap();
        assert_eq!(s.features, FeatureSet::Wrench);
    }

    /// A synthetic run: still, then pressing with a rising fz, then sliding with stick-slip
    /// on the lateral force.
    fn pressing_then_sliding() -> Vec<[f64; DIM]> {
        (0..600)
            .map(|i| {
                let t = i as f64 / 100.0;
                if t < 2.0 {
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                } else if t < 4.0 {
                    [0.0, 0.0, 5.0 * (t - 2.0), 0.0, 0.0, 0.0]
                } else {
                    let slip = if i % 20 < 10 { 1.0 } else { -1.0 };
                    [2.0 + slip, 0.5, 10.0, 0.02 * slip, 0.0, 0.0]
                }
            })
            .collect()
    }

    #[test]
    fn context_sees_trend_and_spread_and_ignores_offsets_in_them() {
        let run = pressing_then_sliding();
        let feats: Vec<(usize, [f64; DIM])> = run.iter().copied().enumerate().collect();
        let ctx = mapped(FeatureSet::Context, 100.0, &feats);
        // Still: no trend, spreads at their floors.
        let still = ctx[150].1;
        assert!(still[3].abs() < 1e-12);
        assert!((still[4] - FORCE_SPREAD_FLOOR_N.ln()).abs() < 1e-9);
        // Pressing: fz rising, so the fast average is ahead of the slow one.
        assert!(ctx[390].1[3] > 1.0, "{:?}", ctx[390].1);
        // Sliding with stick-slip: a lateral spread well above the floor.
        assert!(ctx[590].1[4] > 0.0, "{:?}", ctx[590].1);
        assert!((ctx[590].1[0] - 2.06).abs() < 0.5, "{:?}", ctx[590].1);
        // A constant offset moves the levels by about itself and leaves trend and spreads.
        let off = [0.3, -0.2, 0.4, 0.01, -0.01, 0.005];
        let shifted: Vec<(usize, [f64; DIM])> = run
            .iter()
            .map(|w| std::array::from_fn(|d| w[d] + off[d]))
            .enumerate()
            .collect();
        let cs = mapped(FeatureSet::Context, 100.0, &shifted);
        for (a, b) in ctx.iter().zip(&cs) {
            for d in 3..6 {
                assert!((a.1[d] - b.1[d]).abs() < 1e-9, "channel {d}: {a:?} {b:?}");
            }
            assert!((b.1[1] - a.1[1] - 0.4).abs() < 1e-9);
        }
        // Reset forgets the history; every output is finite.
        let mut st = FeatureState::new(FeatureSet::Context, 100.0);
        let mut x = run[500];
        st.map(&mut x);
        st.reset();
        assert_eq!(st, FeatureState::new(FeatureSet::Context, 100.0));
        assert!(cs.iter().all(|(_, x)| x.iter().all(|v| v.is_finite())));
    }
}
