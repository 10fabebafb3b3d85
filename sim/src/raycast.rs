//! The 2.5-D ray caster.
//!
//! Obstacles are prisms of their height, the arena is closed by walls of `wall_height`,
//! below is the floor and above the sky. A viewing ray is given by its azimuth (world
//! frame, counter-clockwise from the x axis) and its elevation above the horizontal; it
//! starts at the camera, `camera_height_m` above the floor.
//!
//! Casting is split in two so that images are cheap: [`Caster::column`] intersects the
//! vertical plane of one azimuth with the world once (the obstacle intervals along it and
//! the wall behind), and [`Column::shade`] then answers any number of elevations in that
//! plane with a few comparisons each.

use nalgebra::{Point2, Vector2};

use crate::geometry::Segment;
use crate::world::World;

/// What a viewing ray ends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// The floor.
    Floor,
    /// A vertical face of obstacle `index`.
    Face(usize),
    /// The flat top of obstacle `index`.
    Top(usize),
    /// The arena wall at perimeter coordinate `s` (m).
    Wall(f64),
    /// Above the walls.
    Sky,
}

/// Where a viewing ray ends: the surface, the horizontal distance to it and its grey.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The surface hit.
    pub surface: Surface,
    /// Horizontal distance from the camera, m (infinite for the sky).
    pub distance_m: f64,
    /// Grey value seen, in [0, 1].
    pub grey: f64,
}

/// One obstacle's stretch along a column: the ray is inside it from `r_in` to `r_out`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Interval {
    r_in: f64,
    r_out: f64,
    height: f64,
    grey: f64,
    obstacle: u32,
}

/// The world cut along the vertical plane of one azimuth (see the module docs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Column {
    intervals: Vec<Interval>,
    wall_r: f64,
    wall_s: f64,
    wall_grey: f64,
    wall_height: f64,
    floor_grey: f64,
    sky_grey: f64,
    camera_height: f64,
}

impl Column {
    /// Horizontal distance to the wall along this column, m.
    pub fn wall_distance_m(&self) -> f64 {
        self.wall_r
    }

    /// Distance at which the column first enters an obstacle, if any, m.
    pub fn first_obstacle_m(&self) -> Option<f64> {
        self.intervals.first().map(|iv| iv.r_in)
    }

    /// What the ray of elevation `tan_el` (the tangent of the elevation) sees.
    pub fn hit(&self, tan_el: f64) -> Hit {
        let ((surface, grey), i) = self.surface(tan_el, 0);
        let h = self.camera_height;
        let distance_m = match surface {
            Surface::Floor => -h / tan_el,
            Surface::Face(_) => self.intervals[i].r_in,
            Surface::Top(_) => (self.intervals[i].height - h) / tan_el,
            Surface::Wall(_) => self.wall_r,
            Surface::Sky => f64::INFINITY,
        };
        Hit {
            surface,
            distance_m,
            grey,
        }
    }

    /// The surface and grey seen at `tan_el`, starting the search at interval `from`;
    /// also returns the first interval not passed over, where a search for any higher
    /// elevation may start.
    ///
    /// Every test is a height comparison at a known distance, so there is no division:
    /// the ray is below the floor before entering an interval when z(r_in) ≤ 0, meets
    /// the face when z(r_in) ≤ height, and the top when it is below the top at r_out.
    /// Once a ray passes over an obstacle, every higher ray does too (heights only grow
    /// with elevation along a column), which is what makes the ascending walk valid.
    #[inline]
    fn surface(&self, tan_el: f64, from: usize) -> ((Surface, f64), usize) {
        let h = self.camera_height;
        let mut i = from;
        while let Some(iv) = self.intervals.get(i) {
            let z_in = h + iv.r_in * tan_el;
            if z_in <= 0.0 {
                return ((Surface::Floor, self.floor_grey), i);
            }
            if z_in <= iv.height {
                return ((Surface::Face(iv.obstacle as usize), iv.grey), i);
            }
            if h + iv.r_out * tan_el <= iv.height {
                return ((Surface::Top(iv.obstacle as usize), iv.grey), i);
            }
            i += 1;
        }
        let z_wall = h + self.wall_r * tan_el;
        let s = if z_wall <= 0.0 {
            (Surface::Floor, self.floor_grey)
        } else if z_wall <= self.wall_height {
            (Surface::Wall(self.wall_s), self.wall_grey)
        } else {
            (Surface::Sky, self.sky_grey)
        };
        (s, i)
    }

