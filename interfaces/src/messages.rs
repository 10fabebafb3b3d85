//! Every message of the loop (docs/architecture.md): `#[repr(C)]`, [`ZeroCopySend`], fixed-size arrays only,
//! units in the field names. Flags are `u8` (0 or 1) so that the layout is the same in
//! every process whatever its language.

use std::fmt;
use std::mem::MaybeUninit;

use iceoryx2::prelude::*;

use crate::Header;

/// Largest camera image a frame carries: 640×480, the largest V4L2 mode we support.
pub const MAX_FRAME_PIXELS: usize = 640 * 480;
/// Most samples a ring view carries.
pub const MAX_RING: usize = 360;
/// Number of IR proximity sensors (the Khepera's eight).
pub const IR_SENSORS: usize = 8;
/// Bearings of the eight IR sensors, degrees counter-clockwise from the heading, in the
/// Khepera's order: 0–5 across the front from left to right, 6 and 7 at the back.
pub const IR_BEARINGS_DEG: [f64; IR_SENSORS] =
    [90.0, 45.0, 10.0, -10.0, -45.0, -90.0, -165.0, 165.0];
/// Full-scale IR reading (touching), Khepera units.
pub const IR_MAX: u16 = 1023;
/// The Khepera's wheel base (distance between the wheels' contact points), m: the
/// simulated body's, and what the graph turns odometry into a heading with.
pub const WHEEL_BASE_M: f64 = 0.053;

/// Why a message could not be built from the values given.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    /// The image does not fit a frame.
    #[error("a {width}x{height} image does not fit a frame of {MAX_FRAME_PIXELS} pixels")]
    FrameTooLarge {
        /// Requested width, pixels.
        width: u32,
        /// Requested height, pixels.
        height: u32,
    },
    /// The ring has more samples than a message carries.
    #[error("a ring of {0} samples exceeds the maximum of {MAX_RING}")]
    RingTooLong(usize),
}

/// A grey camera image, u8, row-major, `width_px`×`height_px` (topic `camera/frame`).
///
/// Frames are large (the payload is sized for 640×480), so they are written in place in
/// shared memory, never built on the stack: [`CameraFrame::init_in_place`] for a slot of
/// unknown content, [`FrameSlots`] for a publisher's slots, zeroed once each. The pixel
/// storage is always initialised; the size is private, so safe code cannot make the
/// image outgrow it, and [`CameraFrame::image`] rejects a size beyond capacity that
/// another process wrote.
#[derive(Clone, Copy, ZeroCopySend)]
#[type_name("vg::CameraFrame")]
#[repr(C)]
pub struct CameraFrame {
    /// The common header.
    pub header: Header,
    width_px: u32,
    height_px: u32,
    /// Pixel storage; only the first `width_px * height_px` bytes are meaningful.
    pixels: [u8; MAX_FRAME_PIXELS],
}

/// Pixels of a `width`×`height` image, if they fit a frame.
fn frame_pixels(width: u32, height: u32) -> Result<usize, MessageError> {
    (width as usize)
        .checked_mul(height as usize)
        .filter(|&n| n <= MAX_FRAME_PIXELS)
        .ok_or(MessageError::FrameTooLarge { width, height })
}

impl CameraFrame {
    /// Initialises a frame in a slot of unknown content: zeroes the whole pixel storage,
    /// sets the size, lets `fill` write its `width * height` pixels and return the
    /// header, which is written last (so a hop's sent time can follow the fill). Nothing
    /// is copied through the stack.
    pub fn init_in_place(
        slot: &mut MaybeUninit<CameraFrame>,
        width: u32,
        height: u32,
        fill: impl FnOnce(&mut [u8]) -> Header,
    ) -> Result<&mut CameraFrame, MessageError> {
        let n = frame_pixels(width, height)?;
        let p = slot.as_mut_ptr();
        // SAFETY: `p` points to writable memory for one CameraFrame (we hold the `&mut`);
        // a place projection to its pixel storage reads nothing, and zeroing its
        // MAX_FRAME_PIXELS bytes initialises all of them.
        unsafe { std::ptr::write_bytes((&raw mut (*p).pixels).cast::<u8>(), 0, MAX_FRAME_PIXELS) };
        // SAFETY: the pixel storage was just initialised, which is what `write_frame`
        // requires.
        Ok(unsafe { write_frame(slot, width, height, n, fill) })
    }

    /// Image width, pixels (as written: check it with [`CameraFrame::image`]).
    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    /// Image height, pixels (as written: check it with [`CameraFrame::image`]).
    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// The image, `width_px * height_px` bytes row-major; a size beyond the frame's
    /// capacity (only another process can write one) is an error.
    pub fn image(&self) -> Result<&[u8], MessageError> {
        let n = frame_pixels(self.width_px, self.height_px)?;
        Ok(&self.pixels[..n])
    }

    /// Mutable access to the image (none when the size is beyond capacity).
    pub fn image_mut(&mut self) -> Result<&mut [u8], MessageError> {
        let n = frame_pixels(self.width_px, self.height_px)?;
        Ok(&mut self.pixels[..n])
    }
}

