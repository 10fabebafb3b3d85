//! `vg-bridge`: this host's bus ↔ Zenoh (the library's documentation says how).
//! `vg launch --host H` starts it with the topics that cross, worked out from the launch
//! file; run by hand, it takes them as flags.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use vg_bridge::{ControlRole, Options, ZenohOptions};
use vg_interfaces::topics;
use vg_node::process::{exit_with, input, parse_args};

/// Forwards topics between this host's iceoryx2 bus and Zenoh.
#[derive(Debug, Parser)]
#[command(name = "vg-bridge", version)]
struct Args {
    /// Service-name prefix of this host's bus.
    #[arg(long)]
    prefix: Option<String>,
    /// Prefix of the Zenoh keys, the same on every host (default: --prefix).
    #[arg(long)]
    key_prefix: Option<String>,
    /// This host's name, as the launch file's `host`.
    #[arg(long)]
    host: String,
    /// Topics to send to the other hosts, comma-separated.
    #[arg(long, value_delimiter = ',')]
    send: Vec<String>,
    /// Topics to receive from the other hosts, comma-separated.
    #[arg(long, value_delimiter = ',')]
    receive: Vec<String>,
    /// The bridge's part in sim/control: serve (the simulator is here), forward (it is
    /// on another host) or none.
    #[arg(long, value_enum, default_value = "none")]
    control: ControlRole,
    /// A Zenoh configuration file (JSON5) to start from.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Zenoh mode: peer or client.
    #[arg(long)]
    zenoh_mode: Option<String>,
    /// An endpoint to listen on (tcp/0.0.0.0:7447); repeatable.
    #[arg(long)]
    zenoh_listen: Vec<String>,
    /// An endpoint to connect to (tcp/192.168.1.10:7447); repeatable.
    #[arg(long)]
    zenoh_connect: Vec<String>,
    /// A Zenoh configuration key and its JSON5 value, KEY=VALUE; repeatable.
    #[arg(long)]
    zenoh_set: Vec<String>,
    /// Estimate each peer's clock offset by pings even on this machine's boot (where
    /// the clocks are one and the offset is 0: how good the estimate is).
    #[arg(long)]
    estimate_offset: bool,
    /// Check the flags and the Zenoh configuration, then exit (0, or 2 with the fault)
    /// without starting: what the supervisor does before anything starts.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-bridge");
    vg_node::log::init("vg-bridge");
    exit_with("vg-bridge", run(args))
}

fn run(args: Args) -> Result<()> {
    let check = args.check;
    let prefix = args.prefix.unwrap_or_else(topics::default_prefix);
    let mut set = Vec::new();
    for kv in &args.zenoh_set {
        let Some((k, v)) = kv.split_once('=') else {
            return Err(input(format!("--zenoh-set {kv:?}: give KEY=VALUE")));
        };
        set.push((k.trim().to_owned(), v.trim().to_owned()));
    }
    let opts = Options {
        key_prefix: args.key_prefix.unwrap_or_else(|| prefix.clone()),
        prefix,
        host: args.host,
        send: args.send,
        receive: args.receive,
        control: args.control,
        zenoh: ZenohOptions {
            config_file: args.zenoh_config,
            mode: args.zenoh_mode,
            listen: args.zenoh_listen,
            connect: args.zenoh_connect,
            set,
        },
        estimate_offset: args.estimate_offset,
    };
    if check {
        return vg_bridge::check(&opts);
    }
    vg_bridge::run(&opts)
}
