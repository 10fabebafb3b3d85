//! `vg-driver-khepera`: the Khepera on the bus over its serial port. For every camera
//! frame it reads the position counters and the IR sensors and publishes
//! `robot/sensors` with the frame's sequence number (so the graph joins them as it joins
//! the simulator's); every `robot/motion` command is sent as `D,l,r`.
//!
//! Faults: a reply that times out or makes no sense is retried; when the retries are
//! spent, or the port fails, the fault is reported, the wheels are commanded to stop and
//! the port is opened again every half second until the robot answers. Deadman: the
//! wheels are stopped 250 ms after the last motion command.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use vg_driver_khepera::{Link, LinkError, Readings, Units, bumpers_from_ir};
use vg_interfaces::messages::SensorReading;
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::{Bus, Publisher, wait};
use vg_node::process::{Counters, MotionGate, OnePerSeq, exit_with, input, parse_args};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Model {
    /// Khepera I: 0.08 mm per pulse, 8 mm/s per speed unit.
    K1,
    /// Khepera II: 1/12 mm per pulse, 1/12 mm per 10 ms per speed unit.
    K2,
}

/// The Khepera robot on the bus.
#[derive(Debug, Parser)]
#[command(name = "vg-driver-khepera", version)]
struct Args {
    /// Serial port (a tty, or the emulator's link).
    #[arg(long)]
    port: PathBuf,
    /// Baud rate: 9600 or 38400.
    #[arg(long, default_value_t = 38400)]
    baud: u32,
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Which Khepera (sets the units).
    #[arg(long, value_enum, default_value = "k1")]
    model: Model,
    /// Override: wheel travel per position pulse, mm.
    #[arg(long)]
    mm_per_pulse: Option<f64>,
    /// Override: wheel speed per speed unit, m/s.
    #[arg(long)]
    speed_unit_mps: Option<f64>,
    /// IR reading at or above which a sector counts as bumped.
    #[arg(long, default_value_t = 900)]
    ir_bump: u16,
    /// Reply timeout per try, ms.
    #[arg(long, default_value_t = 50)]
    timeout_ms: u64,
    /// Retries after a failed try.
    #[arg(long, default_value_t = 2)]
    retries: u32,
    /// Wait up to this many seconds for the port to appear (an emulator starting
    /// beside the driver); then a missing port is an error.
    #[arg(long, default_value_t = 0.0)]
    wait_for_port_s: f64,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-driver-khepera");
    vg_node::log::init("vg-driver-khepera");
    exit_with("vg-driver-khepera", run(&args))
}

type Port = Box<dyn serialport::SerialPort>;

fn open(args: &Args) -> Result<Link<Port>, serialport::Error> {
    let port = serialport::new(args.port.to_string_lossy(), args.baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(5))
        .open()?;
    let _ = port.clear(serialport::ClearBuffer::All);
    Ok(Link::new(
        port,
        Duration::from_millis(args.timeout_ms),
        args.retries,
    ))
}

/// The robot end: the link while it works, and what the driver remembers.
struct Robot<'a> {
    args: &'a Args,
    units: Units,
    link: Option<Link<Port>>,
    /// Position counters when the driver started (odometry counts from there).
    origin: Option<(i64, i64)>,
    last_motion: Option<Instant>,
    commanded: (f64, f64),
    next_reconnect: Instant,
}

impl Robot<'_> {
    /// Reports `e`, tries to stop the wheels, and drops the port to open it again.
    fn fault(&mut self, what: &str, e: &LinkError) {
        tracing::warn!("{what}: {e}; stopping the wheels and reconnecting");
        if let Some(link) = &mut self.link {
            let _ = link.set_speed(&self.units, 0.0, 0.0);
        }
        self.link = None;
        self.commanded = (0.0, 0.0);
        self.next_reconnect = Instant::now() + Duration::from_millis(500);
    }

    /// Opens the port again when it is time; on success the wheels are stopped first.
    fn reconnect(&mut self) {
        if self.link.is_some() || Instant::now() < self.next_reconnect {
            return;
        }
        self.next_reconnect = Instant::now() + Duration::from_millis(500);
        match open(self.args) {
            Ok(mut link) => match link.set_speed(&self.units, 0.0, 0.0) {
                Ok(()) => {
                    tracing::info!("{} answers again", self.args.port.display());
                    self.link = Some(link);
                }
                Err(e) => tracing::warn!("reconnected, but: {e}"),
            },
            Err(e) => tracing::warn!("{}: cannot open yet: {e}", self.args.port.display()),
        }
    }

    fn drive(&mut self, left: f64, right: f64) {
        self.last_motion = Some(Instant::now());
        let Some(link) = &mut self.link else {
            return;
        };
        match link.set_speed(&self.units, left, right) {
            Ok(()) => self.commanded = (left, right),
            Err(e) => self.fault("setting the wheel speeds", &e),
        }
    }

    fn deadman(&mut self) {
        let idle = self
            .last_motion
            .is_none_or(|t| t.elapsed() >= Duration::from_millis(250));
        if idle && self.commanded != (0.0, 0.0) {
            self.drive(0.0, 0.0);
            self.last_motion = None;
        }
    }

    fn read(&mut self) -> Option<Readings> {
        let link = self.link.as_mut()?;
        match link.read_sensors() {
            Ok(r) => Some(r),
            Err(e) => {
                self.fault("reading the sensors", &e);
                None
            }
        }
    }

    fn reading(&mut self, header: Header, r: &Readings) -> SensorReading {
        let origin = *self.origin.get_or_insert(r.counters);
        SensorReading {
            header,
            bumpers: bumpers_from_ir(&r.ir, self.args.ir_bump),
            reserved: [0; 7],
            ir_proximity: r.ir,
            left_odometry_m: self.units.metres(r.counters.0 - origin.0),
            right_odometry_m: self.units.metres(r.counters.1 - origin.1),
            left_speed_mps: self.commanded.0 as f32,
            right_speed_mps: self.commanded.1 as f32,
        }
    }
}

