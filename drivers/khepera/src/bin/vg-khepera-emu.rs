//! `vg-khepera-emu`: a Khepera on a pseudo-terminal, backed by the simulator. It speaks
//! the robot's serial protocol byte for byte on the pty (whose slave is linked at
//! `--link`, where the driver opens it) and publishes what the emulated robot's camera
//! sees (`camera/frame`), with `sim/pose` and `sim/control` for evaluation. It does not
//! publish `robot/sensors`: the Khepera driver reads them over the serial line.
//!
//! Lockstep: frame k+1 is rendered once a `D` command (the motion for frame k) has
//! arrived; if none comes within `--resend-ms`, frame k is sent again. Realtime: frames
//! at `--rate-hz`, the wheels driving at the last speeds set (the robot has no deadman of
//! its own; the driver's stops it).
//!
//! Fault injection, from `--fault-seed`: `--garble P` corrupts a byte of a reply,
//! `--drop P` leaves a command unanswered, `--latency-ms N` delays every reply,
//! `--disconnect-every N` hangs up the line after every N commands and offers a new one
//! a second later (as a cable pulled and plugged back).
//!
//! `--state FILE` keeps the emulated robot in a file, written before every frame and
//! after every control request: restarted by the supervisor, the emulator goes on from
//! it (same pose, frame, random stream, wheel speeds and encoder counters), as the
//! simulator driver does.

use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use clap::{Parser, ValueEnum};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::pty::{OpenptyResult, openpty};
use nix::sys::termios;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_driver_khepera::protocol::{Command, Line, LineReader, Reply};
use vg_driver_sim::bus::{SimOptions, SimPorts};
use vg_driver_sim::{DriverState, SimDriver};
use vg_interfaces::codec::{FileKind, StateFile, read_state};
use vg_interfaces::messages::{Diagnostics, SimCommand, SimControlRequest};
use vg_interfaces::{StageId, monotonic_ns, topics};
use vg_node::bus::{Bus, ControlServer, Publisher};
use vg_node::process::{Counters, exit_with, input, parse_args};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Clock {
    Lockstep,
    Realtime,
}

/// A Khepera on a pseudo-terminal, backed by the simulator.
#[derive(Debug, Parser)]
#[command(name = "vg-khepera-emu", version)]
struct Args {
    #[command(flatten)]
    sim: SimOptions,
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Where to link the pty's slave (the driver's --port).
    #[arg(long)]
    link: PathBuf,
    /// Clock: lockstep (frame k+1 after the motion for frame k) or realtime.
    #[arg(long, value_enum, default_value = "lockstep")]
    clock: Clock,
    /// Which Khepera to emulate (its encoder and speed units; the driver's --model).
    #[arg(long, value_enum, default_value = "k1")]
    model: Model,
    /// Lockstep: re-send the current frame after this long without a D command.
    #[arg(long, default_value_t = 250)]
    resend_ms: u64,
    /// Probability of corrupting a reply.
    #[arg(long, default_value_t = 0.0)]
    garble: f64,
    /// Probability of not answering a command.
    #[arg(long, default_value_t = 0.0)]
    drop: f64,
    /// Delay before every reply, ms.
    #[arg(long, default_value_t = 0)]
    latency_ms: u64,
    /// Hang up the line after every N commands (0: never).
    #[arg(long, default_value_t = 0)]
    disconnect_every: u64,
    /// Seed of the injected faults.
    #[arg(long, default_value_t = 1)]
    fault_seed: u64,
    /// Keep the emulated robot's state in this file; a restarted emulator
    /// (`VG_RESTARTS` ≥ 1) goes on from it.
    #[arg(long)]
    state: Option<PathBuf>,
}

/// The emulator's state file.
const STATE_FILE: FileKind = FileKind {
    magic: *b"VGKHEMU\0",
    version: 1,
    what: "Khepera emulator state",
};

/// What [`STATE_FILE`] holds: the simulated world and the robot's serial side.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct EmuState {
    driver: DriverState,
    speed: (i32, i32),
    offset: (i64, i64),
}

