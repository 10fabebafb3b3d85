//! What each channel of a recording holds, and how a [`Payload`] becomes its messages
//! and back: the schemas, the JSON of our own messages, the Foxglove messages of the
//! camera and of the derived viewer channels.

use std::collections::{BTreeMap, BTreeSet};

use foxglove::Encode;
use foxglove::messages::{
    ArrowPrimitive, Color, FrameTransform, LinePrimitive, Point3, Pose, PoseInFrame, PosesInFrame,
    Quaternion, RawImage, SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive,
    Timestamp, Vector3,
};
use serde_json::Value;
use vg_interfaces::Header;
use vg_interfaces::messages::{GraphEventKind, HomingVector, SimPose};

use crate::Payload;

/// The camera's channel carries `foxglove.RawImage`; the frame's header goes beside it on
/// this topic suffix.
pub const HEADER_SUFFIX: &str = "/header";
/// The schema of a frame's header.
pub const HEADER_SCHEMA: &str = "vg.Header";
/// The schema of the camera's images.
pub const IMAGE_SCHEMA: &str = "foxglove.RawImage";
/// Derived channels for the viewer.
pub const VIZ_POSE: &str = "viz/pose";
/// The robot's frame transform, world → robot.
pub const VIZ_TF: &str = "viz/tf";
/// The graph as a scene.
pub const VIZ_GRAPH: &str = "viz/graph";
/// The robot's path so far (its poses, a point each [`PATH_STEP_M`] moved).
pub const VIZ_PATH: &str = "viz/path";
/// The homing vector as an arrow at the robot, and the goal node it homes to.
pub const VIZ_HOMING: &str = "viz/homing";
/// The path gains a point when the robot has moved this far from the last, m.
pub const PATH_STEP_M: f64 = 0.005;
/// The most points the path keeps: when full, every other point goes (the whole path at
/// half the resolution), so a long run's path stays bounded (≈ 70 KB a message).
pub const PATH_MAX_POINTS: usize = 2048;
/// The path is sent at most this often (log time): each message holds the whole path,
/// for a viewer that connects late, so an hour's recording holds at most 1 800 of them.
pub const PATH_EVERY_NS: u64 = 2_000_000_000;

/// The JSON schema name of each [`Payload`] variant kept as JSON.
const JSON_TYPES: [(&str, &str); 10] = [
    ("Ring", "vg.RingView"),
    ("Goal", "vg.HomingGoal"),
    ("Vector", "vg.HomingVector"),
    ("Motion", "vg.MotionCommand"),
    ("Sensors", "vg.SensorReading"),
    ("Pose", "vg.SimPose"),
    ("Event", "vg.GraphEvent"),
    ("Command", "vg.GraphCommand"),
    ("Trial", "vg.TrialReport"),
    ("Diagnostics", "vg.Diagnostics"),
];

/// Whether `schema` names one of our JSON messages (or the frame header).
pub fn is_ours(schema: &str) -> bool {
    schema == HEADER_SCHEMA || JSON_TYPES.iter().any(|(_, s)| *s == schema)
}

/// A payload as the JSON value of its fields, with its schema's name. Floats go through
/// `f64` (an `f32` widens exactly), so that every one reads back to the bit.
pub fn to_json(p: &Payload) -> Result<(&'static str, Value), String> {
    let v = serde_json::to_value(p).map_err(|e| e.to_string())?;
    let Value::Object(outer) = v else {
        return Err("a payload that is not a JSON object".into());
    };
    let (variant, inner) = outer
        .into_iter()
        .next()
        .ok_or("an empty payload".to_owned())?;
    let schema = JSON_TYPES
        .iter()
        .find(|(v, _)| *v == variant)
        .map(|(_, s)| *s)
        .ok_or_else(|| format!("{variant} is not kept as JSON"))?;
    Ok((schema, inner))
}

/// The payload of a JSON message of `schema`.
pub fn from_json(schema: &str, bytes: &[u8]) -> Result<Payload, String> {
    let variant = JSON_TYPES
        .iter()
        .find(|(_, s)| *s == schema)
        .map(|(v, _)| *v)
        .ok_or_else(|| format!("unknown schema {schema}"))?;
    let inner: Value = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
    let mut outer = serde_json::Map::new();
    outer.insert(variant.to_owned(), inner);
    serde_json::from_value(Value::Object(outer)).map_err(|e| e.to_string())
}

/// A frame header as JSON.
pub fn header_json(h: &Header) -> Result<Vec<u8>, String> {
    serde_json::to_vec(h).map_err(|e| e.to_string())
}

