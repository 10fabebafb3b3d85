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

/// Fig. 7: the arena, the snapshots at their true positions and their links, each
/// component in a colour of its own (the first blue), and the non-links — verifications
/// that failed — in red, thin.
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
    let components = graph.components();
    // Components numbered in order of their smallest node; the first keeps Fig. 7's blue.
    let mut order: Vec<u64> = components.clone();
    order.sort_unstable();
    order.dedup();
    let colour = |id: u64| -> RGBColor {
        let c = components.get(id as usize).copied().unwrap_or(id);
        match order.iter().position(|&o| o == c).unwrap_or(0) {
            0 => RGBColor(40, 90, 230),
            k => {
                let (r, g, b) = Palette99::pick(k + 1).rgb();
                RGBColor(r, g, b)
            }
        }
    };
    for &(a, b, kind) in graph.edges() {
        let (Some(pa), Some(pb)) = (at(a), at(b)) else {
            continue;
        };
        let style = match kind {
            EdgeKind::Link => colour(a).stroke_width(2),
            EdgeKind::NonLink => RED.mix(0.7).stroke_width(1),
        };
        root.draw(&PathElement::new(vec![pa, pb], style))
            .map_err(|e| plot_error(png, e))?;
    }
    for n in graph.nodes() {
        if let Some(p) = at(n.id) {
            let fill = if order.len() > 1 {
                colour(n.id)
            } else {
                RGBColor(255, 200, 0)
            };
            root.draw(&Circle::new(p, 4, fill.filled()))
                .map_err(|e| plot_error(png, e))?;
            root.draw(&Circle::new(p, 4, BLACK.stroke_width(1)))
                .map_err(|e| plot_error(png, e))?;
        }
    }
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

/// `vg graph show DIR --png F`: DIR's graph drawn as [`draw_graph`] draws graph.png.
pub fn show(dir: &Path, png: &Path) -> Result<()> {
    crate::plot::check_png_path(png)?;
    let (_, world, graph) = vg_eval::run_info::load(dir)?;
    if graph.node_count() > 0 && graph.nodes().all(|n| n.pose.is_none()) {
        return Err(crate::error::input(format!(
            "{}: its nodes have no recorded poses (vg-graph --record-poses, simulation \
             only) to draw them at; vg graph export {} --format dot gives Graphviz a graph to lay out",
            dir.join("graph.bin").display(),
            dir.display()
        )));
    }
    draw_graph(png, &world, &graph)?;
    eprintln!(
        "{}: {} nodes, {} links, {} component{} -> {}",
        dir.display(),
        graph.node_count(),
        graph.link_count(),
        graph.component_count(),
        if graph.component_count() == 1 {
            ""
        } else {
            "s"
        },
        png.display()
    );
    Ok(())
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
