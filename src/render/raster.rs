//! The tile loop: primary rays from a per-camera ray table, traced in Embree packets (4×4 pixel
//! blocks for 16-wide, 4×2 for 8-wide) over 16×16 tiles handed out by an atomic counter to
//! `threads` scoped workers, then shaded per hit.

use super::map::Map;
use super::{RenderRequest, Rendered};
use crate::camera::Camera;
use crate::embree::{Packet, Packet16, Packet8, RayHit};
use crate::error::Result;
use crate::pose::Pose;
use nalgebra::Vector2;
use std::sync::atomic::{AtomicUsize, Ordering};

const TILE: usize = 16;
/// Pixel index of an unused packet lane.
const NO_PIXEL: u32 = u32::MAX;

/// Unit camera-frame bearings of every pixel centre, plus the pixel's angular size (radians) in
/// the w component; x is NaN where the camera cannot unproject the pixel.
pub(crate) struct RayTable {
    pub camera: Camera,
    pub dirs: Vec<[f32; 4]>,
}

impl RayTable {
    pub fn new(camera: Camera) -> Result<RayTable> {
        let w = camera.width as usize;
        let h = camera.height as usize;
        let mut dirs = vec![[f32::NAN; 4]; w * h];
        let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(h).max(1);
        let rows_per = h.div_ceil(threads);
        std::thread::scope(|s| {
            for (k, chunk) in dirs.chunks_mut(rows_per * w).enumerate() {
                let cam = &camera;
                s.spawn(move || {
                    for (i, d) in chunk.iter_mut().enumerate() {
                        let y = k * rows_per + i / w;
                        let x = i % w;
                        let px = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
                        if let Some(b) = cam.unproject(&px) {
                            let n = b.norm();
                            if n > 0.0 && n.is_finite() && b.z > 0.0 {
                                *d = [(b.x / n) as f32, (b.y / n) as f32, (b.z / n) as f32, 0.0];
                            }
                        }
                    }
                });
            }
        });
        // Pixel angle from neighbouring bearings (the geometric mean of the x and y steps).
        let step = |a: &[f32; 4], b: &[f32; 4]| -> f32 {
            let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        };
        let fallback = 1.0 / camera.mean_focal() as f32;
        let mut angles = vec![fallback; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let a = &dirs[i];
                if a[0].is_nan() {
                    continue;
                }
                let nx = if x + 1 < w { i + 1 } else { i.wrapping_sub(1) };
                let ny = if y + 1 < h { i + w } else { i.wrapping_sub(w) };
                let sx = dirs.get(nx).filter(|b| !b[0].is_nan()).map(|b| step(a, b));
                let sy = dirs.get(ny).filter(|b| !b[0].is_nan()).map(|b| step(a, b));
                angles[i] = match (sx, sy) {
                    (Some(p), Some(q)) => (p * q).sqrt(),
                    (Some(p), None) | (None, Some(p)) => p,
                    _ => fallback,
                };
            }
        }
        for (d, a) in dirs.iter_mut().zip(angles) {
            d[3] = a;
        }
        Ok(RayTable { camera, dirs })
    }
}

/// The per-pose ray frame: camera-to-world rotation and the camera centre relative to the map
/// origin (computed in f64, then rounded to f32 once).
struct Frame {
    rot: [[f32; 3]; 3],
    org: [f32; 3],
    w: usize,
    h: usize,
}

impl Frame {
    fn new(map: &Map, table: &RayTable, pose: &Pose) -> Frame {
        let r = pose.rotation().transpose();
        let c = pose.center() - map.mesh().origin;
        let mut rot = [[0f32; 3]; 3];
        for (i, row) in rot.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = r[(i, j)] as f32;
            }
        }
        Frame {
            rot,
            org: [c.x as f32, c.y as f32, c.z as f32],
            w: table.camera.width as usize,
            h: table.camera.height as usize,
        }
    }

    #[inline(always)]
    fn world_dir(&self, d: &[f32; 4]) -> [f32; 3] {
        let r = &self.rot;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }
}

fn worker_count(threads: usize, tiles: usize) -> usize {
    let n = if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads };
    n.clamp(1, tiles.max(1))
}

