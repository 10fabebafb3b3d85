//! `vg view` as a Foxglove user meets it: a WebSocket client speaking
//! `foxglove.sdk.v1` (the Foxglove WebSocket protocol under its current name; it was
//! `foxglove.websocket.v1`) connects to the real binary serving a running deployment,
//! reads the advertised channels, subscribes to the camera and the graph and decodes a
//! message of each; a client that stops reading never holds the others back.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

use foxglove::Decode;
use foxglove::messages::{RawImage, SceneUpdate};
use nix::sys::signal::Signal;
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};
use vg_interfaces::topics::{CAMERA_FRAME, VISION_RING};
use vg_tests::{Proc, launch, run, unique_prefix};

const T: Duration = Duration::from_secs(120);

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A Foxglove WebSocket client on `addr`.
fn connect(addr: &str) -> WebSocket<TcpStream> {
    let stream = TcpStream::connect(addr).expect("the viewer accepts connections");
    handshake(addr, stream)
}

/// The Foxglove handshake on a connected `stream`.
fn handshake(addr: &str, stream: TcpStream) -> WebSocket<TcpStream> {
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let mut request = format!("ws://{addr}")
        .into_client_request()
        .expect("a request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("a header"),
    );
    let (ws, response) = tungstenite::client::client(request, stream).expect("the handshake");
    assert_eq!(
        response
            .headers()
            .get("Sec-WebSocket-Protocol")
            .map(|v| v.to_str().expect("ascii")),
        Some("foxglove.sdk.v1")
    );
    ws
}

/// Reads text messages until `topics` are all advertised; returns channel id by topic
/// with its schema name.
fn advertised(ws: &mut WebSocket<TcpStream>, topics: &[&str]) -> BTreeMap<String, (u64, String)> {
    let mut channels = BTreeMap::new();
    let deadline = Instant::now() + T;
    while !topics.iter().all(|t| channels.contains_key(*t)) {
        assert!(Instant::now() < deadline, "advertised only {channels:?}");
        if let Message::Text(text) = ws.read().expect("a message") {
            let v: Value = serde_json::from_str(&text).expect("JSON");
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().expect("channels") {
                    channels.insert(
                        c["topic"].as_str().expect("topic").to_owned(),
                        (
                            c["id"].as_u64().expect("id"),
                            c["schemaName"].as_str().unwrap_or_default().to_owned(),
                        ),
                    );
                }
            }
        }
    }
    channels
}

/// The next binary message data (opcode 1): (subscription id, payload).
fn next_data(ws: &mut WebSocket<TcpStream>) -> (u32, Vec<u8>) {
    loop {
        if let Message::Binary(b) = ws.read().expect("a message")
            && b.first() == Some(&1)
            && b.len() >= 13
        {
            let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
            return (sub, b[13..].to_vec());
        }
    }
}

