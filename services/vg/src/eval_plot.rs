//! The figures of the paper's evaluations: Fig. 2 (the classifier's view distances) and
//! Fig. 4 (homing's homeward component against distance).

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use crate::plot::{chart, finish, plot_error};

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
    let root = BitMapBackend::new(out.path(), (900, 520)).into_drawing_area();
    let mut chart = chart(
        &root,
        png,
        title,
        (0.0..max, "view distance after rotation"),
        (0.0..top, "pairs"),
    )?;
    for (k, (name, colour)) in [("close", BLUE), ("far", RED)].into_iter().enumerate() {
        let pts: Vec<(f64, f64)> = hist[k]
            .iter()
            .enumerate()
            .map(|(i, &c)| ((i as f64 + 0.5) * w, c as f64))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
            .map_err(|e| plot_error(png, e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .draw_series(LineSeries::new(
            [(threshold, 0.0), (threshold, top)],
            BLACK.stroke_width(1),
        ))
        .map_err(|e| plot_error(png, e))?
        .label(format!("threshold {threshold:.3}"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    finish(&mut chart, &root, png)?;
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
    let root = BitMapBackend::new(out.path(), (900, 560)).into_drawing_area();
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
        &root,
        png,
        title,
        (0.0..max_d, "distance / arena diagonal"),
        (-0.4..1.0, "homeward component"),
    )?;
    chart
        .draw_series(LineSeries::new([(0.0, 0.5), (max_d, 0.5)], BLACK.mix(0.4)))
        .map_err(|e| plot_error(png, e))?;
    let colours = [RED, BLUE, GREEN, MAGENTA];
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
            .map_err(|e| plot_error(png, e))?
            .label(format!(
                "{} (catchment {:.3})",
                r.method, r.catchment_radius
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    finish(&mut chart, &root, png)?;
    out.commit()
}
