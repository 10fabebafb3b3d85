//! `vg run` (the main job) and `vg launch` (supervise a launch file).

use std::path::PathBuf;

use crate::world_cmd::DEFAULT_WORLD;
use anyhow::Result;

/// The flags of `vg run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Launch file.
    #[arg(long, default_value = vg_deploy::run::DEFAULT_LAUNCH)]
    pub launch: PathBuf,
    /// World file.
    #[arg(long, default_value = DEFAULT_WORLD)]
    pub world: PathBuf,
    /// Simulated seconds of exploration, after the calibration drive (3000 s: the whole
    /// run takes about two minutes here in a release build).
    #[arg(long, default_value_t = 3000.0, allow_hyphen_values = true)]
    pub duration: f64,
    /// Seed of the run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created if missing; an earlier run's files are replaced).
    #[arg(long, default_value = "out/run")]
    pub out: PathBuf,
    /// Navigation trials.
    #[arg(long, default_value_t = 50)]
    pub trials: usize,
    /// Reuse a calibration (a run folder's calibration.json, copied to
    /// {calibration}) instead of the robot driving the calibration before exploring.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Segments of the calibration drive (two training pairs each; {calibration_segments}).
    #[arg(long, default_value_t = vg_graph::drive::DEFAULT_SEGMENTS)]
    pub calibration_segments: usize,
    /// Service-name prefix (default: one of this run's own).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The flags of `vg launch`.
#[derive(Debug, clap::Args)]
pub struct LaunchArgs {
    /// Launch file.
    pub file: PathBuf,
    /// Overrides the launch file's clock.
    #[arg(long, value_enum)]
    pub clock: Option<vg_deploy::launch::Clock>,
    /// World file ({world}).
    #[arg(long, default_value = DEFAULT_WORLD)]
    pub world: PathBuf,
    /// Seed ({seed}).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder ({out}).
    #[arg(long, default_value = "out/launch")]
    pub out: PathBuf,
    /// Service-name prefix ({prefix}; default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Simulated seconds of exploration ({duration}); default: until stopped.
    #[arg(long, default_value_t = f64::INFINITY, allow_hyphen_values = true)]
    pub duration: f64,
    /// Reuse a calibration (a run folder's calibration.json, copied to
    /// {calibration}) instead of the robot driving the calibration before exploring.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Segments of the calibration drive (two training pairs each; {calibration_segments}).
    #[arg(long, default_value_t = vg_graph::drive::DEFAULT_SEGMENTS)]
    pub calibration_segments: usize,
}

/// The progress bar of `vg run`, on stderr.
struct Bar(indicatif::ProgressBar);

impl vg_deploy::run::Progress for Bar {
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

/// `vg run`.
pub fn run(a: RunArgs) -> Result<()> {
    let opts = vg_deploy::run::RunOptions {
        deploy: vg_deploy::run::DeployOptions {
            launch: a.launch,
            world: a.world,
            seed: a.seed,
            out: a.out,
            prefix: a.prefix,
            clock: None,
            duration_s: a.duration,
            calibration: a.calibration,
            calibration_segments: a.calibration_segments,
        },
        trials: a.trials,
    };
    let json = a.json;
    let bar =
        indicatif::ProgressBar::with_draw_target(Some(1), indicatif::ProgressDrawTarget::stderr());
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} {msg:>10} [{bar:40}] {pos}/{len}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let bar = Bar(bar);
    let finished = vg_deploy::run::run(&opts, &bar);
    bar.0.finish_and_clear();
    let finished = finished?;
    let dir = &opts.deploy.out;
    crate::graph_plot::draw_graph(&dir.join("graph.png"), &finished.world, &finished.graph)?;
    crate::graph_plot::draw_growth(&dir.join("growth.png"), &finished.summary.growth)?;
    let latency = &finished.latency;
    crate::latency_plot::draw_cdf(
        latency,
        &dir.join("latency.png"),
        &format!(
            "loop latency, {} frames ({})",
            latency.frames(),
            finished.summary.clock.name()
        ),
    )?;
    let summary = finished.summary;
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", vg_deploy::run::table(&summary));
        println!("report in {}", opts.deploy.out.display());
    }
    Ok(())
}

/// `vg launch`.
pub fn launch(a: LaunchArgs) -> Result<()> {
    vg_deploy::run::launch(&vg_deploy::run::DeployOptions {
        launch: a.file,
        world: a.world,
        seed: a.seed,
        out: a.out,
        prefix: a.prefix,
        clock: a.clock,
        duration_s: a.duration,
        calibration: a.calibration,
        calibration_segments: a.calibration_segments,
    })
}
