//! Topic names and the quality of service every opener of a topic must agree on, in one
//! place (docs/architecture.md). A deployment's services are named `{prefix}/{topic}`.

use std::marker::PhantomData;

use crate::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, HomingGoal, HomingVector, MotionCommand,
    RingView, SensorReading, SimPose, TrialReport,
};

/// A publish-subscribe topic carrying `T`.
#[derive(Debug)]
pub struct Topic<T> {
    /// The topic's name, without the deployment prefix.
    pub name: &'static str,
    /// Samples a subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    /// A topic named `name` (its service is `{prefix}/{name}`) with this subscriber
    /// buffer and history (tools and benchmarks define their own).
    pub const fn new(name: &'static str, buffer: usize, history: usize) -> Topic<T> {
        Topic {
            name,
            buffer,
            history,
            _payload: PhantomData,
        }
    }
}

/// Most subscribers of one topic: the pipeline's stages, each twice (a stage killed
/// and restarted holds its old port until its dead node is cleaned up), plus the tools
/// a user runs beside them — a viewer, a recorder, a trace, two echoes and a bridge to
/// another host (a test holds every topic of the table to it).
pub const MAX_SUBSCRIBERS: usize = 12;
/// Most publishers of one topic: `diagnostics` has one per stage (five), plus a replay,
/// the hostile-sample injector and a restarted process overlapping its old self.
pub const MAX_PUBLISHERS: usize = 8;
/// Most nodes attached to one service.
pub const MAX_NODES: usize = 20;

/// One row of the topic table: what a bridge, a recorder or a reader of the
/// deployment needs to know of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic's name, without the deployment prefix.
    pub name: &'static str,
    /// The payload's Rust type.
    pub payload: &'static str,
    /// Samples a subscriber buffers.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// The processes that publish it.
    pub publishers: &'static [&'static str],
    /// The processes that subscribe to it.
    pub subscribers: &'static [&'static str],
}

