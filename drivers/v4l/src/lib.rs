//! What the V4L2 camera driver does to a captured buffer: GREY is copied row by row
//! (dropping any row padding), YUYV keeps its luma bytes. The capture itself (the `v4l`
//! crate, mmap streaming) is in the `vg-driver-v4l` process.
//!
//! ```
//! use vg_driver_v4l::{PixelFormat, to_grey};
//!
//! // Two YUYV rows of two pixels, each row padded to 6 bytes: only the luma is kept.
//! let buffer = [10, 128, 20, 128, 0, 0, 30, 128, 40, 128];
//! let mut grey = [0u8; 4];
//! to_grey(PixelFormat::Yuyv, &buffer, 2, 2, 6, &mut grey)?;
//! assert_eq!(grey, [10, 20, 30, 40]);
//! # Ok::<(), vg_driver_v4l::ConvertError>(())
//! ```

#![warn(missing_docs)]

/// A capture format the driver takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit grey, one byte a pixel.
    Grey,
    /// Packed 4:2:2, `Y0 U Y1 V` for two pixels.
    Yuyv,
}

impl PixelFormat {
    /// The format of a V4L2 fourcc, if the driver takes it.
    pub fn from_fourcc(fourcc: &[u8; 4]) -> Option<PixelFormat> {
        match fourcc {
            b"GREY" => Some(PixelFormat::Grey),
            b"YUYV" => Some(PixelFormat::Yuyv),
            _ => None,
        }
    }

    /// Bytes a row of `width` pixels takes at the least.
    pub fn row_bytes(self, width: usize) -> usize {
        match self {
            PixelFormat::Grey => width,
            PixelFormat::Yuyv => 2 * width,
        }
    }
}

/// Why a buffer cannot be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The buffer is shorter than its rows.
    #[error("a buffer of {got} bytes for {height} rows of {stride} bytes")]
    Short {
        /// Bytes in the buffer.
        got: usize,
        /// Rows.
        height: usize,
        /// Bytes per row.
        stride: usize,
    },
    /// The stride is shorter than a row.
    #[error("a stride of {stride} bytes for rows of {row} bytes")]
    Stride {
        /// Bytes per row given.
        stride: usize,
        /// Bytes a row needs.
        row: usize,
    },
    /// The output is not `width` × `height`.
    #[error("an output of {got} pixels for {width}x{height}")]
    Output {
        /// Pixels in the output.
        got: usize,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
}

/// Converts a `width`×`height` buffer of `format` with rows `stride` bytes apart into
/// grey pixels in `out` (row-major, `width`×`height`).
pub fn to_grey(
    format: PixelFormat,
    buffer: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    out: &mut [u8],
) -> Result<(), ConvertError> {
    let row = format.row_bytes(width);
    if stride < row {
        return Err(ConvertError::Stride { stride, row });
    }
    if out.len() != width * height {
        return Err(ConvertError::Output {
            got: out.len(),
            width,
            height,
        });
    }
    // The last row needs only its own bytes, not the padding after it.
    if height > 0 && buffer.len() < stride * (height - 1) + row {
        return Err(ConvertError::Short {
            got: buffer.len(),
            height,
            stride,
        });
    }
    for (y, dst) in out.chunks_exact_mut(width.max(1)).enumerate().take(height) {
        let src = &buffer[y * stride..y * stride + row];
        match format {
            PixelFormat::Grey => dst.copy_from_slice(src),
            PixelFormat::Yuyv => {
                for (d, pair) in dst.iter_mut().zip(src.chunks_exact(2)) {
                    *d = pair[0];
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_rows_lose_their_padding() {
        // 3×2 with a stride of 4.
        let buf = [1, 2, 3, 99, 4, 5, 6];
        let mut out = [0u8; 6];
        to_grey(PixelFormat::Grey, &buf, 3, 2, 4, &mut out).expect("fits");
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn yuyv_keeps_the_luma() {
        // 2×2: Y0 U Y1 V per pair.
        let buf = [10, 128, 20, 128, 30, 0, 40, 255];
        let mut out = [0u8; 4];
        to_grey(PixelFormat::Yuyv, &buf, 2, 2, 4, &mut out).expect("fits");
        assert_eq!(out, [10, 20, 30, 40]);
    }

    #[test]
    fn short_buffers_and_strides_are_errors() {
        let mut out = [0u8; 4];
        assert!(matches!(
            to_grey(PixelFormat::Grey, &[0; 3], 2, 2, 2, &mut out),
            Err(ConvertError::Short { .. })
        ));
        assert!(matches!(
            to_grey(PixelFormat::Yuyv, &[0; 16], 2, 2, 3, &mut out),
            Err(ConvertError::Stride { stride: 3, row: 4 })
        ));
        assert!(matches!(
            to_grey(PixelFormat::Grey, &[0; 16], 3, 2, 3, &mut out),
            Err(ConvertError::Output { .. })
        ));
        assert_eq!(PixelFormat::from_fourcc(b"MJPG"), None);
    }
}
