//! World files (docs/formats.md): parsing, validation and the resolved [`World`].
//!
//! A world is an arena enclosed by four walls, any number of prism obstacles and an
//! optional set of random triangles generated from a seed. Every error names the file, the
//! line and the key it is about.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use toml::Spanned;

use crate::geometry::{Pose, Segment, polygon_is_simple, polygon_signed_area};

/// Robot radius used to keep generated obstacles off the start pose, m.
const START_CLEARANCE_M: f64 = 0.06;

/// An error in a world file: where it is and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct WorldError {
    /// The file the world came from (`<string>` for in-memory text).
    pub file: PathBuf,
    /// 1-based line of the fault, when it can be located.
    pub line: Option<usize>,
    /// 1-based column of the fault on that line.
    pub column: Option<usize>,
    /// The key the fault is about, when there is one.
    pub key: Option<String>,
    /// What is wrong, in one line.
    pub message: String,
}

impl fmt::Display for WorldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(column) = self.column {
                write!(f, ":{column}")?;
            }
        }
        if let Some(key) = &self.key {
            write!(f, ": key `{key}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// How the inside of the arena walls is painted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WallTextureKind {
    /// One grey value all round.
    Plain,
    /// Vertical stripes of random width and grey.
    Stripes,
    /// Grey that varies smoothly along the perimeter: `wall_waves` sine periods of
    /// amplitude `wall_wave_amplitude` about `wall_grey`, as the shading a light gives a
    /// wall changes slowly along it.
    Waves,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    arena: Spanned<ArenaSpec>,
    #[serde(default)]
    obstacle: Vec<Spanned<ObstacleSpec>>,
    random_triangles: Option<Spanned<RandomTrianglesSpec>>,
    start: Option<Spanned<StartSpec>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArenaSpec {
    width: Spanned<f64>,
    depth: Spanned<f64>,
    wall_height: Spanned<f64>,
    wall_grey: Spanned<f64>,
    wall_texture: WallTextureKind,
    #[serde(default)]
    texture_seed: u64,
    wall_waves: Option<Spanned<u32>>,
    wall_wave_amplitude: Option<Spanned<f64>>,
    floor_grey: Spanned<f64>,
    sky_grey: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleSpec {
    vertices: Spanned<Vec<[f64; 2]>>,
    height: Spanned<f64>,
    grey: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RandomTrianglesSpec {
    count: Spanned<u32>,
    seed: u64,
    size: Spanned<[f64; 2]>,
    height: Spanned<[f64; 2]>,
    grey: Spanned<[f64; 2]>,
    clearance: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartSpec {
    pose: Spanned<[f64; 3]>,
}

/// A prism obstacle: a simple polygon extruded to `height`.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Vertices in metres, counter-clockwise.
    pub vertices: Vec<Point2<f64>>,
    /// Height of the prism, m.
    pub height_m: f64,
    /// Grey value of its faces, in [0, 1].
    pub grey: f64,
}

impl Obstacle {
    /// The polygon's edges, closing back to the first vertex.
    pub fn edges(&self) -> impl Iterator<Item = Segment> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| Segment::new(self.vertices[i], self.vertices[(i + 1) % n]))
    }

    /// Whether `p` lies inside the polygon (even-odd rule).
    pub fn contains(&self, p: Point2<f64>) -> bool {
        let mut inside = false;
        for e in self.edges() {
            let (a, b) = (e.a, e.b);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Distance from `p` to the polygon's boundary, m (zero on the boundary).
    pub fn boundary_distance(&self, p: Point2<f64>) -> f64 {
        self.edges()
            .map(|e| e.distance_to(p))
            .fold(f64::INFINITY, f64::min)
    }

    fn bounding_circle(&self) -> (Point2<f64>, f64) {
        let n = self.vertices.len() as f64;
        let c = self
            .vertices
            .iter()
            .fold(Vector2::zeros(), |acc, v| acc + v.coords)
            / n;
        let c = Point2::from(c);
        let r = self
            .vertices
            .iter()
            .map(|v| (v - c).norm())
            .fold(0.0, f64::max);
        (c, r)
    }
}

/// One vertical stripe of the wall texture, from perimeter coordinate `start_m` on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stripe {
    /// Where the stripe starts along the wall perimeter, m.
    pub start_m: f64,
    /// Its grey value, in [0, 1].
    pub grey: f64,
}

/// A wave-painted wall ([`WallTextureKind::Waves`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waves {
    /// Sine periods once round the perimeter.
    pub periods: u32,
    /// Grey amplitude about the wall's grey.
    pub amplitude: f64,
}

/// A resolved world: what the ray caster and the body simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Where it was read from (`<string>` for in-memory text).
    pub source: PathBuf,
    /// Arena width along x, m.
    pub width_m: f64,
    /// Arena depth along y, m.
    pub depth_m: f64,
    /// Wall height, m.
    pub wall_height_m: f64,
    /// Grey of plain walls (and mean of striped ones).
    pub wall_grey: f64,
    /// The wall paint.
    pub wall_texture: WallTextureKind,
    /// Stripes along the perimeter, sorted by start; empty unless striped.
    pub stripes: Vec<Stripe>,
    /// The waves of wave-painted walls.
    pub waves: Option<Waves>,
    /// Floor grey.
    pub floor_grey: f64,
    /// Sky grey.
    pub sky_grey: f64,
    /// Every obstacle, the explicit ones first, then the generated triangles.
    pub obstacles: Vec<Obstacle>,
    /// Start pose (heading in radians).
    pub start: Pose,
}

impl World {
    /// Reads and validates a world file (a shipped world, `worlds/….toml`, from any
    /// directory: [`vg_interfaces::bundled`]).
    pub fn load(path: &Path) -> Result<World, WorldError> {
        let text = vg_interfaces::bundled::read(path).map_err(|message| WorldError {
            file: path.to_path_buf(),
            line: None,
            column: None,
            key: None,
            message,
        })?;
        World::parse(&text, path)
    }

    /// Parses and validates world text; `source` is used in error messages.
    pub fn parse(text: &str, source: &Path) -> Result<World, WorldError> {
        let ctx = Ctx { text, file: source };
        let spec: WorldFile = toml::from_str(text).map_err(|e| ctx.toml_error(&e))?;
        build_world(spec, &ctx)
    }

    /// The arena's diagonal, m: the unit every scale-dependent threshold is a fraction of.
    pub fn diagonal_m(&self) -> f64 {
        self.width_m.hypot(self.depth_m)
    }

    /// The perimeter length of the walls, m.
    pub fn perimeter_m(&self) -> f64 {
        2.0 * (self.width_m + self.depth_m)
    }

    /// Grey of the wall at perimeter coordinate `s` (see [`World::perimeter_coordinate`]).
    pub fn wall_grey_at(&self, s: f64) -> f64 {
        if let Some(w) = self.waves {
            let phase = std::f64::consts::TAU * f64::from(w.periods) * s / self.perimeter_m();
            return self.wall_grey + w.amplitude * phase.sin();
        }
        if self.stripes.is_empty() {
            return self.wall_grey;
        }
        let idx = self.stripes.partition_point(|st| st.start_m <= s);
        self.stripes[idx.saturating_sub(1)].grey
    }

    /// Perimeter coordinate of a point on the walls: 0 at the origin, counter-clockwise
    /// along y = 0, x = width, y = depth, x = 0.
    pub fn perimeter_coordinate(&self, p: Point2<f64>) -> f64 {
        let (w, d) = (self.width_m, self.depth_m);
        let eps = 1e-9;
        if p.y <= eps {
            p.x.clamp(0.0, w)
        } else if p.x >= w - eps {
            w + p.y.clamp(0.0, d)
        } else if p.y >= d - eps {
            w + d + (w - p.x).clamp(0.0, w)
        } else {
            2.0 * w + d + (d - p.y).clamp(0.0, d)
        }
    }

    /// Whether a disc of `radius` at `p` is free of walls and obstacles.
    pub fn is_free(&self, p: Point2<f64>, radius: f64) -> bool {
        p.x >= radius
            && p.y >= radius
            && p.x <= self.width_m - radius
            && p.y <= self.depth_m - radius
            && self
                .obstacles
                .iter()
                .all(|o| !o.contains(p) && o.boundary_distance(p) >= radius)
    }
}

struct Ctx<'a> {
    text: &'a str,
    file: &'a Path,
}

