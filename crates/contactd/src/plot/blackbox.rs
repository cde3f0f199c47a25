//! A flight-recorder dump (`blackbox-*.mcap`, `docs/blackbox.md`) as one timeline, time in
//! seconds from the trigger that started it: reply latency per measurement, arrival lateness,
//! the controller's state and quality as bands with gaps, rejections, other sources and lost
//! markers, and the classifier's decisions with unknown contact. The first trigger is a red
//! line in every panel, merged ones are thin ones.

use contactd_daemon::blackbox::{CycleMsg, Dump};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FONT, Figure, draw_err, padded_range, phase_line_color, render};

/// The figure of one dump.
#[derive(Debug)]
pub struct BlackboxFigure<'a> {
    /// The dump.
    pub dump: &'a Dump,
    /// Figure title.
    pub title: String,
}

const TRIGGER: RGBColor = RGBColor(214, 39, 40);

fn quality_color(q: Option<&str>) -> RGBColor {
    match q {
        Some("PERFECT") => RGBColor(44, 160, 44),
        Some("OK") => RGBColor(188, 189, 34),
        Some("BAD") => RGBColor(255, 127, 14),
        Some("UNACCEPTABLE") => RGBColor(214, 39, 40),
        _ => RGBColor(220, 220, 220),
    }
}

fn state_color(s: Option<&str>) -> RGBColor {
    match s {
        Some("CMD") => RGBColor(31, 119, 180),
        Some("MON") => RGBColor(158, 218, 229),
        _ => RGBColor(235, 235, 235),
    }
}

fn fresh(c: &CycleMsg) -> bool {
    matches!(c.outcome.as_str(), "first" | "next" | "gap" | "restart")
}

/// Plots `dump` to `out` (`.png` or `.svg`).
pub fn plot_blackbox(dump: &Dump, title: String, out: &std::path::Path) -> anyhow::Result<()> {
    if dump.cycles.is_empty() {
        anyhow::bail!("the dump holds no cycle records to plot");
    }
    render(&BlackboxFigure { dump, title }, out)
}

impl BlackboxFigure<'_> {
    fn t0(&self) -> u64 {
        self.dump
            .triggers
            .first()
            .map_or(self.dump.cycles[0].mono_ns, |t| t.mono_ns)
    }

    fn secs(&self, mono_ns: u64) -> f64 {
        (mono_ns as f64 - self.t0() as f64) * 1e-9
    }

    fn x_range(&self) -> (f64, f64) {
        let c = &self.dump.cycles;
        let a = self.secs(c[0].mono_ns);
        let b = self.secs(c[c.len() - 1].mono_ns).max(a + 1e-3);
        (a, b)
    }

    fn trigger_lines<DB: DrawingBackend>(
        &self,
        chart: &mut ChartContext<
            '_,
            DB,
            Cartesian2d<
                plotters::coord::types::RangedCoordf64,
                plotters::coord::types::RangedCoordf64,
            >,
        >,
        y: (f64, f64),
    ) -> anyhow::Result<()> {
        for (i, t) in self.dump.triggers.iter().enumerate() {
            let x = self.secs(t.mono_ns);
            let style = if i == 0 {
                TRIGGER.stroke_width(2)
            } else {
                TRIGGER.mix(0.35).stroke_width(1)
            };
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, y.0), (x, y.1)],
                    style,
                )))
                .map_err(draw_err)?;
        }
        Ok(())
    }
}

type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    x: (f64, f64),
    y: std::ops::Range<f64>,
    y_desc: &str,
    last: bool,
) -> anyhow::Result<Chart<'a, DB>> {
    let mut c = ChartBuilder::on(area)
        .margin_top(6)
        .margin_left(12)
        .margin_right(24)
        .x_label_area_size(if last { 45 } else { 22 })
        .y_label_area_size(90)
        .build_cartesian_2d(x.0..x.1, y)
        .map_err(draw_err)?;
    c.configure_mesh()
        .x_desc(if last {
            "time from the trigger (s)"
        } else {
            ""
        })
        .y_desc(y_desc)
        .x_labels(14)
        .y_labels(6)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.12))
        .draw()
        .map_err(draw_err)?;
    Ok(c)
}

