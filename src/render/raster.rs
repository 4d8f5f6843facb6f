//! The tile loop: primary rays from a per-camera ray table, traced in Embree packets (4×4 pixel
//! blocks for 16-wide, 4×2 for 8-wide) over 16×16 tiles handed out by an atomic counter to
//! `threads` scoped workers; each tile is traced whole, then shaded in stages over its packets
//! (texture lanes in `lanes`).

use super::map::Map;
use super::lanes::{fast_log2, LaneGeometry, Taps, TexLanes};
use super::texture::{pack, unpack, MipChain};
use super::{RenderRequest, Rendered};
use crate::camera::Camera;
use crate::embree::{Packet, Packet16, Packet8, PacketHits, RayHit};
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

/// Lanes of a shading slot: one 16-wide packet or two 8-wide ones.
const SLOT: usize = 16;

/// Most shading slots in a tile.
const MAX_PACKETS: usize = TILE * TILE / SLOT;

/// What the tile loop does with traced packets: `packet` after each trace (every pixel of the
/// image is in exactly one call; lanes outside the image are `NO_PIXEL`, pixels without a ray
/// are lanes that did not hit), `end_tile` after each tile. `Local` is per worker.
trait Sink<P: Packet>: Sync {
    type Local;
    fn local(&self) -> Self::Local;
    /// `scale` and `angle`: per lane the bearing's z and the pixel's angular size (0 without a ray).
    fn packet(&self, local: &mut Self::Local, p: &P, idx: &[u32; 16], scale: &[f32; 16], angle: &[f32; 16]);
    fn end_tile(&self, local: &mut Self::Local);
    /// Before a tile's packets: the pixel rectangle `[x0, x1) × [y0, y1)`.
    fn begin_tile(&self, _x0: usize, _y0: usize, _x1: usize, _y1: usize) {}
    fn finish(&self, local: Self::Local) -> u64;
}

/// Walls of nested solids a primary ray may leave through (a camera inside a tree crown that
/// stands inside a courtyard block) before its hit is kept as it is.
pub(crate) const MAX_SOLID_EXITS: usize = 4;