impl Ctx<'_> {
    fn at(&self, offset: usize) -> (Option<usize>, Option<usize>) {
        let (line, column) = vg_interfaces::codec::line_column(self.text, offset);
        (Some(line), Some(column))
    }

    fn error(&self, span: std::ops::Range<usize>, key: &str, message: String) -> WorldError {
        let (line, column) = self.at(span.start);
        WorldError {
            file: self.file.to_path_buf(),
            line,
            column,
            key: Some(key.to_owned()),
            message,
        }
    }

    fn toml_error(&self, e: &toml::de::Error) -> WorldError {
        let message = e.message().trim().replace('\n', " ");
        let key = unknown_key(&message);
        let (line, column) = e.span().map_or((None, None), |s| self.at(s.start));
        WorldError {
            file: self.file.to_path_buf(),
            line,
            column,
            key,
            message,
        }
    }

    fn grey(&self, v: &Spanned<f64>, key: &str) -> Result<f64, WorldError> {
        let g = *v.get_ref();
        if !(0.0..=1.0).contains(&g) {
            return Err(self.error(v.span(), key, format!("grey {g} is outside [0, 1]")));
        }
        Ok(g)
    }

    fn positive(&self, v: &Spanned<f64>, key: &str) -> Result<f64, WorldError> {
        let x = *v.get_ref();
        if !(x.is_finite() && x > 0.0) {
            return Err(self.error(v.span(), key, format!("must be a positive number, got {x}")));
        }
        Ok(x)
    }

    fn range(
        &self,
        v: &Spanned<[f64; 2]>,
        key: &str,
        lo: f64,
        hi: f64,
    ) -> Result<(f64, f64), WorldError> {
        let [a, b] = *v.get_ref();
        if !(a.is_finite() && b.is_finite() && a <= b && a >= lo && b <= hi) {
            return Err(self.error(
                v.span(),
                key,
                format!("range [{a}, {b}] must be ordered and within [{lo}, {hi}]"),
            ));
        }
        Ok((a, b))
    }
}

