//! A run over time: forces (N) and torques (N m) in two panels sharing the time axis, the
//! ground-truth phases shaded behind them and named in a legend.

use contactd_recording::Run;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{
    CHANNEL_COLORS, CHANNEL_NAMES, FONT, Figure, draw_err, label_segments, padded_range,
    phase_color, render,
};

/// The six wrench channels of a run with phase shading.
#[derive(Debug)]
pub struct RunFigure<'a> {
    /// The run.
    pub run: &'a Run,
    /// Figure title.
    pub title: String,
    /// Pixel size.
    pub size: (u32, u32),
}

impl<'a> RunFigure<'a> {
    /// A 1600 x 900 figure titled by the run's name and material.
    pub fn new(run: &'a Run, title: Option<String>) -> Self {
        let title = title.unwrap_or_else(|| default_title(run));
        RunFigure {
            run,
            title,
            size: (1600, 900),
        }
    }
}

/// `name (material, N samples at R Hz)`.
pub fn default_title(run: &Run) -> String {
    let mut parts = Vec::new();
    if let Some(m) = &run.meta.material {
        parts.push(m.clone());
    }
    match run.meta.rate_hz {
        Some(r) => parts.push(format!("{} samples at {r} Hz", run.len())),
        None => parts.push(format!("{} samples", run.len())),
    }
    let name = if run.meta.name.is_empty() {
        "run"
    } else {
        &run.meta.name
    };
    format!("{name} ({})", parts.join(", "))
}

/// Plots `run` to `out` (`.png` or `.svg`).
pub fn plot_run(run: &Run, title: Option<String>, out: &std::path::Path) -> anyhow::Result<()> {
    if run.is_empty() {
        anyhow::bail!("run {:?} has no samples to plot", run.meta.name);
    }
    render(&RunFigure::new(run, title), out)
}

impl Figure for RunFigure<'_> {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let root = root
            .margin(10, 0, 0, 0)
            .titled(&self.title, (FONT, 28).into_font().color(&BLACK))
            .map_err(draw_err)?;
        let h = root.dim_in_pixel().1;
        let (top, bottom) = root.split_vertically(h / 2);
        panel(&top, self.run, 0, "force (N)", None, true)?;
        panel(
            &bottom,
            self.run,
            3,
            "torque (N m)",
            Some("time (s)"),
            false,
        )?;
        Ok(())
    }
}

/// One panel: channels `first..first + 3` over time, phases shaded behind.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    run: &Run,
    first: usize,
    y_desc: &str,
    x_desc: Option<&str>,
    phase_legend: bool,
) -> anyhow::Result<()> {
    let t0 = run.t[0];
    let t1 = run.t[run.len() - 1].max(t0 + 1e-3);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for w in &run.wrench {
        for v in &w[first..first + 3] {
            if v.is_finite() {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
        }
    }
    let yr = padded_range(lo, hi);
    let (y0, y1) = (yr.start, yr.end);
    let mut chart = ChartBuilder::on(area)
        .margin_top(8)
        .margin_left(12)
        .margin_right(24)
        .margin_bottom(4)
        .x_label_area_size(if x_desc.is_some() { 50 } else { 28 })
        .y_label_area_size(80)
        .build_cartesian_2d(t0..t1, yr)
        .map_err(draw_err)?;

    // Shading first, so grid lines and curves are drawn over it.
    if let Some(labels) = &run.phase {
        let segments = label_segments(labels);
        let mut present: Vec<u8> = segments.iter().map(|s| s.0).collect();
        present.sort_unstable();
        present.dedup();
        for label in present {
            let color = phase_color(label);
            let rects = segments.iter().filter(|s| s.0 == label).map(|s| {
                // A segment reaches to the next sample's time, so adjacent shades touch.
                let end = run.t.get(s.2 + 1).copied().unwrap_or(t1);
                Rectangle::new([(run.t[s.1], y0), (end, y1)], color.mix(0.45).filled())
            });
            let series = chart.draw_series(rects).map_err(draw_err)?;
            if phase_legend {
                let name = run
                    .phase_name(label)
                    .map_or_else(|| format!("phase {label}"), |n| format!("{label} {n}"));
                series.label(name).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 16, y + 6)], color.mix(0.8).filled())
                });
            }
        }
    }

    chart
        .configure_mesh()
        .x_desc(x_desc.unwrap_or(""))
        .y_desc(y_desc)
        .x_labels(14)
        .y_labels(8)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.12))
        .draw()
        .map_err(draw_err)?;

    for k in first..first + 3 {
        let color = CHANNEL_COLORS[k];
        let pts = run
            .t
            .iter()
            .zip(&run.wrench)
            .filter(|(_, w)| w[k].is_finite())
            .map(|(&t, w)| (t, w[k]));
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(1)))
            .map_err(draw_err)?
            .label(CHANNEL_NAMES[k])
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_recording::{DEFAULT_PHASE_NAMES, RunMeta};

    fn run(n: usize) -> Run {
        Run {
            meta: RunMeta {
                name: "t".into(),
                phase_names: DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect(),
                ..RunMeta::default()
            },
            t: (0..n).map(|i| i as f64 / 100.0).collect(),
            wrench: (0..n).map(|i| [(i as f64 * 0.1).sin(); 6]).collect(),
            phase: Some((0..n).map(|i| (i * 5 / n) as u8 + 1).collect()),
            pose: None,
            joints: None,
        }
    }

    #[test]
    fn png_and_svg_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("r.png");
        let svg = dir.path().join("r.svg");
        let mut r = run(500);
        r.wrench[10][1] = f64::NAN;
        plot_run(&r, None, &png).unwrap();
        plot_run(&r, Some("custom".into()), &svg).unwrap();
        let png_bytes = std::fs::read(&png).unwrap();
        assert_eq!(&png_bytes[1..4], b"PNG");
        let svg_text = std::fs::read_to_string(&svg).unwrap();
        assert!(svg_text.contains("custom") && svg_text.contains("sliding"));
        // Only the two outputs: no temporary file left over.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
        assert!(plot_run(&run(0), None, &png).is_err());
        assert!(plot_run(&r, None, &dir.path().join("r.pdf")).is_err());
    }

    #[test]
    fn default_title_names_material_and_rate() {
        let mut r = run(10);
        r.meta.material = Some("shore6".into());
        r.meta.rate_hz = Some(100.0);
        assert_eq!(default_title(&r), "t (shore6, 10 samples at 100 Hz)");
    }
}
