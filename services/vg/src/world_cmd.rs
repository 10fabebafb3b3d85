//! `vg world show` and `vg world render`.
#![allow(missing_docs)] // clap's doc comments are the subcommands' help texts

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Subcommand;
use plotters::prelude::*;
use vg_interfaces::camera::MirrorCalibration;
use vg_sim::{CameraConfig, Pose, RingConfig, SimConfig, Simulation, World};

use crate::error::input;
use crate::plot::{check_png_path, plot_error};

pub use vg_eval::world::{DEFAULT_WORLD, load_world};

/// `vg world …`.
#[derive(Debug, Subcommand)]
pub enum WorldCommand {
    /// Top view of a world: floor, textured walls, obstacles, start pose.
    Show {
        /// World file.
        #[arg(default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Where to write the PNG.
        #[arg(long)]
        png: PathBuf,
        /// Print a summary of the world as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The camera image and the ring view seen at a pose.
    Render {
        /// World file.
        #[arg(default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// The pose: x,y in metres and heading in degrees, e.g. `0.3,0.4,90`.
        #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
        at: Pose,
        /// Where to write the composite picture: the camera image beside the ring.
        #[arg(long, required_unless_present = "camera_png")]
        png: Option<PathBuf>,
        /// Where to write the bare camera frame, an 8-bit grey PNG exactly as the camera
        /// topic carries it (a goal for `vg navigate --to-image`).
        #[arg(long)]
        camera_png: Option<PathBuf>,
        /// Camera image size (square), pixels.
        #[arg(long, default_value_t = 256)]
        image_size: u32,
        /// Ring samples N.
        #[arg(long, default_value_t = 72)]
        ring: usize,
        /// Gaussian pixel noise, grey levels.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Sensor tilt from vertical, degrees.
        #[arg(long, default_value_t = 0.0)]
        tilt: f64,
        /// Bearing the sensor leans towards, degrees counter-clockwise from the heading.
        #[arg(long, default_value_t = 0.0)]
        tilt_bearing: f64,
        /// Seed of the pixel noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn parse_pose(s: &str) -> Result<Pose, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let nums: Result<Vec<f64>, _> = parts.iter().map(|p| p.parse::<f64>()).collect();
    match nums {
        Ok(v) if v.len() == 3 && v.iter().all(|x| x.is_finite()) => {
            Ok(Pose::new(v[0], v[1], v[2].to_radians()))
        }
        _ => Err(format!("`{s}` is not x,y,deg (three numbers)")),
    }
}

/// Runs a `vg world` subcommand.
pub fn run(cmd: WorldCommand) -> Result<()> {
    match cmd {
        WorldCommand::Show { world, png, json } => show(&world, &png, json),
        WorldCommand::Render {
            world,
            at,
            png,
            camera_png,
            image_size,
            ring,
            noise,
            tilt,
            tilt_bearing,
            seed,
        } => {
            let camera = CameraConfig {
                width_px: image_size,
                height_px: image_size,
                mirror: MirrorCalibration::for_square_image(image_size),
                noise_sigma: noise,
                tilt_deg: tilt,
                tilt_bearing_deg: tilt_bearing,
                ..CameraConfig::default()
            };
            let ring = RingConfig {
                samples: ring,
                ..RingConfig::default()
            };
            render(
                &world,
                at,
                png.as_deref(),
                camera_png.as_deref(),
                camera,
                ring,
                seed,
            )
        }
    }
}

fn grey(g: f64) -> RGBColor {
    let v = (g.clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBColor(v, v, v)
}

fn show(path: &Path, png: &Path, json: bool) -> Result<()> {
    let world = load_world(path)?;
    check_png_path(png)?;
    draw_top_view(&world, png)?;
    if json {
        let summary = serde_json::json!({
            "world": path.display().to_string(),
            "width_m": world.width_m,
            "depth_m": world.depth_m,
            "diagonal_m": world.diagonal_m(),
            "obstacles": world.obstacles.len(),
            "start": [world.start.x_m, world.start.y_m, world.start.heading_rad.to_degrees()],
            "png": png.display().to_string(),
        });
        println!("{summary}");
    } else {
        eprintln!(
            "{}: {:.2} m x {:.2} m, {} obstacles -> {}",
            path.display(),
            world.width_m,
            world.depth_m,
            world.obstacles.len(),
            png.display()
        );
    }
    Ok(())
}

/// Pixels per metre of top views: the longer side of the arena gets about 640 pixels.
fn scale(world: &World) -> f64 {
    640.0 / world.width_m.max(world.depth_m)
}

/// Margin round the arena in top views, pixels (the wall band).
const MARGIN: u32 = 12;
/// Room for the metre scale left of the wall band, pixels.
const AXIS_LEFT: u32 = 44;
/// Room for the metre scale below the wall band, pixels.
const AXIS_BOTTOM: u32 = 30;
/// Room right of the wall band for the last x label's overhang, pixels.
const AXIS_RIGHT: u32 = 14;

/// Size in pixels of a top view of `world`.
pub fn top_view_size(world: &World) -> (u32, u32) {
    let s = scale(world);
    (
        (world.width_m * s).round() as u32 + 2 * MARGIN + AXIS_LEFT + AXIS_RIGHT,
        (world.depth_m * s).round() as u32 + 2 * MARGIN + AXIS_BOTTOM,
    )
}

/// Pixel of world point (x, y) in a top view (y up in the world, down in the image).
pub fn to_px(world: &World, x: f64, y: f64) -> (i32, i32) {
    let s = scale(world);
    (
        (AXIS_LEFT + MARGIN) as i32 + (x * s).round() as i32,
        MARGIN as i32 + ((world.depth_m - y) * s).round() as i32,
    )
}

/// A tick spacing of 1, 2 or 5 × 10^k m giving 4–10 ticks over `span_m`.
fn tick_step(span_m: f64) -> f64 {
    let raw = span_m / 6.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&t| span_m / t <= 10.0)
        .unwrap_or(10.0 * p)
}

/// A tick of a scale, in pixels: its line's two ends and where its label goes.
type Tick = ((i32, i32), (i32, i32), (i32, i32));

/// The metre scale of a top view: x ticks under the arena, y ticks left of it, labelled
/// in metres (the coordinates `--at` and launch files take).
fn draw_axes(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    world: &World,
    png: &Path,
) -> Result<()> {
    crate::plot::init_fonts();
    let font = (crate::plot::FONT, 13).into_font().color(&BLACK);
    let below = to_px(world, 0.0, 0.0).1 + MARGIN as i32;
    let left = to_px(world, 0.0, 0.0).0 - MARGIN as i32;
    let ticks = |span: f64, at: &dyn Fn(f64) -> Tick| {
        let step = tick_step(span);
        let mut k = 0;
        loop {
            let v = k as f64 * step;
            if v > span + 1e-9 {
                return Ok::<(), anyhow::Error>(());
            }
            let (a, b, label_at) = at(v);
            root.draw(&PathElement::new(vec![a, b], BLACK.stroke_width(1)))
                .map_err(|e| plot_error(png, e))?;
            let text = if step >= 1.0 {
                format!("{v:.0}")
            } else if step >= 0.1 {
                format!("{v:.1}")
            } else {
                format!("{v:.2}")
            };
            root.draw_text(&text, &font, label_at)
                .map_err(|e| plot_error(png, e))?;
            k += 1;
        }
    };
    ticks(world.width_m, &|x| {
        let px = to_px(world, x, 0.0).0;
        ((px, below), (px, below + 5), (px - 10, below + 8))
    })?;
    ticks(world.depth_m, &|y| {
        let py = to_px(world, 0.0, y).1;
        ((left - 5, py), (left, py), (left - 40, py - 6))
    })?;
    // The unit, in the corner the two scales leave free.
    root.draw_text("m", &font, (left - 30, below + 8))
        .map_err(|e| plot_error(png, e))?;
    Ok(())
}

/// Draws the arena from above into `png`: floor, wall stripes, obstacles, start pose.
pub fn draw_top_view(world: &World, png: &Path) -> Result<()> {
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), top_view_size(world)).into_drawing_area();
    paint_world(&root, world, png)?;
    let st = world.start;
    let c = to_px(world, st.x_m, st.y_m);
    let r = (0.0275 * scale(world)).round() as i32;
    root.draw(&Circle::new(c, r, RED.stroke_width(2)))
        .map_err(|e| plot_error(png, e))?;
    let tip = to_px(
        world,
        st.x_m + 0.05 * st.heading_rad.cos(),
        st.y_m + 0.05 * st.heading_rad.sin(),
    );
    root.draw(&PathElement::new(vec![c, tip], RED.stroke_width(2)))
        .map_err(|e| plot_error(png, e))?;
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

/// Paints floor, wall stripes and obstacles of `world` onto a top-view drawing area.
pub fn paint_world(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    world: &World,
    png: &Path,
) -> Result<()> {
    root.fill(&WHITE).map_err(|e| plot_error(png, e))?;
    // Walls: the stripes painted on a band round the floor, as seen from inside.
    let band = MARGIN as i32;
    let n = 720;
    let per = world.perimeter_m();
    for k in 0..n {
        let s0 = per * k as f64 / n as f64;
        let s1 = per * (k + 1) as f64 / n as f64;
        let colour = grey(world.wall_grey_at(0.5 * (s0 + s1)));
        let (a, b) = (perimeter_point(world, s0), perimeter_point(world, s1));
        let (pa, pb) = (to_px(world, a.0, a.1), to_px(world, b.0, b.1));
        let (x0, x1) = (pa.0.min(pb.0), pa.0.max(pb.0));
        let (y0, y1) = (pa.1.min(pb.1), pa.1.max(pb.1));
        let rect = if y0 == y1 && a.1 < 1e-9 {
            [(x0, y0), (x1.max(x0 + 1), y0 + band)]
        } else if y0 == y1 {
            [(x0, y0 - band), (x1.max(x0 + 1), y0)]
        } else if a.0 < 1e-9 {
            [(x0 - band, y0), (x0, y1.max(y0 + 1))]
        } else {
            [(x0, y0), (x0 + band, y1.max(y0 + 1))]
        };
        root.draw(&Rectangle::new(rect, colour.filled()))
            .map_err(|e| plot_error(png, e))?;
    }
    let (fx0, fy0) = to_px(world, 0.0, world.depth_m);
    let (fx1, fy1) = to_px(world, world.width_m, 0.0);
    root.draw(&Rectangle::new(
        [(fx0, fy0), (fx1, fy1)],
        grey(world.floor_grey).filled(),
    ))
    .map_err(|e| plot_error(png, e))?;
    for o in &world.obstacles {
        let pts: Vec<(i32, i32)> = o.vertices.iter().map(|v| to_px(world, v.x, v.y)).collect();
        root.draw(&Polygon::new(pts.clone(), grey(o.grey).filled()))
            .map_err(|e| plot_error(png, e))?;
        let mut outline = pts;
        outline.push(outline[0]);
        root.draw(&PathElement::new(outline, BLACK.stroke_width(2)))
            .map_err(|e| plot_error(png, e))?;
    }
    draw_axes(root, world, png)
}

/// The point of the walls at perimeter coordinate `s` (inverse of
/// [`World::perimeter_coordinate`]).
fn perimeter_point(world: &World, s: f64) -> (f64, f64) {
    let (w, d) = (world.width_m, world.depth_m);
    if s <= w {
        (s, 0.0)
    } else if s <= w + d {
        (w, s - w)
    } else if s <= 2.0 * w + d {
        (w - (s - w - d), d)
    } else {
        (0.0, d - (s - 2.0 * w - d))
    }
}

fn render(
    path: &Path,
    at: Pose,
    png: Option<&Path>,
    camera_png: Option<&Path>,
    camera: CameraConfig,
    ring: RingConfig,
    seed: u64,
) -> Result<()> {
    let world = load_world(path)?;
    for p in png.iter().chain(camera_png.iter()) {
        check_png_path(p)?;
    }
    let config = SimConfig {
        camera,
        ring,
        ..SimConfig::default()
    };
    let mut sim = Simulation::new(world, config, seed).map_err(|e| input(e.to_string()))?;
    sim.teleport(at).map_err(|e| input(format!("--at: {e}")))?;
    let mut image = vec![0u8; sim.camera().image_len()];
    sim.render_camera(&mut image)
        .map_err(|e| input(e.to_string()))?;
    let samples = sim.ideal_ring();
    let cam = sim.camera().config();
    let written: Vec<String> = png
        .iter()
        .chain(camera_png.iter())
        .map(|p| p.display().to_string())
        .collect();
    if let Some(png) = png {
        draw_view(png, &image, cam.width_px, cam.height_px, &samples)?;
    }
    if let Some(camera_png) = camera_png {
        vg_vision::camera_png::write(camera_png, cam.width_px, cam.height_px, &image)?;
    }
    eprintln!(
        "{} at ({:.3}, {:.3}, {:.1}°): {}x{} camera image and {}-sample ring -> {}",
        path.display(),
        at.x_m,
        at.y_m,
        at.heading_rad.to_degrees(),
        cam.width_px,
        cam.height_px,
        samples.len(),
        written.join(", ")
    );
    Ok(())
}

/// The camera image on the left; on the right the ring as a grey strip (heading at the
/// left end, counter-clockwise to the right) above its profile.
fn draw_view(png: &Path, image: &[u8], w: u32, h: u32, ring: &[f32]) -> Result<()> {
    let pad = 16u32;
    let right_w = 720u32;
    let total = (w + right_w + 3 * pad, h.max(256) + 2 * pad);
    let out = crate::plot::Staged::new(png);
    let root = BitMapBackend::new(out.path(), total).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(png, e))?;
    for y in 0..h {
        for x in 0..w {
            let v = image[(y * w + x) as usize];
            root.draw_pixel(((pad + x) as i32, (pad + y) as i32), &RGBColor(v, v, v))
                .map_err(|e| plot_error(png, e))?;
        }
    }
    let x0 = (w + 2 * pad) as i32;
    let strip_h = 48;
    let n = ring.len().max(1);
    let cell = right_w as f64 / n as f64;
    for (k, &v) in ring.iter().enumerate() {
        let a = x0 + (k as f64 * cell).round() as i32;
        let b = x0 + ((k + 1) as f64 * cell).round() as i32;
        root.draw(&Rectangle::new(
            [(a, pad as i32), (b, pad as i32 + strip_h)],
            grey(f64::from(v)).filled(),
        ))
        .map_err(|e| plot_error(png, e))?;
    }
    let top = pad as i32 + strip_h + 16;
    let bottom = total.1 as i32 - pad as i32;
    root.draw(&Rectangle::new(
        [(x0, top), (x0 + right_w as i32, bottom)],
        BLACK.stroke_width(1),
    ))
    .map_err(|e| plot_error(png, e))?;
    let ht = f64::from(bottom - top);
    let line: Vec<(i32, i32)> = ring
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            (
                x0 + ((k as f64 + 0.5) * cell).round() as i32,
                bottom - (f64::from(v).clamp(0.0, 1.0) * ht).round() as i32,
            )
        })
        .collect();
    root.draw(&PathElement::new(line, BLUE.stroke_width(2)))
        .map_err(|e| plot_error(png, e))?;
    root.present().map_err(|e| plot_error(png, e))?;
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_in_degrees() {
        let p = parse_pose("0.3, 0.4, 90").expect("pose");
        assert_eq!((p.x_m, p.y_m), (0.3, 0.4));
        assert!((p.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(parse_pose("0.3,0.4").is_err());
        assert!(parse_pose("a,b,c").is_err());
        assert!(parse_pose("0.3,0.4,inf").is_err());
    }

    #[test]
    fn perimeter_points_invert_perimeter_coordinates() {
        let w = World::parse(
            "[arena]\nwidth = 2.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"plain\"\nfloor_grey = 0.25\nsky_grey = 0.9\n",
            Path::new("t.toml"),
        )
        .expect("world");
        for s in [0.3, 2.5, 3.9, 5.5] {
            let (x, y) = perimeter_point(&w, s);
            let back = w.perimeter_coordinate(Pose::new(x, y, 0.0).position());
            assert!((back - s).abs() < 1e-9, "{s} -> ({x}, {y}) -> {back}");
        }
    }
}
