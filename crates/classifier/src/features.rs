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
}

impl FeatureSet {
    /// Every set, in order of preference on equal CV scores (the paper's first).
    pub const ALL: [FeatureSet; 3] = [
        FeatureSet::Wrench,
        FeatureSet::AxisInvariant,
        FeatureSet::NoTwist,
    ];

    /// Maps a tared wrench to the features in place.
    #[inline]
    pub fn apply(self, x: &mut [f64; DIM]) {
        // `sqrt` of the sum rather than `hypot`: several times faster, and a wrench large
        // enough to overflow the square (1e154 N) gives +inf, which the scorer rejects.
        match self {
            FeatureSet::Wrench => {}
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
            _ => Err(format!(
                "{s:?} is not a feature set (wrench, axis-invariant, no-twist)"
            )),
        }
    }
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

    /// Mean and standard deviation of the features of the tared wrenches `xs` (floored at 1e-9
    /// relative to the mean's size, and 1 for a constant channel), keeping `tare_s`.
    pub fn fit(tare_s: f64, features: FeatureSet, xs: &[[f64; DIM]]) -> Scaling {
        let n = xs.len().max(1) as f64;
        let xs: Vec<[f64; DIM]> = xs
            .iter()
            .map(|w| {
                let mut x = *w;
                features.apply(&mut x);
                x
            })
            .collect();
        let mut mean = [0.0; DIM];
        for x in &xs {
            for d in 0..DIM {
                mean[d] += x[d];
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = [0.0; DIM];
        for x in &xs {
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

    /// Maps one tared wrench to its features and standardises them, in place.
    #[inline]
    pub fn apply(&self, x: &mut [f64; DIM]) {
        self.features.apply(x);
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
        s.apply(&mut x);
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
    fn scaling_maps_before_it_standardises_and_names_parse() {
        let xs: Vec<[f64; DIM]> = (0..20)
            .map(|i| {
                let a = i as f64 * 0.7;
                rotated(
                    [3.0 + (i % 3) as f64, 0.0, 1.0 + i as f64, 0.2, 0.0, 0.0],
                    a,
                )
            })
            .collect();
        let s = Scaling::fit(0.0, FeatureSet::AxisInvariant, &xs);
        assert_eq!(s.features, FeatureSet::AxisInvariant);
        assert!((s.mean[0] - 3.95).abs() < 1e-12, "{}", s.mean[0]); // mean of |f_xy|
        let mut x = xs[4];
        s.apply(&mut x);
        let mut y = xs[4];
        FeatureSet::AxisInvariant.apply(&mut y);
        assert!((x[0] - (y[0] - s.mean[0]) / s.std[0]).abs() < 1e-12);
        for f in FeatureSet::ALL {
            assert_eq!(f.to_string().parse::<FeatureSet>(), Ok(f));
        }
        assert!(
            "rotated"
                .parse::<FeatureSet>()
                .unwrap_err()
                .contains("wrench")
        );
        // Files written before the feature map existed are wrench models.
        let old = r#"{"tare_s":0.0,"mean":[0,0,0,0,0,0],"std":[1,1,1,1,1,1]}"#;
        let s: Scaling = serde_json::from_str(old).unwrap();
        assert_eq!(s.features, FeatureSet::Wrench);
    }
}