/// Pulls the key name out of toml's "unknown field `x`" message.
fn unknown_key(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    Some(rest.split('`').next()?.to_owned())
}

fn build_world(spec: WorldFile, ctx: &Ctx<'_>) -> Result<World, WorldError> {
    let arena = spec.arena.get_ref();
    let width_m = ctx.positive(&arena.width, "arena.width")?;
    let depth_m = ctx.positive(&arena.depth, "arena.depth")?;
    let wall_height_m = ctx.positive(&arena.wall_height, "arena.wall_height")?;
    let wall_grey = ctx.grey(&arena.wall_grey, "arena.wall_grey")?;
    let floor_grey = ctx.grey(&arena.floor_grey, "arena.floor_grey")?;
    let sky_grey = ctx.grey(&arena.sky_grey, "arena.sky_grey")?;

    let mut world = World {
        source: ctx.file.to_path_buf(),
        width_m,
        depth_m,
        wall_height_m,
        wall_grey,
        wall_texture: arena.wall_texture,
        stripes: Vec::new(),
        waves: wall_waves(&spec.arena, wall_grey, ctx)?,
        floor_grey,
        sky_grey,
        obstacles: Vec::new(),
        start: Pose::new(width_m / 2.0, depth_m / 2.0, 0.0),
    };
    if arena.wall_texture == WallTextureKind::Stripes {
        world.stripes = make_stripes(world.perimeter_m(), arena.texture_seed);
    }

    for (i, ob) in spec.obstacle.iter().enumerate() {
        let key = format!("obstacle[{i}]");
        let o = ob.get_ref();
        let verts = o.vertices.get_ref();
        let vkey = format!("{key}.vertices");
        if verts.len() < 3 {
            return Err(ctx.error(
                o.vertices.span(),
                &vkey,
                format!("a polygon needs at least 3 vertices, got {}", verts.len()),
            ));
        }
        let mut pts: Vec<Point2<f64>> = verts.iter().map(|&[x, y]| Point2::new(x, y)).collect();
        if let Some(p) = pts.iter().find(|p| {
            !(p.x.is_finite() && p.y.is_finite())
                || p.x < 0.0
                || p.y < 0.0
                || p.x > width_m
                || p.y > depth_m
        }) {
            return Err(ctx.error(
                o.vertices.span(),
                &vkey,
                format!("vertex ({}, {}) lies outside the arena", p.x, p.y),
            ));
        }
        if !polygon_is_simple(&pts) {
            return Err(ctx.error(
                o.vertices.span(),
                &vkey,
                "the polygon's edges cross: it must be simple".to_owned(),
            ));
        }
        let area = polygon_signed_area(&pts);
        if area.abs() < 1e-9 {
            return Err(ctx.error(
                o.vertices.span(),
                &vkey,
                "the polygon has no area".to_owned(),
            ));
        }
        if area < 0.0 {
            pts.reverse();
        }
        world.obstacles.push(Obstacle {
            vertices: pts,
            height_m: ctx.positive(&o.height, &format!("{key}.height"))?,
            grey: ctx.grey(&o.grey, &format!("{key}.grey"))?,
        });
    }

    // The start pose is resolved before the random triangles so that they keep clear of it.
    let explicit_start = match &spec.start {
        Some(s) => {
            let [x, y, deg] = *s.get_ref().pose.get_ref();
            let p = Point2::new(x, y);
            let span = s.get_ref().pose.span();
            if !(x.is_finite() && y.is_finite() && deg.is_finite()) {
                return Err(ctx.error(span, "start.pose", "must be finite".to_owned()));
            }
            if !world.is_free(p, 0.0275) {
                return Err(ctx.error(
                    span,
                    "start.pose",
                    format!("({x}, {y}) is not free space for the robot"),
                ));
            }
            Some(Pose::new(x, y, deg.to_radians()))
        }
        None => None,
    };

    if let Some(rt) = &spec.random_triangles {
        let generated = random_triangles(rt, &world, explicit_start.as_ref(), ctx)?;
        world.obstacles.extend(generated);
    }

    world.start = match explicit_start {
        Some(p) => p,
        None => default_start(&world).ok_or_else(|| WorldError {
            file: ctx.file.to_path_buf(),
            line: None,
            column: None,
            key: Some("start".to_owned()),
            message: "no free place for the robot: give [start] pose".to_owned(),
        })?,
    };
    Ok(world)
}