/// A frame header from its JSON.
pub fn header_from_json(bytes: &[u8]) -> Result<Header, String> {
    serde_json::from_slice(bytes).map_err(|e| e.to_string())
}

/// The JSON schema of a value's shape (draft 2020-12): objects by their properties,
/// arrays by their first item, numbers as integers or not as serde wrote them.
pub fn schema_of(v: &Value) -> Value {
    match v {
        Value::Null => serde_json::json!({"type": "null"}),
        Value::Bool(_) => serde_json::json!({"type": "boolean"}),
        Value::Number(n) if n.is_f64() => serde_json::json!({"type": "number"}),
        Value::Number(_) => serde_json::json!({"type": "integer"}),
        Value::String(_) => serde_json::json!({"type": "string"}),
        Value::Array(a) => match a.first() {
            Some(first) => serde_json::json!({"type": "array", "items": schema_of(first)}),
            None => serde_json::json!({"type": "array"}),
        },
        Value::Object(m) => {
            let props: serde_json::Map<String, Value> =
                m.iter().map(|(k, v)| (k.clone(), schema_of(v))).collect();
            serde_json::json!({"type": "object", "properties": props})
        }
    }
}

/// The JSON schema document of a message named `name` shaped as `v`.
pub fn schema_document(name: &str, v: &Value) -> Vec<u8> {
    let mut s = schema_of(v);
    if let Value::Object(m) = &mut s {
        m.insert(
            "$schema".into(),
            "https://json-schema.org/draft/2020-12/schema".into(),
        );
        m.insert("title".into(), name.into());
    }
    s.to_string().into_bytes()
}

/// A log time (ns) as a Foxglove timestamp.
pub fn stamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        (ns % 1_000_000_000) as u32,
    )
}

/// A camera frame as `foxglove.RawImage`, encoded.
pub fn image_message(
    width: u32,
    height: u32,
    pixels: &[u8],
    log_ns: u64,
) -> Result<Vec<u8>, String> {
    let image = RawImage {
        timestamp: Some(stamp(log_ns)),
        frame_id: "camera".into(),
        width,
        height,
        encoding: "mono8".into(),
        step: width,
        data: pixels.to_vec().into(),
    };
    encode(&image)
}

/// Any Foxglove message, encoded.
pub fn encode<T: Encode>(m: &T) -> Result<Vec<u8>, String> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(64));
    m.encode(&mut buf).map_err(|e| e.to_string())?;
    Ok(buf)
}

/// A schema as a channel needs it: (name, encoding, data).
pub type SchemaParts = (String, String, Vec<u8>);

/// A Foxglove message's schema.
pub fn foxglove_schema<T: Encode>() -> Option<SchemaParts> {
    T::get_schema().map(|s| (s.name, s.encoding, s.data.into_owned()))
}

/// The quaternion of a heading about z.
fn yaw(heading_rad: f64) -> Quaternion {
    let h = heading_rad / 2.0;
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    }
}

/// A pose on the floor (z = `z_m`) at `p`, heading `heading_rad`, in the world frame.
fn floor_pose(p: [f64; 2], z_m: f64, heading_rad: f64) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: p[0],
            y: p[1],
            z: z_m,
        }),
        orientation: Some(yaw(heading_rad)),
    }
}

/// A sphere of `size_m` at `p` on the floor.
fn sphere(p: [f64; 2], size_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(floor_pose(p, 0.0, 0.0)),
        size: Some(Vector3 {
            x: size_m,
            y: size_m,
            z: size_m,
        }),
        color: Some(color),
    }
}

/// The robot's pose in the world frame, for the viewer.
pub fn pose_messages(p: &SimPose, log_ns: u64) -> (PoseInFrame, FrameTransform) {
    let position = Vector3 {
        x: p.x_m,
        y: p.y_m,
        z: 0.0,
    };
    let pose = PoseInFrame {
        timestamp: Some(stamp(log_ns)),
        frame_id: "world".into(),
        pose: Some(Pose {
            position: Some(position),
            orientation: Some(yaw(p.heading_rad)),
        }),
    };
    let tf = FrameTransform {
        timestamp: Some(stamp(log_ns)),
        parent_frame_id: "world".into(),
        child_frame_id: "robot".into(),
        translation: Some(position),
        rotation: Some(yaw(p.heading_rad)),
    };
    (pose, tf)
}

/// How a message is encoded, and where its schema comes from.
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// A Foxglove message (protobuf), its schema from the SDK.
    Foxglove(fn() -> Option<SchemaParts>),
    /// JSON, its schema inferred from the message itself.
    Json,
}