/// Writes a frame's size, its `n` pixels through `fill` and its header into `slot`.
///
/// # Safety
///
/// The slot's pixel storage (all MAX_FRAME_PIXELS bytes) must be initialised.
unsafe fn write_frame(
    slot: &mut MaybeUninit<CameraFrame>,
    width: u32,
    height: u32,
    n: usize,
    fill: impl FnOnce(&mut [u8]) -> Header,
) -> &mut CameraFrame {
    let p = slot.as_mut_ptr();
    // SAFETY: `p` points to writable memory for one CameraFrame (we hold the `&mut`).
    // The pixel storage is initialised (the caller's promise), so the slice over its
    // first `n` ≤ MAX_FRAME_PIXELS bytes covers initialised bytes; the scalar fields and
    // the header are written before the frame is assumed initialised, and a header is
    // plain data with no invalid bit patterns to leave behind.
    unsafe {
        std::ptr::addr_of_mut!((*p).width_px).write(width);
        std::ptr::addr_of_mut!((*p).height_px).write(height);
        let px = std::ptr::addr_of_mut!((*p).pixels).cast::<u8>();
        let header = fill(std::slice::from_raw_parts_mut(px, n));
        std::ptr::addr_of_mut!((*p).header).write(header);
        slot.assume_init_mut()
    }
}

/// A publisher's memory of which shared-memory slots it has zeroed: a slot's pixel
/// storage is zeroed the first time it is loaned and only written in place after that,
/// so a frame costs its own pixels, not the frame's capacity.
#[derive(Debug, Default)]
pub struct FrameSlots {
    zeroed: std::collections::HashSet<usize>,
}

impl FrameSlots {
    /// No slot zeroed yet.
    pub fn new() -> FrameSlots {
        FrameSlots::default()
    }

    /// Initialises a frame in `slot` as [`CameraFrame::init_in_place`] does, zeroing its
    /// pixel storage only if this is the first time the slot is seen.
    ///
    /// # Safety
    ///
    /// `slot` must be a slot of one shared-memory segment that stays mapped at the same
    /// address while this `FrameSlots` is used, written by nothing but this `FrameSlots`
    /// (subscribers only read): then a slot seen before still holds the bytes written
    /// into it, all initialised.
    pub unsafe fn init<'a>(
        &mut self,
        slot: &'a mut MaybeUninit<CameraFrame>,
        width: u32,
        height: u32,
        fill: impl FnOnce(&mut [u8]) -> Header,
    ) -> Result<&'a mut CameraFrame, MessageError> {
        let n = frame_pixels(width, height)?;
        let address = slot.as_ptr() as usize;
        if !self.zeroed.contains(&address) {
            let frame = CameraFrame::init_in_place(slot, width, height, fill)?;
            self.zeroed.insert(address);
            return Ok(frame);
        }
        // SAFETY: the slot was zeroed through this FrameSlots and, by the caller's
        // promise, has only been written in place since: its pixel storage is
        // initialised.
        Ok(unsafe { write_frame(slot, width, height, n, fill) })
    }
}

impl fmt::Debug for CameraFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraFrame")
            .field("header", &self.header)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish_non_exhaustive()
    }
}

/// A ring view: `len` grey samples counter-clockwise from the robot's heading
/// (topic `vision/ring`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vg::RingView")]
#[repr(C)]
pub struct RingView {
    /// The common header.
    pub header: Header,
    /// Number of samples in use.
    pub len: u32,
    /// Explicit padding, always zero.
    pub reserved: u32,
    /// Samples; the first `len` are meaningful, the rest zero.
    pub samples: [f32; MAX_RING],
}

impl RingView {
    /// A ring message from its samples.
    pub fn new(header: Header, samples: &[f32]) -> Result<RingView, MessageError> {
        let mut r = RingView {
            header,
            len: 0,
            reserved: 0,
            samples: [0.0; MAX_RING],
        };
        r.set(samples)?;
        Ok(r)
    }

    /// Replaces the samples.
    pub fn set(&mut self, samples: &[f32]) -> Result<(), MessageError> {
        if samples.len() > MAX_RING {
            return Err(MessageError::RingTooLong(samples.len()));
        }
        self.samples[..samples.len()].copy_from_slice(samples);
        self.samples[samples.len()..].fill(0.0);
        self.len = samples.len() as u32;
        Ok(())
    }

    /// The samples in use.
    pub fn samples(&self) -> &[f32] {
        &self.samples[..(self.len as usize).min(MAX_RING)]
    }
}

/// What a [`HomingGoal`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum GoalCommand {
    /// Home to the snapshot carried.
    Home = 0,
    /// Stop homing.
    Cancel = 1,
}

/// A homing target: the snapshot to home to and its goal id, or a cancel
/// (topic `homing/goal`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vg::HomingGoal")]
#[repr(C)]
pub struct HomingGoal {
    /// The common header.
    pub header: Header,
    /// The goal's id (the graph node id).
    pub goal_id: u64,
    /// Raw [`GoalCommand`].
    pub command: u32,
    /// Samples of the snapshot in use.
    pub len: u32,
    /// The snapshot; the first `len` samples are meaningful.
    pub snapshot: [f32; MAX_RING],
}

