//! Figures of the loop's latency (`vg trace --png`, `latency.png` of `vg run`).

use std::path::Path;

use plotters::prelude::*;
use vg_deploy::latency::LatencyLog;

use crate::plot::{chart, finish, plot_error, split_for_legend};

/// Draws a histogram of each stage's latency and of the end-to-end latency, one
/// panel each.
pub fn draw_histograms(log: &LatencyLog, png: &Path, title: &str) -> anyhow::Result<()> {
    let series = log.series();
    crate::plot::init_fonts();
    let out = crate::plot::Staged::new(png);
    let root =
        BitMapBackend::new(out.path(), (900, 220 * series.len() as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(png, e))?;
    let (head, body) = root.split_vertically(40);
    head.draw_text(
        title,
        &(crate::plot::FONT, 22).into_font().color(&BLACK),
        (14, 8),
    )
    .map_err(|e| plot_error(png, e))?;
    for (panel, (name, v)) in body.split_evenly((series.len(), 1)).iter().zip(&series) {
        let top = v.quantile(0.99).max(1.0) * 1.5;
        let bins = 60usize;
        let mut counts = vec![0u64; bins];
        for (x, n) in v.counts() {
            let b = ((x / top) * bins as f64) as usize;
            counts[b.min(bins - 1)] += n;
        }
        let peak = counts.iter().copied().max().unwrap_or(1).max(1);
        let mut c = ChartBuilder::on(panel)
            .caption(
                format!(
                    "{name}: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                    v.quantile(0.5),
                    v.quantile(0.99),
                    v.max_us()
                ),
                (crate::plot::FONT, 15),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..top, 0.0..peak as f64 * 1.1)
            .map_err(|e| plot_error(png, e))?;
        c.configure_mesh()
            .x_desc("µs (the last bin holds everything beyond)")
            .y_desc("frames")
            .label_style((crate::plot::FONT, 12))
            .draw()
            .map_err(|e| plot_error(png, e))?;
        let w = top / bins as f64;
        c.draw_series(counts.iter().enumerate().map(|(i, &n)| {
            Rectangle::new(
                [(i as f64 * w, 0.0), ((i + 1) as f64 * w, n as f64)],
                BLUE.mix(0.6).filled(),
            )
        }))
        .map_err(|e| plot_error(png, e))?;
    }
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

/// Draws the distribution of each stage's latency and the end-to-end latency as
/// cumulative curves.
pub fn draw_cdf(log: &LatencyLog, png: &Path, title: &str) -> anyhow::Result<()> {
    let series = log.series();
    let top = series
        .iter()
        .map(|(_, v)| v.quantile(0.99))
        .fold(1.0f64, f64::max)
        * 1.3;
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), (900, 600)).into_drawing_area();
    let (area, strip) = split_for_legend(&root, series.len(), png)?;
    let mut c = chart(
        &area,
        png,
        title,
        (0.0..top, "latency, µs"),
        (0.0..1.0, "fraction of frames at or below"),
    )?;
    let mut legend = Vec::new();
    for (i, (name, v)) in series.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let n = v.len().max(1) as f64;
        let mut below = 0u64;
        let points: Vec<(f64, f64)> = v
            .counts()
            .into_iter()
            .map(|(x, c)| {
                below += c;
                (x.min(top), below as f64 / n)
            })
            .collect();
        c.draw_series(LineSeries::new(points, colour.stroke_width(2)))
            .map_err(|e| plot_error(png, e))?;
        legend.push((
            format!("{name}: p50 {:.0} µs", v.quantile(0.5)),
            colour.stroke_width(2),
        ));
    }
    finish(&root, &strip, &legend, png)?;
    out.commit()
}
