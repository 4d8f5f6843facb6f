//! Loading maps: one entry point, [`load`], for an OBJ file, a PLY file or a directory (a tiled
//! export such as ContextCapture's `Data/Tile_*/Tile_*.obj`, or a folder with one mesh).
//!
//! # Map frame
//! The world coordinates of the loaded mesh (`origin + position`) are the **map CRS
//! coordinates**: file coordinates plus the `SRSOrigin` of a ContextCapture-style
//! `metadata.xml` when one is found (see [`find_metadata`]), so poses stay in the CRS. Parsing is in
//! f64; each vertex is shifted by the f64 origin *before* it becomes f32. The origin is chosen
//! automatically: zero when the map's bounding box lies within ±1e5 m of zero (positions are the
//! file coordinates), otherwise the bounding-box centre rounded to whole metres (while streaming,
//! the rounded first vertex serves as a provisional origin; the final re-centring is one f64
//! subtraction per vertex).
//!
//! # Bad input
//! - Missing or undecodable texture (or MTL) file: fallback to the material's diffuse colour
//!   (`Kd`, grey when none), its file name pushed to `stats.missing_textures`;
//!   `LoadOptions::strict_textures` makes it an error naming the file.
//! - Malformed OBJ/PLY: `Error::Parse` with file and line (binary PLY: line 0, the message names
//!   the byte offset and the element index). NaN/inf vertices and out-of-range indices likewise.
//! - Degenerate triangles (repeated indices or zero area) are skipped and counted in
//!   `stats.degenerate_triangles_skipped`. A mesh with no triangle left is an error.
//! - `max_triangles`, `max_vertices`, `max_texture_bytes` → `Error::ResourceLimit`, checked from
//!   PLY headers and image headers before allocating.
//! - A memory budget (`max_memory_bytes`; default three quarters of the machine's available
//!   memory): the map's estimated footprint (geometry, textures and the BVH to come) is checked
//!   from the PLY header and the texture headers up front, and every 64 Ki triangles while an OBJ
//!   streams, so a map too big for the machine fails fast with `Error::ResourceLimit` instead of
//!   an out-of-memory kill.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::{Georef, Material, Mesh, TextureImage};
use crate::{Error, Result};

/// Estimated bytes per triangle of a loaded, renderable map: vertex, index, material and texcoord
/// arrays plus Embree's BVH (measured about 100 B/triangle on a 1M-triangle scene).
pub const EST_BYTES_PER_TRIANGLE: usize = 110;

/// The memory budget `opts` gives: the explicit one, or three quarters of `MemAvailable`.
fn memory_budget(opts: &LoadOptions) -> usize {
    if opts.max_memory_bytes > 0 {
        return opts.max_memory_bytes;
    }
    let avail = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<usize>().ok())
    });
    match avail {
        Some(kb) => kb.saturating_mul(1024) / 4 * 3,
        None => usize::MAX,
    }
}

/// Options of [`load`].
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// A missing or undecodable texture / MTL file is an error instead of a fallback colour.
    pub strict_textures: bool,
    /// Most triangles (after fan triangulation) the map may have.
    pub max_triangles: usize,
    /// Most vertices the map may have.
    pub max_vertices: usize,
    /// Most decoded texture bytes (RGB8) the map may have.
    pub max_texture_bytes: usize,
    /// Memory budget for the loaded map in bytes, BVH included (estimated at
    /// [`EST_BYTES_PER_TRIANGLE`] per triangle plus decoded textures); 0: three quarters of the
    /// available memory (`MemAvailable` of `/proc/meminfo`; no budget where that is unknown).
    pub max_memory_bytes: usize,
    /// Skip texture decoding (materials keep their diffuse colour; no missing-file check).
    pub skip_textures: bool,
    /// An explicit `metadata.xml`; `None` searches beside the mesh (see [`find_metadata`]).
    pub metadata_xml: Option<PathBuf>,
    /// Textures whose longer side exceeds this many pixels are halved (2×2 box filter) at decode
    /// until it fits: each halving a quarter of the texture memory, for machines a city model's
    /// 8k atlases do not fit; close surfaces render blurrier. 0 (default): full resolution.
    /// The byte cap and the memory budget count the reduced size (while loading, each decoding
    /// thread holds one full-size image besides).
    pub max_texture_side_px: u32,
    /// Which levels of a level-of-detail tile folder load (see `crate::mesh::tiles`); default
    /// the finest. A single mesh file always loads whole.
    pub lod: super::tiles::LodSelection,
    /// Load only the part of the map around a point (see `crate::mesh::region`); `None`
    /// (default): the whole map.
    pub region: Option<super::Region>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            strict_textures: false,
            max_triangles: 500_000_000,
            max_vertices: 500_000_000,
            max_texture_bytes: 16 << 30,
            max_memory_bytes: 0,
            skip_textures: false,
            metadata_xml: None,
            lod: super::tiles::LodSelection::Finest,
            max_texture_side_px: 0,
            region: None,
        }
    }
}