/// Traces every pixel in packets over tiles and hands them to `sink`; returns the sum of the
/// workers' `finish`.
///
/// `pass` (one entry per triangle, or empty) marks the walls of closed solids and the side they
/// are met from when leaving (`crate::mesh::solids`): a ray from a camera inside a solid goes on
/// through them, up to [`MAX_SOLID_EXITS`] times.
fn run_tiles<P: Packet, S: Sink<P>>(scene: &crate::embree::Scene, table: &RayTable, frame: &Frame, pass: &[i8], threads: usize, sink: &S) -> u64 {
    let (w, h) = (frame.w, frame.h);
    let tiles_x = w.div_ceil(TILE);
    let tiles = tiles_x * h.div_ceil(TILE);
    let next = AtomicUsize::new(0);
    let bw = 4;
    let bh = P::WIDTH / bw;
    // Tile t's pixel rectangle [x0, x1) × [y0, y1).
    let rect = |t: usize| {
        let (x0, y0) = ((t % tiles_x) * TILE, (t / tiles_x) * TILE);
        (x0, y0, (x0 + TILE).min(w), (y0 + TILE).min(h))
    };
    let work = || -> u64 {
        let mut p = P::default();
        let mut local = sink.local();
        let mut idx = [NO_PIXEL; 16];
        let (mut scale, mut angle) = ([0f32; 16], [0f32; 16]);
        let mut t = next.fetch_add(1, Ordering::Relaxed);
        while t < tiles {
            // This worker's next tile, taken one ahead so that its bearings (16 bytes a pixel,
            // too many for the cache at 1280×960) are fetched while this tile is traced.
            let t_next = next.fetch_add(1, Ordering::Relaxed);
            if t_next < tiles {
                let (nx0, ny0, nx1, ny1) = rect(t_next);
                for y in ny0..ny1 {
                    prefetch_range(table.dirs.as_ptr(), y * w + nx0, y * w + nx1 - 1);
                }
            }
            let (tx0, ty0, tx1, ty1) = rect(t);
            sink.begin_tile(tx0, ty0, tx1, ty1);
            for by in (ty0..ty1).step_by(bh) {
                for bx in (tx0..tx1).step_by(bw) {
                    let mut any = false;
                    for lane in 0..P::WIDTH {
                        let x = bx + lane % bw;
                        let y = by + lane / bw;
                        (scale[lane], angle[lane]) = (0.0, 0.0);
                        if x < w && y < h {
                            let i = y * w + x;
                            idx[lane] = i as u32;
                            let d = &table.dirs[i];
                            if !d[0].is_nan() {
                                p.set(lane, frame.org, frame.world_dir(d), 0.0, f32::INFINITY);
                                (scale[lane], angle[lane]) = (d[2], d[3]);
                                any = true;
                                continue;
                            }
                        } else {
                            idx[lane] = NO_PIXEL;
                        }
                        p.clear(lane);
                    }
                    if any {
                        p.trace(scene, true);
                        if !pass.is_empty() {
                            for _ in 0..MAX_SOLID_EXITS {
                                let leaving = p.lanes_passing(pass);
                                if leaving == 0 {
                                    break;
                                }
                                p.continue_past(scene, leaving, true);
                            }
                        }
                    }
                    // Also without a ray: the sink writes every pixel of the image once, misses included.
                    sink.packet(&mut local, &p, &idx, &scale, &angle);
                }
            }
            sink.end_tile(&mut local);
            t = t_next;
        }
        sink.finish(local)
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

/// Prefetches the cache lines of `base[a..=b]` (nothing for a null base). Only an address
/// hint: nothing is read.
#[inline(always)]
fn prefetch_range<T>(base: *const T, a: usize, b: usize) {
    #[cfg(target_arch = "x86_64")]
    if !base.is_null() {
        let first = (base as usize + a * std::mem::size_of::<T>()) & !63;
        let last = base as usize + b * std::mem::size_of::<T>() + std::mem::size_of::<T>() - 1;
        let mut p = first;
        while p <= last {
            // SAFETY: prefetch never faults, whatever the address.
            unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8) };
            p += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (base, a, b);
}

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
    // Zeroed buffers come from calloc (fresh pages, no fill pass on this thread); the workers
    // write every pixel, misses included, so nothing here is left at zero.
    let mut color = if req.color { vec![[0u8; 3]; n] } else { Vec::new() };
    let mut depth = if req.depth { vec![0f32; n] } else { Vec::new() };
    let mut xyz = if req.xyz { vec![[0f32; 3]; n] } else { Vec::new() };
    let mut normals = if req.normals { vec![[0f32; 3]; n] } else { Vec::new() };
    let mut tri = if req.tri_ids || !req.depth { vec![0u32; n] } else { Vec::new() };
    let out = Out {
        color: ptr_or_null(&mut color),
        depth: ptr_or_null(&mut depth),
        xyz: ptr_or_null(&mut xyz),
        normals: ptr_or_null(&mut normals),
        tri: ptr_or_null(&mut tri),
    };
    let ctx = ShadeCtx {
        frame: &frame,
        out,
        shader: Shader::new(map, req),
        background: req.background,
        #[cfg(target_arch = "x86_64")]
        avx2: std::arch::is_x86_feature_detected!("avx2"),
    };
    if map.packet == 16 {
        run_tiles::<Packet16, _>(&map.scene, table, &frame, &map.solid_pass, req.threads, &ctx);
    } else {
        run_tiles::<Packet8, _>(&map.scene, table, &frame, &map.solid_pass, req.threads, &ctx);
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

/// The raw-ray baseline's sink: hits only counted.
struct CountHits;

impl<P: Packet> Sink<P> for CountHits {
    type Local = u64;
    fn local(&self) -> u64 {
        0
    }
    #[inline(always)]
    fn packet(&self, n: &mut u64, p: &P, idx: &[u32; 16], _: &[f32; 16], _: &[f32; 16]) {
        *n += (0..P::WIDTH).filter(|&l| idx[l] != NO_PIXEL && p.lane_hit(l)).count() as u64;
    }
    fn end_tile(&self, _: &mut u64) {}
    fn finish(&self, n: u64) -> u64 {
        n
    }
}

/// The raw-ray baseline: the same rays and packets, hits only counted.
pub(crate) fn trace_only(map: &Map, table: &RayTable, pose: &Pose, threads: usize) -> u64 {
    let frame = Frame::new(map, table, pose);
    if map.packet == 16 {
        run_tiles::<Packet16, _>(&map.scene, table, &frame, &map.solid_pass, threads, &CountHits)
    } else {
        run_tiles::<Packet8, _>(&map.scene, table, &frame, &map.solid_pass, threads, &CountHits)
    }
}

/// One tile's traced packets, kept until the tile is done so that shading runs over all of
/// them in stages: each stage's memory reads (triangle UVs, then texels) are independent
/// across the tile's packets and overlap, where shading each packet right after its trace
/// waited on every read in turn.
///
/// 8-wide packets are shaded two to a slot (lanes 0–7 and 8–15): the shading steps are written
/// over 16 lanes, so a slot of one 8-wide packet ran its vectors half empty and the tile's
/// scratch took twice the cache lines it needed.
struct TileHits {
    n: usize,
    /// Lane of the current slot the next packet goes to (0, or 8 when its first half is taken).
    at: usize,
    hits: [PacketHits; MAX_PACKETS],
    idx: [[u32; 16]; MAX_PACKETS],
    scale: [[f32; 16]; MAX_PACKETS],
    angle: [[f32; 16]; MAX_PACKETS],
}

/// Per-worker shading scratch, kept across tiles: zeroing these ~30 KB on the stack for every
/// tile cost a memset per tile and pushed the tile's hits out of L1. Every entry a tile reads
/// was written for that tile (hit lanes) or is masked out (missed lanes).
struct Scratch {
    rgb: [[u32; 16]; MAX_PACKETS],
    len: [[f32; 16]; MAX_PACKETS],
    dot: [[f32; 16]; MAX_PACKETS],
    corners: [[[f32; 16]; 6]; MAX_PACKETS],
    taps: [Taps; MAX_PACKETS],
}

/// A worker's state: the tile being traced and its shading scratch.
struct Worker {
    tile: TileHits,
    scratch: Scratch,
}

struct ShadeCtx<'a> {
    frame: &'a Frame,
    out: Out,
    shader: Shader<'a>,
    background: [u8; 3],
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
}

impl<P: Packet> Sink<P> for ShadeCtx<'_> {
    type Local = Box<Worker>;
    fn local(&self) -> Box<Worker> {
        Box::new(Worker {
            tile: TileHits {
                n: 0,
                at: 0,
                hits: [PacketHits::default(); MAX_PACKETS],
                idx: [[NO_PIXEL; 16]; MAX_PACKETS],
                scale: [[0.0; 16]; MAX_PACKETS],
                angle: [[0.0; 16]; MAX_PACKETS],
            },
            scratch: Scratch {
                rgb: [[0; 16]; MAX_PACKETS],
                len: [[0.0; 16]; MAX_PACKETS],
                dot: [[0.0; 16]; MAX_PACKETS],
                corners: [[[0.0; 16]; 6]; MAX_PACKETS],
                taps: [Taps::default(); MAX_PACKETS],
            },
        })
    }
    #[inline(always)]
    fn packet(&self, w: &mut Box<Worker>, p: &P, idx: &[u32; 16], scale: &[f32; 16], angle: &[f32; 16]) {
        let Worker { tile: t, scratch } = &mut **w;
        if t.n == MAX_PACKETS {
            // Not reached (a tile fills at most MAX_PACKETS slots); shade early rather than drop.
            self.shade(t, scratch);
            t.n = 0;
        }
        let (k, at, pw) = (t.n, t.at, P::WIDTH.min(SLOT));
        p.soa_into_at(&mut t.hits[k], at);
        t.idx[k][at..at + pw].copy_from_slice(&idx[..pw]);
        t.scale[k][at..at + pw].copy_from_slice(&scale[..pw]);
        t.angle[k][at..at + pw].copy_from_slice(&angle[..pw]);
        if at + pw >= SLOT {
            t.n += 1;
            t.at = 0;
        } else {
            t.at = at + pw;
        }
    }
    fn end_tile(&self, w: &mut Box<Worker>) {
        let Worker { tile: t, scratch } = &mut **w;
        if t.at > 0 {
            // A half-filled slot (a tile with an odd number of 8-wide packets): the rest of its
            // lanes carry no pixel.
            let (k, at) = (t.n, t.at);
            t.idx[k][at..].fill(NO_PIXEL);
            t.hits[k].hits &= (1u32 << at) - 1;
            t.n += 1;
            t.at = 0;
        }
        self.shade(t, scratch);
        t.n = 0;
    }
    /// Prefetches the tile's output lines: they are written only after the whole tile is
    /// traced, by which time they are in cache, where the stores would otherwise miss and fill
    /// the store buffer.
    #[inline(always)]
    fn begin_tile(&self, x0: usize, y0: usize, x1: usize, y1: usize) {
        let w = self.frame.w;
        for y in y0..y1 {
            let (a, b) = (y * w + x0, y * w + x1 - 1);
            prefetch_range(self.out.tri, a, b);
            prefetch_range(self.out.depth, a, b);
            prefetch_range(self.out.color, a, b);
        }
    }
    fn finish(&self, _: Box<Worker>) -> u64 {
        0
    }
}

impl ShadeCtx<'_> {
    #[inline]
    fn shade(&self, t: &TileHits, sc: &mut Scratch) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: AVX2 was detected when the context was made.
            return unsafe { self.shade_avx2(t, sc) };
        }
        self.shade_tile(t, sc)
    }

    /// The same loops compiled for AVX2 (8-wide vectors over the 16 lanes).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn shade_avx2(&self, t: &TileHits, sc: &mut Scratch) {
        self.shade_tile(t, sc)
    }

    #[inline(always)]
    fn shade_tile(&self, t: &TileHits, sc: &mut Scratch) {
        let n = t.n.min(MAX_PACKETS);
        let Scratch { rgb, len, dot, corners, taps } = sc;
        for k in 0..n {
            let s = &t.hits[k];
            // |ng| (twice the triangle's area) and |ng|·cos(incidence), branch-free over the packet's lanes.
            for l in 0..SLOT {
                len[k][l] = (s.ng_x[l] * s.ng_x[l] + s.ng_y[l] * s.ng_y[l] + s.ng_z[l] * s.ng_z[l]).sqrt().max(f32::MIN_POSITIVE);
                dot[k][l] = s.ng_x[l] * s.dir_x[l] + s.ng_y[l] * s.dir_y[l] + s.ng_z[l] * s.dir_z[l];
            }
        }
        if !self.out.color.is_null() {
            self.shader.color_tile(t, n, len, dot, rgb, corners, taps);
        }
        for k in 0..n {
            self.write_packet(&t.hits[k], &t.idx[k], &t.scale[k], &len[k], &dot[k], &rgb[k]);
        }
    }

    /// Writes one slot's pixels (every lane with a pixel, misses included).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn write_packet(&self, s: &PacketHits, idx: &[u32; 16], scale: &[f32; 16], len: &[f32; 16], dot: &[f32; 16], rgb: &[u32; 16]) {
        let out = &self.out;
        let org = self.frame.org;
        // Lanes that hit a pixel of the image.
        let mut mask = 0u32;
        for (lane, &pi) in idx.iter().enumerate() {
            mask |= ((pi != NO_PIXEL) as u32 & (s.hits >> lane & 1)) << lane;
        }
        // Whole rows of 4 pixels (all but the image's right edge when its width is not a
        // multiple of 4) and no per-pixel vectors: lanes into arrays, then one copy per row.
        let rows = SLOT / 4;
        if out.xyz.is_null() && out.normals.is_null() && (0..rows).all(|r| idx[4 * r + 3] != NO_PIXEL) {
            // Branch-free selects (the lanes of a packet rarely differ, but a mispredicted
            // per-lane branch costs more than the whole select).
            let (mut tri, mut depth, mut col) = ([0u32; 16], [0f32; 16], [0u32; 16]);
            let bg = pack(self.background);
            for k in 0..SLOT {
                let hit = mask >> k & 1 != 0;
                tri[k] = if hit { s.prim_id[k] } else { u32::MAX };
                depth[k] = if hit { s.t[k] * scale[k] } else { f32::NAN };
                col[k] = if hit { rgb[k] } else { bg };
            }
            for r in 0..rows {
                let (i, k) = (idx[4 * r] as usize, 4 * r);
                // SAFETY: lanes 4r..4r+4 are the consecutive pixels i..i+4 of one image row
                // (run_tiles builds 4-wide rows, and the last one is in the image), written by
                // this lane group only (see `Out`); the colour row is 12 bytes from pixel i.
                unsafe {
                    if !out.tri.is_null() {
                        std::ptr::copy_nonoverlapping(tri.as_ptr().add(k), out.tri.add(i), 4);
                    }
                    if !out.depth.is_null() {
                        std::ptr::copy_nonoverlapping(depth.as_ptr().add(k), out.depth.add(i), 4);
                    }
                    if !out.color.is_null() {
                        // Four packed texels (top byte zero) as 12 RGB bytes: 8 + 4.
                        let c = [col[k] as u64, col[k + 1] as u64, col[k + 2] as u64, col[k + 3] as u64];
                        let p = out.color.add(i) as *mut u8;
                        (p as *mut u64).write_unaligned((c[0] | c[1] << 24 | c[2] << 48).to_le());
                        (p.add(8) as *mut u32).write_unaligned(((c[2] >> 16 | c[3] << 8) as u32).to_le());
                    }
                }
            }
            return;
        }
        for (lane, &pi) in idx.iter().enumerate() {
            if pi == NO_PIXEL {
                continue;
            }
            let i = pi as usize;
            // SAFETY: i < w·h (run_tiles only hands out pixel indices of the image) and each
            // pixel is written by one lane of one tile only (see `Out`).
            unsafe {
                if mask >> lane & 1 == 0 {
                    if !out.tri.is_null() {
                        *out.tri.add(i) = u32::MAX;
                    }
                    if !out.depth.is_null() {
                        *out.depth.add(i) = f32::NAN;
                    }
                    if !out.xyz.is_null() {
                        *out.xyz.add(i) = [f32::NAN; 3];
                    }
                    if !out.normals.is_null() {
                        *out.normals.add(i) = [f32::NAN; 3];
                    }
                    if !out.color.is_null() {
                        *out.color.add(i) = self.background;
                    }
                    continue;
                }
                let t = s.t[lane];
                if !out.tri.is_null() {
                    *out.tri.add(i) = s.prim_id[lane];
                }
                if !out.depth.is_null() {
                    *out.depth.add(i) = t * scale[lane];
                }
                if !out.xyz.is_null() {
                    *out.xyz.add(i) = [org[0] + t * s.dir_x[lane], org[1] + t * s.dir_y[lane], org[2] + t * s.dir_z[lane]];
                }
                if !out.normals.is_null() {
                    let f = if dot[lane] > 0.0 { -1.0 / len[lane] } else { 1.0 / len[lane] };
                    *out.normals.add(i) = [s.ng_x[lane] * f, s.ng_y[lane] * f, s.ng_z[lane] * f];
                }
                if !out.color.is_null() {
                    *out.color.add(i) = unpack(rgb[lane]);
                }
            }
        }
    }
}

