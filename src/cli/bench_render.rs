//! `renderloc bench render [--map PATH]`: renderer throughput against raw Embree rays.
//!
//! Renders a fixed set of poses at 640×480 and 1280×960 and prints, for each size, ms per frame
//! and Mrays/s of the full render (colour + depth) and of the raw baseline (the same primary rays
//! in the same packets on the same threads, intersection only), measured interleaved in the same
//! run, with their ratio; plus BVH build time and bytes per triangle. Without `--map` it builds a
//! 1 M-triangle textured scene (a 708×708-quad height field with a 2048² procedural texture).
//! Figures only: nothing here asserts a time.

use nalgebra::{UnitQuaternion, Vector3};
use renderloc::embree::{BuildQuality, SceneOptions};
use renderloc::mesh::{Material, Mesh, TextureImage};
use renderloc::render::{Map, MapOptions, PacketWidth, RenderRequest};
use renderloc::{Camera, Error, Pose, Result};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Map to benchmark (default: a generated 1 M-triangle textured height field).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Repetitions over the pose set per size.
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Packet width: auto, 8 or 16.
    #[arg(long, default_value = "auto")]
    packet: String,
    /// BVH build quality: low, medium or high.
    #[arg(long, default_value = "medium")]
    quality: String,
    /// Compact BVH (less memory, slower traversal).
    #[arg(long)]
    compact: bool,
    /// Turn off Embree's robust (watertight) traversal.
    #[arg(long)]
    no_robust: bool,
    /// Quadrilaterals per side of the generated height field (2·n² triangles).
    #[arg(long, default_value_t = 708)]
    grid: usize,
}

/// A textured height field: `n×n` quads over 400 m × 400 m, hills and terraces, with UVs over a
/// procedural texture (so every pixel samples the texture through the mip chain).
pub fn synthetic_terrain(n: usize, tex_size: u32) -> Mesh {
    let size = 400.0f64;
    let h = |x: f64, y: f64| -> f64 {
        let base = 6.0 * (x / 37.0).sin() * (y / 29.0).cos() + 2.0 * (x / 7.3 + y / 11.1).sin();
        // Terraces with steep risers, to give the BVH vertical structure too.
        let step = ((x * 0.05).sin() * (y * 0.04).cos() * 4.0).round() * 3.0;
        base + step
    };
    let mut mesh = Mesh::default();
    let m = n + 1;
    mesh.positions.reserve(m * m + 1);
    mesh.texcoords.reserve(m * m);
    for j in 0..m {
        for i in 0..m {
            let x = size * (i as f64 / n as f64 - 0.5);
            let y = size * (j as f64 / n as f64 - 0.5);
            mesh.positions.push([x as f32, y as f32, h(x, y) as f32]);
            mesh.texcoords.push([i as f32 / n as f32, j as f32 / n as f32]);
        }
    }
    mesh.triangles.reserve(2 * n * n);
    for j in 0..n {
        for i in 0..n {
            let a = (j * m + i) as u32;
            let b = a + 1;
            let c = a + m as u32;
            let d = c + 1;
            mesh.triangles.push([a, b, d]);
            mesh.triangles.push([a, d, c]);
        }
    }
    mesh.tri_texcoords = mesh.triangles.clone();
    let t = tex_size as usize;
    let mut rgb = vec![0u8; t * t * 3];
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    for y in 0..t {
        for x in 0..t {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let noise = (s >> 56) as u8 / 4;
            let field = ((x / 64 + y / 64) % 2) as u8;
            let i = (y * t + x) * 3;
            rgb[i] = 60 + field * 120 + noise;
            rgb[i + 1] = 90 + ((x * 7 + y * 3) % 50) as u8 + noise;
            rgb[i + 2] = 40 + (255 - field * 200) / 3 + noise / 2;
        }
    }
    mesh.textures.push(TextureImage { name: "terrain".into(), width: tex_size, height: tex_size, rgb });
    mesh.materials.push(Material { name: "terrain".into(), diffuse: [128, 128, 128], texture: Some(0) });
    mesh
}

/// Eight poses around the map centre: oblique views from 2 m to a third of the extent up.
fn poses_for(map: &Map) -> Vec<Pose> {
    let (lo, hi) = map.bounds();
    let c = (lo + hi) * 0.5;
    let ext = (hi - lo).xy().norm().max(1e-3);
    let mut out = Vec::new();
    for k in 0..8 {
        let a = k as f64 * std::f64::consts::TAU / 8.0 + 0.3;
        let r = ext * (0.15 + 0.05 * (k % 3) as f64);
        let xy = c.xy() + nalgebra::Vector2::new(a.cos(), a.sin()) * r;
        let ground = map.surface_height(xy.x, xy.y).ok().flatten().unwrap_or(c.z);
        let up = [2.0, 10.0, ext * 0.05, ext * 0.12][k % 4];
        let centre = Vector3::new(xy.x, xy.y, ground + up);
        // Look towards the map centre, pitched down 10–40°.
        let yaw = (c.y - xy.y).atan2(c.x - xy.x);
        let pitch = (10.0 + 10.0 * (k % 4) as f64).to_radians();
        let fwd = Vector3::new(yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), -pitch.sin());
        let right = fwd.cross(&Vector3::z()).normalize();
        let down = fwd.cross(&right);
        // Rows of R (world → camera) are the camera axes in world coordinates.
        let r = nalgebra::Matrix3::from_rows(&[right.transpose(), down.transpose(), fwd.transpose()]);
        let q = UnitQuaternion::from_matrix(&r);
        out.push(Pose::from_center(&q, &centre));
    }
    out
}

