//! `vg`: viewgraph's command-line front door (DESIGN §7).
//!
//! Errors caused by input (files, flags, devices) print one line naming what was wrong
//! and exit with status 2; anything else exits with status 1.

#![warn(missing_docs)]

mod error;
mod world_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::error::InputError;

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
    /// Look at world files: a top view, or what the robot sees at a pose.
    World {
        #[command(subcommand)]
        command: world_cmd::WorldCommand,
    },
}

fn main() -> ExitCode {
    let cli = parse_args::<Cli>("vg");
    let result = match cli.command {
        Command::World { command } => world_cmd::run(command),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the chain of causes joined, never a backtrace.
            eprintln!("vg: {}", format!("{e:#}").replace('\n', " "));
            if e.downcast_ref::<InputError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Parses the command line; a bad flag prints one line and exits with status 2 (help and
/// version print as usual).
fn parse_args<T: clap::Parser>(bin: &str) -> T {
    T::try_parse().unwrap_or_else(|e| {
        use clap::error::ErrorKind;
        if matches!(
            e.kind(),
            ErrorKind::DisplayHelp
                | ErrorKind::DisplayVersion
                | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
        ) {
            let _ = e.print();
            std::process::exit(
                if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                    2
                } else {
                    0
                },
            );
        }
        let text = e.to_string();
        let first = text.lines().next().unwrap_or("bad arguments");
        eprintln!("{bin}: {}", first.trim_start_matches("error: "));
        std::process::exit(2);
    })
}