/// The waves of `arena`'s walls: both keys with `wall_texture = "waves"` (its grey
/// staying in [0, 1]), neither with another texture.
fn wall_waves(
    spec: &Spanned<ArenaSpec>,
    grey: f64,
    ctx: &Ctx<'_>,
) -> Result<Option<Waves>, WorldError> {
    let arena = spec.get_ref();
    let (periods, amplitude) = (&arena.wall_waves, &arena.wall_wave_amplitude);
    if arena.wall_texture != WallTextureKind::Waves {
        if let Some((span, key)) = periods
            .as_ref()
            .map(|p| (p.span(), "arena.wall_waves"))
            .or_else(|| {
                amplitude
                    .as_ref()
                    .map(|a| (a.span(), "arena.wall_wave_amplitude"))
            })
        {
            return Err(ctx.error(span, key, "is only for wall_texture = \"waves\"".to_owned()));
        }
        return Ok(None);
    }
    let missing = |key: &str| {
        ctx.error(
            spec.span(),
            key,
            "wall_texture = \"waves\" needs it".to_owned(),
        )
    };
    let periods = periods
        .as_ref()
        .ok_or_else(|| missing("arena.wall_waves"))?;
    let amplitude = amplitude
        .as_ref()
        .ok_or_else(|| missing("arena.wall_wave_amplitude"))?;
    if *periods.get_ref() == 0 {
        return Err(ctx.error(
            periods.span(),
            "arena.wall_waves",
            "must be at least 1".to_owned(),
        ));
    }
    let a = *amplitude.get_ref();
    if !(a.is_finite() && a >= 0.0 && grey - a >= 0.0 && grey + a <= 1.0) {
        return Err(ctx.error(
            amplitude.span(),
            "arena.wall_wave_amplitude",
            format!("{a} about wall_grey {grey} leaves [0, 1]"),
        ));
    }
    Ok(Some(Waves {
        periods: *periods.get_ref(),
        amplitude: a,
    }))
}