impl HomingGoal {
    /// A goal to home to `snapshot`.
    pub fn home(header: Header, goal_id: u64, snapshot: &[f32]) -> Result<Self, MessageError> {
        if snapshot.len() > MAX_RING {
            return Err(MessageError::RingTooLong(snapshot.len()));
        }
        let mut g = HomingGoal {
            header,
            goal_id,
            command: GoalCommand::Home as u32,
            len: snapshot.len() as u32,
            snapshot: [0.0; MAX_RING],
        };
        g.snapshot[..snapshot.len()].copy_from_slice(snapshot);
        Ok(g)
    }

    /// A cancel of goal `goal_id`.
    pub fn cancel(header: Header, goal_id: u64) -> Self {
        HomingGoal {
            header,
            goal_id,
            command: GoalCommand::Cancel as u32,
            len: 0,
            snapshot: [0.0; MAX_RING],
        }
    }

    /// The command, if the raw value is one.
    pub fn command(&self) -> Option<GoalCommand> {
        match self.command {
            0 => Some(GoalCommand::Home),
            1 => Some(GoalCommand::Cancel),
            _ => None,
        }
    }

    /// The snapshot samples in use.
    pub fn snapshot(&self) -> &[f32] {
        &self.snapshot[..(self.len as usize).min(MAX_RING)]
    }
}

/// A home vector (topic `homing/vector`). `active` is 0 when homing has no goal.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::HomingVector")]
#[repr(C)]
pub struct HomingVector {
    /// The common header.
    pub header: Header,
    /// The goal this vector points to.
    pub goal_id: u64,
    /// Home direction in the robot's frame, rad, counter-clockwise from the heading.
    pub direction_rad: f32,
    /// Estimated rotation ψ between snapshot and current view, rad.
    pub psi_rad: f32,
    /// Estimated ρ = d/R.
    pub rho: f32,
    /// Sum of squared differences of the best match.
    pub match_error: f32,
    /// 1 when homing to a goal, 0 for an inactive vector.
    pub active: u8,
    /// 1 when the goal is judged reached.
    pub arrived: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 6],
}

impl HomingVector {
    /// The vector published when there is no goal.
    pub fn inactive(header: Header) -> Self {
        HomingVector {
            header,
            goal_id: 0,
            direction_rad: 0.0,
            psi_rad: 0.0,
            rho: 0.0,
            match_error: 0.0,
            active: 0,
            arrived: 0,
            reserved: [0; 6],
        }
    }
}

/// A wheel speed command (topic `robot/motion`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::MotionCommand")]
#[repr(C)]
pub struct MotionCommand {
    /// The common header (its `seq` is the frame the command answers).
    pub header: Header,
    /// Left wheel speed, m/s.
    pub left_mps: f32,
    /// Right wheel speed, m/s.
    pub right_mps: f32,
}

impl MotionCommand {
    /// A command from its parts.
    pub fn new(header: Header, left_mps: f32, right_mps: f32) -> Self {
        MotionCommand {
            header,
            left_mps,
            right_mps,
        }
    }
}

/// Bumpers, IR proximity and odometry (topic `robot/sensors`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::SensorReading")]
#[repr(C)]
pub struct SensorReading {
    /// The common header.
    pub header: Header,
    /// Bit i set: bumper sector i (of 8, counter-clockwise from the front) is pressed.
    pub bumpers: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 7],
    /// IR proximity readings, Khepera units (0 = nothing, 1023 = touching), sensors
    /// 0…7 in the Khepera's order (left side, front, right side, back).
    pub ir_proximity: [u16; IR_SENSORS],
    /// Left wheel travel since start, m.
    pub left_odometry_m: f64,
    /// Right wheel travel since start, m.
    pub right_odometry_m: f64,
    /// Measured left wheel speed, m/s.
    pub left_speed_mps: f32,
    /// Measured right wheel speed, m/s.
    pub right_speed_mps: f32,
}

impl SensorReading {
    /// A robot at rest at its start: nothing pressed, nothing near, no odometry.
    pub fn at_rest(header: Header) -> SensorReading {
        SensorReading {
            header,
            bumpers: 0,
            reserved: [0; 7],
            ir_proximity: [0; IR_SENSORS],
            left_odometry_m: 0.0,
            right_odometry_m: 0.0,
            left_speed_mps: 0.0,
            right_speed_mps: 0.0,
        }
    }
}

/// Ground-truth pose (topic `sim/pose`; for evaluation, never read by the services).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::SimPose")]
#[repr(C)]
pub struct SimPose {
    /// The common header.
    pub header: Header,
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from the x axis.
    pub heading_rad: f64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// 1 when the last motion step was stopped by a collision.
    pub collided: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 7],
}

/// What a [`GraphEvent`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum GraphEventKind {
    /// Node `node_a` was added.
    NodeAdded = 0,
    /// A link `node_a`–`node_b` was added.
    LinkAdded = 1,
    /// A non-link `node_a`–`node_b` was recorded.
    NonLink = 2,
    /// A new component was started at `node_a`.
    NewComponent = 3,
    /// Exploration ended and the graph was saved: `node_a` nodes, `node_b` links.
    Explored = 4,
    /// The calibration drive ended and its classifiers were saved: `node_a` pairs.
    Calibrated = 5,
    /// Exploration starts at this sample's frame (`header.seq`): node times count from
    /// it.
    Exploring = 6,
}

