//! `vg explore`: in-process exploration and the link test.

use std::path::PathBuf;

use crate::error::input;
use anyhow::Result;

use super::report;
use crate::world_cmd::{DEFAULT_WORLD, load_world};

/// The flags of `vg explore`.
#[derive(Debug, clap::Args)]
pub struct ExploreArgs {
    /// World file.
    #[arg(long, default_value = DEFAULT_WORLD)]
    pub world: PathBuf,
    /// Simulated seconds of exploration.
    #[arg(long, default_value_t = 1500.0, allow_hyphen_values = true)]
    pub duration: f64,
    /// Exploration rules: brownian, kinesis, fixed:<deg>, open-angle, max-links:<n>,
    /// nonlinks, joined with +; default is the best combination.
    #[arg(long, default_value = "default", value_parser = vg_graph::Strategy::parse)]
    pub strategy: vg_graph::Strategy,
    /// Seed of the run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created if missing; an earlier run's files are replaced).
    #[arg(long, default_value = "out/explore")]
    pub out: PathBuf,
    /// Ideal rings instead of rendering and unwarping the camera image.
    #[arg(long)]
    pub ideal_views: bool,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// Classifier threshold on the aligned view distance (the threshold classifier
    /// alone, no calibration drive); default: the robot drives the paper's protocol
    /// first and learns it.
    #[arg(long)]
    pub close: Option<f32>,
    /// The classifier's spatial scale t_d as a fraction of the arena's diagonal:
    /// "close" means nearer than this. The default is half the paper's Fig. 2 value
    /// (0.1), which makes links too long to home along reliably.
    #[arg(long, default_value_t = vg_eval::harness::LOOP_T_D)]
    pub t_d: f64,
    /// Which classifier decides "close": the learned one on the few nodes the
    /// pruned distance search leaves, or the paper's threshold alone.
    #[arg(long, value_enum, default_value = "learned")]
    pub classifier: vg_eval::explore::ClassifierKind,
    /// Reuse a calibration (a run folder's calibration.json) instead of driving one.
    #[arg(long, conflicts_with_all = ["close", "t_d"])]
    pub calibration: Option<PathBuf>,
    /// Segments of the calibration drive (two training pairs each).
    #[arg(long, default_value_t = vg_graph::drive::DEFAULT_SEGMENTS)]
    pub calibration_segments: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `vg explore`.
pub fn explore(a: ExploreArgs) -> Result<()> {
    let (world, out, json) = (a.world.as_path(), a.out.as_path(), a.json);
    let calibration = a.calibration.as_deref();
    let mut config = vg_eval::explore::ExploreConfig {
        duration_s: a.duration,
        strategy: a.strategy.clone(),
        seed: a.seed,
        ideal_views: a.ideal_views,
        rate_hz: a.rate_hz,
        close: a.close,
        calibration: None,
        classifier: a.classifier,
        calibration_segments: a.calibration_segments,
        t_d: a.t_d,
    };
    let w = load_world(world)?;
    if let Some(file) = calibration {
        config.calibration =
            Some(vg_graph::calibration::Calibration::load(file).map_err(|e| input(e.to_string()))?);
    }
    let duration = config.duration_s;
    // Held until the outputs are written: a deployment or another `vg explore` into
    // the same folder is refused, and this one touches nothing of theirs.
    let _out_lock = vg_deploy::prefix::OutLock::hold(out)?;
    let started = std::time::Instant::now();
    let mut last = -1i64;
    let (result, graph) = vg_eval::explore::explore(&w, &config, &mut |stage| match stage {
        vg_eval::explore::Stage::Calibrating { simulated_s } => {
            if simulated_s as i64 % 500 < 100 {
                eprintln!("vg explore: calibrating, {simulated_s:.0} simulated s");
            }
        }
        vg_eval::explore::Stage::Exploring(f) => {
            let pct = (f * 100.0) as i64;
            if pct / 10 != last / 10 {
                last = pct;
                eprintln!("vg explore: {pct}% of {duration} s explored");
            }
        }
    })?;
    vg_eval::explore::write_outputs(out, world, &config, &graph, &result)?;
    crate::graph_plot::draw_graph(&out.join("graph.png"), &w, &graph, &result.link_test.failed)?;
    crate::graph_plot::draw_growth(&out.join("growth.png"), &result.growth)?;
    report(json, &result, |result| {
        format!(
            "{} nodes, {} links, {} non-links, {} component{}; link test {}/{} ({:.1}%; \
             median link {:.1} cm; baselines: declared at the start {:.1}%, random {:.1}%); \
             longest stall {:.0} s; snapshots {}; in {:.1} s",
            result.nodes,
            result.links,
            result.nonlinks,
            result.components,
            if result.components == 1 { "" } else { "s" },
            result.link_test.succeeded,
            result.link_test.tried,
            100.0 * result.link_test.rate,
            100.0 * result.link_test.median_link_m,
            100.0 * result.link_test.start_declared_rate,
            100.0 * result.link_test.random_rate,
            result.longest_stall_s,
            result.snapshots,
            started.elapsed().as_secs_f64()
        )
    })?;
    Ok(())
}
