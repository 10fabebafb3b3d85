//! The V4L2 camera driver's input faults, with the real binary; and, on a machine with a
//! camera, real capture (ignored by default: `VG_V4L_DEVICE=/dev/video0 cargo nextest run
//! -p vg-tests --test v4l --run-ignored all`).

use std::time::Duration;

use vg_interfaces::topics;
use vg_node::bus::Bus;
use vg_tests::{Proc, run, unique_prefix};

fn fails_with(args: &[&str], says: &str) {
    let (status, out, err) = run("vg-driver-v4l", args, Duration::from_secs(30));
    assert_eq!(status.code(), Some(2), "{args:?}: {err}");
    assert!(out.is_empty(), "{out}");
    assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(says), "{args:?}: {err}");
}

#[test]
fn a_missing_device_or_a_bad_size_exits_2_naming_it() {
    fails_with(
        &["--device", "/dev/video99", "--prefix", "vgt-v4l"],
        "/dev/video99",
    );
    fails_with(
        &["--device", "/dev/null", "--prefix", "vgt-v4l"],
        "/dev/null",
    );
    fails_with(&["--size", "800x600"], "800x600");
    fails_with(&["--size", "640"], "WIDTHxHEIGHT");
    let dir = std::env::temp_dir().join(unique_prefix("v4l-mirror"));
    std::fs::create_dir_all(&dir).expect("dir");
    let mirror = dir.join("mirror.toml");
    std::fs::write(
        &mirror,
        "centre_x_px = 100.0\ncentre_y_px = 100.0\ninner_radius_px = 10.0\n\
         outer_radius_px = 300.0\ninner_elevation_deg = -30.0\nouter_elevation_deg = 10.0\n",
    )
    .expect("write");
    fails_with(
        &[
            "--size",
            "320x240",
            "--mirror",
            mirror.to_str().expect("utf-8"),
        ],
        "does not fit a 320x240 image",
    );
}

#[test]
fn the_hardware_launch_file_without_hardware_exits_2_naming_the_device() {
    let prefix = unique_prefix("khepera-hw");
    let out = std::env::temp_dir().join(&prefix);
    let (status, _, err) = run(
        "vg",
        &[
            "launch",
            "launch/khepera.toml",
            "--prefix",
            &prefix,
            "--out",
            out.to_str().expect("utf-8"),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(
        err.contains("/dev/video0") || err.contains("/dev/ttyUSB0"),
        "{err}"
    );
}

#[test]
#[ignore = "needs a V4L2 camera: set VG_V4L_DEVICE"]
fn a_real_camera_streams_frames_into_camera_frame() {
    let Ok(device) = std::env::var("VG_V4L_DEVICE") else {
        panic!("set VG_V4L_DEVICE to the camera, e.g. /dev/video0");
    };
    let prefix = unique_prefix("v4l-real");
    let _camera = Proc::start(
        "vg-driver-v4l",
        &[
            "--device", &device, "--size", "320x240", "--prefix", &prefix,
        ],
    );
    let bus = Bus::open(&prefix, "test-camera").expect("bus");
    let frames = bus.subscriber(&topics::CAMERA_FRAME).expect("frames");
    let mut seqs = Vec::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while seqs.len() < 30 && std::time::Instant::now() < deadline {
        if let Some(f) = frames
            .receive_timeout(Duration::from_millis(200))
            .expect("receive")
        {
            assert_eq!((f.width_px(), f.height_px()), (320, 240));
            seqs.push(f.header.seq);
        }
    }
    assert_eq!(seqs.len(), 30, "frames from {device}");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]));
}