impl GraphEventKind {
    /// The kind of a raw value, if it is one.
    pub fn from_u32(raw: u32) -> Option<GraphEventKind> {
        Some(match raw {
            0 => GraphEventKind::NodeAdded,
            1 => GraphEventKind::LinkAdded,
            2 => GraphEventKind::NonLink,
            3 => GraphEventKind::NewComponent,
            4 => GraphEventKind::Explored,
            5 => GraphEventKind::Calibrated,
            6 => GraphEventKind::Exploring,
            _ => return None,
        })
    }
}

/// A change of the view graph (topic `graph/event`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::GraphEvent")]
#[repr(C)]
pub struct GraphEvent {
    /// The common header.
    pub header: Header,
    /// Raw [`GraphEventKind`].
    pub kind: u32,
    /// Explicit padding, always zero.
    pub reserved: u32,
    /// First node.
    pub node_a: u64,
    /// Second node (links and non-links).
    pub node_b: u64,
    /// Component of `node_a`.
    pub component: u64,
}

/// What a [`GraphCommand`] asks the graph process to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TrialKind {
    /// Home to node `target` from where the robot stands (one try: the link test).
    Home = 0,
    /// Plan a path from node `from` to node `target` and drive it node to node,
    /// replanning round links that fail.
    Navigate = 1,
    /// Find the node the robot is at from its view (place recognition; `from` is
    /// ignored), then navigate from there to node `target`.
    Goto = 2,
}

impl TrialKind {
    /// The kind of a raw value, if it is one.
    pub fn from_u32(raw: u32) -> Option<TrialKind> {
        match raw {
            0 => Some(TrialKind::Home),
            1 => Some(TrialKind::Navigate),
            2 => Some(TrialKind::Goto),
            _ => None,
        }
    }
}

/// A trial for the graph process once exploration has ended (topic `graph/command`):
/// tools → graph. The trial starts with frame `start_seq`; earlier frames are answered
/// by standing still. A command repeating the trial id under way is ignored.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::GraphCommand")]
#[repr(C)]
pub struct GraphCommand {
    /// The common header.
    pub header: Header,
    /// The trial's id, chosen by the tool (unique within a run).
    pub trial: u64,
    /// Raw [`TrialKind`].
    pub kind: u32,
    /// Explicit padding, always zero.
    pub reserved: u32,
    /// Start node (navigation).
    pub from: u64,
    /// Target node.
    pub target: u64,
    /// First frame of the trial.
    pub start_seq: u64,
}

/// How a trial stands (topic `graph/trial`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TrialState {
    /// The command was taken; the goal, if any, has gone to homing.
    Started = 0,
    /// The robot judged itself at the target.
    Arrived = 1,
    /// Out of time on the way.
    TimedOut = 2,
    /// No path of links to the target is left.
    NoPath = 3,
    /// A hop and the way back to a known node both failed.
    Lost = 4,
    /// The command named a node the graph does not have, or came before exploration
    /// ended.
    Refused = 5,
    /// The view matched no node of the graph: the route could not start or go on.
    NotRecognised = 6,
}

impl TrialState {
    /// The state of a raw value, if it is one.
    pub fn from_u32(raw: u32) -> Option<TrialState> {
        Some(match raw {
            0 => TrialState::Started,
            1 => TrialState::Arrived,
            2 => TrialState::TimedOut,
            3 => TrialState::NoPath,
            4 => TrialState::Lost,
            5 => TrialState::Refused,
            6 => TrialState::NotRecognised,
            _ => return None,
        })
    }
}

/// A trial's progress: graph → tools. `header.seq` is the frame it refers to (for an
/// ended trial, the frame on which it ended).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::TrialReport")]
#[repr(C)]
pub struct TrialReport {
    /// The common header.
    pub header: Header,
    /// The trial's id.
    pub trial: u64,
    /// Raw [`TrialState`].
    pub state: u32,
    /// Links given up and replanned round (navigation).
    pub replans: u32,
    /// Distance driven, m (the recorded ground truth where there is one, else odometry).
    pub driven_m: f64,
    /// The node the trial started from — given, or recognised from the view
    /// ([`NO_NODE`]: not yet, or none).
    pub start_node: u64,
    /// Times the route found its views no longer fitted and re-localised.
    pub relocalised: u32,
    /// Frames the last localisation took.
    pub localize_frames: u32,
    /// The node the robot is homing to now ([`NO_NODE`]: none; while the trial is
    /// under way, a report goes out each time this changes).
    pub toward_node: u64,
}

/// "No node" in [`TrialReport::start_node`].
pub const NO_NODE: u64 = u64::MAX;