/// One message for one channel, as [`Translator::translate`] makes it: where it goes,
/// its schema, its bytes. The MCAP writer and `vg view` both take these, so a recording
/// and the live view hold the same channels.
#[derive(Debug, Clone)]
pub struct Out {
    /// The channel's topic.
    pub topic: String,
    /// The schema's name (`foxglove.RawImage`, `vg.RingView`, …).
    pub schema_name: &'static str,
    kind: Kind,
    /// The encoded message.
    pub data: Vec<u8>,
}

impl Out {
    fn foxglove<T: Encode>(topic: &str, name: &'static str, m: &T) -> Result<Out, String> {
        Ok(Out {
            topic: topic.to_owned(),
            schema_name: name,
            kind: Kind::Foxglove(foxglove_schema::<T>),
            data: encode(m)?,
        })
    }

    /// The messages' encoding: `protobuf` or `json`.
    pub fn message_encoding(&self) -> &'static str {
        match self.kind {
            Kind::Foxglove(_) => "protobuf",
            Kind::Json => "json",
        }
    }

    /// The channel's schema: (name, encoding, data).
    pub fn schema(&self) -> Result<SchemaParts, String> {
        match self.kind {
            Kind::Foxglove(f) => f().ok_or_else(|| format!("{} has no schema", self.schema_name)),
            Kind::Json => {
                let v: Value = serde_json::from_slice(&self.data).map_err(|e| e.to_string())?;
                Ok((
                    self.schema_name.to_owned(),
                    "jsonschema".to_owned(),
                    schema_document(self.schema_name, &v),
                ))
            }
        }
    }
}

/// A channel as a server advertises it before its first message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    /// The channel's topic.
    pub topic: String,
    /// The messages' encoding: `protobuf` or `json`.
    pub message_encoding: &'static str,
    /// The schema: (name, encoding, data).
    pub schema: SchemaParts,
}

impl Out {
    /// The channel this message goes on.
    pub fn spec(&self) -> Result<ChannelSpec, String> {
        Ok(ChannelSpec {
            topic: self.topic.clone(),
            message_encoding: self.message_encoding(),
            schema: self.schema()?,
        })
    }
}

/// The spec of a derived (`viz/…`) channel of Foxglove message `T`.
fn foxglove_spec<T: Encode>(topic: &str, name: &str) -> Result<ChannelSpec, String> {
    Ok(ChannelSpec {
        topic: topic.to_owned(),
        message_encoding: "protobuf",
        schema: foxglove_schema::<T>().ok_or_else(|| format!("{name} has no schema"))?,
    })
}

/// Turns samples into channel messages: each sample exactly (the camera's frame as
/// `foxglove.RawImage` with its header beside it, anything else as JSON), then what the
/// viewer draws from it (`viz/pose`, `viz/tf` from a pose, and `viz/path` at most every
/// [`PATH_EVERY_NS`]; `viz/graph` from graph events, at most every [`SCENE_EVERY_NS`];
/// `viz/homing` from each active homing vector, and once when homing ends).
#[derive(Debug, Default)]
pub struct Translator {
    scene: GraphScene,
    last_position: Option<[f64; 2]>,
    last_heading_rad: f64,
    last_scene_ns: Option<u64>,
    last_log_ns: u64,
    path: Vec<[f64; 2]>,
    last_path_ns: Option<u64>,
    homing_shown: bool,
}

/// The graph scene is redrawn at most this often (log time) while events come in.
pub const SCENE_EVERY_NS: u64 = 500_000_000;

