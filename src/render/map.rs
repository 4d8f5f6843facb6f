//! A map: the mesh, its Embree scene (built once) and mip-mapped textures.

use super::raster::{self, RayTable};
use super::texture::MipChain;
use super::{Hit, RenderRequest, Rendered};
use crate::camera::Camera;
use crate::embree::{self, SceneOptions};
use crate::error::{Error, Result};
use crate::mesh::{LoadOptions, Mesh};
use crate::pose::Pose;
use nalgebra::Vector3;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Which Embree packet width to trace with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PacketWidth {
    /// 16 when the CPU traces 16-wide packets natively (AVX-512), else 8.
    #[default]
    Auto,
    W8,
    W16,
}

/// Options of [`Map::from_mesh`] / [`Map::load`].
#[derive(Clone, Debug)]
pub struct MapOptions {
    /// How the mesh is loaded (see `crate::mesh::load`).
    pub load: LoadOptions,
    /// BVH build quality and flags.
    pub scene: SceneOptions,
    /// Packet width for primary rays.
    pub packet: PacketWidth,
    /// Largest render (pixels) accepted, to refuse absurd sizes with an error instead of an abort.
    pub max_render_pixels: usize,
    /// Primary rays from a camera inside a closed solid of the mesh (a tree crown modelled as a
    /// blob down to the ground, a closed building block) pass out through its walls instead of
    /// stopping on their inside; rays from outside a solid and open surfaces are unaffected
    /// (see `crate::mesh::solids`). Default true.
    pub exit_solids: bool,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions {
            load: LoadOptions::default(),
            scene: SceneOptions::default(),
            packet: PacketWidth::Auto,
            max_render_pixels: 64 << 20,
            exit_solids: true,
        }
    }
}

impl MapOptions {
    /// Checks the limits and the load options.
    pub fn validate(&self) -> Result<()> {
        self.load.validate()?;
        if self.max_render_pixels == 0 {
            return Err(Error::invalid("max_render_pixels must be positive"));
        }
        Ok(())
    }
}

/// Figures of a built map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapStats {
    pub triangles: usize,
    /// Zero-area triangles (kept in the buffers; Embree never reports a hit on them).
    pub degenerate_triangles: usize,
    pub bvh_build_ms: f64,
    /// Bytes Embree allocated for the BVH.
    pub bvh_bytes: i64,
    /// Mesh geometry + BVH + per-triangle render data, excluding texture pixels.
    pub geometry_bytes: i64,
    /// Texture pixels as loaded plus their mip levels.
    pub texture_bytes: usize,
    /// Packet width used for primary rays (8 or 16).
    pub packet_width: usize,
    /// Triangles on the surface of closed, consistently wound solids (0 with
    /// `MapOptions::exit_solids` off).
    pub solid_triangles: usize,
}

impl MapStats {
    /// `geometry_bytes / triangles`.
    pub fn bytes_per_triangle(&self) -> f64 {
        self.geometry_bytes as f64 / self.triangles.max(1) as f64
    }
}

/// The mesh as Embree's shared buffer owner.
pub(crate) struct MeshShare(pub(crate) Mesh);

// SAFETY: the mesh is never mutated after being wrapped (it is only reachable through `&`), and
// `Map::from_mesh` reserves and writes one padding vertex after the last one, which Embree's
// 16-byte vertex loads may touch.
unsafe impl embree::SharedTriangles for MeshShare {
    fn vertices(&self) -> &[[f32; 3]] {
        &self.0.positions
    }
    fn indices(&self) -> &[[u32; 3]] {
        &self.0.triangles
    }
}

/// A renderable map. `Send + Sync`: render from many threads at once.
pub struct Map {
    pub(crate) scene: embree::Scene,
    pub(crate) share: Arc<MeshShare>,
    /// Per mesh texture: its levels, level 0 included (the mesh keeps only the image's size).
    pub(crate) mips: Vec<MipChain>,
    pub(crate) packet: usize,
    rays: Mutex<Vec<Arc<RayTable>>>,
    /// Per triangle, the side from which a primary ray passes it (`mesh::solids`); empty
    /// when the map has no closed solid or `exit_solids` is off.
    pub(crate) solid_pass: Vec<i8>,
    max_pixels: usize,
    stats: MapStats,
}

/// Ray tables kept per map (a localizer renders a few camera sizes over and over).
const RAY_CACHE: usize = 6;

impl Map {
    /// Loads a mesh with `crate::mesh::load(path, &opts.load)` and builds the map.
    pub fn load(path: &Path, opts: &MapOptions) -> Result<Map> {
        opts.validate()?;
        let mesh = crate::mesh::load(path, &opts.load)?;
        Map::from_mesh(mesh, opts)
    }

