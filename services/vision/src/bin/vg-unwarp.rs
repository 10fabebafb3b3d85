//! `vg-unwarp`: camera/frame in, vision/ring out, one ring per frame.
//!
//! `--state FILE` keeps the temporal filter (and the last ring) in a file, written
//! before each ring is published: restarted by the supervisor (`VG_RESTARTS` ≥ 1), the
//! unwarper goes on from it, so a killed stage gives the rings it would have given. A
//! frame whose ring was saved but maybe not published (killed in between) gets the
//! saved ring again, not a second step of the filter.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use vg_interfaces::camera::MirrorCalibration;
use vg_interfaces::codec::{FileKind, read_state};
use vg_interfaces::messages::RingView;
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::Bus;
use vg_node::process::{Counters, OnePerSeq, exit_with, input, parse_args};
use vg_vision::unwarp::{UnwarpConfig, Unwarper, load_mirror};

/// Unwarps conical-mirror camera frames into ring views.
#[derive(Debug, Parser)]
#[command(name = "vg-unwarp", version)]
struct Args {
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Ring samples N.
    #[arg(long, default_value_t = 72)]
    samples: usize,
    /// Mirror calibration (TOML with centre_x_px, centre_y_px, inner_radius_px,
    /// outer_radius_px, inner_elevation_deg, outer_elevation_deg); default: the
    /// simulator's calibration for the frame's size.
    #[arg(long)]
    mirror: Option<PathBuf>,
    /// Weight of the new frame in the temporal low-pass (1: none).
    #[arg(long, default_value_t = 0.5)]
    temporal_weight: f32,
    /// Keep the temporal filter in this file; a restarted unwarper goes on from it.
    #[arg(long)]
    state: Option<PathBuf>,
    #[command(flatten)]
    spin: vg_node::spin::SpinArgs,
}

/// The state file.
const STATE_FILE: FileKind = FileKind {
    magic: *b"VGUNWST\0",
    version: 1,
    what: "unwarper state",
};

/// What [`STATE_FILE`] holds: the frame last answered, the filter after it, its ring.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct UnwarpState {
    seq: u64,
    filter: Option<Vec<f32>>,
    ring: Vec<f32>,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-unwarp");
    vg_node::log::init("vg-unwarp");
    exit_with("vg-unwarp", run(&args))
}

fn run(args: &Args) -> Result<()> {
    let mirror = args
        .mirror
        .as_deref()
        .map(load_mirror)
        .transpose()
        .map_err(input)?;
    let config = UnwarpConfig {
        samples: args.samples,
        temporal_weight: args.temporal_weight,
        ..UnwarpConfig::default()
    };
    // Check the configuration before joining the bus: bad flags exit 2 at once.
    Unwarper::new(
        &MirrorCalibration::for_square_image(256),
        256,
        256,
        config.clone(),
    )
    .map_err(|e| input(e.to_string()))?;
    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "unwarp").context("joining the bus")?;
    let frames = bus.subscriber(&topics::CAMERA_FRAME)?;
    let rings = bus.publisher(&topics::VISION_RING)?;
    let waitset = bus.waitset()?;
    let diagnostics = bus.publisher(&topics::DIAGNOSTICS)?;
    let _guard = vg_node::bus::attach(&waitset, &frames)?;
    let mut unwarper: Option<Unwarper> = None;
    let mut size = (0, 0);
    let mut counters = Counters::new(StageId::Unwarp);
    let mut once = OnePerSeq::<RingView>::new();
    let mut spin = vg_node::spin::ArrivalSpin::from_args(args.spin);
    // Restarted: the state the killed process saved, taken up with the first frame.
    let mut restored: Option<UnwarpState> = match &args.state {
        Some(path) if vg_node::process::restarts() > 0 => {
            let s: Option<UnwarpState> = read_state(&STATE_FILE, path)
                .map_err(|e| input(format!("{}: {e}", path.display())))?;
            if let Some(s) = &s {
                tracing::info!(
                    "restarted: going on from frame {} ({})",
                    s.seq,
                    path.display()
                );
            }
            s
        }
        _ => None,
    };
    let mut state_file = vg_node::process::state_file(&STATE_FILE, args.state.as_deref())?;
    loop {
        if !spin.wait(&waitset, || frames.has_samples())? {
            return Ok(());
        }
        while let Some(frame) = frames.receive()? {
            let received = spin.received();
            let seq = frame.header.seq;
            if !once.is_new(seq, |out| rings.send(*out))? {
                counters.now.repeats += 1;
                continue;
            }
            let (w, h) = (frame.width_px(), frame.height_px());
            let pixels = match frame.image() {
                Ok(p) => p,
                Err(e) => {
                    // A size beyond a frame's storage: only a faulty publisher sends one.
                    counters.now.rejected += 1;
                    let n = counters.now.rejected;
                    if n.is_power_of_two() {
                        tracing::warn!("frame {seq} rejected ({n} so far): {e}");
                    }
                    continue;
                }
            };
            if unwarper.is_none() || size != (w, h) {
                let m = mirror.unwrap_or_else(|| MirrorCalibration::for_square_image(w.min(h)));
                let u = Unwarper::new(&m, w, h, config.clone())
                    .map_err(|e| input(format!("frames of {w}x{h}: {e}")))?;
                unwarper = Some(u);
                size = (w, h);
            }
            let Some(u) = unwarper.as_mut() else {
                continue;
            };
            let ring = match restored.take() {
                // Saved, perhaps not published: the same ring again.
                Some(saved) if saved.seq == seq && saved.ring.len() == args.samples => {
                    u.restore_filter_state(saved.filter)
                        .map_err(|e| input(e.to_string()))?;
                    saved.ring
                }
                Some(saved) => {
                    u.restore_filter_state(saved.filter)
                        .map_err(|e| input(e.to_string()))?;
                    u.step(pixels, w, h)?
                }
                None => u.step(pixels, w, h)?,
            };
            if let Some((path, file)) = &mut state_file {
                let state = UnwarpState {
                    seq,
                    filter: u.filter_state().map(<[f32]>::to_vec),
                    ring: ring.clone(),
                };
                file.save(&state)
                    .with_context(|| format!("saving the state to {}", path.display()))?;
            }
            let msg = RingView::new(
                Header::forward(&frame.header, StageId::Unwarp, &received),
                &ring,
            )?;
            rings.send(msg)?;
            spin.hand_over();
            once.done(seq, msg);
            counters.now.frames += 1;
            counters.refused(frames.refused());
            counters.spun(&spin);
            if let Some(d) = counters.due(seq) {
                diagnostics.send(d)?;
            }
        }
    }
}
