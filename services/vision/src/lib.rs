//! viewgraph's vision: the paper's sections on sampling the view manifold and on
//! view-based homing, as libraries with step functions.
//!
//! - [`view`]: rotation, rotation-aligned distance and its rotation-invariant lower bound.
//! - [`unwarp`]: the conical-mirror image to a ring view, as the paper's robot did it.
//! - [`homing`]: warping homing, a plain reference and the fast exhaustive search;
//!   [`homer`] wraps it in a step function with a goal and arrival detection.
//! - [`camera_png`]: a bare camera frame to and from a PNG file.
//! - [`baselines`]: the average landmark vector and matched-filter image-distance descent.

//!
//! ```
//! use vg_vision::view::{aligned_distance, rotate};
//!
//! let a: Vec<f32> = (0..72).map(|j| (j as f32 * 0.3).sin()).collect();
//! let (d, shift) = aligned_distance(&rotate(&a, 10), &a)?;
//! assert!(d < 1e-5 && shift == 10);
//! # Ok::<(), vg_vision::view::ViewError>(())
//! ```

#![warn(missing_docs)]

pub mod baselines;
pub mod camera_png;
pub mod classifier;
pub mod homer;
pub mod homing;
pub mod unwarp;
pub mod view;

pub use vg_interfaces::wrap_pi;
