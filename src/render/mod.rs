//! Rendering a map (mesh + Embree BVH + mip-mapped textures) at a camera and pose: flat unlit
//! colour (texture, vertex colour or material colour, like Blender Workbench "flat"), z-depth,
//! world XYZ, normals and triangle ids; surface height queries; depth/XYZ files.
//!
//! Rays are generated with `Camera::unproject` of every pixel centre, so distorted models are
//! rendered directly. Rays are built in f64 relative to the mesh origin before becoming f32, so
//! georeferenced maps keep millimetre precision.

mod lanes;
mod map;
mod raster;
pub mod io;
pub mod texture;

pub use map::{Map, MapOptions, MapStats, PacketWidth};

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::pose::Pose;
use nalgebra::{Vector2, Vector3};

/// What to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderRequest {
    /// RGB8 colour.
    pub color: bool,
    /// z-depth along the optical axis (metres, NaN where nothing is hit).
    pub depth: bool,
    /// World point minus the map origin, per pixel.
    pub xyz: bool,
    /// World-frame geometric normal facing the camera, per pixel.
    pub normals: bool,
    /// Image scale: 1.0 = camera size; 0.5 renders at half size with the camera scaled consistently.
    pub scale: f64,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
    /// Mip-mapping by pixel footprint (false: bilinear on the full-resolution level).
    pub mipmaps: bool,
    /// Blend the two mip levels around the footprint (trilinear) instead of sampling the nearest
    /// level bilinearly; smoother level transitions at twice the texture reads.
    pub trilinear: bool,
    /// Colour where nothing is hit.
    pub background: [u8; 3],
    /// The triangle index of every pixel (`Rendered::tri_ids`). Also filled without this when
    /// depth is off, so that the hit mask is always known.
    pub tri_ids: bool,
}

impl Default for RenderRequest {
    fn default() -> Self {
        RenderRequest {
            color: true,
            depth: true,
            xyz: false,
            normals: false,
            scale: 1.0,
            threads: 0,
            mipmaps: true,
            trilinear: false,
            background: [0, 0, 0],
            tri_ids: false,
        }
    }
}

impl RenderRequest {
    /// Checks the scale.
    pub fn validate(&self) -> Result<()> {
        if !(self.scale.is_finite() && self.scale > 0.0 && self.scale <= 16.0) {
            return Err(Error::invalid(format!("render scale {} must be in (0, 16]", self.scale)));
        }
        Ok(())
    }
}

/// A rendered view. Pixel buffers are row-major, `width * height` long, and empty when not
/// requested (`tri_ids` is filled when requested or when depth is not).
#[derive(Clone, Debug)]
pub struct Rendered {
    /// The camera actually rendered (scaled by `RenderRequest::scale`).
    pub camera: Camera,
    /// The pose rendered (world-to-camera).
    pub pose: Pose,
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major.
    pub color: Vec<u8>,
    /// z along the optical axis in metres, NaN where nothing is hit.
    pub depth: Vec<f32>,
    /// World point minus `origin`.
    pub xyz: Vec<[f32; 3]>,
    /// World-frame unit geometric normal facing the camera.
    pub normals: Vec<[f32; 3]>,
    /// Triangle hit per pixel; `u32::MAX` = no hit.
    pub tri_ids: Vec<u32>,
    /// The map origin `xyz` is relative to.
    pub origin: Vector3<f64>,
}

impl Rendered {
    /// The pixel index holding COLMAP pixel coordinate `px` (pixel `i` covers `[i, i+1)`).
    pub fn pixel_index(&self, px: &Vector2<f64>) -> Option<usize> {
        if !(px.x >= 0.0 && px.y >= 0.0 && px.x < self.width as f64 && px.y < self.height as f64) {
            return None;
        }
        Some(px.y as usize * self.width as usize + px.x as usize)
    }

    /// Hit mask: true where a triangle was hit (from the triangle ids, or the depth without them).
    pub fn mask(&self) -> Vec<bool> {
        self.hits().collect()
    }

    /// Fraction of pixels that hit the map.
    pub fn coverage(&self) -> f64 {
        let n = self.tri_ids.len().max(self.depth.len()).max(1);
        self.hits().filter(|&h| h).count() as f64 / n as f64
    }

    /// Per pixel whether it hit: from the triangle ids when rendered, else from the depth.
    fn hits(&self) -> impl Iterator<Item = bool> + '_ {
        let depth: &[f32] = if self.tri_ids.is_empty() { &self.depth } else { &[] };
        self.tri_ids.iter().map(|&t| t != u32::MAX).chain(depth.iter().map(|d| !d.is_nan()))
    }

    /// Depth of the nearest pixel to `px` (COLMAP convention); `None` outside or without a hit or
    /// when depth was not rendered.
    pub fn depth_at(&self, px: &Vector2<f64>) -> Option<f64> {
        let i = self.pixel_index(px)?;
        let d = *self.depth.get(i)?;
        d.is_finite().then_some(d as f64)
    }

    /// World point seen at the nearest pixel to `px`: camera centre + ray through `px` scaled to
    /// the rendered depth, in f64. `None` without a hit or when depth was not rendered.
    pub fn point_at(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        let d = self.depth_at(px)?;
        let b = self.camera.unproject(px)?;
        if !(b.z > 1e-12) {
            return None;
        }
        let x_cam = b * (d / b.z);
        Some(self.pose.inverse().transform(&x_cam))
    }
}

/// A ray hit in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the unit ray direction (metres).
    pub t: f64,
    /// World (map CRS) point.
    pub point: Vector3<f64>,
    /// Triangle index into `Mesh::triangles`.
    pub tri: u32,
    /// Unit geometric normal facing the ray origin.
    pub normal: Vector3<f64>,
    /// Barycentrics: `P = (1−u−v)·v0 + u·v1 + v·v2`.
    pub u: f64,
    pub v: f64,
}
