//! The bus tools: `vg trace`, `vg record`, `vg replay`, `vg topic`.

use std::path::PathBuf;

use crate::error::input;
use anyhow::Result;
use clap::Subcommand;

use super::{prefix_or_default, report};

/// The flags of `vg trace`.
#[derive(Debug, clap::Args)]
pub struct TraceArgs {
    /// Seconds to listen.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Service-name prefix of the deployment (default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Draw a histogram per stage into this PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Write the frames' hop traces as Chrome trace-event JSON (open it in Perfetto,
    /// ui.perfetto.dev, or chrome://tracing).
    #[arg(long)]
    pub perfetto: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// The topic whose hop traces are read: robot/motion, the end of the loop, or any
    /// other (vision/ring or camera/frame on the host they cross to: the bridge's hop
    /// for a ring or a frame).
    #[arg(long, default_value = vg_interfaces::topics::ROBOT_MOTION.name)]
    pub topic: String,
}

/// The flags of `vg record`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct RecordArgs {
    /// `vg record info F.mcap`.
    #[command(subcommand)]
    pub command: Option<RecordCommand>,
    /// The recording file, MCAP (created or replaced; name it F.mcap).
    #[arg(required = true)]
    pub file: Option<PathBuf>,
    /// Topics, comma-separated, e.g. camera/frame,vision/ring; `all` for every topic.
    #[arg(long, required = true)]
    pub topics: Option<String>,
    /// Service-name prefix of the deployment (default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Log times: the simulator's (sim/pose), the wall clock, or auto (the simulator's
    /// when one is running at the start).
    #[arg(long, value_enum, default_value_t = crate::record::ClockChoice::Auto)]
    pub clock: crate::record::ClockChoice,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The flags of `vg view`.
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// Service-name prefix of the deployment (default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Where to serve (loopback unless told otherwise; port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub bind: std::net::SocketAddr,
    /// The topics shown, comma-separated, or `all` (default: the camera, the ring, the
    /// pose, the homing goal and vector, the motion, graph events and trials).
    #[arg(long)]
    pub topics: Option<String>,
    /// The run folder (`--out` of `vg launch` or `vg run`): its graph.bin and journal are
    /// drawn first, for a viewer started after exploration began.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Scheduling priority (nice, 0–19): the viewer yields the CPU to the loop's stages.
    #[arg(long, default_value_t = 10)]
    pub nice: i32,
    /// Print one JSON object on stdout when it stops.
    #[arg(long)]
    pub json: bool,
}