impl LoadOptions {
    /// Caps must be positive and fit in u32 indices.
    pub fn validate(&self) -> Result<()> {
        if self.max_triangles == 0 || self.max_vertices == 0 {
            return Err(Error::invalid(
                "max_triangles and max_vertices must be positive",
            ));
        }
        if self.max_vertices > u32::MAX as usize || self.max_triangles > u32::MAX as usize {
            return Err(Error::invalid(
                "max_triangles / max_vertices must fit in u32",
            ));
        }
        if let Some(r) = &self.region {
            r.validate()?;
        }
        if self.lod == super::tiles::LodSelection::UpToLevel(0) {
            return Err(Error::invalid("lod UpToLevel(0): levels start at 1"));
        }
        Ok(())
    }
}

/// Loads a map from an `.obj`, `.ply`, `.glb` or `.gltf` file, a 3D Tiles `tileset.json` (or a
/// directory holding one; see `tileset`), or a directory of tiles (all `*.obj` found
/// recursively, else all `*.ply`, else all `*.glb` / `*.gltf`, one level of a level-of-detail
/// export as `opts.lod` selects, loaded as one mesh in sorted path order).
pub fn load(path: &Path, opts: &LoadOptions) -> Result<Mesh> {
    opts.validate()?;
    let meta = fs_meta(path)?;
    if let Some(ts) = super::tileset::tileset_file(path) {
        // An Earth-centred tileset carries its own georeference (a local ENU frame).
        let frame = super::tileset::frame(&ts)?;
        let georef = match frame.georef {
            Some(g) => Some(g),
            None => metadata_georef(path, opts)?,
        };
        let mut b = Builder::with_region(opts, georef)?;
        let disc = b.region;
        super::tileset::load_tileset(&ts, &frame.to_map, opts.lod, disc.as_ref(), &mut b)?;
        return b.finish(path);
    }
    let tiles = if meta.is_dir() {
        super::tiles::find_tiles(path, opts.lod)?
    } else {
        super::tiles::TileList { files: vec![path.to_path_buf()], lod_files_skipped: 0 }
    };
    let files = tiles.files;
    let mut b = Builder::with_region(opts, metadata_georef(path, opts)?)?;
    for f in &files {
        let ext = f
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "obj" => super::obj::load_obj(f, &mut b)?,
            "ply" => super::ply::load_ply(f, &mut b)?,
            "glb" | "gltf" => super::gltf::load_gltf(f, &mut b)?,
            _ => {
                return Err(Error::Unsupported(format!(
                    "{}: not an .obj, .ply, .glb or .gltf mesh",
                    f.display()
                )))
            }
        }
        b.mesh.stats.files += 1;
    }
    b.mesh.stats.lod_files_skipped = tiles.lod_files_skipped;
    b.finish(path)
}

/// The georeference of `opts.metadata_xml`, else of the `metadata.xml` found beside `path`.
fn metadata_georef(path: &Path, opts: &LoadOptions) -> Result<Option<Georef>> {
    match opts.metadata_xml.clone().or_else(|| find_metadata(path)) {
        Some(p) => super::metadata::read_metadata_xml(&p).map(Some),
        None => Ok(None),
    }
}