/// Traces every pixel in packets and calls `f(packet, pixel index per lane)` after each trace.
/// Returns the sum of `f`'s results.
fn run_tiles<P, F>(scene: &crate::embree::Scene, table: &RayTable, frame: &Frame, threads: usize, f: F) -> u64
where
    P: Packet,
    F: Fn(&P, &[u32; 16]) -> u64 + Sync,
{
    let (w, h) = (frame.w, frame.h);
    let tiles_x = w.div_ceil(TILE);
    let tiles = tiles_x * h.div_ceil(TILE);
    let next = AtomicUsize::new(0);
    let bw = 4;
    let bh = P::WIDTH / bw;
    let work = || -> u64 {
        let mut p = P::default();
        let mut idx = [NO_PIXEL; 16];
        let mut acc = 0u64;
        loop {
            let t = next.fetch_add(1, Ordering::Relaxed);
            if t >= tiles {
                break;
            }
            let tx0 = (t % tiles_x) * TILE;
            let ty0 = (t / tiles_x) * TILE;
            for by in (ty0..(ty0 + TILE).min(h)).step_by(bh) {
                for bx in (tx0..(tx0 + TILE).min(w)).step_by(bw) {
                    let mut any = false;
                    for lane in 0..P::WIDTH {
                        let x = bx + lane % bw;
                        let y = by + lane / bw;
                        if x < w && y < h {
                            let i = y * w + x;
                            let d = &table.dirs[i];
                            if !d[0].is_nan() {
                                p.set(lane, frame.org, frame.world_dir(d), 0.0, f32::INFINITY);
                                idx[lane] = i as u32;
                                any = true;
                                continue;
                            }
                        }
                        p.clear(lane);
                        idx[lane] = NO_PIXEL;
                    }
                    if any {
                        p.trace(scene, true);
                        acc += f(&p, &idx);
                    }
                }
            }
        }
        acc
    };
    let n = worker_count(threads, tiles);
    if n == 1 {
        return work();
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..n).map(|_| s.spawn(&work)).collect();
        handles.into_iter().map(|h| h.join().unwrap_or(0)).sum()
    })
}

/// Output buffers written by the workers; every pixel index is written by exactly one lane.
struct Out {
    color: *mut [u8; 3],
    depth: *mut f32,
    xyz: *mut [f32; 3],
    normals: *mut [f32; 3],
    tri: *mut u32,
}
// SAFETY: workers write disjoint pixel indices (each pixel belongs to one tile and one lane).
unsafe impl Sync for Out {}
unsafe impl Send for Out {}

fn ptr_or_null<T>(v: &mut [T]) -> *mut T {
    if v.is_empty() {
        std::ptr::null_mut()
    } else {
        v.as_mut_ptr()
    }
}

pub(crate) fn render(map: &Map, table: &RayTable, pose: &Pose, req: &RenderRequest) -> Result<Rendered> {
    let frame = Frame::new(map, table, pose);
    let n = frame.w * frame.h;
    let mut color = if req.color { vec![req.background; n] } else { Vec::new() };
    let mut depth = if req.depth { vec![f32::NAN; n] } else { Vec::new() };
    let mut xyz = if req.xyz { vec![[f32::NAN; 3]; n] } else { Vec::new() };
    let mut normals = if req.normals { vec![[f32::NAN; 3]; n] } else { Vec::new() };
    let mut tri = vec![u32::MAX; n];
    let out = Out {
        color: ptr_or_null(&mut color),
        depth: ptr_or_null(&mut depth),
        xyz: ptr_or_null(&mut xyz),
        normals: ptr_or_null(&mut normals),
        tri: tri.as_mut_ptr(),
    };
    let ctx = ShadeCtx { table, frame: &frame, out, shader: Shader::new(map, req) };
    if map.packet == 16 {
        run_tiles::<Packet16, _>(&map.scene, table, &frame, req.threads, |p, idx| ctx.shade(p, idx));
    } else {
        run_tiles::<Packet8, _>(&map.scene, table, &frame, req.threads, |p, idx| ctx.shade(p, idx));
    }
    Ok(Rendered {
        camera: table.camera.clone(),
        pose: *pose,
        width: frame.w as u32,
        height: frame.h as u32,
        color: color.into_flattened(),
        depth,
        xyz,
        normals,
        tri_ids: tri,
        origin: map.mesh().origin,
    })
}

/// The raw-ray baseline: the same rays and packets, hits only counted.
pub(crate) fn trace_only(map: &Map, table: &RayTable, pose: &Pose, threads: usize) -> u64 {
    let frame = Frame::new(map, table, pose);
    fn count<P: Packet>(p: &P, idx: &[u32; 16]) -> u64 {
        (0..P::WIDTH).filter(|&l| idx[l] != NO_PIXEL && p.lane_hit(l)).count() as u64
    }
    if map.packet == 16 {
        run_tiles::<Packet16, _>(&map.scene, table, &frame, threads, count::<Packet16>)
    } else {
        run_tiles::<Packet8, _>(&map.scene, table, &frame, threads, count::<Packet8>)
    }
}

struct ShadeCtx<'a> {
    table: &'a RayTable,
    frame: &'a Frame,
    out: Out,
    shader: Shader<'a>,
}