impl Translator {
    /// The messages of a sample of `topic` logged at `log_ns`: the exact ones first.
    pub fn translate(&mut self, topic: &str, p: &Payload, log_ns: u64) -> Result<Vec<Out>, String> {
        self.last_log_ns = self.last_log_ns.max(log_ns);
        let mut out = Vec::with_capacity(3);
        match p {
            Payload::Frame {
                header,
                width,
                height,
                pixels,
            } => {
                out.push(Out {
                    topic: format!("{topic}{HEADER_SUFFIX}"),
                    schema_name: HEADER_SCHEMA,
                    kind: Kind::Json,
                    data: header_json(header)?,
                });
                out.push(Out {
                    topic: topic.to_owned(),
                    schema_name: IMAGE_SCHEMA,
                    kind: Kind::Foxglove(foxglove_schema::<RawImage>),
                    data: image_message(*width, *height, pixels, log_ns)?,
                });
            }
            _ => {
                let (schema, v) = to_json(p)?;
                out.push(Out {
                    topic: topic.to_owned(),
                    schema_name: schema,
                    kind: Kind::Json,
                    data: serde_json::to_vec(&v).map_err(|e| e.to_string())?,
                });
            }
        }
        match p {
            Payload::Pose(pose) => {
                let (pose_m, tf) = pose_messages(pose, log_ns);
                out.push(Out::foxglove(VIZ_POSE, "foxglove.PoseInFrame", &pose_m)?);
                out.push(Out::foxglove(VIZ_TF, "foxglove.FrameTransform", &tf)?);
                let here = [pose.x_m, pose.y_m];
                self.last_position = Some(here);
                self.last_heading_rad = pose.heading_rad;
                let moved = self
                    .path
                    .last()
                    .is_none_or(|p| (p[0] - here[0]).hypot(p[1] - here[1]) >= PATH_STEP_M);
                if moved {
                    if self.path.len() >= PATH_MAX_POINTS {
                        thin(&mut self.path);
                    }
                    self.path.push(here);
                    let due = self
                        .last_path_ns
                        .is_none_or(|t| log_ns.saturating_sub(t) >= PATH_EVERY_NS);
                    if due {
                        self.last_path_ns = Some(log_ns);
                        out.push(Out::foxglove(
                            VIZ_PATH,
                            "foxglove.PosesInFrame",
                            &path_message(&self.path, log_ns),
                        )?);
                    }
                }
            }
            Payload::Vector(v) => {
                if v.active == 1 {
                    self.homing_shown = true;
                    let update = self.homing_scene(v, log_ns);
                    out.push(Out::foxglove(VIZ_HOMING, "foxglove.SceneUpdate", &update)?);
                } else if self.homing_shown {
                    self.homing_shown = false;
                    let update = SceneUpdate {
                        deletions: vec![SceneEntityDeletion {
                            timestamp: Some(stamp(log_ns)),
                            r#type: foxglove::messages::scene_entity_deletion::Type::MatchingId
                                as i32,
                            id: "homing".into(),
                        }],
                        entities: Vec::new(),
                    };
                    out.push(Out::foxglove(VIZ_HOMING, "foxglove.SceneUpdate", &update)?);
                }
            }
            Payload::Event(e) => {
                self.scene
                    .apply(e.kind, e.node_a, e.node_b, self.last_position);
                let due = self
                    .last_scene_ns
                    .is_none_or(|t| log_ns.saturating_sub(t) >= SCENE_EVERY_NS);
                if self.scene.dirty && due {
                    out.push(self.scene_message(log_ns)?);
                }
            }
            _ => {}
        }
        Ok(out)
    }

    /// Every channel a sample of `topic` can ever produce, `example` being a payload of
    /// its type ([`crate::Recordable::example`]): the sample's own channels and the
    /// `viz/…` ones drawn from it. A JSON channel's schema follows from the payload's
    /// type (every field is always written; lists are described by their first item),
    /// so it is the one the first real sample would give — which lets a server advertise
    /// every channel before any client connects (the Foxglove SDK's server can refuse a
    /// subscription to a channel advertised while the client was already connected).
    pub fn channels_of(topic: &str, example: &Payload) -> Result<Vec<ChannelSpec>, String> {
        let mut specs = Vec::new();
        for out in Translator::default().translate(topic, example, 0)? {
            if !out.topic.starts_with("viz/") {
                specs.push(out.spec()?);
            }
        }
        match example {
            Payload::Pose(_) => {
                specs.push(foxglove_spec::<PoseInFrame>(
                    VIZ_POSE,
                    "foxglove.PoseInFrame",
                )?);
                specs.push(foxglove_spec::<FrameTransform>(
                    VIZ_TF,
                    "foxglove.FrameTransform",
                )?);
                specs.push(foxglove_spec::<PosesInFrame>(
                    VIZ_PATH,
                    "foxglove.PosesInFrame",
                )?);
            }
            Payload::Vector(_) => {
                specs.push(foxglove_spec::<SceneUpdate>(
                    VIZ_HOMING,
                    "foxglove.SceneUpdate",
                )?);
            }
            Payload::Event(_) => specs.push(Translator::graph_channel()?),
            _ => {}
        }
        Ok(specs)
    }

    /// The `viz/graph` channel (a viewer that preloads a graph serves it without
    /// `graph/event`).
    pub fn graph_channel() -> Result<ChannelSpec, String> {
        foxglove_spec::<SceneUpdate>(VIZ_GRAPH, "foxglove.SceneUpdate")
    }

