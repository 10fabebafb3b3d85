//! The conical-mirror camera's geometry, shared by whatever makes camera images (the
//! simulator, the V4L2 driver's configuration) and whatever reads them (unwarping).
//!
//! The camera looks up into a cone; the image holds the panorama as an annulus about the
//! mirror centre. Elevation is linear in radius: `inner_elevation_deg` at
//! `inner_radius_px`, `outer_elevation_deg` at `outer_radius_px`. The robot's heading is
//! image-up (−y); because the camera sees the world in a mirror, a bearing θ
//! counter-clockwise from the heading appears at the image angle θ *clockwise* from up:
//! pixel `(cx + r sin θ, cy − r cos θ)`.

use serde::{Deserialize, Serialize};

/// Elevations of the four circles unwarping samples, degrees: 2.5° apart about the
/// horizon, as the paper's robot did. The ideal ring averages the same band.
pub const RING_CIRCLE_ELEVATIONS_DEG: [f64; 4] = [-3.75, -1.25, 1.25, 3.75];

/// Where the panorama sits in the camera image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorCalibration {
    /// Mirror centre, x, pixels.
    pub centre_x_px: f64,
    /// Mirror centre, y, pixels.
    pub centre_y_px: f64,
    /// Radius of the inner edge of the panorama, pixels.
    pub inner_radius_px: f64,
    /// Radius of the outer edge of the panorama, pixels.
    pub outer_radius_px: f64,
    /// Elevation seen at the inner edge, degrees (negative: below the horizon).
    pub inner_elevation_deg: f64,
    /// Elevation seen at the outer edge, degrees.
    pub outer_elevation_deg: f64,
}

impl MirrorCalibration {
    /// The default calibration for a square image of `size` pixels: the panorama fills
    /// the image from 10 % to 47 % of its width in radius, elevations −30°…+10°.
    pub fn for_square_image(size: u32) -> MirrorCalibration {
        let s = f64::from(size);
        MirrorCalibration {
            centre_x_px: (s - 1.0) / 2.0,
            centre_y_px: (s - 1.0) / 2.0,
            inner_radius_px: 0.094 * s,
            outer_radius_px: 0.469 * s,
            inner_elevation_deg: -30.0,
            outer_elevation_deg: 10.0,
        }
    }

    /// Radius (pixels) at which elevation `elevation_deg` appears.
    pub fn radius_of(&self, elevation_deg: f64) -> f64 {
        let f = (elevation_deg - self.inner_elevation_deg)
            / (self.outer_elevation_deg - self.inner_elevation_deg);
        self.inner_radius_px + f * (self.outer_radius_px - self.inner_radius_px)
    }

    /// Elevation (degrees) seen at radius `radius_px`.
    pub fn elevation_of(&self, radius_px: f64) -> f64 {
        let f = (radius_px - self.inner_radius_px) / (self.outer_radius_px - self.inner_radius_px);
        self.inner_elevation_deg + f * (self.outer_elevation_deg - self.inner_elevation_deg)
    }

    /// Image point (x, y) where bearing `bearing_rad` (counter-clockwise from the heading)
    /// at elevation `elevation_deg` appears.
    pub fn pixel_of(&self, bearing_rad: f64, elevation_deg: f64) -> (f64, f64) {
        let r = self.radius_of(elevation_deg);
        (
            self.centre_x_px + r * bearing_rad.sin(),
            self.centre_y_px - r * bearing_rad.cos(),
        )
    }

    /// Bearing (rad, counter-clockwise from the heading, in [0, 2π)) and elevation
    /// (degrees) seen at image point (x, y).
    pub fn direction_of(&self, x: f64, y: f64) -> (f64, f64) {
        let dx = x - self.centre_x_px;
        let dy = self.centre_y_px - y;
        let bearing = dx.atan2(dy).rem_euclid(std::f64::consts::TAU);
        (bearing, self.elevation_of(dx.hypot(dy)))
    }

    /// Checks that the calibration describes a usable annulus inside a `width`×`height`
    /// image; the error says what is wrong.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), String> {
        let all = [
            self.centre_x_px,
            self.centre_y_px,
            self.inner_radius_px,
            self.outer_radius_px,
            self.inner_elevation_deg,
            self.outer_elevation_deg,
        ];
        if all.iter().any(|v| !v.is_finite()) {
            return Err("mirror calibration has a non-finite value".into());
        }
        if !(0.0 <= self.inner_radius_px && self.inner_radius_px < self.outer_radius_px) {
            return Err(format!(
                "mirror radii must satisfy 0 <= inner < outer, got {} and {}",
                self.inner_radius_px, self.outer_radius_px
            ));
        }
        if self.inner_elevation_deg >= self.outer_elevation_deg {
            return Err("mirror inner elevation must be below the outer one".into());
        }
        let (w, h) = (f64::from(width), f64::from(height));
        if self.centre_x_px - self.outer_radius_px < -0.5
            || self.centre_y_px - self.outer_radius_px < -0.5
            || self.centre_x_px + self.outer_radius_px > w - 0.5
            || self.centre_y_px + self.outer_radius_px > h - 0.5
        {
            return Err(format!(
                "the mirror annulus (outer radius {} px) does not fit a {width}x{height} image",
                self.outer_radius_px
            ));
        }
        if RING_CIRCLE_ELEVATIONS_DEG
            .iter()
            .any(|&e| e < self.inner_elevation_deg || e > self.outer_elevation_deg)
        {
            return Err("the mirror does not see the horizon band the ring is sampled from".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_and_direction_are_inverse() {
        let m = MirrorCalibration::for_square_image(256);
        m.validate(256, 256).expect("default fits");
        for &(b, e) in &[(0.3, -10.0), (2.0, 5.0), (5.5, -25.0)] {
            let (x, y) = m.pixel_of(b, e);
            let (b2, e2) = m.direction_of(x, y);
            assert!((b - b2).abs() < 1e-9 && (e - e2).abs() < 1e-9);
        }
        // The heading is image-up; a bearing to the left appears on the image's right.
        let (x, y) = m.pixel_of(0.0, 0.0);
        assert!(y < m.centre_y_px && (x - m.centre_x_px).abs() < 1e-9);
        let (x, _) = m.pixel_of(std::f64::consts::FRAC_PI_2, 0.0);
        assert!(x > m.centre_x_px);
    }

    #[test]
    fn bad_calibrations_are_named() {
        let mut m = MirrorCalibration::for_square_image(256);
        m.outer_radius_px = 300.0;
        assert!(m.validate(256, 256).is_err());
        let mut m = MirrorCalibration::for_square_image(256);
        m.inner_elevation_deg = 20.0;
        assert!(m.validate(256, 256).is_err());
    }
}
