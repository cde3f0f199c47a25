//! Evaluation as seed 2's table: per material, RMSE of position, twist and power `Π = W·ξ`
//! (per axis and total), each also as a percentage of the recorded signal's range; plus the
//! wrench, which is what the live deviation score uses.
//!
//! Definitions (per material, pooled over its test runs and samples):
//! - per axis: `ε = sqrt(mean (v̂ − v)²)`, range = `max v − min v`, percent = `100 ε / range`;
//! - position / twist / force total: `ε = sqrt(mean ‖v̂ − v‖²)` over the three axes, range =
//!   the diagonal `sqrt(Σ range_i²)` of the recorded bounding box;
//! - power: per axis `Π_i = F_i v_i` (i = x, y, z, force and linear velocity, both in the base
//!   frame: the wrench is rotated by the pose), total `Π = F·v + T·ω`; predictions use the
//!   predicted wrench, twist and orientation. The twist row reports the linear velocity (m/s,
//!   the paper's unit); the angular part is reported separately.

use contactd_recording::Run;
use serde::{Deserialize, Serialize};

use crate::error::PriorError;
use crate::model::PriorModel;
use crate::pipeline::{Demo, preprocess_run};
use crate::rotation;

/// One signal's errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metric {
    /// Axis names.
    pub axes: Vec<String>,
    /// RMSE per axis.
    pub rmse: Vec<f64>,
    /// Recorded range per axis.
    pub range: Vec<f64>,
    /// `100 · rmse / range` per axis.
    pub percent: Vec<f64>,
    /// Total RMSE (norm of the error, or of the total power).
    pub total_rmse: f64,
    /// Range of the total.
    pub total_range: f64,
    /// `100 · total_rmse / total_range`.
    pub total_percent: f64,
}

/// One material's row of the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialEval {
    /// Material name.
    pub material: String,
    /// Test runs.
    pub runs: usize,
    /// Samples compared.
    pub samples: usize,
    /// Position (m).
    pub position: Option<Metric>,
    /// Linear twist (m/s).
    pub twist: Option<Metric>,
    /// Angular twist (rad/s).
    pub angular: Option<Metric>,
    /// Power (W).
    pub power: Option<Metric>,
    /// Force (N).
    pub force: Metric,
    /// Torque (N m).
    pub torque: Metric,
    /// Mean Mahalanobis distance of the recorded wrench under the GMR covariance.
    pub mean_deviation: f64,
}

/// The evaluation of a model on test runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Components of the model.
    pub n_components: usize,
    /// One row per material present in the test runs.
    pub materials: Vec<MaterialEval>,
}

/// Per-sample prediction of a demo (for plots and the table).
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// Time since contact (s).
    pub t: Vec<f64>,
    /// Predicted outputs per sample, in the layout's output order.
    pub outputs: Vec<Vec<f64>>,
    /// Standard deviation of each output (square root of the GMR covariance diagonal).
    pub std: Vec<Vec<f64>>,
    /// Mahalanobis distance of the recorded wrench under the GMR wrench covariance.
    pub deviation: Vec<f64>,
}

/// Predicts every sample of `demo`.
///
/// # Errors
/// Unknown material, or a GMR failure.
pub fn predict_demo(model: &PriorModel, demo: &Demo) -> Result<Prediction, PriorError> {
    let code = model
        .material_code(&demo.material)
        .ok_or_else(|| PriorError::Run {
            run: demo.name.clone(),
            problem: format!(
                "material {:?} is not in the model (it knows {:?})",
                demo.material,
                model.materials()
            ),
        })?;
    let mut reg = model.regressor()?;
    let n = reg.n_outputs();
    let w0 = model.layout().wrench();
    let mut mean = vec![0.0; n];
    let mut cov = vec![0.0; n * n];
    let mut out = Prediction {
        t: demo.t.clone(),
        outputs: Vec::with_capacity(demo.len()),
        std: Vec::with_capacity(demo.len()),
        deviation: Vec::with_capacity(demo.len()),
    };
    let dur = demo.duration_s();
    for i in 0..demo.len() {
        reg.predict(
            model.time_input(demo.t[i], dur),
            code,
            &mut mean,
            Some(&mut cov),
        )?;
        let mut c6 = [0.0; 36];
        for r in 0..6 {
            for q in 0..6 {
                c6[r * 6 + q] = cov[(w0 + r) * n + w0 + q];
            }
        }
        let mut diff = [0.0; 6];
        for k in 0..6 {
            diff[k] = demo.wrench[i][k] - mean[w0 + k];
        }
        out.deviation
            .push(crate::predict::mahalanobis6(&c6, &diff).unwrap_or(f64::NAN));
        out.std
            .push((0..n).map(|k| cov[k * n + k].max(0.0).sqrt()).collect());
        out.outputs.push(mean.clone());
    }
    Ok(out)
}