impl Figure for BlackboxFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1600, 1100)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let root = root
            .margin(8, 0, 0, 0)
            .titled(&self.title, (FONT, 24).into_font().color(&BLACK))
            .map_err(draw_err)?;
        let panels = root.split_evenly((4, 1));
        let x = self.x_range();
        let d = self.dump;
        let fr: Vec<&CycleMsg> = d.cycles.iter().filter(|c| fresh(c)).collect();

        // 1. Reply latency, µs.
        let lat: Vec<(f64, f64)> = fr
            .iter()
            .filter_map(|c| {
                c.reply_latency_ns
                    .map(|n| (self.secs(c.mono_ns), n as f64 * 1e-3))
            })
            .collect();
        let hi = lat.iter().map(|p| p.1).fold(0.0, f64::max);
        let yr = padded_range(0.0, hi.max(1.0));
        let y = (yr.start, yr.end);
        let mut c = chart(&panels[0], x, yr, "reply (µs)", false)?;
        self.trigger_lines(&mut c, y)?;
        c.draw_series(
            lat.iter()
                .map(|&p| Circle::new(p, 2, RGBColor(31, 119, 180).filled())),
        )
        .map_err(draw_err)?;

        // 2. Arrival lateness, ms (receive − previous receive − period).
        let late: Vec<(f64, f64)> = fr
            .iter()
            .filter_map(|c| {
                c.lateness_ns
                    .map(|n| (self.secs(c.mono_ns), n as f64 * 1e-6))
            })
            .collect();
        let lo = late.iter().map(|p| p.1).fold(0.0, f64::min);
        let hi = late.iter().map(|p| p.1).fold(0.0, f64::max);
        let yr = padded_range(lo, hi.max(lo + 0.1));
        let y = (yr.start, yr.end);
        let mut c = chart(&panels[1], x, yr, "lateness (ms)", false)?;
        self.trigger_lines(&mut c, y)?;
        c.draw_series(
            late.iter()
                .map(|&p| Circle::new(p, 2, RGBColor(148, 103, 189).filled())),
        )
        .map_err(draw_err)?;

        // 3. Bands: quality (upper), state (lower); markers above them.
        let mut c = chart(&panels[2], x, 0.0..4.0, "state | quality | events", false)?;
        for w in fr.windows(2) {
            let (a, b) = (self.secs(w[0].mono_ns), self.secs(w[1].mono_ns));
            c.draw_series([
                Rectangle::new(
                    [(a, 1.1), (b, 1.9)],
                    quality_color(w[0].quality.as_deref()).filled(),
                ),
                Rectangle::new(
                    [(a, 0.1), (b, 0.9)],
                    state_color(w[0].state.as_deref()).filled(),
                ),
            ])
            .map_err(draw_err)?;
        }
        let events: [(&str, f64, RGBColor); 6] = [
            ("gap", 2.3, RGBColor(255, 127, 14)),
            ("rejected", 2.7, RGBColor(214, 39, 40)),
            ("other_source", 3.0, RGBColor(148, 103, 189)),
            ("duplicate", 3.3, RGBColor(127, 127, 127)),
            ("reordered", 3.3, RGBColor(127, 127, 127)),
            ("lost", 3.7, BLACK),
        ];
        for (name, yv, color) in events {
            c.draw_series(
                d.cycles
                    .iter()
                    .filter(|m| m.outcome == name)
                    .map(|m| Cross::new((self.secs(m.mono_ns), yv), 4, color.stroke_width(2))),
            )
            .map_err(draw_err)?
            .label(name)
            .legend(move |(px, py)| Cross::new((px + 8, py), 4, color.stroke_width(2)));
        }
        self.trigger_lines(&mut c, (0.0, 4.0))?;
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 13))
            .draw()
            .map_err(draw_err)?;

        // 4. Decisions (phase index), unknown contact in red.
        let n_phases = d
            .decisions
            .iter()
            .map(|m| f64::from(m.phase_index))
            .fold(0.0, f64::max)
            + 1.0;
        let yr = -0.5..n_phases.max(1.0) - 0.5;
        let mut c = chart(&panels[3], x, yr, "decision (phase)", true)?;
        self.trigger_lines(&mut c, (-0.5, n_phases - 0.5))?;
        c.draw_series(d.decisions.iter().filter(|m| m.valid).map(|m| {
            let color = if m.unknown {
                TRIGGER
            } else {
                phase_line_color(m.phase_index + 1)
            };
            Circle::new(
                (self.secs(m.mono_ns), f64::from(m.phase_index)),
                2,
                color.filled(),
            )
        }))
        .map_err(draw_err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_daemon::blackbox::{DecisionMsg, TriggerMsg};

    fn cycle(i: u64, outcome: &str) -> CycleMsg {
        CycleMsg {
            mono_ns: i * 1_000_000,
            realtime_ns: 0,
            outcome: outcome.into(),
            reject: None,
            fri_seq: i as u16,
            fri_timestamp_s: i as f64 * 1e-3,
            reply_latency_ns: Some(20_000 + i * 10),
            lateness_ns: Some((i % 7) as i64 * 1000),
            state: Some(if i < 50 { "CMD" } else { "MON" }.into()),
            quality: Some(if i < 30 { "PERFECT" } else { "OK" }.into()),
            period_s: 0.001,
            answer_rate: 1.0,
            latency_s: 0.0,
            jitter_s: 0.0,
            miss_rate: 0.0,
            miss_counter: 0,
            missing: 0,
            flags: 0,
            nvcsw: 0,
            nivcsw: 0,
            dropped_before: 0,
        }
    }

    #[test]
    fn a_dump_plots_to_png_and_svg() {
        let mut dump = Dump {
            cycles: (0..100)
                .map(|i| cycle(i, if i == 40 { "gap" } else { "next" }))
                .collect(),
            ..Dump::default()
        };
        dump.cycles.push(cycle(100, "rejected"));
        dump.decisions = (0..100)
            .map(|i| DecisionMsg {
                mono_ns: i * 1_000_000,
                seq: i,
                fri_seq: i as u16,
                valid: true,
                unknown: i > 80,
                phase_index: (i / 25) as u8,
                phase: String::new(),
                phase_filtered_index: 0,
                margin: Some(1.0),
                margin_filtered: None,
                confidence: Some(0.9),
                novelty: None,
                flags: 0,
                dropped_before: 0,
            })
            .collect();
        dump.triggers = vec![TriggerMsg {
            kind: "gap".into(),
            mono_ns: 40_000_000,
            fri_seq: 40,
            first: true,
            detail: String::new(),
        }];
        let dir = tempfile::tempdir().unwrap();
        for name in ["b.png", "b.svg"] {
            let out = dir.path().join(name);
            plot_blackbox(&dump, "t".into(), &out).unwrap();
            assert!(std::fs::metadata(&out).unwrap().len() > 1000);
        }
    }
}