/// What the emulator publishes: the simulated robot's frames and, once a second, its
/// counters (frames sent; rejected: serial lines it could not parse and malformed
/// `sim/control` requests).
struct Ports {
    out: SimPorts,
    diagnostics: Publisher<Diagnostics>,
    counters: Counters,
    /// Serial lines that were no command.
    garbled: u64,
}

impl Ports {
    /// Publishes the current frame and counts it; `malformed`: the control requests
    /// refused so far.
    fn publish(&mut self, driver: &mut SimDriver, malformed: u64) -> Result<()> {
        self.out.publish(driver, monotonic_ns())?;
        self.counters.now.frames += 1;
        self.counters.now.rejected = self.garbled;
        self.counters.refused(malformed);
        if let Some(d) = self.counters.due(driver.seq()) {
            self.diagnostics.send(d)?;
        }
        Ok(())
    }
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-khepera-emu");
    vg_node::log::init("vg-khepera-emu");
    exit_with("vg-khepera-emu", run(&args))
}

/// A pseudo-terminal, its slave linked where the driver looks. Dropping it hangs up
/// the line.
struct Pty {
    pty: OpenptyResult,
    master: std::fs::File,
}

impl Pty {
    fn open(link: &Path) -> Result<Pty> {
        let pty = openpty(None, None).context("opening a pseudo-terminal")?;
        let mut t = termios::tcgetattr(pty.slave.as_fd()).context("reading the pty's settings")?;
        termios::cfmakeraw(&mut t);
        termios::tcsetattr(pty.slave.as_fd(), termios::SetArg::TCSANOW, &t)
            .context("making the pty raw")?;
        let name = nix::unistd::ttyname(pty.slave.as_fd()).context("naming the pty")?;
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(&name, link).map_err(|e| {
            input(format!(
                "{}: cannot link the pty there: {e}",
                link.display()
            ))
        })?;
        let master = std::fs::File::from(pty.master.try_clone().context("the pty's master")?);
        Ok(Pty { pty, master })
    }
}

/// Which Khepera to emulate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Model {
    /// The Khepera I.
    K1,
    /// The Khepera II.
    K2,
}

/// The emulated robot's physics as the Khepera manuals state them: wheel travel per
/// encoder pulse, speeds in pulses per 10 ms, at most 127. Written here on its own, not
/// taken from the driver's `Units`, so that a driver converting wrongly drives the
/// emulated robot at the wrong speed (and a test sees it).
#[derive(Debug, Clone, Copy)]
struct Physics {
    mm_per_pulse: f64,
    max_speed: i32,
}

impl Physics {
    fn of(model: Model) -> Physics {
        let mm_per_pulse = match model {
            // Khepera I: 0.08 mm per pulse.
            Model::K1 => 0.08,
            // Khepera II: 12 pulses per mm.
            Model::K2 => 1.0 / 12.0,
        };
        Physics {
            mm_per_pulse,
            max_speed: 127,
        }
    }

    /// Wheel speed of a speed command of `pulses_per_10_ms`, m/s.
    fn mps(&self, pulses_per_10_ms: i32) -> f64 {
        f64::from(pulses_per_10_ms) * self.mm_per_pulse * 100.0 / 1000.0
    }

    /// Encoder pulses of `metres` of wheel travel.
    fn pulses(&self, metres: f64) -> i64 {
        (metres * 1000.0 / self.mm_per_pulse).round() as i64
    }
}

/// The emulated robot's serial side.
struct Robot {
    physics: Physics,
    /// Wheel speeds set, units.
    speed: (i32, i32),
    /// Counter readings at zero odometry (G moves them).
    offset: (i64, i64),
    faults: ChaCha8Rng,
    commands: u64,
}

