//! `renderloc render --map PATH --camera "PINHOLE W H fx fy cx cy" --pose "qw qx qy qz tx ty tz"
//! [--color out.png] [--depth out.exr|out.npy] [--scale S]`: renders colour and z-depth.

use renderloc::render::{io, Map, RenderRequest};
use renderloc::{Camera, Error, Pose, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Map: an .obj, .ply, .glb or .gltf file, a 3D Tiles tileset.json, or a folder of tiles.
    #[arg(long)]
    map: PathBuf,
    /// Camera as "MODEL W H params…" (COLMAP names and parameter order).
    #[arg(long, allow_hyphen_values = true)]
    camera: String,
    /// World-to-camera pose "qw qx qy qz tx ty tz" (map CRS).
    #[arg(long, allow_hyphen_values = true)]
    pose: String,
    /// Colour output (.png or .jpg).
    #[arg(long)]
    color: Option<PathBuf>,
    /// Depth output: 32-bit float single-channel .exr, or .npy float32 (NaN = no hit).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Render at this fraction of the camera size.
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    #[command(flatten)]
    map_args: super::map_args::MapArgs,
}

/// Parses "qw qx qy qz tx ty tz".
pub fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|_| Error::invalid(format!("pose value {t:?}"))))
        .collect::<Result<_>>()?;
    if v.len() != 7 {
        return Err(Error::invalid(format!("pose {s:?}: expected 7 numbers \"qw qx qy qz tx ty tz\"")));
    }
    Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]])
}

pub fn run(a: Args) -> Result<()> {
    if a.color.is_none() && a.depth.is_none() {
        return Err(Error::invalid("nothing to write: give --color and/or --depth"));
    }
    let camera = Camera::parse(&a.camera)?;
    let pose = parse_pose(&a.pose)?;
    let t0 = std::time::Instant::now();
    let map = Map::load(&a.map, &a.map_args.options())?;
    let load_s = t0.elapsed().as_secs_f64();
    let req = RenderRequest {
        color: a.color.is_some(),
        depth: a.depth.is_some(),
        scale: a.scale,
        threads: a.threads,
        ..RenderRequest::default()
    };
    let t1 = std::time::Instant::now();
    let r = map.render(&camera, &pose, &req)?;
    let render_ms = t1.elapsed().as_secs_f64() * 1e3;
    if let Some(p) = &a.color {
        io::write_color(p, r.width, r.height, &r.color)?;
    }
    if let Some(p) = &a.depth {
        io::write_depth(p, r.width, r.height, &r.depth)?;
    }
    eprintln!(
        "rendered {}x{} ({} triangles, {} on closed solids, load+BVH {:.2} s, render {:.1} ms, coverage {:.1} %)",
        r.width,
        r.height,
        map.stats().triangles,
        map.stats().solid_triangles,
        load_s,
        render_ms,
        100.0 * r.coverage()
    );
    Ok(())
}
