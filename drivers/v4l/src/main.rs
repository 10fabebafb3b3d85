//! `vg-driver-v4l`: a V4L2 camera on the bus. Captures with mmap streaming, GREY or
//! YUYV, and writes each frame in place into a loaned `camera/frame` sample (GREY copied,
//! YUYV reduced to its luma). The frame's sequence number is the driver's, so frames the
//! camera dropped show as gaps in `vg trace`; its capture time is the buffer's monotonic
//! timestamp.
//!
//! A missing device, one that cannot capture or stream, or one that offers neither GREY
//! nor YUYV at the size asked exits 2 naming the device. Linux only; elsewhere the
//! binary says so and exits 2.

use std::process::ExitCode;

use vg_node::process::{exit_with, parse_args};

/// A V4L2 camera on the bus.
#[derive(Debug, clap::Parser)]
#[command(name = "vg-driver-v4l", version)]
struct Args {
    /// The video device.
    #[arg(long, default_value = "/dev/video0")]
    device: std::path::PathBuf,
    /// Capture size, WIDTHxHEIGHT (at most 640x480).
    #[arg(long, default_value = "640x480")]
    size: String,
    /// Frame rate asked of the camera, Hz.
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// The mirror calibration (the file vg-unwarp reads): checked to fit the image.
    #[arg(long)]
    mirror: Option<std::path::PathBuf>,
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-driver-v4l");
    vg_node::log::init("vg-driver-v4l");
    exit_with("vg-driver-v4l", run(&args))
}

/// Width and height from `WxH`, within a frame.
fn size(text: &str) -> anyhow::Result<(u32, u32)> {
    let bad =
        || vg_node::process::input(format!("--size {text:?}: use WIDTHxHEIGHT, e.g. 640x480"));
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w == 0 || h == 0 || (w as usize) * (h as usize) > vg_interfaces::messages::MAX_FRAME_PIXELS {
        return Err(vg_node::process::input(format!(
            "--size {text}: between 1x1 and 640x480 pixels"
        )));
    }
    Ok((w, h))
}

/// Checks the mirror calibration against the image: its panorama must lie inside it.
fn check_mirror(path: &std::path::Path, w: u32, h: u32) -> anyhow::Result<()> {
    let m = vg_vision::unwarp::load_mirror(path).map_err(vg_node::process::input)?;
    let fits = m.centre_x_px - m.outer_radius_px >= -0.5
        && m.centre_y_px - m.outer_radius_px >= -0.5
        && m.centre_x_px + m.outer_radius_px <= f64::from(w) - 0.5
        && m.centre_y_px + m.outer_radius_px <= f64::from(h) - 0.5;
    if !fits {
        return Err(vg_node::process::input(format!(
            "{}: the panorama (centre {:.1}, {:.1}, outer radius {:.1}) does not fit a {w}x{h} image",
            path.display(),
            m.centre_x_px,
            m.centre_y_px,
            m.outer_radius_px
        )));
    }
    Ok(())
}

#[cfg(not(target_os = "linux"))]
fn run(_: &Args) -> anyhow::Result<()> {
    Err(vg_node::process::input("V4L2 capture is Linux only"))
}

#[cfg(target_os = "linux")]
fn run(args: &Args) -> anyhow::Result<()> {
    use anyhow::Context;
    use v4l::buffer::Type;
    use v4l::io::traits::CaptureStream;
    use v4l::video::Capture;
    use vg_driver_v4l::{PixelFormat, to_grey};
    use vg_interfaces::{Header, StageId, topics};
    use vg_node::process::input;

    let (w, h) = size(&args.size)?;
    if let Some(m) = &args.mirror {
        check_mirror(m, w, h)?;
    }
    let dev_name = args.device.display().to_string();
    let dev = v4l::Device::with_path(&args.device)
        .map_err(|e| input(format!("{dev_name}: cannot open: {e}")))?;
    let caps = dev
        .query_caps()
        .map_err(|e| input(format!("{dev_name}: not a V4L2 device: {e}")))?;
    let needed = v4l::capability::Flags::VIDEO_CAPTURE | v4l::capability::Flags::STREAMING;
    if !caps.capabilities.contains(needed) {
        return Err(input(format!(
            "{dev_name} ({}) cannot capture video by streaming",
            caps.card
        )));
    }
    let mut format = None;
    for fourcc in [b"GREY", b"YUYV"] {
        let mut f = dev
            .format()
            .map_err(|e| input(format!("{dev_name}: reading the format: {e}")))?;
        f.width = w;
        f.height = h;
        f.fourcc = v4l::FourCC::new(fourcc);
        if let Ok(got) = dev.set_format(&f)
            && got.fourcc == v4l::FourCC::new(fourcc)
            && got.width == w
            && got.height == h
        {
            format = PixelFormat::from_fourcc(fourcc).map(|p| (p, got.stride as usize));
            break;
        }
    }
    let Some((pixel, stride)) = format else {
        return Err(input(format!(
            "{dev_name} offers neither GREY nor YUYV at {w}x{h}"
        )));
    };
    let _ = dev.set_params(&v4l::video::capture::Parameters::with_fps(args.fps));
    let mut stream = v4l::io::mmap::Stream::with_buffers(&dev, Type::VideoCapture, 4)
        .map_err(|e| input(format!("{dev_name}: cannot start streaming: {e}")))?;
    stream.set_timeout(std::time::Duration::from_millis(500));

    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = vg_node::bus::Bus::open(&prefix, "camera").context("joining the bus")?;
    let frames = bus.publisher(&topics::CAMERA_FRAME)?;
    tracing::info!("{dev_name} ({}) {w}x{h} {pixel:?}", caps.card);
    loop {
        if vg_node::bus::sleep_or_stop(bus.node(), std::time::Duration::ZERO) {
            return Ok(());
        }
        let (buffer, meta) = match stream.next() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
            Err(e) => return Err(anyhow::anyhow!("{dev_name}: capture failed: {e}")),
        };
        let receipt = vg_interfaces::Receipt::now();
        let received = receipt.wall_ns;
        let stamp = meta.timestamp;
        let capture_ns = (stamp.sec as u64) * 1_000_000_000 + (stamp.usec as u64) * 1000;
        let capture_ns = if capture_ns == 0 {
            received
        } else {
            capture_ns
        };
        let mut result = Ok(());
        frames.send_frame(w, h, |px| {
            result = to_grey(pixel, buffer, w as usize, h as usize, stride, px);
            let mut header = Header::new(u64::from(meta.sequence), capture_ns);
            header.push_hop_now(StageId::Camera, &receipt);
            header
        })?;
        if let Err(e) = result {
            tracing::info!("frame {}: {e}", meta.sequence);
        }
    }
}