fn make_stripes(perimeter: f64, seed: u64) -> Vec<Stripe> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut stripes = Vec::new();
    let mut s = 0.0;
    while s < perimeter {
        stripes.push(Stripe {
            start_m: s,
            grey: rng.random_range(0.05..0.95),
        });
        s += rng.random_range(0.01..0.08);
    }
    stripes
}

fn random_triangles(
    spec: &Spanned<RandomTrianglesSpec>,
    world: &World,
    start: Option<&Pose>,
    ctx: &Ctx<'_>,
) -> Result<Vec<Obstacle>, WorldError> {
    let rt = spec.get_ref();
    let (rmin, rmax) = ctx.range(&rt.size, "random_triangles.size", 1e-3, f64::INFINITY)?;
    let (hmin, hmax) = ctx.range(&rt.height, "random_triangles.height", 1e-3, f64::INFINITY)?;
    let (gmin, gmax) = ctx.range(&rt.grey, "random_triangles.grey", 0.0, 1.0)?;
    let clearance = *rt.clearance.get_ref();
    if !(clearance.is_finite() && clearance >= 0.0) {
        return Err(ctx.error(
            rt.clearance.span(),
            "random_triangles.clearance",
            format!("must be a non-negative number, got {clearance}"),
        ));
    }
    let count = *rt.count.get_ref() as usize;
    // Sequential random placement can paint itself into a corner; restart on a fresh
    // random stream of the same seed when it does (still deterministic for the seed).
    let mut best = 0;
    for attempt in 0..RESTARTS {
        let mut rng = ChaCha8Rng::seed_from_u64(rt.seed);
        rng.set_stream(attempt);
        match place_triangles(
            &mut rng,
            count,
            (rmin, rmax),
            (hmin, hmax),
            (gmin, gmax),
            clearance,
            world,
            start,
        ) {
            Ok(out) => return Ok(out),
            Err(placed) => best = best.max(placed),
        }
    }
    Err(ctx.error(
        spec.span(),
        "random_triangles",
        format!("placed at most {best} of {count} triangles: reduce count, size or clearance"),
    ))
}

/// Placement restarts before the generator gives up.
const RESTARTS: u64 = 64;
/// Tries per triangle within one placement.
const TRIES_PER_TRIANGLE: usize = 4000;