#[derive(Clone, Copy)]
enum Total {
    /// Euclidean norm of the per-axis error.
    Norm,
    /// A separate scalar series.
    Scalar,
}

struct Acc {
    axes: Vec<String>,
    sq: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    tot_sq: f64,
    tot_lo: f64,
    tot_hi: f64,
    n: usize,
    total: Total,
}

impl Acc {
    fn new(axes: &[&str], total: Total) -> Acc {
        let k = axes.len();
        Acc {
            axes: axes.iter().map(|s| s.to_string()).collect(),
            sq: vec![0.0; k],
            lo: vec![f64::INFINITY; k],
            hi: vec![f64::NEG_INFINITY; k],
            tot_sq: 0.0,
            tot_lo: f64::INFINITY,
            tot_hi: f64::NEG_INFINITY,
            n: 0,
            total,
        }
    }

    /// Adds one sample: recorded and predicted axes, and (for scalar totals) the totals.
    fn push(&mut self, rec: &[f64], pred: &[f64], tot: Option<(f64, f64)>) {
        let mut e2 = 0.0;
        for k in 0..self.sq.len() {
            let e = pred[k] - rec[k];
            self.sq[k] += e * e;
            e2 += e * e;
            self.lo[k] = self.lo[k].min(rec[k]);
            self.hi[k] = self.hi[k].max(rec[k]);
        }
        match (self.total, tot) {
            (Total::Scalar, Some((r, p))) => {
                self.tot_sq += (p - r).powi(2);
                self.tot_lo = self.tot_lo.min(r);
                self.tot_hi = self.tot_hi.max(r);
            }
            _ => self.tot_sq += e2,
        }
        self.n += 1;
    }

    fn finish(&self) -> Metric {
        let n = self.n.max(1) as f64;
        let rmse: Vec<f64> = self.sq.iter().map(|s| (s / n).sqrt()).collect();
        let range: Vec<f64> = self
            .lo
            .iter()
            .zip(&self.hi)
            .map(|(l, h)| if h >= l { h - l } else { 0.0 })
            .collect();
        let pct = |e: f64, r: f64| if r > 0.0 { 100.0 * e / r } else { f64::NAN };
        let percent = rmse.iter().zip(&range).map(|(e, r)| pct(*e, *r)).collect();
        let total_rmse = (self.tot_sq / n).sqrt();
        let total_range = match self.total {
            Total::Norm => range.iter().map(|r| r * r).sum::<f64>().sqrt(),
            Total::Scalar => {
                if self.tot_hi >= self.tot_lo {
                    self.tot_hi - self.tot_lo
                } else {
                    0.0
                }
            }
        };
        Metric {
            axes: self.axes.clone(),
            rmse,
            range,
            percent,
            total_rmse,
            total_range,
            total_percent: pct(total_rmse, total_range),
        }
    }
}

/// Power per axis (F_i v_i, base frame) and total (F·v + T·ω) from a sensor-frame wrench, the
/// frame's rotation and a base-frame twist.
pub fn power(rot: &[f64; 9], wrench: &[f64], twist: &[f64]) -> ([f64; 3], f64) {
    let f = rotation::apply(rot, &wrench[0..3]);
    let t = rotation::apply(rot, &wrench[3..6]);
    let axes = [f[0] * twist[0], f[1] * twist[1], f[2] * twist[2]];
    let total = axes.iter().sum::<f64>() + t[0] * twist[3] + t[1] * twist[4] + t[2] * twist[5];
    (axes, total)
}

/// Pre-processes `runs` with the model's pipeline and evaluates.
///
/// # Errors
/// Pre-processing errors naming the run; unknown materials.
pub fn evaluate(model: &PriorModel, runs: &[Run]) -> Result<EvalReport, PriorError> {
    let demos = runs
        .iter()
        .map(|r| preprocess_run(r, model.pipeline()))
        .collect::<Result<Vec<_>, _>>()?;
    evaluate_demos(model, &demos)
}