fn run(args: &Args) -> Result<()> {
    if ![9600, 38400].contains(&args.baud) {
        return Err(input(format!(
            "--baud {}: the Khepera speaks 9600 or 38400",
            args.baud
        )));
    }
    let mut units = match args.model {
        Model::K1 => Units::KHEPERA_I,
        Model::K2 => Units::KHEPERA_II,
    };
    if let Some(m) = args.mm_per_pulse {
        units.mm_per_pulse = m;
    }
    if let Some(s) = args.speed_unit_mps {
        units.speed_unit_mps = s;
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(units.mm_per_pulse) && positive(units.speed_unit_mps)) {
        return Err(input(
            "--mm-per-pulse and --speed-unit-mps must be positive",
        ));
    }
    let until = Instant::now() + Duration::from_secs_f64(args.wait_for_port_s.clamp(0.0, 600.0));
    while !args.port.exists() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    // A missing device is bad input: one line, status 2, before joining the bus.
    let link = open(args).map_err(|e| input(format!("{}: {e}", args.port.display())))?;
    let mut robot = Robot {
        args,
        units,
        link: Some(link),
        origin: None,
        last_motion: None,
        commanded: (0.0, 0.0),
        next_reconnect: Instant::now(),
    };
    // Wheels stopped before anything else. A robot that does not answer yet is asked
    // again quietly while the start's wait lasts (a port can appear before the robot
    // behind it answers), then reported and tried again, like one that stops answering
    // later.
    if let Some(link) = &mut robot.link {
        let mut stopped = link.set_speed(&units, 0.0, 0.0);
        while let Err(e) = &stopped
            && Instant::now() < until
        {
            tracing::debug!("stopping the wheels at start: {e}; asking again");
            std::thread::sleep(Duration::from_millis(20));
            stopped = link.set_speed(&units, 0.0, 0.0);
        }
        if let Err(e) = stopped {
            robot.fault("stopping the wheels at start", &e);
        }
    }

    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "khepera").context("joining the bus")?;
    let frames = bus.subscriber(&topics::CAMERA_FRAME)?;
    let motion = bus.subscriber(&topics::ROBOT_MOTION)?;
    let sensors: Publisher<SensorReading> = bus.publisher(&topics::ROBOT_SENSORS)?;
    let waitset = bus.waitset()?;
    let _g1 = vg_node::bus::attach(&waitset, &frames)?;
    let _g2 = vg_node::bus::attach(&waitset, &motion)?;
    // Wakes the loop for the deadman when nothing else does.
    let _tick = vg_node::bus::attach_interval(&waitset, Duration::from_millis(50))?;
    let mut once = OnePerSeq::<SensorReading>::new();
    let mut pending: BTreeMap<u64, Header> = BTreeMap::new();
    let mut gate = MotionGate::new();
    let mut newest_frame: Option<u64> = None;
    let diagnostics = bus.publisher(&topics::DIAGNOSTICS)?;
    let mut counters = Counters::new(StageId::Khepera);
    loop {
        if !wait(&waitset)? {
            break;
        }
        while let Some(f) = frames.receive()? {
            newest_frame = Some(f.header.seq);
            pending.insert(f.header.seq, f.header);
        }
        while let Some(m) = motion.receive()? {
            if newest_frame.is_some_and(|n| gate.admit(m.header.seq, n)) {
                robot.drive(f64::from(m.left_mps), f64::from(m.right_mps));
            } else {
                counters.now.rejected += 1;
            }
        }
        // The newest frame only: older ones were overtaken while the port was busy.
        if let Some((&seq, &header)) = pending.iter().next_back() {
            pending.clear();
            let received = vg_interfaces::Receipt::now();
            if once.is_new(seq, |r| sensors.send(*r))?
                && let Some(r) = robot.read()
            {
                let reading =
                    robot.reading(Header::forward(&header, StageId::Khepera, &received), &r);
                sensors.send(reading)?;
                once.done(seq, reading);
                counters.now.frames += 1;
            }
            counters.refused(frames.refused() + motion.refused());
            if let Some(d) = counters.due(seq) {
                diagnostics.send(d)?;
            }
        }
        robot.deadman();
        robot.reconnect();
    }
    if let Some(link) = &mut robot.link {
        let _ = link.set_speed(&units, 0.0, 0.0);
    }
    Ok(())
}