fn fs_meta(path: &Path) -> Result<std::fs::Metadata> {
    std::fs::metadata(path).map_err(|e| Error::io(path, e))
}

/// The `metadata.xml` that georeferences the map at `path`, if any: for a file, the one in its
/// directory, or for a ContextCapture tile `X/Data/Tile_*/Tile_*.obj` the one in `X`; for a
/// directory, the one in it, or for a directory named `Data` the one in its parent.
pub fn find_metadata(path: &Path) -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    if path.is_dir() {
        dirs.push(path.to_path_buf());
        if path.file_name().is_some_and(|n| n == "Data") {
            dirs.extend(path.parent().map(Path::to_path_buf));
        }
    } else if let Some(d) = path.parent() {
        dirs.push(d.to_path_buf());
        let tile = d
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("Tile"));
        if let Some(data) = d
            .parent()
            .filter(|p| tile && p.file_name().is_some_and(|n| n == "Data"))
        {
            dirs.extend(data.parent().map(Path::to_path_buf));
        }
    }
    dirs.into_iter()
        .map(|d| d.join("metadata.xml"))
        .find(|p| p.is_file())
}

/// Streams files into one [`Mesh`]: shifts vertices by the f64 origin, enforces caps, collects
/// textures (decoded at the end) and materials.
pub(crate) struct Builder<'a> {
    pub mesh: Mesh,
    pub opts: &'a LoadOptions,
    /// Added to file coordinates to get CRS coordinates.
    srs_origin: Vector3<f64>,
    /// Provisional origin, fixed at the first vertex.
    origin: Option<Vector3<f64>>,
    /// Texture files by path → index into `tex_sources`.
    tex_index: HashMap<PathBuf, usize>,
    tex_sources: Vec<TexSource>,
    /// In-memory images by a hash of their bytes → indices into `tex_sources` (the same image
    /// in many glTF documents, e.g. one instanced model per i3dm tile, is kept and decoded once).
    tex_by_hash: HashMap<u64, Vec<usize>>,
    /// Shared materials by (diffuse, texture) (see [`Self::shared_material`]).
    shared_materials: HashMap<([u8; 3], Option<usize>), u16>,
    /// Index of the shared (0, 0) texcoord given to untextured faces of a textured mesh.
    dummy_uv: Option<u32>,
    default_material: Option<u16>,
    /// Memory budget in bytes (see [`LoadOptions::max_memory_bytes`]).
    budget: usize,
    /// The part of the map to keep (`LoadOptions::region`, resolved).
    pub region: Option<super::region::Disc>,
}

impl<'a> Builder<'a> {
    pub fn new(opts: &'a LoadOptions, georef: Option<Georef>) -> Self {
        let srs_origin = georef
            .as_ref()
            .map(|g| Vector3::from(g.srs_origin))
            .unwrap_or_else(Vector3::zeros);
        let mesh = Mesh {
            georef,
            ..Mesh::default()
        };
        Builder {
            mesh,
            opts,
            srs_origin,
            origin: None,
            tex_index: HashMap::new(),
            tex_sources: Vec::new(),
            tex_by_hash: HashMap::new(),
            shared_materials: HashMap::new(),
            dummy_uv: None,
            default_material: None,
            budget: memory_budget(opts),
            region: None,
        }
    }

    /// A builder keeping `opts.region`, resolved through `georef`.
    pub fn with_region(opts: &'a LoadOptions, georef: Option<Georef>) -> Result<Self> {
        let region = opts.region.map(|r| r.resolve(georef.as_ref())).transpose()?;
        Ok(Builder { region, ..Builder::new(opts, georef) })
    }