    /// Grey value seen at elevation `tan_el`.
    #[inline]
    pub fn shade(&self, tan_el: f64) -> f64 {
        self.surface(tan_el, 0).0.1
    }

    /// Greys seen at the elevations `tan_els`, which must be in ascending order; `emit`
    /// gets each one's position in `tan_els` and its grey. The hot path of rendering: one
    /// walk front to back, as in height-field renderers.
    #[inline]
    pub fn shade_ascending(&self, tan_els: &[f64], mut emit: impl FnMut(usize, f64)) {
        let mut from = 0;
        for (k, &t) in tan_els.iter().enumerate() {
            let ((_, grey), next) = self.surface(t, from);
            from = next;
            emit(k, grey);
        }
    }

    /// [`Column::shade_ascending`] by runs: `emit` gets each stretch of `tan_els`
    /// (ascending) that sees one surface, and its grey, in order — the same greys for
    /// the same elevations, bit for bit, found with a few tests a run instead of a few a
    /// ray.
    ///
    /// Each test of the walk (`Column::surface`) is `h + r · t ≤ c` with r ≥ 0
    /// (distances along the ray), which holds for the small elevations and fails from
    /// one elevation up:
    /// rounding is monotone, so it flips once along ascending `t`. A run therefore ends
    /// where the test that started it first fails, found by galloping and bisection on
    /// the very expression the walk evaluates; and the tests before it in the walk's
    /// order fail for the whole run, as they failed at its first elevation.
    pub fn shade_runs(&self, tan_els: &[f64], mut emit: impl FnMut(std::ops::Range<usize>, f64)) {
        let h = self.camera_height;
        let n = tan_els.len();
        let mut k = 0;
        let mut i = 0;
        while k < n {
            let t = tan_els[k];
            // The test that holds at t, and the grey it gives; None: passed over.
            let (r, limit, grey) = match self.intervals.get(i) {
                Some(iv) => {
                    if h + iv.r_in * t <= 0.0 {
                        (iv.r_in, 0.0, self.floor_grey)
                    } else if h + iv.r_in * t <= iv.height {
                        (iv.r_in, iv.height, iv.grey)
                    } else if h + iv.r_out * t <= iv.height {
                        (iv.r_out, iv.height, iv.grey)
                    } else {
                        i += 1;
                        continue;
                    }
                }
                None => {
                    let z = h + self.wall_r * t;
                    if z <= 0.0 {
                        (self.wall_r, 0.0, self.floor_grey)
                    } else if z <= self.wall_height {
                        (self.wall_r, self.wall_height, self.wall_grey)
                    } else {
                        emit(k..n, self.sky_grey);
                        return;
                    }
                }
            };
            let end = run_end(tan_els, k, |t| h + r * t <= limit);
            emit(k..end, grey);
            k = end;
        }
    }
}