/// A process's counters (topic `diagnostics`), published about once a second: what it
/// answered, what it answered again, what it refused, what it gave up on, and how often
/// the supervisor has restarted it.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::Diagnostics")]
#[repr(C)]
pub struct Diagnostics {
    /// The common header (its sequence number: the last frame the process answered).
    pub header: Header,
    /// Raw [`StageId`](crate::StageId) of the process.
    pub stage: u32,
    /// Times the supervisor restarted it (`VG_RESTARTS`).
    pub restarts: u32,
    /// Frames answered since it started.
    pub frames: u64,
    /// Frames that came again and were answered with the first answer (`OnePerSeq`).
    pub repeats: u64,
    /// Malformed samples refused (a frame larger than its storage, a bad ring).
    pub rejected: u64,
    /// Frames given up incomplete (a join that never completed).
    pub dropped: u64,
    /// CPU time the process has used since it started, µs (`CLOCK_PROCESS_CPUTIME_ID`):
    /// between two samples, the share of a core it took. Header version 3 on.
    pub cpu_us: u64,
    /// What spinning for a sample before blocking cost (`--spin-us`), µs: with
    /// `--spin-mode yield`, CPU time (part of `cpu_us`); with `idle`, the wall time the
    /// process kept the idle CPUs polling (none of its own CPU time).
    pub spin_us: u64,
}

/// What a [`SimControlRequest`] asks the simulator to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SimCommand {
    /// Report state only.
    Query = 0,
    /// Move the robot to (x_m, y_m, heading_rad) and stop its wheels.
    Teleport = 1,
    /// Back to the start pose, odometry zeroed.
    Reset = 2,
    /// Stop advancing simulated time.
    Pause = 3,
    /// Advance simulated time again.
    Resume = 4,
}

impl SimCommand {
    /// The command of a raw value, if it is one.
    pub fn from_u32(raw: u32) -> Option<SimCommand> {
        [
            SimCommand::Query,
            SimCommand::Teleport,
            SimCommand::Reset,
            SimCommand::Pause,
            SimCommand::Resume,
        ]
        .into_iter()
        .find(|c| *c as u32 == raw)
    }
}

/// A request to the simulator (topic `sim/control`, request side).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vg::SimControlRequest")]
#[repr(C)]
pub struct SimControlRequest {
    /// Raw [`SimCommand`].
    pub command: u32,
    /// Explicit padding, always zero.
    pub reserved: u32,
    /// Teleport target x, m.
    pub x_m: f64,
    /// Teleport target y, m.
    pub y_m: f64,
    /// Teleport target heading, rad.
    pub heading_rad: f64,
}

impl SimControlRequest {
    /// A request without a pose argument.
    pub fn simple(command: SimCommand) -> Self {
        SimControlRequest {
            command: command as u32,
            reserved: 0,
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
        }
    }

    /// A teleport to (x, y, heading).
    pub fn teleport(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        SimControlRequest {
            command: SimCommand::Teleport as u32,
            reserved: 0,
            x_m,
            y_m,
            heading_rad,
        }
    }
}

