//! `vg-driver-sim`: the simulated robot on the bus. Publishes `camera/frame`,
//! `robot/sensors` and `sim/pose`, applies `robot/motion`, serves `sim/control`.
//!
//! Lockstep clock: frame k+1 is published only after the motion command for frame k
//! has arrived; if none comes within `--resend-ms`, frame k is sent again (same sequence
//! number, same image), so a stage that joined late or restarted picks the loop up.
//! Realtime clock: frames at `--rate-hz` against the wall clock; the wheels stop when no
//! motion command has arrived for 250 ms.

use std::cell::RefCell;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use iceoryx2::prelude::*;
use vg_driver_sim::bus::{SimOptions, SimPorts};
use vg_driver_sim::{SimDriver, WheelTimeline};
use vg_interfaces::codec::StateFile;
use vg_interfaces::messages::{Diagnostics, MotionCommand};
use vg_interfaces::{StageId, monotonic_ns, topics};
use vg_node::bus::{Bus, ControlServer, Publisher, Subscriber, wait_timeout};
use vg_node::process::{Counters, MotionGate, exit_with, input, parse_args};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Clock {
    Lockstep,
    Realtime,
}

/// The simulated Khepera with its conical-mirror camera, on the bus.
#[derive(Debug, Parser)]
#[command(name = "vg-driver-sim", version)]
struct Args {
    #[command(flatten)]
    sim: SimOptions,
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Clock: lockstep (deterministic, as fast as the loop) or realtime.
    #[arg(long, value_enum, default_value = "lockstep")]
    clock: Clock,
    /// Lockstep: re-send the current frame after this long without its motion command.
    #[arg(long, default_value_t = 250)]
    resend_ms: u64,
    /// Keep the simulator's state in this file, written with every frame. When the
    /// supervisor restarts the driver (`VG_RESTARTS` ≥ 1 in its environment) it goes on
    /// from there: same robot pose, same frame, same random stream.
    #[arg(long)]
    state: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-driver-sim");
    vg_node::log::init("vg-driver-sim");
    exit_with("vg-driver-sim", run(&args))
}

fn build_driver(args: &Args) -> Result<SimDriver> {
    let mut driver = args.sim.driver().map_err(input)?;
    let restarted = vg_node::process::restarts() > 0;
    if let Some(path) = &args.state
        && restarted
        && let Some(state) =
            SimDriver::load_state(path).map_err(|e| input(format!("{}: {e}", path.display())))?
    {
        driver
            .restore(&state)
            .map_err(|e| input(format!("{}: {e}", path.display())))?;
        tracing::info!(
            "restarted: going on from frame {} ({})",
            state.seq,
            path.display()
        );
    }
    Ok(driver)
}

struct Ports {
    state: Option<(PathBuf, RefCell<StateFile>)>,
    out: SimPorts,
    motion: Subscriber<MotionCommand>,
    control: ControlServer,
    diagnostics: Publisher<Diagnostics>,
    counters: RefCell<Counters>,
}

impl Ports {
    fn open(bus: &Bus, state: Option<PathBuf>) -> Result<Ports> {
        let state = vg_node::process::state_file(&vg_driver_sim::STATE_FILE, state.as_deref())?
            .map(|(path, file)| (path.to_owned(), RefCell::new(file)));
        Ok(Ports {
            state,
            out: SimPorts::open(bus, true, StageId::Sim)?,
            motion: bus.subscriber(&topics::ROBOT_MOTION)?,
            control: bus.control_server()?,
            diagnostics: bus.publisher(&topics::DIAGNOSTICS)?,
            counters: RefCell::new(Counters::new(StageId::Sim)),
        })
    }

    /// Publishes the driver's current frame (see [`SimPorts::publish`]), the state file
    /// first: a driver killed after sending frame k must come back at k, never at
    /// k − 1, which every stage would drop as already answered.
    fn publish(&self, driver: &mut SimDriver, received_ns: u64) -> Result<()> {
        self.save(driver)?;
        self.out.publish(driver, received_ns)?;
        self.count(driver.seq())
    }

    /// Counts a frame sent and, once a second, publishes the counters: frames sent and
    /// the motion commands and control requests refused as malformed.
    fn count(&self, seq: u64) -> Result<()> {
        let mut c = self.counters.borrow_mut();
        c.now.frames += 1;
        c.refused(self.motion.refused() + self.control.malformed());
        if let Some(d) = c.due(seq) {
            self.diagnostics.send(d)?;
        }
        Ok(())
    }

    /// Writes the state file, if there is one.
    fn save(&self, driver: &SimDriver) -> Result<()> {
        if let Some((path, file)) = &self.state {
            driver
                .save_state(&mut file.borrow_mut())
                .with_context(|| format!("saving the state to {}", path.display()))?;
        }
        Ok(())
    }

    /// Answers sim/control requests (a teleport or a pause is saved at once).
    fn serve(&self, driver: &mut SimDriver) -> Result<()> {
        if self.control.serve(|req| driver.control(req))? > 0 {
            self.save(driver)?;
        }
        Ok(())
    }
}

