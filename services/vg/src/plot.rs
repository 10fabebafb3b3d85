//! PNG plots. The font is compiled in (DejaVu Sans), so text renders on any machine.

use std::ops::Range;
use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// The font family every plot uses.
pub const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters (once per process).
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font bytes are compiled in and known to parse; a failure here would be a
        // build defect, and plots then simply lack text.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// An error writing a plot: the path, and why. Not the user's input (a full disk, a
/// read-only folder): exit status 1.
pub fn plot_error(png: &Path, e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{}: cannot write PNG: {e}", png.display())
}

/// A PNG drawn into a temporary file beside its destination and renamed into place
/// once whole: a plot that fails part way (a full disk) leaves the old file, or none,
/// never half a picture. The temporary file goes when this is dropped uncommitted.
pub struct Staged {
    tmp: std::path::PathBuf,
    png: std::path::PathBuf,
}

impl Staged {
    /// A staging file for `png` (its name ends in `.png`: the backend picks the format
    /// by the extension).
    pub fn new(png: &Path) -> Staged {
        let dir = png
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let name = png
            .file_name()
            .map_or_else(|| "plot".into(), |n| n.to_string_lossy().into_owned());
        Staged {
            tmp: dir.join(format!(".{name}.tmp-{}.png", std::process::id())),
            png: png.to_path_buf(),
        }
    }

    /// Where to draw.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Moves the drawn picture into place.
    pub fn commit(&self) -> anyhow::Result<()> {
        std::fs::rename(&self.tmp, &self.png).map_err(|e| plot_error(&self.png, e))
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // Committed, it is gone already; otherwise it is half a picture.
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// Checks that the PNG's folder exists, so that a wrong path is one clear line before
/// any work is done.
pub fn check_png_path(png: &Path) -> anyhow::Result<()> {
    if png.is_dir() {
        return Err(crate::error::input(format!(
            "{}: is a folder; give a file name ending in .png",
            png.display()
        )));
    }
    let is_png = png
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(crate::error::input(format!(
            "{}: pictures are written as PNG only: give a file name ending in .png",
            png.display()
        )));
    }
    let dir = png
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(crate::error::input(format!(
            "{}: folder {} does not exist",
            png.display(),
            dir.display()
        )));
    }
    Ok(())
}

/// A chart of f64 against f64 on a bitmap.
pub type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A captioned chart with labelled axes and a mesh, filling `root` (cleared to white);
/// its legend goes under it ([`split_for_legend`], [`finish`]).
pub fn chart<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    png: &Path,
    title: &str,
    (x, x_desc): (Range<f64>, &str),
    (y, y_desc): (Range<f64>, &str),
) -> anyhow::Result<Chart<'a, 'b>> {
    init_fonts();
    root.fill(&WHITE).map_err(|e| plot_error(png, e))?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 22))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(x, y)
        .map_err(|e| plot_error(png, e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 14))
        .draw()
        .map_err(|e| plot_error(png, e))?;
    Ok(chart)
}

/// A legend line: the label, and the style its series is drawn in.
pub type Entry = (String, ShapeStyle);

/// Legend entries side by side in a row.
const LEGEND_COLUMNS: usize = 3;
/// Height of a legend row, pixels.
const LEGEND_ROW: u32 = 22;
/// Where the legend's first column starts: under the plotting area's left edge.
const LEGEND_LEFT: i32 = 70;

/// Splits `root` (cleared to white) into the chart's area and, under it, a strip for a
/// legend of `entries` lines: a legend drawn there never covers a curve, wherever the
/// curves run.
pub fn split_for_legend<'b>(
    root: &DrawingArea<BitMapBackend<'b>, Shift>,
    entries: usize,
    png: &Path,
) -> anyhow::Result<(
    DrawingArea<BitMapBackend<'b>, Shift>,
    DrawingArea<BitMapBackend<'b>, Shift>,
)> {
    root.fill(&WHITE).map_err(|e| plot_error(png, e))?;
    let rows = entries.div_ceil(LEGEND_COLUMNS).max(1) as u32;
    let (_, h) = root.dim_in_pixel();
    Ok(root.split_vertically(h.saturating_sub(rows * LEGEND_ROW + 8)))
}

/// Draws `entries` into the legend strip [`split_for_legend`] made and writes the PNG.
pub fn finish(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    strip: &DrawingArea<BitMapBackend<'_>, Shift>,
    entries: &[Entry],
    png: &Path,
) -> anyhow::Result<()> {
    draw_legend(strip, entries, png)?;
    root.present().map_err(|e| plot_error(png, e))?;
    Ok(())
}

fn draw_legend(
    strip: &DrawingArea<BitMapBackend<'_>, Shift>,
    entries: &[Entry],
    png: &Path,
) -> anyhow::Result<()> {
    init_fonts();
    let font = (FONT, 14).into_font().color(&BLACK);
    let (w, _) = strip.dim_in_pixel();
    let column = (w as i32 - LEGEND_LEFT) / LEGEND_COLUMNS as i32;
    for (k, (label, style)) in entries.iter().enumerate() {
        let x = LEGEND_LEFT + (k % LEGEND_COLUMNS) as i32 * column;
        let y = (k / LEGEND_COLUMNS) as i32 * LEGEND_ROW as i32 + LEGEND_ROW as i32 / 2;
        strip
            .draw(&PathElement::new(vec![(x, y), (x + 22, y)], *style))
            .map_err(|e| plot_error(png, e))?;
        strip
            .draw_text(label, &font, (x + 28, y - 8))
            .map_err(|e| plot_error(png, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_legend_goes_under_the_chart_and_covers_no_curve() {
        let (w, h) = (900u32, 540u32);
        let png = Path::new("t.png");
        let entries: Vec<Entry> = (0..4)
            .map(|k| (format!("series {k}"), BLACK.stroke_width(2)))
            .collect();
        let draw = |legend: bool| -> Vec<u8> {
            let mut buf = vec![0u8; (3 * w * h) as usize];
            {
                let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
                let (area, strip) = split_for_legend(&root, entries.len(), png).expect("split");
                let mut c =
                    chart(&area, png, "t", (0.0..1.0, "x"), (0.0..1.0, "y")).expect("chart");
                // Curves through all four corners of the plotting area, where a legend
                // inside it would sit.
                for (from, to) in [((0.0, 1.0), (1.0, 0.0)), ((0.0, 0.0), (1.0, 1.0))] {
                    c.draw_series(LineSeries::new([from, to], RED.stroke_width(3)))
                        .expect("series");
                }
                if legend {
                    finish(&root, &strip, &entries, png).expect("finish");
                } else {
                    root.present().expect("present");
                }
            }
            buf
        };
        let (with, without) = (draw(true), draw(false));
        // Two rows of three columns for four entries, under the chart.
        let chart_bytes = 3 * (w * (h - (2 * LEGEND_ROW + 8))) as usize;
        assert!(
            with[..chart_bytes] == without[..chart_bytes],
            "the legend reaches into the chart"
        );
        assert!(
            with[chart_bytes..] != without[chart_bytes..],
            "no legend drawn"
        );
    }
}
