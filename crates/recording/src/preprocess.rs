//! Pre-processing from seed 2 (contact slicing, forward/backward fill, EMA, twist by numeric
//! differentiation, linear-fit outlier filter) plus the sensor tare every F/T user applies.
//!
//! Every function checks its arguments and returns [`RecordingError::Preprocess`] naming the
//! step and the bad value instead of panicking.

use std::ops::RangeInclusive;

use crate::{RecordingError, Run};

fn err(step: &'static str, problem: String) -> RecordingError {
    RecordingError::Preprocess { step, problem }
}

/// Subtracts the mean wrench of the first `seconds` of the run (samples with
/// `t < t[0] + seconds`, finite values only, per channel) and returns that bias.
pub fn tare(run: &mut Run, seconds: f64) -> Result<[f64; 6], RecordingError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(err("tare", format!("seconds = {seconds}: must be > 0")));
    }
    let Some(&t0) = run.t.first() else {
        return Err(err("tare", "the run has no samples".into()));
    };
    let mut sum = [0.0; 6];
    let mut n = [0usize; 6];
    for (t, w) in run.t.iter().zip(&run.wrench) {
        if *t >= t0 + seconds {
            break;
        }
        for k in 0..6 {
            if w[k].is_finite() {
                sum[k] += w[k];
                n[k] += 1;
            }
        }
    }
    let mut bias = [0.0; 6];
    for k in 0..6 {
        if n[k] == 0 {
            return Err(err(
                "tare",
                format!("channel {k} has no finite sample in the first {seconds} s"),
            ));
        }
        bias[k] = sum[k] / n[k] as f64;
    }
    for w in &mut run.wrench {
        for k in 0..6 {
            w[k] -= bias[k];
        }
    }
    Ok(bias)
}

/// Indices of the first and last sample whose force magnitude over `axes` (indices into the
/// wrench, `0..6`; seed 2 uses `[0, 2]` for Fx, Fz) exceeds `threshold_n`.
pub fn contact_range(
    run: &Run,
    threshold_n: f64,
    axes: &[usize],
) -> Result<Option<RangeInclusive<usize>>, RecordingError> {
    if !(threshold_n.is_finite() && threshold_n >= 0.0) {
        return Err(err(
            "slice_contact",
            format!("threshold_n = {threshold_n}: must be >= 0"),
        ));
    }
    if axes.is_empty() || axes.iter().any(|&a| a >= 6) {
        return Err(err(
            "slice_contact",
            format!("axes = {axes:?}: need at least one index in 0..6"),
        ));
    }
    let above = |w: &[f64; 6]| axes.iter().map(|&a| w[a] * w[a]).sum::<f64>().sqrt() > threshold_n;
    let first = run.wrench.iter().position(above);
    let last = run.wrench.iter().rposition(above);
    Ok(match (first, last) {
        (Some(a), Some(b)) => Some(a..=b),
        _ => None,
    })
}

/// The part of the run between the first and last sample above the threshold (inclusive), see
/// [`contact_range`]. Errors when no sample exceeds it.
pub fn slice_contact(run: &Run, threshold_n: f64, axes: &[usize]) -> Result<Run, RecordingError> {
    let Some(r) = contact_range(run, threshold_n, axes)? else {
        return Err(err(
            "slice_contact",
            format!(
                "no sample of run {:?} exceeds {threshold_n} N on axes {axes:?}",
                run.meta.name
            ),
        ));
    };
    Ok(Run {
        meta: run.meta.clone(),
        t: run.t[r.clone()].to_vec(),
        wrench: run.wrench[r.clone()].to_vec(),
        phase: run.phase.as_ref().map(|p| p[r.clone()].to_vec()),
        pose: run.pose.as_ref().map(|p| p[r.clone()].to_vec()),
        joints: run.joints.as_ref().map(|p| p[r].to_vec()),
    })
}

/// What [`fill_forward_backward`] repaired.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FillReport {
    /// Samples inserted into time gaps.
    pub inserted: usize,
    /// Non-finite wrench values replaced.
    pub values: usize,
}

impl FillReport {
    /// Inserted samples plus replaced values.
    pub fn total(&self) -> usize {
        self.inserted + self.values
    }
}

