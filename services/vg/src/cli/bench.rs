//! `vg bench`: benchmarks measured in one run.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use super::report;
use crate::world_cmd::{DEFAULT_WORLD, load_world};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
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
        #[arg(long, default_value = vg_deploy::run::DEFAULT_LAUNCH)]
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
        transport: crate::bench_bus::Transport,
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
    /// Place recognition's search: the 5 nearest of 1000 stored views by the aligned
    /// distance, pruned by the spectral bound, against computing every distance.
    Place {
        /// World file the views come from.
        #[arg(long, default_value = DEFAULT_WORLD)]
        world: PathBuf,
        /// Stored views (nodes), at random free poses.
        #[arg(long, default_value_t = 1000)]
        nodes: usize,
        /// Queries timed, at other random poses.
        #[arg(long, default_value_t = 200)]
        queries: usize,
        /// Neighbours asked for.
        #[arg(long, default_value_t = 5)]
        k: usize,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// `vg bench`.
pub fn bench(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Bus {
            bytes,
            frames,
            json,
        } => {
            let r = crate::bench_bus::bus(bytes, frames, &|l| eprintln!("{l}"))?;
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
            let r = crate::bench_bus::bench_loop(&launch, &world, seconds, &|l| eprintln!("{l}"))?;
            report(json, &r, |r| {
                format!(
                    "lockstep loop {:.0} frames/s; header ring of {} processes {:.0} frames/s ({:.2} of it)",
                    r.loop_fps,
                    crate::bench_bus::RING_LEN,
                    r.ring_fps,
                    r.ratio
                )
            })?;
            Ok(())
        }
        BenchCommand::Ring { index, prefix } => crate::bench_bus::ring_peer(index, &prefix),
        BenchCommand::Peer {
            transport,
            prefix,
            socket,
            frames,
        } => crate::bench_bus::peer(transport, &prefix, &socket, frames),
        BenchCommand::Homing {
            world,
            inputs,
            repeats,
            json,
        } => {
            let w = load_world(&world)?;
            let r = vg_eval::bench::homing(&w, inputs, repeats, 1)?;
            report(json, &r, |r| {
                format!(
                    "homing {} at N = {}: reference {:.0} µs, fast {:.1} µs ({:.1} µs in kept buffers, {:.1} µs on {} threads), {:.0}x, same result: {}; a new goal {:.0} µs ({:.0} µs in the last goal's buffers)",
                    r.grid,
                    r.ring,
                    r.naive_us,
                    r.fast_us,
                    r.fast_kept_us,
                    r.fast_shared_us,
                    r.shared_threads,
                    r.speedup,
                    r.same_result,
                    r.goal_us,
                    r.goal_in_place_us
                )
            })?;
            Ok(())
        }
        BenchCommand::Place {
            world,
            nodes,
            queries,
            k,
            json,
        } => {
            let w = load_world(&world)?;
            let r = vg_eval::bench::place(&w, nodes, queries, k, 1)?;
            report(json, &r, |r| {
                format!(
                    "the {} nearest of {} views at N = {}, median of {} queries: pruned {:.1} µs, every distance {:.0} µs, {:.1}x, same result: {}",
                    r.k,
                    r.nodes,
                    r.ring,
                    r.queries,
                    r.pruned_us,
                    r.brute_us,
                    r.speedup,
                    r.same_result
                )
            })?;
            Ok(())
        }
    }
}