fn run(args: &Args) -> Result<()> {
    let mut driver = build_driver(args)?;
    // Two render threads raise the lockstep loop's rate; at a realtime rate the second
    // thread, woken from an idle vCPU for each frame, comes too late to shorten the
    // render and takes the core of the stages that spin for it (docs/launch.md).
    if args.clock == Clock::Realtime
        && vg_sim::camera::render_threads_asked()
            .map_err(|e| input(e.to_string()))?
            .is_none()
    {
        driver.sim_mut().set_render_threads(1);
    }
    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "sim").context("joining the bus")?;
    let ports = Ports::open(&bus, args.state.clone())?;
    let waitset = bus.waitset()?;
    let _motion_guard = vg_node::bus::attach(&waitset, &ports.motion)?;
    let _control_guard = vg_node::bus::attach(&waitset, &ports.control)?;
    match args.clock {
        Clock::Lockstep => lockstep(&ports, &waitset, &mut driver, args),
        Clock::Realtime => realtime(&ports, &waitset, &mut driver, args),
    }
}

fn lockstep(
    ports: &Ports,
    waitset: &WaitSet<ipc::Service>,
    driver: &mut SimDriver,
    args: &Args,
) -> Result<()> {
    let resend = Duration::from_millis(args.resend_ms.max(1));
    let mut pending: Option<(MotionCommand, u64)> = None;
    ports.publish(driver, monotonic_ns())?;
    let mut published_at = Instant::now();
    loop {
        if !wait_timeout(waitset, resend.saturating_sub(published_at.elapsed()))? {
            return Ok(());
        }
        ports.serve(driver)?;
        while let Some(sample) = ports.motion.receive()? {
            if sample.header.seq == driver.seq() {
                pending = Some((*sample, monotonic_ns()));
            }
        }
        if driver.paused() {
            published_at = Instant::now();
            continue;
        }
        if let Some((cmd, received_ns)) = pending.take() {
            driver.advance(f64::from(cmd.left_mps), f64::from(cmd.right_mps));
            ports.publish(driver, received_ns)?;
            published_at = Instant::now();
        } else if published_at.elapsed() >= resend {
            ports.publish(driver, monotonic_ns())?;
            published_at = Instant::now();
        }
    }
}

/// How close to a frame's time the simulator stops waiting for samples and sleeps to
/// it: two of epoll's milliseconds.
const PRECISE_SLEEP: Duration = Duration::from_millis(2);

fn realtime(
    ports: &Ports,
    waitset: &WaitSet<ipc::Service>,
    driver: &mut SimDriver,
    args: &Args,
) -> Result<()> {
    let period = Duration::from_secs_f64(1.0 / args.sim.rate_hz);
    let epoch = Instant::now();
    let secs = |t: Instant| t.duration_since(epoch).as_secs_f64();
    let mut wheels = WheelTimeline::new(0.0);
    let mut gate = MotionGate::new();
    // Frames on the camera's own clock, k periods after the first: the WaitSet's
    // timeouts are epoll's, rounded up to whole milliseconds, so the wait for motion
    // commands ends a millisecond or more before the frame is due and a precise sleep
    // does the rest (a frame a millisecond late half the time would be no camera's).
    let mut due = epoch + period;
    // The precise sleep ends when asked, not up to 50 µs later (the default slack).
    vg_node::spin::precise_timers();
    ports.publish(driver, monotonic_ns())?;
    loop {
        let left = due.saturating_duration_since(Instant::now());
        let ticked = left < PRECISE_SLEEP;
        if ticked {
            std::thread::sleep(left);
            // Late by more than the sleep's own jitter (the process was descheduled or
            // stopped): the clock goes on from now, so that no frame follows its
            // predecessor sooner than a period (a recorder placing a frame by its
            // predecessor's interval would put it after the next one).
            let now = Instant::now();
            due = if now > due + PRECISE_SLEEP {
                now + period
            } else {
                due + period
            };
        } else if !wait_timeout(waitset, Duration::from_millis(left.as_millis() as u64 - 1))? {
            return Ok(());
        }
        ports.serve(driver)?;
        while let Some(sample) = ports.motion.receive()? {
            if !gate.admit(sample.header.seq, driver.seq()) {
                // A command for a frame never sent or older than the last applied.
                ports.counters.borrow_mut().now.rejected += 1;
                continue;
            }
            wheels.command(
                secs(Instant::now()),
                f64::from(sample.left_mps),
                f64::from(sample.right_mps),
            );
        }
        if !ticked {
            continue;
        }
        // Simulated time follows the wall clock, stalls included, as a real robot's would.
        let segments = wheels.frame(secs(Instant::now()));
        if driver.paused() {
            continue;
        }
        driver.advance_piecewise(&segments);
        ports.publish(driver, monotonic_ns())?;
    }
}
