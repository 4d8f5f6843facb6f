//! renderloc: find the 6-DoF pose of a photo against a textured 3D mesh by render-and-compare.
//!
//! Conventions (fixed): poses are world-to-camera, `x_cam = R·X_world + t`, quaternions Hamilton
//! `(w, x, y, z)`, camera centre `C = −Rᵀt`; camera axes as OpenCV (+x right, +y down, +z forward);
//! world right-handed, +Z up, metres; pixels in the COLMAP convention (the centre of the top-left
//! pixel is (0.5, 0.5)); geometry in f64.

pub mod error;
pub mod pose;
pub mod camera;
pub mod files;
pub mod geo;
pub mod estimate;
pub mod mesh;
pub mod embree;
pub mod render;
pub mod features;
pub mod localize;
pub mod eval;
pub mod synth;
pub mod ffi;
pub mod fuzzing;

pub use error::{Error, Result};
pub use pose::Pose;
pub use camera::{Camera, CameraModel};

/// The crate version, as in Cargo.toml.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