    /// Fails when `tris` triangles and `texture_bytes` of textures would exceed the budget.
    pub fn check_memory(&self, tris: usize, texture_bytes: usize) -> Result<()> {
        let need = tris.saturating_mul(EST_BYTES_PER_TRIANGLE).saturating_add(texture_bytes);
        if need > self.budget {
            return Err(Error::ResourceLimit(format!(
                "the map needs about {:.2} GB ({tris} triangles, {:.2} GB of textures), over the memory budget of {:.2} GB (LoadOptions::max_memory_bytes)",
                need as f64 / 1e9,
                texture_bytes as f64 / 1e9,
                self.budget as f64 / 1e9
            )));
        }
        Ok(())
    }

    /// Appends a vertex given in file coordinates; `where_` names the place for errors.
    #[inline]
    pub fn push_vertex(
        &mut self,
        x: f64,
        y: f64,
        z: f64,
        where_: impl FnOnce() -> Error,
    ) -> Result<()> {
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return Err(where_());
        }
        if self.mesh.positions.len() >= self.opts.max_vertices {
            return Err(Error::ResourceLimit(format!(
                "more than max_vertices = {} vertices",
                self.opts.max_vertices
            )));
        }
        let w = Vector3::new(x, y, z) + self.srs_origin;
        let o = *self.origin.get_or_insert_with(|| {
            if w.amax() >= 1e5 {
                w.map(f64::round)
            } else {
                Vector3::zeros()
            }
        });
        self.mesh
            .positions
            .push([(w.x - o.x) as f32, (w.y - o.y) as f32, (w.z - o.z) as f32]);
        if !self.mesh.colors.is_empty() {
            self.mesh.colors.push([255; 3]);
        }
        Ok(())
    }

    /// Sets the colour of the last vertex (backfilling white for earlier uncoloured ones).
    #[inline]
    pub fn set_last_color(&mut self, c: [u8; 3]) {
        let n = self.mesh.positions.len();
        if self.mesh.colors.len() < n {
            self.mesh.colors.resize(n, [255; 3]);
        }
        self.mesh.colors[n - 1] = c;
    }

    #[inline]
    pub fn push_texcoord(&mut self, u: f32, v: f32) {
        self.mesh.texcoords.push([u, v]);
    }

    /// Caps the triangle count; `extra` more triangles are about to be added.
    pub fn check_triangles(&self, extra: usize) -> Result<()> {
        let n = self.mesh.triangles.len().saturating_add(extra);
        if n > self.opts.max_triangles {
            return Err(Error::ResourceLimit(format!(
                "more than max_triangles = {} triangles",
                self.opts.max_triangles
            )));
        }
        self.check_memory(n, 0)
    }

    /// Appends a triangle (global vertex / texcoord indices, already range-checked).
    #[inline]
    pub fn push_triangle(
        &mut self,
        v: [u32; 3],
        uv: Option<[u32; 3]>,
        material: u16,
    ) -> Result<()> {
        let n = self.mesh.triangles.len();
        if n >= self.opts.max_triangles {
            return Err(Error::ResourceLimit(format!(
                "more than max_triangles = {} triangles",
                self.opts.max_triangles
            )));
        }
        // Streaming formats (OBJ) learn their size as they go: check the budget now and then.
        if n % 65536 == 65535 {
            self.check_memory(n + 1, 0)?;
        }
        match uv {
            Some(t) => {
                if self.mesh.tri_texcoords.len() < self.mesh.triangles.len() {
                    let d = self.dummy_uv();
                    self.mesh
                        .tri_texcoords
                        .resize(self.mesh.triangles.len(), [d; 3]);
                }
                self.mesh.tri_texcoords.push(t);
            }
            None => {
                if !self.mesh.tri_texcoords.is_empty() {
                    let d = self.dummy_uv();
                    self.mesh.tri_texcoords.push([d; 3]);
                }
            }
        }
        self.mesh.triangles.push(v);
        self.mesh.tri_material.push(material);
        Ok(())
    }

    /// The shared (0, 0) texcoord of untextured faces in a textured mesh (created on demand).
    pub fn dummy_uv(&mut self) -> u32 {
        if let Some(d) = self.dummy_uv {
            return d;
        }
        let d = self.mesh.texcoords.len() as u32;
        self.mesh.texcoords.push([0.0, 0.0]);
        self.dummy_uv = Some(d);
        d
    }

    /// Adds a material; its texture (if any) is checked for existence now and decoded at the end.
    /// A missing texture falls back to the diffuse colour (or errors when strict).
    pub fn add_material(
        &mut self,
        name: String,
        diffuse: [u8; 3],
        texture: Option<PathBuf>,
    ) -> Result<u16> {
        let tex = match texture {
            Some(p) => self.texture_file(p)?,
            None => None,
        };
        self.add_material_with(name, diffuse, tex)
    }

    /// The texture index of image file `p` (each path once), `None` when textures are skipped
    /// or the file is missing (recorded, or an error when strict).
    pub fn texture_file(&mut self, p: PathBuf) -> Result<Option<usize>> {
        if self.opts.skip_textures {
            return Ok(None);
        }
        if !p.is_file() {
            self.missing(&p, "texture file not found")?;
            return Ok(None);
        }
        let n = self.tex_sources.len();
        let i = *self.tex_index.entry(p.clone()).or_insert(n);
        if i == n {
            self.tex_sources.push(TexSource::File(p));
        }
        Ok(Some(i))
    }

    /// The texture index of an encoded image held in memory (a glTF buffer or data URI), named
    /// `name` in messages; `None` when textures are skipped. Byte-identical images share one index.
    pub fn texture_bytes(&mut self, name: String, bytes: Vec<u8>) -> Option<usize> {
        use std::hash::{Hash, Hasher};
        if self.opts.skip_textures {
            return None;
        }
        let mut h = std::collections::hash_map::DefaultHasher::new();
        bytes.hash(&mut h);
        let key = h.finish();
        let sources = &self.tex_sources;
        let same = |&i: &usize| matches!(&sources[i], TexSource::Bytes { bytes: b, .. } if *b == bytes);
        if let Some(&i) = self.tex_by_hash.get(&key).and_then(|c| c.iter().find(|i| same(i))) {
            return Some(i);
        }
        self.tex_sources.push(TexSource::Bytes { name, bytes });
        let i = self.tex_sources.len() - 1;
        self.tex_by_hash.entry(key).or_default().push(i);
        Some(i)
    }

    /// A material of `diffuse` and texture `tex`, shared with any added before through this
    /// call with the same two (glTF documents of one tileset repeat theirs: one per tile or
    /// instanced model, where the map needs one; the name is the first one's).
    pub fn shared_material(&mut self, name: String, diffuse: [u8; 3], tex: Option<usize>) -> Result<u16> {
        if let Some(&id) = self.shared_materials.get(&(diffuse, tex)) {
            return Ok(id);
        }
        let id = self.add_material_with(name, diffuse, tex)?;
        self.shared_materials.insert((diffuse, tex), id);
        Ok(id)
    }

    /// Adds a material with a texture index from [`Self::texture_file`] / [`Self::texture_bytes`].
    pub fn add_material_with(&mut self, name: String, diffuse: [u8; 3], tex: Option<usize>) -> Result<u16> {
        if self.mesh.materials.len() >= u16::MAX as usize {
            return Err(Error::ResourceLimit(format!(
                "more than {} materials",
                u16::MAX
            )));
        }
        self.mesh.materials.push(Material {
            name,
            diffuse,
            texture: tex,
        });
        Ok((self.mesh.materials.len() - 1) as u16)
    }

    /// The material faces get when none is selected.
    pub fn default_material(&mut self) -> Result<u16> {
        if let Some(m) = self.default_material {
            return Ok(m);
        }
        let m = self.add_material("default".into(), Material::default().diffuse, None)?;
        self.default_material = Some(m);
        Ok(m)
    }

    /// Records a missing auxiliary file (texture or MTL), or fails when strict.
    pub fn missing(&mut self, p: &Path, why: &str) -> Result<()> {
        if self.opts.strict_textures {
            return Err(Error::Image(format!("{}: {why}", p.display())));
        }
        self.mesh
            .stats
            .missing_textures
            .push(p.display().to_string());
        Ok(())
    }

    /// Decodes the textures, re-centres the origin, drops degenerate triangles, checks emptiness.
    pub fn finish(mut self, path: &Path) -> Result<Mesh> {
        if let Some(d) = self.region {
            let o = self.origin.unwrap_or_else(Vector3::zeros);
            let dropped = super::region::crop(&mut self.mesh, &o, &d);
            self.mesh.stats.region_triangles_dropped += dropped;
            if self.mesh.triangles.is_empty() {
                return Err(Error::invalid(format!(
                    "{}: no triangle of the map lies within the region ({dropped} outside it)",
                    path.display()
                )));
            }
        }
        self.decode_textures()?;
        self.recentre();
        drop_degenerate(&mut self.mesh);
        let m = &mut self.mesh;
        if m.triangles.is_empty() {
            return Err(Error::parse(
                path,
                0,
                format!(
                    "mesh has no triangles ({} vertices, {} degenerate triangles skipped)",
                    m.positions.len(),
                    m.stats.degenerate_triangles_skipped
                ),
            ));
        }
        if m.materials.is_empty() {
            m.materials.push(Material::default());
        }
        if m.materials.len() == 1 {
            m.tri_material = Vec::new();
        }
        m.positions.shrink_to_fit();
        m.triangles.shrink_to_fit();
        m.texcoords.shrink_to_fit();
        m.tri_texcoords.shrink_to_fit();
        m.colors.shrink_to_fit();
        m.tri_material.shrink_to_fit();
        m.validate()?;
        Ok(self.mesh)
    }

    /// Re-centres on the rounded bounding-box centre when the map is far from zero.
    fn recentre(&mut self) {
        let o = self.origin.unwrap_or_else(Vector3::zeros);
        let Some((lo, hi)) = bounds_f64(&self.mesh.positions) else {
            return;
        };
        let centre_world = o + (lo + hi) * 0.5;
        let far = (o + lo).amax() >= 1e5 || (o + hi).amax() >= 1e5;
        let target = if far {
            centre_world.map(f64::round)
        } else {
            Vector3::zeros()
        };
        let d = target - o;
        if d != Vector3::zeros() {
            for p in &mut self.mesh.positions {
                *p = [
                    (p[0] as f64 - d.x) as f32,
                    (p[1] as f64 - d.y) as f32,
                    (p[2] as f64 - d.z) as f32,
                ];
            }
        }
        self.mesh.origin = target;
    }

    fn decode_textures(&mut self) -> Result<()> {
        let mut paths = std::mem::take(&mut self.tex_sources);
        if paths.is_empty() {
            return Ok(());
        }
        // With a region, the textures only cropped-away triangles use are not decoded.
        let mut used = vec![self.region.is_none(); paths.len()];
        if self.region.is_some() {
            let mut mat_used = vec![false; self.mesh.materials.len()];
            for &m in &self.mesh.tri_material {
                mat_used[m as usize] = true;
            }
            for (m, _) in self.mesh.materials.iter().zip(&mat_used).filter(|(_, &u)| u) {
                if let Some(t) = m.texture {
                    used[t] = true;
                }
            }
            for (p, &u) in paths.iter_mut().zip(&used) {
                if !u {
                    *p = TexSource::Bytes { name: String::new(), bytes: Vec::new() };
                }
            }
        }
        // Header pass: the byte cap is checked before any pixel is decoded.
        let mut total: usize = 0;
        for (p, _) in paths.iter().zip(&used).filter(|(_, &u)| u) {
            if let Some((w0, h0)) = p.dimensions() {
                let (w, h) = halved_to(w0, h0, self.opts.max_texture_side_px);
                total = total.saturating_add(w as usize * h as usize * 3);
                if total > self.opts.max_texture_bytes {
                    return Err(Error::ResourceLimit(format!(
                        "textures exceed max_texture_bytes = {} at {} ({w}x{h})",
                        self.opts.max_texture_bytes,
                        p.name()
                    )));
                }
            }
        }
        self.check_memory(self.mesh.triangles.len(), total)?;
        let decoded = decode_parallel(&paths, &used, self.opts.max_texture_side_px);
        // Undecodable textures fall back like missing ones; indices are remapped.
        let mut remap = vec![None; paths.len()];
        for (i, (p, r)) in paths.iter().zip(decoded).enumerate() {
            match r {
                _ if !used[i] => {}
                Ok(t) => {
                    remap[i] = Some(self.mesh.textures.len());
                    self.mesh.textures.push(t);
                }
                Err(e) => self.missing(Path::new(&p.name()), &format!("cannot decode texture: {e}"))?,
            }
        }
        for m in &mut self.mesh.materials {
            m.texture = m.texture.and_then(|t| remap[t]);
        }
        Ok(())
    }
}