/// One placement attempt; `Err(n)` when only `n` triangles fitted.
#[allow(clippy::too_many_arguments)]
fn place_triangles(
    rng: &mut ChaCha8Rng,
    count: usize,
    (rmin, rmax): (f64, f64),
    (hmin, hmax): (f64, f64),
    (gmin, gmax): (f64, f64),
    clearance: f64,
    world: &World,
    start: Option<&Pose>,
) -> Result<Vec<Obstacle>, usize> {
    // Existing obstacles are kept clear of by their bounding circles.
    let mut discs: Vec<(Point2<f64>, f64)> = world
        .obstacles
        .iter()
        .map(Obstacle::bounding_circle)
        .collect();
    if let Some(s) = start {
        discs.push((s.position(), START_CLEARANCE_M));
    }
    let mut out = Vec::with_capacity(count);
    let mut tries = 0;
    while out.len() < count {
        tries += 1;
        if tries > TRIES_PER_TRIANGLE {
            return Err(out.len());
        }
        let r = rng.random_range(rmin..=rmax);
        let lo = r + clearance;
        if 2.0 * lo >= world.width_m || 2.0 * lo >= world.depth_m {
            continue;
        }
        let c = Point2::new(
            rng.random_range(lo..world.width_m - lo),
            rng.random_range(lo..world.depth_m - lo),
        );
        if discs
            .iter()
            .any(|(dc, dr)| (c - dc).norm() < r + dr + clearance)
        {
            continue;
        }
        let rot = rng.random_range(0.0..std::f64::consts::TAU);
        let vertices = (0..3)
            .map(|k| {
                let a =
                    rot + k as f64 * std::f64::consts::TAU / 3.0 + rng.random_range(-0.45..0.45);
                c + Vector2::new(a.cos(), a.sin()) * r
            })
            .collect();
        discs.push((c, r));
        out.push(Obstacle {
            vertices,
            height_m: rng.random_range(hmin..=hmax),
            grey: rng.random_range(gmin..=gmax),
        });
        tries = 0;
    }
    Ok(out)
}