impl Robot {
    /// The reply to `command`, and whether it was a motion command.
    fn answer(&mut self, command: Command, driver: &SimDriver) -> (Reply, bool) {
        let s = driver.sensors();
        let counters = (
            self.offset.0 + self.physics.pulses(s.left_odometry_m),
            self.offset.1 + self.physics.pulses(s.right_odometry_m),
        );
        match command {
            Command::SetSpeed(l, r) => {
                let m = self.physics.max_speed;
                self.speed = (l.clamp(-m, m), r.clamp(-m, m));
                (Reply::Ack, true)
            }
            Command::ReadSpeed => (Reply::Speeds(self.speed.0, self.speed.1), false),
            Command::SetPosition(l, r) => {
                self.offset = (
                    l - self.physics.pulses(s.left_odometry_m),
                    r - self.physics.pulses(s.right_odometry_m),
                );
                (Reply::Ack, false)
            }
            Command::ReadPosition => (Reply::Positions(counters.0, counters.1), false),
            Command::ReadProximity => (Reply::Proximity(s.ir), false),
        }
    }

    /// Writes the state file, if there is one.
    fn save(&self, driver: &SimDriver, file: Option<&mut (&Path, StateFile)>) -> Result<()> {
        if let Some((path, file)) = file {
            let state = EmuState {
                driver: driver.state(),
                speed: self.speed,
                offset: self.offset,
            };
            file.save(&state)
                .with_context(|| format!("saving the state to {}", path.display()))?;
        }
        Ok(())
    }

    fn mps(&self) -> (f64, f64) {
        (
            self.physics.mps(self.speed.0),
            self.physics.mps(self.speed.1),
        )
    }
}