/// Decodes images to RGB8 on up to the available cores (texture decoding dominates the load time
/// of large textured maps).
fn decode_parallel(paths: &[TexSource], used: &[bool], max_side: u32) -> Vec<std::result::Result<TextureImage, String>> {
    let n = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(paths.len())
        .max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut out: Vec<Option<std::result::Result<TextureImage, String>>> =
        (0..paths.len()).map(|_| None).collect();
    let results = std::sync::Mutex::new(&mut out);
    std::thread::scope(|s| {
        for _ in 0..n {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= paths.len() {
                    break;
                }
                let r = if used[i] { decode_one(&paths[i], max_side) } else { Err(String::new()) };
                if let Ok(mut g) = results.lock() {
                    g[i] = Some(r);
                }
            });
        }
    });
    drop(results);
    out.into_iter()
        .map(|r| r.unwrap_or_else(|| Err("decoder thread failed".into())))
        .collect()
}

/// Where a texture's encoded image is: a file, or bytes from inside the mesh file.
enum TexSource {
    File(PathBuf),
    Bytes { name: String, bytes: Vec<u8> },
}

impl TexSource {
    /// The name messages give it (the path, or the mesh file's image name).
    fn name(&self) -> String {
        match self {
            TexSource::File(p) => p.display().to_string(),
            TexSource::Bytes { name, .. } => name.clone(),
        }
    }

