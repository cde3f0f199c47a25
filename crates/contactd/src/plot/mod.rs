//! Plots with plotters and a bundled font, so no system fonts are needed.
//!
//! - [`ensure_font`] registers `assets/DejaVuSans.ttf` (compiled in) once, under the families
//!   `sans-serif`, `serif` and `monospace` and every style, so any text plotters draws finds a
//!   font (the bitmap backend panics without one). Call it before drawing; [`render`] does.
//! - [`render`] picks the backend by the output extension (`.png` bitmap, `.svg` vector) and hands
//!   a [`Figure`] a white drawing area; figures are written once, generic over the backend.
//! - Shared look: [`CHANNEL_COLORS`] for `fx fy fz tx ty tz`, [`phase_color`] for phase shading.
//!
//! Kinds: [`run`] (the six wrench channels of a run with phase shading), [`blackbox`] (the
//! timeline of a flight-recorder dump).

pub mod blackbox;
pub mod classifier;
pub mod prior;
pub mod run;

use std::path::Path;
use std::sync::Once;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, RGBColor, register_font};

/// DejaVu Sans (Bitstream Vera licence: redistribution allowed).
pub static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// The font family every figure uses.
pub const FONT: &str = "sans-serif";

static FONT_ONCE: Once = Once::new();

/// Registers the bundled font once per process (idempotent, thread-safe).
pub fn ensure_font() {
    FONT_ONCE.call_once(|| {
        for family in ["sans-serif", "serif", "monospace"] {
            for style in [
                FontStyle::Normal,
                FontStyle::Bold,
                FontStyle::Italic,
                FontStyle::Oblique,
            ] {
                // The bytes are a valid TrueType file checked by a test; if registration still
                // failed, drawing text would fail with an error later, not here.
                let _ = register_font(family, style, FONT_BYTES);
            }
        }
    });
}

/// Output format, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `.png` through the bitmap backend.
    Png,
    /// `.svg` through the SVG backend.
    Svg,
}

impl Format {
    /// The format of `path` by its extension (case-insensitive).
    pub fn from_path(path: &Path) -> anyhow::Result<Format> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            _ => Err(anyhow!(
                "{}: unsupported plot format (use .png or .svg)",
                path.display()
            )),
        }
    }
}

/// A figure that can draw itself on any plotters backend.
pub trait Figure {
    /// Pixel size of the whole figure.
    fn size(&self) -> (u32, u32);
    /// Draws on `root` (already filled white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>;
}

/// Renders `fig` to `out` (PNG or SVG by extension). The file is drawn to a temporary name in
/// the same folder and renamed, so a failed plot leaves no half-written image.
pub fn render<F: Figure>(fig: &F, out: &Path) -> anyhow::Result<()> {
    ensure_font();
    let format = Format::from_path(out)?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plot".into());
    // Keep the extension last: the bitmap encoder picks the image format from it.
    let tmp = out.with_file_name(format!(".tmp-{}-{name}", std::process::id()));
    let size = fig.size();
    let result = (|| {
        match format {
            Format::Png => {
                let root = BitMapBackend::new(&tmp, size).into_drawing_area();
                root.fill(&WHITE).map_err(draw_err)?;
                fig.draw(&root)?;
                root.present().map_err(draw_err)?;
            }
            Format::Svg => {
                let root = SVGBackend::new(&tmp, size).into_drawing_area();
                root.fill(&WHITE).map_err(draw_err)?;
                fig.draw(&root)?;
                root.present().map_err(draw_err)?;
            }
        }
        std::fs::rename(&tmp, out).map_err(|e| anyhow!("{}: rename: {e}", out.display()))
    })();
    if result.is_err() {
        // Best effort cleanup; the drawing error is the one to report.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Turns a plotters error (whose type depends on the backend) into an `anyhow` error.
pub fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// Colours of `fx fy fz tx ty tz` (x red, y green, z blue: the robotics convention).
pub const CHANNEL_COLORS: [RGBColor; 6] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];

/// Names of the six wrench channels with their units.
pub const CHANNEL_NAMES: [&str; 6] = ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"];

/// Pale shading colours for phase labels 1..=8 (label 0 or unknown: grey).
const PHASE_COLORS: [RGBColor; 8] = [
    RGBColor(190, 190, 190), // approach: neutral
    RGBColor(255, 187, 120), // contact
    RGBColor(174, 199, 232), // sliding
    RGBColor(152, 223, 138), // chamfer
    RGBColor(197, 176, 213), // insertion
    RGBColor(255, 152, 150),
    RGBColor(219, 219, 141),
    RGBColor(158, 218, 229),
];

/// The shading colour of phase label `label` (1-based).
pub fn phase_color(label: u8) -> RGBColor {
    usize::from(label)
        .checked_sub(1)
        .and_then(|i| PHASE_COLORS.get(i))
        .copied()
        .unwrap_or(RGBColor(220, 220, 220))
}

/// Stronger colour of phase `label` for lines and markers (same hue as [`phase_color`]).
pub fn phase_line_color(label: u8) -> RGBColor {
    let RGBColor(r, g, b) = phase_color(label);
    RGBColor(
        (f64::from(r) * 0.6) as u8,
        (f64::from(g) * 0.6) as u8,
        (f64::from(b) * 0.6) as u8,
    )
}

/// Contiguous runs of equal labels: `(label, first index, last index)`.
pub fn label_segments(labels: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out: Vec<(u8, usize, usize)> = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        match out.last_mut() {
            Some(seg) if seg.0 == l => seg.2 = i,
            _ => out.push((l, i, i)),
        }
    }
    out
}

/// A "nice" axis range around `[lo, hi]` with 5 % padding; a flat or empty range gets ±1.
pub fn padded_range(lo: f64, hi: f64) -> std::ops::Range<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi < lo {
        return -1.0..1.0;
    }
    let span = hi - lo;
    if span < 1e-12 {
        return (lo - 1.0)..(hi + 1.0);
    }
    (lo - 0.05 * span)..(hi + 0.05 * span)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_font_is_a_valid_ttf() {
        ensure_font();
        ensure_font();
        assert!(
            plotters::style::register_font("contactd-test", FontStyle::Normal, FONT_BYTES).is_ok()
        );
    }

    #[test]
    fn format_by_extension() {
        assert_eq!(Format::from_path(Path::new("a.PNG")).unwrap(), Format::Png);
        assert_eq!(Format::from_path(Path::new("a.svg")).unwrap(), Format::Svg);
        assert!(Format::from_path(Path::new("a.pdf")).is_err());
    }

    #[test]
    fn segments_and_ranges() {
        assert_eq!(
            label_segments(&[1, 1, 2, 2, 2, 1]),
            vec![(1, 0, 1), (2, 2, 4), (1, 5, 5)]
        );
        assert!(label_segments(&[]).is_empty());
        assert_eq!(padded_range(0.0, 10.0), -0.5..10.5);
        assert_eq!(padded_range(3.0, 3.0), 2.0..4.0);
        assert_eq!(padded_range(f64::NAN, 1.0), -1.0..1.0);
        assert_eq!(phase_color(0), RGBColor(220, 220, 220));
    }
}
