//! Plane geometry shared by the world, the ray caster and the body.

use nalgebra::{Point2, Vector2};

/// A pose in the arena: position in metres and heading in radians (counter-clockwise
/// from the x axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, rad.
    pub heading_rad: f64,
}

impl Pose {
    /// A pose from its parts.
    pub const fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Pose {
        Pose {
            x_m,
            y_m,
            heading_rad,
        }
    }

    /// The position as a point.
    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x_m, self.y_m)
    }

    /// Unit vector along the heading.
    pub fn forward(&self) -> Vector2<f64> {
        Vector2::new(self.heading_rad.cos(), self.heading_rad.sin())
    }
}

/// Wraps an angle to [0, 2π).
pub fn wrap_tau(a: f64) -> f64 {
    a.rem_euclid(std::f64::consts::TAU)
}

pub use vg_interfaces::wrap_pi;

/// A line segment from `a` to `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Start point.
    pub a: Point2<f64>,
    /// End point.
    pub b: Point2<f64>,
}

impl Segment {
    /// The segment from `a` to `b`.
    pub const fn new(a: Point2<f64>, b: Point2<f64>) -> Segment {
        Segment { a, b }
    }

    /// Distance along the ray `origin + t·dir` (`dir` a unit vector) at which it crosses
    /// this segment, if it does for some t ≥ 0.
    pub fn ray_hit(&self, origin: Point2<f64>, dir: Vector2<f64>) -> Option<f64> {
        let e = self.b - self.a;
        let denom = cross(dir, e);
        if denom.abs() < 1e-15 {
            return None;
        }
        let w = self.a - origin;
        let t = cross(w, e) / denom;
        let u = cross(w, dir) / denom;
        (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
    }

    /// The point of the segment nearest to `p`.
    pub fn closest_point(&self, p: Point2<f64>) -> Point2<f64> {
        let e = self.b - self.a;
        let len2 = e.norm_squared();
        if len2 == 0.0 {
            return self.a;
        }
        let u = ((p - self.a).dot(&e) / len2).clamp(0.0, 1.0);
        self.a + e * u
    }

    /// Euclidean distance from `p` to the segment.
    pub fn distance_to(&self, p: Point2<f64>) -> f64 {
        (p - self.closest_point(p)).norm()
    }

    /// Whether two segments intersect (touching counts).
    pub fn intersects(&self, other: &Segment) -> bool {
        let d1 = orient(other.a, other.b, self.a);
        let d2 = orient(other.a, other.b, self.b);
        let d3 = orient(self.a, self.b, other.a);
        let d4 = orient(self.a, self.b, other.b);
        if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
            && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
        {
            return true;
        }
        let on = |s: &Segment, p: Point2<f64>, d: f64| d == 0.0 && s.distance_to(p) < 1e-12;
        on(other, self.a, d1)
            || on(other, self.b, d2)
            || on(self, other.a, d3)
            || on(self, other.b, d4)
    }
}

/// z component of the cross product of two plane vectors.
pub fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

fn orient(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    cross(b - a, c - a)
}

/// Signed area of a polygon (positive when counter-clockwise).
pub fn polygon_signed_area(pts: &[Point2<f64>]) -> f64 {
    let n = pts.len();
    0.5 * (0..n)
        .map(|i| cross(pts[i].coords, pts[(i + 1) % n].coords))
        .sum::<f64>()
}

/// Whether a closed polygon is simple: no two non-adjacent edges meet, and no vertex
/// repeats.
pub fn polygon_is_simple(pts: &[Point2<f64>]) -> bool {
    let n = pts.len();
    if n < 3 {
        return false;
    }
    let edge = |i: usize| Segment::new(pts[i], pts[(i + 1) % n]);
    for i in 0..n {
        for j in (i + 1)..n {
            if pts[i] == pts[j] {
                return false;
            }
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if !adjacent && edge(i).intersects(&edge(j)) {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_segment_at_the_right_distance() {
        let s = Segment::new(Point2::new(1.0, -1.0), Point2::new(1.0, 1.0));
        let t = s.ray_hit(Point2::new(0.0, 0.0), Vector2::new(1.0, 0.0));
        assert_eq!(t, Some(1.0));
        let d = Vector2::new(1.0, 1.0).normalize();
        let t = s.ray_hit(Point2::new(0.0, 0.0), d).expect("hits the end");
        assert!((t - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(
            s.ray_hit(Point2::new(0.0, 0.0), Vector2::new(-1.0, 0.0)),
            None
        );
    }

    #[test]
    fn simple_polygons_and_bow_ties() {
        let square = [
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(0.0, 1.0),
        ];
        assert!(polygon_is_simple(&square));
        assert_eq!(polygon_signed_area(&square), 1.0);
        let bow = [square[0], square[2], square[1], square[3]];
        assert!(!polygon_is_simple(&bow));
    }

    #[test]
    fn angle_wrapping() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_tau(-0.5) - (std::f64::consts::TAU - 0.5)).abs() < 1e-12);
    }
}