/// The simulator's answer (topic `sim/control`, response side).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vg::SimControlResponse")]
#[repr(C)]
pub struct SimControlResponse {
    /// 1 when the request was carried out.
    pub ok: u8,
    /// 1 while the simulator is paused.
    pub paused: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 6],
    /// Sequence number of the next frame the simulator will publish.
    pub next_seq: u64,
    /// Pose after the request, x, m.
    pub x_m: f64,
    /// Pose after the request, y, m.
    pub y_m: f64,
    /// Pose after the request, heading, rad.
    pub heading_rad: f64,
    /// Simulated time, s.
    pub sim_time_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    const H: usize = size_of::<Header>();

    #[test]
    fn camera_frame_layout() {
        assert_eq!(offset_of!(CameraFrame, header), 0);
        assert_eq!(offset_of!(CameraFrame, width_px), H);
        assert_eq!(offset_of!(CameraFrame, height_px), H + 4);
        assert_eq!(offset_of!(CameraFrame, pixels), H + 8);
        assert_eq!(size_of::<CameraFrame>(), H + 8 + MAX_FRAME_PIXELS);
        assert_eq!(align_of::<CameraFrame>(), 8);
    }

    #[test]
    fn ring_and_goal_layout() {
        assert_eq!(offset_of!(RingView, len), H);
        assert_eq!(offset_of!(RingView, samples), H + 8);
        assert_eq!(size_of::<RingView>(), H + 8 + 4 * MAX_RING);
        assert_eq!(offset_of!(HomingGoal, goal_id), H);
        assert_eq!(offset_of!(HomingGoal, command), H + 8);
        assert_eq!(offset_of!(HomingGoal, snapshot), H + 16);
        assert_eq!(size_of::<HomingGoal>(), H + 16 + 4 * MAX_RING);
    }

    #[test]
    fn vector_motion_sensor_layout() {
        assert_eq!(offset_of!(HomingVector, goal_id), H);
        assert_eq!(offset_of!(HomingVector, direction_rad), H + 8);
        assert_eq!(offset_of!(HomingVector, match_error), H + 20);
        assert_eq!(offset_of!(HomingVector, active), H + 24);
        assert_eq!(size_of::<HomingVector>(), H + 32);
        assert_eq!(offset_of!(MotionCommand, left_mps), H);
        assert_eq!(size_of::<MotionCommand>(), H + 8);
        assert_eq!(offset_of!(SensorReading, bumpers), H);
        assert_eq!(offset_of!(SensorReading, ir_proximity), H + 8);
        assert_eq!(offset_of!(SensorReading, left_odometry_m), H + 24);
        assert_eq!(offset_of!(SensorReading, left_speed_mps), H + 40);
        assert_eq!(size_of::<SensorReading>(), H + 48);
    }

    #[test]
    fn pose_event_control_layout() {
        assert_eq!(offset_of!(SimPose, x_m), H);
        assert_eq!(offset_of!(SimPose, collided), H + 32);
        assert_eq!(size_of::<SimPose>(), H + 40);
        assert_eq!(offset_of!(GraphEvent, node_a), H + 8);
        assert_eq!(size_of::<GraphEvent>(), H + 32);
        assert_eq!(offset_of!(GraphCommand, start_seq), H + 32);
        assert_eq!(size_of::<GraphCommand>(), H + 40);
        assert_eq!(offset_of!(TrialReport, driven_m), H + 16);
        assert_eq!(offset_of!(TrialReport, start_node), H + 24);
        assert_eq!(offset_of!(TrialReport, localize_frames), H + 36);
        assert_eq!(offset_of!(TrialReport, toward_node), H + 40);
        assert_eq!(size_of::<TrialReport>(), H + 48);
        assert_eq!(offset_of!(Diagnostics, frames), H + 8);
        assert_eq!(size_of::<Diagnostics>(), H + 56);
        assert_eq!(size_of::<SimControlRequest>(), 32);
        assert_eq!(offset_of!(SimControlResponse, next_seq), 8);
        assert_eq!(size_of::<SimControlResponse>(), 48);
    }

    #[test]
    fn frame_is_written_in_place() {
        let mut slot = Box::new(MaybeUninit::<CameraFrame>::uninit());
        let frame = CameraFrame::init_in_place(&mut slot, 3, 2, |px| {
            for (i, p) in px.iter_mut().enumerate() {
                *p = i as u8 * 10;
            }
            Header::new(4, 9)
        })
        .expect("fits");
        assert_eq!(frame.image().expect("fits"), &[0, 10, 20, 30, 40, 50]);
        assert_eq!(frame.header.seq, 4);
        let err = CameraFrame::init_in_place(&mut slot, 1000, 1000, |_| Header::new(0, 0));
        assert!(matches!(err, Err(MessageError::FrameTooLarge { .. })));
    }

    #[test]
    fn a_reused_slot_is_written_without_zeroing_and_a_size_beyond_capacity_is_refused() {
        let mut slot = Box::new(MaybeUninit::<CameraFrame>::uninit());
        let mut slots = FrameSlots::new();
        // SAFETY: the boxed slot stays at one address and only `slots` writes it.
        let first = unsafe {
            slots.init(&mut slot, 4, 1, |px| {
                px.fill(7);
                Header::new(1, 0)
            })
        };
        assert_eq!(first.expect("fits").image().expect("fits"), &[7; 4]);
        // SAFETY: as above.
        let second = unsafe {
            slots.init(&mut slot, 2, 1, |px| {
                assert_eq!(px, &[7, 7], "the slot keeps what was written");
                Header::new(2, 0)
            })
        };
        let frame = second.expect("fits");
        assert_eq!(frame.image().expect("fits"), &[7, 7]);
        // What another process could write: a size the storage does not have.
        frame.width_px = 1000;
        frame.height_px = 1000;
        assert!(matches!(
            frame.image(),
            Err(MessageError::FrameTooLarge { .. })
        ));
    }

    #[test]
    fn ring_messages_keep_their_length() {
        let r = RingView::new(Header::new(1, 2), &[1.0, 2.0, 3.0]).expect("short ring");
        assert_eq!(r.samples(), &[1.0, 2.0, 3.0]);
        assert!(RingView::new(Header::new(1, 2), &[0.0; MAX_RING + 1]).is_err());
        let g = HomingGoal::home(Header::new(1, 2), 5, &[0.5; 72]).expect("goal");
        assert_eq!(g.command(), Some(GoalCommand::Home));
        assert_eq!(g.snapshot().len(), 72);
        assert_eq!(
            HomingGoal::cancel(Header::new(1, 2), 5).command(),
            Some(GoalCommand::Cancel)
        );
    }
}

/// A message of the bus: every payload starts with the common [`Header`].
pub trait Message: std::fmt::Debug + ZeroCopySend + 'static {
    /// The sample's header.
    fn header(&self) -> &Header;

    /// The sample's header, to amend (a bridge extends its hop trace).
    fn header_mut(&mut self) -> &mut Header;

    /// Checks a sample another process wrote before anything reads it: the header's
    /// hops, lengths within capacity, enum values known, padding zero, floats finite
    /// and within what a Khepera-scale robot can do. The reason, when it fails, is a
    /// short phrase for a warning line.
    fn check(&self) -> Result<(), &'static str>;
}