/// A material's texture, the texel count of its level 0, and whether its packets may be
/// shaded with AVX2 (see `TexLanes::avx2_ok`).
#[derive(Clone, Copy)]
struct Tex<'a> {
    chain: &'a MipChain,
    texels: f32,
    avx2: bool,
}

/// Flat unlit colour: texture (mip level by footprint), vertex colour, or material colour.
struct Shader<'a> {
    mesh: &'a crate::mesh::Mesh,
    mipmaps: bool,
    trilinear: bool,
    /// Per material: its texture when the mesh has UVs and the texture exists.
    mat_tex: Vec<Option<Tex<'a>>>,
    /// Per material: the flat colour, packed.
    mat_rgb: Vec<u32>,
}

impl<'a> Shader<'a> {
    fn new(map: &'a Map, req: &RenderRequest) -> Self {
        let mesh = map.mesh();
        let uv = !mesh.tri_texcoords.is_empty();
        let mat_tex = mesh
            .materials
            .iter()
            .map(|m| {
                let chain = m.texture.filter(|_| uv).and_then(|k| map.mips.get(k))?;
                let texels = chain.base_texels();
                let lanes = TexLanes {
                    chain,
                    texels,
                    tris: &mesh.tri_texcoords,
                    uvs: &mesh.texcoords,
                    mipmaps: req.mipmaps,
                    trilinear: req.trilinear,
                    width: SLOT,
                };
                Some(Tex { chain, texels, avx2: lanes.avx2_ok() })
            })
            .collect();
        let mat_rgb = mesh.materials.iter().map(|m| pack(m.diffuse)).collect();
        Shader {
            mesh,
            mipmaps: req.mipmaps,
            trilinear: req.trilinear,
            mat_tex,
            mat_rgb,
        }
    }

