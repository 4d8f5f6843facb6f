//! Triangle meshes as loaded from photogrammetry exports (OBJ + MTL + textures, tiled OBJ
//! folders, PLY) and their georeference.
//!
//! Vertices are f32 *relative to an f64 map origin* (`Mesh::origin`), so georeferenced
//! coordinates (~10⁶ m) keep millimetre precision. World point = `origin + position`.

use nalgebra::Vector3;

mod draco;
mod gltf;
mod meshopt;
pub mod load;
pub mod metadata;
pub mod region;
mod mtl;
mod obj;
mod ply;
pub mod solids;
mod subdivide;
pub mod tiles;
mod tile_content;
mod tileset;
pub mod write;

pub use load::{load, LoadOptions};
pub use region::{Region, RegionCentre};
pub use tiles::LodSelection;
pub use metadata::{read_metadata_xml, write_metadata_xml};
pub use write::{write_obj, write_ply, ObjWriteOptions, TextureFormat};

/// An RGB8 texture image as loaded (row 0 = top of the image file). Mip levels are the
/// renderer's business.
#[derive(Clone, Debug, Default)]
pub struct TextureImage {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Row-major RGB8, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// A material: a flat diffuse colour and an optional texture (index into `Mesh::textures`).
#[derive(Clone, Debug)]
pub struct Material {
    pub name: String,
    pub diffuse: [u8; 3],
    pub texture: Option<usize>,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: String::new(),
            diffuse: [160, 160, 160],
            texture: None,
        }
    }
}

/// Georeference of a map: its CRS (e.g. `"EPSG:32650"`, from ContextCapture's `<SRS>`) and the
/// SRS origin the file coordinates are relative to.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Georef {
    pub srs: String,
    /// `SRSOrigin` of `metadata.xml` (map CRS units). File coordinates + this = CRS coordinates.
    pub srs_origin: [f64; 3],
}

/// Counters reported by loading.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadStats {
    pub files: usize,
    /// Files of a level-of-detail folder left out (see `tiles::LodSelection`).
    pub lod_files_skipped: usize,
    /// 3D Tiles contents outside `LoadOptions::region`, not read.
    pub region_files_skipped: usize,
    /// 3D Tiles point clouds (`pnts`) left out: they have no surface to render.
    pub point_cloud_contents_skipped: usize,
    /// Triangles outside `LoadOptions::region`, dropped after parsing.
    pub region_triangles_dropped: usize,
    pub degenerate_triangles_skipped: usize,
    pub missing_textures: Vec<String>,
}

/// A triangle mesh in map coordinates.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// f64 origin; world (map CRS) point = `origin + position`.
    pub origin: Vector3<f64>,
    /// Vertex positions relative to `origin`.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices per triangle.
    pub triangles: Vec<[u32; 3]>,
    /// Texture coordinates (u right, v up, as OBJ).
    pub texcoords: Vec<[f32; 2]>,
    /// Texture-coordinate indices per triangle; empty when the mesh has no UVs.
    pub tri_texcoords: Vec<[u32; 3]>,
    /// Per-vertex colours; empty when none.
    pub colors: Vec<[u8; 3]>,
    /// Material per triangle; empty means material 0 for all.
    pub tri_material: Vec<u16>,
    pub materials: Vec<Material>,
    pub textures: Vec<TextureImage>,
    pub georef: Option<Georef>,
    pub stats: LoadStats,
}

impl Mesh {
    /// Number of triangles.
    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// World (map CRS) coordinates of vertex `i`.
    pub fn world_vertex(&self, i: usize) -> Vector3<f64> {
        let p = self.positions[i];
        self.origin + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }

    /// Axis-aligned bounds in world coordinates (min, max); `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let mut it = self.positions.iter();
        let first = it.next()?;
        let mut lo = [first[0], first[1], first[2]];
        let mut hi = lo;
        for p in it {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let f = |a: [f32; 3]| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
        Some((self.origin + f(lo), self.origin + f(hi)))
    }
}

