//! Latency of the loop from the hop trace every sample carries (DESIGN §1): a stage's
//! latency is from the previous hop's send (the capture, for the first) to its own send,
//! so the stages of a frame add up to its end-to-end latency, capture to the last send.

use std::path::Path;

use plotters::prelude::*;
use serde::Serialize;
use vg_interfaces::{Header, StageId};

use crate::plot::{chart, finish, plot_error};

/// Percentiles of one latency, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// One stage's latency.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageLatency {
    /// The stage's name (`sim`, `unwarp`, …).
    pub stage: String,
    /// Its median.
    pub p50_us: f64,
    /// Its 99th percentile.
    pub p99_us: f64,
    /// Its largest.
    pub max_us: f64,
}

/// The latency report (DESIGN §8, `vg trace`; `latency` in `vg run`'s summary).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Latency {
    /// Frames measured.
    pub frames: usize,
    /// Capture to the last stage's send.
    pub end_to_end: Percentiles,
    /// Each stage, in loop order.
    pub stages: Vec<StageLatency>,
}

/// Latencies collected frame by frame.
#[derive(Debug, Clone, Default)]
pub struct LatencyLog {
    end_to_end_ns: Vec<u64>,
    /// (stage, latencies) in the order stages were first seen.
    stages: Vec<(StageId, Vec<u64>)>,
}

impl LatencyLog {
    /// An empty log.
    pub fn new() -> LatencyLog {
        LatencyLog::default()
    }

    /// Adds one frame's trace (a sample at the end of the loop).
    pub fn add(&mut self, header: &Header) {
        let hops = header.hops();
        let Some(last) = hops.last() else {
            return;
        };
        self.end_to_end_ns
            .push(last.sent_ns.saturating_sub(header.capture_ns));
        let mut prev = header.capture_ns;
        for hop in hops {
            let Some(stage) = StageId::from_u32(hop.stage) else {
                continue;
            };
            let d = hop.sent_ns.saturating_sub(prev);
            prev = hop.sent_ns;
            match self.stages.iter_mut().find(|s| s.0 == stage) {
                Some(s) => s.1.push(d),
                None => self.stages.push((stage, vec![d])),
            }
        }
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.end_to_end_ns.len()
    }

    /// The percentiles of everything added.
    pub fn report(&self) -> Latency {
        Latency {
            frames: self.frames(),
            end_to_end: percentiles(&self.end_to_end_ns),
            stages: self
                .stages
                .iter()
                .map(|(s, v)| {
                    let p = percentiles(v);
                    StageLatency {
                        stage: s.name().to_owned(),
                        p50_us: p.p50_us,
                        p99_us: p.p99_us,
                        max_us: p.max_us,
                    }
                })
                .collect(),
        }
    }

    /// Draws the distribution of each stage's latency and the end-to-end latency as
    /// cumulative curves.
    pub fn draw(&self, png: &Path, title: &str) -> anyhow::Result<()> {
        let mut series: Vec<(String, Vec<f64>)> = self
            .stages
            .iter()
            .map(|(s, v)| (s.name().to_owned(), to_us_sorted(v)))
            .collect();
        series.push(("end to end".to_owned(), to_us_sorted(&self.end_to_end_ns)));
        let top = series
            .iter()
            .filter_map(|(_, v)| quantile(v, 0.99))
            .fold(1.0f64, f64::max)
            * 1.3;
        let root = BitMapBackend::new(png, (900, 560)).into_drawing_area();
        let mut c = chart(
            &root,
            png,
            title,
            (0.0..top, "latency, µs"),
            (0.0..1.0, "fraction of frames at or below"),
        )?;
        for (i, (name, v)) in series.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            let n = v.len().max(1) as f64;
            let points = v
                .iter()
                .enumerate()
                .map(|(k, &x)| (x.min(top), (k + 1) as f64 / n));
            c.draw_series(LineSeries::new(points, colour.stroke_width(2)))
                .map_err(|e| plot_error(png, e))?
                .label(format!(
                    "{name}: p50 {:.0} µs",
                    quantile(v, 0.5).unwrap_or(0.0)
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        finish(&mut c, &root, png)
    }
}

fn to_us_sorted(ns: &[u64]) -> Vec<f64> {
    let mut v: Vec<f64> = ns.iter().map(|&n| n as f64 / 1000.0).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The `q` quantile of sorted `v` (nearest rank).
fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

fn percentiles(ns: &[u64]) -> Percentiles {
    let v = to_us_sorted(ns);
    Percentiles {
        p50_us: quantile(&v, 0.5).unwrap_or(0.0),
        p99_us: quantile(&v, 0.99).unwrap_or(0.0),
        max_us: v.last().copied().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_add_up_to_the_end_to_end_latency() {
        let mut log = LatencyLog::new();
        for k in 0..100u64 {
            let mut h = Header::new(k, 1_000_000);
            h.push_hop(StageId::Sim, 900_000, 1_000_000 + 200_000);
            h.push_hop(StageId::Unwarp, 1_210_000, 1_220_000 + k * 1000);
            h.push_hop(StageId::Graph, 1_300_000 + k * 1000, 1_400_000 + k * 1000);
            log.add(&h);
        }
        let r = log.report();
        assert_eq!(r.frames, 100);
        let names: Vec<&str> = r.stages.iter().map(|s| s.stage.as_str()).collect();
        assert_eq!(names, ["sim", "unwarp", "graph"]);
        assert_eq!(r.stages[0].p50_us, 200.0);
        // Unwarp: 20 µs + k µs; the median of k = 0…99 is 49 (nearest rank 50).
        assert_eq!(r.stages[1].p50_us, 69.0);
        assert_eq!(r.stages[2].max_us, 180.0);
        assert_eq!(r.end_to_end.p50_us, 449.0);
        assert_eq!(r.end_to_end.max_us, 499.0);
        assert_eq!(r.end_to_end.p99_us, 498.0);
    }
}