    /// Width and height from the image header; `None` when unreadable.
    fn dimensions(&self) -> Option<(u32, u32)> {
        match self {
            TexSource::File(p) => image::ImageReader::open(p).ok()?.with_guessed_format().ok()?.into_dimensions().ok(),
            TexSource::Bytes { bytes, .. } => {
                image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().ok()?.into_dimensions().ok()
            }
        }
    }
}

fn decode_one(src: &TexSource, max_side: u32) -> std::result::Result<TextureImage, String> {
    let e = |e: std::io::Error| e.to_string();
    let img = match src {
        TexSource::File(p) => decode_reader(image::ImageReader::open(p).map_err(e)?.with_guessed_format().map_err(e)?),
        TexSource::Bytes { bytes, .. } => {
            decode_reader(image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(e)?)
        }
    }?;
    let rgb = img.into_rgb8();
    let (width, height) = rgb.dimensions();
    let name = match src {
        TexSource::File(p) => p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        TexSource::Bytes { name, .. } => name.clone(),
    };
    let mut t = TextureImage {
        name,
        width,
        height,
        rgb: rgb.into_raw(),
    };
    let (w, _) = halved_to(width, height, max_side);
    while t.width > w {
        t = halve(&t);
    }
    Ok(t)
}

fn decode_reader<R: std::io::BufRead + std::io::Seek>(
    mut r: image::ImageReader<R>,
) -> std::result::Result<image::DynamicImage, String> {
    // The byte cap was checked from the header; image's default 512 MiB limit would reject
    // legitimate 16k photogrammetry atlases.
    r.no_limits();
    r.decode().map_err(|e| e.to_string())
}