/// The fastest a wheel of a Khepera-scale robot is ever commanded or measured to
/// turn, m/s (a Khepera II peaks near 1 m/s): a wheel speed beyond it is garbage.
pub const MAX_WHEEL_MPS: f32 = 2.0;

/// The largest counter a [`Diagnostics`] sample can plausibly hold (2^48: a million
/// years of frames at 10 kHz).
pub const MAX_COUNTER: u64 = 1 << 48;

fn finite32(xs: &[f32]) -> Result<(), &'static str> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err("a float that is not finite")
    }
}

fn finite64(xs: &[f64]) -> Result<(), &'static str> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err("a float that is not finite")
    }
}

fn flag(x: u8) -> Result<(), &'static str> {
    if x <= 1 {
        Ok(())
    } else {
        Err("a flag that is neither 0 nor 1")
    }
}

fn zero(padding: &[u8]) -> Result<(), &'static str> {
    if padding.iter().all(|&b| b == 0) {
        Ok(())
    } else {
        Err("padding that is not zero")
    }
}

fn known(value: Option<impl Sized>, what: &'static str) -> Result<(), &'static str> {
    value.map(|_| ()).ok_or(what)
}

fn ring_len(len: u32) -> Result<usize, &'static str> {
    let n = len as usize;
    if n <= MAX_RING {
        Ok(n)
    } else {
        Err("a ring longer than its storage")
    }
}

fn wheel(mps: f32) -> Result<(), &'static str> {
    finite32(&[mps])?;
    if mps.abs() <= MAX_WHEEL_MPS {
        Ok(())
    } else {
        Err("a wheel speed beyond any robot's")
    }
}

/// A bare header is a message too (the bus benchmark's ping).
impl Message for Header {
    fn header(&self) -> &Header {
        self
    }

    fn header_mut(&mut self) -> &mut Header {
        self
    }

    fn check(&self) -> Result<(), &'static str> {
        Header::check(self)
    }
}

macro_rules! message {
    ($($t:ty => |$m:ident| $body:expr;)*) => {
        $(impl Message for $t {
            fn header(&self) -> &Header {
                &self.header
            }

            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }

            fn check(&self) -> Result<(), &'static str> {
                self.header.check()?;
                let $m = self;
                $body
            }
        })*
    };
}

message! {
    CameraFrame => |m| {
        frame_pixels(m.width_px, m.height_px).map_err(|_| "an image larger than its storage")?;
        if m.width_px == 0 || m.height_px == 0 {
            return Err("an empty image");
        }
        Ok(())
    };
    RingView => |m| {
        let n = ring_len(m.len)?;
        zero(&m.reserved.to_ne_bytes())?;
        finite32(&m.samples[..n])
    };
    HomingGoal => |m| {
        known(m.command(), "an unknown goal command")?;
        let n = ring_len(m.len)?;
        finite32(&m.snapshot[..n])
    };
    HomingVector => |m| {
        finite32(&[m.direction_rad, m.psi_rad, m.rho, m.match_error])?;
        flag(m.active)?;
        flag(m.arrived)?;
        zero(&m.reserved)
    };
    MotionCommand => |m| {
        wheel(m.left_mps)?;
        wheel(m.right_mps)
    };
    SensorReading => |m| {
        zero(&m.reserved)?;
        if m.ir_proximity.iter().any(|&v| v > IR_MAX) {
            return Err("an IR reading beyond the sensor's range");
        }
        finite64(&[m.left_odometry_m, m.right_odometry_m])?;
        wheel(m.left_speed_mps)?;
        wheel(m.right_speed_mps)
    };
    SimPose => |m| {
        finite64(&[m.x_m, m.y_m, m.heading_rad, m.sim_time_s])?;
        flag(m.collided)?;
        zero(&m.reserved)
    };
    GraphEvent => |m| {
        known(GraphEventKind::from_u32(m.kind), "an unknown graph event")?;
        zero(&m.reserved.to_ne_bytes())
    };
    GraphCommand => |m| {
        known(TrialKind::from_u32(m.kind), "an unknown trial kind")?;
        zero(&m.reserved.to_ne_bytes())
    };
    TrialReport => |m| {
        known(TrialState::from_u32(m.state), "an unknown trial state")?;
        finite64(&[m.driven_m])?;
        if m.driven_m < 0.0 {
            return Err("a negative distance driven");
        }
        Ok(())
    };
    Diagnostics => |m| {
        known(crate::StageId::from_u32(m.stage), "counters of an unknown stage")?;
        if [m.frames, m.repeats, m.rejected, m.dropped, m.cpu_us, m.spin_us]
            .iter()
            .any(|&c| c > MAX_COUNTER)
        {
            return Err("a counter beyond any run's");
        }
        Ok(())
    };
}

