//! graph.png (the arena with the snapshots' true positions and their links, as the
//! paper's Fig. 7) and growth.png (nodes and links over time, as Fig. 6).

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use vg_graph::{EdgeKind, ViewGraph};
use vg_sim::World;

use crate::plot::{chart, finish, plot_error, split_for_legend};
use crate::world_cmd::{paint_world, to_px, top_view_size};
use vg_eval::harness::Growth;

/// Fig. 7: the arena, the snapshots at their true positions and their links, each
/// component in a colour of its own (the first blue); links that failed the link test
/// (`failed`: directed tries as `[from, to]`, either direction) in red over everything,
/// their ends ringed in red, and
/// the non-links — verifications that failed — thin, in purple. A legend strip under
/// the metre scale says which is which (it covers nothing of the arena).
pub fn draw_graph(png: &Path, world: &World, graph: &ViewGraph, failed: &[[u64; 2]]) -> Result<()> {
    let out = crate::plot::Staged::new(png);
    let (w, h) = top_view_size(world);
    let root = BitMapBackend::new(out.path(), (w, h + LEGEND_H)).into_drawing_area();
    paint_graph(&root, world, graph, failed, png)?;
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

/// Height of the legend strip under a graph's top view, pixels.
const LEGEND_H: u32 = 24;
/// A link that failed the link test.
const FAILED: RGBColor = RGBColor(220, 0, 0);
/// A non-link.
const NONLINK: RGBColor = RGBColor(150, 60, 200);
/// The first component's links (Fig. 7's blue).
const FIRST: RGBColor = RGBColor(40, 90, 230);

/// [`draw_graph`] into a drawing area of `top_view_size(world)` plus [`LEGEND_H`] below.
fn paint_graph(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    world: &World,
    graph: &ViewGraph,
    failed: &[[u64; 2]],
    png: &Path,
) -> Result<()> {
    paint_world(root, world, png)?;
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
            0 => FIRST,
            k => {
                let (r, g, b) = Palette99::pick(k + 1).rgb();
                RGBColor(r, g, b)
            }
        }
    };
    let failed: std::collections::BTreeSet<(u64, u64)> =
        failed.iter().map(|&[a, b]| (a.min(b), a.max(b))).collect();
    let line = |a: u64, b: u64, style: ShapeStyle| -> Result<()> {
        if let (Some(pa), Some(pb)) = (at(a), at(b)) {
            root.draw(&PathElement::new(vec![pa, pb], style))
                .map_err(|e| plot_error(png, e))?;
        }
        Ok(())
    };
    // Non-links under the links, the failed links over everything: a failure is never
    // hidden.
    for &(a, b, kind) in graph.edges() {
        if kind == EdgeKind::NonLink {
            line(a, b, NONLINK.mix(0.8).stroke_width(1))?;
        }
    }
    for &(a, b, kind) in graph.edges() {
        if kind == EdgeKind::Link && !failed.contains(&(a.min(b), a.max(b))) {
            line(a, b, colour(a).stroke_width(2))?;
        }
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
    // The failed links last, over the nodes too: a short one would hide under them.
    for &(a, b, kind) in graph.edges() {
        if kind == EdgeKind::Link && failed.contains(&(a.min(b), a.max(b))) {
            line(a, b, FAILED.stroke_width(3))?;
            // Its ends ringed in red too, so that a link of a few pixels still shows.
            for p in [at(a), at(b)].into_iter().flatten() {
                root.draw(&Circle::new(p, 7, FAILED.stroke_width(2)))
                    .map_err(|e| plot_error(png, e))?;
            }
        }
    }
    // The legend, in the strip under the scale.
    crate::plot::init_fonts();
    let font = (crate::plot::FONT, 13).into_font().color(&BLACK);
    let y = top_view_size(world).1 as i32 + LEGEND_H as i32 / 2;
    let mut x = 10;
    let entries = [
        (FIRST.stroke_width(2), "link"),
        (FAILED.stroke_width(3), "failed the link test"),
        (NONLINK.mix(0.8).stroke_width(1), "non-link"),
    ];
    for (style, label) in entries {
        root.draw(&PathElement::new(vec![(x, y), (x + 22, y)], style))
            .map_err(|e| plot_error(png, e))?;
        root.draw_text(label, &font, (x + 28, y - 7))
            .map_err(|e| plot_error(png, e))?;
        let (tw, _) = root
            .estimate_text_size(label, &font)
            .map_err(|e| plot_error(png, e))?;
        x += 28 + tw as i32 + 18;
    }
    Ok(())
}

