//! Behaviour-prior figures (seed 2's Figs. 6–10): per material, the recorded contact
//! trajectories in the XZ plane with the generated (GMR mean) one, and the recorded vs generated
//! force and torque over time since contact; in the last row the training's mean log-likelihood
//! per EM iteration and `log10 |ΔL|` (Fig. 10, from the model's stored training log).

use contactd_prior::{Demo, Prediction, PriorModel};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{CHANNEL_COLORS, CHANNEL_NAMES, FONT, Figure, draw_err, padded_range, render};

/// The prior figure.
#[derive(Debug)]
pub struct PriorFigure<'a> {
    /// The model (its materials, layout and training log).
    pub model: &'a PriorModel,
    /// Pre-processed test demos.
    pub demos: &'a [Demo],
    /// Their predictions (same order).
    pub preds: &'a [Prediction],
    /// Pixel size.
    pub size: (u32, u32),
}

/// Plots `demos` against the model's predictions to `out` (`.png` or `.svg`).
pub fn plot_prior(
    model: &PriorModel,
    demos: &[Demo],
    preds: &[Prediction],
    out: &std::path::Path,
) -> anyhow::Result<()> {
    if demos.is_empty() || demos.len() != preds.len() {
        anyhow::bail!("prior plot needs at least one test run with its prediction");
    }
    let rows = materials_present(model, demos).len() as u32 + 1;
    render(
        &PriorFigure {
            model,
            demos,
            preds,
            size: (1800, 380 * rows + 60),
        },
        out,
    )
}

fn materials_present(model: &PriorModel, demos: &[Demo]) -> Vec<String> {
    model
        .materials()
        .iter()
        .filter(|m| demos.iter().any(|d| d.material.eq_ignore_ascii_case(m)))
        .cloned()
        .collect()
}

impl Figure for PriorFigure<'_> {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let title = format!(
            "behaviour prior: GMM/GMR, M = {} (thin: recorded, thick: generated)",
            self.model.n_components()
        );
        let root = root
            .margin(10, 0, 0, 0)
            .titled(&title, (FONT, 26).into_font().color(&BLACK))
            .map_err(draw_err)?;
        let mats = materials_present(self.model, self.demos);
        let rows = root.split_evenly((mats.len() + 1, 1));
        for (row, mat) in rows.iter().zip(&mats) {
            let idx: Vec<usize> = (0..self.demos.len())
                .filter(|&i| self.demos[i].material.eq_ignore_ascii_case(mat))
                .collect();
            let cols = row.split_evenly((1, 3));
            if self.model.layout().pose {
                trajectory(&cols[0], mat, self.demos, self.preds, &idx)?;
            } else {
                cols[0]
                    .draw(&Text::new(
                        format!("{mat}: the runs have no pose"),
                        (20, 40),
                        (FONT, 18).into_font(),
                    ))
                    .map_err(draw_err)?;
            }
            let w0 = self.model.layout().wrench();
            wrench(
                &cols[1],
                mat,
                self.demos,
                self.preds,
                &idx,
                0,
                w0,
                "force (N)",
            )?;
            wrench(
                &cols[2],
                mat,
                self.demos,
                self.preds,
                &idx,
                3,
                w0,
                "torque (N m)",
            )?;
        }
        if let Some(last) = rows.last() {
            em_log(last, &self.model.log().lower_bound_history)?;
        }
        Ok(())
    }
}

fn chart_style<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> anyhow::Result<
    ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
> {
    ChartBuilder::on(area)
        .caption(caption, (FONT, 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x, y)
        .map_err(draw_err)
}

fn mesh<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    x_desc: &str,
    y_desc: &str,
) -> anyhow::Result<()> {
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(8)
        .y_labels(6)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.12))
        .draw()
        .map_err(draw_err)
}