/// A message every bit pattern of whose bytes is a value of it: integers, floats and
/// arrays of them, nothing else. What another process writes into shared memory can
/// only be judged ([`Message::check`]) if reading it is sound whatever it holds; the
/// hostile-sample injector writes such bytes on purpose.
///
/// # Safety
///
/// The type must have no field with invalid bit patterns (no `bool`, `char`, enum,
/// reference or pointer), recursively, and no implicit padding (every byte belongs to
/// a field, so that its bytes may be read: [`AnyBits::bytes`]).
pub unsafe trait AnyBits: Message + Sized {
    /// The value these bytes hold, if they are exactly one value's size and aligned
    /// for it.
    fn view(bytes: &[u8]) -> Option<&Self> {
        let p = bytes.as_ptr();
        if bytes.len() != std::mem::size_of::<Self>() || !p.cast::<Self>().is_aligned() {
            return None;
        }
        // SAFETY: the bytes are initialised (a `&[u8]`), exactly one `Self` long and
        // aligned for it, and `Self: AnyBits` makes every bit pattern a valid value;
        // the borrow keeps them alive and unchanged for the lifetime returned.
        Some(unsafe { &*p.cast::<Self>() })
    }

    /// The value these bytes hold, mutably, if they are exactly one value's size and
    /// aligned for it.
    fn view_mut(bytes: &mut [u8]) -> Option<&mut Self> {
        let p = bytes.as_mut_ptr();
        if bytes.len() != std::mem::size_of::<Self>() || !p.cast::<Self>().is_aligned() {
            return None;
        }
        // SAFETY: as in `view`; the exclusive borrow of the bytes makes the returned
        // reference the only one, and any bits written through it are a valid `Self`.
        Some(unsafe { &mut *p.cast::<Self>() })
    }

    /// How many of the value's bytes carry meaning: the whole value, or for a payload
    /// with storage of which only a part is in use (a frame's pixels, a ring's samples)
    /// the bytes up to the end of that part. What a bridge to another host sends; the
    /// bytes after it are zero on the far side.
    fn used_len(&self) -> usize {
        std::mem::size_of::<Self>()
    }

    /// The value's bytes, to write (any bits are a valid value).
    fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: as in `bytes` (every byte belongs to a field and is initialised); the
        // exclusive borrow makes the slice the only access, and `Self: AnyBits` makes
        // whatever is written a valid value.
        unsafe {
            std::slice::from_raw_parts_mut(
                std::ptr::from_mut(self).cast::<u8>(),
                std::mem::size_of::<Self>(),
            )
        }
    }

    /// The value's bytes.
    fn bytes(&self) -> &[u8] {
        // SAFETY: `Self: AnyBits` has no implicit padding, so each of its
        // `size_of::<Self>()` bytes belongs to a field and is initialised; the borrow
        // keeps them alive and unchanged.
        unsafe {
            std::slice::from_raw_parts(
                std::ptr::from_ref(self).cast::<u8>(),
                std::mem::size_of::<Self>(),
            )
        }
    }
}

// SAFETY: `#[repr(C)]` of `Header`, two u32 and u8 pixels; no implicit padding
// (camera_frame_layout pins the offsets and the size).
unsafe impl AnyBits for CameraFrame {
    fn used_len(&self) -> usize {
        let pixels = std::mem::offset_of!(CameraFrame, pixels);
        frame_pixels(self.width_px, self.height_px)
            .map_or(std::mem::size_of::<Self>(), |n| pixels + n)
    }
}
// SAFETY: `#[repr(C)]` of `Header`, two u32 and f32 samples; no implicit padding
// (ring_and_goal_layout pins the offsets and the size).
unsafe impl AnyBits for RingView {
    fn used_len(&self) -> usize {
        std::mem::offset_of!(RingView, samples) + 4 * (self.len as usize).min(MAX_RING)
    }
}
// SAFETY: `#[repr(C)]` of `Header`, a u64, two u32 and f32 samples; no implicit
// padding (ring_and_goal_layout pins the offsets and the size).
unsafe impl AnyBits for HomingGoal {
    fn used_len(&self) -> usize {
        std::mem::offset_of!(HomingGoal, snapshot) + 4 * (self.len as usize).min(MAX_RING)
    }
}

macro_rules! any_bits {
    ($($t:ty),* $(,)?) => {
        // SAFETY: each of these is `#[repr(C)]` of u8/u16/u32/u64/f32/f64 fields, arrays
        // of them and `Header` (itself u32/u64 fields and an array of `Hop`s of u32/u64
        // fields); the layout tests above pin every field.
        $(unsafe impl AnyBits for $t {})*
    };
}

any_bits!(
    Header,
    HomingVector,
    MotionCommand,
    SensorReading,
    SimPose,
    GraphEvent,
    GraphCommand,
    TrialReport,
    Diagnostics,
);

impl SimControlResponse {
    /// The answer to a request that was not carried out and says nothing of the
    /// simulator (a malformed one).
    pub fn refused() -> SimControlResponse {
        SimControlResponse {
            ok: 0,
            paused: 0,
            reserved: [0; 6],
            next_seq: 0,
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
            sim_time_s: 0.0,
        }
    }
}

impl SimControlRequest {
    /// Checks a request another process wrote: a known command, zero padding, a finite
    /// pose.
    pub fn check(&self) -> Result<(), &'static str> {
        known(
            SimCommand::from_u32(self.command),
            "an unknown control command",
        )?;
        zero(&self.reserved.to_ne_bytes())?;
        finite64(&[self.x_m, self.y_m, self.heading_rad])
    }
}