fn run(args: &Args) -> Result<()> {
    for (name, p) in [("--garble", args.garble), ("--drop", args.drop)] {
        if !(0.0..=1.0).contains(&p) {
            return Err(input(format!("{name} {p}: a probability in [0, 1]")));
        }
    }
    // The link is made once the robot answers (below); a place it cannot go is bad
    // input, said before anything starts.
    let folder = match args.link.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !folder.is_dir() {
        return Err(input(format!(
            "{}: cannot link the pty there: no folder {}",
            args.link.display(),
            folder.display()
        )));
    }
    let mut driver = args.sim.driver().map_err(input)?;
    let mut robot = Robot {
        physics: Physics::of(args.model),
        speed: (0, 0),
        offset: (0, 0),
        faults: ChaCha8Rng::seed_from_u64(args.fault_seed),
        commands: 0,
    };
    if let Some(path) = args.state.as_deref()
        && vg_node::process::restarts() > 0
        && let Some(saved) = read_state::<EmuState>(&STATE_FILE, path)
            .map_err(|e| input(format!("{}: {e}", path.display())))?
    {
        driver
            .restore(&saved.driver)
            .map_err(|e| input(format!("{}: {e}", path.display())))?;
        robot.speed = saved.speed;
        robot.offset = saved.offset;
        tracing::info!(
            "restarted: going on from frame {} ({})",
            saved.driver.seq,
            path.display()
        );
    }
    let mut state = vg_node::process::state_file(&STATE_FILE, args.state.as_deref())?;
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(vg_interfaces::topics::default_prefix);
    let bus = Bus::open(&prefix, "khepera-emu").context("joining the bus")?;
    let control: ControlServer = bus.control_server()?;
    let mut ports = Ports {
        out: SimPorts::open(&bus, false, StageId::Emulator)?,
        diagnostics: bus.publisher(&topics::DIAGNOSTICS)?,
        counters: Counters::new(StageId::Emulator),
        garbled: 0,
    };
    let mut reader = LineReader::new();
    let resend = Duration::from_millis(args.resend_ms.max(1));
    let period = Duration::from_secs_f64(1.0 / args.sim.rate_hz);
    let mut last_tick = Instant::now();
    robot.save(&driver, state.as_mut())?;
    ports.publish(&mut driver, control.malformed())?;
    // The port appears only once the robot is ready to answer on it: a driver waiting
    // for the link would otherwise find it while the bus and the first frame are still
    // being set up (over 120 ms on a loaded machine) and hear nothing.
    let mut line = Some(Pty::open(&args.link)?);
    let mut published = Instant::now();
    let mut moved = false;
    let mut hung_up_until: Option<Instant> = None;
    loop {
        // Ctrl-C, SIGTERM.
        if vg_node::bus::sleep_or_stop(bus.node(), Duration::ZERO) {
            return Ok(());
        }
        // Control requests (teleport stops the wheels, as the sim's does).
        let served = control.serve(|req: &SimControlRequest| {
            if SimCommand::from_u32(req.command) == Some(SimCommand::Teleport) {
                robot.speed = (0, 0);
            }
            driver.control(req)
        })?;
        if served > 0 {
            robot.save(&driver, state.as_mut())?;
        }
        if let Some(t) = hung_up_until {
            if Instant::now() < t {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            line = Some(Pty::open(&args.link)?);
            reader.clear();
            hung_up_until = None;
            tracing::info!("line back");
        }
        let Some(pty) = &mut line else {
            continue;
        };
        let wait_ms = match args.clock {
            Clock::Lockstep => resend.saturating_sub(published.elapsed()),
            Clock::Realtime => period.saturating_sub(last_tick.elapsed()),
        }
        .min(Duration::from_millis(10));
        let mut fds = [PollFd::new(pty.pty.master.as_fd(), PollFlags::POLLIN)];
        let ready = poll(
            &mut fds,
            PollTimeout::try_from(wait_ms).unwrap_or(PollTimeout::ZERO),
        )
        .map(|n| n > 0)
        .or_else(|e| {
            if e == nix::errno::Errno::EINTR {
                Ok(false)
            } else {
                Err(e)
            }
        })
        .context("waiting on the pty")?;
        if ready {
            let mut buf = [0u8; 256];
            let n = match pty.master.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => 0,
                Err(e) => return Err(anyhow!("reading the pty: {e}")),
            };
            for l in reader.feed(&buf[..n]) {
                let Line::Text(text) = l else { continue };
                let Ok(command) = Command::parse(&text) else {
                    // The real robot ignores what it does not understand (counted).
                    ports.garbled += 1;
                    continue;
                };
                robot.commands += 1;
                let (reply, motion) = robot.answer(command, &driver);
                if matches!(command, Command::SetPosition(..)) {
                    robot.save(&driver, state.as_mut())?;
                }
                if robot.faults.random::<f64>() >= args.drop {
                    let mut bytes = reply.encode(&command);
                    if robot.faults.random::<f64>() < args.garble {
                        let i = robot.faults.random_range(0..bytes.len());
                        bytes[i] = robot.faults.random();
                    }
                    if args.latency_ms > 0 {
                        std::thread::sleep(Duration::from_millis(args.latency_ms));
                    }
                    pty.master.write_all(&bytes).context("writing the pty")?;
                }
                moved |= motion;
                if args.disconnect_every > 0 && robot.commands.is_multiple_of(args.disconnect_every)
                {
                    tracing::warn!("hanging up the line");
                    hung_up_until = Some(Instant::now() + Duration::from_secs(1));
                    break;
                }
            }
        }
        if hung_up_until.is_some() {
            line = None;
        }
        if driver.paused() {
            published = Instant::now();
            continue;
        }
        match args.clock {
            Clock::Lockstep => {
                if moved {
                    moved = false;
                    let (l, r) = robot.mps();
                    driver.advance(l, r);
                    robot.save(&driver, state.as_mut())?;
                    ports.publish(&mut driver, control.malformed())?;
                    published = Instant::now();
                } else if published.elapsed() >= resend {
                    ports.publish(&mut driver, control.malformed())?;
                    published = Instant::now();
                }
            }
            Clock::Realtime => {
                if last_tick.elapsed() >= period {
                    let dt = last_tick.elapsed().as_secs_f64();
                    last_tick = Instant::now();
                    let (l, r) = robot.mps();
                    driver.advance_by(l, r, dt);
                    robot.save(&driver, state.as_mut())?;
                    ports.publish(&mut driver, control.malformed())?;
                }
            }
        }
    }
}
