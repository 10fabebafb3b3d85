//! The figures of the paper's evaluations: Fig. 2 (the classifier's view distances) and
//! Fig. 4 (homing's homeward component against distance).

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use crate::plot::{chart, finish, plot_error, split_for_legend};

/// Fig. 2: the distributions of aligned view distance for close and far test pairs,
/// with the threshold.
pub fn draw_classifier(
    png: &Path,
    test: &[(f64, bool)],
    threshold: f64,
    title: &str,
) -> Result<()> {
    let max = test.iter().map(|t| t.0).fold(0.0, f64::max).max(1e-6);
    let bins = 40;
    let w = max / bins as f64;
    let mut hist = [vec![0usize; bins], vec![0usize; bins]];
    for &(d, close) in test {
        let b = ((d / w) as usize).min(bins - 1);
        hist[usize::from(!close)][b] += 1;
    }
    let top = hist.iter().flatten().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), (900, 540)).into_drawing_area();
    let (area, strip) = split_for_legend(&root, 3, png)?;
    let mut chart = chart(
        &area,
        png,
        title,
        (0.0..max, "view distance after rotation"),
        (0.0..top, "pairs"),
    )?;
    let mut legend = Vec::new();
    for (k, (name, colour)) in [("close", BLUE), ("far", RED)].into_iter().enumerate() {
        let pts: Vec<(f64, f64)> = hist[k]
            .iter()
            .enumerate()
            .map(|(i, &c)| ((i as f64 + 0.5) * w, c as f64))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
            .map_err(|e| plot_error(png, e))?;
        legend.push((name.to_owned(), colour.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            [(threshold, 0.0), (threshold, top)],
            BLACK.stroke_width(1),
        ))
        .map_err(|e| plot_error(png, e))?;
    legend.push((format!("threshold {threshold:.3}"), BLACK.stroke_width(1)));
    finish(&root, &strip, &legend, png)?;
    out.commit()
}

/// Fig. 4: homeward component against distance, one curve per method, with the 0.5 line
/// that defines the catchment radius.
pub fn draw_homing(
    png: &Path,
    results: &[vg_eval::homing::MethodResult],
    title: &str,
) -> Result<()> {
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), (900, 600)).into_drawing_area();
    let (area, strip) = split_for_legend(&root, results.len(), png)?;
    let max_d = results
        .iter()
        .flat_map(|r| {
            r.bins
                .iter()
                .filter(|b| b.count >= vg_eval::homing::MIN_BIN_COUNT)
                .map(|b| b.distance)
        })
        .fold(0.1, f64::max)
        .min(1.0);
    let mut chart = chart(
        &area,
        png,
        title,
        (0.0..max_d, "distance / arena diagonal"),
        (-0.4..1.0, "homeward component"),
    )?;
    chart
        .draw_series(LineSeries::new([(0.0, 0.5), (max_d, 0.5)], BLACK.mix(0.4)))
        .map_err(|e| plot_error(png, e))?;
    let colours = [RED, BLUE, GREEN, MAGENTA];
    let mut legend = Vec::new();
    for (r, colour) in results.iter().zip(colours.iter().cycle()) {
        let pts: Vec<(f64, f64)> = r
            .bins
            .iter()
            .filter(|b| b.count >= vg_eval::homing::MIN_BIN_COUNT)
            .map(|b| (b.distance, b.homeward))
            .collect();
        let c = *colour;
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| plot_error(png, e))?;
        legend.push((
            format!("{} (catchment {:.3})", r.method, r.catchment_radius),
            c.stroke_width(2),
        ));
    }
    finish(&root, &strip, &legend, png)?;
    out.commit()
}