impl Mesh {
    /// Heap bytes held by the geometry (capacities of every per-vertex / per-triangle array,
    /// materials and names), excluding texture pixels: the figure behind "bytes per triangle".
    pub fn geometry_heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.positions.capacity() * size_of::<[f32; 3]>()
            + self.triangles.capacity() * size_of::<[u32; 3]>()
            + self.texcoords.capacity() * size_of::<[f32; 2]>()
            + self.tri_texcoords.capacity() * size_of::<[u32; 3]>()
            + self.colors.capacity() * size_of::<[u8; 3]>()
            + self.tri_material.capacity() * size_of::<u16>()
            + self.materials.capacity() * size_of::<Material>()
            + self
                .materials
                .iter()
                .map(|m| m.name.capacity())
                .sum::<usize>()
            + self.textures.capacity() * size_of::<TextureImage>()
            + self
                .stats
                .missing_textures
                .iter()
                .map(|m| m.capacity())
                .sum::<usize>()
    }

    /// Heap bytes of the texture pixels.
    pub fn texture_bytes(&self) -> usize {
        self.textures.iter().map(|t| t.rgb.capacity()).sum()
    }

    /// Checks the invariants every consumer relies on: indices in range, per-triangle arrays of
    /// the triangle count (or empty), colours per vertex (or empty), texture sizes, finite
    /// positions and origin. `InvalidArgument` naming the first violation.
    pub fn validate(&self) -> crate::Result<()> {
        use crate::Error;
        let nv = self.positions.len();
        let nt = self.triangles.len();
        crate::error::ensure_finite("mesh origin", self.origin.as_slice())?;
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(Error::invalid(format!("mesh vertex {i} is not finite")));
        }
        if let Some(i) = self
            .triangles
            .iter()
            .position(|t| t.iter().any(|&v| v as usize >= nv))
        {
            return Err(Error::invalid(format!(
                "triangle {i} has a vertex index >= {nv} vertices"
            )));
        }
        if !self.tri_texcoords.is_empty() {
            if self.tri_texcoords.len() != nt {
                return Err(Error::invalid(format!(
                    "tri_texcoords has {} entries for {nt} triangles",
                    self.tri_texcoords.len()
                )));
            }
            let nuv = self.texcoords.len();
            if let Some(i) = self
                .tri_texcoords
                .iter()
                .position(|t| t.iter().any(|&v| v as usize >= nuv))
            {
                return Err(Error::invalid(format!(
                    "triangle {i} has a texcoord index >= {nuv} texcoords"
                )));
            }
        }
        if !self.colors.is_empty() && self.colors.len() != nv {
            return Err(Error::invalid(format!(
                "{} colours for {nv} vertices",
                self.colors.len()
            )));
        }
        if !self.tri_material.is_empty() {
            if self.tri_material.len() != nt {
                return Err(Error::invalid(format!(
                    "tri_material has {} entries for {nt} triangles",
                    self.tri_material.len()
                )));
            }
            let nm = self.materials.len();
            if let Some(i) = self.tri_material.iter().position(|&m| m as usize >= nm) {
                return Err(Error::invalid(format!(
                    "triangle {i} has a material index >= {nm} materials"
                )));
            }
        }
        for (i, m) in self.materials.iter().enumerate() {
            if let Some(t) = m.texture {
                if t >= self.textures.len() {
                    return Err(Error::invalid(format!(
                        "material {i} ({}) names texture {t} of {}",
                        m.name,
                        self.textures.len()
                    )));
                }
            }
        }
        for t in &self.textures {
            if t.width == 0
                || t.height == 0
                || t.rgb.len() != t.width as usize * t.height as usize * 3
            {
                return Err(Error::invalid(format!(
                    "texture {:?}: {}x{} with {} bytes",
                    t.name,
                    t.width,
                    t.height,
                    t.rgb.len()
                )));
            }
        }
        Ok(())
    }
}
