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
    /// Overrides the launch file's clock.
    #[arg(long, value_enum)]
    pub clock: Option<vg_deploy::launch::Clock>,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Across hosts.
    #[command(flatten)]
    pub hosts: HostArgs,
}

/// The flags of a launch file across hosts (docs/launch.md, "Hosts").
#[derive(Debug, clap::Args)]
pub struct HostArgs {
    /// Start only this host's share of the launch file, and its bridge (default: every
    /// host, each in a bus space of its own on this machine).
    #[arg(long)]
    pub host: Option<String>,
    /// A Zenoh endpoint the started host's bridge listens on (tcp/0.0.0.0:7447); repeatable.
    #[arg(long)]
    pub zenoh_listen: Vec<String>,
    /// A Zenoh endpoint the started host's bridge connects to (tcp/192.168.1.10:7447);
    /// repeatable.
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// The prefix of the Zenoh keys, the same on every host (default: --prefix, which
    /// must then be the same on every host).
    #[arg(long)]
    pub zenoh_prefix: Option<String>,
}

impl HostArgs {
    fn start(self) -> vg_deploy::hosts::HostStart {
        vg_deploy::hosts::HostStart {
            only: self.host,
            listen: self.zenoh_listen,
            connect: self.zenoh_connect,
            key_prefix: self.zenoh_prefix,
        }
    }
}

/// The flags of `vg chaos`.
#[derive(Debug, clap::Args)]
pub struct ChaosArgs {
    /// Launch file (run it against your own before trusting a robot with it).
    #[arg(long, default_value = vg_deploy::run::DEFAULT_LAUNCH)]
    pub launch: PathBuf,
    /// World file.
    #[arg(long, default_value = DEFAULT_WORLD)]
    pub world: PathBuf,
    /// Wall-clock seconds: runs start until they are spent.
    #[arg(long, default_value_t = 600.0, allow_hyphen_values = true)]
    pub seconds: f64,
    /// Mean wall-clock seconds between kills (0: none — a soak).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    pub kill_every: f64,
    /// Seed of the runs and of the kills.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated seconds of exploration per run.
    #[arg(long, default_value_t = 300.0, allow_hyphen_values = true)]
    pub duration: f64,
    /// Navigation trials per run.
    #[arg(long, default_value_t = 5)]
    pub trials: usize,
    /// Overrides the launch file's clock (realtime for a soak at video rate).
    #[arg(long, value_enum)]
    pub clock: Option<vg_deploy::launch::Clock>,
    /// Reuse a calibration instead of driving it in every run.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Output folder of the runs (each replaces the last).
    #[arg(long, default_value = "out/chaos")]
    pub out: PathBuf,
    /// Print the report as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `vg chaos`: exit 0 when every run completed with nothing lost and nothing left, 1
/// otherwise.
pub fn chaos(a: ChaosArgs) -> Result<()> {
    let opts = vg_deploy::chaos::ChaosOptions {
        vg: std::env::current_exe()
            .map_err(|e| anyhow::anyhow!("cannot find the vg binary to start runs with: {e}"))?,
        run: vg_deploy::run::RunOptions {
            deploy: vg_deploy::run::DeployOptions {
                clock: a.clock,
                calibration: a.calibration,
                ..vg_deploy::run::DeployOptions::new(a.launch, a.world, a.seed, a.out, a.duration)
            },
            trials: a.trials,
        },
        seconds: a.seconds,
        kill_every_s: a.kill_every,
        seed: a.seed,
    };
    let report = vg_deploy::chaos::chaos(&opts, &|line: &str| {
        eprintln!("{}", vg_node::log::supervisor_line(line))
    })?;
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", vg_deploy::chaos::table(&report));
    }
    if !report.completed || report.lost > 0 || report.services_left > 0 {
        anyhow::bail!(
            "chaos: {} (lost {}, services left {})",
            if report.completed {
                "every run completed"
            } else {
                "a run did not complete"
            },
            report.lost,
            report.services_left
        );
    }
    Ok(())
}