/// The arena's centre if free, else the free grid point nearest to it.
fn default_start(world: &World) -> Option<Pose> {
    let centre = Point2::new(world.width_m / 2.0, world.depth_m / 2.0);
    if world.is_free(centre, START_CLEARANCE_M) {
        return Some(Pose::new(centre.x, centre.y, 0.0));
    }
    let step = world.diagonal_m() / 200.0;
    let mut best: Option<(f64, Point2<f64>)> = None;
    let nx = (world.width_m / step) as usize;
    let ny = (world.depth_m / step) as usize;
    for i in 0..=nx {
        for j in 0..=ny {
            let p = Point2::new(i as f64 * step, j as f64 * step);
            let d = (p - centre).norm();
            if best.is_none_or(|(bd, _)| d < bd) && world.is_free(p, START_CLEARANCE_M) {
                best = Some((d, p));
            }
        }
    }
    best.map(|(_, p)| Pose::new(p.x, p.y, 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[arena]
width = 1.0
depth = 1.0
wall_height = 0.3
wall_grey = 0.5
wall_texture = "stripes"
texture_seed = 3
floor_grey = 0.25
sky_grey = 0.9
"#;

    fn parse(extra: &str) -> Result<World, WorldError> {
        World::parse(&format!("{MINIMAL}{extra}"), Path::new("w.toml"))
    }

    #[test]
    fn minimal_world_parses_with_centre_start() {
        let w = parse("").expect("valid world");
        assert_eq!(w.start, Pose::new(0.5, 0.5, 0.0));
        assert!(!w.stripes.is_empty());
        assert!((w.diagonal_m() - 2f64.sqrt()).abs() < 1e-12);
    }

    /// `MINIMAL` with its walls painted `texture` and the arena keys `keys` added.
    fn walls(texture: &str, keys: &str) -> Result<World, WorldError> {
        let text = MINIMAL.replace(
            "wall_texture = \"stripes\"",
            &format!("wall_texture = \"{texture}\"\n{keys}"),
        );
        World::parse(&text, Path::new("w.toml"))
    }

    #[test]
    fn waves_vary_the_wall_grey_by_a_sine_round_the_perimeter() {
        let w = walls("waves", "wall_waves = 2\nwall_wave_amplitude = 0.4").expect("valid");
        assert!(w.stripes.is_empty());
        let per = w.perimeter_m();
        // Two periods round 4 m: a crest every 2 m, starting 0.5 m along.
        for (s, want) in [(0.0, 0.5), (0.5, 0.9), (1.0, 0.5), (1.5, 0.1), (2.5, 0.9)] {
            assert!(
                (w.wall_grey_at(s) - want).abs() < 1e-12,
                "at {s}: {}",
                w.wall_grey_at(s)
            );
        }
        assert!((w.wall_grey_at(per) - w.wall_grey_at(0.0)).abs() < 1e-12);
    }

    #[test]
    fn waves_need_both_keys_within_grey_and_only_with_their_texture() {
        let e = walls("waves", "wall_waves = 2").expect_err("no amplitude");
        assert_eq!(e.key.as_deref(), Some("arena.wall_wave_amplitude"));
        assert!(e.to_string().contains("needs it"), "{e}");
        let e = walls("waves", "wall_waves = 0\nwall_wave_amplitude = 0.1").expect_err("0 waves");
        assert_eq!(e.key.as_deref(), Some("arena.wall_waves"));
        let e = walls("waves", "wall_waves = 1\nwall_wave_amplitude = 0.6").expect_err("too loud");
        assert_eq!(e.key.as_deref(), Some("arena.wall_wave_amplitude"));
        assert!(e.to_string().contains("leaves [0, 1]"), "{e}");
        let e = walls("plain", "wall_waves = 1").expect_err("waves on plain walls");
        assert_eq!(e.key.as_deref(), Some("arena.wall_waves"));
        assert_eq!(e.line, Some(8));
        let plain = walls("plain", "").expect("plain");
        assert_eq!(plain.waves, None);
        assert_eq!(plain.wall_grey_at(1.3), 0.5);
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let e = parse("\n[[obstacle]]\nvertices = [[0.1,0.1],[0.2,0.1],[0.1,0.2]]\nheight = 0.1\ngrey = 0.5\ncolour = 3\n")
            .expect_err("unknown key");
        assert_eq!(e.key.as_deref(), Some("colour"));
        assert_eq!(e.line, Some(16));
        let s = e.to_string();
        assert!(s.starts_with("w.toml:16:1: key `colour`"), "{s}");
        assert!(!s.contains('\n'));
    }

    #[test]
    fn two_vertex_polygon_is_rejected() {
        let e =
            parse("\n[[obstacle]]\nvertices = [[0.1,0.1],[0.2,0.1]]\nheight = 0.1\ngrey = 0.5\n")
                .expect_err("two vertices");
        assert_eq!(e.key.as_deref(), Some("obstacle[0].vertices"));
        assert_eq!(e.line, Some(13));
        assert!(e.message.contains("at least 3 vertices"));
    }

    #[test]
    fn broken_toml_names_the_line() {
        let e = World::parse("[arena\nwidth = 1", Path::new("b.toml")).expect_err("broken");
        assert_eq!(e.line, Some(1));
        assert!(!e.to_string().contains('\n'));
    }

    #[test]
    fn self_crossing_polygon_and_bad_grey_are_rejected() {
        let e = parse(
            "\n[[obstacle]]\nvertices = [[0.1,0.1],[0.3,0.3],[0.3,0.1],[0.1,0.3]]\nheight = 0.1\ngrey = 0.5\n",
        )
        .expect_err("bow tie");
        assert!(e.message.contains("simple"), "{e}");
        let e = parse("\n[[obstacle]]\nvertices = [[0.1,0.1],[0.2,0.1],[0.1,0.2]]\nheight = 0.1\ngrey = 1.5\n")
            .expect_err("grey");
        assert_eq!(e.key.as_deref(), Some("obstacle[0].grey"));
    }

    #[test]
    fn random_triangles_are_deterministic_and_clear() {
        let rt = "\n[random_triangles]\ncount = 10\nseed = 7\nsize = [0.05, 0.12]\nheight = [0.05, 0.2]\ngrey = [0.1, 0.9]\nclearance = 0.08\n";
        let a = parse(rt).expect("world");
        let b = parse(rt).expect("world");
        assert_eq!(a, b);
        assert_eq!(a.obstacles.len(), 10);
        assert!(a.is_free(a.start.position(), 0.0275));
        for (i, o) in a.obstacles.iter().enumerate() {
            for v in &o.vertices {
                assert!(v.x > 0.0 && v.y > 0.0 && v.x < 1.0 && v.y < 1.0);
            }
            for p in a.obstacles.iter().skip(i + 1) {
                // Convex polygons that do not overlap are nearest at a vertex of one.
                let gap = o
                    .vertices
                    .iter()
                    .map(|v| p.boundary_distance(*v))
                    .chain(p.vertices.iter().map(|v| o.boundary_distance(*v)))
                    .fold(f64::INFINITY, f64::min);
                assert!(gap >= 0.08 - 1e-9, "gap {gap}");
                assert!(o.vertices.iter().all(|v| !p.contains(*v)));
            }
        }
    }

    #[test]
    fn impossible_triangle_count_is_an_error_not_a_hang() {
        let e = parse("\n[random_triangles]\ncount = 500\nseed = 1\nsize = [0.1, 0.15]\nheight = [0.05, 0.2]\ngrey = [0.1, 0.9]\nclearance = 0.08\n")
            .expect_err("too many");
        assert_eq!(e.key.as_deref(), Some("random_triangles"));
    }

    #[test]
    fn wall_texture_lookup_follows_the_stripes() {
        let w = parse("").expect("world");
        for pair in w.stripes.windows(2) {
            let mid = 0.5 * (pair[0].start_m + pair[1].start_m);
            assert_eq!(w.wall_grey_at(mid), pair[0].grey);
        }
        assert_eq!(w.perimeter_coordinate(Point2::new(0.3, 0.0)), 0.3);
        assert_eq!(w.perimeter_coordinate(Point2::new(1.0, 0.4)), 1.4);
        assert!((w.perimeter_coordinate(Point2::new(0.3, 1.0)) - 2.7).abs() < 1e-12);
        assert!((w.perimeter_coordinate(Point2::new(0.0, 0.25)) - 3.75).abs() < 1e-12);
    }

    mod never_panics {
        use super::*;
        use proptest::prelude::*;

        const VALID: &str = include_str!("../../worlds/triangles.toml");

        proptest! {
            #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

            #[test]
            fn on_a_mangled_world_file(pos in 0usize..VALID.len(), len in 0usize..12, junk in "[ -~\n]{0,8}") {
                let mut text = VALID.to_owned();
                let a = pos.min(text.len());
                let b = (a + len).min(text.len());
                if text.is_char_boundary(a) && text.is_char_boundary(b) {
                    text.replace_range(a..b, &junk);
                }
                let _ = World::parse(&text, Path::new("m.toml"));
            }

            #[test]
            fn on_any_numbers(
                w in -2.0f64..3.0, d in -2.0f64..3.0, g in -0.5f64..1.5,
                count in 0u32..20, r0 in -0.1f64..0.6, r1 in -0.1f64..0.6, clear in -0.1f64..0.3,
                x in -1.0f64..3.0, y in -1.0f64..3.0,
            ) {
                let text = format!(
                    "[arena]\nwidth = {w}\ndepth = {d}\nwall_height = 0.3\nwall_grey = {g}\n\
                     wall_texture = \"stripes\"\nfloor_grey = 0.2\nsky_grey = 0.9\n\
                     [[obstacle]]\nvertices = [[{x}, {y}], [0.5, 0.1], [0.6, 0.2]]\nheight = 0.1\ngrey = 0.5\n\
                     [random_triangles]\ncount = {count}\nseed = 1\nsize = [{r0}, {r1}]\n\
                     height = [0.05, 0.2]\ngrey = [0.1, 0.9]\nclearance = {clear}\n"
                );
                if let Ok(world) = World::parse(&text, Path::new("n.toml")) {
                    prop_assert!(world.width_m > 0.0 && world.depth_m > 0.0);
                    prop_assert!(world.is_free(world.start.position(), 0.0275));
                }
            }
        }
    }
}
