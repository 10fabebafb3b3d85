//! Topic names and the quality of service every opener of a topic must agree on, in one
//! place (DESIGN §1). A deployment's services are named `{prefix}/{topic}`.

use std::marker::PhantomData;

use crate::messages::{
    CameraFrame, GraphCommand, GraphEvent, HomingGoal, HomingVector, MotionCommand, RingView,
    SensorReading, SimPose, TrialReport,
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

/// Most subscribers of one topic: the pipeline plus tools (trace, echo, recorder).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most publishers of one topic (a driver, a replay, a restarted process overlapping).
pub const MAX_PUBLISHERS: usize = 4;
/// Most nodes attached to one service.
pub const MAX_NODES: usize = 20;

/// Grey camera images: camera driver → unwarp.
pub const CAMERA_FRAME: Topic<CameraFrame> = Topic::new("camera/frame", 4, 1);
/// Ring views: unwarp → homing, graph.
pub const VISION_RING: Topic<RingView> = Topic::new("vision/ring", 8, 1);
/// Homing targets: graph → homing.
pub const HOMING_GOAL: Topic<HomingGoal> = Topic::new("homing/goal", 8, 1);
/// Home vectors: homing → graph.
pub const HOMING_VECTOR: Topic<HomingVector> = Topic::new("homing/vector", 8, 1);
/// Wheel commands: graph → motor driver.
pub const ROBOT_MOTION: Topic<MotionCommand> = Topic::new("robot/motion", 8, 1);
/// Bumpers, IR and odometry: motor driver → graph.
pub const ROBOT_SENSORS: Topic<SensorReading> = Topic::new("robot/sensors", 8, 1);
/// Ground truth: sim → tools.
pub const SIM_POSE: Topic<SimPose> = Topic::new("sim/pose", 8, 1);
/// Graph changes: graph → tools.
pub const GRAPH_EVENT: Topic<GraphEvent> = Topic::new("graph/event", 64, 16);
/// Trials after exploration (link test, navigation): tools → graph.
pub const GRAPH_COMMAND: Topic<GraphCommand> = Topic::new("graph/command", 8, 0);
/// How trials stand: graph → tools.
pub const GRAPH_TRIAL: Topic<TrialReport> = Topic::new("graph/trial", 16, 0);
/// Request-response control of the simulator: tools → sim.
pub const SIM_CONTROL: &str = "sim/control";

/// Every publish-subscribe topic name, in loop order.
pub const TOPIC_NAMES: [&str; 10] = [
    CAMERA_FRAME.name,
    VISION_RING.name,
    HOMING_GOAL.name,
    HOMING_VECTOR.name,
    ROBOT_MOTION.name,
    ROBOT_SENSORS.name,
    SIM_POSE.name,
    GRAPH_EVENT.name,
    GRAPH_COMMAND.name,
    GRAPH_TRIAL.name,
];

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
    fn topic_names_are_unique_and_prefixed() {
        let mut names = TOPIC_NAMES.to_vec();
        names.push(SIM_CONTROL);
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n);
        assert_eq!(service_name("t1", CAMERA_FRAME.name), "t1/camera/frame");
        assert!(default_prefix().starts_with("vg-"));
    }
}