    /// Builds the BVH (once) and the mip levels. Errors on an empty mesh, non-finite vertices,
    /// out-of-range indices or a mesh whose triangles are all degenerate.
    pub fn from_mesh(mut mesh: Mesh, opts: &MapOptions) -> Result<Map> {
        opts.validate()?;
        mesh.validate()?;
        if mesh.triangles.is_empty() || mesh.positions.is_empty() {
            return Err(Error::invalid("empty mesh: no triangles"));
        }
        let degenerate = count_degenerate(&mesh);
        if degenerate == mesh.triangles.len() {
            return Err(Error::Degenerate(format!("all {degenerate} triangles are degenerate")));
        }
        // Embree reads vertices with 16-byte loads: keep 4 readable bytes after the last one.
        mesh.positions.reserve_exact(1);
        if let Some(slot) = mesh.positions.spare_capacity_mut().first_mut() {
            slot.write([0.0; 3]);
        }
        let mut solid_pass = if opts.exit_solids { crate::mesh::solids::closed_solid_sides(&mesh) } else { Vec::new() };
        let solid_triangles = solid_pass.iter().filter(|&&s| s != 0).count();
        if solid_triangles == 0 {
            solid_pass = Vec::new();
        }
        let mips: Vec<MipChain> = mesh.textures.iter().map(MipChain::build).collect();
        // The chains hold level 0 packed for sampling: the RGB copy would only double the memory.
        for t in &mut mesh.textures {
            t.rgb = Vec::new();
        }
        let share = Arc::new(MeshShare(mesh));
        let device = embree::Device::new()?;
        let info = device.info();
        let t0 = Instant::now();
        let scene = embree::Scene::new(&device, share.clone(), &opts.scene)?;
        let bvh_build_ms = t0.elapsed().as_secs_f64() * 1e3;
        let packet = match opts.packet {
            PacketWidth::W8 => 8,
            PacketWidth::W16 => 16,
            PacketWidth::Auto => {
                if info.native_ray16 {
                    16
                } else {
                    8
                }
            }
        };
        let mesh = &share.0;
        let texture_bytes = mesh.texture_bytes() + mips.iter().map(|m| m.bytes()).sum::<usize>();
        // The renderer's only per-triangle data of its own is the solids' byte: the mip level
        // comes from the hit's geometric normal (twice the triangle's area) and the triangle's UVs.
        let geometry_bytes = mesh.geometry_heap_bytes() as i64 + scene.bvh_bytes() + solid_pass.capacity() as i64;
        let stats = MapStats {
            triangles: mesh.triangles.len(),
            degenerate_triangles: degenerate,
            bvh_build_ms,
            bvh_bytes: scene.bvh_bytes(),
            geometry_bytes,
            texture_bytes,
            packet_width: packet,
            solid_triangles,
        };
        Ok(Map {
            scene,
            share,
            mips,
            packet,
            rays: Mutex::new(Vec::new()),
            solid_pass,
            max_pixels: opts.max_render_pixels,
            stats,
        })
    }

    /// The mesh. Its textures keep their names and sizes, but their pixels (`rgb`) have moved
    /// into the map's mip chains and are empty here.
    pub fn mesh(&self) -> &Mesh {
        &self.share.0
    }

    /// Build figures.
    pub fn stats(&self) -> &MapStats {
        &self.stats
    }