    /// The homing vector `v` as an arrow at the robot's last pose (its direction is in the
    /// robot's frame), and the goal node, where the scene knows it, as a larger sphere.
    fn homing_scene(&self, v: &HomingVector, log_ns: u64) -> SceneUpdate {
        let orange = Color {
            r: 1.0,
            g: 0.55,
            b: 0.0,
            a: 1.0,
        };
        let arrows = self
            .last_position
            .map(|p| ArrowPrimitive {
                pose: Some(floor_pose(
                    p,
                    0.01,
                    self.last_heading_rad + f64::from(v.direction_rad),
                )),
                shaft_length: 0.04,
                shaft_diameter: 0.004,
                head_length: 0.015,
                head_diameter: 0.012,
                color: Some(orange),
            })
            .into_iter()
            .collect();
        let spheres = self
            .scene
            .nodes
            .get(&v.goal_id)
            .map(|&p| sphere(p, 0.035, Color { a: 0.7, ..orange }))
            .into_iter()
            .collect();
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![SceneEntity {
                timestamp: Some(stamp(log_ns)),
                frame_id: "world".into(),
                id: "homing".into(),
                arrows,
                spheres,
                ..SceneEntity::default()
            }],
        }
    }

    /// The graph scene now, as a `viz/graph` message.
    pub fn scene_message(&mut self, log_ns: u64) -> Result<Out, String> {
        self.last_scene_ns = Some(log_ns);
        let update = self.scene.update(log_ns);
        Out::foxglove(VIZ_GRAPH, "foxglove.SceneUpdate", &update)
    }

    /// Whether any node is known (from events or [`Translator::preload`]).
    pub fn has_graph(&self) -> bool {
        !self.scene.nodes.is_empty()
    }

    /// The latest log time translated.
    pub fn last_log_ns(&self) -> u64 {
        self.last_log_ns
    }

    /// The last scene, if events changed it since it was drawn (at the last log time).
    pub fn finish(&mut self) -> Result<Option<Out>, String> {
        if self.scene.dirty {
            let t = self.last_log_ns;
            self.scene_message(t).map(Some)
        } else {
            Ok(None)
        }
    }

    /// The graph known before the first event (a viewer started late loads graph.bin
    /// and the journal): nodes at their recorded poses where they have one.
    pub fn preload(&mut self, nodes: &[(u64, Option<[f64; 2]>)], edges: &[(u64, u64, bool)]) {
        for (id, at) in nodes {
            self.scene
                .apply(GraphEventKind::NodeAdded as u32, *id, 0, *at);
        }
        for (a, b, link) in edges {
            let kind = if *link {
                GraphEventKind::LinkAdded
            } else {
                GraphEventKind::NonLink
            };
            self.scene.apply(kind as u32, *a, *b, None);
        }
    }
}

/// The graph as the events so far describe it, placed where the robot stood when each
/// node was added (or, without poses, on a sunflower layout), for `viz/graph`.
#[derive(Debug, Default)]
pub struct GraphScene {
    nodes: BTreeMap<u64, [f64; 2]>,
    links: BTreeSet<(u64, u64)>,
    non_links: BTreeSet<(u64, u64)>,
    /// Whether an event changed the scene since it was last drawn.
    pub dirty: bool,
}

impl GraphScene {
    /// Applies a graph event; `at` is the robot's last known position.
    pub fn apply(&mut self, kind: u32, a: u64, b: u64, at: Option<[f64; 2]>) {
        let pair = (a.min(b), a.max(b));
        match GraphEventKind::from_u32(kind) {
            Some(GraphEventKind::NodeAdded) | Some(GraphEventKind::NewComponent) => {
                let n = self.nodes.len();
                self.nodes
                    .entry(a)
                    .or_insert_with(|| at.unwrap_or_else(|| sunflower(n)));
            }
            Some(GraphEventKind::LinkAdded) => {
                self.links.insert(pair);
            }
            Some(GraphEventKind::NonLink) => {
                self.non_links.insert(pair);
            }
            _ => return,
        }
        self.dirty = true;
    }

