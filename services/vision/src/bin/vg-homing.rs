//! `vg-homing`: vision/ring and homing/goal in, homing/vector out, one vector per ring
//! (an inactive one while there is no goal).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use vg_interfaces::messages::{GoalCommand, HomingGoal, HomingVector};
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::{Bus, Subscriber};
use vg_node::process::{Counters, OnePerSeq, exit_with, input, parse_args};
use vg_vision::homer::{ArrivalConfig, Homer};
use vg_vision::homing::{HomingGrid, WarpModel};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Model {
    Exact,
    Approx,
}

/// Warping homing on the bus.
#[derive(Debug, Parser)]
#[command(name = "vg-homing", version)]
struct Args {
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Ring samples N (the grid has N α and N ψ values).
    #[arg(long, default_value_t = 72)]
    samples: usize,
    /// Warp equation: exact, or the paper's Eq. (4).
    #[arg(long, value_enum, default_value = "exact")]
    model: Model,
    /// Number of ρ values, from 0 up to --rho-max.
    #[arg(long, default_value_t = 20)]
    rho_steps: usize,
    /// Largest ρ = d/R searched.
    #[arg(long, default_value_t = 0.95)]
    rho_max: f64,
    #[command(flatten)]
    spin: vg_node::spin::SpinArgs,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-homing");
    vg_node::log::init("vg-homing");
    exit_with("vg-homing", run(&args))
}

/// The home vector message of one step's answer.
fn message(header: Header, v: &vg_vision::homer::HomeVector) -> HomingVector {
    match (v.goal_id, v.estimate) {
        (Some(id), Some(e)) => HomingVector {
            header,
            goal_id: id,
            direction_rad: v.direction_rad as f32,
            psi_rad: e.psi_rad as f32,
            rho: e.rho as f32,
            match_error: e.error as f32,
            active: 1,
            arrived: u8::from(v.arrived),
            reserved: [0; 6],
        },
        _ => HomingVector::inactive(header),
    }
}

fn run(args: &Args) -> Result<()> {
    vg_vision::homing::search_threads_asked().map_err(|e| input(e.to_string()))?;
    let max = vg_interfaces::messages::MAX_RING;
    if !(4..=max).contains(&args.samples) {
        return Err(input(format!("--samples {}: use 4…{max}", args.samples)));
    }
    if args.rho_steps < 2 || !(args.rho_max > 0.0 && args.rho_max < 1.0) {
        return Err(input(
            "--rho-steps must be at least 2 and --rho-max in (0, 1)",
        ));
    }
    let grid = HomingGrid::with_rho(args.samples, args.rho_steps, args.rho_max);
    let model = match args.model {
        Model::Exact => WarpModel::Exact,
        Model::Approx => WarpModel::Approx,
    };
    // Check the grid before joining the bus: bad flags exit 2 at once.
    vg_vision::homing::PreparedSnapshot::new(&vec![0.0; args.samples], &grid, model)
        .map_err(|e| input(e.to_string()))?;
    let mut homer = Homer::new(grid, model, ArrivalConfig::default());
    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "homing").context("joining the bus")?;
    let rings = bus.subscriber(&topics::VISION_RING)?;
    let goals = bus.subscriber(&topics::HOMING_GOAL)?;
    let vectors = bus.publisher(&topics::HOMING_VECTOR)?;
    let waitset = bus.waitset()?;
    let diagnostics = bus.publisher(&topics::DIAGNOSTICS)?;
    let mut counters = Counters::new(StageId::Homing);
    let _rings = vg_node::bus::attach(&waitset, &rings)?;
    let _goals = vg_node::bus::attach(&waitset, &goals)?;
    let mut once = OnePerSeq::<HomingVector>::new();
    let mut spin = vg_node::spin::ArrivalSpin::from_args(args.spin);
    loop {
        if !spin.wait(&waitset, || rings.has_samples() || goals.has_samples())? {
            return Ok(());
        }
        while let Some(ring) = rings.receive()? {
            let received = spin.received();
            // Goals after each ring is received: a goal sent in answer to frame k goes out
            // before the motion command that leads to ring k + 1, so it is queued by the
            // time that ring is, and applies from it on, however the processes are
            // scheduled.
            apply_goals(&goals, &mut homer)?;
            let seq = ring.header.seq;
            if !once.is_new(seq, |out| vectors.send(*out))? {
                counters.now.repeats += 1;
                continue;
            }
            let answer = match homer.step(ring.samples()) {
                Ok(v) => v,
                Err(e) => {
                    // A ring the goal cannot be compared with: say so, stop homing, and
                    // keep the loop going with an inactive vector.
                    counters.now.rejected += 1;
                    tracing::warn!("frame {seq}: {e}; goal cancelled");
                    homer.cancel();
                    homer.step(ring.samples())?
                }
            };
            let header = Header::forward_helped(
                &ring.header,
                StageId::Homing,
                &received,
                homer.helper_cpu_ns(),
            );
            let msg = message(header, &answer);
            vectors.send(msg)?;
            spin.hand_over();
            once.done(seq, msg);
            counters.now.frames += 1;
            counters.refused(rings.refused() + goals.refused());
            counters.spun(&spin);
            if let Some(d) = counters.due(seq) {
                diagnostics.send(d)?;
            }
        }
        // A goal with no ring yet: take it now (and consume its wake-up).
        apply_goals(&goals, &mut homer)?;
    }
}

/// Applies every goal waiting.
fn apply_goals(goals: &Subscriber<HomingGoal>, homer: &mut Homer) -> Result<()> {
    while let Some(goal) = goals.receive()? {
        match goal.command() {
            Some(GoalCommand::Home) => {
                if let Err(e) = homer.set_goal(goal.goal_id, goal.snapshot()) {
                    tracing::warn!("goal {} refused: {e}", goal.goal_id);
                    homer.cancel();
                }
            }
            Some(GoalCommand::Cancel) => homer.cancel(),
            None => tracing::warn!("goal message with unknown command {}", goal.command),
        }
    }
    Ok(())
}
