//! `vg navigate`: "go there" against a running deployment. The goal — a node id, a
//! place name (`labels.json`), a raw camera image (PNG) unwarped as the deployment's
//! camera is, or a ring view (a JSON array of N floats) — is resolved
//! to a node of the deployment's graph first; then a `goto` request goes to the graph
//! process on `graph/command`, which recognises where the robot stands from its view,
//! plans and drives ([`vg_graph::route::Route::goto`]), and reports on `graph/trial`
//! each time it heads for another node. This follows those reports to the end.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Result;
use vg_eval::labels;
use vg_interfaces::camera::MirrorCalibration;
use vg_vision::camera_png;
use vg_vision::unwarp::{UnwarpConfig, Unwarper, load_mirror};

use crate::launch::Launch;
use vg_graph::calibration::Calibration;
use vg_graph::place::{Place, recognise};
use vg_graph::{LearnerConfig, Strategy, ViewGraph};
use vg_interfaces::messages::{GraphCommand, NO_NODE, TrialKind, TrialReport, TrialState};
use vg_interfaces::{Header, monotonic_ns, topics};
use vg_node::bus::Bus;
use vg_node::process::input;

/// What to go to.
#[derive(Debug, Clone, PartialEq)]
pub enum Goal {
    /// A node id, or a place name of the folder's labels.json.
    Node(String),
    /// A ring view in a JSON file: an array of the graph's ring length of floats.
    Ring(PathBuf),
    /// A raw camera image (PNG) of the goal place, unwarped as the deployment's
    /// `vg-unwarp` process of `launch` unwarps the live camera.
    Image {
        /// The picture.
        path: PathBuf,
        /// The deployment's launch file (its `vg-unwarp` --mirror and --samples).
        launch: PathBuf,
    },
}

/// A navigation request.
#[derive(Debug, Clone)]
pub struct Request {
    /// The deployment's prefix.
    pub prefix: String,
    /// Its --out folder (graph.bin and journal, calibration.json, labels.json); without
    /// it only a node id can be the goal.
    pub dir: Option<PathBuf>,
    /// The goal.
    pub goal: Goal,
    /// Seconds to wait for the graph process to take the request and for the route.
    pub timeout_s: f64,
}

/// How it ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// The target node.
    pub target: u64,
    /// The final state.
    pub state: TrialState,
    /// The start node the graph process recognised.
    pub start: Option<u64>,
    /// Distance driven, m.
    pub driven_m: f64,
    /// Links given up on the way.
    pub replans: u32,
    /// Re-localisations on the way.
    pub relocalised: u32,
    /// Seconds from the request to the end.
    pub elapsed_s: f64,
}

/// The classifier a folder's graph was learnt with: calibration.json, else run.json's
/// threshold.
fn classifier(dir: &Path) -> Result<LearnerConfig> {
    let strategy = Strategy::parse("default").map_err(input)?;
    let cal = dir.join("calibration.json");
    if cal.exists() {
        let c = Calibration::load(&cal).map_err(|e| input(e.to_string()))?;
        return Ok(LearnerConfig::uncalibrated(c.t_d_m, strategy, 0).calibrated(&c));
    }
    let (info, world, _) = vg_eval::run_info::load(dir)?;
    let t_d = info.t_d_m.unwrap_or(0.1 * world.diagonal_m());
    Ok(LearnerConfig::new(info.close_threshold, t_d, strategy, 0))
}

/// Reads a ring view: a JSON array of `len` finite numbers.
pub fn read_ring(path: &Path, len: usize) -> Result<Vec<f32>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input(format!("{}: cannot read: {e}", path.display())))?;
    let v: Vec<f64> = serde_json::from_str(&text).map_err(|e| {
        input(format!(
            "{}: not a JSON array of numbers: {e}",
            path.display()
        ))
    })?;
    if v.len() != len {
        return Err(input(format!(
            "{}: a ring of {} samples, the graph's have {len}",
            path.display(),
            v.len()
        )));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(input(format!(
            "{}: sample {i} is not finite",
            path.display()
        )));
    }
    Ok(v.into_iter().map(|x| x as f32).collect())
}