/// CPU seconds used by this process (all threads): robust to other processes on a shared machine.
fn cpu_seconds() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: plain syscall wrapper writing into `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    v[v.len() / 2]
}

pub fn run(a: Args) -> Result<()> {
    let packet = match a.packet.as_str() {
        "auto" => PacketWidth::Auto,
        "8" => PacketWidth::W8,
        "16" => PacketWidth::W16,
        p => return Err(Error::invalid(format!("--packet {p:?}: auto, 8 or 16"))),
    };
    let quality = match a.quality.as_str() {
        "low" => BuildQuality::Low,
        "medium" => BuildQuality::Medium,
        "high" => BuildQuality::High,
        q => return Err(Error::invalid(format!("--quality {q:?}: low, medium or high"))),
    };
    if a.reps == 0 || a.grid == 0 {
        return Err(Error::invalid("--reps and --grid must be positive"));
    }
    let opts = MapOptions {
        scene: SceneOptions { quality, compact: a.compact, robust: !a.no_robust },
        packet,
        ..MapOptions::default()
    };
    let t0 = Instant::now();
    let (map, what) = match &a.map {
        Some(p) => (Map::load(p, &opts)?, p.display().to_string()),
        None => {
            let mesh = synthetic_terrain(a.grid, 2048);
            (Map::from_mesh(mesh, &opts)?, format!("synthetic textured height field ({0}x{0} quads)", a.grid))
        }
    };
    let total_s = t0.elapsed().as_secs_f64();
    let st = map.stats().clone();
    let threads = if a.threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { a.threads };
    println!("map: {what}");
    println!(
        "triangles {}  load+build {:.2} s  BVH build {:.1} ms ({:?}, compact {}, robust {})",
        st.triangles, total_s, st.bvh_build_ms, quality, a.compact, !a.no_robust
    );
    println!(
        "bytes/triangle {:.1} (geometry {:.1} MB incl. BVH {:.1} MB = {:.1} B/tri; textures+mips {:.1} MB)",
        st.bytes_per_triangle(),
        st.geometry_bytes as f64 / 1e6,
        st.bvh_bytes as f64 / 1e6,
        st.bvh_bytes as f64 / st.triangles.max(1) as f64,
        st.texture_bytes as f64 / 1e6
    );
    println!("threads {threads}  packet width {}", st.packet_width);
    let poses = poses_for(&map);
    let base = Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0)?;
    let req = RenderRequest { threads: a.threads, ..RenderRequest::default() };
    for scale in [1.0, 2.0] {
        let cam = base.scaled(scale)?;
        let pixels = (cam.width * cam.height) as f64;
        // Warm-up: ray table, page faults, caches.
        let warm = map.render(&cam, &poses[0], &req)?;
        let _ = map.trace_primary_rays(&cam, &poses[0], 1.0, a.threads)?;
        let mut full = Vec::new();
        let mut raw = Vec::new();
        let mut coverage = 0.0;
        let (mut full_sum, mut raw_sum) = (0.0, 0.0);
        let (mut full_cpu, mut raw_cpu) = (0.0, 0.0);
        for _ in 0..a.reps {
            for p in &poses {
                let c = cpu_seconds();
                let t = Instant::now();
                let r = map.render(&cam, p, &req)?;
                let dt = t.elapsed().as_secs_f64();
                full_cpu += cpu_seconds() - c;
                full.push(dt * 1e3);
                full_sum += dt;
                coverage += r.coverage();
                let c = cpu_seconds();
                let t = Instant::now();
                let hits = map.trace_primary_rays(&cam, p, 1.0, a.threads)?;
                let dt = t.elapsed().as_secs_f64();
                raw_cpu += cpu_seconds() - c;
                raw.push(dt * 1e3);
                raw_sum += dt;
                std::hint::black_box(hits);
            }
        }
        // Depth-only renders: splits the cost between tracing + depth and colour shading.
        let depth_req = RenderRequest { color: false, ..req.clone() };
        let c = cpu_seconds();
        let t = Instant::now();
        for p in &poses {
            std::hint::black_box(map.render(&cam, p, &depth_req)?);
        }
        let depth_ms = t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
        let depth_cpu_ms = (cpu_seconds() - c) * 1e3 / poses.len() as f64;
        let n = full.len() as f64;
        let full_mrays = pixels * n / full_sum / 1e6;
        let raw_mrays = pixels * n / raw_sum / 1e6;
        println!(
            "{}x{}: full render (colour+depth) {:.2} ms/frame (median {:.2}), {:.2} Mrays/s | raw rays {:.2} ms/frame (median {:.2}), {:.2} Mrays/s | full/raw {:.1} % | coverage {:.1} % | {} frames",
            cam.width,
            cam.height,
            full_sum * 1e3 / n,
            median(&mut full),
            full_mrays,
            raw_sum * 1e3 / n,
            median(&mut raw),
            raw_mrays,
            100.0 * full_mrays / raw_mrays,
            100.0 * coverage / n,
            n
        );
        println!(
            "{}x{}: CPU time per frame (all threads): full {:.2} ms, raw {:.2} ms | full/raw by CPU time {:.1} % | CPU Mrays/s per core: full {:.2}, raw {:.2}",
            cam.width,
            cam.height,
            full_cpu * 1e3 / n,
            raw_cpu * 1e3 / n,
            100.0 * raw_cpu / full_cpu,
            pixels * n / full_cpu / 1e6,
            pixels * n / raw_cpu / 1e6
        );
        println!("{}x{}: depth-only render {depth_ms:.2} ms/frame ({depth_cpu_ms:.2} ms CPU)", cam.width, cam.height);
        std::hint::black_box(warm);
    }
    Ok(())
}