/// The flags of `vg launch`.
#[derive(Debug, clap::Args)]
pub struct LaunchArgs {
    /// Launch file.
    pub file: PathBuf,
    /// Overrides the launch file's clock.
    #[arg(long, value_enum)]
    pub clock: Option<vg_deploy::launch::Clock>,
    /// Overrides the launch file's spin_us: each loop stage spins for its next sample
    /// for up to this many µs around the time it is due (realtime only; 0: block).
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=i64::from(vg_node::spin::MAX_SPIN_US)))]
    pub spin_us: Option<u32>,
    /// Overrides the launch file's spin_mode: `yield` (the stage spins, yielding the
    /// core each turn) or `idle` (the stage blocks; idle CPUs poll for the window).
    #[arg(long, value_enum)]
    pub spin_mode: Option<vg_node::spin::SpinMode>,
    /// Overrides the launch file's cpu_latency_us: hold a CPU latency request of this
    /// many µs while the deployment runs (0: idle CPUs poll; /dev/cpu_dma_latency), or
    /// `off` to hold none.
    #[arg(long, value_name = "US|off", value_parser = parse_cpu_latency)]
    pub cpu_latency_us: Option<CpuLatencyFlag>,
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
    /// Across hosts.
    #[command(flatten)]
    pub hosts: HostArgs,
}

/// The progress of `vg run` on stderr: a bar on a terminal; otherwise a line at each
/// phase and each tenth of it, as `vg explore` prints its progress.
struct Bar(indicatif::ProgressBar, std::cell::Cell<(u64, i64)>);

impl vg_deploy::run::Progress for Bar {
    fn phase(&self, name: &str, len: u64) {
        self.0.set_length(len);
        self.0.set_position(0);
        self.0.set_message(name.to_owned());
        self.1.set((len, -1));
        if self.0.is_hidden() {
            eprintln!(
                "{}",
                vg_node::log::supervisor_line(&format!("vg run: {name}"))
            );
        }
    }
    fn set(&self, done: u64) {
        self.0.set_position(done);
        let (len, last) = self.1.get();
        if !self.0.is_hidden() || len <= 1 {
            return;
        }
        let pct = (done.min(len) * 100 / len) as i64;
        if pct / 10 != last / 10 {
            self.1.set((len, pct));
            eprintln!(
                "{}",
                vg_node::log::supervisor_line(&format!(
                    "vg run: {} {pct}% ({done} of {len})",
                    self.0.message()
                ))
            );
        }
    }
    fn line(&self, line: &str) {
        // A hidden bar (stderr is no terminal) prints nothing, not even println.
        if self.0.is_hidden() {
            eprintln!("{}", vg_node::log::supervisor_line(line));
        } else {
            self.0.println(line);
        }
    }
}