    /// The scene: one entity `graph` in the world frame.
    pub fn update(&mut self, log_ns: u64) -> SceneUpdate {
        self.dirty = false;
        let grey = Color {
            r: 0.2,
            g: 0.4,
            b: 0.9,
            a: 1.0,
        };
        let spheres = self
            .nodes
            .values()
            .map(|&p| sphere(p, 0.02, grey))
            .collect();
        let line = |set: &BTreeSet<(u64, u64)>, color: Color| LinePrimitive {
            r#type: foxglove::messages::line_primitive::Type::LineList as i32,
            pose: Some(Pose {
                position: Some(Vector3::default()),
                orientation: Some(yaw(0.0)),
            }),
            thickness: 0.004,
            scale_invariant: false,
            points: set
                .iter()
                .filter_map(|(a, b)| Some((self.nodes.get(a)?, self.nodes.get(b)?)))
                .flat_map(|(p, q)| {
                    [
                        Point3 {
                            x: p[0],
                            y: p[1],
                            z: 0.0,
                        },
                        Point3 {
                            x: q[0],
                            y: q[1],
                            z: 0.0,
                        },
                    ]
                })
                .collect(),
            color: Some(color),
            colors: Vec::new(),
            indices: Vec::new(),
        };
        let lines = vec![
            line(
                &self.links,
                Color {
                    r: 0.1,
                    g: 0.6,
                    b: 0.2,
                    a: 1.0,
                },
            ),
            line(
                &self.non_links,
                Color {
                    r: 0.9,
                    g: 0.1,
                    b: 0.1,
                    a: 0.6,
                },
            ),
        ];
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![SceneEntity {
                timestamp: Some(stamp(log_ns)),
                frame_id: "world".into(),
                id: "graph".into(),
                spheres,
                lines,
                ..SceneEntity::default()
            }],
        }
    }
}

/// The robot's path as a `foxglove.PosesInFrame` in the world frame.
fn path_message(path: &[[f64; 2]], log_ns: u64) -> PosesInFrame {
    PosesInFrame {
        timestamp: Some(stamp(log_ns)),
        frame_id: "world".into(),
        poses: path.iter().map(|&p| floor_pose(p, 0.0, 0.0)).collect(),
    }
}

/// Keeps every other point of `path` (the first and the last kept).
fn thin(path: &mut Vec<[f64; 2]>) {
    let last = path.last().copied();
    let mut k = 0;
    path.retain(|_| {
        k += 1;
        k % 2 == 1
    });
    if let Some(l) = last
        && path.last() != Some(&l)
    {
        path.push(l);
    }
}