impl ShadeCtx<'_> {
    #[inline]
    fn shade<P: Packet>(&self, p: &P, idx: &[u32; 16]) -> u64 {
        let out = &self.out;
        for (lane, &pi) in idx.iter().enumerate().take(P::WIDTH) {
            if pi == NO_PIXEL || !p.lane_hit(lane) {
                continue;
            }
            let i = pi as usize;
            let hit = p.lane(lane);
            let d = &self.table.dirs[i];
            let dir = self.frame.world_dir(d);
            let org = self.frame.org;
            // SAFETY: i < w·h and each pixel is written by one lane of one tile only (see `Out`).
            unsafe {
                *out.tri.add(i) = hit.prim_id;
                if !out.depth.is_null() {
                    *out.depth.add(i) = hit.t * d[2];
                }
                if !out.xyz.is_null() {
                    *out.xyz.add(i) = [org[0] + hit.t * dir[0], org[1] + hit.t * dir[1], org[2] + hit.t * dir[2]];
                }
                if !out.normals.is_null() || !out.color.is_null() {
                    let ng = hit.ng;
                    let len = (ng[0] * ng[0] + ng[1] * ng[1] + ng[2] * ng[2]).sqrt().max(f32::MIN_POSITIVE);
                    let dot = ng[0] * dir[0] + ng[1] * dir[1] + ng[2] * dir[2];
                    if !out.normals.is_null() {
                        let s = if dot > 0.0 { -1.0 / len } else { 1.0 / len };
                        *out.normals.add(i) = [ng[0] * s, ng[1] * s, ng[2] * s];
                    }
                    if !out.color.is_null() {
                        let cos = (dot.abs() / len).max(1e-3);
                        *out.color.add(i) = self.shader.color(&hit, d[3], cos);
                    }
                }
            }
        }
        0
    }
}

/// Flat unlit colour: texture (trilinear by footprint), vertex colour, or material colour.
struct Shader<'a> {
    map: &'a Map,
    mipmaps: bool,
    trilinear: bool,
    /// Per material: its texture index when the mesh has UVs and the texture exists, else None.
    mat_tex: Vec<Option<usize>>,
}

impl<'a> Shader<'a> {
    fn new(map: &'a Map, req: &RenderRequest) -> Self {
        let mesh = map.mesh();
        let uv = !mesh.tri_texcoords.is_empty();
        let mat_tex = mesh
            .materials
            .iter()
            .map(|m| m.texture.filter(|&k| uv && k < mesh.textures.len() && k < map.mips.len()))
            .collect();
        Shader { map, mipmaps: req.mipmaps, trilinear: req.trilinear, mat_tex }
    }

    #[inline]
    fn color(&self, hit: &RayHit, pixel_angle: f32, cos: f32) -> [u8; 3] {
        let mesh = self.map.mesh();
        let prim = hit.prim_id as usize;
        let (u, v) = (hit.u, hit.v);
        let w0 = 1.0 - u - v;
        let mat = mesh.tri_material.get(prim).copied().unwrap_or(0) as usize;
        let material = mesh.materials.get(mat);
        if let (Some(Some(k)), Some(tc)) = (self.mat_tex.get(mat), mesh.tri_texcoords.get(prim)) {
            {
                let (tex, chain) = (&mesh.textures[*k], &self.map.mips[*k]);
                let uv = |j: usize| mesh.texcoords.get(tc[j] as usize).copied().unwrap_or([0.0; 2]);
                let (a, b, c) = (uv(0), uv(1), uv(2));
                let tu = w0 * a[0] + u * b[0] + v * c[0];
                let tv = w0 * a[1] + u * b[1] + v * c[1];
                let lod = if self.mipmaps {
                    let density = self.map.tri_lod.get(prim).copied().unwrap_or(0.0);
                    // Footprint side on the surface: t·angle stretched by 1/sqrt(cos) (area-preserving).
                    density + fast_log2(hit.t * pixel_angle / cos.sqrt())
                } else {
                    0.0
                };
                let s = chain.sample(tex, tu, tv, lod, self.trilinear);
                return [to_u8(s[0]), to_u8(s[1]), to_u8(s[2])];
            }
        }
        if !mesh.colors.is_empty() {
            if let Some(t) = mesh.triangles.get(prim) {
                let c = |j: usize| mesh.colors.get(t[j] as usize).copied().unwrap_or([0; 3]);
                let (a, b, cc) = (c(0), c(1), c(2));
                let mix = |k: usize| to_u8(w0 * a[k] as f32 + u * b[k] as f32 + v * cc[k] as f32);
                return [mix(0), mix(1), mix(2)];
            }
        }
        material.map(|m| m.diffuse).unwrap_or(crate::mesh::Material::default().diffuse)
    }
}

#[inline(always)]
fn to_u8(x: f32) -> u8 {
    (x + 0.5).clamp(0.0, 255.0) as u8
}

/// log2 to about ±0.005 (exponent plus a quadratic on the mantissa): enough to pick a mip level.
#[inline(always)]
fn fast_log2(x: f32) -> f32 {
    if !(x > 0.0) {
        return f32::NEG_INFINITY;
    }
    let b = x.to_bits();
    let e = ((b >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((b & 0x007f_ffff) | 0x3f80_0000);
    e as f32 + (-0.344_848_43 * m + 2.024_665_8) * m - 1.674_877_6
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_log2_is_close() {
        for i in 1..2000 {
            let x = i as f32 * 0.0137;
            assert!((super::fast_log2(x) - x.log2()).abs() < 0.006, "{x}");
        }
        assert_eq!(super::fast_log2(0.0), f32::NEG_INFINITY);
    }
}