/// The link test's failed tries a run folder records (summary.json's
/// `link_test.failed`, as `vg explore` and `vg run` write it): none when the folder has no
/// summary (a `vg launch`) or its summary predates per-link outcomes (said on stderr).
pub fn failed_links(dir: &Path) -> Result<Vec<[u64; 2]>> {
    let path = dir.join("summary.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => {
            return Err(crate::error::input(format!("{}: {e}", path.display())));
        }
    };
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| crate::error::input(format!("{}: not JSON: {e}", path.display())))?;
    let Some(failed) = v.get("link_test").and_then(|l| l.get("failed")) else {
        eprintln!(
            "{}: no per-link outcomes of the link test (an older run); no link drawn as failed",
            path.display()
        );
        return Ok(Vec::new());
    };
    serde_json::from_value(failed.clone()).map_err(|e| {
        crate::error::input(format!(
            "{}: link_test.failed is not a list of [from, to] node ids: {e}",
            path.display()
        ))
    })
}

/// `vg graph show DIR --png F`: DIR's graph drawn as [`draw_graph`] draws graph.png,
/// with the links that failed DIR's link test in red.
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
    let failed = failed_links(dir)?;
    draw_graph(png, &world, &graph, &failed)?;
    let mut broken: Vec<(u64, u64)> = failed.iter().map(|&[a, b]| (a.min(b), a.max(b))).collect();
    broken.sort_unstable();
    broken.dedup();
    eprintln!(
        "{}: {} nodes, {} links ({} failed the link test), {} component{} -> {}",
        dir.display(),
        graph.node_count(),
        graph.link_count(),
        broken.len(),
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
    let root = BitMapBackend::new(out.path(), (900, 540)).into_drawing_area();
    let (area, strip) = split_for_legend(&root, 2, png)?;
    let mut chart = chart(
        &area,
        png,
        "graph growth",
        (0.0..t_max, "exploration time, s"),
        (0.0..y_max, "count"),
    )?;
    let mut legend = Vec::new();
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
            .map_err(|e| plot_error(png, e))?;
        legend.push((name.to_owned(), colour.stroke_width(2)));
    }
    finish(&root, &strip, &legend, png)?;
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The colour at pixel `p` of an RGB buffer `w` pixels wide.
    fn pixel(buf: &[u8], w: u32, p: (i32, i32)) -> (u8, u8, u8) {
        let k = 3 * (p.1 as usize * w as usize + p.0 as usize);
        (buf[k], buf[k + 1], buf[k + 2])
    }

    #[test]
    fn failed_links_are_red_over_the_others_and_the_legend_covers_no_arena() {
        let world = World::parse(
            "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"plain\"\nfloor_grey = 0.25\nsky_grey = 0.9\n",
            Path::new("t.toml"),
        )
        .expect("world");
        let mut g = ViewGraph::new(72);
        let ring = vec![0.5f32; 72];
        let at = [[0.2, 0.2, 0.0], [0.8, 0.2, 0.0], [0.8, 0.8, 0.0]];
        for p in at {
            g.add_node(&ring, 0.0, Some(p)).expect("node");
        }
        g.add_edge(0, 1, EdgeKind::Link).expect("link");
        g.add_edge(1, 2, EdgeKind::Link).expect("link");
        g.add_edge(0, 2, EdgeKind::NonLink).expect("non-link");
        let (w, h) = top_view_size(&world);
        let mut buf = vec![0u8; 3 * (w * (h + LEGEND_H)) as usize];
        let mid =
            |a: [f64; 3], b: [f64; 3]| to_px(&world, 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]));
        let draw = |buf: &mut [u8], failed: &[[u64; 2]]| {
            let root = BitMapBackend::with_buffer(buf, (w, h + LEGEND_H)).into_drawing_area();
            paint_graph(&root, &world, &g, failed, Path::new("t.png")).expect("drawn");
            root.present().expect("presented");
        };
        // One direction of 0–1 failed (named either way round): red; 1–2 blue; 0–2 purple.
        draw(&mut buf, &[[1, 0]]);
        assert_eq!(pixel(&buf, w, mid(at[0], at[1])), (220, 0, 0));
        assert_eq!(pixel(&buf, w, mid(at[1], at[2])), (40, 90, 230));
        let (r, g_, b) = pixel(&buf, w, mid(at[0], at[2]));
        assert!(r > 100 && b > 150 && g_ < 100, "non-link {:?}", (r, g_, b));
        // Nothing failed: 0–1 in its component's blue.
        draw(&mut buf, &[]);
        assert_eq!(pixel(&buf, w, mid(at[0], at[1])), (40, 90, 230));
        // The legend is drawn only below the top view: the strip has ink, and the rows
        // of the metre scale under the arena are pixel for pixel the plain world's.
        let strip = &buf[3 * (w * h) as usize..];
        assert!(strip.iter().any(|&c| c < 100), "no legend drawn");
        let mut plain = vec![0u8; 3 * (w * h) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut plain, (w, h)).into_drawing_area();
            paint_world(&root, &world, Path::new("t.png")).expect("world");
            root.present().expect("presented");
        }
        let below_arena = (to_px(&world, 0.0, 0.0).1 + 13) as usize;
        let rows = |b: &[u8]| b[3 * w as usize * below_arena..3 * (w * h) as usize].to_vec();
        assert_eq!(
            rows(&buf),
            rows(&plain),
            "the legend reaches into the scale"
        );
    }
}