    /// The texture every lane in `mask` samples, when they share one (the common case: one
    /// material per map or per region).
    #[inline(always)]
    fn shared_texture(&self, s: &PacketHits, mask: u32) -> Option<Tex<'a>> {
        let mesh = self.mesh;
        if mesh.tri_texcoords.is_empty() {
            return None;
        }
        if mesh.tri_material.is_empty() {
            return self.mat_tex.first().copied().flatten();
        }
        let mut mat = None;
        let mut m = mask;
        while m != 0 {
            let lane = m.trailing_zeros() as usize;
            m &= m - 1;
            let k = mesh.tri_material.get(s.prim_id[lane] as usize).copied().unwrap_or(0);
            match mat {
                None => mat = Some(k),
                Some(j) if j != k => return None,
                _ => {}
            }
        }
        self.mat_tex.get(mat? as usize).copied().flatten()
    }

    /// Packed colours of the hit lanes of a tile's packets into `rgb`. Packets whose lanes share
    /// one texture (the common case) fetch their corner UVs for the whole tile first, then
    /// compute UVs and mip levels as arrays and sample; others go lane by lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn color_tile(
        &self,
        t: &TileHits,
        n: usize,
        len: &[[f32; 16]; MAX_PACKETS],
        dot: &[[f32; 16]; MAX_PACKETS],
        rgb: &mut [[u32; 16]; MAX_PACKETS],
        corners: &mut [[[f32; 16]; 6]; MAX_PACKETS],
        taps: &mut [Taps; MAX_PACKETS],
    ) {
        let mut tex: [Option<Tex<'a>>; MAX_PACKETS] = [None; MAX_PACKETS];
        for k in 0..n {
            let s = &t.hits[k];
            tex[k] = self.shared_texture(s, s.hits);
            if let Some(x) = tex[k] {
                self.lanes(x).fetch(s, &mut corners[k]);
            }
        }
        // Texel addresses and their prefetch for the whole tile, then the samples.
        let mut tapped = [false; MAX_PACKETS];
        for k in 0..n {
            if let Some(x) = tex[k] {
                let g = LaneGeometry { s: &t.hits[k], angle: &t.angle[k], len: &len[k], dot: &dot[k] };
                tapped[k] = self.lanes(x).taps(&g, &corners[k], x.avx2, &mut taps[k]);
            }
        }
        for k in 0..n {
            let s = &t.hits[k];
            let Some(x) = tex[k] else {
                let mut m = s.hits;
                while m != 0 {
                    let lane = m.trailing_zeros() as usize;
                    m &= m - 1;
                    let hit = RayHit { t: s.t[lane], u: s.u[lane], v: s.v[lane], prim_id: s.prim_id[lane], ng: [0.0; 3] };
                    rgb[k][lane] = self.color(&hit, t.angle[k][lane], dot[k][lane].abs().max(1e-3 * len[k][lane]));
                }
                continue;
            };
            if tapped[k] {
                // SAFETY: `taps` returned true for this packet's lanes.
                unsafe { self.lanes(x).sample_taps(&taps[k], &mut rgb[k]) };
            } else {
                let g = LaneGeometry { s, angle: &t.angle[k], len: &len[k], dot: &dot[k] };
                self.lanes(x).shade_fetched(&g, &corners[k], x.avx2, &mut rgb[k]);
            }
        }
    }

    #[inline(always)]
    fn lanes(&self, tex: Tex<'a>) -> TexLanes<'a> {
        TexLanes {
            chain: tex.chain,
            texels: tex.texels,
            tris: &self.mesh.tri_texcoords,
            uvs: &self.mesh.texcoords,
            mipmaps: self.mipmaps,
            trilinear: self.trilinear,
            width: SLOT,
        }
    }

    /// Packed colour of `hit`; `pixel_angle` is the pixel's angular size (radians) and `proj` the
    /// geometric normal's length times the cosine of incidence (both from the hit's `ng`, whose
    /// length is twice the triangle's area).
    #[inline(always)]
    fn color(&self, hit: &RayHit, pixel_angle: f32, proj: f32) -> u32 {
        let mesh = self.mesh;
        let prim = hit.prim_id as usize;
        let (u, v) = (hit.u, hit.v);
        let mat = mesh.tri_material.get(prim).copied().unwrap_or(0) as usize;
        if let (Some(Some(tex)), Some(tc)) = (self.mat_tex.get(mat), mesh.tri_texcoords.get(prim)) {
            let uv = |j: usize| mesh.texcoords.get(tc[j] as usize).copied().unwrap_or([0.0; 2]);
            let (a, b, c) = (uv(0), uv(1), uv(2));
            let e1 = [b[0] - a[0], b[1] - a[1]];
            let e2 = [c[0] - a[0], c[1] - a[1]];
            let tu = a[0] + u * e1[0] + v * e2[0];
            let tv = a[1] + u * e1[1] + v * e2[1];
            let lod = if self.mipmaps {
                // log2 of the texels per pixel: ½·log2(texel area / world area of the triangle ×
                // the pixel's footprint area t²·angle²/cos). The UV cross product and |ng| are
                // both twice the areas, and |ng|·cos = proj.
                let uv_area = (e1[0] * e2[1] - e1[1] * e2[0]).abs() * tex.texels;
                let foot = hit.t * pixel_angle;
                0.5 * fast_log2(uv_area * foot * foot / proj)
            } else {
                0.0
            };
            return tex.chain.sample_packed(tu, tv, lod, self.trilinear);
        }
        if !mesh.colors.is_empty() {
            if let Some(t) = mesh.triangles.get(prim) {
                let w0 = 1.0 - u - v;
                let c = |j: usize| mesh.colors.get(t[j] as usize).copied().unwrap_or([0; 3]);
                let (a, b, cc) = (c(0), c(1), c(2));
                let mix = |k: usize| to_u8(w0 * a[k] as f32 + u * b[k] as f32 + v * cc[k] as f32);
                return pack([mix(0), mix(1), mix(2)]);
            }
        }
        self.mat_rgb.get(mat).copied().unwrap_or(pack(crate::mesh::Material::default().diffuse))
    }
}

#[inline(always)]
fn to_u8(x: f32) -> u8 {
    (x + 0.5).clamp(0.0, 255.0) as u8
}