/// Makes the run gap-free: a time gap longer than 1.5 sample periods gets the missing samples
/// (at the nominal period; every field copied from the sample before the gap, i.e. a forward
/// fill), then each wrench channel's non-finite values are filled forward (last finite value)
/// and, for leading ones, backward (first finite value). The period is `1 / meta.rate_hz`, or
/// the median time step when the rate is unknown.
pub fn fill_forward_backward(run: &mut Run) -> Result<FillReport, RecordingError> {
    let mut report = FillReport::default();
    if run.is_empty() {
        return Ok(report);
    }
    let period = match run.meta.rate_hz {
        Some(r) if r.is_finite() && r > 0.0 => 1.0 / r,
        _ => {
            let mut dts: Vec<f64> = run.t.windows(2).map(|w| w[1] - w[0]).collect();
            if dts.is_empty() {
                0.0
            } else {
                dts.sort_by(f64::total_cmp);
                dts[dts.len() / 2]
            }
        }
    };
    if period > 0.0 && run.t.windows(2).any(|w| w[1] - w[0] > 1.5 * period) {
        let n = run.len();
        let mut out = Run {
            meta: run.meta.clone(),
            t: Vec::with_capacity(n),
            wrench: Vec::with_capacity(n),
            phase: run.phase.as_ref().map(|_| Vec::with_capacity(n)),
            pose: run.pose.as_ref().map(|_| Vec::with_capacity(n)),
            joints: run.joints.as_ref().map(|_| Vec::with_capacity(n)),
        };
        let push = |out: &mut Run, i: usize, t: f64| {
            out.t.push(t);
            out.wrench.push(run.wrench[i]);
            if let (Some(o), Some(s)) = (out.phase.as_mut(), run.phase.as_ref()) {
                o.push(s[i]);
            }
            if let (Some(o), Some(s)) = (out.pose.as_mut(), run.pose.as_ref()) {
                o.push(s[i]);
            }
            if let (Some(o), Some(s)) = (out.joints.as_mut(), run.joints.as_ref()) {
                o.push(s[i]);
            }
        };
        for i in 0..n {
            if i > 0 {
                let dt = run.t[i] - run.t[i - 1];
                if dt > 1.5 * period {
                    let missing = ((dt / period).round() as usize).saturating_sub(1).max(1);
                    for k in 1..=missing {
                        let t = run.t[i - 1] + k as f64 * period;
                        if t >= run.t[i] {
                            break;
                        }
                        push(&mut out, i - 1, t);
                        report.inserted += 1;
                    }
                }
            }
            push(&mut out, i, run.t[i]);
        }
        *run = out;
    }
    for k in 0..6 {
        let Some(first) = run.wrench.iter().position(|w| w[k].is_finite()) else {
            return Err(err(
                "fill_forward_backward",
                format!("wrench channel {k} has no finite value to fill from"),
            ));
        };
        let mut last = run.wrench[first][k];
        for (i, w) in run.wrench.iter_mut().enumerate() {
            if w[k].is_finite() {
                last = w[k];
            } else {
                // Before `first` this is the backward fill, after it the forward fill.
                w[k] = last;
                report.values += 1;
                debug_assert!(i != first);
            }
        }
    }
    Ok(report)
}

/// Exponential moving average of one series, as seed 2 writes it:
/// `W_t = α x_t + (1 − α) W_{t−1}`, `W_0 = x_0`, `α = 2 / (span + 1)`; `span >= 1`.
pub fn ema_series(xs: &[f64], span: f64) -> Result<Vec<f64>, RecordingError> {
    if !(span.is_finite() && span >= 1.0) {
        return Err(err("ema", format!("span = {span}: must be >= 1")));
    }
    if let Some(i) = xs.iter().position(|x| !x.is_finite()) {
        return Err(err(
            "ema",
            format!("value {i} = {} is not finite; fill the run first", xs[i]),
        ));
    }
    let alpha = 2.0 / (span + 1.0);
    let mut out = Vec::with_capacity(xs.len());
    let mut w = match xs.first() {
        Some(&x) => x,
        None => return Ok(out),
    };
    out.push(w);
    for &x in &xs[1..] {
        w = alpha * x + (1.0 - alpha) * w;
        out.push(w);
    }
    Ok(out)
}