/// `vg record`'s subcommands.
#[derive(Debug, Subcommand)]
pub enum RecordCommand {
    /// What a recording holds: channels, schemas, message counts, duration (as `ros2 bag
    /// info`).
    Info {
        /// The recording.
        file: PathBuf,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// The flags of `vg replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording file.
    pub file: PathBuf,
    /// Pace: 1 the recorded timing, 2 twice as fast.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Publish only these recorded topics (comma-separated).
    #[arg(long)]
    pub topics: Option<String>,
    /// Service-name prefix to publish on (default vg-$USER).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Start from this sequence number (earlier samples are skipped).
    #[arg(long, default_value_t = 0)]
    pub from_seq: u64,
    /// Seconds to wait for subscribers before the first sample.
    #[arg(long, default_value_t = 5.0)]
    pub wait_s: f64,
    /// Replay camera frames even where a live camera (a simulator or driver) already
    /// publishes them: the subscribers then see both.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// Our topics on the bus, with their publishers and subscribers.
    List {
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long, conflicts_with = "all")]
        prefix: Option<String>,
        /// Every deployment on this machine, each under its prefix.
        #[arg(long)]
        all: bool,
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
        /// Stop after the first sample (as --count 1).
        #[arg(long, conflicts_with = "count")]
        once: bool,
        /// One JSON object a line: the sample's fields, the header's hops made.
        #[arg(long)]
        json: bool,
        /// Save the first frame of camera/frame as a PNG and stop.
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Malformed samples on a live deployment's topics, at a multiple of each topic's
    /// rate: a test that every subscriber refuses and counts them (see `vg trace`).
    Inject {
        /// Topics to garble (default: every topic).
        topics: Vec<String>,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Seconds to inject for.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Garbage rate as a multiple of each topic's rate (at least this many Hz).
        #[arg(long, default_value_t = 10.0)]
        factor: f64,
        /// Seconds to listen first, to learn each topic's rate.
        #[arg(long, default_value_t = 2.0)]
        measure: f64,
        /// Seed of the garbage.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Leave sim/control alone (by default it gets garbage requests too).
        #[arg(long)]
        no_control: bool,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Sends one sample on a command topic (graph/command), its fields as JSON: e.g.
    /// '{"kind": "goto", "target": 12}' — unnamed fields take their defaults (a fresh
    /// trial id, the trial starting at once).
    Pub {
        /// The topic: graph/command.
        topic: String,
        /// The sample's fields, a JSON object.
        sample: String,
        /// Service-name prefix of the deployment (default vg-$USER).
        #[arg(long)]
        prefix: Option<String>,
        /// Seconds to wait for a subscriber.
        #[arg(long, default_value_t = 5.0)]
        wait_s: f64,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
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

/// `vg trace`.
pub fn trace(a: TraceArgs) -> Result<()> {
    let TraceArgs {
        seconds,
        prefix,
        png,
        perfetto,
        json,
        topic,
    } = a;
    if let Some(p) = &png {
        crate::plot::check_png_path(p)?;
    }
    let prefix = prefix_or_default(prefix);
    let motion = topic.as_str();
    eprintln!("vg trace: listening to {prefix}/{motion} for {seconds} s");
    let crate::topic_cmd::Traced {
        log,
        counters,
        frames,
        goals,
    } = crate::topic_cmd::trace(&prefix, motion, seconds, perfetto.is_some())?;
    let goal_change = goals.report();
    if log.frames() == 0 {
        return Err(input(format!(
            "no frames on {prefix}/{motion} in {seconds} s: is a deployment running (vg launch)?"
        )));
    }
    let r = log.report();
    if let Some(p) = &perfetto {
        let text = serde_json::to_string(&vg_deploy::latency::chrome_trace(&frames))?;
        vg_interfaces::codec::write_atomic(p, text.as_bytes())
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        eprintln!(
            "vg trace: {} frames' hop traces -> {} (Perfetto: ui.perfetto.dev, Open trace file)",
            frames.len(),
            p.display()
        );
    }
    if let Some(p) = &png {
        crate::latency_plot::draw_histograms(
            &log,
            p,
            &format!("loop latency, {} frames", r.frames),
        )?;
    }
    if json {
        let mut v = serde_json::to_value(&r)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("counters".to_owned(), serde_json::to_value(&counters)?);
            o.insert(
                "goal_change".to_owned(),
                serde_json::to_value(&goal_change)?,
            );
            o.insert(
                "homing".to_owned(),
                serde_json::to_value(goal_change.homing())?,
            );
        }
        println!("{v}");
    } else {
        print!("{}", crate::topic_cmd::latency_table(&r));
        print!("\n{}", crate::topic_cmd::goal_change_lines(&goal_change));
        if !counters.is_empty() {
            print!("\n{}", crate::topic_cmd::counters_table(&counters));
        }
    }
    Ok(())
}

/// `vg record`.
pub fn record(a: RecordArgs) -> Result<()> {
    if let Some(RecordCommand::Info { file, json }) = a.command {
        return record_info(&file, json);
    }
    let (Some(file), Some(topics)) = (a.file, a.topics) else {
        return Err(input("vg record: give the file and --topics"));
    };
    let prefix = prefix_or_default(a.prefix);
    let r = crate::record::record(&file, &topics, &prefix, a.seconds, a.clock, &|| {
        eprintln!(
            "vg record: recording {topics} of {prefix} into {}",
            file.display()
        )
    })?;
    report(a.json, &r, |r| {
        let rejected = if r.rejected > 0 {
            format!(", {} malformed samples rejected", r.rejected)
        } else {
            String::new()
        };
        format!(
            "{} samples ({} dropped{rejected}), {} bytes ({:.2} of their raw {} bytes) in {:.1} s, {} clock",
            r.samples, r.dropped, r.bytes, r.ratio, r.raw_bytes, r.seconds, r.clock
        )
    })?;
    // Nothing recorded is a failure, not a result (the file is still a valid recording).
    if r.samples == 0 {
        return Err(anyhow::anyhow!(
            "recorded no samples: nothing was published on {topics} of {prefix} in {:.1} s \
             (is a deployment running on that prefix?)",
            r.seconds
        ));
    }
    Ok(())
}

/// `vg view`.
pub fn view(a: ViewArgs) -> Result<()> {
    let prefix = prefix_or_default(a.prefix);
    let r = crate::view::view(
        &prefix,
        a.bind,
        &a.topics.unwrap_or_else(crate::view::default_topics),
        a.dir.as_deref(),
        a.seconds,
        a.nice,
        &|addr| {
            eprintln!(
                "vg view: serving {prefix} on ws://{addr} (Foxglove: Open connection → Foxglove WebSocket)"
            )
        },
    )?;
    report(a.json, &r, |r| {
        let n: u64 = r.channels.values().sum();
        format!("{n} messages on {} channels served", r.channels.len())
    })
}

/// `vg record info`.
fn record_info(file: &std::path::Path, json: bool) -> Result<()> {
    let info = vg_record::info(file).map_err(|e| input(e.to_string()))?;
    if info.format == vg_record::Format::Legacy {
        eprintln!(
            "vg record info: {} is in the old viewgraph format, read by this release only; record it again as MCAP",
            file.display()
        );
    }
    report(json, &info, |i| {
        let mut s = format!(
            "File:              {}\nBytes:             {}\nFormat:            {}{}\nDeployment:        {}\nClock:             {}\nDuration:          {:.3} s\nStart:             {:.3} s\nEnd:               {:.3} s\nMessages:          {}\nChunks:            {} ({})\nDropped:           {}\nChannels:\n",
            file.display(),
            i.bytes,
            match i.format {
                vg_record::Format::Mcap => "MCAP",
                vg_record::Format::Legacy => "old viewgraph format",
            },
            if i.complete { "" } else { ", cut short" },
            i.prefix,
            if i.clock.is_empty() { "-" } else { &i.clock },
            i.duration_s,
            i.start_ns as f64 / 1e9,
            i.end_ns as f64 / 1e9,
            i.messages,
            i.chunks,
            if i.compression.is_empty() {
                "uncompressed"
            } else {
                &i.compression
            },
            i.dropped,
        );
        let width = i.channels.iter().map(|c| c.topic.len()).max().unwrap_or(0);
        for c in &i.channels {
            s.push_str(&format!(
                "  {:width$}  {:>7} msgs  {} ({})\n",
                c.topic, c.messages, c.schema, c.encoding
            ));
        }
        for t in i
            .topics
            .iter()
            .filter(|t| !i.channels.iter().any(|c| &c.topic == *t))
        {
            s.push_str(&format!("  {t:width$}  {:>7} msgs\n", 0));
        }
        s.trim_end().to_owned()
    })
}

/// `vg replay`.
pub fn replay(a: ReplayArgs) -> Result<()> {
    let prefix = prefix_or_default(a.prefix);
    let r = crate::record::replay(
        &a.file,
        &prefix,
        a.speed,
        a.topics.as_deref(),
        a.from_seq,
        a.wait_s,
        a.force,
    )?;
    report(a.json, &r, |r| {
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
    if r.samples == 0 {
        return Err(input(format!(
            "{}: no sample to replay (of the topics chosen, from frame {} on)",
            a.file.display(),
            a.from_seq
        )));
    }
    Ok(())
}

/// `vg topic`.
pub fn topic(cmd: TopicCommand) -> Result<()> {
    match cmd {
        TopicCommand::List { prefix, all, json } => {
            let prefixes = if all {
                vg_node::bus::prefixes()?
            } else {
                vec![prefix_or_default(prefix)]
            };
            let mut listed = Vec::new();
            for p in &prefixes {
                let (rows, others) = crate::topic_cmd::list(p)?;
                listed.push((p.clone(), rows, others));
            }
            if json {
                let one = |(p, rows, others): &(String, Vec<_>, Vec<String>)| serde_json::json!({"prefix": p, "topics": rows, "other_services": others});
                if all {
                    let d: Vec<serde_json::Value> = listed.iter().map(one).collect();
                    println!("{}", serde_json::json!({"deployments": d}));
                } else if let Some(l) = listed.first() {
                    println!("{}", one(l));
                }
                return Ok(());
            }
            for (p, rows, others) in &listed {
                if all {
                    println!("{p}:");
                }
                println!(
                    "{:<16} {:>10} {:>11}  service",
                    "topic", "publishers", "subscribers"
                );
                for r in rows {
                    println!(
                        "{:<16} {:>10} {:>11}  {}",
                        r.topic, r.publishers, r.subscribers, r.service
                    );
                }
                for o in others {
                    println!("{:<16} {:>10} {:>11}  {o}", "(other)", "", "");
                }
                if rows.is_empty() && !all {
                    eprintln!("vg topic list: no topics under {p}: is a deployment running?");
                }
            }
            if all && listed.is_empty() {
                eprintln!("vg topic list: no deployment on this machine");
            }
            Ok(())
        }
        TopicCommand::Echo {
            topic,
            prefix,
            count,
            seconds,
            once,
            json,
            png,
        } => {
            if seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
                return Err(input("--seconds must be a positive number"));
            }
            let prefix = prefix_or_default(prefix);
            let o = crate::topic_cmd::EchoOptions {
                count: if once { Some(1) } else { count },
                seconds,
                json,
                png: png.clone(),
            };
            let stdout = std::io::stdout();
            let n = crate::topic_cmd::echo(
                &prefix,
                &topic,
                &o,
                &mut |l| {
                    use std::io::Write;
                    writeln!(stdout.lock(), "{l}")
                },
                &|l| eprintln!("vg topic echo: {l}"),
            )?;
            if let (Some(p), 0) = (&png, n) {
                return Err(anyhow::anyhow!(
                    "{}: not written: no frame came on {}",
                    p.display(),
                    vg_interfaces::topics::CAMERA_FRAME.name
                ));
            }
            Ok(())
        }
        TopicCommand::Inject {
            topics,
            prefix,
            seconds,
            factor,
            measure,
            seed,
            no_control,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            let o = crate::inject::InjectOptions {
                topics,
                seconds,
                factor,
                measure_s: measure,
                seed,
                control: !no_control,
            };
            let r = crate::inject::inject(&prefix, &o, &|l| eprintln!("vg topic inject: {l}"))?;
            report(json, &r, |r| {
                let mut out = format!(
                    "{} malformed samples in {:.1} s ({} {} requests, {} answered)",
                    r.sent,
                    r.seconds,
                    r.control_requests,
                    vg_interfaces::topics::SIM_CONTROL,
                    r.control_answered
                );
                for t in &r.topics {
                    out.push_str(&format!(
                        "\n  {:<16} {:>7.1} Hz live, {:>7} sent, {} pass the checks",
                        t.topic, t.rate_hz, t.sent, t.pass_check
                    ));
                }
                out
            })?;
            if r.sent == 0 {
                return Err(anyhow::anyhow!("sent nothing"));
            }
            Ok(())
        }
        TopicCommand::Pub {
            topic,
            sample,
            prefix,
            wait_s,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            let r = crate::topic_cmd::publish(&prefix, &topic, &sample, wait_s)?;
            report(json, &r, |r| {
                format!(
                    "sent on {prefix}/{} ({} subscribers): {}",
                    r.topic, r.subscribers, r.sample
                )
            })?;
            Ok(())
        }
        TopicCommand::Hz {
            topic,
            prefix,
            seconds,
            json,
        } => {
            let prefix = prefix_or_default(prefix);
            let r = crate::topic_cmd::hz(&prefix, &topic, seconds)?;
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