/// The `vg-unwarp` settings of a launch file: its `--mirror` calibration (None: the
/// default for the frame's size, as vg-unwarp does) and `--samples`.
fn unwarp_settings(launch: &Path) -> Result<(Option<MirrorCalibration>, usize)> {
    let l = Launch::load(launch)?;
    let unwarp: Vec<_> = l
        .file
        .process
        .iter()
        .filter(|p| Path::new(&p.exec).file_name() == Some("vg-unwarp".as_ref()))
        .collect();
    let [p] = unwarp.as_slice() else {
        return Err(input(format!(
            "{}: {} vg-unwarp processes; --to-image needs the one whose unwarping it repeats",
            launch.display(),
            unwarp.len()
        )));
    };
    let value = |flag: &str| -> Option<&str> {
        let eq = format!("{flag}=");
        p.args.iter().enumerate().find_map(|(i, a)| {
            if a == flag {
                p.args.get(i + 1).map(String::as_str)
            } else {
                a.strip_prefix(&eq)
            }
        })
    };
    let mirror = match value("--mirror") {
        Some(m) if m.contains('{') => {
            return Err(input(format!(
                "{}: vg-unwarp's --mirror {m} has a placeholder; give a file path",
                launch.display()
            )));
        }
        Some(m) => Some(load_mirror(Path::new(m)).map_err(input)?),
        None => None,
    };
    let samples = match value("--samples") {
        Some(n) => n.parse().map_err(|_| {
            input(format!(
                "{}: vg-unwarp's --samples {n} is not a whole number",
                launch.display()
            ))
        })?,
        None => UnwarpConfig::default().samples,
    };
    Ok((mirror, samples))
}

/// The ring view of a raw camera image: one frame through the deployment's unwarping
/// (a single frame, so the temporal low-pass passes it as it is).
pub fn ring_of_image(image: &Path, launch: &Path, len: usize) -> Result<Vec<f32>> {
    let img = camera_png::read(image).map_err(|e| input(e.to_string()))?;
    let (mirror, samples) = unwarp_settings(launch)?;
    if samples != len {
        return Err(input(format!(
            "{}: vg-unwarp makes rings of {samples} samples, the graph's have {len}",
            launch.display()
        )));
    }
    let mirror =
        mirror.unwrap_or_else(|| MirrorCalibration::for_square_image(img.width.min(img.height)));
    let config = UnwarpConfig {
        samples,
        ..UnwarpConfig::default()
    };
    let mut unwarper = Unwarper::new(&mirror, img.width, img.height, config)
        .map_err(|e| input(format!("{}: {e}", image.display())))?;
    unwarper
        .step(&img.pixels, img.width, img.height)
        .map_err(|e| input(format!("{}: {e}", image.display())))
}