#[test]
fn foxglove_sees_the_camera_and_the_graph_and_a_stalled_client_holds_nobody_back() {
    let prefix = unique_prefix("view");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).expect("dir");
    // A learnt graph, for a viewer that starts late (`--dir`).
    let explored = dir.join("explored");
    let (status, _, err) = run(
        "vg",
        &[
            "explore",
            "--calibration-segments",
            "40",
            "--duration",
            "300",
            "--out",
            s(&explored),
        ],
        Duration::from_secs(600),
    );
    assert!(status.success(), "{err}");
    let nodes = vg_eval::labels::committed_graph(&explored)
        .expect("the graph")
        .node_count();
    let _deployment = launch("launch/sim.toml", "realtime", &prefix, &dir.join("out"));
    let viewer = Proc::start(
        "vg",
        &[
            "view",
            "--prefix",
            &prefix,
            "--bind",
            "127.0.0.1:0",
            "--dir",
            s(&explored),
            "--json",
        ],
    );
    let deadline = Instant::now() + T;
    let addr = loop {
        let err = viewer.stderr_so_far();
        if let Some(at) = err.find("ws://") {
            let rest = &err[at + 5..];
            break rest[..rest.find(' ').expect("an address")].to_owned();
        }
        assert!(Instant::now() < deadline, "the viewer did not start: {err}");
        std::thread::sleep(Duration::from_millis(50));
    };

    let mut ws = connect(&addr);
    let (camera, ring) = (CAMERA_FRAME.name, VISION_RING.name);
    let channels = advertised(&mut ws, &[camera, "viz/graph", ring, "viz/path"]);
    assert_eq!(channels[camera].1, "foxglove.RawImage");
    assert_eq!(channels["viz/path"].1, "foxglove.PosesInFrame");
    assert_eq!(channels["viz/graph"].1, "foxglove.SceneUpdate");
    assert_eq!(channels[ring].1, "vg.RingView");
    let subscribe = |ws: &mut WebSocket<TcpStream>, subs: &[(u32, u64)]| {
        let subscriptions: Vec<Value> = subs
            .iter()
            .map(|(id, channel)| json!({"id": id, "channelId": channel}))
            .collect();
        ws.send(Message::text(
            json!({"op": "subscribe", "subscriptions": subscriptions}).to_string(),
        ))
        .expect("subscribe");
    };
    subscribe(
        &mut ws,
        &[(1, channels[camera].0), (2, channels["viz/graph"].0)],
    );
    let (mut image, mut scene) = (None, None);
    let deadline = Instant::now() + T;
    while image.is_none() || scene.is_none() {
        assert!(Instant::now() < deadline, "no image or no graph");
        match next_data(&mut ws) {
            (1, data) => image = Some(RawImage::decode(data.as_slice()).expect("a RawImage")),
            (2, data) => scene = Some(SceneUpdate::decode(data.as_slice()).expect("a SceneUpdate")),
            _ => {}
        }
    }
    let image = image.expect("an image");
    assert_eq!(image.encoding, "mono8");
    assert_eq!(image.data.len(), (image.width * image.height) as usize);
    assert!(image.width >= 64, "{}×{}", image.width, image.height);
    let scene = scene.expect("a scene");
    assert_eq!(scene.entities[0].spheres.len(), nodes, "a sphere per node");

    // A client that subscribes to the camera and then never reads.
    let mut stalled = connect(&addr);
    let theirs = advertised(&mut stalled, &[camera]);
    subscribe(&mut stalled, &[(7, theirs[camera].0)]);
    // Long enough for its socket buffers and its queue to fill.
    std::thread::sleep(Duration::from_secs(4));
    // The reading client still gets the camera at its rate (30 Hz; a loaded 2-core
    // machine is given half of it).
    let start = Instant::now();
    let mut frames = 0;
    while start.elapsed() < Duration::from_secs(3) {
        if next_data(&mut ws).0 == 1 {
            frames += 1;
        }
    }
    assert!(
        frames >= 45,
        "{frames} frames in 3 s beside a stalled client"
    );
    drop(stalled);
    drop(ws);

    viewer.signal(Signal::SIGINT);
    let (status, out, err) = viewer.wait_output(T);
    assert!(status.success(), "{err}");
    let summary: Value = serde_json::from_str(out.trim()).expect("JSON");
    assert!(summary["channels"][camera].as_u64() > Some(90), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A free loopback port below the ephemeral range (32768 on): a port found by binding
/// port 0 is an ephemeral one, which an outgoing connection can take before the
/// viewer binds it.
fn free_port_below_ephemeral() -> u16 {
    let start = 20_000 + (std::process::id() % 10_000) as u16;
    (start..32_000)
        .chain(20_000..start)
        .find(|p| std::net::TcpListener::bind(("127.0.0.1", *p)).is_ok())
        .expect("a free port")
}

/// The viewer as one more process of a launch file (docs/launch.md): it starts with the
/// deployment, under the supervisor's `[view]` prefix, and serves the camera. A client
/// that connects the moment the port opens is told of every channel at once — the
/// camera, the graph, the path, the homing arrow — and its subscription to the camera
/// holds (the Foxglove SDK's server can refuse a subscription to a channel made while
/// the client was connected, so the viewer makes them all before it serves).
#[test]
fn a_viewer_in_the_launch_file_serves_the_deployment() {
    let prefix = unique_prefix("view-launch");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).expect("dir");
    let port = free_port_below_ephemeral();
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../launch/sim.toml"))
            .expect("launch/sim.toml");
    let file = dir.join("with-view.toml");
    std::fs::write(
        &file,
        format!(
            "{shipped}\n[[process]]\nname = \"view\"\nexec = \"vg\"\n\
             args = [\"view\", \"--prefix\", \"{{prefix}}\", \"--bind\", \"127.0.0.1:{port}\"]\n\
             restart = \"on-failure\"\n"
        ),
    )
    .expect("launch file");
    let deployment = launch(s(&file), "realtime", &prefix, &dir.join("out"));
    let addr = format!("127.0.0.1:{port}");
    let deadline = Instant::now() + T;
    // The first connection that succeeds is the client: no pause after the port opens.
    let mut ws = loop {
        if let Ok(stream) = TcpStream::connect(&addr) {
            break handshake(&addr, stream);
        }
        assert!(
            Instant::now() < deadline,
            "the launched viewer never served: {}",
            deployment.stderr_so_far()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let camera = CAMERA_FRAME.name;
    // Every channel comes in the first advertisement, before any sample could make one.
    let first = loop {
        if let Message::Text(text) = ws.read().expect("a message") {
            let v: Value = serde_json::from_str(&text).expect("JSON");
            if v["op"] == "advertise" {
                break v;
            }
        }
    };
    let channels: BTreeMap<String, u64> = first["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().expect("topic").to_owned(),
                c["id"].as_u64().expect("id"),
            )
        })
        .collect();
    for topic in [
        camera,
        VISION_RING.name,
        "viz/graph",
        "viz/path",
        "viz/homing",
    ] {
        assert!(channels.contains_key(topic), "{topic} not in {channels:?}");
    }
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels[camera]}]})
            .to_string(),
    ))
    .expect("subscribe");
    let data = loop {
        let (sub, data) = next_data(&mut ws);
        if sub == 1 {
            break data;
        }
    };
    let image = RawImage::decode(data.as_slice()).expect("a RawImage");
    assert_eq!(image.data.len(), (image.width * image.height) as usize);
    let log = deployment.stderr_so_far();
    assert!(log.contains("[view] vg view: serving"), "{log}");
    assert!(!log.contains("unknown channel"), "{log}");
    drop(ws);
    drop(deployment);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn view_refuses_a_busy_port_and_a_folder_without_a_graph() {
    let prefix = unique_prefix("view-bad");
    let holder = std::net::TcpListener::bind("127.0.0.1:0").expect("a port");
    let busy = holder.local_addr().expect("addr").to_string();
    let (status, _, err) = run(
        "vg",
        &[
            "view",
            "--prefix",
            &prefix,
            "--bind",
            &busy,
            "--seconds",
            "1",
        ],
        T,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("cannot serve"), "{err}");
    let empty = std::env::temp_dir().join(unique_prefix("view-empty"));
    std::fs::create_dir_all(&empty).expect("dir");
    let (status, _, err) = run(
        "vg",
        &[
            "view",
            "--prefix",
            &prefix,
            "--bind",
            "127.0.0.1:0",
            "--dir",
            s(&empty),
        ],
        T,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("no graph.bin"), "{err}");
    let _ = std::fs::remove_dir_all(&empty);
}