/// Evaluates pre-processed test demos.
///
/// # Errors
/// Unknown materials or GMR failures.
pub fn evaluate_demos(model: &PriorModel, demos: &[Demo]) -> Result<EvalReport, PriorError> {
    let layout = model.layout();
    let mut materials = Vec::new();
    for code in 0..model.materials().len() {
        let name = &model.materials()[code];
        let mine: Vec<&Demo> = demos
            .iter()
            .filter(|d| d.material.eq_ignore_ascii_case(name))
            .collect();
        if mine.is_empty() {
            continue;
        }
        let with_pose = layout.pose && mine.iter().all(|d| d.has_pose());
        let mut pos = Acc::new(&["x", "y", "z"], Total::Norm);
        let mut lin = Acc::new(&["vx", "vy", "vz"], Total::Norm);
        let mut ang = Acc::new(&["wx", "wy", "wz"], Total::Norm);
        let mut pow = Acc::new(&["x", "y", "z"], Total::Scalar);
        let mut force = Acc::new(&["fx", "fy", "fz"], Total::Norm);
        let mut torque = Acc::new(&["tx", "ty", "tz"], Total::Norm);
        let mut dev_sum = 0.0;
        let mut dev_n = 0usize;
        let w0 = layout.wrench();
        for d in &mine {
            let p = predict_demo(model, d)?;
            for i in 0..d.len() {
                let o = &p.outputs[i];
                force.push(&d.wrench[i][0..3], &o[w0..w0 + 3], None);
                torque.push(&d.wrench[i][3..6], &o[w0 + 3..w0 + 6], None);
                if p.deviation[i].is_finite() {
                    dev_sum += p.deviation[i];
                    dev_n += 1;
                }
                if with_pose && let (Some(x), Some(r), Some(xi)) = (&d.position, &d.rot, &d.twist) {
                    pos.push(&x[i], &o[0..3], None);
                    lin.push(&xi[i][0..3], &o[6..9], None);
                    ang.push(&xi[i][3..6], &o[9..12], None);
                    let rot_hat = rotation::mul(
                        model.reference_rotation(),
                        &rotation::exp(&[o[3], o[4], o[5]]),
                    );
                    let (pr, tr) = power(&r[i], &d.wrench[i], &xi[i]);
                    let (pp, tp) = power(&rot_hat, &o[w0..w0 + 6], &o[6..12]);
                    pow.push(&pr, &pp, Some((tr, tp)));
                }
            }
        }
        materials.push(MaterialEval {
            material: name.clone(),
            runs: mine.len(),
            samples: force.n,
            position: with_pose.then(|| pos.finish()),
            twist: with_pose.then(|| lin.finish()),
            angular: with_pose.then(|| ang.finish()),
            power: with_pose.then(|| pow.finish()),
            force: force.finish(),
            torque: torque.finish(),
            mean_deviation: if dev_n > 0 {
                dev_sum / dev_n as f64
            } else {
                f64::NAN
            },
        });
    }
    if materials.is_empty() {
        return Err(PriorError::Config {
            key: "test runs",
            value: format!(
                "materials {:?}",
                demos
                    .iter()
                    .map(|d| d.material.as_str())
                    .collect::<Vec<_>>()
            ),
            expected: "at least one run of a material the model knows",
        });
    }
    Ok(EvalReport {
        n_components: model.n_components(),
        materials,
    })
}

impl EvalReport {
    /// The paper's table as text.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<10} {:>5} {:>8}  {:>20}  {:>20}  {:>20}  {:>20}",
            "material",
            "runs",
            "samples",
            "eps_P m (%)",
            "eps_xi m/s (%)",
            "eps_Pi W (%)",
            "eps_F N (%)"
        );
        let cell = |m: &Option<Metric>| match m {
            Some(m) => format!("{:.4} ({:.2} %)", m.total_rmse, m.total_percent),
            None => "n/a (no pose)".into(),
        };
        for m in &self.materials {
            let _ = writeln!(
                s,
                "{:<10} {:>5} {:>8}  {:>20}  {:>20}  {:>20}  {:>20}",
                m.material,
                m.runs,
                m.samples,
                cell(&m.position),
                cell(&m.twist),
                cell(&m.power),
                cell(&Some(m.force.clone())),
            );
        }
        let _ = writeln!(s, "\nper axis (RMSE, % of range):");
        for m in &self.materials {
            let mut row = |what: &str, x: &Option<Metric>| {
                if let Some(x) = x {
                    let cells: Vec<String> = (0..x.axes.len())
                        .map(|k| format!("{} {:.4} ({:.1} %)", x.axes[k], x.rmse[k], x.percent[k]))
                        .collect();
                    let _ = writeln!(s, "  {:<10} {:<8} {}", m.material, what, cells.join("  "));
                }
            };
            row("position", &m.position);
            row("twist", &m.twist);
            row("angular", &m.angular);
            row("power", &m.power);
            row("force", &Some(m.force.clone()));
            row("torque", &Some(m.torque.clone()));
        }
        s
    }
}