/// Declares the topic table once: a constant per topic, [`TABLE`], and the
/// `with_topic!` visitor, all from the same rows.
macro_rules! topic_table {
    ($d:tt $(
        $(#[doc = $doc:literal])*
        $konst:ident: $t:ty = $name:literal,
            buffer $b:literal, history $h:literal,
            publishers [$($p:literal),* $(,)?],
            subscribers [$($s:literal),* $(,)?];
    )*) => {
        $(
            $(#[doc = $doc])*
            pub const $konst: Topic<$t> = Topic::new($name, $b, $h);
        )*

        /// Every publish-subscribe topic, in loop order.
        pub const TABLE: &[TopicInfo] = &[$(
            TopicInfo {
                name: $name,
                payload: stringify!($t),
                buffer: $b,
                history: $h,
                publishers: &[$($p),*],
                subscribers: &[$($s),*],
            },
        )*];

        /// Visits the topic named by a string: `with_topic!(name, |t| body, otherwise)`
        /// evaluates `body` with `t` bound to `&Topic<T>` of that topic (a fresh
        /// instance of `body` per payload type, so any trait of the caller's crate
        /// applies), or `otherwise` when no topic has that name.
        #[macro_export]
        macro_rules! with_topic {
            ($d name:expr, |$d t:ident| $d body:expr, $d otherwise:expr) => {
                match $d name {
                    $( $name => {
                        let $d t = &$crate::topics::$konst;
                        $d body
                    } )*
                    _ => $d otherwise,
                }
            };
        }
    };
}

topic_table! { $
    /// Grey camera images: camera driver → unwarp.
    CAMERA_FRAME: CameraFrame = "camera/frame", buffer 4, history 1,
        publishers ["vg-driver-sim", "vg-driver-v4l", "vg replay"],
        subscribers ["vg-unwarp", "vg view", "vg record", "vg topic"];
    /// Ring views: unwarp → homing, graph.
    VISION_RING: RingView = "vision/ring", buffer 8, history 1,
        publishers ["vg-unwarp", "vg replay"],
        subscribers ["vg-homing", "vg-graph", "vg view", "vg record", "vg topic"];
    /// Homing targets: graph → homing.
    HOMING_GOAL: HomingGoal = "homing/goal", buffer 8, history 1,
        publishers ["vg-graph", "vg replay"],
        subscribers ["vg-homing", "vg view", "vg record", "vg topic"];
    /// Home vectors: homing → graph.
    HOMING_VECTOR: HomingVector = "homing/vector", buffer 8, history 1,
        publishers ["vg-homing", "vg replay"],
        subscribers ["vg-graph", "vg trace", "vg view", "vg record", "vg topic"];
    /// Wheel commands: graph → motor driver.
    ROBOT_MOTION: MotionCommand = "robot/motion", buffer 8, history 1,
        publishers ["vg-graph", "vg replay"],
        subscribers ["vg-driver-sim", "vg-driver-khepera", "vg trace", "vg view", "vg record", "vg topic"];
    /// Bumpers, IR and odometry: motor driver → graph.
    ROBOT_SENSORS: SensorReading = "robot/sensors", buffer 8, history 1,
        publishers ["vg-driver-sim", "vg-driver-khepera", "vg replay"],
        subscribers ["vg-graph", "vg record", "vg topic"];
    /// Ground truth: sim → tools (and vg-graph with --record-poses, for evaluation).
    SIM_POSE: SimPose = "sim/pose", buffer 8, history 1,
        publishers ["vg-driver-sim", "vg replay"],
        subscribers ["vg-graph", "vg run", "vg view", "vg record", "vg topic"];
    /// Graph changes: graph → tools.
    GRAPH_EVENT: GraphEvent = "graph/event", buffer 64, history 16,
        publishers ["vg-graph", "vg replay"],
        subscribers ["vg run", "vg view", "vg record", "vg topic"];
    /// Trials after exploration (link test, navigation): tools → graph.
    GRAPH_COMMAND: GraphCommand = "graph/command", buffer 8, history 0,
        publishers ["vg run", "vg replay"],
        subscribers ["vg-graph", "vg record", "vg topic"];
    /// How trials stand: graph → tools.
    GRAPH_TRIAL: TrialReport = "graph/trial", buffer 16, history 0,
        publishers ["vg-graph", "vg replay"],
        subscribers ["vg run", "vg view", "vg record", "vg topic"];
    /// Per-process counters (frames, repeats, rejected and dropped samples, restarts):
    /// the services → tools.
    DIAGNOSTICS: Diagnostics = "diagnostics", buffer 16, history 4,
        publishers ["vg-driver-sim", "vg-khepera-emu", "vg-driver-khepera", "vg-unwarp", "vg-homing", "vg-graph", "vg replay"],
        subscribers ["vg trace", "vg record", "vg topic"];
}

/// Request-response control of the simulator: tools → sim.
pub const SIM_CONTROL: &str = "sim/control";
/// The processes that serve [`SIM_CONTROL`] (the simulators).
pub const SIM_CONTROL_SERVERS: &[&str] = &["vg-driver-sim", "vg-khepera-emu"];
/// The processes that ask on [`SIM_CONTROL`].
pub const SIM_CONTROL_CLIENTS: &[&str] = &["vg run", "vg inject"];

/// Whether `name` can name a host of a deployment (launch files' `host`, `vg-bridge
/// --host`): letters, digits, `-` and `_`, at most 32.
pub fn valid_host(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 32
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Every publish-subscribe topic name, in loop order.
pub fn topic_names() -> impl Iterator<Item = &'static str> {
    TABLE.iter().map(|t| t.name)
}

/// The row of the topic named `name`.
pub fn info(name: &str) -> Option<&'static TopicInfo> {
    TABLE.iter().find(|t| t.name == name)
}

/// The service name of `topic` in the deployment `prefix`.
pub fn service_name(prefix: &str, topic: &str) -> String {
    format!("{prefix}/{topic}")
}

/// The default deployment prefix: `vg-` and the user name, so that two users on one
/// machine never see each other's samples.
pub fn default_prefix() -> String {
    let user = std::env::var("USER")
        .or_else(|_| std::env::var("LOGNAME"))
        .unwrap_or_else(|_| "user".to_owned());
    format!("vg-{user}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_room_for_its_stages_and_a_users_tools() {
        // A viewer, a recorder, a trace, two echoes, a bridge.
        const TOOLS: usize = 6;
        for t in TABLE {
            // The motor drivers are one or the other, never both.
            let stages = t
                .subscribers
                .iter()
                .filter(|s| !s.starts_with("vg ") && **s != "vg-driver-khepera")
                .count();
            assert!(
                2 * stages + TOOLS <= MAX_SUBSCRIBERS,
                "{}: {stages} stages (each maybe twice) and {TOOLS} tools exceed {MAX_SUBSCRIBERS}",
                t.name
            );
        }
    }

    #[test]
    fn the_visitor_and_the_table_agree() {
        for row in TABLE {
            let (name, buffer): (&str, usize) =
                with_topic!(row.name, |t| (t.name, t.buffer), ("", 0));
            assert_eq!((name, buffer), (row.name, row.buffer));
            assert!(!row.publishers.is_empty() && !row.subscribers.is_empty());
        }
        assert_eq!(with_topic!("camera/frames", |t| t.name, "none"), "none");
    }

    #[test]
    fn topic_names_are_unique_and_prefixed() {
        let mut names: Vec<&str> = topic_names().collect();
        names.push(SIM_CONTROL);
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n);
        assert_eq!(service_name("t1", CAMERA_FRAME.name), "t1/camera/frame");
        assert!(default_prefix().starts_with("vg-"));
    }
}