/// The n-th point of a sunflower spiral in the unit square's middle: nodes without a
/// recorded pose still get a layout that spreads them.
fn sunflower(n: usize) -> [f64; 2] {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let r = 0.03 * (n as f64).sqrt();
    let a = golden * n as f64;
    [0.5 + r * a.cos(), 0.5 + r * a.sin()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use vg_interfaces::messages::{HomingVector, MotionCommand};

    #[test]
    fn json_payloads_read_back_to_the_bit() {
        let mut h = Header::new(7, 123_456_789);
        h.push_hop_cpu(vg_interfaces::StageId::Homing, 5, 9, 3);
        let samples: Vec<f32> = (0..500u32)
            .map(|k| f32::from_bits(k.wrapping_mul(2_654_435_761) & 0x7f7f_ffff))
            .chain([0.1, 1.0 / 3.0, f32::MIN_POSITIVE, f32::MAX, -0.0, 1e-40])
            .collect();
        for p in [
            Payload::Ring {
                header: h,
                samples: samples.clone(),
            },
            Payload::Goal {
                header: h,
                goal_id: u64::MAX,
                command: 2,
                snapshot: samples,
            },
            Payload::Motion(MotionCommand::new(h, 0.1, -1.0 / 7.0)),
            Payload::Vector(HomingVector {
                direction_rad: -3.0e-7,
                rho: 0.1,
                ..HomingVector::inactive(h)
            }),
        ] {
            let (schema, v) = to_json(&p).expect("JSON");
            let bytes = serde_json::to_vec(&v).expect("bytes");
            let back = from_json(schema, &bytes).expect("reads back");
            let bits = |p: &Payload| match p {
                Payload::Ring { samples, .. }
                | Payload::Goal {
                    snapshot: samples, ..
                } => samples.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                _ => Vec::new(),
            };
            assert_eq!(bits(&back), bits(&p));
            assert_eq!(back.header(), p.header());
            assert_eq!(format!("{back:?}"), format!("{p:?}"));
        }
    }

    fn pose(x: f64, heading_rad: f64) -> Payload {
        Payload::Pose(SimPose {
            header: Header::new(1, 2),
            x_m: x,
            y_m: 0.5,
            heading_rad,
            sim_time_s: 0.0,
            collided: 0,
            reserved: [0; 7],
        })
    }

    fn on(out: &[Out], topic: &str) -> Vec<Vec<u8>> {
        out.iter()
            .filter(|o| o.topic == topic)
            .map(|o| o.data.clone())
            .collect()
    }

    #[test]
    fn the_path_grows_by_steps_at_most_every_two_seconds_and_stays_bounded() {
        use foxglove::Decode;
        let mut t = Translator::default();
        let mut sent = Vec::new();
        // 30 Hz poses, 1 mm apart: a point each 5 mm, a message each 2 s.
        for k in 0..300u64 {
            let out = t
                .translate(
                    vg_interfaces::topics::SIM_POSE.name,
                    &pose(0.001 * k as f64, 0.0),
                    k * 33_333_333,
                )
                .expect("translated");
            sent.extend(on(&out, VIZ_PATH));
        }
        assert!(
            (5..=6).contains(&sent.len()),
            "{} path messages",
            sent.len()
        );
        let last = PosesInFrame::decode(sent[sent.len() - 1].as_slice()).expect("PosesInFrame");
        assert_eq!(last.frame_id, "world");
        let xs: Vec<f64> = last
            .poses
            .iter()
            .map(|p| p.position.as_ref().map_or(f64::NAN, |v| v.x))
            .collect();
        assert!(
            xs.windows(2).all(|w| w[1] - w[0] >= PATH_STEP_M - 1e-12),
            "{xs:?}"
        );
        assert!(xs.len() >= 45, "{} points", xs.len());
        // A robot standing still adds nothing.
        let out = t
            .translate(
                vg_interfaces::topics::SIM_POSE.name,
                &pose(0.299, 0.0),
                20_000_000_000,
            )
            .expect("translated");
        assert!(on(&out, VIZ_PATH).is_empty());
        // Far more steps than the cap: bounded, the start and the newest point kept.
        for k in 0..3 * PATH_MAX_POINTS as u64 {
            t.translate(
                vg_interfaces::topics::SIM_POSE.name,
                &pose(1.0 + 0.01 * k as f64, 0.0),
                30_000_000_000 + k,
            )
            .expect("translated");
        }
        assert!(t.path.len() <= PATH_MAX_POINTS);
        assert_eq!(t.path[0][0], 0.0);
        assert_eq!(
            t.path[t.path.len() - 1][0],
            1.0 + 0.01 * (3 * PATH_MAX_POINTS - 1) as f64
        );
    }

    #[test]
    fn the_homing_arrow_points_the_way_in_the_world_and_goes_when_homing_ends() {
        use foxglove::Decode;
        let mut t = Translator::default();
        t.preload(&[(4, Some([0.9, 0.5]))], &[]);
        // Facing +y; the goal 90° to the right of the heading: the arrow points along +x.
        t.translate(
            vg_interfaces::topics::SIM_POSE.name,
            &pose(0.5, std::f64::consts::FRAC_PI_2),
            1,
        )
        .expect("translated");
        let active = Payload::Vector(HomingVector {
            goal_id: 4,
            direction_rad: -std::f32::consts::FRAC_PI_2,
            active: 1,
            ..HomingVector::inactive(Header::new(3, 4))
        });
        let out = t
            .translate(vg_interfaces::topics::HOMING_VECTOR.name, &active, 2)
            .expect("translated");
        let scene = SceneUpdate::decode(on(&out, VIZ_HOMING)[0].as_slice()).expect("scene");
        let e = &scene.entities[0];
        let q = e.arrows[0]
            .pose
            .as_ref()
            .and_then(|p| p.orientation)
            .expect("q");
        let angle = 2.0 * q.z.atan2(q.w);
        assert!(angle.abs() < 1e-6, "arrow at {angle} rad");
        let goal = e.spheres[0]
            .pose
            .as_ref()
            .and_then(|p| p.position)
            .expect("at");
        assert_eq!((goal.x, goal.y), (0.9, 0.5));
        // The end of homing deletes the entity, once.
        let idle = Payload::Vector(HomingVector::inactive(Header::new(5, 6)));
        let out = t
            .translate(vg_interfaces::topics::HOMING_VECTOR.name, &idle, 3)
            .expect("translated");
        let scene = SceneUpdate::decode(on(&out, VIZ_HOMING)[0].as_slice()).expect("scene");
        assert_eq!(scene.deletions[0].id, "homing");
        let out = t
            .translate(vg_interfaces::topics::HOMING_VECTOR.name, &idle, 4)
            .expect("translated");
        assert!(on(&out, VIZ_HOMING).is_empty());
    }

    #[test]
    fn inferred_schemas_name_every_field() {
        let p = Payload::Motion(MotionCommand::new(Header::new(1, 2), 0.5, 0.25));
        let (name, v) = to_json(&p).expect("JSON");
        let doc: Value = serde_json::from_slice(&schema_document(name, &v)).expect("JSON");
        assert_eq!(doc["title"], "vg.MotionCommand");
        assert_eq!(
            doc["properties"]["header"]["properties"]["seq"]["type"],
            "integer"
        );
        assert_eq!(
            doc["properties"]["header"]["properties"]["hops"]["type"],
            "array"
        );
    }

    fn example_of<T: crate::Recordable>(_: &vg_interfaces::topics::Topic<T>) -> Payload {
        T::example()
    }

    /// Every channel a real sample makes is one `channels_of` named beforehand, with
    /// the same schema: so a viewer can advertise them all before any client connects.
    #[test]
    fn every_channel_a_sample_makes_is_known_before_the_first_sample() {
        use vg_interfaces::messages::{Diagnostics, GraphCommand, GraphEvent, TrialReport};
        use vg_interfaces::topics;
        let mut h = Header::new(9, 77);
        h.push_hop_cpu(vg_interfaces::StageId::Homing, 5, 9, 3);
        let specs = |name: &str| {
            let example =
                vg_interfaces::with_topic!(name, |t| example_of(t), panic!("no topic {name}"));
            Translator::channels_of(name, &example).expect("specs")
        };
        // Every topic of the table has channels, each topic once.
        for info in topics::TABLE {
            let s = specs(info.name);
            let names: BTreeSet<_> = s.iter().map(|c| c.topic.clone()).collect();
            assert!(
                !s.is_empty() && names.len() == s.len(),
                "{}: {s:?}",
                info.name
            );
        }
        let ring: Vec<f32> = (0..72).map(|k| k as f32 * 0.01).collect();
        let mut samples: Vec<(&str, Payload)> = vec![
            (
                topics::CAMERA_FRAME.name,
                Payload::Frame {
                    header: h,
                    width: 64,
                    height: 48,
                    pixels: vec![7; 64 * 48],
                },
            ),
            (
                topics::VISION_RING.name,
                Payload::Ring {
                    header: h,
                    samples: ring.clone(),
                },
            ),
            (
                topics::HOMING_GOAL.name,
                Payload::Goal {
                    header: h,
                    goal_id: 3,
                    command: 1,
                    snapshot: ring,
                },
            ),
            (
                topics::ROBOT_MOTION.name,
                Payload::Motion(MotionCommand::new(h, 0.1, -0.05)),
            ),
            (
                topics::GRAPH_COMMAND.name,
                Payload::Command(GraphCommand {
                    header: h,
                    trial: 4,
                    kind: 2,
                    target: 12,
                    ..GraphCommand::default()
                }),
            ),
            (
                topics::GRAPH_TRIAL.name,
                Payload::Trial(TrialReport {
                    header: h,
                    trial: 4,
                    state: 1,
                    driven_m: 0.25,
                    ..TrialReport::default()
                }),
            ),
            (
                topics::DIAGNOSTICS.name,
                Payload::Diagnostics(Diagnostics {
                    header: h,
                    stage: 2,
                    frames: 1000,
                    ..Diagnostics::default()
                }),
            ),
        ];
        for k in 0..40u32 {
            samples.push((topics::SIM_POSE.name, pose(0.01 * f64::from(k), 0.1)));
            let kind = if k % 2 == 0 {
                GraphEventKind::NodeAdded
            } else {
                GraphEventKind::LinkAdded
            };
            samples.push((
                topics::GRAPH_EVENT.name,
                Payload::Event(GraphEvent {
                    header: h,
                    kind: kind as u32,
                    node_a: u64::from(k),
                    node_b: u64::from(k.saturating_sub(1)),
                    ..GraphEvent::default()
                }),
            ));
            samples.push((
                topics::HOMING_VECTOR.name,
                Payload::Vector(HomingVector {
                    goal_id: u64::from(k),
                    active: u8::from(k < 30),
                    direction_rad: 0.5,
                    ..HomingVector::inactive(h)
                }),
            ));
        }
        let mut t = Translator::default();
        let mut seen = BTreeSet::new();
        for (k, (name, p)) in samples.iter().enumerate() {
            let known = specs(name);
            for out in t
                .translate(name, p, k as u64 * 300_000_000)
                .expect("translates")
            {
                let spec = out.spec().expect("spec");
                assert!(
                    known.contains(&spec),
                    "{name} made {spec:?}, not in {known:?}"
                );
                seen.insert(spec.topic);
            }
        }
        // The sequence reached every derived channel.
        for viz in [VIZ_POSE, VIZ_TF, VIZ_PATH, VIZ_HOMING, VIZ_GRAPH] {
            assert!(seen.contains(viz), "{viz} never made: {seen:?}");
        }
    }
}