/// [`ema_series`] applied to each of the six wrench channels of the run, in place.
pub fn ema(run: &mut Run, span: f64) -> Result<(), RecordingError> {
    let mut cols = Vec::with_capacity(6);
    for k in 0..6 {
        let xs: Vec<f64> = run.wrench.iter().map(|w| w[k]).collect();
        cols.push(ema_series(&xs, span)?);
    }
    for (i, w) in run.wrench.iter_mut().enumerate() {
        for k in 0..6 {
            w[k] = cols[k][i];
        }
    }
    Ok(())
}

/// Twist `[vx vy vz ωx ωy ωz]` from a pose sequence by numeric differentiation at `rate_hz`
/// (seed 2: `ξ(t) = ΔP(t) · f_p`, `ξ(0) = 0`). The linear part differentiates the translation;
/// the angular part is the rotation vector of `R_t R_{t−1}ᵀ` (base frame) times `f_p`.
pub fn twist_from_pose(pose: &[[f64; 12]], rate_hz: f64) -> Result<Vec<[f64; 6]>, RecordingError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(err(
            "twist_from_pose",
            format!("rate_hz = {rate_hz}: must be > 0"),
        ));
    }
    let mut out = Vec::with_capacity(pose.len());
    for (i, p) in pose.iter().enumerate() {
        if i == 0 {
            out.push([0.0; 6]);
            continue;
        }
        let q = &pose[i - 1];
        let r = |f: &[f64; 12], row: usize, col: usize| f[row * 4 + col];
        // D = R_t R_{t-1}^T, row-major.
        let mut d = [0.0; 9];
        for a in 0..3 {
            for b in 0..3 {
                d[a * 3 + b] = (0..3).map(|k| r(p, a, k) * r(q, b, k)).sum();
            }
        }
        let w = rotation_vector(&d);
        out.push([
            (p[3] - q[3]) * rate_hz,
            (p[7] - q[7]) * rate_hz,
            (p[11] - q[11]) * rate_hz,
            w[0] * rate_hz,
            w[1] * rate_hz,
            w[2] * rate_hz,
        ]);
    }
    Ok(out)
}

/// The rotation vector (axis · angle, angle in `[0, π]`) of a row-major 3×3 rotation matrix —
/// the SO(3) log map, stable near 0 and π. Shared with `contactd-prior`.
pub fn rotation_vector(r: &[f64; 9]) -> [f64; 3] {
    let vee = [r[7] - r[5], r[2] - r[6], r[3] - r[1]];
    let cos = ((r[0] + r[4] + r[8] - 1.0) / 2.0).clamp(-1.0, 1.0);
    let angle = cos.acos();
    if angle < 1e-6 {
        // sin θ ≈ θ: θ/(2 sin θ) → 1/2 (+θ²/12).
        let s = 0.5 + angle * angle / 12.0;
        return vee.map(|v| v * s);
    }
    if std::f64::consts::PI - angle < 1e-6 {
        // Near π the antisymmetric part vanishes; take the axis from the symmetric part.
        let diag = [r[0], r[4], r[8]];
        let k = (0..3)
            .max_by(|&a, &b| diag[a].total_cmp(&diag[b]))
            .unwrap_or(0);
        let mut axis = [0.0; 3];
        axis[k] = ((diag[k] + 1.0) / 2.0).max(0.0).sqrt();
        for j in 0..3 {
            if j != k && axis[k] > 0.0 {
                axis[j] = (r[k * 3 + j] + r[j * 3 + k]) / (4.0 * axis[k]);
            }
        }
        let n = axis
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt()
            .max(f64::MIN_POSITIVE);
        return axis.map(|v| v / n * angle);
    }
    let s = angle / (2.0 * angle.sin());
    vee.map(|v| v * s)
}

/// A least-squares line `y ≈ alpha + beta x`, as seed 2 fits Y and Z against X.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineFit {
    /// Intercept `ȳ − β x̄`.
    pub alpha: f64,
    /// Slope `Σ(x−x̄)(y−ȳ) / Σ(x−x̄)²`.
    pub beta: f64,
    /// Population standard deviation of the residuals.
    pub sigma: f64,
}