/// `(w, h)` after the halvings [`decode_one`] makes for `max_side` (0: none).
fn halved_to(mut w: u32, mut h: u32, max_side: u32) -> (u32, u32) {
    while max_side > 0 && w.max(h) > max_side {
        (w, h) = (w.div_ceil(2), h.div_ceil(2));
    }
    (w, h)
}

/// Half the size (rounded up), each pixel the mean of its 2×2 source block (an odd last row or
/// column averages the pixels it has).
fn halve(t: &TextureImage) -> TextureImage {
    let (w, h) = (t.width as usize, t.height as usize);
    let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
    let mut rgb = vec![0u8; nw * nh * 3];
    for y in 0..nh {
        let rows = [2 * y, (2 * y + 1).min(h - 1)];
        for x in 0..nw {
            let cols = [2 * x, (2 * x + 1).min(w - 1)];
            for c in 0..3 {
                let mut sum = 0u32;
                for r in rows {
                    for k in cols {
                        sum += u32::from(t.rgb[(r * w + k) * 3 + c]);
                    }
                }
                // Duplicated taps at an odd edge keep the weights equal; +2 rounds to nearest.
                rgb[(y * nw + x) * 3 + c] = ((sum + 2) / 4) as u8;
            }
        }
    }
    TextureImage { name: t.name.clone(), width: nw as u32, height: nh as u32, rgb }
}