/// `vg run`.
pub fn run(a: RunArgs) -> Result<()> {
    let opts = vg_deploy::run::RunOptions {
        deploy: vg_deploy::run::DeployOptions {
            prefix: a.prefix,
            clock: a.clock,
            calibration: a.calibration,
            calibration_segments: a.calibration_segments,
            hosts: a.hosts.start(),
            ..vg_deploy::run::DeployOptions::new(a.launch, a.world, a.seed, a.out, a.duration)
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
    let bar = Bar(bar, std::cell::Cell::new((0, -1)));
    let finished = vg_deploy::run::run(&opts, &bar);
    bar.0.finish_and_clear();
    let finished = finished?;
    let dir = &opts.deploy.out;
    crate::graph_plot::draw_graph(
        &dir.join("graph.png"),
        &finished.world,
        &finished.graph,
        &finished.summary.link_test.failed,
    )?;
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

/// `--cpu-latency-us`: µs, or `off` (`None`).
#[derive(Debug, Clone, Copy)]
pub struct CpuLatencyFlag(Option<u32>);

fn parse_cpu_latency(s: &str) -> Result<CpuLatencyFlag, String> {
    if s == "off" {
        return Ok(CpuLatencyFlag(None));
    }
    s.parse::<u32>()
        .map(|us| CpuLatencyFlag(Some(us)))
        .map_err(|_| format!("{s:?}: µs (0 or more) or `off`"))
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
        spin_us: a.spin_us,
        spin_mode: a.spin_mode,
        cpu_latency_us: a.cpu_latency_us.map(|CpuLatencyFlag(us)| us),
        duration_s: a.duration,
        calibration: a.calibration,
        calibration_segments: a.calibration_segments,
        hosts: a.hosts.start(),
    })
}

/// The flags of `vg navigate`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("goal").required(true).args(["to", "to_ring", "to_image"])))]
pub struct NavigateArgs {
    /// The goal: a node id, or a place name given with `vg graph label` (needs --dir).
    #[arg(long)]
    pub to: Option<String>,
    /// The goal as a ring view: a JSON file holding an array of the graph's ring length
    /// of numbers (needs --dir); it must match a node.
    #[arg(long)]
    pub to_ring: Option<PathBuf>,
    /// The goal as a raw camera image (PNG) of the place: a photo from the robot's
    /// camera, or `vg world render --camera-png` (needs --dir); it must match a node.
    #[arg(long)]
    pub to_image: Option<PathBuf>,
    /// The deployment's launch file, whose vg-unwarp settings (--mirror, --samples)
    /// --to-image unwarps the picture with.
    #[arg(long, default_value = "launch/sim.toml")]
    pub launch: PathBuf,
    /// The deployment's --out folder (its graph, calibration and place names), to check
    /// the goal before anything moves.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Service-name prefix of the deployment (default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 600.0, allow_hyphen_values = true)]
    pub timeout: f64,
}

/// `vg navigate`: exit 0 on arrival, 1 when the robot gave up (with why), 2 on bad input.
pub fn navigate(a: NavigateArgs) -> Result<()> {
    use vg_deploy::navigate::{Goal, Request, navigate};
    use vg_interfaces::messages::TrialState;
    let goal = match (a.to, a.to_ring, a.to_image) {
        (Some(to), None, None) => Goal::Node(to),
        (None, Some(ring), None) => Goal::Ring(ring),
        (None, None, Some(path)) => Goal::Image {
            path,
            launch: a.launch,
        },
        _ => {
            return Err(vg_node::process::input(
                "give one of --to, --to-ring and --to-image",
            ));
        }
    };
    let request = Request {
        prefix: super::prefix_or_default(a.prefix),
        dir: a.dir,
        goal,
        timeout_s: a.timeout,
    };
    let spinner = indicatif::ProgressBar::new_spinner();
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    spinner.set_message(format!("navigating on {}", request.prefix));
    let outcome = navigate(&request, |l| {
        if spinner.is_hidden() {
            println!("{l}");
        } else {
            spinner.println(l);
        }
    });
    spinner.finish_and_clear();
    let o = outcome?;
    let summary = format!(
        "node {}: {:.1} m driven in {:.1} s, {} replans, {} re-localisations",
        o.target, o.driven_m, o.elapsed_s, o.replans, o.relocalised
    );
    match o.state {
        TrialState::Arrived => {
            println!("arrived at {summary}");
            Ok(())
        }
        state => {
            let why = match state {
                TrialState::NotRecognised => "the view matched no node of the graph",
                TrialState::NoPath => "no path of links leads there",
                TrialState::TimedOut => "a homing run ran out of time",
                _ => "a hop and the way back to a known node both failed",
            };
            Err(anyhow::anyhow!("gave up on {summary}: {why}"))
        }
    }
}

/// `vg ps`: one line per live deployment, or a JSON array.
pub fn ps(json: bool) -> Result<()> {
    let list = vg_deploy::prefix::deployments()?;
    if json {
        println!("{}", serde_json::to_string(&list)?);
        return Ok(());
    }
    if list.is_empty() {
        println!("no deployment is running");
    }
    for d in &list {
        let procs: Vec<String> = d
            .processes
            .iter()
            .map(|m| format!("{} ({})", m.name, m.pid))
            .collect();
        println!(
            "{}  pid {}  up {:.0} s  {}",
            d.prefix,
            d.pid,
            d.uptime_s,
            procs.join(", ")
        );
    }
    Ok(())
}