/// Fits a line through `(x, y)`; needs at least two points, finite values and varying `x`.
pub fn line_fit(x: &[f64], y: &[f64]) -> Result<LineFit, RecordingError> {
    if x.len() != y.len() || x.len() < 2 {
        return Err(err(
            "linear_fit_outliers",
            format!(
                "need equal lengths >= 2, got x {} and y {}",
                x.len(),
                y.len()
            ),
        ));
    }
    if let Some(i) = (0..x.len()).find(|&i| !(x[i].is_finite() && y[i].is_finite())) {
        return Err(err(
            "linear_fit_outliers",
            format!("point {i} = ({}, {}) is not finite", x[i], y[i]),
        ));
    }
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    if sxx <= 0.0 {
        return Err(err("linear_fit_outliers", "all x values are equal".into()));
    }
    let beta = sxy / sxx;
    let alpha = my - beta * mx;
    let ss: f64 = x
        .iter()
        .zip(y)
        .map(|(a, b)| (b - alpha - beta * a).powi(2))
        .sum();
    Ok(LineFit {
        alpha,
        beta,
        sigma: (ss / n).sqrt(),
    })
}

/// What to do with an outlier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutlierAction {
    /// Replace the value by the fitted one.
    Replace,
    /// Only report its index.
    Flag,
}

/// Result of [`linear_fit_outliers`].
#[derive(Clone, Debug, PartialEq)]
pub struct OutlierReport {
    /// The line fitted to all points.
    pub fit: LineFit,
    /// Indices of points farther than `k σ` from the line.
    pub outliers: Vec<usize>,
}

/// Fits `y` against `x` and flags (or replaces by the fitted value) every point whose residual
/// exceeds `k · σ`.
pub fn linear_fit_outliers(
    x: &[f64],
    y: &mut [f64],
    k: f64,
    action: OutlierAction,
) -> Result<OutlierReport, RecordingError> {
    if !(k.is_finite() && k > 0.0) {
        return Err(err("linear_fit_outliers", format!("k = {k}: must be > 0")));
    }
    let fit = line_fit(x, y)?;
    let mut outliers = Vec::new();
    for i in 0..y.len() {
        let fitted = fit.alpha + fit.beta * x[i];
        if (y[i] - fitted).abs() > k * fit.sigma {
            outliers.push(i);
            if action == OutlierAction::Replace {
                y[i] = fitted;
            }
        }
    }
    Ok(OutlierReport { fit, outliers })
}