    /// World-coordinate bounds (min, max).
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        // from_mesh refuses empty meshes, so the bounds exist.
        self.mesh().bounds().unwrap_or((Vector3::zeros(), Vector3::zeros()))
    }

    /// Renders the map at `pose` (world-to-camera) through `camera`.
    pub fn render(&self, camera: &Camera, pose: &Pose, req: &RenderRequest) -> Result<Rendered> {
        req.validate()?;
        let table = self.ray_table(camera, req.scale)?;
        check_pose(pose)?;
        self.check_centre(pose)?;
        raster::render(self, &table, pose, req)
    }

    /// Intersection-only baseline for the benchmark: traces exactly the primary rays `render`
    /// traces (same tiles, packets and threads) and does nothing with the hits. Returns the
    /// number of hits.
    pub fn trace_primary_rays(&self, camera: &Camera, pose: &Pose, scale: f64, threads: usize) -> Result<u64> {
        let table = self.ray_table(camera, scale)?;
        check_pose(pose)?;
        self.check_centre(pose)?;
        Ok(raster::trace_only(self, &table, pose, threads))
    }

    /// A camera centre the f32 ray origins can hold: within 10⁹ m of the map origin (the Earth's
    /// radius is 6.4·10⁶ m; a farther centre is a unit or CRS mistake).
    fn check_centre(&self, pose: &Pose) -> Result<()> {
        let c = pose.center() - self.mesh().origin;
        if c.amax() > 1e9 {
            return Err(Error::invalid(format!(
                "camera centre ({:.3e}, {:.3e}, {:.3e}) is more than 1e9 m from the map origin (wrong CRS or units?)",
                c.x + self.mesh().origin.x,
                c.y + self.mesh().origin.y,
                c.z + self.mesh().origin.z
            )));
        }
        Ok(())
    }

    /// The cached ray table of `camera` scaled by `scale`.
    fn ray_table(&self, camera: &Camera, scale: f64) -> Result<Arc<RayTable>> {
        check_camera(camera)?;
        let cam = if scale == 1.0 { camera.clone() } else { camera.scaled(scale)? };
        let n = cam.width as usize * cam.height as usize;
        if n > self.max_pixels {
            return Err(Error::ResourceLimit(format!(
                "render of {}x{} exceeds {} pixels",
                cam.width, cam.height, self.max_pixels
            )));
        }
        if let Ok(cache) = self.rays.lock() {
            if let Some(t) = cache.iter().find(|t| t.camera == cam) {
                return Ok(t.clone());
            }
        }
        let t = Arc::new(RayTable::new(cam)?);
        if let Ok(mut cache) = self.rays.lock() {
            if cache.len() >= RAY_CACHE {
                cache.remove(0);
            }
            cache.push(t.clone());
        }
        Ok(t)
    }

    /// Height (world Z) of the first surface hit by a vertical ray cast downwards from above
    /// the map at world (x, y); `None` outside the map or over a hole.
    pub fn surface_height(&self, x: f64, y: f64) -> Result<Option<f64>> {
        crate::error::ensure_finite("surface_height x, y", &[x, y])?;
        let (lo, hi) = self.bounds();
        if x < lo.x || x > hi.x || y < lo.y || y > hi.y {
            return Ok(None);
        }
        let top = hi.z + 1.0;
        let o = self.mesh().origin;
        let org = [(x - o.x) as f32, (y - o.y) as f32, (top - o.z) as f32];
        let z0 = org[2] as f64 + o.z;
        Ok(self
            .scene
            .intersect1(org, [0.0, 0.0, -1.0], 0.0, f32::INFINITY)
            .map(|h| z0 - h.t as f64))
    }

    /// Closest hit of a world ray (`dir` need not be unit), passing out of a closed solid the
    /// origin is inside as renders do (`MapOptions::exit_solids`). `None` without a hit or for
    /// non-finite input.
    pub fn raycast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        let n = dir.norm();
        if !(n > 0.0 && n.is_finite()) || !origin.iter().all(|v| v.is_finite()) {
            return None;
        }
        let d = dir / n;
        let rel = origin - self.mesh().origin;
        let org = [rel.x as f32, rel.y as f32, rel.z as f32];
        let df = [d.x as f32, d.y as f32, d.z as f32];
        let mut h = self.scene.intersect1(org, df, 0.0, f32::INFINITY)?;
        // As the renderer does: from inside a closed solid, on through its walls.
        for _ in 0..raster::MAX_SOLID_EXITS {
            let side = self.solid_pass.get(h.prim_id as usize).copied().unwrap_or(0);
            if !embree::leaves_solid(side, h.ng, df) {
                break;
            }
            h = self.scene.intersect1(org, df, embree::past_hit(h.t), f32::INFINITY)?;
        }
        // Re-anchor on the f32 origin actually traced, so the point is exact to f32 hit precision.
        let traced = self.mesh().origin + Vector3::new(org[0] as f64, org[1] as f64, org[2] as f64);
        let t = h.t as f64 + (traced - origin).dot(&d);
        let mut nrm = Vector3::new(h.ng[0] as f64, h.ng[1] as f64, h.ng[2] as f64);
        let nn = nrm.norm();
        if nn > 0.0 {
            nrm /= nn;
        }
        if nrm.dot(&d) > 0.0 {
            nrm = -nrm;
        }
        Some(Hit { t, point: traced + d * h.t as f64, tri: h.prim_id, normal: nrm, u: h.u as f64, v: h.v as f64 })
    }
}

fn check_camera(camera: &Camera) -> Result<()> {
    if camera.width == 0 || camera.height == 0 {
        return Err(Error::invalid(format!("camera size {}x{} must be positive", camera.width, camera.height)));
    }
    if camera.params.len() != camera.model.num_params() {
        return Err(Error::invalid(format!("camera has {} parameters for {}", camera.params.len(), camera.model.name())));
    }
    crate::error::ensure_finite("camera parameters", &camera.params)?;
    let (fx, fy) = camera.focal();
    if !(fx > 0.0 && fy > 0.0) {
        return Err(Error::invalid(format!("focal length must be positive, got {fx}, {fy}")));
    }
    Ok(())
}

fn check_pose(pose: &Pose) -> Result<()> {
    if !pose.is_finite() {
        return Err(Error::invalid(format!("pose is not finite: q {:?} t {:?}", pose.q.coords, pose.t)));
    }
    let n = pose.q.coords.norm();
    if !((n - 1.0).abs() < 1e-6) {
        return Err(Error::invalid(format!("pose quaternion has norm {n}")));
    }
    Ok(())
}

fn count_degenerate(mesh: &Mesh) -> usize {
    let p = |i: u32| {
        let a = mesh.positions[i as usize];
        Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64)
    };
    mesh.triangles
        .iter()
        .filter(|t| {
            t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0]))).norm() == 0.0
        })
        .count()
}
