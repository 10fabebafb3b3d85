//! `vg experiment`: experiments across worlds, seeds and settings.

use crate::error::input;
use anyhow::Result;
use clap::Subcommand;

use crate::world_cmd::DEFAULT_WORLD;

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Every exploration strategy on every world and seed, in parallel; a table of
    /// nodes, links, link test, coverage and navigation.
    Strategies {
        /// World files, comma-separated.
        #[arg(long, default_value = DEFAULT_WORLD)]
        worlds: String,
        /// Seeds per world and strategy (1…N).
        #[arg(long, default_value_t = 2)]
        seeds: u64,
        /// Simulated seconds per run.
        #[arg(long, default_value_t = 1500.0, allow_hyphen_values = true)]
        duration: f64,
        /// Strategies, separated by commas (each may combine rules with +); default:
        /// all single rules and the default combination.
        #[arg(long)]
        strategies: Option<String>,
        /// Navigation trials per run.
        #[arg(long, default_value_t = 20)]
        trials: usize,
        /// Segments of each run's calibration drive (two training pairs each).
        #[arg(long, default_value_t = vg_graph::drive::DEFAULT_SEGMENTS)]
        calibration_segments: usize,
        /// Worker threads (default: the cores of this machine).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
}

/// `vg experiment`.
pub fn experiment(cmd: ExperimentCommand) -> Result<()> {
    let ExperimentCommand::Strategies {
        worlds,
        seeds,
        duration,
        strategies,
        trials,
        calibration_segments,
        threads,
        json,
    } = cmd;
    let worlds = vg_eval::experiment::load_worlds(&worlds)?;
    let specs: Vec<String> = match strategies {
        Some(list) => list.split(',').map(|s| s.trim().to_owned()).collect(),
        None => vg_eval::experiment::STRATEGIES
            .iter()
            .map(|s| (*s).to_owned())
            .collect(),
    };
    let strategies = specs
        .iter()
        .map(|s| vg_graph::Strategy::parse(s).map_err(input))
        .collect::<Result<Vec<_>>>()?;
    let threads =
        threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let total = worlds.len() as u64 * strategies.len() as u64 * seeds;
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(total),
        indicatif::ProgressDrawTarget::stderr(),
    );
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let e = vg_eval::experiment::run(
        &worlds,
        &strategies,
        &vg_eval::experiment::Settings {
            seeds,
            duration_s: duration,
            trials,
            calibration_segments,
        },
        threads,
        &|r| {
            bar.inc(1);
            bar.set_message(format!("{} seed {}", r.strategy, r.seed));
        },
    )?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string(&e)?);
    } else {
        print!("{}", vg_eval::experiment::table(&e));
    }
    Ok(())
}