fn bounds_f64(ps: &[[f32; 3]]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let first = ps.first()?;
    let (mut lo, mut hi) = (*first, *first);
    for p in ps {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let f = |a: [f32; 3]| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
    Some((f(lo), f(hi)))
}

/// Removes triangles with repeated indices or zero area (in place, keeping order) and counts them.
fn drop_degenerate(m: &mut Mesh) {
    let n = m.triangles.len();
    let has_uv = m.tri_texcoords.len() == n && n > 0;
    let has_mat = m.tri_material.len() == n && n > 0;
    let mut k = 0;
    for i in 0..n {
        let t = m.triangles[i];
        if is_degenerate(&m.positions, t) {
            continue;
        }
        m.triangles[k] = t;
        if has_uv {
            m.tri_texcoords[k] = m.tri_texcoords[i];
        }
        if has_mat {
            m.tri_material[k] = m.tri_material[i];
        }
        k += 1;
    }
    m.stats.degenerate_triangles_skipped += n - k;
    m.triangles.truncate(k);
    if has_uv {
        m.tri_texcoords.truncate(k);
    }
    if has_mat {
        m.tri_material.truncate(k);
    }
}

#[inline]
fn is_degenerate(ps: &[[f32; 3]], t: [u32; 3]) -> bool {
    if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
        return true;
    }
    let p = |i: u32| {
        let a = ps[i as usize];
        [a[0] as f64, a[1] as f64, a[2] as f64]
    };
    let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let cr = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let area2 = cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2];
    // Zero area up to f32 rounding of the vertices: |u×v| ≤ 1e-12·max(|u|², |v|²).
    let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).max(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    area2 <= 1e-24 * s * s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_texture_is_halved_by_2x2_means_until_it_fits() {
        // 3×2, one channel varying: an odd last column averages its own pixel twice.
        let px = |v: u8| [v, 255 - v, 7];
        let src: Vec<u8> = [0u8, 10, 20, 30, 40, 51].iter().flat_map(|&v| px(v)).collect();
        let t = TextureImage { name: "t".into(), width: 3, height: 2, rgb: src };
        let h = halve(&t);
        assert_eq!((h.width, h.height), (2, 1));
        // (0 + 10 + 30 + 40) / 4 = 20; (20 + 20 + 51 + 51) / 4 = 35.5 → 36 and
        // (235 + 235 + 204 + 204) / 4 = 219.5 → 220 (rounded).
        assert_eq!(h.rgb, [px(20), [36, 220, 7]].concat(), "{:?}", h.rgb);
        assert_eq!(halved_to(8192, 4096, 2048), (2048, 1024));
        assert_eq!(halved_to(5000, 3, 1000), (625, 1));
        assert_eq!(halved_to(8192, 8192, 0), (8192, 8192), "0: no cap");
        assert_eq!(halved_to(1000, 999, 1000), (1000, 999), "within the cap");
    }
}