/// The node the goal names, checked against the folder's graph where there is one.
/// A ring that matches no node is an error of its own (not bad input: exit 1).
pub fn resolve(goal: &Goal, dir: Option<&Path>) -> Result<u64> {
    let graph: Option<ViewGraph> = dir.map(labels::committed_graph).transpose()?;
    let id = match goal {
        Goal::Node(s) => {
            let names = match dir {
                Some(d) => labels::load(d)?,
                None => labels::Labels::default(),
            };
            if s.parse::<u64>().is_err() && dir.is_none() {
                return Err(input(format!(
                    "--to {s:?} is a name: give the deployment's folder with --dir"
                )));
            }
            labels::resolve(&names, s)?
        }
        Goal::Ring(path) | Goal::Image { path, .. } => {
            let (Some(dir), Some(graph)) = (dir, graph.as_ref()) else {
                return Err(input(format!(
                    "{} needs the deployment's folder (--dir)",
                    if matches!(goal, Goal::Ring(_)) {
                        "--to-ring"
                    } else {
                        "--to-image"
                    }
                )));
            };
            let ring = match goal {
                Goal::Image { launch, .. } => ring_of_image(path, launch, graph.ring_len())?,
                _ => read_ring(path, graph.ring_len())?,
            };
            let config = classifier(dir)?;
            let r = recognise(graph, &ring, &config)?;
            return match r.place {
                Place::At(k) | Place::Near(k) => Ok(k),
                Place::Ambiguous => Err(anyhow::anyhow!(
                    "{}: not recognised: the view fits places far apart (nodes {})",
                    path.display(),
                    r.candidates
                        .iter()
                        .filter(|c| c.close)
                        .map(|c| c.node.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
                Place::NotRecognised => Err(anyhow::anyhow!(
                    "{}: not recognised: no node's snapshot is close to it",
                    path.display()
                )),
            };
        }
    };
    if let Some(g) = &graph
        && g.node(id).is_none()
    {
        return Err(input(format!(
            "the graph has no node {id} (it has 0…{})",
            g.node_count().saturating_sub(1)
        )));
    }
    Ok(id)
}

/// Sends the request and follows the route; `line` gets one line per step.
pub fn navigate(request: &Request, mut line: impl FnMut(&str)) -> Result<Outcome> {
    if !(request.timeout_s.is_finite() && request.timeout_s > 0.0) {
        return Err(vg_node::process::invalid(
            "timeout_s",
            "be a positive number",
        ));
    }
    let target = resolve(&request.goal, request.dir.as_deref())?;
    let bus = Bus::open(&request.prefix, "vg-navigate")?;
    let reports = bus.subscriber(&topics::GRAPH_TRIAL)?;
    let commands = bus.publisher(&topics::GRAPH_COMMAND)?;
    let trial = monotonic_ns() | (1 << 63);
    let command = GraphCommand {
        header: Header::new(0, monotonic_ns()),
        trial,
        kind: TrialKind::Goto as u32,
        reserved: 0,
        from: NO_NODE,
        target,
        start_seq: 0,
    };
    let begun = Instant::now();
    let deadline = begun + Duration::from_secs_f64(request.timeout_s);
    let mut sent_at: Option<Instant> = None;
    let mut taken = false;
    let (mut start, mut toward, mut hop_began) = (None, None::<u64>, Instant::now());
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Err(anyhow::anyhow!(
                "no {} from the graph process of {} in {:.0} s{}",
                if taken { "end of the route" } else { "answer" },
                request.prefix,
                request.timeout_s,
                if taken {
                    ""
                } else {
                    " (is a deployment running on that prefix, past its exploration?)"
                }
            ));
        }
        // Until it is taken, the request is sent again every second (a graph process
        // ignores a repeat of the trial under way).
        if !taken && sent_at.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
            commands.send(command)?;
            sent_at = Some(now);
        }
        let Some(r) = reports.receive_timeout(Duration::from_millis(100))? else {
            continue;
        };
        let r: TrialReport = *r;
        if r.trial != trial {
            continue;
        }
        let state = TrialState::from_u32(r.state);
        if state == Some(TrialState::Refused) {
            return Err(anyhow::anyhow!(
                "the graph process refused to navigate to node {target}: it is still \
                 calibrating or exploring (its stderr says which)"
            ));
        }
        taken = true;
        let known = |n: u64| (n != NO_NODE).then_some(n);
        if start.is_none()
            && let Some(s) = known(r.start_node)
        {
            start = Some(s);
            line(&format!("recognised: at node {s}"));
        }
        if let Some(t) = known(r.toward_node)
            && toward != Some(t)
        {
            if let Some(prev) = toward {
                line(&format!(
                    "  arrived at node {prev} ({:.1} s)",
                    hop_began.elapsed().as_secs_f64()
                ));
            }
            let from = toward
                .or(start)
                .map_or("here".to_string(), |s| format!("node {s}"));
            line(&format!("{from} → {t}: homing…"));
            toward = Some(t);
            hop_began = Instant::now();
        }
        match state {
            Some(TrialState::Started) | None => continue,
            Some(end) => {
                return Ok(Outcome {
                    target,
                    state: end,
                    start,
                    driven_m: r.driven_m,
                    replans: r.replans,
                    relocalised: r.relocalised,
                    elapsed_s: begun.elapsed().as_secs_f64(),
                });
            }
        }
    }
}