/// Seed 2's filter on a pose track: Y and Z of the translation fitted against X.
pub fn pose_linear_fit_outliers(
    pose: &mut [[f64; 12]],
    k: f64,
    action: OutlierAction,
) -> Result<(OutlierReport, OutlierReport), RecordingError> {
    let x: Vec<f64> = pose.iter().map(|p| p[3]).collect();
    let mut y: Vec<f64> = pose.iter().map(|p| p[7]).collect();
    let mut z: Vec<f64> = pose.iter().map(|p| p[11]).collect();
    let ry = linear_fit_outliers(&x, &mut y, k, action)?;
    let rz = linear_fit_outliers(&x, &mut z, k, action)?;
    for (i, p) in pose.iter_mut().enumerate() {
        p[7] = y[i];
        p[11] = z[i];
    }
    Ok((ry, rz))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RunMeta;

    fn run_of(t: Vec<f64>, wrench: Vec<[f64; 6]>) -> Run {
        Run {
            meta: RunMeta {
                rate_hz: Some(100.0),
                phase_names: crate::DEFAULT_PHASE_NAMES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
                ..RunMeta::default()
            },
            t,
            wrench,
            ..Run::default()
        }
    }

    #[test]
    fn tare_subtracts_the_mean_of_the_window() {
        // t = 0, 0.1, 0.2, 0.3; window 0.2 s takes the first two samples: fx mean (1+3)/2 = 2.
        let mut run = run_of(
            vec![0.0, 0.1, 0.2, 0.3],
            vec![
                [1.0, 0.0, 10.0, 0.0, 0.0, 0.0],
                [3.0, 0.0, 12.0, 0.0, 0.0, 0.0],
                [10.0; 6],
                [20.0; 6],
            ],
        );
        let bias = tare(&mut run, 0.2).unwrap();
        assert_eq!(bias, [2.0, 0.0, 11.0, 0.0, 0.0, 0.0]);
        assert_eq!(run.wrench[0], [-1.0, 0.0, -1.0, 0.0, 0.0, 0.0]);
        assert_eq!(run.wrench[3], [18.0, 20.0, 9.0, 20.0, 20.0, 20.0]);
        assert!(tare(&mut run, 0.0).is_err());
        assert!(tare(&mut run_of(vec![], vec![]), 1.0).is_err());
    }

    #[test]
    fn slice_contact_keeps_first_to_last_sample_above_threshold() {
        let fx = [0.0, 0.0, 3.0, 5.0, 0.5, 4.0, 0.0, 0.0];
        let t: Vec<f64> = (0..8).map(|i| i as f64 * 0.01).collect();
        let w: Vec<[f64; 6]> = fx.iter().map(|&f| [f, 0.0, 0.0, 0.0, 0.0, 0.0]).collect();
        let mut run = run_of(t, w);
        run.phase = Some(vec![1, 1, 2, 2, 3, 3, 4, 4]);
        let s = slice_contact(&run, 2.0, &[0, 2]).unwrap();
        assert_eq!(s.t, vec![0.02, 0.03, 0.04, 0.05]);
        assert_eq!(s.phase, Some(vec![2, 2, 3, 3]));
        // Magnitude over axes: fx = 1.5, fz = 2 gives 2.5 > 2.4 though neither alone is.
        let run2 = run_of(vec![0.0], vec![[1.5, 0.0, 2.0, 0.0, 0.0, 0.0]]);
        assert_eq!(contact_range(&run2, 2.4, &[0, 2]).unwrap(), Some(0..=0));
        assert!(slice_contact(&run, 10.0, &[0]).is_err());
        assert!(contact_range(&run, 1.0, &[6]).is_err());
    }

    #[test]
    fn fill_forward_then_backward_and_time_gaps() {
        let nan = f64::NAN;
        let mut run = run_of(
            vec![0.0, 0.01, 0.02, 0.05],
            vec![
                [nan, 1.0, 0.0, 0.0, 0.0, 0.0],
                [2.0, nan, 0.0, 0.0, 0.0, 0.0],
                [3.0, 4.0, 0.0, 0.0, 0.0, 0.0],
                [5.0, nan, 0.0, 0.0, 0.0, 0.0],
            ],
        );
        run.phase = Some(vec![1, 1, 2, 3]);
        let rep = fill_forward_backward(&mut run).unwrap();
        // 0.02 -> 0.05 is 3 periods: 0.03 and 0.04 are inserted as copies of the 0.02 sample.
        assert_eq!(
            rep,
            FillReport {
                inserted: 2,
                values: 3
            }
        );
        assert_eq!(rep.total(), 5);
        assert_eq!(run.len(), 6);
        assert!((run.t[3] - 0.03).abs() < 1e-12 && (run.t[4] - 0.04).abs() < 1e-12);
        let fx: Vec<f64> = run.wrench.iter().map(|w| w[0]).collect();
        let fy: Vec<f64> = run.wrench.iter().map(|w| w[1]).collect();
        assert_eq!(fx, vec![2.0, 2.0, 3.0, 3.0, 3.0, 5.0]); // leading NaN: backward fill
        assert_eq!(fy, vec![1.0, 1.0, 4.0, 4.0, 4.0, 4.0]); // forward fill
        assert_eq!(run.phase, Some(vec![1, 1, 2, 2, 2, 3]));
        run.validate().unwrap();
        let mut dead = run_of(vec![0.0], vec![[nan; 6]]);
        assert!(fill_forward_backward(&mut dead).is_err());
    }

    #[test]
    fn ema_matches_hand_values() {
        // span 3 -> alpha 0.5: 0, 5, 7.5, 8.75.
        assert_eq!(
            ema_series(&[0.0, 10.0, 10.0, 10.0], 3.0).unwrap(),
            vec![0.0, 5.0, 7.5, 8.75]
        );
        // span 1 -> alpha 1: no smoothing.
        assert_eq!(ema_series(&[1.0, -2.0], 1.0).unwrap(), vec![1.0, -2.0]);
        // span 9 -> alpha 0.2: 10, 0.2*0 + 0.8*10 = 8.
        assert_eq!(ema_series(&[10.0, 0.0], 9.0).unwrap(), vec![10.0, 8.0]);
        assert!(ema_series(&[1.0], 0.5).is_err());
        assert!(ema_series(&[1.0, f64::NAN], 3.0).is_err());
        let mut run = run_of(vec![0.0, 0.01], vec![[0.0; 6], [10.0; 6]]);
        ema(&mut run, 3.0).unwrap();
        assert_eq!(run.wrench[1], [5.0; 6]);
    }

    #[test]
    fn twist_matches_hand_values() {
        let rz = |a: f64, x: f64| {
            [
                a.cos(),
                -a.sin(),
                0.0,
                x,
                a.sin(),
                a.cos(),
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.5,
            ]
        };
        // x: 0, 0.01, 0.03 at 100 Hz -> vx 0, 1, 2 m/s; yaw 0, 0.01, 0.02 -> wz 1 rad/s.
        let pose = [rz(0.0, 0.0), rz(0.01, 0.01), rz(0.02, 0.03)];
        let xi = twist_from_pose(&pose, 100.0).unwrap();
        assert_eq!(xi[0], [0.0; 6]);
        for (i, v) in [(1, 1.0), (2, 2.0)] {
            assert!((xi[i][0] - v).abs() < 1e-9, "{:?}", xi[i]);
            assert!((xi[i][5] - 1.0).abs() < 1e-9, "{:?}", xi[i]);
            assert!(xi[i][1].abs() < 1e-12 && xi[i][3].abs() < 1e-12 && xi[i][4].abs() < 1e-12);
        }
        // A half turn about x in one step: |w| = pi * f.
        let half = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0];
        let ident = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let xi = twist_from_pose(&[ident, half], 1.0).unwrap();
        assert!(
            (xi[1][3].abs() - std::f64::consts::PI).abs() < 1e-9,
            "{:?}",
            xi[1]
        );
        assert!(twist_from_pose(&pose, 0.0).is_err());
    }

    #[test]
    fn linear_fit_outliers_matches_hand_values() {
        // x = 0..4, y = 1 + 2x except y[2] = 50. x̄ = 2, ȳ = 14, Sxy = 20, Sxx = 10 -> β = 2,
        // α = 10; residuals -9, -9, 36, -9, -9 -> σ = sqrt(1620 / 5) = 18; k = 1.5 -> 27.
        let x = [0.0, 1.0, 2.0, 3.0, 4.0];
        let mut y = [1.0, 3.0, 50.0, 7.0, 9.0];
        let rep = linear_fit_outliers(&x, &mut y, 1.5, OutlierAction::Flag).unwrap();
        assert_eq!(
            rep.fit,
            LineFit {
                alpha: 10.0,
                beta: 2.0,
                sigma: 18.0
            }
        );
        assert_eq!(rep.outliers, vec![2]);
        assert_eq!(y[2], 50.0);
        let rep = linear_fit_outliers(&x, &mut y, 1.5, OutlierAction::Replace).unwrap();
        assert_eq!(rep.outliers, vec![2]);
        assert_eq!(y[2], 14.0);
        assert!(
            linear_fit_outliers(&[1.0, 1.0], &mut [0.0, 1.0], 1.0, OutlierAction::Flag).is_err()
        );
        assert!(linear_fit_outliers(&x, &mut y, 0.0, OutlierAction::Flag).is_err());
        let mut pose: Vec<[f64; 12]> = x
            .iter()
            .zip([1.0, 3.0, 50.0, 7.0, 9.0])
            .map(|(&x, y)| [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, y, 0.0, 0.0, 1.0, 2.0 * x])
            .collect();
        let (ry, rz) = pose_linear_fit_outliers(&mut pose, 1.5, OutlierAction::Replace).unwrap();
        assert_eq!(ry.outliers, vec![2]);
        assert!(rz.outliers.is_empty());
        assert_eq!(pose[2][7], 14.0);
    }
}
