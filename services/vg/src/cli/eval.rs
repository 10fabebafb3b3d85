//! `vg eval`: the paper's evaluations.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use super::report;
use crate::world_cmd::{DEFAULT_WORLD, load_world};
use vg_eval::homing::{HomingEval, Method};
use vg_eval::navigation::StartFrom;
use vg_eval::views::ViewSource;

#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Plan and drive between random node pairs of a graph learnt by `vg explore`.
    Navigation {
        /// A folder `vg explore` wrote (graph.bin, run.json).
        #[arg(long)]
        dir: PathBuf,
        /// Trials.
        #[arg(long, default_value_t = 50)]
        trials: usize,
        /// Seed of the pairs.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where trials start: `node` (on a node's recorded pose, told which), `random`
        /// (anywhere within t_d of a node, told nothing: the robot recognises its start
        /// from the view) or `anywhere` (all free space, told nothing).
        #[arg(long, default_value = "node", value_parser = StartFrom::parse)]
        from: StartFrom,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Kidnapping: carry the robot off mid-route and count how fast it re-localises.
    Kidnap {
        /// A folder `vg explore` or `vg run` wrote (graph.bin, run.json).
        #[arg(long)]
        dir: PathBuf,
        /// Teleports (one per route).
        #[arg(long, default_value_t = 50)]
        trials: usize,
        /// Seed of the routes and teleports.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Fig. 2: the close/far classifier, threshold and learned, on the paper's protocol.
    Classifier {
        /// World file.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Seed of the exploration.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Training pairs.
        #[arg(long, default_value_t = 5000)]
        train: usize,
        /// Test pairs (recorded after the training pairs).
        #[arg(long, default_value_t = 5000)]
        test: usize,
        /// Ring samples of the views (the paper: 32).
        #[arg(long, default_value_t = 32)]
        samples: usize,
        /// Render the camera image and unwarp it, as the robot sees.
        #[arg(long)]
        through_camera: bool,
        /// σ of each view sample's receptive field in azimuth, degrees (default: half
        /// the sample spacing; ideal views only). An experiment on how smooth views must
        /// be for the threshold.
        #[arg(long)]
        sigma_deg: Option<f64>,
        /// Draw Fig. 2 into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Fig. 4: homeward component per distance, catchment radius, for each method.
    Homing {
        /// World file.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Random pairs of free locations.
        #[arg(long, default_value_t = 10_000)]
        pairs: usize,
        /// Methods, comma-separated: warping, warping-approx, alv, did.
        #[arg(long, default_value = "warping", value_parser = Method::parse_list)]
        method: std::vec::Vec<Method>,
        /// Seed of the pairs.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Render the camera image and unwarp it, as the robot sees.
        #[arg(long)]
        through_camera: bool,
        /// Gaussian pixel noise, grey levels (implies --through-camera).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        noise: f64,
        /// Sensor tilt, degrees (implies --through-camera).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        tilt: f64,
        /// Draw Fig. 4 into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// `vg eval`.
pub fn eval(cmd: EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Navigation {
            dir,
            trials,
            seed,
            from,
            json,
        } => {
            let r = vg_eval::navigation::run(&dir, trials, seed, from)?;
            report(json, &r, |r| {
                let recognised = r
                    .recognition_rate
                    .map(|x| format!(", start recognised {:.1}%", 100.0 * x))
                    .unwrap_or_default();
                format!(
                    "navigation from {}: {}/{} ({:.1}%), path efficiency {:.2}, {} replans{recognised}; failed: {} not recognised, {} no path, {} lost, {} off target",
                    r.from,
                    r.succeeded,
                    r.trials,
                    100.0 * r.success_rate,
                    r.path_efficiency,
                    r.replans,
                    r.failures.not_recognised,
                    r.failures.no_path,
                    r.failures.lost,
                    r.failures.off_target
                )
            })?;
            Ok(())
        }
        EvalCommand::Kidnap {
            dir,
            trials,
            seed,
            json,
        } => {
            let r = vg_eval::kidnap::run(&dir, trials, seed)?;
            report(json, &r, |r| {
                format!(
                    "kidnapping: re-localised within {} frames {:.1}% of {} teleports (median {} frames), noticed {:.1}%, goal still reached {:.1}%; a route that never re-localises: {:.1}%; failed: {} unnoticed, {} unsettled, {} wrong, {} late",
                    vg_eval::kidnap::RELOCALISE_WITHIN_FRAMES,
                    100.0 * r.relocalised_rate,
                    r.trials,
                    r.median_frames
                        .map_or("–".to_string(), |m| format!("{m:.0}")),
                    100.0 * r.noticed_rate,
                    100.0 * r.arrived_rate,
                    100.0 * r.unmoved_rate,
                    r.failures.unnoticed,
                    r.failures.unsettled,
                    r.failures.wrong,
                    r.failures.late
                )
            })?;
            Ok(())
        }
        EvalCommand::Classifier {
            world,
            seed,
            train,
            test,
            samples,
            through_camera,
            sigma_deg,
            png,
            json,
        } => {
            let w = load_world(&world)?;
            if let Some(p) = &png {
                crate::plot::check_png_path(p)?;
            }
            let eval = vg_eval::classifier::ClassifierEval {
                n_train: train,
                n_test: test,
                seed,
                source: ViewSource {
                    samples,
                    through_camera,
                    sigma_deg,
                    ..ViewSource::default()
                },
                robot_samples: 72,
            };
            eval.check()?;
            eprintln!(
                "vg eval classifier: {train} training and {test} test pairs in {}",
                world.display()
            );
            let (r, test_pairs) = vg_eval::classifier::run(&w, &eval)?;
            if let Some(p) = &png {
                crate::eval_plot::draw_classifier(
                    p,
                    &test_pairs,
                    r.threshold,
                    &format!("view distances in {}", world.display()),
                )?;
            }
            report(json, &r, |r| {
                format!(
                    "threshold {:.3}: {:.1}% errors; learned: {:.1}% errors ({} test pairs, {:.0}% close)",
                    r.threshold,
                    100.0 * r.threshold_error,
                    100.0 * r.learned_error,
                    r.n_test,
                    100.0 * r.close_fraction
                )
            })?;
            Ok(())
        }
        EvalCommand::Homing {
            world,
            pairs,
            method,
            seed,
            through_camera,
            noise,
            tilt,
            png,
            json,
        } => {
            let w = load_world(&world)?;
            if let Some(p) = &png {
                crate::plot::check_png_path(p)?;
            }
            let eval = HomingEval {
                pairs,
                seed,
                source: ViewSource {
                    through_camera,
                    noise,
                    tilt_deg: tilt,
                    ..ViewSource::default()
                },
            };
            eval.check()?;
            eprintln!(
                "vg eval homing: {} pairs in {} with {}",
                pairs,
                world.display(),
                method
                    .iter()
                    .map(|m| m.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            let results = vg_eval::homing::run(&w, &eval, &method)?;
            if let Some(p) = &png {
                crate::eval_plot::draw_homing(
                    p,
                    &results,
                    &format!("homing in {}", world.display()),
                )?;
            }
            if json {
                // The first method's keys at the top (the contract), all methods after.
                let mut obj = serde_json::to_value(&results[0])?;
                obj["methods"] = serde_json::to_value(&results)?;
                println!("{obj}");
            } else {
                for r in &results {
                    println!(
                        "{:<15} catchment {:.3}  AAE {:6.1}°  {:8.1} µs/vector",
                        r.method, r.catchment_radius, r.aae_deg, r.us_per_vector
                    );
                }
            }
            Ok(())
        }
    }
}
