//! Triangle meshes as loaded from photogrammetry exports (OBJ + MTL + textures, tiled OBJ
//! folders, PLY) and their georeference.
//!
//! Vertices are f32 *relative to an f64 map origin* (`Mesh::origin`), so georeferenced
//! coordinates (~10⁶ m) keep millimetre precision. World point = `origin + position`.

use nalgebra::Vector3;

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
        Material { name: String::new(), diffuse: [160, 160, 160], texture: None }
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
