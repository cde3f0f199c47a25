//! Classifier figures: CSR versus M (the paper's Fig. 7) from a training report, the per-phase
//! model outputs over a run (Fig. 5: binary output and posteriors per phase, with the ground
//! truth), a confusion heat map and a reliability diagram. PNG or SVG by the output's
//! extension.

use super::{Figure, draw_err, render};
use anyhow::anyhow;
use contactd_classifier::metrics::{Calibration, Confusion};
use contactd_classifier::train::TrainReport;
use contactd_classifier::{Covariance, FeatureSet, MixtureConfig, Model, Output, classify_run};
use contactd_recording::Run;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// CSR-versus-M figure data: per feature set and M the best CV CSR (raw, filtered) over
/// covariance and reg; the fitting time of the first full-covariance row per M.
struct CsrVsM {
    curves: BTreeMap<FeatureSet, BTreeMap<usize, (f64, f64)>>,
    time: BTreeMap<usize, f64>,
    paper: Vec<(usize, f64)>,
    selected: MixtureConfig,
}

/// CSR versus M (cross-validated, raw and filtered, one pair of curves per feature set) and
/// fitting time versus M; `paper_curve` (test CSR per M, from `contactd eval --baselines
/// --json`) is drawn too when given, as the paper's optimistic view.
///
/// # Errors
/// An empty table, or a drawing/IO failure.
pub fn csr_vs_m(
    report: &TrainReport,
    paper_curve: Option<&[(usize, f64)]>,
    out: &Path,
) -> anyhow::Result<()> {
    let mut curves: BTreeMap<FeatureSet, BTreeMap<usize, (f64, f64)>> = BTreeMap::new();
    let mut time = BTreeMap::new();
    for r in &report.table {
        // Reports from before the mean fold CSR have only the pooled one.
        let Some(c) = r.cv_csr_mean.or(r.cv_csr) else {
            continue;
        };
        let cf = r.cv_csr_filtered.unwrap_or(f64::NAN);
        let e = curves
            .entry(r.config.features)
            .or_default()
            .entry(r.config.n_components)
            .or_insert((0.0, f64::NAN));
        e.0 = e.0.max(c);
        e.1 = if e.1.is_nan() { cf } else { e.1.max(cf) };
        if r.config.covariance == Covariance::Full {
            time.entry(r.config.n_components).or_insert(r.fit_time_s);
        }
    }
    if curves.is_empty() {
        return Err(anyhow!("the training report has no scored configuration"));
    }
    render(
        &CsrVsM {
            curves,
            time,
            paper: paper_curve.map(<[_]>::to_vec).unwrap_or_default(),
            selected: report.selected,
        },
        out,
    )
}

/// Raw and filtered colours of a feature set's curves.
fn curve_colours(f: FeatureSet) -> (RGBColor, RGBColor) {
    match f {
        FeatureSet::Wrench => (BLUE, RED),
        FeatureSet::AxisInvariant => (RGBColor(0, 150, 170), RGBColor(200, 0, 170)),
        FeatureSet::NoTwist => (RGBColor(0, 140, 0), RGBColor(230, 130, 0)),
        FeatureSet::Context => (RGBColor(90, 0, 160), RGBColor(160, 100, 0)),
    }
}

