//! A bare camera frame as a PNG file: what `vg world render --camera-png` writes and
//! `vg navigate --to-image` reads. Frames are 8-bit grey, as the camera topic carries
//! them; a colour or 16-bit picture (a photo from another tool) is read as its luma at
//! 8 bits, so any ordinary PNG of the mirror can be a goal.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use vg_interfaces::messages::MAX_FRAME_PIXELS;

/// What went wrong with a PNG file.
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not a PNG image this reads.
    #[error("{path}: not a PNG image: {reason}")]
    NotPng {
        /// The file.
        path: String,
        /// The decoder's reason.
        reason: String,
    },
    /// The image does not fit a camera frame.
    #[error(
        "{path}: a {width}x{height} image does not fit a camera frame ({MAX_FRAME_PIXELS} pixels at most)"
    )]
    TooLarge {
        /// The file.
        path: String,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
}

/// A grey image, row-major, one byte a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GreyImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width × height` grey levels.
    pub pixels: Vec<u8>,
}

/// Writes `pixels` (`width × height` grey levels) to `path` as an 8-bit grey PNG
/// (through a temporary file, synced and renamed).
pub fn write(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<(), PngError> {
    let name = path.display().to_string();
    let io = |source| PngError::Io {
        path: name.clone(),
        source,
    };
    let encode = |e: png::EncodingError| PngError::Io {
        path: name.clone(),
        source: std::io::Error::other(e),
    };
    if pixels.len() != width as usize * height as usize {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{} bytes for a {width}x{height} image", pixels.len()),
        )));
    }
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width, height);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(encode)?;
        writer.write_image_data(pixels).map_err(encode)?;
        writer.finish().map_err(encode)?;
    }
    // Whole or not at all: a full disk leaves the old picture, never half of one.
    vg_interfaces::codec::write_atomic(path, &bytes).map_err(io)
}

/// Reads a PNG as grey levels: grey as it is, colour as its luma (Rec. 601), alpha
/// ignored, 16-bit and palette images brought to 8-bit grey. Refuses an image larger
/// than a camera frame before decoding it.
pub fn read(path: &Path) -> Result<GreyImage, PngError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| PngError::Io {
        path: name.clone(),
        source,
    })?;
    decode(BufReader::new(file), &name)
}

/// Decodes a PNG from `input` (named `name` in errors) as [`read`] does.
pub fn decode<R: std::io::Read>(input: R, name: &str) -> Result<GreyImage, PngError> {
    let name = name.to_owned();
    let not_png = |e: png::DecodingError| PngError::NotPng {
        path: name.clone(),
        reason: e.to_string(),
    };
    let mut decoder = png::Decoder::new(input);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(not_png)?;
    let (width, height) = {
        let info = reader.info();
        (info.width, info.height)
    };
    if width as usize * height as usize > MAX_FRAME_PIXELS {
        return Err(PngError::TooLarge {
            path: name,
            width,
            height,
        });
    }
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buf).map_err(not_png)?;
    let channels = frame.color_type.samples();
    let data = &buf[..frame.buffer_size()];
    let n = width as usize * height as usize;
    let row = frame.line_size;
    let mut pixels = Vec::with_capacity(n);
    for y in 0..height as usize {
        let line = &data[y * row..y * row + width as usize * channels];
        for px in line.chunks_exact(channels) {
            let v = match frame.color_type {
                png::ColorType::Rgb | png::ColorType::Rgba => {
                    0.299 * f32::from(px[0]) + 0.587 * f32::from(px[1]) + 0.114 * f32::from(px[2])
                }
                _ => f32::from(px[0]),
            };
            pixels.push(v.round().clamp(0.0, 255.0) as u8);
        }
    }
    Ok(GreyImage {
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_reads_back_as_written_and_garbage_is_refused() {
        let dir = std::env::temp_dir().join(format!("vg-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("frame.png");
        let pixels: Vec<u8> = (0..64 * 48).map(|i| (i * 7 % 256) as u8).collect();
        write(&path, 64, 48, &pixels).unwrap();
        let back = read(&path).unwrap();
        assert_eq!((back.width, back.height), (64, 48));
        assert_eq!(back.pixels, pixels);

        let junk = dir.join("junk.png");
        std::fs::write(&junk, b"not a png at all").unwrap();
        assert!(matches!(read(&junk), Err(PngError::NotPng { .. })));
        assert!(matches!(
            read(&dir.join("missing.png")),
            Err(PngError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
    proptest::proptest! {
        /// A damaged picture (bytes flipped, cut short) reads or is refused — never a
        /// panic, never an allocation beyond a camera frame's.
        #[test]
        fn a_damaged_png_reads_or_is_refused(
            flips in proptest::collection::vec((0usize..4000, 0u8..=255), 0..8),
            cut in 0usize..4000,
            width in 1u32..64,
            height in 1u32..64,
        ) {
            let dir = std::env::temp_dir().join(format!("vg-png-fuzz-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let path = dir.join(format!("{width}x{height}-{cut}.png"));
            let pixels: Vec<u8> = (0..width * height).map(|i| (i * 31 % 251) as u8).collect();
            write(&path, width, height, &pixels).unwrap();
            let mut bytes = std::fs::read(&path).unwrap();
            let len = bytes.len().max(1);
            for (at, x) in &flips {
                if let Some(b) = bytes.get_mut(*at % len) {
                    *b ^= x;
                }
            }
            bytes.truncate(cut.max(1).min(bytes.len()));
            std::fs::write(&path, &bytes).unwrap();
            if let Ok(image) = read(&path) {
                proptest::prop_assert_eq!(image.pixels.len(), (image.width * image.height) as usize);
                proptest::prop_assert!(image.pixels.len() <= MAX_FRAME_PIXELS);
            }
            let _ = std::fs::remove_file(&path);
        }
    }
}
