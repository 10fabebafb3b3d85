//! Exploration rules (the paper's "local exploration strategies"), selectable and
//! combinable: `brownian`, `kinesis`, `fixed:<deg>`, `open-angle`, `max-links:<n>`,
//! `nonlinks`, joined with `+`; `default` is the combination that works best.

use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A combination of exploration rules.
#[derive(Debug, Clone, PartialEq)]
pub struct Strategy {
    /// The spec it was parsed from.
    pub spec: String,
    /// Turn by this fixed angle (either way) after a snapshot, instead of a random one.
    pub fixed_deg: Option<f64>,
    /// Turning frequency rises with the rate of view change.
    pub kinesis: bool,
    /// With two or more links, explore into the largest open angle between them.
    pub open_angle: bool,
    /// A node with this many links is done: move on to a neighbour with fewer.
    pub max_links: Option<usize>,
    /// Remember failed directions and non-links, and do not repeat them.
    pub nonlinks: bool,
}

/// The combination `default` stands for.
pub const DEFAULT: &str = "fixed:60+open-angle+max-links:4+nonlinks";

impl Strategy {
    /// Parses a spec such as `open-angle+max-links:4+nonlinks`.
    pub fn parse(spec: &str) -> Result<Strategy, String> {
        let expanded = spec.replace("default", DEFAULT);
        let mut s = Strategy {
            spec: spec.to_owned(),
            fixed_deg: None,
            kinesis: false,
            open_angle: false,
            max_links: None,
            nonlinks: false,
        };
        for part in expanded.split('+').map(str::trim) {
            match part.split_once(':') {
                None if part == "brownian" => {}
                None if part == "kinesis" => s.kinesis = true,
                None if part == "open-angle" => s.open_angle = true,
                None if part == "nonlinks" => s.nonlinks = true,
                Some(("fixed", deg)) => {
                    let d: f64 = deg
                        .parse()
                        .map_err(|_| format!("`{part}`: the angle must be a number"))?;
                    if !(d.is_finite() && d > 0.0 && d <= 180.0) {
                        return Err(format!("`{part}`: the angle must be in (0, 180]"));
                    }
                    s.fixed_deg = Some(d);
                }
                Some(("max-links", n)) => {
                    let n: usize = n
                        .parse()
                        .map_err(|_| format!("`{part}`: the count must be a whole number"))?;
                    if n < 2 {
                        return Err(format!("`{part}`: at least 2 links"));
                    }
                    s.max_links = Some(n);
                }
                _ => {
                    return Err(format!(
                        "unknown exploration rule `{part}` (brownian, kinesis, fixed:<deg>, open-angle, max-links:<n>, nonlinks, default)"
                    ));
                }
            }
        }
        Ok(s)
    }

    /// The turn (rad, counter-clockwise) to make after a snapshot, given the bearings
    /// (robot frame) of the node's links and of directions known to fail.
    pub fn next_turn(&self, links: &[f64], blocked: &[f64], rng: &mut ChaCha8Rng) -> f64 {
        let candidate = |rng: &mut ChaCha8Rng| match self.fixed_deg {
            Some(d) => {
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                sign * d.to_radians()
            }
            None => rng.random_range(-PI..PI),
        };
        if self.open_angle && links.len() >= 2 {
            return largest_gap_bisector(links);
        }
        let avoid: Vec<f64> = if self.nonlinks {
            blocked.iter().chain(links).copied().collect()
        } else {
            Vec::new()
        };
        // Try a few candidates; keep the one farthest from every direction to avoid.
        let mut best = (f64::NEG_INFINITY, 0.0);
        for _ in 0..if avoid.is_empty() { 1 } else { 8 } {
            let t = candidate(rng);
            let clearance = avoid
                .iter()
                .map(|a| crate::angle_between(t, *a))
                .fold(PI, f64::min);
            if clearance > best.0 {
                best = (clearance, t);
            }
            if clearance > PI / 4.0 {
                break;
            }
        }
        best.1
    }

    /// Probability per second of turning while travelling straight, given the rate of
    /// view change (aligned distance per second); zero without kinesis.
    pub fn turn_rate(&self, view_change_per_s: f64) -> f64 {
        if self.kinesis {
            (0.02 * view_change_per_s).min(2.0)
        } else {
            0.0
        }
    }
}

/// The bisector of the largest angular gap between `bearings` (rad).
pub fn largest_gap_bisector(bearings: &[f64]) -> f64 {
    largest_gap(bearings).1
}

/// The largest angular gap between `bearings` and its bisector (rad); a full turn for
/// fewer than two bearings.
pub fn largest_gap(bearings: &[f64]) -> (f64, f64) {
    if bearings.len() < 2 {
        return (
            TAU,
            bearings.first().map_or(0.0, |b| vg_vision::wrap_pi(b + PI)),
        );
    }
    let mut b: Vec<f64> = bearings.iter().map(|x| x.rem_euclid(TAU)).collect();
    b.sort_by(f64::total_cmp);
    let mut best = (0.0, 0.0);
    for i in 0..b.len() {
        let a = b[i];
        let next = if i + 1 < b.len() {
            b[i + 1]
        } else {
            b[0] + TAU
        };
        if next - a > best.0 {
            best = (next - a, a + 0.5 * (next - a));
        }
    }
    (best.0, vg_vision::wrap_pi(best.1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn specs_parse_and_combine() {
        let s = Strategy::parse("default").expect("default");
        assert_eq!(s.fixed_deg, Some(60.0));
        assert!(s.open_angle && s.nonlinks);
        assert_eq!(s.max_links, Some(4));
        assert!(
            Strategy::parse("brownian")
                .expect("brownian")
                .fixed_deg
                .is_none()
        );
        assert!(Strategy::parse("kinesis+fixed:30").expect("k").kinesis);
        for bad in ["fixed:0", "fixed:x", "max-links:1", "spiral", "fixed:200"] {
            assert!(Strategy::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn open_angle_and_avoidance() {
        let gap = largest_gap_bisector(&[0.0, PI / 2.0]);
        assert!(
            (gap.abs() - 3.0 * PI / 4.0).abs() < 1e-9 || (gap - (-3.0 * PI / 4.0)).abs() < 1e-9,
            "{gap}"
        );
        let s = Strategy::parse("fixed:90+nonlinks").expect("s");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let t = s.next_turn(&[], &[PI / 2.0], &mut rng);
            assert!(
                (t + PI / 2.0).abs() < 1e-9,
                "avoids the blocked left turn: {t}"
            );
        }
    }
}
