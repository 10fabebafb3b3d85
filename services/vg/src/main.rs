//! `vg`: viewgraph's command-line front door (DESIGN §7).
//!
//! Errors caused by input (files, flags, devices) print one line naming what was wrong
//! and exit with status 2; anything else exits with status 1. With `--json`, a command
//! prints one JSON object on stdout and nothing else there; progress goes to stderr.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use vg::error::input;
use vg::eval_homing::{self, HomingEval, Method};
use vg::views::ViewSource;
use vg::world_cmd::{self, DEFAULT_WORLD, load_world};
use vg_node::process::{exit_with, parse_args};

/// viewgraph: learn a view graph of an open environment from a 360° camera, and navigate
/// on it.
#[derive(Debug, Parser)]
#[command(name = "vg", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job: the deployment as separate processes — explore, then the link test
    /// and navigation trials through them; writes the report to --out.
    Run {
        /// Launch file.
        #[arg(long, default_value = vg::run::DEFAULT_LAUNCH)]
        launch: PathBuf,
        /// World file.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Simulated seconds of exploration (3000 s: the whole run takes well under a
        /// minute here in a release build).
        #[arg(long, default_value_t = 3000.0, allow_hyphen_values = true)]
        duration: f64,
        /// Seed of the run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder (created if missing; an earlier run's files are replaced).
        #[arg(long, default_value = "out/run")]
        out: PathBuf,
        /// Navigation trials.
        #[arg(long, default_value_t = 50)]
        trials: usize,
        /// Reuse a calibration (a run folder's calibration.json, {calibration}) instead of
        /// calibrating the classifier before starting.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Service-name prefix (default: one of this run's own).
        #[arg(long)]
        prefix: Option<String>,
        /// Print the summary as one JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Starts and supervises the processes a launch file names, until Ctrl-C.
    Launch {
        /// Launch file.
        file: PathBuf,
        /// Overrides the launch file's clock.
        #[arg(long, value_enum)]
        clock: Option<vg::launch::Clock>,
        /// World file ({world}).
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Seed ({seed}).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder ({out}).
        #[arg(long, default_value = "out/launch")]
        out: PathBuf,
        /// Service-name prefix ({prefix}; default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Simulated seconds of exploration ({duration}); default: until stopped.
        #[arg(long, default_value_t = f64::INFINITY, allow_hyphen_values = true)]
        duration: f64,
        /// Reuse a calibration (a run folder's calibration.json, {calibration}) instead of
        /// calibrating the classifier before starting.
        #[arg(long)]
        calibration: Option<PathBuf>,
    },
    /// Per-stage and end-to-end latency of the running loop, from the hop trace of
    /// robot/motion.
    Trace {
        /// Seconds to listen.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Draw a histogram per stage into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Records topics of the running bus into a file, until --seconds or Ctrl-C.
    Record {
        /// The recording file (created or replaced).
        file: PathBuf,
        /// Topics, comma-separated, e.g. camera/frame,vision/ring.
        #[arg(long)]
        topics: String,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Republishes a recording with its original timing (or --speed times faster).
    Replay {
        /// The recording file.
        file: PathBuf,
        /// Pace: 1 the recorded timing, 2 twice as fast.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Publish only these recorded topics (comma-separated).
        #[arg(long)]
        topics: Option<String>,
        /// Service-name prefix to publish on (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Start from this sequence number (earlier samples are skipped).
        #[arg(long, default_value_t = 0)]
        from_seq: u64,
        /// Seconds to wait for subscribers before the first sample.
        #[arg(long, default_value_t = 5.0)]
        wait_s: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Introspection of the running bus.
    Topic {
        #[command(subcommand)]
        command: TopicCommand,
    },
    /// Look at world files: a top view, or what the robot sees at a pose.
    World {
        #[command(subcommand)]
        command: world_cmd::WorldCommand,
    },
    /// The paper's evaluations.
    /// A learnt graph: export it for other tools.
    Graph {
        #[command(subcommand)]
        command: GraphCommand,
    },
    Eval {
        #[command(subcommand)]
        command: EvalCommand,
    },
    /// In-process exploration (sim, unwarp, homing, graph learning in lockstep), then
    /// the link test; writes graph.bin, graph.png and growth.png to --out.
    Explore {
        /// World file.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Simulated seconds of exploration.
        #[arg(long, default_value_t = 1500.0, allow_hyphen_values = true)]
        duration: f64,
        /// Exploration rules: brownian, kinesis, fixed:<deg>, open-angle, max-links:<n>,
        /// nonlinks, joined with +; default is the best combination.
        #[arg(long, default_value = "default", value_parser = vg_graph::Strategy::parse)]
        strategy: vg_graph::Strategy,
        /// Seed of the run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Ideal rings instead of rendering and unwarping the camera image.
        #[arg(long)]
        ideal_views: bool,
        /// Control rate, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
        /// Classifier threshold on the aligned view distance; default: calibrated in
        /// this world on the paper's protocol.
        #[arg(long)]
        close: Option<f32>,
        /// The classifier's spatial scale t_d as a fraction of the arena's diagonal:
        /// "close" means nearer than this. The default is half the paper's Fig. 2 value
        /// (0.1), which makes links too long to home along reliably.
        #[arg(long, default_value_t = vg::harness::LOOP_T_D)]
        t_d: f64,
        /// Which classifier decides "close": the learned one on the few nodes the
        /// pruned distance search leaves, or the paper's threshold alone.
        #[arg(long, value_enum, default_value = "learned")]
        classifier: vg::explore::ClassifierKind,
        /// Reuse a calibration (a run folder's calibration.json) instead of calibrating.
        #[arg(long, conflicts_with_all = ["close", "t_d"])]
        calibration: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Experiments across worlds, seeds and settings.
    Experiment {
        #[command(subcommand)]
        command: ExperimentCommand,
    },
    /// Benchmarks measured in one run.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Debug, Subcommand)]
enum TopicCommand {
    /// Our topics on the bus, with their publishers and subscribers.
    List {
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// One readable line per sample of a topic.
    Echo {
        /// The topic, e.g. robot/motion.
        topic: String,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Stop after this many samples.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// The rate of a topic.
    Hz {
        /// The topic, e.g. camera/frame.
        topic: String,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Seconds to measure.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum GraphCommand {
    /// Nodes, links and non-links of DIR/graph.bin as networkx node-link JSON
    /// (`networkx.node_link_graph(data, edges="links")`), Graphviz DOT or GraphML.
    Export {
        /// A run folder (vg explore, vg run).
        dir: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value = "json")]
        format: vg::graph_cmd::Format,
        /// Write here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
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

#[derive(Debug, Subcommand)]
enum ExperimentCommand {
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
        /// Worker threads (default: the cores of this machine).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// One-way latency of a camera frame between two processes: our bus layer, raw
    /// iceoryx2, and a Unix domain socket, in one run.
    Bus {
        /// Pixels per frame (640×480 = 307200).
        #[arg(long, default_value_t = 307_200)]
        bytes: usize,
        /// Frames timed per transport.
        #[arg(long, default_value_t = 500)]
        frames: usize,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Lockstep frames per second of the whole multi-process loop, and of a ring of
    /// five processes passing only a header (the bus-only ceiling), in one run.
    Loop {
        /// Launch file of the deployment.
        #[arg(long, default_value = vg::run::DEFAULT_LAUNCH)]
        launch: PathBuf,
        /// World file.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Seconds to measure each.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// One process of the header ring of `vg bench loop` (started by it).
    #[command(hide = true)]
    Ring {
        #[arg(long)]
        index: usize,
        #[arg(long)]
        prefix: String,
    },
    /// The receiving end of `vg bench bus` (started by it).
    #[command(hide = true)]
    Peer {
        #[arg(long, value_enum)]
        transport: vg::bench_bus::Transport,
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        socket: PathBuf,
        #[arg(long)]
        frames: usize,
    },
    /// The fast homing search against the plain reference, same inputs, one run.
    Homing {
        /// World file the views come from.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Input pairs (each timed once with the reference).
        #[arg(long, default_value_t = 5)]
        inputs: usize,
        /// Fast searches per input.
        #[arg(long, default_value_t = 200)]
        repeats: usize,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = parse_args::<Cli>("vg");
    let result = match cli.command {
        Command::Trace {
            seconds,
            prefix,
            png,
            json,
        } => trace(seconds, prefix, png, json),
        Command::Topic { command } => topic(command),
        Command::Record {
            file,
            topics,
            prefix,
            seconds,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            vg::record::record(&file, &topics, &prefix, seconds, &|| {
                eprintln!(
                    "vg record: recording {topics} of {prefix} into {}",
                    file.display()
                )
            })
            .and_then(|r| {
                report(json, &r, |r| {
                    format!(
                        "{} samples ({} dropped), {} bytes in {:.1} s",
                        r.samples, r.dropped, r.bytes, r.seconds
                    )
                })?;
                Ok(())
            })
        }
        Command::Replay {
            file,
            speed,
            topics,
            prefix,
            from_seq,
            wait_s,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            vg::record::replay(&file, &prefix, speed, topics.as_deref(), from_seq, wait_s).and_then(
                |r| {
                    report(json, &r, |r| {
                        format!(
                            "{} samples in {:.1} s{}",
                            r.samples,
                            r.seconds,
                            if r.complete {
                                ""
                            } else {
                                " (the recording was cut short)"
                            }
                        )
                    })?;
                    Ok(())
                },
            )
        }
        Command::Run {
            launch,
            world,
            duration,
            seed,
            out,
            trials,
            calibration,
            prefix,
            json,
        } => run(
            vg::run::RunOptions {
                deploy: vg::run::DeployOptions {
                    launch,
                    world,
                    seed,
                    out,
                    prefix,
                    clock: None,
                    duration_s: duration,
                    calibration,
                },
                trials,
            },
            json,
        ),
        Command::Launch {
            file,
            clock,
            world,
            seed,
            out,
            prefix,
            duration,
            calibration,
        } => vg::run::launch(&vg::run::DeployOptions {
            launch: file,
            world,
            seed,
            out,
            prefix,
            clock,
            duration_s: duration,
            calibration,
        }),
        Command::World { command } => world_cmd::run(command),
        Command::Graph {
            command: GraphCommand::Export { dir, format, out },
        } => vg::graph_cmd::export(&dir, format, out.as_deref()),
        Command::Eval { command } => eval(command),
        Command::Bench { command } => bench(command),
        Command::Experiment { command } => experiment(command),
        Command::Explore {
            world,
            duration,
            strategy,
            seed,
            out,
            ideal_views,
            rate_hz,
            close,
            t_d,
            classifier,
            calibration,
            json,
        } => explore(
            &world,
            &out,
            vg::explore::ExploreConfig {
                duration_s: duration,
                strategy,
                seed,
                ideal_views,
                rate_hz,
                close,
                calibration: None,
                classifier,
                t_d,
            },
            calibration.as_deref(),
            json,
        ),
    };
    exit_with("vg", result)
}

/// The progress bar of `vg run`, on stderr.
struct Bar(indicatif::ProgressBar);

impl vg::run::Progress for Bar {
    fn phase(&self, name: &str, len: u64) {
        self.0.set_length(len);
        self.0.set_position(0);
        self.0.set_message(name.to_owned());
    }
    fn set(&self, done: u64) {
        self.0.set_position(done);
    }
    fn line(&self, line: &str) {
        // A hidden bar (stderr is no terminal) prints nothing, not even println.
        if self.0.is_hidden() {
            eprintln!("{line}");
        } else {
            self.0.println(line);
        }
    }
}

fn run(opts: vg::run::RunOptions, json: bool) -> Result<()> {
    let bar =
        indicatif::ProgressBar::with_draw_target(Some(1), indicatif::ProgressDrawTarget::stderr());
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} {msg:>10} [{bar:40}] {pos}/{len}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let bar = Bar(bar);
    let summary = vg::run::run(&opts, &bar);
    bar.0.finish_and_clear();
    let summary = summary?;
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", vg::run::table(&summary));
        println!("report in {}", opts.deploy.out.display());
    }
    Ok(())
}

/// Prints `value` as one JSON object (`--json`), or the line `human` makes of it.
fn report<T: serde::Serialize>(
    json: bool,
    value: &T,
    human: impl FnOnce(&T) -> String,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(value)?);
    } else {
        println!("{}", human(value));
    }
    Ok(())
}

fn prefix_or_default(prefix: Option<String>) -> String {
    prefix.unwrap_or_else(vg_interfaces::topics::default_prefix)
}

fn trace(seconds: f64, prefix: Option<String>, png: Option<PathBuf>, json: bool) -> Result<()> {
    if let Some(p) = &png {
        vg::plot::check_png_path(p)?;
    }
    let prefix = prefix_or_default(prefix);
    let motion = vg_interfaces::topics::ROBOT_MOTION.name;
    eprintln!("vg trace: listening to {prefix}/{motion} for {seconds} s");
    let log = vg::topic_cmd::trace(&prefix, seconds)?;
    if log.frames() == 0 {
        return Err(input(format!(
            "no frames on {prefix}/{motion} in {seconds} s: is a deployment running (vg launch)?"
        )));
    }
    let r = log.report();
    if let Some(p) = &png {
        log.draw_histograms(p, &format!("loop latency, {} frames", r.frames))?;
    }
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", vg::topic_cmd::latency_table(&r));
    }
    Ok(())
}

fn topic(cmd: TopicCommand) -> Result<()> {
    match cmd {
        TopicCommand::List { prefix, json } => {
            let prefix = prefix_or_default(prefix);
            let (rows, others) = vg::topic_cmd::list(&prefix)?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({"prefix": prefix, "topics": rows, "other_services": others})
                );
            } else {
                println!(
                    "{:<16} {:>10} {:>11}  service",
                    "topic", "publishers", "subscribers"
                );
                for r in &rows {
                    println!(
                        "{:<16} {:>10} {:>11}  {}",
                        r.topic, r.publishers, r.subscribers, r.service
                    );
                }
                for o in &others {
                    println!("{:<16} {:>10} {:>11}  {o}", "(other)", "", "");
                }
                if rows.is_empty() {
                    eprintln!("vg topic list: no topics under {prefix}: is a deployment running?");
                }
            }
            Ok(())
        }
        TopicCommand::Echo {
            topic,
            prefix,
            count,
            seconds,
        } => {
            if seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
                return Err(input("--seconds must be a positive number"));
            }
            let prefix = prefix_or_default(prefix);
            vg::topic_cmd::echo(&prefix, &topic, count, seconds, &mut |l| println!("{l}"))?;
            Ok(())
        }
        TopicCommand::Hz {
            topic,
            prefix,
            seconds,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            let r = vg::topic_cmd::hz(&prefix, &topic, seconds)?;
            report(json, &r, |r| {
                format!(
                    "{}: {:.2} Hz ({} samples in {:.1} s, {} sequence gaps)",
                    r.topic, r.hz, r.samples, r.seconds, r.gaps
                )
            })?;
            Ok(())
        }
    }
}

fn eval(cmd: EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Navigation {
            dir,
            trials,
            seed,
            json,
        } => {
            if trials == 0 {
                return Err(input("--trials must be at least 1"));
            }
            let r = vg::navigation::run(&dir, trials, seed)?;
            report(json, &r, |r| {
                format!(
                    "navigation: {}/{} ({:.1}%), path efficiency {:.2}, {} replans; failed: {} no path, {} lost, {} off target",
                    r.succeeded,
                    r.trials,
                    100.0 * r.success_rate,
                    r.path_efficiency,
                    r.replans,
                    r.failures.no_path,
                    r.failures.lost,
                    r.failures.off_target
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
            png,
            json,
        } => {
            let w = load_world(&world)?;
            if let Some(p) = &png {
                vg::plot::check_png_path(p)?;
            }
            let max = vg_interfaces::messages::MAX_RING;
            if !(4..=max).contains(&samples) {
                return Err(input(format!("--samples {samples}: use 4…{max}")));
            }
            if train < 2 || test < 1 {
                return Err(input("--train must be at least 2 and --test at least 1"));
            }
            eprintln!(
                "vg eval classifier: {train} training and {test} test pairs in {}",
                world.display()
            );
            let eval = vg::eval_classifier::ClassifierEval {
                n_train: train,
                n_test: test,
                seed,
                source: ViewSource {
                    samples,
                    through_camera,
                    ..ViewSource::default()
                },
                robot_samples: 72,
            };
            let (r, test_pairs) = vg::eval_classifier::run(&w, &eval)?;
            if let Some(p) = &png {
                vg::eval_classifier::draw(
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
                vg::plot::check_png_path(p)?;
            }
            if !(noise.is_finite() && noise >= 0.0) {
                return Err(input("--noise must be a non-negative number"));
            }
            if pairs == 0 {
                return Err(input("--pairs must be at least 1"));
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
            let results = eval_homing::run(&w, &eval, &method)?;
            if let Some(p) = &png {
                eval_homing::draw(p, &results, &format!("homing in {}", world.display()))?;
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

fn bench(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Bus {
            bytes,
            frames,
            json,
        } => {
            let r = vg::bench_bus::bus(bytes, frames, &|l| eprintln!("{l}"))?;
            report(json, &r, |r| {
                format!(
                    "{} B one way, median of {} frames: our bus {:.1} µs, raw iceoryx2 {:.1} µs, socket {:.1} µs, ours blocking {:.1} µs; socket / ours {:.1}x, ours / raw {:.2}x",
                    r.bytes,
                    r.frames,
                    r.zero_copy_p50_us,
                    r.raw_p50_us,
                    r.copy_p50_us,
                    r.blocking_p50_us,
                    r.ratio,
                    r.layer_over_raw
                )
            })?;
            Ok(())
        }
        BenchCommand::Loop {
            launch,
            world,
            seconds,
            json,
        } => {
            let r = vg::bench_bus::bench_loop(&launch, &world, seconds, &|l| eprintln!("{l}"))?;
            report(json, &r, |r| {
                format!(
                    "lockstep loop {:.0} frames/s; header ring of {} processes {:.0} frames/s ({:.2} of it)",
                    r.loop_fps,
                    vg::bench_bus::RING_LEN,
                    r.ring_fps,
                    r.ratio
                )
            })?;
            Ok(())
        }
        BenchCommand::Ring { index, prefix } => vg::bench_bus::ring_peer(index, &prefix),
        BenchCommand::Peer {
            transport,
            prefix,
            socket,
            frames,
        } => vg::bench_bus::peer(transport, &prefix, &socket, frames),
        BenchCommand::Homing {
            world,
            inputs,
            repeats,
            json,
        } => {
            let w = load_world(&world)?;
            let r = vg::bench::homing(&w, inputs, repeats, 1)?;
            report(json, &r, |r| {
                format!(
                    "homing {} at N = {}: reference {:.0} µs, fast {:.1} µs, {:.0}x, same result: {}",
                    r.grid, r.ring, r.naive_us, r.fast_us, r.speedup, r.same_result
                )
            })?;
            Ok(())
        }
    }
}

fn explore(
    world: &std::path::Path,
    out: &std::path::Path,
    mut config: vg::explore::ExploreConfig,
    calibration: Option<&std::path::Path>,
    json: bool,
) -> Result<()> {
    let w = load_world(world)?;
    if let Some(file) = calibration {
        config.calibration =
            Some(vg_graph::calibration::Calibration::load(file).map_err(|e| input(e.to_string()))?);
    }
    let (duration, rate_hz, close) = (config.duration_s, config.rate_hz, config.close);
    if !(duration.is_finite() && duration > 0.0) {
        return Err(input("--duration must be a positive number of seconds"));
    }
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
        return Err(input("--rate-hz must be in (0, 1000]"));
    }
    if close.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
        return Err(input("--close must be a positive number"));
    }
    std::fs::create_dir_all(out)
        .map_err(|e| input(format!("{}: cannot create: {e}", out.display())))?;
    let started = std::time::Instant::now();
    let mut last = -1i64;
    let (result, graph) = vg::explore::explore(&w, &config, &mut |f| {
        let pct = (f * 100.0) as i64;
        if pct / 10 != last / 10 {
            last = pct;
            eprintln!("vg explore: {pct}% of {duration} s explored");
        }
    })?;
    vg::explore::write_outputs(out, world, &w, &config, &graph, &result)?;
    report(json, &result, |result| {
        format!(
            "{} nodes, {} links, {} non-links, {} components; link test {}/{} ({:.1}%; \
             median link {:.1} cm; baselines: declared at the start {:.1}%, random {:.1}%); \
             longest stall {:.0} s; in {:.1} s",
            result.nodes,
            result.links,
            result.nonlinks,
            result.components,
            result.link_test.succeeded,
            result.link_test.tried,
            100.0 * result.link_test.rate,
            100.0 * result.link_test.median_link_m,
            100.0 * result.link_test.start_declared_rate,
            100.0 * result.link_test.random_rate,
            result.longest_stall_s,
            started.elapsed().as_secs_f64()
        )
    })?;
    Ok(())
}

fn experiment(cmd: ExperimentCommand) -> Result<()> {
    let ExperimentCommand::Strategies {
        worlds,
        seeds,
        duration,
        strategies,
        trials,
        threads,
        json,
    } = cmd;
    if !(duration.is_finite() && duration > 0.0) {
        return Err(input("--duration must be a positive number of seconds"));
    }
    if seeds == 0 || trials == 0 {
        return Err(input("--seeds and --trials must be at least 1"));
    }
    let worlds = vg::experiment::load_worlds(&worlds)?;
    let specs: Vec<String> = match strategies {
        Some(list) => list.split(',').map(|s| s.trim().to_owned()).collect(),
        None => vg::experiment::STRATEGIES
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
    let e = vg::experiment::run(
        &worlds,
        &strategies,
        seeds,
        duration,
        trials,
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
        print!("{}", vg::experiment::table(&e));
    }
    Ok(())
}
