//! `vg`: viewgraph's command-line front door (the commands: README.md).
//!
//! Errors caused by input (files, flags, devices) print one line naming what was wrong
//! and exit with status 2; anything else exits with status 1. With `--json`, a command
//! prints one JSON object on stdout and nothing else there; progress goes to stderr.

// The flags' doc comments are clap's help text, where `<deg>` is a placeholder, not HTML.
#![allow(rustdoc::invalid_html_tags)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vg_node::process::{InvalidParam, input, parse_args};

mod bench_bus;
mod cli;
mod error;
mod eval_plot;
mod graph_plot;
mod inject;
mod latency_plot;
mod plot;
mod record;
mod topic_cmd;
mod view;
mod world_cmd;

/// viewgraph: learn a view graph of an open environment from a 360° camera, and navigate
/// on it.
#[derive(Debug, Parser)]
#[command(name = "vg", version, propagate_version = true)]
struct Cli {
    /// Log lines as text (`process: message`) or one JSON object a line (the processes a
    /// deployment starts log the same way); RUST_LOG filters them (e.g. vg_graph=debug).
    #[arg(long, global = true, value_enum)]
    log_format: Option<vg_node::log::LogFormat>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job: the deployment as separate processes — explore, then the link test
    /// and navigation trials through them; writes the report to --out.
    Run(cli::deploy::RunArgs),
    /// Starts and supervises the processes a launch file names, until Ctrl-C.
    Launch(cli::deploy::LaunchArgs),
    /// The main job again and again, killing a random process at random moments:
    /// reports kills, restarts, what was lost, services left and memory growth.
    Chaos(cli::deploy::ChaosArgs),
    /// The deployments running on this machine: prefix, the holder's pid, uptime, the
    /// processes it started.
    Ps {
        /// Print one JSON array on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Go to a node, a named place or a view, from wherever the robot of a running
    /// deployment stands: it recognises its start, plans and drives.
    Navigate(cli::deploy::NavigateArgs),
    /// Per-stage and end-to-end latency of the running loop, from the hop trace of
    /// robot/motion.
    Trace(cli::bus::TraceArgs),
    /// Records topics of the running bus into a file, until --seconds or Ctrl-C.
    Record(cli::bus::RecordArgs),
    /// Serves the running deployment to Foxglove over its WebSocket protocol (open
    /// Foxglove, "Open connection → Foxglove WebSocket", ws://127.0.0.1:8765).
    View(cli::bus::ViewArgs),
    /// Republishes a recording with its original timing (or --speed times faster).
    Replay(cli::bus::ReplayArgs),
    /// Introspection of the running bus.
    Topic {
        #[command(subcommand)]
        command: cli::bus::TopicCommand,
    },
    /// Look at world files: a top view, or what the robot sees at a pose.
    World {
        #[command(subcommand)]
        command: world_cmd::WorldCommand,
    },
    /// A learnt graph: export it for other tools.
    Graph {
        #[command(subcommand)]
        command: cli::graph::GraphCommand,
    },
    /// The paper's evaluations.
    Eval {
        #[command(subcommand)]
        command: cli::eval::EvalCommand,
    },
    /// In-process exploration (sim, unwarp, homing, graph learning in lockstep), then
    /// the link test; writes graph.bin, graph.png and growth.png to --out.
    Explore(cli::explore::ExploreArgs),
    /// Experiments across worlds, seeds and settings.
    Experiment {
        #[command(subcommand)]
        command: cli::experiment::ExperimentCommand,
    },
    /// Benchmarks measured in one run.
    Bench {
        #[command(subcommand)]
        command: cli::bench::BenchCommand,
    },
    /// Prints a completion script for a shell: `source <(vg completions bash)`, or save
    /// it where the shell loads completions from.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
}

/// Whether `e` is a write to a pipe whose reader has gone.
fn broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn main() -> ExitCode {
    let cli = parse_args::<Cli>("vg");
    vg_node::log::init_as(
        "vg",
        cli.log_format
            .unwrap_or_else(vg_node::log::LogFormat::from_env),
    );
    // The one variable the search helper reads, checked before any command searches
    // (the searches themselves fall back to one thread rather than fail mid-run).
    if let Err(e) = vg_vision::homing::search_threads_asked() {
        return vg_node::process::exit_with_cli("vg", Err(input(e.to_string())));
    }
    let result = match cli.command {
        Command::Run(a) => cli::deploy::run(a),
        Command::Launch(a) => cli::deploy::launch(a),
        Command::Chaos(a) => cli::deploy::chaos(a),
        Command::Ps { json } => cli::deploy::ps(json),
        Command::Navigate(a) => cli::deploy::navigate(a),
        Command::Trace(a) => cli::bus::trace(a),
        Command::Record(a) => cli::bus::record(a),
        Command::View(a) => cli::bus::view(a),
        Command::Replay(a) => cli::bus::replay(a),
        Command::Topic { command } => cli::bus::topic(command),
        Command::World { command } => world_cmd::run(command),
        Command::Graph {
            command: cli::graph::GraphCommand::Export { dir, format, out },
        } => vg_eval::export::export(&dir, format, out.as_deref()),
        Command::Graph {
            command: cli::graph::GraphCommand::Show { dir, png },
        } => graph_plot::show(&dir, &png),
        Command::Graph {
            command: cli::graph::GraphCommand::Label { dir, node, name },
        } => vg_eval::labels::label(&dir, node, &name).map(|l| {
            println!(
                "{name} is node {node} ({} names in {})",
                l.labels.len(),
                dir.join(vg_eval::labels::FILE).display()
            );
        }),
        Command::Eval { command } => cli::eval::eval(command),
        Command::Explore(a) => cli::explore::explore(a),
        Command::Experiment { command } => cli::experiment::experiment(command),
        Command::Bench { command } => cli::bench::bench(command),
        Command::Completions { shell } => {
            use clap::CommandFactory;
            let mut out = Vec::new();
            clap_complete::generate(shell, &mut Cli::command(), "vg", &mut out);
            use std::io::Write;
            std::io::stdout()
                .write_all(&out)
                .map_err(anyhow::Error::from)
        }
    };
    // A reader that went away (`vg … | head`) ends the command quietly, as for any
    // Unix tool.
    let result = match result {
        Err(e) if broken_pipe(&e) => Ok(()),
        r => r,
    };
    vg_node::process::exit_with_cli("vg", result.map_err(as_typed))
}

/// The flags whose names are not the library's parameter with `-` for `_`.
const FLAGS: [(&str, &str); 4] = [
    ("timeout_s", "--timeout"),
    ("duration_s", "--duration"),
    ("n_train", "--train"),
    ("n_test", "--test"),
];

/// The flag the user typed for a library's parameter `param`.
fn flag(param: &str) -> String {
    FLAGS.iter().find(|(p, _)| *p == param).map_or_else(
        || format!("--{}", param.replace('_', "-")),
        |(_, f)| (*f).to_owned(),
    )
}

/// A library's complaint about a parameter, told with the flag as the user typed it.
fn as_typed(e: anyhow::Error) -> anyhow::Error {
    match e.downcast_ref::<InvalidParam>() {
        Some(p) => input(format!("{} must {}", flag(p.param), p.must)),
        None => e,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_library_parameter_is_told_as_its_flag() {
        let e = as_typed(vg_node::process::invalid("duration_s", "be positive"));
        assert_eq!(e.to_string(), "--duration must be positive");
        assert!(vg_node::process::is_input(&e));
        assert_eq!(flag("t_d"), "--t-d");
        assert_eq!(flag("rate_hz"), "--rate-hz");
        assert_eq!(flag("n_train"), "--train");
    }
}