/// The first index after `k` at which `holds` fails (`tan_els.len()` if none), given
/// that it holds at `k` and, once failed, fails for every later (ascending) elevation.
#[inline]
fn run_end(tan_els: &[f64], k: usize, holds: impl Fn(f64) -> bool) -> usize {
    let n = tan_els.len();
    // Gallop: `lo` holds, `hi` fails or is the end.
    let (mut lo, mut step) = (k, 1);
    let mut hi = loop {
        let probe = lo + step;
        if probe >= n {
            break n;
        }
        if !holds(tan_els[probe]) {
            break probe;
        }
        lo = probe;
        step *= 2;
    };
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if holds(tan_els[mid]) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

#[derive(Debug, Clone)]
struct ObstacleGeom {
    centre: Point2<f64>,
    radius: f64,
    edges: Vec<Segment>,
    height: f64,
    grey: f64,
}

/// Casts viewing rays in one world.
#[derive(Debug, Clone)]
pub struct Caster {
    world: World,
    obstacles: Vec<ObstacleGeom>,
}

impl Caster {
    /// A caster for `world`.
    pub fn new(world: World) -> Caster {
        let obstacles = world
            .obstacles
            .iter()
            .map(|o| {
                let n = o.vertices.len() as f64;
                let c = Point2::from(
                    o.vertices
                        .iter()
                        .fold(Vector2::zeros(), |acc, v| acc + v.coords)
                        / n,
                );
                let radius = o
                    .vertices
                    .iter()
                    .map(|v| (v - c).norm())
                    .fold(0.0, f64::max);
                ObstacleGeom {
                    centre: c,
                    radius,
                    edges: o.edges().collect(),
                    height: o.height_m,
                    grey: o.grey,
                }
            })
            .collect();
        Caster { world, obstacles }
    }

    /// The world this caster sees.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Cuts the world along the azimuth `azimuth_rad` from `origin`, into `out` (reused to
    /// avoid allocation).
    pub fn column_into(
        &self,
        origin: Point2<f64>,
        azimuth_rad: f64,
        camera_height_m: f64,
        out: &mut Column,
    ) {
        let dir = Vector2::new(azimuth_rad.cos(), azimuth_rad.sin());
        let w = &self.world;
        out.intervals.clear();
        out.camera_height = camera_height_m;
        out.wall_height = w.wall_height_m;
        out.floor_grey = w.floor_grey;
        out.sky_grey = w.sky_grey;

        let tx = if dir.x > 1e-12 {
            (w.width_m - origin.x) / dir.x
        } else if dir.x < -1e-12 {
            -origin.x / dir.x
        } else {
            f64::INFINITY
        };
        let ty = if dir.y > 1e-12 {
            (w.depth_m - origin.y) / dir.y
        } else if dir.y < -1e-12 {
            -origin.y / dir.y
        } else {
            f64::INFINITY
        };
        out.wall_r = tx.min(ty).max(0.0);
        out.wall_s = w.perimeter_coordinate(origin + dir * out.wall_r);
        out.wall_grey = w.wall_grey_at(out.wall_s);

        let mut hits: [f64; 16] = [0.0; 16];
        for (idx, ob) in self.obstacles.iter().enumerate() {
            // Bounding-circle rejection: most obstacles are nowhere near most rays.
            let oc = ob.centre - origin;
            let along = oc.dot(&dir);
            let perp2 = oc.norm_squared() - along * along;
            if perp2 > ob.radius * ob.radius || along < -ob.radius {
                continue;
            }
            let mut n = 0;
            for e in &ob.edges {
                if let Some(t) = e.ray_hit(origin, dir)
                    && n < hits.len()
                {
                    hits[n] = t;
                    n += 1;
                }
            }
            if n == 0 {
                continue;
            }
            let hs = &mut hits[..n];
            hs.sort_unstable_by(f64::total_cmp);
            // A ray through a vertex reports both edges; merge near-equal crossings.
            let mut merged: [f64; 16] = [0.0; 16];
            let mut m = 0;
            for &t in hs.iter() {
                if m == 0 || t - merged[m - 1] > 1e-9 {
                    merged[m] = t;
                    m += 1;
                }
            }
            if m == 1 {
                // Grazing a vertex: an interval of zero length still occludes that ray.
                merged[1] = merged[0];
                m = 2;
            }
            for pair in merged[..m].chunks_exact(2) {
                out.intervals.push(Interval {
                    r_in: pair[0],
                    r_out: pair[1],
                    height: ob.height,
                    grey: ob.grey,
                    obstacle: idx as u32,
                });
            }
        }
        out.intervals
            .sort_unstable_by(|a, b| a.r_in.total_cmp(&b.r_in));
    }

    /// The column of one azimuth, freshly allocated.
    pub fn column(&self, origin: Point2<f64>, azimuth_rad: f64, camera_height_m: f64) -> Column {
        let mut c = Column::default();
        self.column_into(origin, azimuth_rad, camera_height_m, &mut c);
        c
    }

    /// What one viewing ray sees.
    pub fn cast(
        &self,
        origin: Point2<f64>,
        camera_height_m: f64,
        azimuth_rad: f64,
        elevation_rad: f64,
    ) -> Hit {
        self.column(origin, azimuth_rad, camera_height_m)
            .hit(elevation_rad.tan())
    }

    /// Horizontal distance from `origin` to the nearest wall or obstacle face along
    /// `azimuth_rad`, ignoring heights: what a proximity sensor on the floor sees.
    pub fn range_m(&self, origin: Point2<f64>, azimuth_rad: f64) -> f64 {
        let c = self.column(origin, azimuth_rad, 0.0);
        c.first_obstacle_m().map_or(c.wall_r, |r| r.min(c.wall_r))
    }

    /// Grey of obstacle `index`.
    pub fn obstacle_grey(&self, index: usize) -> f64 {
        self.obstacles.get(index).map_or(0.0, |o| o.grey)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn world(obstacles: &str) -> World {
        let text = format!(
            r#"
[arena]
width = 1.0
depth = 1.0
wall_height = 0.3
wall_grey = 0.5
wall_texture = "plain"
floor_grey = 0.25
sky_grey = 0.9
{obstacles}
"#
        );
        World::parse(&text, Path::new("t.toml")).expect("test world")
    }

    const H: f64 = 0.05;

    #[test]
    fn distance_to_a_wall_along_a_ray() {
        let c = Caster::new(world(""));
        let o = Point2::new(0.3, 0.5);
        let hit = c.cast(o, H, 0.0, 0.0);
        assert_eq!(hit.surface, Surface::Wall(1.5));
        assert!((hit.distance_m - 0.7).abs() < 1e-12);
        // 45° up-left to the wall x = 0 from (0.3, 0.5) meets y = 0.8 after 0.3·√2.
        let hit = c.cast(o, H, 0.75 * std::f64::consts::PI, 0.0);
        assert!((hit.distance_m - 0.3 * 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(hit.grey, 0.5);
        // The wall's top edge from 0.7 m: atan((0.3 − 0.05) / 0.7).
        let top = ((0.3 - H) / 0.7f64).atan();
        assert!(matches!(
            c.cast(o, H, 0.0, top - 1e-6).surface,
            Surface::Wall(_)
        ));
        assert_eq!(c.cast(o, H, 0.0, top + 1e-6).surface, Surface::Sky);
        // The floor is met where the ray drops the camera height: h / tan 30°.
        let hit = c.cast(o, H, 0.0, -30f64.to_radians());
        assert_eq!(hit.surface, Surface::Floor);
        assert!((hit.distance_m - H / 30f64.to_radians().tan()).abs() < 1e-12);
    }

    #[test]
    fn obstacle_top_edge_appears_at_the_computed_elevation() {
        // A square face 0.3 m ahead, 0.08 m tall: its top edge at atan(0.03 / 0.3).
        let c = Caster::new(world(
            "[[obstacle]]\nvertices = [[0.6,0.4],[0.7,0.4],[0.7,0.6],[0.6,0.6]]\nheight = 0.08\ngrey = 0.8\n",
        ));
        let o = Point2::new(0.3, 0.5);
        let edge = (0.03f64 / 0.3).atan();
        let below = c.cast(o, H, 0.0, edge - 1e-6);
        assert_eq!(below.surface, Surface::Face(0));
        assert!((below.distance_m - 0.3).abs() < 1e-12);
        assert_eq!(below.grey, 0.8);
        let above = c.cast(o, H, 0.0, edge + 1e-6);
        assert!(matches!(above.surface, Surface::Wall(_)), "{above:?}");
        // A camera above the prism sees its top when looking down over the front edge.
        let high = 0.12;
        let look = -((high - 0.08) / 0.35f64).atan();
        let hit = c.cast(o, high, 0.0, look);
        assert_eq!(hit.surface, Surface::Top(0));
        assert!((hit.distance_m - 0.35).abs() < 1e-9);
    }

    #[test]
    fn a_near_obstacle_occludes_a_far_one() {
        let c = Caster::new(world(
            "[[obstacle]]\nvertices = [[0.7,0.4],[0.8,0.4],[0.8,0.6],[0.7,0.6]]\nheight = 0.2\ngrey = 0.9\n\
             [[obstacle]]\nvertices = [[0.4,0.45],[0.45,0.45],[0.45,0.55],[0.4,0.55]]\nheight = 0.1\ngrey = 0.1\n",
        ));
        let o = Point2::new(0.2, 0.5);
        let hit = c.cast(o, H, 0.0, 0.0);
        assert_eq!(hit.surface, Surface::Face(1));
        assert!((hit.distance_m - 0.2).abs() < 1e-12);
        // Over the near one (top edge at atan(0.05 / 0.2)) the far one, 0.2 m tall, shows.
        let over = (0.05f64 / 0.2).atan() + 0.01;
        assert_eq!(c.cast(o, H, 0.0, over).surface, Surface::Face(0));
        assert!((c.range_m(o, 0.0) - 0.2).abs() < 1e-12);
    }
}