/// Fig. 6: XZ plane, recorded thin, generated thick (of the longest run of the material).
fn trajectory<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    mat: &str,
    demos: &[Demo],
    preds: &[Prediction],
    idx: &[usize],
) -> anyhow::Result<()> {
    let (mut xl, mut xh, mut zl, mut zh) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut grow = |x: f64, z: f64| {
        if x.is_finite() && z.is_finite() {
            xl = xl.min(x);
            xh = xh.max(x);
            zl = zl.min(z);
            zh = zh.max(z);
        }
    };
    for &i in idx {
        if let Some(p) = &demos[i].position {
            p.iter().for_each(|q| grow(q[0], q[2]));
        }
        preds[i].outputs.iter().for_each(|o| grow(o[0], o[2]));
    }
    let mut chart = chart_style(
        area,
        &format!("{mat}: trajectory, XZ plane"),
        padded_range(xl, xh),
        padded_range(zl, zh),
    )?;
    mesh(&mut chart, "x (m)", "z (m)")?;
    for &i in idx {
        if let Some(p) = &demos[i].position {
            chart
                .draw_series(LineSeries::new(
                    p.iter().map(|q| (q[0], q[2])),
                    BLACK.mix(0.35).stroke_width(1),
                ))
                .map_err(draw_err)?;
        }
    }
    if let Some(&l) = idx.iter().max_by_key(|&&i| demos[i].len()) {
        chart
            .draw_series(LineSeries::new(
                preds[l].outputs.iter().map(|o| (o[0], o[2])),
                RGBColor(214, 39, 40).stroke_width(3),
            ))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Figs. 7–9: channels `first..first + 3` of the wrench over time since contact.
#[allow(clippy::too_many_arguments)]
fn wrench<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    mat: &str,
    demos: &[Demo],
    preds: &[Prediction],
    idx: &[usize],
    first: usize,
    w0: usize,
    y_desc: &str,
) -> anyhow::Result<()> {
    let (mut lo, mut hi, mut t1) = (f64::INFINITY, f64::NEG_INFINITY, 1e-3f64);
    for &i in idx {
        t1 = t1.max(demos[i].duration_s());
        for w in &demos[i].wrench {
            for v in &w[first..first + 3] {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
        }
    }
    let mut chart = chart_style(
        area,
        &format!("{mat}: {y_desc} recorded vs generated"),
        0.0..t1,
        padded_range(lo, hi),
    )?;
    mesh(&mut chart, "time since contact (s)", y_desc)?;
    for k in first..first + 3 {
        let color = CHANNEL_COLORS[k];
        for &i in idx {
            chart
                .draw_series(LineSeries::new(
                    demos[i]
                        .t
                        .iter()
                        .zip(&demos[i].wrench)
                        .map(|(&t, w)| (t, w[k])),
                    color.mix(0.35).stroke_width(1),
                ))
                .map_err(draw_err)?;
        }
        if let Some(&l) = idx.iter().max_by_key(|&&i| demos[i].len()) {
            chart
                .draw_series(LineSeries::new(
                    preds[l]
                        .t
                        .iter()
                        .zip(&preds[l].outputs)
                        .map(|(&t, o)| (t, o[w0 + k])),
                    color.stroke_width(3),
                ))
                .map_err(draw_err)?
                .label(CHANNEL_NAMES[k])
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
                });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, 14))
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

/// Fig. 10: lower bound and log10 |ΔL| per EM iteration.
fn em_log<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, h: &[f64]) -> anyhow::Result<()> {
    let cols = area.split_evenly((1, 2));
    let n = h.len().max(2) as f64;
    let (lo, hi) = h
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let mut chart = chart_style(
        &cols[0],
        "EM: mean log-likelihood per iteration",
        1.0..n,
        padded_range(lo, hi),
    )?;
    mesh(&mut chart, "iteration", "L (per sample)")?;
    chart
        .draw_series(LineSeries::new(
            h.iter().enumerate().map(|(i, &v)| ((i + 1) as f64, v)),
            BLUE.stroke_width(2),
        ))
        .map_err(draw_err)?;
    let d: Vec<(f64, f64)> = h
        .windows(2)
        .enumerate()
        .map(|(i, w)| ((i + 2) as f64, (w[1] - w[0]).abs().max(1e-16).log10()))
        .collect();
    let (dl, dh) = d
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, v)| {
            (a.min(v), b.max(v))
        });
    let mut chart = chart_style(
        &cols[1],
        "EM: log10 |ΔL| per iteration",
        1.0..n,
        padded_range(dl.min(-5.5), dh),
    )?;
    mesh(&mut chart, "iteration", "log10 |ΔL|")?;
    chart
        .draw_series(LineSeries::new(d, RED.stroke_width(2)))
        .map_err(draw_err)?;
    Ok(())
}