impl Figure for CsrVsM {
    fn size(&self) -> (u32, u32) {
        (900, 820)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let m_max = self
            .curves
            .values()
            .flat_map(|c| c.keys().copied())
            .chain(self.paper.iter().map(|p| p.0))
            .max()
            .unwrap_or(1);
        let lo = self
            .curves
            .values()
            .flat_map(|c| c.values().flat_map(|v| [v.0, v.1]))
            .chain(self.paper.iter().map(|p| p.1))
            .filter(|v| v.is_finite())
            .fold(1.0, f64::min);
        let lo = (100.0 * lo - 2.0).max(0.0).floor();
        let t_max = self
            .time
            .values()
            .copied()
            .filter(|t| t.is_finite())
            .fold(0.0, f64::max)
            .max(1e-3)
            * 1.1;
        let xr = 0.5f64..(m_max as f64 + 0.5);
        let (top, bottom) = root.split_vertically((root.dim_in_pixel().1 as f64 * 0.62) as u32);
        let mut ch = ChartBuilder::on(&top)
            .caption("CSR versus number of components M", ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(xr.clone(), lo..100.0)
            .map_err(draw_err)?;
        ch.configure_mesh()
            .x_desc("M")
            .y_desc("CSR (%)")
            .draw()
            .map_err(draw_err)?;
        for (&features, per_m) in &self.curves {
            let (c_raw, c_filt) = curve_colours(features);
            for (filtered, colour) in [(false, c_raw), (true, c_filt)] {
                // The search scores the filter only when it selects by it.
                let pts: Vec<(f64, f64)> = per_m
                    .iter()
                    .map(|(m, v)| (*m as f64, 100.0 * if filtered { v.1 } else { v.0 }))
                    .filter(|p| p.1.is_finite())
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                let what = if filtered {
                    "filtered"
                } else {
                    "raw (training runs only)"
                };
                ch.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                    .map_err(draw_err)?
                    .label(format!("CV CSR, {what}, {features}"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                ch.draw_series(pts.iter().map(|p| Circle::new(*p, 3, colour.filled())))
                    .map_err(draw_err)?;
            }
        }
        if !self.paper.is_empty() {
            let pts: Vec<(f64, f64)> = self
                .paper
                .iter()
                .map(|(m, c)| (*m as f64, 100.0 * c))
                .collect();
            ch.draw_series(LineSeries::new(pts, BLACK.stroke_width(1)))
                .map_err(draw_err)?
                .label("test CSR, wrench (the paper's selection: optimistic)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        }
        let sel = self.selected.n_components as f64;
        ch.draw_series(std::iter::once(PathElement::new(
            vec![(sel, lo), (sel, 100.0)],
            GREEN.stroke_width(1),
        )))
        .map_err(draw_err)?
        .label(format!("selected: {}", self.selected))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
        ch.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(draw_err)?;
        let mut ct = ChartBuilder::on(&bottom)
            .caption(
                "fitting time, full covariance (all folds and phases, CPU s)",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(xr, 0.0..t_max)
            .map_err(draw_err)?;
        ct.configure_mesh()
            .x_desc("M")
            .y_desc("s")
            .draw()
            .map_err(draw_err)?;
        let pts: Vec<(f64, f64)> = self
            .time
            .iter()
            .filter(|(_, t)| t.is_finite())
            .map(|(m, t)| (*m as f64, *t))
            .collect();
        ct.draw_series(LineSeries::new(pts.clone(), BLACK.stroke_width(2)))
            .map_err(draw_err)?;
        ct.draw_series(pts.iter().map(|p| Circle::new(*p, 3, BLACK.filled())))
            .map_err(draw_err)?;
        Ok(())
    }
}

struct ModelOutputs<'a> {
    phases: Vec<String>,
    run: &'a Run,
    outs: Vec<Output>,
}

/// Per-phase model outputs over a run (the paper's Fig. 5): for each phase, the ground truth
/// (grey band), the binary raw output (black), the per-sample posterior (blue) and the filtered
/// posterior (red).
///
/// # Errors
/// A drawing/IO failure.
pub fn model_outputs(model: &Model, run: &Run, out: &Path) -> anyhow::Result<()> {
    render(
        &ModelOutputs {
            phases: model.phases().to_vec(),
            run,
            outs: classify_run(model, run),
        },
        out,
    )
}

impl Figure for ModelOutputs<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 170 * self.phases.len() as u32 + 60)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let run = self.run;
        let n = self.phases.len();
        let labels: Vec<u8> = run.phase.clone().unwrap_or_else(|| vec![0; run.len()]);
        let t0 = run.t.first().copied().unwrap_or(0.0);
        let t1 = run.t.last().copied().unwrap_or(1.0).max(t0 + 1e-3);
        // Draw at most ~4000 points per series; the classification itself used every sample.
        let stride = (run.len() / 4000).max(1);
        let (title, rest) = root.split_vertically(40);
        title
            .titled(
                &format!(
                    "model outputs over {} (grey: truth, black: raw output, blue: posterior, red: filtered posterior)",
                    run.meta.name
                ),
                ("sans-serif", 17),
            )
            .map_err(draw_err)?;
        let panels = rest.split_evenly((n, 1));
        for (k, panel) in panels.iter().enumerate() {
            let last = k + 1 == n;
            let mut ch = ChartBuilder::on(panel)
                .margin(6)
                .x_label_area_size(if last { 35 } else { 12 })
                .y_label_area_size(90)
                .build_cartesian_2d(t0..t1, -0.05f64..1.1)
                .map_err(draw_err)?;
            ch.configure_mesh()
                .disable_mesh()
                .y_labels(3)
                .y_desc(format!("{} {}", k + 1, self.phases[k]))
                .x_desc(if last { "t (s)" } else { "" })
                .draw()
                .map_err(draw_err)?;
            let idx = || (0..run.len()).step_by(stride);
            let truth = idx().map(|i| {
                let v = if labels[i] as usize == k + 1 {
                    1.0
                } else {
                    0.0
                };
                (run.t[i], v)
            });
            ch.draw_series(AreaSeries::new(
                truth,
                0.0,
                RGBColor(200, 200, 200).mix(0.8),
            ))
            .map_err(draw_err)?;
            let bin = idx().map(|i| {
                let o = &self.outs[i];
                let v = if o.valid && o.decision as usize == k {
                    1.0
                } else {
                    0.0
                };
                (run.t[i], v)
            });
            ch.draw_series(LineSeries::new(bin, BLACK.stroke_width(1)))
                .map_err(draw_err)?;
            let post = idx().map(|i| (run.t[i], self.outs[i].posterior[k]));
            ch.draw_series(LineSeries::new(post, BLUE.mix(0.6)))
                .map_err(draw_err)?;
            let postf = idx().map(|i| (run.t[i], self.outs[i].posterior_filtered[k]));
            ch.draw_series(LineSeries::new(postf, RED.stroke_width(2)))
                .map_err(draw_err)?;
        }
        Ok(())
    }
}

struct ConfusionMap<'a> {
    conf: &'a Confusion,
    title: &'a str,
}

/// A confusion heat map (rows truth, columns decision), cells coloured by the row fraction and
/// labelled with percent and count.
///
/// # Errors
/// An empty matrix, or a drawing/IO failure.
pub fn confusion_heatmap(conf: &Confusion, title: &str, out: &Path) -> anyhow::Result<()> {
    if conf.n() == 0 {
        return Err(anyhow!("empty confusion matrix"));
    }
    render(&ConfusionMap { conf, title }, out)
}

impl Figure for ConfusionMap<'_> {
    fn size(&self) -> (u32, u32) {
        (780, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let conf = self.conf;
        let n = conf.n();
        let names = conf.phases.clone();
        let names2 = conf.phases.clone();
        let mut ch = ChartBuilder::on(root)
            .caption(self.title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(100)
            .build_cartesian_2d(0f64..n as f64, 0f64..n as f64)
            .map_err(draw_err)?;
        ch.configure_mesh()
            .disable_mesh()
            .x_labels(n * 2 + 1)
            .y_labels(n * 2 + 1)
            .x_label_formatter(&move |v| label_at(&names, *v, false))
            .y_label_formatter(&move |v| label_at(&names2, *v, true))
            .x_desc("decided phase")
            .y_desc("true phase")
            .draw()
            .map_err(draw_err)?;
        for t in 0..n {
            let row: u64 = conf.counts[t].iter().sum::<u64>() + conf.invalid[t];
            for d in 0..n {
                let c = conf.counts[t][d];
                let frac = if row > 0 { c as f64 / row as f64 } else { 0.0 };
                let y = (n - 1 - t) as f64;
                let shade = (255.0 * (1.0 - frac)) as u8;
                ch.draw_series(std::iter::once(Rectangle::new(
                    [(d as f64, y), (d as f64 + 1.0, y + 1.0)],
                    RGBColor(shade, shade, 255).filled(),
                )))
                .map_err(draw_err)?;
                let colour = if frac > 0.5 { WHITE } else { BLACK };
                ch.draw_series(std::iter::once(Text::new(
                    format!("{:.1}% ({c})", 100.0 * frac),
                    (d as f64 + 0.1, y + 0.55),
                    ("sans-serif", 14).into_font().color(&colour),
                )))
                .map_err(draw_err)?;
            }
        }
        Ok(())
    }
}

/// Axis label at a cell centre (`k + 0.5`); rows are drawn top-down.
fn label_at(names: &[String], v: f64, rows: bool) -> String {
    let n = names.len();
    let k = (v - 0.5).round();
    if (v - 0.5 - k).abs() > 1e-6 || k < 0.0 || k as usize >= n {
        return String::new();
    }
    let idx = if rows { n - 1 - k as usize } else { k as usize };
    names[idx].clone()
}

/// A reliability diagram: per confidence bin, the accuracy of the decisions, raw and filtered.
struct Reliability<'a> {
    raw: &'a Calibration,
    filtered: &'a Calibration,
    title: &'a str,
}

/// Reliability diagram of raw and filtered posteriors (bins from `contactd eval`), with the
/// diagonal a calibrated classifier lies on; the marker area shows how many samples a bin
/// holds.
///
/// # Errors
/// No samples, or a drawing/IO failure.
pub fn reliability(
    raw: &Calibration,
    filtered: &Calibration,
    title: &str,
    out: &Path,
) -> anyhow::Result<()> {
    if raw.reliability().is_empty() && filtered.reliability().is_empty() {
        return Err(anyhow!("no calibration samples in the eval report"));
    }
    render(
        &Reliability {
            raw,
            filtered,
            title,
        },
        out,
    )
}

impl Figure for Reliability<'_> {
    fn size(&self) -> (u32, u32) {
        (760, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let mut ch = ChartBuilder::on(root)
            .caption(self.title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..1.0, 0f64..1.0)
            .map_err(draw_err)?;
        ch.configure_mesh()
            .x_desc("probability given to the decided phase")
            .y_desc("fraction of those decisions that were right")
            .draw()
            .map_err(draw_err)?;
        ch.draw_series(LineSeries::new(
            vec![(0.0, 0.0), (1.0, 1.0)],
            BLACK.mix(0.4).stroke_width(1),
        ))
        .map_err(draw_err)?
        .label("calibrated")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
        for (cal, colour, name) in [
            (self.raw, BLUE, "raw posterior"),
            (self.filtered, RED, "filtered posterior"),
        ] {
            let bins = cal.reliability();
            let total: u64 = bins.iter().map(|b| b.2).sum::<u64>().max(1);
            let pts: Vec<(f64, f64)> = bins.iter().map(|b| (b.0, b.1)).collect();
            ch.draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(draw_err)?
                .label(format!("{name} (ECE {:.3})", cal.ece()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            ch.draw_series(bins.iter().map(|b| {
                let r = 3.0 + 12.0 * (b.2 as f64 / total as f64).sqrt();
                Circle::new((b.0, b.1), r as i32, colour.mix(0.5).filled())
            }))
            .map_err(draw_err)?;
        }
        ch.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err)?;
        Ok(())
    }
}
