//! graph.png (the arena with the snapshots' true positions and their links, as the
//! paper's Fig. 7) and growth.png (nodes and links over time, as Fig. 6).

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use vg_graph::{EdgeKind, ViewGraph};
use vg_sim::World;

use crate::plot::{chart, finish, plot_error};
use crate::world_cmd::{paint_world, to_px, top_view_size};
use vg_eval::harness::Growth;

/// Fig. 7: the arena, the links (blue), the non-links (red, thin) and the snapshots at
/// their true positions.
pub fn draw_graph(png: &Path, world: &World, graph: &ViewGraph) -> Result<()> {
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), top_view_size(world)).into_drawing_area();
    paint_world(&root, world, png)?;
    let at = |id: u64| {
        graph
            .node(id)
            .and_then(|n| n.pose)
            .map(|p| to_px(world, p[0], p[1]))
    };
    for &(a, b, kind) in graph.edges() {
        let (Some(pa), Some(pb)) = (at(a), at(b)) else {
            continue;
        };
        let style = match kind {
            EdgeKind::Link => RGBColor(40, 90, 230).stroke_width(2),
            EdgeKind::NonLink => RED.mix(0.7).stroke_width(1),
        };
        root.draw(&PathElement::new(vec![pa, pb], style))
            .map_err(|e| plot_error(png, e))?;
    }
    for n in graph.nodes() {
        if let Some(p) = at(n.id) {
            root.draw(&Circle::new(p, 4, RGBColor(255, 200, 0).filled()))
                .map_err(|e| plot_error(png, e))?;
            root.draw(&Circle::new(p, 4, BLACK.stroke_width(1)))
                .map_err(|e| plot_error(png, e))?;
        }
    }
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

/// Fig. 6: nodes and links against exploration time.
pub fn draw_growth(png: &Path, growth: &[Growth]) -> Result<()> {
    let t_max = growth.iter().map(|g| g.t_s).fold(1.0, f64::max);
    let y_max = growth
        .iter()
        .map(|g| g.links.max(g.nodes))
        .max()
        .unwrap_or(1)
        .max(1) as f64
        * 1.1;
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), (900, 520)).into_drawing_area();
    let mut chart = chart(
        &root,
        png,
        "graph growth",
        (0.0..t_max, "exploration time, s"),
        (0.0..y_max, "count"),
    )?;
    for (name, colour, pick) in [
        (
            "nodes",
            RGBColor(230, 120, 0),
            (|g: &Growth| g.nodes) as fn(&Growth) -> usize,
        ),
        ("links", RGBColor(40, 90, 230), |g: &Growth| g.links),
    ] {
        chart
            .draw_series(LineSeries::new(
                growth.iter().map(|g| (g.t_s, pick(g) as f64)),
                colour.stroke_width(2),
            ))
            .map_err(|e| plot_error(png, e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    finish(&mut chart, &root, png)?;
    out.commit()
}
